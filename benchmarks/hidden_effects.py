"""The DEM-level hidden-effect cases over data seeds, with independent specimens, as real data would be.

    python benchmarks/hidden_effects.py                           # hertz and saturation, 5 data seeds
    python benchmarks/hidden_effects.py --effects hertz --seeds 1 --specimens 4 --out runs/hidden
    python benchmarks/hidden_effects.py --effects hertz --seeds 4, --extension 0   # without the extension

For each effect and data seed: measurements made by ``liqdem synth --level dem`` with the effect
on, on ``--specimens`` specimens of their own (seeds 100 s, 100 s + 1, ... for data seed s), one
measured test per specimen (the effect's cyclic tests and an undrained compression at 50 and 200 kPa,
and an undrained extension, ``--extension``, 0.2 % by default); the model is calibrated on specimens it
never measured (seeds 1 .. ``--specimens``), so that the measured and the modelled specimens differ
as real ones do. Then, as
a user would:

1. ``calibrate --knobs E`` without the effect (the baseline);
2. ``diagnose`` the baseline at the measurements: is the effect named first, significant and
   physical?
3. ``calibrate --start BASELINE --with EFFECT:PARAM=SUGGESTED --knobs E``;
4. the noise floor: the weighted rms that the truth itself leaves at the measured tests, run on
   the model's specimens with the calibration's residual scales.

A case passes when the effect is named first, significant and physical, the error with it is
within 1.25x the noise floor, and the fitted parameter is within its stated uncertainty (twice the
standard error of steps.csv, the fit's and the model specimens' parts together) of the truth. One
line per case, and a summary per effect.
Every DEM run goes through ``--workers`` (all cores by default); the folders stay under ``--out``
(a rerun resumes: calibrations and DEM runs done are read back).
"""

from __future__ import annotations

import argparse
import io
import json
import re
import subprocess
import sys
from pathlib import Path

CASES = {  # effect: (hidden value, synth options)
    "hertz": ("alpha", 0.5, ["--pressures", "50,200", "--strains", "0.1", "--cycles", "2", "--monotonic", "0.2"]),
    "saturation": ("saturation", 0.995, ["--pressures", "50,200", "--strains", "0.2", "--cycles", "6",
                                         "--monotonic", "0.2"]),
}


def liqdem(*args) -> str:
    res = subprocess.run([sys.executable, "-m", "liqdem.cli", *map(str, args)], capture_output=True, text=True)
    if res.returncode:
        raise RuntimeError(f"liqdem {' '.join(map(str, args))} failed ({res.returncode}):\n{res.stderr[-2000:]}")
    return res.stdout + res.stderr


def complete(folder: Path) -> bool:
    from liqdem.store import RunDir

    return (folder / "run.toml").exists() and RunDir(folder).read().get("status") == "complete"


def noise_floor(data: Path, calibration: Path, truth: dict, root: Path, workers) -> float:
    from liqdem.calibration import noise_floor as floor
    from liqdem.executor import make_executor

    ex = make_executor(workers)
    try:
        return floor([data / "cyclic.csv", data / "monotonic.csv"], calibration, truth, root, ex)
    finally:
        ex.close()


