"""Measured triaxial extension curves in a DEM calibration: the plan runs a drained DEM extension
(monotonic.extension) at the curve's e0, the backbone points at the measured (negative) strains, q < 0
on both sides and its error the ln ratio of the magnitudes; a compression's DEM test is as before. One
real tiny extension run (150 particles) observed by the evaluator, and a DEM-level compare of one."""

from __future__ import annotations

import io
import math

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from helpers import assert_one_error_line

from liqdem import calibration as K
from liqdem import measurements as M
from liqdem.calibration.evaluator import Evaluator
from liqdem.calibration.plan import interp_curve
from liqdem.cli import main
from liqdem.config import Config

DEM = ["--particles", "150", "--rate-factor", "10"]


def _extension_curve(path, bottom=-0.3, q_sign=-1.0):
    """A drained extension curve at 100 kPa (e0 0.62) to ``bottom`` % with q of sign ``q_sign``."""
    e = np.linspace(0.0, bottom, 31)
    q = q_sign * 80.0 * (-e) / (0.05 - e)
    pd.DataFrame({"test_id": "E1", "e0": 0.62, "p0_kPa": 100.0, "eps_zz_pct": e, "q_kPa": q,
                  "eps_v_pct": 0.2 * e}).to_csv(path, index=False)
    return path


def test_extension_curves_are_drained_dem_extensions_at_their_e0(tmp_path):
    meas = M.load(["builtin:leap2015:test_id=TE-*"])
    plan, notes = K.plan_of(meas, K.Settings(particles=300), 100.0)
    assert len(plan) == 4 and sum("drained" in n for n in notes) == 4
    for t in plan:
        eps = meas.backbones[t.test_id]["eps_zz_pct"].to_numpy()
        assert t.kind == "monotonic" and t.extension and t.drained and t.sign == -1.0
        assert t.void_ratio == float(t.test_id.split("-")[1].removeprefix("e"))
        assert t.strain_pct == pytest.approx(-eps.min()) and t.label.startswith("-")
        assert t.points == pytest.approx(tuple(f * eps.min() for f in K.BACKBONE_FRACTIONS))
        assert all(x < 0 for x in t.points) and np.all(np.diff(t.points) < 0)
    obs = K.measured_observables(meas, plan)
    assert len(obs) == 4 * len(K.BACKBONE_FRACTIONS) and (obs["measured"] < 0).all() and (obs["x"] < 0).all()
    ev = Evaluator(tmp_path, Config().to_dict(), K.Settings(particles=300), plan)
    t = next(t for t in plan if t.test_id == "TE-e0.724-200")
    cfg = ev.test_config({}, t, 1)
    assert cfg.monotonic.extension and cfg.monotonic.drained and cfg.monotonic.strain_pct == pytest.approx(15.001)
    assert cfg.sample.void_ratio == 0.724 and cfg.sample.pressure_kPa == pytest.approx(t.p0_kPa)


def test_a_compression_test_is_configured_as_before(tmp_path):
    """A compression's DEM test: the base's monotonic section with only its strain, drainage and rate
    set (monotonic.extension stays the base's), so that its run key is what it was."""
    meas = M.load(["builtin:leap2015:test_id=TC-e0.604-200"])
    (t,), _ = K.plan_of(meas, K.Settings(particles=300), 100.0)
    assert not t.extension and t.sign == 1.0 and all(x > 0 for x in t.points)
    base = Config().to_dict()
    cfg = Evaluator(tmp_path, base, K.Settings(particles=300, rate_factor=10.0), [t]).test_config({}, t, 1)
    rate = base["monotonic"]["rate_pct_s"] * 10
    want = dict(base["monotonic"], strain_pct=t.strain_pct, drained=True, rate_pct_s=rate)
    assert cfg.to_dict()["monotonic"] == want and not cfg.monotonic.extension


def test_extension_residuals_are_ln_ratios_of_magnitudes():
    t = K.PlanTest("E", "monotonic", 100.0, 1.0, 0, (-0.5, -1.0), drained=True, extension=True)
    rows = Evaluator._point_rows(t, [{"backbone": [-40.0, -90.0]}, {"backbone": [-90.0, -40.0]}])
    assert [r["model"] for r in rows] == pytest.approx([-60.0, -60.0])  # the geometric mean, signed
    measured = pd.DataFrame({"test_id": "E", "observable": "q_backbone_kPa", "x": [-0.5, -1.0],
                             "measured": [-120.0, -30.0]})
    res = K.residuals(measured, pd.DataFrame(rows))
    assert res["error"].to_numpy() == pytest.approx([math.log(2.0), math.log(0.5)])


@pytest.mark.parametrize("bottom, q_sign, words", [
    (-0.3, 1.0, ["measured q_backbone_kPa at -0.006 %", "extension", "allowed < 0"]),
    (None, -1.0, ["its strain falls, to eps_zz_pct 1", "allowed a falling curve that reaches a strain < 0"]),
])
def test_an_extension_curve_the_dem_cannot_match_is_bad_input(tmp_path, bottom, q_sign, words):
    path = tmp_path / "ext.csv"
    if bottom is None:  # falling, but at positive strains (an unloading)
        pd.DataFrame({"eps_zz_pct": [5.0, 3.0, 1.0], "q_kPa": [-10.0, -20.0, -30.0]}).to_csv(path, index=False)
    else:
        _extension_curve(path, bottom, q_sign)
    out = tmp_path / "cal"
    assert_one_error_line(CliRunner().invoke(main, ["calibrate", str(path), "-o", str(out)]), *words)
    assert not out.exists()


