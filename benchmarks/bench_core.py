"""Speed of the DEM core in the cyclic phase: particle-steps per second against N and threads.

    python benchmarks/bench_core.py                       # N = 1000 3000 10000 30000
    python benchmarks/bench_core.py --sizes 1000 3000 --steps 3000 --yade

For each N a 100 kPa, e = 0.608 specimen of the paper's sand is prepared once (kept in the
liqdem specimen cache, $LIQDEM_CACHE or ~/.cache/liqdem) and the cyclic loading of the paper
(0.22 %, 0.0083 Hz, constant volume) is run for ``--steps`` steps in a fresh process per
configuration: the serial kernels, and the threaded ones with 1 and 2 threads, in ``--repeat``
rounds in which every size and case (YADE too) is timed once, the best of each kept. Printed: the
particle-steps per second, the cost per particle-step relative to N = 3000, the speed-up of 2
threads, the time of one neighbour-list rebuild, the peak memory of the process, and
(``--yade``) the same steps in YADE 2023.02a on one thread through ``yade_crosscheck.py --steps``
with the ratio. Also the compile time (empty numba cache) and the first-call latency of a second
process (warm cache).

Run it on an otherwise idle machine: the figures are wall-clock times.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import pandas as pd

HERE = Path(__file__).resolve().parent

CHILD = textwrap.dedent("""
    import json, resource, sys, time
    import numba
    from liqdem import api
    from liqdem.config import load
    from liqdem.dem import strain_control
    path, steps, mode, threads = sys.argv[1], int(sys.argv[2]), sys.argv[3], int(sys.argv[4])
    cfg = load(None, {"numerics.parallel": mode == "parallel", "numerics.threads": threads})
    system, _ = api.load_specimen(path, cfg)
    w = 2 * 3.141592653589793 * 0.0083
    a = 0.0022 * w
    ctrl = strain_control(amplitude=(-0.5 * a, -0.5 * a, a), omega=w)
    system.run(20, ctrl)                      # compile or load the kernels
    wall = float("inf")
    for _ in range(int(sys.argv[5])):         # best of a few: the machine may not be idle
        t = time.perf_counter()
        system.run(steps, ctrl)
        wall = min(wall, time.perf_counter() - t)
    rebuilds = system.pairs.builds
    build = float("inf")                      # one neighbour-list rebuild, best of 3
    for _ in range(3):
        t = time.perf_counter()
        system.pairs.rebuild(system.s, system.r, system.H, system.skin)
        build = min(build, time.perf_counter() - t)
    print(json.dumps({"n": system.n, "steps": steps, "wall_s": wall, "build_ms": 1e3 * build,
                      "pairs": system.pairs.count, "contacts": system.measure()["contacts"],
                      "rebuilds": rebuilds,
                      "peak_MiB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                      "threads": numba.get_num_threads()}))
""")

TINY = textwrap.dedent("""
    import time
    t0 = time.perf_counter()
    import numpy as np
    from liqdem.dem import System, material_vector, strain_control
    mat = material_vector(6e8, 0.2, 2, 2, 17, 0.15, -1)
    s = System(np.full(8, 1e-4), np.eye(3) * 2e-3, np.random.default_rng(0).random((8, 3)), mat, 1e12)
    s.run(10, strain_control(rate=(0, 0, 1e-3)))
    print(time.perf_counter() - t0)
""")


def specimen(n: int) -> Path:
    """A prepared N-particle specimen from the cache; seeds 1, 2, ... until one reaches e."""
    from liqdem import api
    from liqdem.config import load
    from liqdem.protocols.prepare import PreparationError

    for seed in range(1, 6):
        cfg = load(None, {"sample.particles": n, "sample.seed": seed})
        try:
            return api.cached_specimen(cfg, message=lambda m: print(f"# {m}", file=sys.stderr)).path
        except PreparationError as exc:
            print(f"# N = {n}, seed {seed}: {exc}", file=sys.stderr)
    raise SystemExit(f"no {n}-particle specimen could be prepared")


def child(path: Path, steps: int, mode: str, threads: int, repeat: int) -> dict:
    env = dict(os.environ, NUMBA_NUM_THREADS=str(max(threads, 1)))
    out = subprocess.run([sys.executable, "-c", CHILD, str(path), str(steps), mode, str(threads),
                          str(repeat)],
                         capture_output=True, text=True, env=env, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def startup_times() -> tuple[float, float]:
    """(seconds with an empty numba cache, seconds of a second process with a warm cache)."""
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        t = time.perf_counter()
        subprocess.run([sys.executable, "-c", TINY], env=env, check=True, capture_output=True)
        cold = time.perf_counter() - t
        t = time.perf_counter()
        subprocess.run([sys.executable, "-c", TINY], env=env, check=True, capture_output=True)
        warm = time.perf_counter() - t
    return cold, warm


def yade_speed(path: Path, steps: int) -> float | None:
    """Particle-steps per second of YADE on the same specimen and loading (one thread)."""
    script = HERE / "yade_crosscheck.py"
    with tempfile.TemporaryDirectory() as out:
        res = subprocess.run([sys.executable, str(script), str(path), "--strain", "0.22",
                              "--steps", str(steps), "-o", out], capture_output=True, text=True)
        if res.returncode != 0:
            print(f"# yade run failed: {res.stderr.strip().splitlines()[-1:]}", file=sys.stderr)
            return None
        y = json.loads((Path(out) / "yade_speed" / "yade_summary.json").read_text())
    return y["particles"] * y["steps"] / y["wall_s"]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 3000, 10000, 30000])
    ap.add_argument("--steps", type=int, default=None,
                    help="steps per measurement (default: 3e7 particle-steps / N, at least 1000)")
    ap.add_argument("--yade", action="store_true", help="also run YADE for the same steps")
    ap.add_argument("--yade-steps", type=int, default=None, help="steps of the YADE runs")
    ap.add_argument("--repeat", type=int, default=3,
                    help="rounds: each case (YADE too) timed once per round, the best kept")
    ap.add_argument("--specimens", nargs="+", type=Path, default=None,
                    help="prepared specimen run directories to use instead of --sizes")
    args = ap.parse_args()

    cold, warm = startup_times()
    print(f"compile (empty numba cache): {cold:.1f} s; second process, warm cache: {warm:.2f} s")
    paths = args.specimens or [specimen(n) for n in args.sizes]
    sizes = [int(pd.read_csv(path / "particles.csv").shape[0]) for path in paths]
    rows = [{"N": n} for n in sizes]
    # the cases take turns, every size and kernel (YADE too) timed once per round, so that a slow
    # spell of the machine falls on all of them (this matters more than the number of timings)
    for k in range(args.repeat):
        for path, n, row in zip(paths, sizes, rows, strict=True):
            steps = args.steps or max(1000, int(3e7 / n))
            for mode, threads in (("serial", 1), ("parallel", 1), ("parallel", 2)):
                r = child(path, steps, mode, threads, 1)
                key = f"{mode}{threads}"
                row[key] = max(row.get(key, 0.0), r["n"] * r["steps"] / r["wall_s"])
                row["peak_MiB"] = max(row.get("peak_MiB", 0.0), r["peak_MiB"])
                row["build_ms"] = min(row.get("build_ms", float("inf")), r["build_ms"])
                row.setdefault("pairs", r["pairs"])
                row.setdefault("contacts", r["contacts"])
            if args.yade:
                y = yade_speed(path, args.yade_steps or max(200, steps // 10))
                if y is not None:
                    row["yade"] = max(row.get("yade", 0.0), y)
            print(f"# round {k + 1}: {json.dumps(row)}", file=sys.stderr, flush=True)
    for row in rows:
        print(json.dumps(row), flush=True)

    ref = next((r for r in rows if r["N"] == 3000), rows[0])
    print()
    print(f"{'N':>7} {'pairs':>8} {'serial':>10} {'par 1':>10} {'par 2':>10} {'2 vs 1':>7} "
          f"{'cost/3000':>9} {'rebuild ms':>10} {'MiB':>6} {'YADE':>10} {'ratio':>6}   (particle-steps/s)")
    for r in rows:
        best1 = max(r["serial1"], r["parallel1"])
        cost = (ref["serial1"] / r["serial1"])
        yade = r.get("yade")
        ratio = f"{r['serial1'] / yade:6.1f}" if yade else "     -"
        yade_s = f"{yade:10.3g}" if yade else "         -"
        print(f"{r['N']:>7} {r['pairs']:>8} {r['serial1']:10.3g} {r['parallel1']:10.3g} "
              f"{r['parallel2']:10.3g} {r['parallel2'] / best1:7.2f} {cost:9.2f} {r['build_ms']:10.1f} "
              f"{r['peak_MiB']:6.0f} {yade_s} {ratio}")


if __name__ == "__main__":
    main()
