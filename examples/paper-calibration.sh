#!/usr/bin/env bash
# The paper's calibration path at the DEM level, and beyond it: calibrate eta_r to the LEAP N_U at
# 100 kPa, compare with Vasko's N_U at 200 kPa, diagnose which grain-scale effect the model lacks,
# add it and compare again. Small specimens and a raised rate keep it to well under an hour on two
# cores; the cost of every step is printed. Output: OUT (default runs/paper-calibration).
#
#     bash examples/paper-calibration.sh [OUT]
set -euo pipefail
OUT=${1:-runs/paper-calibration}
mkdir -p "$OUT"
S=(--particles 300 --rate-factor 10 --max-cycles 60)
liqdem calibrate builtin:leap -o "$OUT/cal-100" "${S[@]}" --max-evals 8 -q 2>&1 | tee "$OUT/1-calibrate-100.txt"
liqdem compare "$OUT/cal-100" builtin:vasko --per-test 2>&1 | tee "$OUT/2-compare-200.txt"
liqdem diagnose "$OUT/cal-100" builtin:paper 2>&1 | tee "$OUT/3-diagnose.txt"
liqdem diagnose "$OUT/cal-100" builtin:paper --format csv 2>/dev/null > "$OUT/3-diagnose.csv"
EFFECT=$(python -c "import sys, pandas as pd; t = pd.read_csv(sys.argv[1]); t = t[t.significant & t.physical]; \
print(t.effect.iloc[0] if len(t) else pd.read_csv(sys.argv[1]).effect.iloc[0])" "$OUT/3-diagnose.csv")
echo "adding: $EFFECT" | tee "$OUT/4-effect.txt"
liqdem calibrate builtin:paper -o "$OUT/cal-$EFFECT" --start "$OUT/cal-100" --with "$EFFECT" --max-evals 8 -q 2>&1 \
  | tee "$OUT/5-calibrate-with-effect.txt"
liqdem compare "$OUT/cal-$EFFECT" builtin:vasko --per-test 2>&1 | tee "$OUT/6-compare-200-with-effect.txt"
liqdem compare "$OUT/cal-$EFFECT" builtin:leap 2>&1 | tee "$OUT/7-compare-100-with-effect.txt"
