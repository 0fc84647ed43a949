#!/usr/bin/env bash
# The mission's loop on real laboratory data of Ottawa F-65 sand, with the specimen size and loading
# rate chosen by evidence:
#   0. converge: which size and rate keep N_U, q_max,1 and theta within the seed scatter of 3000
#      particles at the paper's rate (100 kPa, 0.1 %);
#   1. calibrate at 100 kPa to the LEAP N_U (the paper's Table 3 experiments) and the LEAP-2015
#      drained compression at the LEAP test density (e0 0.604);
#   2. predict at 200 and 300 kPa: Vasko's N_U and the LEAP-2015 curves; compare shows where it fails;
#   3. diagnose which grain-scale effect the model lacks, with a longer cycle cap (and stop there
#      when no candidate of the registry is significant and physical, unless EFFECT names one);
#   4. calibrate with it, and compare again at both pressures.
# Every step resumes when re-run (its DEM runs are kept; a test run again with a longer cap goes on
# from its last cycle). Output: OUT (default runs/real-data-loop).
#
#     bash examples/real-data-loop.sh [OUT]
#     EFFECT=hertz bash examples/real-data-loop.sh [OUT]   # step 4 with an effect named by hand
#                                                          # (exploratory: docs/real-data-loop.md)
set -euo pipefail
OUT=${1:-runs/real-data-loop}
mkdir -p "$OUT"
CAL=(--max-cycles 60 --max-evals 6 -q)
AT100=(builtin:leap "builtin:leap2015:test_id=TC-*,e0=0.604,p0_kPa=100")
AT200=(builtin:vasko "builtin:leap2015:test_id=TC-*,e0=0.604,p0_kPa=200" "builtin:leap2015:test_id=TC-*,e0=0.604,p0_kPa=300")
ALL=(builtin:paper "builtin:leap2015:test_id=TC-*,e0=0.604")
liqdem converge --strain 0.1 --pressure 100 --particles 500,1000,3000 --rate-factors 1,3,10 --seeds 4 \
  --observables N_U,q_max_1 -o "$OUT/converge-100" 2>&1 | tee "$OUT/0-converge.txt"
liqdem calibrate "${AT100[@]}" -o "$OUT/cal-100" --converged "$OUT/converge-100" "${CAL[@]}" 2>&1 \
  | tee "$OUT/1-calibrate-100.txt"
liqdem compare "$OUT/cal-100" "${AT200[@]}" --per-test -o "$OUT/figures-200" 2>&1 | tee "$OUT/2-compare-200.txt"
LONG=(--cycles-factor 4 --max-cycles 100)
liqdem diagnose "$OUT/cal-100" "${ALL[@]}" "${LONG[@]}" 2>&1 | tee "$OUT/3-diagnose.txt"
liqdem diagnose "$OUT/cal-100" "${ALL[@]}" "${LONG[@]}" --format csv 2>/dev/null > "$OUT/3-diagnose.csv"
FOUND=$(python -c "import sys, pandas as pd; t = pd.read_csv(sys.argv[1]); s = t[t.significant & t.physical]; \
print(s.effect.iloc[0] if len(s) else '')" "$OUT/3-diagnose.csv")
EFFECT=${EFFECT:-$FOUND}
if [ -z "$EFFECT" ]; then
  # no effect of the registry explains the misfit: adding the strongest anyway would fit noise
  echo "no candidate effect is significant and physical: the registry lacks what explains the misfit" \
    | tee "$OUT/4-effect.txt"
  exit 0
fi
echo "adding: $EFFECT${FOUND:+ (the diagnosis named $FOUND)}" | tee "$OUT/4-effect.txt"
# the effect's parameter with eta_r, to every N_U at both pressures
liqdem calibrate builtin:paper -o "$OUT/cal-$EFFECT" --start "$OUT/cal-100" --with "$EFFECT" --knobs eta_r \
  "${LONG[@]}" --max-evals 4 -q 2>&1 | tee "$OUT/5-calibrate-with-effect.txt"
for M in cal-100 "cal-$EFFECT"; do  # both models at a cap of 100 cycles
  liqdem compare "$OUT/$M" builtin:paper --per-test --cycles-factor 15 --max-cycles 100 -o "$OUT/figures-nu-$M" \
    2>&1 | tee "$OUT/6-compare-nu-$M.txt"
done
liqdem compare "$OUT/cal-$EFFECT" "${AT200[@]}" --per-test -o "$OUT/figures-200-with-effect" 2>&1 \
  | tee "$OUT/6-compare-200-with-effect.txt"
