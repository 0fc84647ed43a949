"""Cross-check liqdem against YADE: the same specimen, contact law, time step and loading.

Run by hand (YADE is not a dependency of liqdem; it must be on PATH or given by --yade)::

    python benchmarks/yade_crosscheck.py SPECIMEN --strain 0.22 [--frequency 0.0083]
        [--max-cycles N] [--monotonic 0.5 [--rate 0.0052]] [--steps N] -o OUTDIR

SPECIMEN is a finished ``liqdem sample`` run directory. The driver

1. loads the specimen with the test's material (``--friction`` or the specimen's config), as
   ``liqdem cyclic`` does, and exports it to ``OUTDIR/specimen_export.npz``: cell matrix H
   (columns are the edge vectors, as YADE's ``Cell.hSize``), positions, radii, fluctuation
   velocities, contact parameters, density, damping, time step and every touching contact with
   its history (shear force, rolling and twisting moments);
2. runs the test in liqdem (``liqdem.api.cyclic`` / ``liqdem.api.monotonic``, into
   ``OUTDIR/liqdem_cyclic`` / ``OUTDIR/liqdem_monotonic``);
3. runs the same test in YADE: ``yade -n -j1 -x benchmarks/yade_run.py EXPORT PARAMS OUTDIR/yade``;
4. prints both side by side: q(eps) over the first cycle, q_max per cycle, N_U, and the speed
   (particle-steps per second) of each code; the time series go to OUTDIR as CSV.

``--steps N`` is a speed-only run: exactly N steps of the cyclic loading in both codes, timed
without setup, and the ratio liqdem / YADE.

By default the contact history is carried over (``--history transfer``): YADE's interactions
get liqdem's shear forces and moments, so both codes start from the same mechanical state.
``--history fresh`` starts YADE's contacts with zero shear, as a plain YADE import would; the
specimen is then out of equilibrium and is first settled (``--settle servo``: PeriTriaxController
back to the specimen's isotropic pressure; ``--settle cell``: at constant cell).
Only numpy and pandas (and liqdem) are used here; yade_run.py uses YADE's own Python.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

HERE = Path(__file__).resolve().parent
YADE_SCRIPT = HERE / "yade_run.py"


# --- liqdem side ---------------------------------------------------------------------------

def liqdem_config(specimen: Path, args):
    """The configuration ``liqdem cyclic SPECIMEN ...`` would use, with the options given."""
    from liqdem.config import load, parse_set
    from liqdem.store import RunDir

    base = RunDir(specimen).read().get("config", {})
    overrides = parse_set(args.set)
    if args.strain is not None:
        overrides["cyclic.strain_pct"] = args.strain
    if args.frequency is not None:
        overrides["cyclic.frequency_Hz"] = args.frequency
    if args.max_cycles is not None:
        overrides["cyclic.max_cycles"] = args.max_cycles
    if args.friction is not None:
        overrides["material.friction_deg"] = args.friction
    if args.monotonic is not None:
        overrides["monotonic.strain_pct"] = args.monotonic
        overrides["monotonic.drained"] = False
    if args.rate is not None:
        overrides["monotonic.rate_pct_s"] = args.rate
    cfg = load(None, overrides, base=base)
    # keep every recorded state of a cycle in timeseries.csv (the comparison needs them)
    return cfg.replace("cyclic", timeseries_per_cycle=cfg.cyclic.samples_per_cycle)


def touching_contacts(system):
    """Contacts with overlap > 0 in the wrapped frame (s in [0, 1)) with their history rows."""
    p = system.pairs
    n = p.count
    pi, pj = p.pi[:n].astype(np.int64), p.pj[:n].astype(np.int64)
    floor = np.floor(system.s).astype(np.int64)
    s = system.s - floor
    shift = p.shift[:n].astype(np.int64) + floor[pj] - floor[pi]
    d = (s[pj] + shift - s[pi]) @ system.H.T
    dist = np.linalg.norm(d, axis=1)
    overlap = system.r[pi] + system.r[pj] - dist
    keep = overlap > 0.0
    return {
        "c_i": pi[keep], "c_j": pj[keep], "c_shift": shift[keep],
        "c_hist": p.hist[:n][keep].copy(), "c_normal": d[keep] / dist[keep, None],
        "c_overlap": overlap[keep],
    }


def export_specimen(system, path: Path) -> dict:
    """Write what YADE needs to rebuild the specimen exactly; return liqdem's initial state."""
    from liqdem.dem.contact import (
        M_ALPHA_R,
        M_ALPHA_TW,
        M_ETA_R,
        M_ETA_TW,
        M_NU,
        M_ROLLING,
        M_TAN_PHI,
        M_TWISTING,
        M_YOUNG,
    )

    m = system.mat
    np.savez(
        path, H=system.H, x=system.positions, radii=system.r, u=system.u, w=system.w,
        young=m[M_YOUNG], nu=m[M_NU], alpha_r=m[M_ALPHA_R], alpha_tw=m[M_ALPHA_TW],
        friction_deg=math.degrees(math.atan(m[M_TAN_PHI])), eta_r=m[M_ETA_R],
        eta_tw=m[M_ETA_TW], rolling=m[M_ROLLING], twisting=m[M_TWISTING],
        density=system.density, damping=system.damping, dt=system.dt,
        **touching_contacts(system),
    )
    meas = system.measure()
    sig = np.diag(meas["stress"]) / 1e3
    return {"p_kPa": float(sig.mean()), "q_kPa": float(sig[2] - 0.5 * (sig[0] + sig[1])),
            "sigma_kPa": sig.tolist(), "unbalanced": meas["unbalanced"],
            "contacts": meas["contacts"], "coordination": meas["coordination"],
            "void_ratio": meas["void_ratio"]}