def one_case(effect: str, seed: int, args, out: Path) -> dict:
    import pandas as pd

    param, value, synth = CASES[effect]
    if args.extension:  # an undrained extension at every pressure beside the compression
        synth = [*synth, "--extension", args.extension]
    dem = ["--particles", args.particles, "--void-ratio-tolerance", args.tolerance, "--rate-factor", 10]
    work = ["--workers", args.workers] if args.workers else []
    case = out / (f"{effect}-s{seed}" + (f"-m{args.model_seed}" if args.model_seed != 1 else "")
                  + (f"-ext{args.extension:g}" if args.extension else ""))
    data, base, withit = case / "data", case / "base", case / "with"
    files = [data / "cyclic.csv", data / "monotonic.csv"]
    if not (data / "truth.toml").exists():
        liqdem("synth", "--level", "dem", "-o", data, "--force", *dem, "--specimens", args.specimens,
               "--seed", 100 * seed, "--effect", f"{effect}:{param}={value}", *synth, *work)
    model = [*dem, "--specimens", args.specimens, "--seed", args.model_seed]
    if not complete(base):  # a calibration interrupted before resumes
        liqdem("calibrate", *files, "-o", base, *model, "--knobs", "E", "--max-evals", 4, "-q", *work)
    text = liqdem("diagnose", base, *files, "--format", "csv", *work)
    table = pd.read_csv(io.StringIO(text[text.index("rank,"):]))
    first = table.iloc[0]
    row = {"effect": effect, "seed": seed, "first": first["effect"], "p_value": float(first["p_value"]),
           "significant": bool(first["significant"]), "physical": bool(first["physical"])}
    named = row["first"] == effect and row["significant"] and row["physical"]
    row["rms_before"] = float(pd.read_csv(base / "steps.csv")["rms_after"].iloc[-1])
    if named:
        suggested = float(first["suggested"])
        if complete(withit) and "se_specimens" not in pd.read_csv(withit / "steps.csv"):
            # fitted before the interval held the model's specimens: fitted again from its runs (read back)
            from liqdem.store import RunDir

            RunDir(withit).update(status="running")
        if not complete(withit):
            liqdem("calibrate", *files, "-o", withit, "--start", base, "--knobs", "E", "--with",
                   f"{effect}:{param}={suggested:.4g}", "--max-evals", 6, "-q", *work)
        steps = pd.read_csv(withit / "steps.csv")
        row["rms_after"] = float(steps["rms_after"].iloc[-1])
        m = re.search(rf"{effect}\.{param} = ([-0-9.e+]+)(?: \(± ([-0-9.e+]+))?", steps["values"].iloc[-1])
        row["fitted"] = float(m.group(1)) if m else float("nan")
        row["se"] = float(m.group(2)) if m and m.group(2) else float("nan")
        row["floor"] = noise_floor(data, withit, {f"{effect}.{param}": value}, case / "truth", args.workers)
        row["within_floor"] = row["rms_after"] < 1.25 * row["floor"]
        row["param_ok"] = abs(row["fitted"] - value) <= 2.0 * row["se"]
    row["passed"] = bool(named and row.get("within_floor") and row.get("param_ok"))
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--effects", default="hertz,saturation")
    ap.add_argument("--seeds", default="5", help="data seeds 1 .. N, or a list of them (4,5)")
    ap.add_argument("--specimens", type=int, default=4)
    ap.add_argument("--model-seed", type=int, default=1,
                    help="first seed of the model's specimens (seeds 1 .. specimens by default, for every data seed)")
    ap.add_argument("--particles", type=int, default=300)
    ap.add_argument("--tolerance", type=float, default=0.005, help="void-ratio tolerance of the specimens")
    ap.add_argument("--extension", type=float, default=0.2,
                    help="also an undrained extension to this axial strain (%%) at every pressure in the measurements "
                         "(0: none; without it data seed 4 cannot tell hertz or saturation from the K0 fabric)")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--out", type=Path, default=Path("hidden-effects"))
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    seeds = [int(v) for v in args.seeds.split(",") if v] if "," in args.seeds else list(range(1, int(args.seeds) + 1))
    for effect in args.effects.split(","):
        for seed in seeds:
            row = one_case(effect, seed, args, args.out)
            rows.append(row)
            print(json.dumps(row), flush=True)
    for effect in args.effects.split(","):
        sel = [r for r in rows if r["effect"] == effect]
        print(f"{effect}: {sum(r['passed'] for r in sel)} of {len(sel)} data seeds pass "
              f"(named first and significant: {sum(r['first'] == effect and r['significant'] for r in sel)})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