@pytest.fixture(scope="module")
def calibration(tmp_path_factory):
    """A tiny calibration (E only, 2 evaluations) to a drained compression curve, its specimens in a
    cache of its own."""
    with pytest.MonkeyPatch.context() as mp:
        root = tmp_path_factory.mktemp("extension")
        mp.setenv("LIQDEM_CACHE", str(root / "cache"))
        e = np.linspace(0, 0.3, 31)
        pd.DataFrame({"test_id": "C1", "eps_zz_pct": e, "q_kPa": 200 * e / (0.1 + e), "eps_v_pct": 0.1 * e,
                      "p0_kPa": 100.0}).to_csv(root / "compression.csv", index=False)
        res = CliRunner().invoke(main, ["calibrate", str(root / "compression.csv"), "-o", str(root / "cal"), *DEM,
                                        "--knobs", "E", "--max-evals", "2", "-q"])
        assert res.exit_code == 0, res.output
        yield root


def test_a_dem_extension_run_gives_backbone_q_of_the_measured_sign(calibration, tmp_path):
    """A real drained extension of 150 particles to -0.3 %: q < 0 at every point, its magnitude
    growing with the strain (hardening), and the run an extension at the curve's e0."""
    meas = M.load([_extension_curve(tmp_path / "ext.csv")])
    plan, _ = K.plan_of(meas, K.Settings(particles=150), 100.0)
    ev = Evaluator(tmp_path / "ev", Config().to_dict(), K.Settings(particles=150), plan)
    model = ev.observe({})
    q = model["model"].to_numpy()
    assert (model["x"] < 0).all() and (q < 0).all() and abs(q[-1]) > abs(q[0])
    (run,) = (tmp_path / "ev" / "runs").iterdir()
    assert "ext0.3pct" in run.name
    ts = pd.read_csv(run / "timeseries.csv")
    assert ts["eps_zz_pct"].min() == pytest.approx(-0.3, rel=0.01) and (ts["q_kPa"].iloc[1:] < 0).all()
    assert (ts[["sxx_kPa", "syy_kPa"]].iloc[-1] / 100.0).to_numpy() == pytest.approx([1.0, 1.0], abs=0.05)  # drained
    res = K.residuals(K.measured_observables(meas, plan), model)
    assert np.isfinite(res["error"]).all() and len(res) == len(K.BACKBONE_FRACTIONS)


def test_dem_compare_of_an_extension_curve(calibration, tmp_path):
    """liqdem compare CALIBRATION with an extension curve: every point compared (x, measured and model
    < 0) and the figure drawn."""
    curve = _extension_curve(tmp_path / "ext.csv")
    res = CliRunner().invoke(main, ["compare", str(calibration / "cal"), str(curve), "--per-test", "--format", "csv",
                                    "--figures", str(tmp_path / "fig")])
    assert res.exit_code == 0, res.output
    table = pd.read_csv(io.StringIO(res.stdout))
    assert len(table) == len(K.BACKBONE_FRACTIONS) and (table["observable"] == "q_backbone_kPa").all()
    assert (table["x"] < 0).all() and (table["measured"] < 0).all() and (table["model"] < 0).all()
    assert np.isfinite(table["error"]).all()
    assert (tmp_path / "fig" / "dem_compare.png").stat().st_size > 0


def test_dem_compare_intervals_follow_the_calibrations_covariance(calibration, tmp_path):
    """compare --intervals: each backbone point's se is |d ln q / d ln E| times the calibration's se of
    ln E (its recorded covariance, one knob), d ln q / d ln E from the run at E e^0.1 on the same
    specimen; the interval holds the model."""
    import tomllib

    cal = calibration / "cal"
    cov = tomllib.loads((cal / "run.toml").read_text())["calibration"]["covariance"]
    assert cov["knobs"] == ["E"] and cov["matrix"][0][0] > 0
    res = CliRunner().invoke(main, ["compare", str(cal), str(calibration / "compression.csv"), "--per-test",
                                    "--intervals", "--format", "csv", "--no-figures"])
    assert res.exit_code == 0, res.output
    table = pd.read_csv(io.StringIO(res.stdout))
    assert (table["model_lo"] < table["model"]).all() and (table["model"] < table["model_hi"]).all()
    evaluations = pd.read_csv(cal / "evaluations.csv")
    (run,) = evaluations.loc[evaluations["purpose"] == "interval E", "run_dir"]
    shifted = pd.read_csv(cal / run / "timeseries.csv")
    points = table["x"].to_numpy(float)
    q1 = interp_curve(points, shifted["eps_zz_pct"].to_numpy(float), shifted["q_kPa"].to_numpy(float))
    slope = np.abs(np.log(q1 / table["model"].to_numpy(float))) / 0.1
    assert table["se_model"].to_numpy() == pytest.approx(slope * math.sqrt(cov["matrix"][0][0]), rel=1e-6)


def test_compare_intervals_need_a_calibration_with_a_finite_covariance(calibration, tmp_path):
    import shutil

    import tomli_w
    import tomllib

    res = CliRunner().invoke(main, ["compare", "builtin:table7", "builtin:paper", "--intervals", "--no-figures"])
    assert_one_error_line(res, "--intervals", "calibration folder")
    for name, cov, words in (("none", None, "records no covariance"),
                             ("nan", {"knobs": ["E"], "matrix": [[float("nan")]]}, "is not finite")):
        cal = tmp_path / name
        shutil.copytree(calibration / "cal", cal)
        doc = tomllib.loads((cal / "run.toml").read_text())
        doc["calibration"].pop("covariance")
        if cov is not None:
            doc["calibration"]["covariance"] = cov
        (cal / "run.toml").write_text(tomli_w.dumps(doc))
        res = CliRunner().invoke(main, ["compare", str(cal), str(calibration / "compression.csv"), "--intervals",
                                        "--no-figures"])
        assert_one_error_line(res, "--intervals", words)
