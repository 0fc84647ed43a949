"""The one executor of many DEM runs: results in the order submitted whatever the order they end in,
the first error raised, and a calibration step on 1 and on 2 worker processes with the same results."""

from __future__ import annotations

import time

import pandas as pd
import pytest
from click.testing import CliRunner

from liqdem.cli import main
from liqdem.executor import ExecutorError, ProcessExecutor, SerialExecutor, make_executor, run_all


def _slow_square(x: int, delay: float) -> int:
    time.sleep(delay)
    return x * x


def _fails_on(x: int, bad: int) -> int:
    if x == bad:
        raise ValueError(f"run {x} failed")
    return x


def test_results_come_in_the_order_submitted():
    ex = ProcessExecutor(2)
    try:
        # the first run ends last
        assert run_all(ex, _slow_square, [(3, 1.0), (4, 0.0), (5, 0.0)]) == [9, 16, 25]
    finally:
        ex.close()
    assert run_all(SerialExecutor(), _slow_square, [(3, 0.0), (4, 0.0)]) == [9, 16]


@pytest.mark.parametrize("make", [SerialExecutor, lambda: ProcessExecutor(2)])
def test_the_first_error_is_raised_and_the_executor_still_works(make):
    ex = make()
    try:
        with pytest.raises(ValueError, match="run 2 failed"):
            run_all(ex, _fails_on, [(1, 2), (2, 2), (3, 2)])
        assert run_all(ex, _fails_on, [(4, 2), (5, 2)]) == [4, 5]  # the next batch runs
    finally:
        ex.close()


def test_serial_runs_stop_at_the_first_error():
    ran = []

    def note(x):
        ran.append(x)
        if x == 2:
            raise ValueError("two")
        return x

    with pytest.raises(ValueError, match="two"):
        run_all(SerialExecutor(), note, [(1,), (2,), (3,)])
    assert ran == [1, 2]


def test_make_executor():
    assert isinstance(make_executor(1), SerialExecutor)
    ex = make_executor(2)
    assert isinstance(ex, ProcessExecutor) and ex.workers == 2
    ex.close()
    assert isinstance(make_executor(8, jobs=1), SerialExecutor)  # never more workers than runs
    with pytest.raises(ExecutorError, match="--workers 0"):
        make_executor(0)


def _cli(*args):
    res = CliRunner().invoke(main, [str(a) for a in args])
    assert res.exit_code == 0, res.output
    return res.output


SMALL = ["--particles", "150", "--void-ratio-tolerance", "0.01", "--rate-factor", "10"]


@pytest.mark.slow
def test_a_calibration_is_the_same_on_one_and_two_workers(tmp_path, monkeypatch):
    monkeypatch.setenv("LIQDEM_CACHE", str(tmp_path / "cache"))
    data = tmp_path / "data"
    _cli("synth", "--level", "dem", "-o", data, *SMALL, "--seed", 11, "--set", "material.young_Pa=4.5e8",
         "--pressures", "100", "--strains", "0.1,0.2", "--cycles", 1, "--monotonic", 0.2, "--workers", 2)
    files = [data / "cyclic.csv", data / "monotonic.csv"]
    out = {}
    for workers in (1, 2):
        cal = tmp_path / f"cal{workers}"
        text = _cli("calibrate", *files, "-o", cal, *SMALL, "--specimens", 2, "--knobs", "E", "--max-evals", 3,
                    "-q", "--workers", workers)
        assert f"{workers} worker(s)" in text
        out[workers] = cal
    for name in ("steps.csv", "residuals.csv"):
        a, b = (pd.read_csv(out[w] / name) for w in (1, 2))
        pd.testing.assert_frame_equal(a, b)
    ev = [pd.read_csv(out[w] / "evaluations.csv").drop(columns=["wall_s", "batch_wall_s"]) for w in (1, 2)]
    pd.testing.assert_frame_equal(*ev)
    assert (out[1] / "calibrated.toml").read_text() == (out[2] / "calibrated.toml").read_text()


def test_workers_are_refused_where_nothing_runs_the_dem(tmp_path):
    res = CliRunner().invoke(main, ["synth", "-o", str(tmp_path / "s"), "--workers", "2"])
    assert res.exit_code == 2 and "--workers" in res.output
    assert not (tmp_path / "s").exists()
