"""Campaign throughput (runs per minute) with 1 and 2 (or more) local workers, and the projected
wall time of the paper's campaigns at the measured speed.

    python benchmarks/bench_campaign.py                      # 8 runs of 300 particles, workers 1 2 2 1
    python benchmarks/bench_campaign.py --workers 1 4 --specimens 16

The same small campaign (one condition: 100 kPa, 0.22 %, ten times the paper's rate, a cycle cap)
runs into a fresh folder per measurement, in the order given (the default 1 2 2 1 balances a
drifting machine load). Printed per measurement: wall time, CPU time of the campaign's processes,
runs per minute and the load average before and after; then the throughput ratio to 1 worker.

Projection: the cyclic and preparation speeds (particle-steps per second per process) measured in
those runs, the paper's mean N_U per condition (Tables 3-4) and the specimen counts of
examples/paper-*.toml give the work of each paper campaign at 3000 particles and 0.0083 Hz
(steps per cycle = 1 / (f dt), dt of the measured runs); the serial time, the time on this machine
with the measured ratio, and per 100 cores (at least the longest run: N_U mean x (1 + 2.5 COV),
capped at max_cycles, run first since the grid starts with the smallest amplitude).
Run it on an otherwise idle machine: the figures are wall-clock times.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]
CAMPAIGN = """
[campaign]
name = "throughput"
pressures_kPa = [100]
strains_pct = [0.22]
specimens = {specimens}
seed = 31
particles = {particles}
frequency_Hz = 0.083
max_cycles = {cycles}
[base.sample]
void_ratio_tolerance = 0.02
[base.cyclic]
samples_per_cycle = 100
"""


def run_once(cfg: Path, out: Path, workers: int) -> dict:
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    res = subprocess.run([sys.executable, "-m", "liqdem.cli", "montecarlo", str(cfg), "-o", str(out),
                          "--workers", str(workers), "-q", "--format", "csv"], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    runs = sorted((out / "runs").glob("*/run.toml"))
    docs = [tomllib.loads(p.read_text()) for p in runs]
    done = [d for d in docs if d["status"] == "complete"]
    if res.returncode not in (0, 1):
        raise SystemExit(res.stderr)
    return {"workers": workers, "wall_s": wall, "cpu_s": cpu, "runs": len(done), "runs_per_min": 60 * len(done) / wall,
            "load": (load0, os.getloadavg()[0]), "docs": done, "out": out}


def speeds(results: list[dict]) -> dict:
    ps_c = w_c = ps_p = w_p = 0.0
    dts = []
    for r in results:
        for d in r["docs"]:
            s = d["summary"]
            ps_c += s["steps"] * s["particles"]
            w_c += s["wall_s"]
            dts.append(s["dt_s"])
            spec = tomllib.loads((Path(d["specimen"]) / "run.toml").read_text())["summary"]
            ps_p += spec["steps"] * s["particles"]
            w_p += spec["wall_s"]
    return {"cyclic": ps_c / w_c, "prep": ps_p / w_p, "dt_s": min(dts)}


def project(sp: dict, ratio: float, workers: int) -> None:
    sys.path.insert(0, str(ROOT / "src"))
    from liqdem.analysis.data import paper_nu_statistics
    from liqdem.campaign import load_campaign_file

    paper = paper_nu_statistics()
    prep_steps = 80_000  # a 3000-particle specimen: 70 000 to 85 000 steps (measured)
    for name in ("paper-100kpa", "paper-200kpa"):
        camp = load_campaign_file(ROOT / "examples" / f"{name}.toml", check=False)
        steps_cycle = 1.0 / (camp.frequency_Hz * sp["dt_s"])
        serial = longest = 0.0
        for (p, e), n in zip(camp.conditions(), camp.specimens * len(camp.pressures_kPa), strict=True):
            row = paper[(paper["p0_kPa"] == p) & ((paper["strain_amp_pct"] - e).abs() < 1e-9)].iloc[0]
            cycles = min(row["NU_mean_dem"], camp.max_cycles)
            per_run = (cycles * steps_cycle * camp.particles / sp["cyclic"]
                       + prep_steps * camp.particles / sp["prep"])
            serial += n * per_run
            worst = min(row["NU_mean_dem"] * (1 + 2.5 * row["NU_cov_dem"]), camp.max_cycles)
            longest = max(longest, worst * steps_cycle * camp.particles / sp["cyclic"])
        print(f"{name}: {camp.total} runs, {steps_cycle:,.0f} steps per cycle; serial {serial / 3600:.1f} h; "
              f"this machine ({workers} workers, x{ratio:.2f}) {serial / ratio / 3600:.1f} h; "
              f"100 cores {max(serial / 100, longest) / 3600:.1f} h (longest run {longest / 3600:.1f} h)")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2, 2, 1])
    ap.add_argument("--specimens", type=int, default=8)
    ap.add_argument("--particles", type=int, default=300)
    ap.add_argument("--cycles", type=int, default=6, help="cycle cap of each run")
    ap.add_argument("-o", "--output", type=Path, help="scratch folder [a temporary one]")
    args = ap.parse_args()
    root = args.output or Path(tempfile.mkdtemp(prefix="liqdem-bench-campaign-"))
    root.mkdir(parents=True, exist_ok=True)
    cfg = root / "throughput.toml"
    cfg.write_text(CAMPAIGN.format(specimens=args.specimens, particles=args.particles, cycles=args.cycles))
    results = []
    for k, w in enumerate(args.workers):
        r = run_once(cfg, root / f"w{w}-{k}", w)
        results.append(r)
        print(f"workers {w}: {r['wall_s']:.1f} s wall, {r['cpu_s']:.1f} s CPU, {r['runs']} runs, "
              f"{r['runs_per_min']:.2f} runs/min (load {r['load'][0]:.2f} -> {r['load'][1]:.2f})", flush=True)
    rate = {}
    for r in results:
        rate.setdefault(r["workers"], []).append(r["runs_per_min"])
    mean = {w: sum(v) / len(v) for w, v in rate.items()}
    base = mean.get(1)
    for w, m in sorted(mean.items()):
        print(f"workers {w}: {m:.2f} runs/min" + (f", x{m / base:.2f} of 1 worker" if base else ""))
    sp = speeds(results)
    print(f"speed per process: cyclic {sp['cyclic'] / 1e6:.2f} M particle-steps/s, preparation "
          f"{sp['prep'] / 1e6:.2f} M, dt {sp['dt_s']:.3g} s")
    top = max(mean)
    project(sp, mean[top] / base if base else 1.0, top)


if __name__ == "__main__":
    main()