def warm_up(specimen: Path, cfg) -> None:
    """Load the compiled kernels (numba cache) outside any timed region."""
    from liqdem.api import load_specimen
    from liqdem.protocols.triaxial import CyclicTest

    system, _ = load_specimen(specimen, cfg)
    test = CyclicTest(system, cfg.cyclic.strain_pct, cfg.cyclic.frequency_Hz, 1)
    system.run(10, test.controller(), sample_every=test.sample_every)


def liqdem_speed(specimen: Path, cfg, steps: int) -> dict:
    """Exactly ``steps`` steps of the cyclic loading, recording as the test does; timed."""
    from liqdem.api import load_specimen
    from liqdem.protocols.triaxial import CyclicTest

    system, _ = load_specimen(specimen, cfg)
    test = CyclicTest(system, cfg.cyclic.strain_pct, cfg.cyclic.frequency_Hz,
                      cfg.cyclic.max_cycles, samples_per_cycle=cfg.cyclic.samples_per_cycle)
    ctrl = test.controller()
    t = time.perf_counter()
    rows = system.run(steps, ctrl, sample_every=test.sample_every)
    wall = time.perf_counter() - t
    obs = test.observe(rows)  # time since the start of the test, as in YADE's table
    return {"steps": steps, "wall_s": wall, "particles": system.n, "timeseries": obs}


# --- YADE side -----------------------------------------------------------------------------

def run_yade(yade: str, export: Path, params: dict, outdir: Path, threads: int) -> dict:
    outdir.mkdir(parents=True, exist_ok=True)
    pfile = outdir / "params.json"
    pfile.write_text(json.dumps(params, indent=2))
    cmd = [yade, "-n", f"-j{threads}", "-x", str(YADE_SCRIPT), str(export), str(pfile),
           str(outdir)]
    print(f"# running: {' '.join(cmd)}", file=sys.stderr, flush=True)
    with open(outdir / "yade.log", "w") as log:
        proc = subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT)
    summary = outdir / "yade_summary.json"
    if proc.returncode != 0 or not summary.exists():
        tail = (outdir / "yade.log").read_text()[-3000:]
        raise SystemExit(f"YADE failed (exit {proc.returncode}); end of {outdir / 'yade.log'}:\n"
                         f"{tail}")
    return json.loads(summary.read_text())


def yade_params(args, cfg, mode: str, system) -> dict:
    from liqdem.api import specimen_d50

    d50 = specimen_d50(system)
    p0 = cfg.sample.pressure_kPa * 1e3
    return {
        "mode": mode, "history": args.history, "settle": args.settle,
        "settle_max_steps": args.settle_steps,
        "settle_max_strain_rate": cfg.numerics.quasi_static_inertial_number
        / (d50 * math.sqrt(system.density / p0)),
        "p0_Pa": p0, "unbalanced_tolerance": cfg.numerics.unbalanced_tolerance,
        "stress_tolerance": cfg.numerics.stress_tolerance,
        "strain_pct": cfg.cyclic.strain_pct, "frequency_Hz": cfg.cyclic.frequency_Hz,
        "max_cycles": cfg.cyclic.max_cycles, "delta_f": cfg.cyclic.delta_f,
        "samples_per_cycle": cfg.cyclic.samples_per_cycle,
        "monotonic_pct": cfg.monotonic.strain_pct, "rate_pct_s": cfg.monotonic.rate_pct_s,
        "samples": cfg.monotonic.samples, "steps": args.steps,
    }


