"""Wall time of one calibration on 1 and on 2 (or more) worker processes, and whether the results
are the same.

    python benchmarks/bench_calibrate.py                   # 300 particles, workers 1 2
    python benchmarks/bench_calibrate.py --particles 500 --workers 1 2 4

DEM-made measurements (``liqdem synth --level dem``: 100 kPa, cyclic tests at 0.1 and 0.2 % and a
monotonic one, E = 4.5e8, specimens of seeds 101-102) are written once; then the same calibration
(``--knobs E``, ``--specimens 2``, seeds 1-2, ``--max-evals 3``) runs for each worker count into a
fresh folder with an empty specimen cache, so that each does the same work: preparing its 2
specimens (one pressure, two seeds) and running its tests. Printed: the wall time of each, the
speed-up against the first count (the whole command: start-up, the worker pool, the specimens, the evaluations) and the
time of its evaluation batches alone (evaluations.csv, batch_wall_s), and whether steps.csv,
residuals.csv, evaluations.csv (less the timings) and calibrated.toml are the same bit for bit.
Run it on an otherwise idle machine: the figures are wall-clock times.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def liqdem(*args, env=None) -> None:
    res = subprocess.run([sys.executable, "-m", "liqdem.cli", *map(str, args)], capture_output=True, text=True,
                         env=env)
    if res.returncode:
        sys.exit(f"liqdem {' '.join(map(str, args))} failed:\n{res.stderr}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--particles", type=int, default=300)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--cycles", type=int, default=2, help="cycles of each measured cyclic test")
    args = ap.parse_args(argv)
    import pandas as pd

    small = ["--particles", args.particles, "--void-ratio-tolerance", "0.01", "--rate-factor", "10"]
    with tempfile.TemporaryDirectory(prefix="liqdem-bench-cal-") as tmp:
        root = Path(tmp)
        env = os.environ | {"LIQDEM_CACHE": str(root / "cache-data")}
        liqdem("synth", "--level", "dem", "-o", root / "data", *small, "--seed", 101, "--specimens", 2,
               "--set", "material.young_Pa=4.5e8", "--pressures", "100", "--strains", "0.1,0.2",
               "--cycles", args.cycles, "--monotonic", 0.2, env=env)
        files = [root / "data" / "cyclic.csv", root / "data" / "monotonic.csv"]
        walls, batches, folders = {}, {}, {}
        for w in args.workers:
            out = root / f"cal-{w}"
            env = os.environ | {"LIQDEM_CACHE": str(root / f"cache-{w}")}
            t0 = time.perf_counter()
            liqdem("calibrate", *files, "-o", out, *small, "--specimens", 2, "--knobs", "E", "--max-evals", 3,
                   "-q", "--workers", w, env=env)
            walls[w] = time.perf_counter() - t0
            folders[w] = out
            ev = pd.read_csv(out / "evaluations.csv")
            batches[w] = float(ev.loc[~ev["reused"], "batch_wall_s"].unique().sum())
            print(f"workers {w}: {walls[w]:7.1f} s, of which evaluation batches {batches[w]:7.1f} s "
                  f"({int((~ev['reused']).sum())} DEM runs)", flush=True)
        first = args.workers[0]
        for w in args.workers[1:]:
            same = all((folders[w] / n).read_bytes() == (folders[first] / n).read_bytes()
                       for n in ("steps.csv", "residuals.csv", "calibrated.toml"))
            ev = [pd.read_csv(folders[k] / "evaluations.csv").drop(columns=["wall_s", "batch_wall_s"])
                  for k in (first, w)]
            same = same and ev[0].equals(ev[1])
            print(f"workers {w} against {first}: speed-up {walls[first] / walls[w]:.2f} (batches "
                  f"{batches[first] / batches[w]:.2f}), results {'the same' if same else 'DIFFERENT'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
