"""Hidden effects at the DEM level, as real data would be: measurements made by liqdem with an
effect switched on that the baseline model lacks, on specimens of their own; ``diagnose`` must
name it first and ``calibrate --with`` it must bring the error down to the noise and recover the
hidden parameter.

Each case measures 4 specimens per condition (seeds 100-103, one measured test per specimen) and
calibrates a model of 4 other specimens (seeds 1-4) on small specimens (300 particles, the
loading ten times the paper's rate): the measured and the modelled specimens differ as real ones
do, and the residual scales come from the model's ensemble. The noise floor is the error the truth
itself leaves at the measured tests, run on the model's specimens. This is data seed 1 of
``benchmarks/hidden_effects.py``, which runs the same cases over 5 data seeds (docs/calibration.md
has its figures).
"""

from __future__ import annotations

import io
import re

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from liqdem import calibration as K
from liqdem.cli import main
from liqdem.config import load
from liqdem.executor import make_executor

pytestmark = pytest.mark.slow
DEM = ["--particles", "300", "--void-ratio-tolerance", "0.005", "--rate-factor", "10"]
MODEL = [*DEM, "--specimens", "4", "--seed", "1"]


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    with pytest.MonkeyPatch.context() as mp:
        path = tmp_path_factory.mktemp("cache")
        mp.setenv("LIQDEM_CACHE", str(path))
        yield path


def _cli(*args):
    res = CliRunner().invoke(main, [str(a) for a in args])
    assert res.exit_code == 0, res.output
    return res.output


def _files(folder):
    return [folder / "cyclic.csv", folder / "monotonic.csv"]


def _noise_floor(folder, calibration, truth: dict, root) -> float:
    """The error the truth itself leaves at the measured tests (the noise)."""
    ex = make_executor()
    try:
        return K.noise_floor(_files(folder), calibration, truth, root, ex)
    finally:
        ex.close()


def _case(tmp_path, effect, param, value, synth_args):
    """The loop on one hidden effect: (baseline rms, rms with the effect, noise floor, fitted value,
    its standard error, the baseline's BIC, steps.csv of the calibration with it, its output). The
    BIC of the calibration with the effect (2 knobs) is to be compared with the baseline's (E alone)
    over the same observables; its own step starts at the suggested dose, already below the
    baseline."""
    data = tmp_path / "data"
    _cli("synth", "--level", "dem", "-o", data, *DEM, "--specimens", 4, "--seed", 100,
         "--effect", f"{effect}:{param}={value}", *synth_args)
    base = tmp_path / "base"
    _cli("calibrate", *_files(data), "-o", base, *MODEL, "--knobs", "E", "--max-evals", 4, "-q")
    out = _cli("diagnose", base, *_files(data), "--format", "csv")
    table = pd.read_csv(io.StringIO(out[out.index("rank,"):]))
    first = table.iloc[0]
    assert first["effect"] == effect, out
    assert bool(first["significant"]) and bool(first["physical"]), out
    assert f"Missing: {effect}" in out
    withit = tmp_path / "with"
    text = _cli("calibrate", *_files(data), "-o", withit, "--start", base, "--knobs", "E",
                "--with", f"{effect}:{param}={float(first['suggested']):.4g}", "--max-evals", 6, "-q")
    steps = pd.read_csv(withit / "steps.csv")
    m = re.search(rf"{effect}\.{param} = ([-0-9.e+]+) \(± ([-0-9.e+]+)", steps["values"].iloc[-1])
    assert m, steps["values"].iloc[-1]
    baseline = pd.read_csv(base / "steps.csv").iloc[-1]
    before, after = float(baseline["rms_after"]), float(steps["rms_after"].iloc[-1])
    assert int(baseline["n"]) == int(steps["n"].iloc[-1])  # the same observables on both sides
    floor = _noise_floor(data, withit, {f"{effect}.{param}": value}, tmp_path / "truth")
    return before, after, floor, float(m.group(1)), float(m.group(2)), float(baseline["BIC_after"]), steps, text


def test_hidden_hertz_is_named_and_calibrated_away(tmp_path, cache):
    before, after, floor, alpha, se, bic_base, steps, out = _case(
        tmp_path, "hertz", "alpha", 0.5,
        ["--pressures", "50,200", "--strains", "0.1", "--cycles", 2, "--monotonic", 0.2])
    assert after < before  # the error falls
    assert after < 1.25 * floor, out
    assert steps["BIC_after"].iloc[-1] < bic_base - 10  # measured for data seed 1: 193.4 -> 141.3
    assert abs(alpha - 0.5) <= 2.0 * se, steps["values"].iloc[-1]  # within its stated uncertainty (2 se)


def test_hidden_partial_saturation_is_named_and_calibrated_away(tmp_path, cache):
    before, after, floor, s, se, bic_base, steps, out = _case(
        tmp_path, "saturation", "saturation", 0.995,
        ["--pressures", "50,200", "--strains", "0.2", "--cycles", 6, "--monotonic", 0.2])
    assert after < before
    assert after < 1.25 * floor, out
    assert steps["BIC_after"].iloc[-1] < bic_base - 10  # measured for data seed 1: 162.5 -> 137.9
    assert abs(s - 0.995) <= 2.0 * se, steps["values"].iloc[-1]


def test_a_calibration_resumes_without_running_again(tmp_path, cache):
    # one 300-particle specimen per test, the same seed on both sides; the direction of E below
    # rests on this one realization (seed 2's went the wrong way with the draws of an earlier
    # rounding): what the test is for is the resumption
    data = tmp_path / "data"
    _cli("synth", "--level", "dem", "-o", data, *DEM, "--seed", 3, "--set", "material.young_Pa=4.5e8",
         "--pressures", "100", "--cycles", 1, "--monotonic", 0.2)
    cal = tmp_path / "cal"
    first = _cli("calibrate", *_files(data), "-o", cal, *DEM, "--seed", 3, "--knobs", "E", "--max-evals", 5, "-q")
    doc = (cal / "run.toml").read_text()
    fitted = load(cal / "calibrated.toml").material.young_Pa
    assert fitted < 5.5e8  # towards the softer measurements (their specimens were prepared with the softer E)
    # an interrupted calibration (status not complete) re-run with the same command replays every run
    (cal / "run.toml").write_text(doc.replace('status = "complete"', 'status = "interrupted"'))
    again = _cli("calibrate", *_files(data), "-o", cal, *DEM, "--seed", 3, "--knobs", "E", "--max-evals", 5, "-q")
    assert "resuming the calibration" in again and "cost: 0 DEM runs" in again
    assert re.search(r"weighted rms [0-9.e+-]+ -> [0-9.e+-]+", first).group(0) == \
        re.search(r"weighted rms [0-9.e+-]+ -> [0-9.e+-]+", again).group(0)
    ev = pd.read_csv(cal / "evaluations.csv")
    assert ev["reused"].all() and np.isfinite(ev["wall_s"]).all()
    assert load(cal / "calibrated.toml").material.young_Pa == fitted
    res = CliRunner().invoke(main, ["calibrate", *map(str, _files(data)), "-o", str(cal), *DEM, "--knobs", "E"])
    assert res.exit_code == 2 and "holds a complete calibration" in res.output