# --- report --------------------------------------------------------------------------------

def rate(steps, particles, wall):
    return steps * particles / wall if wall else float("nan")


def print_state(liq: dict, yade: dict) -> None:
    print("\nstate at the start of the test            liqdem        YADE")
    for key, label in (("p_kPa", "p (kPa)"), ("q_kPa", "q (kPa)"),
                       ("unbalanced", "unbalanced force"), ("contacts", "contacts"),
                       ("coordination", "coordination"), ("void_ratio", "void ratio")):
        print(f"  {label:<38}{liq[key]:>10.5g}  {yade[key]:>10.5g}")


def with_initial(liq: pd.DataFrame, liq0: dict) -> pd.DataFrame:
    """liqdem's table with its state at the start of the test as the first row.

    liqdem's tables start with that state already; the row is taken from the exported state so
    that both codes' first rows are the same instant.
    """
    start = pd.DataFrame({"t_s": [0.0], "eps_zz_pct": [0.0], "q_kPa": [liq0["q_kPa"]],
                          "p_kPa": [liq0["p_kPa"]]})
    return pd.concat([start, liq[liq["t_s"] > 0]], ignore_index=True)


def first_cycle_table(liq: pd.DataFrame, yad: pd.DataFrame, period: float,
                      points: int = 20) -> pd.DataFrame:
    """q of both codes interpolated at ``points`` + 1 instants of the first cycle (time from the
    start of the test in both tables)."""
    t = np.linspace(0.0, period, points + 1)
    tl = liq["t_s"].to_numpy()
    return pd.DataFrame({
        "t_over_T": t / period,
        "eps_zz_pct_liqdem": np.interp(t, tl, liq["eps_zz_pct"]),
        "eps_zz_pct_yade": np.interp(t, yad["t_s"], yad["eps_zz_pct"]),
        "q_kPa_liqdem": np.interp(t, tl, liq["q_kPa"]),
        "q_kPa_yade": np.interp(t, yad["t_s"], yad["q_kPa"]),
        "p_kPa_liqdem": np.interp(t, tl, liq["p_kPa"]),
        "p_kPa_yade": np.interp(t, yad["t_s"], yad["p_kPa"]),
    })


def print_table(df: pd.DataFrame, title: str) -> None:
    print(f"\n{title}")
    print(df.to_string(index=False, float_format=lambda v: f"{v:.4g}"))


def liqdem_threads(cfg) -> str:
    if not cfg.numerics.parallel:
        return "serial"
    import numba

    return f"{numba.get_num_threads()} threads"


def print_speed(liq: dict, yade: dict, cfg, yade_threads: int) -> None:
    rl = rate(liq["steps"], liq["particles"], liq["wall_s"])
    ry = rate(yade["steps"], yade["particles"], yade["wall_s"])
    lab_l = f"liqdem ({liqdem_threads(cfg)})"
    lab_y = f"YADE (-j{yade_threads}, O.run)"
    print(f"\n{'speed':<24}{'steps':>10}  {'particles':>10}  {'wall (s)':>9}  "
          f"{'particle-steps/s':>17}")
    for lab, d, r in ((lab_l, liq, rl), (lab_y, yade, ry)):
        print(f"  {lab:<22}{d['steps']:>10d}  {d['particles']:>10d}  {d['wall_s']:>9.2f}  "
              f"{r:>17,.0f}")
    print(f"  ratio liqdem / YADE: {rl / ry:.2f}")


# --- modes ---------------------------------------------------------------------------------