liqdem compare "$OUT/cal-$EFFECT" "${AT100[@]}" --per-test -o "$OUT/figures-100-with-effect" 2>&1 \
  | tee "$OUT/7-compare-100-with-effect.txt"
# 8. the drained curves alone, from the model with the effect, and what that point does to the N_U;
#    then the same with the contact stiffness held (docs/real-data-loop.md, section 5)
DRAINED=("builtin:leap2015:test_id=TC-*,e0=0.604")
SHORT=(--cycles-factor 2 --max-cycles 60)
liqdem calibrate "${DRAINED[@]}" -o "$OUT/cal-drained" --start "$OUT/cal-$EFFECT" --knobs E,friction,eta_r \
  --max-evals 6 -q 2>&1 | tee "$OUT/8-calibrate-drained.txt"
liqdem calibrate "${DRAINED[@]}" -o "$OUT/cal-drained-E" --start "$OUT/cal-$EFFECT" --knobs friction,eta_r \
  --max-evals 5 -q 2>&1 | tee "$OUT/8-calibrate-drained-fixed-E.txt"
for M in cal-drained cal-drained-E; do
  liqdem compare "$OUT/$M" "${DRAINED[@]}" --per-test -o "$OUT/figures-drained-$M" 2>&1 \
    | tee "$OUT/9-compare-drained-$M.txt"
  liqdem compare "$OUT/$M" builtin:leap --per-test "${SHORT[@]}" -o "$OUT/figures-nu-$M" 2>&1 \
    | tee "$OUT/9-compare-nu-$M.txt"
done
# 9. the N_U at 100 and 200 kPa predicted by the model whose friction and rolling limit the drained
#     curves fixed (E held), with 95 % intervals from those knobs' covariance (docs/real-data-loop.md,
#     section 6)
liqdem compare "$OUT/cal-drained-E" builtin:leap builtin:vasko --per-test --intervals "${SHORT[@]}" \
  -o "$OUT/figures-intervals" 2>&1 | tee "$OUT/9-compare-intervals.txt"
# 10. the joint calibration of the contact stiffness, friction, rolling limit and rolling stiffness
#     to the LEAP N_U and the drained curves together (section 6; about 20 minutes an iteration here)
liqdem calibrate builtin:leap "${DRAINED[@]}" -o "$OUT/cal-joint" --config "$OUT/cal-drained-E/calibrated.toml" \
  --with rolling-stiffness:alpha_r=0.5 --knobs E,friction,eta_r,rolling-stiffness.alpha_r --particles 3000 \
  --rate-factor 10 "${SHORT[@]}" --max-evals 3 -q 2>&1 | tee "$OUT/10-calibrate-joint.txt"
# 11. partial slip (Mindlin-Deresiewicz micro-slip) at m = 1/3 on the same model and data (section 7):
#     its first evaluation is the probe, the same command at m = 0 its baseline on the same specimens
#     (a calibration prepares them with its base material); on equal specimens slip moves the N_U by 7 %
#     or less, softens the first drained point and weakens the curves beyond it. --max-evals 1 still
#     makes about 4 evaluations (start, Jacobian, a step, its Jacobian: about 24 DEM runs, 35 minutes
#     here); the doc's figures are the first evaluation of each, the runs stopped after it
for M in 0.3333 0; do
  liqdem calibrate builtin:leap "${DRAINED[@]}" -o "$OUT/probe-slip-$M" --config "$OUT/cal-drained-E/calibrated.toml" \
    --with partial-slip:m=$M --knobs partial-slip.m --particles 3000 --rate-factor 10 "${SHORT[@]}" \
    --max-evals 1 -q 2>&1 | tee "$OUT/11-probe-slip-$M.txt"
done
# 12. the K0 fabric at matched density (section 8): each k0 is another packing, so the specimens are
#     held to a narrow band (e from target - 0.003 to target + 0.001) and k0 = 1 is the baseline; the first
#     evaluation of each is the probe
for K in 1 0.6 1.4; do
  liqdem calibrate builtin:leap "${DRAINED[@]}" -o "$OUT/probe-k0-$K" --config "$OUT/cal-drained-E/calibrated.toml" \
    --with k0-fabric:k0=$K --knobs k0-fabric.k0 --particles 3000 --rate-factor 10 "${SHORT[@]}" \
    --void-ratio-tolerance 0.003 --max-evals 1 -q 2>&1 | tee "$OUT/12-probe-k0-$K.txt"
done
