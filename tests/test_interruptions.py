"""Fault injection (issue 21): ``sample``, ``cyclic`` and ``montecarlo`` killed (SIGKILL) or interrupted
(SIGINT, a Ctrl-C) at random points, then rerun or resumed. Nothing finished is lost, the result is
bit for bit the uninterrupted run's (same machine, same code), a second writer of a run directory is
refused, and Ctrl-C ends a campaign within seconds with a summary true to its runs.

The kill points are drawn at random over each run's span (not seeded: any point must do; the point
is in the failure message), on tiny specimens (150 particles, a loose void-ratio band).
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from helpers import run_cli

from liqdem.store import RunDir

pytestmark = pytest.mark.slow

SAMPLE = ["sample", "--particles", "150", "--seed", "1", "--set", "sample.void_ratio_tolerance=0.02", "-q"]
CYCLIC = ["--frequency", "0.05", "--max-cycles", "10", "--set", "cyclic.samples_per_cycle=50",
          "--set", "cyclic.timeseries_per_cycle=10", "-q"]


liqdem = run_cli  # the command line in a process of its own


def _as_in_a_terminal() -> None:
    # SIGINT as a terminal's foreground job has it: a suite started in the background by a
    # non-interactive shell runs with SIGINT ignored (POSIX), and a child inherits that, so its
    # Ctrl-C would do nothing
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def start(*args, group=False):
    return subprocess.Popen([sys.executable, "-m", "liqdem.cli", *map(str, args)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, start_new_session=group,
                            preexec_fn=_as_in_a_terminal)


def timed(*args):
    t0 = time.perf_counter()
    res = liqdem(*args)
    assert res.returncode == 0, res.stderr
    return time.perf_counter() - t0


def same_state(a: Path, b: Path) -> None:
    with np.load(a) as za, np.load(b) as zb:
        assert sorted(za.files) == sorted(zb.files)
        for k in za.files:
            np.testing.assert_array_equal(za[k], zb[k], err_msg=k)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted specimen and cyclic test on it, with their wall times."""
    root = tmp_path_factory.mktemp("uninterrupted")
    spec, cyc = root / "specimen", root / "cyclic"
    t_sample = timed(*SAMPLE, "-o", spec)
    t_cyclic = timed("cyclic", spec, *CYCLIC, "-o", cyc)
    return {"specimen": spec, "cyclic": cyc, "t_sample": t_sample, "t_cyclic": t_cyclic}


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGINT])
def test_sample_interrupted_then_rerun(reference, tmp_path, sig):
    out = tmp_path / "s"
    at = random.uniform(0.5, reference["t_sample"])
    proc = start(*SAMPLE, "-o", out)
    time.sleep(at)
    if proc.poll() is not None:
        pytest.skip(f"the preparation ended before {at:.2f} s")
    proc.send_signal(sig)
    t0 = time.perf_counter()
    proc.communicate(timeout=60)
    assert time.perf_counter() - t0 < 10, f"{sig.name} at {at:.2f} s: took long to stop"
    if RunDir(out).exists() and RunDir(out).status == "complete":  # it had finished, all but its exit
        res = liqdem(*SAMPLE, "-o", out, "--format", "csv")
        assert res.returncode == 2 and "already holds a complete sample run" in res.stderr, res.stderr
    elif RunDir(out).exists():  # never a half-written run marked done
        doc = RunDir(out).read()
        assert doc["status"] in ("running", "interrupted"), (at, doc["status"])
        again = liqdem(*SAMPLE, "-o", out)  # told what it holds, not replaced unasked
        assert again.returncode == 2 and "interrupted sample run" in again.stderr, (at, again.stderr)
        res = liqdem(*SAMPLE, "-o", out, "--force")
        assert res.returncode == 0, (at, res.stderr)
    else:  # killed before its run directory was made: nothing there
        assert not out.exists() or not any(out.iterdir()) or list(out.iterdir()) == [out / ".lock"], at
        res = liqdem(*SAMPLE, "-o", out)
        assert res.returncode == 0, (at, res.stderr)
    print(f"sample: {sig.name} at {at:.2f} s of {reference['t_sample']:.1f} s, rerun bit for bit")
    same_state(out / "state.npz", reference["specimen"] / "state.npz")
    assert (out / "particles.csv").read_bytes() == (reference["specimen"] / "particles.csv").read_bytes()


