"""Has N_U converged with the loading rate? One cyclic test at several frequencies.

    python benchmarks/rate_convergence.py SPECIMEN --strain 0.22 --factors 1 3 10 -o runs/rate

The paper loads at 0.0083 Hz, about 1.6e5 time steps per cycle. Raising the frequency by a
factor k divides the cost by k and multiplies the inertial number I = eps_dot d50 sqrt(rho/p)
by k. This runs the same specimen at each factor and prints N_U, the first cycle's q_max and the
q_max ratio of each cycle, the inertial number and the wall time, so the highest factor whose
results match the paper's rate can be read off.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd

from liqdem import api
from liqdem.config import load


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("specimen", help="a liqdem sample run directory")
    ap.add_argument("--strain", type=float, default=0.22, help="amplitude, percent")
    ap.add_argument("--frequency", type=float, default=0.0083, help="the reference rate, Hz")
    ap.add_argument("--factors", type=float, nargs="+", default=[1, 3, 10])
    ap.add_argument("--max-cycles", type=int, default=60)
    ap.add_argument("-o", "--output", default="runs/rate-convergence")
    args = ap.parse_args()

    base = api.RunDir(args.specimen).read()["config"]
    rows, ratios = [], {}
    for k in sorted(args.factors, reverse=True):
        cfg = load(None, {"cyclic.strain_pct": args.strain,
                          "cyclic.frequency_Hz": args.frequency * k,
                          "cyclic.max_cycles": args.max_cycles}, base=base)
        out = Path(args.output) / f"x{k:g}"
        run = api.resume_cyclic(out) if api.RunDir(out).exists() else api.cyclic(cfg, args.specimen, out)
        s = run.read()["summary"]
        cyc = pd.read_csv(run.path / "cycles.csv")
        ratios[f"x{k:g}"] = cyc["q_max_ratio"].round(3).tolist()
        rows.append({"factor": k, "frequency_Hz": args.frequency * k, "N_U": s["N_U"],
                     "q_max_1_kPa": round(s["q_max_1_kPa"], 2),
                     "inertial_number": f"{s['inertial_number']:.2e}",
                     "steps_per_cycle": round(s["steps_per_cycle"]), "wall_s": round(s["wall_s"], 1)})
        print(rows[-1], flush=True)
    print()
    print(pd.DataFrame(rows).to_string(index=False))
    print()
    print("q_max / q_max,1 per cycle:")
    for key, r in ratios.items():
        print(f"  {key:>5}: {r}")


if __name__ == "__main__":
    main()
