#!/usr/bin/env bash
# The paper's calibrated fatigue model at 200 kPa: compare, diagnose, add the missing effect.
# Output recorded in examples/paper-200kpa-diagnosis.md; figures go to $OUT (default ./paper-200kpa).
set -euo pipefail
OUT=${OUT:-paper-200kpa}
mkdir -p "$OUT"
MODEL=(builtin:table7 --model eps --group "100 kPa")   # Table 7, eps model fitted at 100 kPa

echo '$ liqdem compare builtin:table7 builtin:vasko --model eps --group "100 kPa"'
liqdem compare "${MODEL[@]:0:1}" builtin:vasko "${MODEL[@]:1}" --figures "$OUT/vasko" 2>&1
echo
echo '$ liqdem diagnose builtin:table7 builtin:vasko --model eps --group "100 kPa"'
liqdem diagnose "${MODEL[@]:0:1}" builtin:vasko "${MODEL[@]:1}" 2>&1
echo
echo '$ liqdem compare builtin:table7 builtin:paper --model eps --group "100 kPa"'
liqdem compare "${MODEL[@]:0:1}" builtin:paper "${MODEL[@]:1}" --figures "$OUT/paper" 2>&1
echo
echo '$ liqdem diagnose builtin:table7 builtin:paper --model eps --group "100 kPa"'
liqdem diagnose "${MODEL[@]:0:1}" builtin:paper "${MODEL[@]:1}" 2>&1
echo
echo '$ liqdem compare builtin:table7 builtin:paper --model eps --group "100 kPa" --with pressure --save table7+pressure.toml'
liqdem compare "${MODEL[@]:0:1}" builtin:paper "${MODEL[@]:1}" --with pressure --figures "$OUT/paper" \
    --save "$OUT/table7+pressure.toml" 2>&1
echo
echo '$ liqdem compare builtin:table7 builtin:vasko --model eps --group "200 kPa"   # the paper'"'"'s own 200 kPa fit'
liqdem compare builtin:table7 builtin:vasko --model eps --group "200 kPa" --no-figures 2>&1
echo
echo '# How many tests would prove it? Synthetic data with the effect just found, the scatter of the re-fit,'
echo '# at the paper'"'"'s two pressures and five amplitudes, 40 tests, grading and e0 varying without effect:'
echo '$ liqdem synth -o syn --effect pressure:e=-0.79,h=1.7 --noise 0.27 --tests 40 --pressures 100,200 --strains 0.07,0.1,0.2,0.3,0.4 --seed 7'
liqdem synth -o "$OUT/syn" --force --effect pressure:e=-0.79,h=1.7 --noise 0.27 --tests 40 --pressures 100,200 \
    --strains 0.07,0.1,0.2,0.3,0.4 --seed 7 2>&1
echo
echo '$ liqdem diagnose builtin:table7 syn/wohler.csv --model eps --group "100 kPa"'
liqdem diagnose "${MODEL[@]:0:1}" "$OUT/syn/wohler.csv" "${MODEL[@]:1}" 2>&1
echo
echo '$ liqdem compare builtin:table7 syn/wohler.csv --model eps --group "100 kPa" --with pressure --with d80'
liqdem compare "${MODEL[@]:0:1}" "$OUT/syn/wohler.csv" "${MODEL[@]:1}" --with pressure --with d80 --no-figures 2>&1