def _finished_cycles_kept(out: Path, ref: Path) -> int:
    """The cycles a killed run has written are the uninterrupted run's first ones; their count."""
    if not (out / "cycles.csv").exists():
        return 0
    got, want = pd.read_csv(out / "cycles.csv"), pd.read_csv(ref / "cycles.csv")
    # delta_s comes at the end; one cycle of q_max_ratio 1 reads back as an integer
    pd.testing.assert_frame_equal(got, want.iloc[: len(got)][list(got.columns)], check_dtype=False)
    return len(got)


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGINT])
def test_cyclic_interrupted_and_resumed(reference, tmp_path, sig):
    """Three interruptions at random points of one test, each followed by --resume (or a rerun when
    none had started), then the last resume to the end: the uninterrupted test bit for bit."""
    spec, ref, out = reference["specimen"], reference["cyclic"], tmp_path / "c"
    points, kept = [], []
    for _ in range(3):
        resumable = RunDir(out).exists()
        args = ("cyclic", "--resume", out, "-q") if resumable else ("cyclic", spec, *CYCLIC, "-o", out)
        at = random.uniform(0.3, reference["t_cyclic"])
        proc = start(*args)
        time.sleep(at)
        if proc.poll() is not None:
            break
        proc.send_signal(sig)
        proc.communicate(timeout=60)
        points.append(round(at, 2))
        if RunDir(out).exists() and RunDir(out).status == "complete":  # it had finished, all but its exit
            break
        if RunDir(out).exists():
            doc = RunDir(out).read()
            assert doc["status"] in ("running", "interrupted"), (points, doc["status"])
            n = _finished_cycles_kept(out, ref)
            assert n >= (kept[-1] if kept else 0), points  # nothing finished lost
            assert doc.get("cycles_done", 0) <= n
            kept.append(n)
            refused = liqdem("cyclic", spec, *CYCLIC, "-o", out)  # the message says how to continue
            assert refused.returncode == 2 and f"liqdem cyclic --resume {out}" in refused.stderr, refused.stderr
    res = liqdem("cyclic", "--resume", out, "-q") if RunDir(out).exists() and RunDir(out).status != "complete" \
        else (liqdem("cyclic", spec, *CYCLIC, "-o", out) if not RunDir(out).exists() else None)
    if res is not None:
        assert res.returncode == 0, (points, res.stderr)
    assert RunDir(out).read()["status"] == "complete"
    for table in ("cycles.csv", "timeseries.csv"):
        pd.testing.assert_frame_equal(pd.read_csv(out / table), pd.read_csv(ref / table), obj=f"{table} {points}")
    same_state(out / "state.npz", ref / "state.npz")
    assert not (out / "checkpoint.npz").exists()
    print(f"cyclic: {sig.name} at {points} s (of {reference['t_cyclic']:.1f} s), cycles kept {kept}, resumed bit for "
          f"bit")


def test_one_writer_per_run_directory(reference, tmp_path):
    """A second ``cyclic -o DIR`` (even with --force) or ``--resume DIR`` while the first runs is refused;
    the first runs on undisturbed (its result the uninterrupted one's)."""
    spec, out = reference["specimen"], tmp_path / "c"
    proc = start("cyclic", spec, *CYCLIC, "-o", out)
    deadline = time.time() + 120
    while not RunDir(out).exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    if proc.poll() is not None:
        pytest.skip("the test ended before a second writer could be tried")
    for args in (("cyclic", spec, *CYCLIC, "-o", out, "--force"), ("cyclic", "--resume", out, "-q")):
        res = liqdem(*args)
        if proc.poll() is not None:
            break
        assert res.returncode == 2 and f"(pid {proc.pid}) is writing" in res.stderr, res.stderr
    assert proc.wait(timeout=300) == 0
    pd.testing.assert_frame_equal(pd.read_csv(out / "cycles.csv"), pd.read_csv(reference["cyclic"] / "cycles.csv"))


# the paper's rate: a run lasts some seconds on a fast machine, longer than the interrupt's delay
TINY = """
[campaign]
name = "tiny"
pressures_kPa = [100]
strains_pct = [0.1]
specimens = 3
seed = 7
particles = 150
frequency_Hz = 0.0083
max_cycles = 6

[base.sample]
void_ratio_tolerance = 0.02

[base.cyclic]
samples_per_cycle = 50
timeseries_per_cycle = 10
"""