def do_cyclic(args, specimen, cfg, system, liq0, export, out):
    from liqdem import api
    from liqdem.store import RunDir

    print(f"# liqdem cyclic test ({cfg.cyclic.strain_pct:g} %, {cfg.cyclic.frequency_Hz:g} Hz, "
          f"at most {cfg.cyclic.max_cycles} cycles)", file=sys.stderr, flush=True)
    run = api.cyclic(cfg, specimen, out / "liqdem_cyclic", force=True)
    summ = RunDir(run.path).read()["summary"]
    liq_ts = pd.read_csv(run.path / "timeseries.csv")  # time from the start of the test
    liq_cy = pd.read_csv(run.path / "cycles.csv")
    print("# YADE cyclic test", file=sys.stderr, flush=True)
    ys = run_yade(args.yade, export, yade_params(args, cfg, "cyclic", system), out / "yade_cyclic",
                  args.threads)
    y_ts = pd.read_csv(out / "yade_cyclic" / "yade_timeseries.csv")
    y_cy = pd.read_csv(out / "yade_cyclic" / "yade_cycles.csv")
    liq_ts.to_csv(out / "liqdem_timeseries.csv", index=False)
    y_ts.to_csv(out / "yade_timeseries.csv", index=False)

    print_state(liq0, ys["before_test"])
    period = 1.0 / cfg.cyclic.frequency_Hz
    first = first_cycle_table(with_initial(liq_ts, liq0), y_ts, period)
    first.to_csv(out / "first_cycle.csv", index=False)
    print_table(first[["t_over_T", "eps_zz_pct_liqdem", "q_kPa_liqdem", "q_kPa_yade",
                       "p_kPa_liqdem", "p_kPa_yade"]],
                "first cycle: q and p (kPa) at the same instants (eps_zz in %)")
    ncy = max(len(liq_cy), len(y_cy))
    cmp = pd.DataFrame({"cycle": np.arange(1, ncy + 1)})
    for name, cy in (("liqdem", liq_cy), ("yade", y_cy)):
        for col in ("q_max_kPa", "q_min_kPa", "q_max_ratio", "p_end_kPa"):
            cmp[f"{col}_{name}"] = pd.Series(cy[col].to_numpy())
    cmp.to_csv(out / "cycles.csv", index=False)
    print_table(cmp[["cycle", "q_max_kPa_liqdem", "q_max_kPa_yade", "q_max_ratio_liqdem",
                     "q_max_ratio_yade", "q_min_kPa_liqdem", "q_min_kPa_yade",
                     "p_end_kPa_liqdem", "p_end_kPa_yade"]], "per cycle")
    print(f"\nN_U (q_max <= {cfg.cyclic.delta_f:g} q_max,1): liqdem {summ['N_U']}, "
          f"YADE {ys['N_U']}  (cycles run: {summ['cycles_run']} / {ys['cycles_run']})")
    print_speed({"steps": int(summ["steps"]), "particles": int(summ["particles"]),
                 "wall_s": float(summ["wall_s"])}, ys, cfg, args.threads)


def do_monotonic(args, specimen, cfg, system, liq0, export, out):
    from liqdem import api
    from liqdem.store import RunDir

    mc = cfg.monotonic
    print(f"# liqdem monotonic test (undrained, to {mc.strain_pct:g} % at {mc.rate_pct_s:g} %/s)",
          file=sys.stderr, flush=True)
    run = api.monotonic(cfg, specimen, out / "liqdem_monotonic", force=True)
    summ = RunDir(run.path).read()["summary"]
    liq_ts = pd.read_csv(run.path / "timeseries.csv")  # time from the start of the test
    print("# YADE monotonic test", file=sys.stderr, flush=True)
    ys = run_yade(args.yade, export, yade_params(args, cfg, "monotonic", system),
                  out / "yade_monotonic", args.threads)
    y_ts = pd.read_csv(out / "yade_monotonic" / "yade_timeseries.csv")
    liq_ts.to_csv(out / "liqdem_monotonic_timeseries.csv", index=False)
    y_ts.to_csv(out / "yade_monotonic_timeseries.csv", index=False)
    print_state(liq0, ys["before_test"])
    eps = np.linspace(0.0, mc.strain_pct, 21)
    liq_ts = with_initial(liq_ts, liq0)
    tab = pd.DataFrame({
        "eps_zz_pct": eps,
        "q_kPa_liqdem": np.interp(eps, liq_ts["eps_zz_pct"], liq_ts["q_kPa"]),
        "q_kPa_yade": np.interp(eps, y_ts["eps_zz_pct"], y_ts["q_kPa"]),
        "p_kPa_liqdem": np.interp(eps, liq_ts["eps_zz_pct"], liq_ts["p_kPa"]),
        "p_kPa_yade": np.interp(eps, y_ts["eps_zz_pct"], y_ts["p_kPa"]),
    })
    tab.to_csv(out / "monotonic.csv", index=False)
    print_table(tab, "monotonic undrained compression: q(eps), p(eps) (kPa)")
    # the steps of the test itself (the summary's "steps" is liqdem's clock, which goes on from
    # the specimen's preparation): MonotonicTest.run makes exactly this many
    steps = int(math.ceil((mc.strain_pct / 100.0) / (mc.rate_pct_s / 100.0) / system.dt))
    print_speed({"steps": steps, "particles": system.n, "wall_s": float(summ["wall_s"])}, ys,
                cfg, args.threads)