@pytest.mark.parametrize("to", ["group", "main"])
def test_ctrl_c_stops_a_campaign(tmp_path, to):
    """Ctrl-C (SIGINT to the whole process group, as a terminal sends it, or to the main process alone)
    while a run goes on: the campaign ends within seconds, no run starts after it, the summary says
    what each run did; a rerun finishes the campaign. (On a fast machine a tiny run takes about a
    second, so the runs that had started by the interrupt are read just before it.)"""
    path = tmp_path / "tiny.toml"
    path.write_text(textwrap.dedent(TINY))
    out = tmp_path / "mc"
    proc = start("montecarlo", path, "-o", out, "--workers", "1", "-q", group=True)
    first = None
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:
        runs = sorted((out / "runs").glob("*/run.toml")) if (out / "runs").exists() else []
        if runs:
            first = runs[0].parent
            break
        time.sleep(0.05)
    assert first is not None, proc.stderr.read() if proc.poll() is not None else "no run started"
    time.sleep(random.uniform(0.0, 3.0))
    before = {p.parent.name for p in (out / "runs").glob("*/run.toml")}
    if to == "group":
        os.killpg(proc.pid, signal.SIGINT)
    else:
        proc.send_signal(signal.SIGINT)
    t0 = time.perf_counter()
    _, err = proc.communicate(timeout=120)
    stopped = time.perf_counter() - t0
    # within seconds of the run's chunk: 16.7 s was measured once with the suite's other worker busy
    assert stopped < 30, f"took {stopped:.1f} s to stop"
    print(f"montecarlo: Ctrl-C ({to}) stopped it in {stopped:.1f} s")
    assert proc.returncode == 1 and "interrupted; rerun" in err and "Traceback" not in err, err
    summary = pd.read_csv(out / "summary.csv", dtype={"run_id": str}).set_index("run_id")
    started = {p.parent.name for p in (out / "runs").glob("*/run.toml")}
    assert started == before and first.name in started, (before, started)  # none started after the interrupt
    for rid, row in summary.iterrows():  # the summary is true to every run directory
        if rid in started:
            status = RunDir(out / "runs" / rid).read()["status"]
            assert row["status"] == ("interrupted" if status == "running" else status)
            assert row["status"] in ("interrupted", "complete")
        else:
            assert row["status"] == "pending"
    res = liqdem("montecarlo", out, "-q")
    assert res.returncode == 0, res.stderr
    assert (pd.read_csv(out / "summary.csv")["status"] == "complete").all()


# --- calibrate ------------------------------------------------------------------------------

CAL_DEM = ["--particles", "150", "--void-ratio-tolerance", "0.02", "--rate-factor", "10"]
CAL = [*CAL_DEM, "--seed", "1", "--knobs", "E", "--max-evals", "3", "-q", "--format", "csv"]


@pytest.fixture(scope="module")
def calibration(tmp_path_factory):
    """DEM-level measurements and their uninterrupted calibration, with its wall time."""
    root = tmp_path_factory.mktemp("calibration")
    data = root / "data"
    res = liqdem("synth", "--level", "dem", "-o", data, *CAL_DEM, "--seed", "2", "--set", "material.young_Pa=4.5e8",
                 "--pressures", "100", "--cycles", "1", "--monotonic", "0.2")
    assert res.returncode == 0, res.stderr
    files = [data / "cyclic.csv", data / "monotonic.csv"]
    t = timed("calibrate", *files, "-o", root / "cal", *CAL)
    return files, root / "cal", t


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGINT])
def test_calibrate_interrupted_then_rerun(calibration, tmp_path, sig):
    """The same command after a kill resumes: the DEM runs finished before it are reused, not run
    again, and the calibration ends where the uninterrupted one did."""
    files, ref, t_ref = calibration
    out = tmp_path / "cal"
    at = random.uniform(0.3, t_ref)
    proc = start("calibrate", *files, "-o", out, *CAL)
    time.sleep(at)
    if proc.poll() is not None:
        pytest.skip(f"the calibration ended before {at:.2f} s")
    proc.send_signal(sig)
    proc.communicate(timeout=60)
    done = sorted(p.parent.name for p in (out / "runs").glob("*/run.toml")
                  if RunDir(p.parent).status == "complete") if (out / "runs").is_dir() else []
    res = liqdem("calibrate", *files, "-o", out, *CAL)
    finished = RunDir(out).exists() and "holds a complete calibration" in res.stderr
    if finished:  # it had finished, all but its exit: its own records are the first run's, nothing to reuse
        assert res.returncode == 2
        done = []
    else:
        assert res.returncode == 0, (at, res.stderr)
    print(f"calibrate: {sig.name} at {at:.2f} s of {t_ref:.1f} s, {len(done)} DEM runs done before it")
    ev, want = pd.read_csv(out / "evaluations.csv"), pd.read_csv(ref / "evaluations.csv")
    for name in done:  # every run finished before the kill is in the result, and was not run again
        rows = ev.loc[ev["run_dir"] == f"runs/{name}"]
        assert len(rows) and rows["reused"].all(), (at, name)
    cols = [c for c in want.columns if c not in ("wall_s", "batch_wall_s", "reused", "particle_steps")]  # costs
    pd.testing.assert_frame_equal(ev[cols], want[cols])
    assert (out / "calibrated.toml").read_text() == (ref / "calibrated.toml").read_text()