def do_speed(args, specimen, cfg, system, export, out):
    print(f"# speed: {args.steps} steps of the cyclic loading in each code", file=sys.stderr,
          flush=True)
    liq = liqdem_speed(specimen, cfg, args.steps)
    liq.pop("timeseries").to_csv(out / "liqdem_speed_timeseries.csv", index=False)
    ys = run_yade(args.yade, export, yade_params(args, cfg, "cyclic", system),
                  out / "yade_speed", args.threads)
    print(f"\n{system.n} particles, dt {system.dt:.4g} s, {cfg.cyclic.strain_pct:g} % at "
          f"{cfg.cyclic.frequency_Hz:g} Hz")
    print_speed(liq, ys, cfg, args.threads)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("specimen", type=Path, help="a finished `liqdem sample` run directory")
    ap.add_argument("--strain", type=float, help="cyclic axial strain amplitude, percent")
    ap.add_argument("--frequency", type=float, help="loading frequency, Hz [specimen config]")
    ap.add_argument("--max-cycles", type=int, help="cycle cap [specimen config]")
    ap.add_argument("--friction", type=float, help="test friction angle, degrees [specimen's]")
    ap.add_argument("--monotonic", type=float, metavar="PCT",
                    help="also (or only, without --strain) run an undrained monotonic "
                         "compression to PCT percent axial strain")
    ap.add_argument("--rate", type=float, help="monotonic strain rate, percent/s [0.0052]")
    ap.add_argument("--steps", type=int, help="speed only: exactly N steps of cyclic loading")
    ap.add_argument("--history", choices=("transfer", "fresh"), default="transfer",
                    help="carry liqdem's contact history into YADE, or start with zero shear "
                         "[transfer]")
    ap.add_argument("--settle", choices=("none", "cell", "servo"),
                    help="YADE equilibration before the test [none with transfer, servo "
                         "with fresh]")
    ap.add_argument("--settle-steps", type=int, default=200_000,
                    help="cap on the settling steps [200000]")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="override a liqdem configuration key, as `liqdem cyclic --set` "
                         "(e.g. numerics.parallel=true)")
    ap.add_argument("--yade", default="yade", help="YADE executable [yade]")
    ap.add_argument("--threads", type=int, default=1, help="YADE threads (-j) [1]")
    ap.add_argument("-o", "--output", type=Path, required=True, help="output directory")
    args = ap.parse_args(argv)
    if args.settle is None:
        args.settle = "none" if args.history == "transfer" else "servo"
    if args.strain is None and args.monotonic is None and args.steps is None:
        ap.error("give --strain (cyclic), --monotonic PCT, or --steps N")
    if args.steps is not None and args.steps < 1:
        ap.error("--steps N: N must be at least 1")
    if shutil.which(args.yade) is None:
        ap.error(f"--yade {args.yade}: not found")

    from liqdem.api import load_specimen

    specimen = args.specimen
    cfg = liqdem_config(specimen, args)
    out = args.output
    out.mkdir(parents=True, exist_ok=True)
    system, _ = load_specimen(specimen, cfg)
    export = out / "specimen_export.npz"
    liq0 = export_specimen(system, export)
    (out / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2))
    print(f"liqdem / YADE cross-check: {specimen} ({system.n} particles, dt {system.dt:.4g} s, "
          f"friction {cfg.material.friction_deg:g} deg, contact history: {args.history}, "
          f"YADE settling: {args.settle})")
    warm_up(specimen, cfg)
    if args.steps:
        do_speed(args, specimen, cfg, system, export, out)
        return
    if args.strain is not None:
        do_cyclic(args, specimen, cfg, system, liq0, export, out)
    if args.monotonic is not None:
        do_monotonic(args, specimen, cfg, system, liq0, export, out)


if __name__ == "__main__":
    main()
