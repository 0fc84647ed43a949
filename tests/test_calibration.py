"""DEM-level calibration (liqdem.calibration): knobs, the test plan, observables, residuals and
criteria by hand, and the command line's bad input. The DEM runs themselves are in
test_calibration_dem.py."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from liqdem import calibration as K
from liqdem import measurements as M
from liqdem.cli import main
from liqdem.config import load


def test_base_knobs_map_to_their_keys():
    base = load(None).to_dict()
    d = K.apply(base, {"E": 4e8, "friction": 20.0, "eta_r": 0.3})
    assert d["material"]["young_Pa"] == 4e8
    assert d["material"]["friction_deg"] == 20.0
    assert d["material"]["rolling_limit"] == 0.3 and d["material"]["rolling"] is True
    assert base["material"]["young_Pa"] == 6e8  # the base is not changed


def test_effect_knobs_go_through_the_registry():
    base = load(None).to_dict()
    d = K.apply(base, {"hertz.alpha": 0.4, "k0-fabric.k0": 0.6})
    assert d["material"]["stiffness_exponent"] == 0.4
    assert d["sample"]["k0"] == 0.6 and d["sample"]["k0_unload"] is True  # unload stays as the model has it
    assert K.knob("hertz").name == "hertz.alpha"  # an effect's first parameter
    k = K.knob("k0-fabric.k0")
    assert k.step == pytest.approx(0.1)  # 0.2 of the way from absent (1) to the typical dose (0.5)
    assert K.values_of(load(None), [K.knob("E"), K.knob("hertz.alpha")]) == {"E": 6e8, "hertz.alpha": 0.0}


def test_log_knob_units():
    k = K.knob("E")
    assert k.from_x(1.0, 6e8) == pytest.approx(6e8 * math.exp(0.1))
    assert k.to_x(6e8 * math.exp(-0.3), 6e8) == pytest.approx(-3.0)
    f = K.knob("friction")
    assert f.from_x(2.0, 17.0) == pytest.approx(19.0)


@pytest.mark.parametrize("name, words", [
    ("young", "unknown; allowed E, friction, eta_r"),
    ("pressure", "regression-level effect"),
    ("hertz.beta", "has no parameter 'beta'; it has alpha"),
])
def test_bad_knobs(name, words):
    with pytest.raises(K.CalibrationError, match=words):
        K.knob(name)


def test_knob_range_is_checked():
    with pytest.raises(K.CalibrationError, match="knob hertz.alpha = 1.5: allowed 0 .. 1"):
        K.apply(load(None).to_dict(), {"hertz.alpha": 1.5})


def test_continuous_n_u_has_the_integer_n_u_as_ceiling():
    q = [100.0, 60.0, 30.0, 14.0, 6.0]
    n = K.n_u_continuous(q, 0.1)
    assert M.liquefaction_cycle(q, 0.1) == 5
    assert n == pytest.approx(4 + (0.14 - 0.1) / (0.14 - 0.06))  # 4.5: half way from cycle 4 to 5
    assert math.ceil(n) == 5
    assert K.n_u_continuous([100.0, 50.0, 20.0], 0.1) is None
    # continuous: a q_max that creeps down towards the threshold moves N_U smoothly towards the next cycle
    ns = [K.n_u_continuous([100.0, 50.0, 10.0 + d, 5.0], 0.1) for d in (0.0, 1.0, 2.0, 3.0)]
    assert np.all(np.diff(ns) > 0) and ns[0] == pytest.approx(3.0)


def _meas(tmp_path):
    t = np.linspace(0, 3, 301)
    eps = 0.1 * np.sin(2 * np.pi * t)
    q = 50 * np.sin(2 * np.pi * t) * np.exp(-0.8 * t)
    cyc = pd.DataFrame({"test_id": "c1", "t_s": t, "eps_zz_pct": eps, "q_kPa": q, "p_kPa": 100 - 10 * t,
                        "p0_kPa": 100.0})
    cyc.to_csv(tmp_path / "cyclic.csv", index=False)
    e = np.linspace(0, 0.5, 51)
    mono = pd.DataFrame({"test_id": "m1", "eps_zz_pct": e, "q_kPa": 200 * e / (0.1 + e), "p_kPa": 99.7})
    mono.to_csv(tmp_path / "monotonic.csv", index=False)
    pd.DataFrame({"p0_kPa": [200.0], "strain_amp_pct": [0.22], "N_U": [4]}).to_csv(tmp_path / "w.csv", index=False)
    return M.load([tmp_path / "cyclic.csv", tmp_path / "monotonic.csv", tmp_path / "w.csv"])


def test_plan_of_the_measurements(tmp_path):
    meas = _meas(tmp_path)
    plan, notes = K.plan_of(meas, K.Settings(max_cycles=6, cycles_factor=2.0), 100.0)
    by = {t.test_id: t for t in plan}
    assert by["c1"].kind == "cyclic" and by["c1"].p0_kPa == 100.0 and by["c1"].strain_pct == 0.1
    assert by["c1"].cycles == 3  # not liquefied: as many cycles as the series has
    assert by["w-1"].cycles == 6 and any("capped" in n for n in notes)  # 2 x 4 = 8, capped at 6
    m = by["m1"]
    assert m.kind == "monotonic" and m.p0_kPa == 99.7 and m.strain_pct == 0.5
    assert m.points == pytest.approx(tuple(0.5 * f for f in K.BACKBONE_FRACTIONS))
    obs = K.measured_observables(meas, plan)
    assert set(obs.loc[obs["test_id"] == "c1", "observable"]) == {"q_max_1_kPa", "asymmetry_1", "secant_1_MPa"}
    assert obs.loc[obs["test_id"] == "w-1", "observable"].tolist() == ["N_U"]
    bb = obs.loc[obs["test_id"] == "m1"]
    assert bb["measured"].to_numpy() == pytest.approx(200 * bb["x"] / (0.1 + bb["x"]), rel=1e-2)  # linear between rows


def test_a_synthetic_plan_with_an_extension_reads_back_as_one(tmp_path):
    plan = K.synthetic_plan([50.0, 200.0], [0.1], 2, 0.2, 0.3)
    by = {t.test_id: t for t in plan}
    assert set(by) == {"cyc-50kPa-0.1pct", "mono-50kPa", "ext-50kPa", "cyc-200kPa-0.1pct", "mono-200kPa", "ext-200kPa"}
    ext = by["ext-200kPa"]
    assert ext.extension and ext.kind == "monotonic" and ext.strain_pct == 0.3 and ext.sign == -1.0
    assert ext.points == pytest.approx(tuple(-0.3 * f for f in K.BACKBONE_FRACTIONS))
    assert not by["mono-200kPa"].extension
    assert K.synthetic_plan([100.0], [0.1], 2, 0.2) == K.synthetic_plan([100.0], [0.1], 2, 0.2, None)
    # the curve an extension test writes (strain and q falling from 0) is planned as the same extension
    e = np.linspace(0, -0.3, 31)
    pd.DataFrame({"test_id": "ext-200kPa", "eps_zz_pct": e, "q_kPa": 150 * e / (0.1 - e), "eps_v_pct": 0.0,
                  "p_kPa": 200.0, "p0_kPa": 200.0}).to_csv(tmp_path / "monotonic.csv", index=False)
    (read,), _ = K.plan_of(M.load([tmp_path / "monotonic.csv"]), K.Settings(), 100.0)
    assert read == ext


def test_residuals_and_criteria_by_hand():
    measured = pd.DataFrame({"test_id": ["a", "a", "b"], "observable": ["N_U", "asymmetry_1", "q_backbone_kPa"],
                             "x": [0.0, 0.0, 0.1], "measured": [10.0, 0.8, 50.0]})
    model = pd.DataFrame({"test_id": ["a", "a", "b"], "observable": ["N_U", "asymmetry_1", "q_backbone_kPa"],
                          "x": [0.0, 0.0, 0.1], "model": [5.0, 0.9, 55.0], "censored": False})
    r = K.residuals(measured, model, {"N_U": 0.5})
    assert r["error"].to_numpy() == pytest.approx([math.log(2.0), -0.1, math.log(50 / 55)])
    assert r["weighted"].to_numpy() == pytest.approx([math.log(2.0) / 0.5, -0.1 / 0.05, math.log(50 / 55) / 0.05])
    c = K.criteria(r["weighted"], 2)
    import statsmodels.api as sm

    # the same likelihood as an OLS fit whose residuals these are (k = 2 parameters)
    w = r["weighted"].to_numpy()
    X = np.column_stack([np.ones(3), [0.0, 1.0, 2.0]])
    y = w + X @ [0.3, -0.2]
    ols = sm.OLS(y, X).fit()
    ssr = float(np.sum(ols.resid**2))
    ours = K.criteria(ols.resid, 2)
    assert ours["AIC"] == pytest.approx(ols.aic) and ours["BIC"] == pytest.approx(ols.bic)
    assert ours["SSR"] == pytest.approx(ssr)
    assert c["rms"] == pytest.approx(float(np.sqrt(np.mean(w**2))))


def test_paper_steps_follow_the_data():
    steps, notes = K.paper_steps({"N_U", "q_backbone_kPa"}, ["hertz.alpha"], rounds=2)
    assert [s.knobs for s in steps] == [["E", "friction"], ["eta_r"], ["E", "friction"], ["eta_r"],
                                        ["hertz.alpha", "E", "friction", "eta_r"]]
    assert steps[1].observables == ["N_U"] and notes == []
    steps, notes = K.paper_steps({"N_U"}, [])
    assert [s.knobs for s in steps] == [["eta_r"]] and "E and friction stay as given" in notes[0]


@pytest.mark.parametrize("value, words", [
    ({"particles": 10}, "--particles 10: allowed an integer >= 50"),
    ({"rate_factor": 0.0}, "--rate-factor 0.0: allowed a number > 0"),
    ({"cycles_factor": 0.5}, "--cycles-factor 0.5: allowed >= 1"),
])
def test_bad_settings(value, words):
    with pytest.raises(K.CalibrationError, match=words):
        K.Settings(**value).check()


@pytest.mark.parametrize("args, words", [
    (["--knobs", "young"], "knob 'young': unknown"),
    (["--with", "pressure"], "regression-level effect"),
    (["--with", "rolling"], "the model has it already"),
    (["--sigma", "N_U=-1"], "--sigma N_U=-1: must be > 0"),
    (["--sigma", "speed=1"], "expected OBSERVABLE=VALUE"),
    (["--particles", "10"], "--particles 10: allowed an integer >= 50"),
    (["--rounds", "0"], "--rounds 0: must be >= 1"),
])
def test_calibrate_bad_input_is_one_line_and_writes_nothing(tmp_path, args, words):
    _meas(tmp_path)
    out = tmp_path / "cal"
    res = CliRunner().invoke(main, ["calibrate", str(tmp_path / "monotonic.csv"), "-o", str(out), *args])
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:") and words in lines[0], res.output
    assert not out.exists()


def test_calibrate_needs_measurements(tmp_path):
    res = CliRunner().invoke(main, ["calibrate", "-o", str(tmp_path / "cal")])
    assert res.exit_code == 2 and "give at least one measurement file" in res.output


def test_dem_only_options_are_refused_at_the_regression_level(tmp_path):
    res = CliRunner().invoke(main, ["synth", "-o", str(tmp_path / "s"), "--particles", "300"])
    assert res.exit_code == 2 and "only with --level dem" in res.output
    res = CliRunner().invoke(main, ["synth", "-o", str(tmp_path / "s"), "--extension", "0.2"])
    assert res.exit_code == 2 and "only with --level dem" in res.output
    res = CliRunner().invoke(main, ["synth", "--level", "dem", "-o", str(tmp_path / "s"), "--extension", "0"])
    assert res.exit_code == 2 and "--extension 0: must be > 0" in res.output and not (tmp_path / "s").exists()
    res = CliRunner().invoke(main, ["diagnose", "builtin:table7", "builtin:paper", "--candidates", "hertz"])
    assert res.exit_code == 2 and "only for a calibration folder" in res.output


@pytest.mark.parametrize("args, words", [
    (["--knobs", "E", "--rounds", "2"], "--rounds 2: repeats the paper's steps"),
    (["--knobs", ","], "name at least one knob"),
    (["--with", "hertz", "--with", "hertz:alpha=0.3"], "hertz is given twice"),
    (["--seed", "-1"], "--seed -1: allowed an integer >= 0"),
])
def test_calibrate_more_bad_input(tmp_path, args, words):
    test_calibrate_bad_input_is_one_line_and_writes_nothing(tmp_path, args, words)


def test_a_curve_the_dem_cannot_match_is_bad_input(tmp_path):
    e = np.linspace(0, 0.5, 51)
    pd.DataFrame({"eps_zz_pct": e, "q_kPa": -100 * e}).to_csv(tmp_path / "ext.csv", index=False)
    out = tmp_path / "cal"
    res = CliRunner().invoke(main, ["calibrate", str(tmp_path / "ext.csv"), "-o", str(out)])
    assert res.exit_code == 2 and "measured q_backbone_kPa at 0.01 % = -1; its error is a ln ratio" in res.output
    assert not out.exists()


class _FakeEvaluator:
    """The model's backbone q proportional to E**0.5 (no DEM): enough for the least-squares steps."""

    def __init__(self):
        self.evaluations = 0
        self.settings = K.Settings()

    def observe(self, values, purpose="point", tests=None):
        self.evaluations += 1
        q = 100.0 * math.sqrt(values["E"] / 6e8)
        return pd.DataFrame({"test_id": "m", "observable": "q_backbone_kPa", "x": [0.1, 0.2], "model": [q, 2 * q],
                             "censored": False})

    def observe_many(self, points, tests=None):
        return [self.observe(v, p, tests) for v, p in points]


def test_calibrate_steps_count_each_knob_once_and_report_every_observable():
    measured = pd.DataFrame({"test_id": "m", "observable": "q_backbone_kPa", "x": [0.1, 0.2],
                             "measured": [110.0, 220.0]})
    steps = [K.Step("E", ["E"], ["q_backbone_kPa"]), K.Step("E again", ["E"], ["q_backbone_kPa"])]
    cal = K.calibrate(_FakeEvaluator(), measured, {"E": 6e8}, steps, max_evals=20)
    assert cal.values["E"] == pytest.approx(6e8 * 1.1**2, rel=1e-3)
    second = cal.steps.iloc[1]
    # the second step refits the same knob: one fitted parameter, not two
    assert second["AIC_after"] == pytest.approx(K.criteria(cal.residuals["weighted"], 1)["AIC"])
    assert cal.start["error"].to_numpy() == pytest.approx([math.log(1.1)] * 2)
    assert (cal.steps["evaluations"] >= cal.steps["nfev"]).all()


def test_ensemble_sigma_is_the_pooled_specimen_scatter():
    model = pd.DataFrame({"test_id": ["a", "b", "a", "b", "c"], "observable": ["N_U", "N_U", "q_max_1_kPa",
                                                                              "q_max_1_kPa", "asymmetry_1"],
                          "x": 0.0, "model": 1.0, "censored": False, "spread": [0.3, 0.4, 0.0, 0.001, math.nan]})
    sig = K.ensemble_sigma(model, 4)
    # pooled: sqrt((0.09 + 0.16) / 2); one measured specimen against the mean of 4: times sqrt(1 + 1/4)
    assert sig["N_U"] == pytest.approx(math.sqrt(0.125) * math.sqrt(1.25))
    assert sig["q_max_1_kPa"] == K.SIGMA_FLOOR  # no smaller than the floor
    assert "asymmetry_1" not in sig  # no spread: no estimate
    assert K.ensemble_sigma(model, 1) == {}


def test_an_ensemble_scales_the_residuals_of_a_calibration():
    class Ensemble(_FakeEvaluator):
        def __init__(self):
            super().__init__()
            self.settings = K.Settings(specimens=3)

        def observe(self, values, purpose="point", tests=None):
            return super().observe(values, purpose, tests).assign(spread=0.02)

        def observe_specimens(self, values, tests=None):
            return [super(Ensemble, self).observe(values, "specimens", tests) for _ in range(3)]

    measured = pd.DataFrame({"test_id": "m", "observable": "q_backbone_kPa", "x": [0.1, 0.2],
                             "measured": [110.0, 220.0]})
    steps = [K.Step("E", ["E"], ["q_backbone_kPa"])]
    cal = K.calibrate(Ensemble(), measured, {"E": 6e8}, steps, max_evals=20)
    scale = 0.02 * math.sqrt(1 + 1 / 3)
    assert cal.sigma["q_backbone_kPa"] == pytest.approx(scale)
    assert cal.start["weighted"].to_numpy() == pytest.approx([math.log(1.1) / scale] * 2)
    given = K.calibrate(Ensemble(), measured, {"E": 6e8}, steps, sigma={"q_backbone_kPa": 0.1}, max_evals=20)
    assert given.sigma["q_backbone_kPa"] == 0.1  # a scale given stays


class _Specimens(_FakeEvaluator):
    """k specimens whose backbone q is 100 sqrt(E / 6e8) times each one's own factor: the ensemble's
    observable is the mean of ln q."""

    def __init__(self, factors):
        super().__init__()
        self.factors = np.asarray(factors, float)
        self.settings = K.Settings(specimens=len(factors))

    def _one(self, values, f):
        q = 100.0 * math.sqrt(values["E"] / 6e8) * f
        return pd.DataFrame({"test_id": "m", "observable": "q_backbone_kPa", "x": [0.1, 0.2], "model": [q, 2 * q],
                             "censored": False, "spread": float(np.std(np.log(self.factors), ddof=1))})

    def observe(self, values, purpose="point", tests=None):
        self.evaluations += 1
        return self._one(values, float(np.exp(np.mean(np.log(self.factors)))))

    def observe_specimens(self, values, tests=None):
        return [self._one(values, f) for f in self.factors]


def test_specimen_part_of_the_uncertainty_by_hand():
    # ln q = 0.5 ln E + ln f: the fitted ln E moves by -2 ln f with the specimens' mean, so its standard
    # error over draws of k specimens is 2 sd(ln f) / sqrt(k); the residuals at the fit are zero (the
    # fit's own part is nil), and the two points of a specimen move together (not sqrt(2) smaller)
    factors = [0.95, 1.0, 1.08, 1.02]
    measured = pd.DataFrame({"test_id": "m", "observable": "q_backbone_kPa", "x": [0.1, 0.2],
                             "measured": [110.0, 220.0]})
    cal = K.calibrate(_Specimens(factors), measured, {"E": 6e8}, [K.Step("E", ["E"], ["q_backbone_kPa"])],
                      max_evals=20)
    row = cal.steps.iloc[0]
    want = 2 * np.std(np.log(factors), ddof=1) / math.sqrt(len(factors))
    assert float(row["se_specimens"]) == pytest.approx(want, rel=1e-2)
    assert float(row["se_fit"]) < 1e-3 * want
    assert float(row["se"]) == pytest.approx(math.hypot(float(row["se_fit"]), want), rel=1e-2)
    assert "fit " in row["values"] and "specimens " in row["values"]
    # one specimen: no specimen part, the interval as before
    one = K.calibrate(_FakeEvaluator(), measured, {"E": 6e8}, [K.Step("E", ["E"], ["q_backbone_kPa"])], max_evals=20)
    assert one.steps.iloc[0]["se_specimens"] == "nan" and "specimens" not in one.steps.iloc[0]["values"]


def test_specimen_covariance_is_the_knob_scatter_over_specimens():
    # per-specimen residuals r_s = a - J d_s (each specimen shifts the knobs by d_s): the covariance is
    # that of the mean of the d_s
    rng = np.random.default_rng(0)
    J = rng.normal(size=(7, 2))
    d = rng.normal(size=(5, 2))
    a = rng.normal(size=7)
    cov = K.specimen_covariance(J, [a - J @ ds for ds in d])
    assert cov == pytest.approx(np.cov(d.T) / 5, rel=1e-9, abs=1e-12)
    with pytest.raises(ValueError):
        K.specimen_covariance(J, [a])
    # a row left out (a cycle cap), or missing for a specimen, adds nothing, however it scatters
    R = [a - J @ ds for ds in d]
    wild = [r.copy() for r in R]
    for j, r in enumerate(wild):
        r[3] += 10.0 * (-1) ** j
    assert K.specimen_covariance(J, wild, exclude=np.arange(7) == 3) == \
        pytest.approx(K.specimen_covariance(J, [np.where(np.arange(7) == 3, 0.0, r) for r in R]))
    wild[0][5] = np.nan
    assert np.isfinite(K.specimen_covariance(J, wild, exclude=np.arange(7) == 3)).all()


def test_covariances_of_steps_combine_later_over_earlier():
    first = np.array([[0.04, 0.01], [0.01, 0.09]])
    cov = K.combine_covariances([(["E", "friction"], first), (["eta_r"], np.array([[0.0004]])),
                                 (["friction"], np.array([[0.25]]))])
    assert cov["knobs"] == ["E", "friction", "eta_r"]
    # friction refitted alone: its row and column from the last step, E's variance kept
    assert np.array(cov["matrix"]) == pytest.approx(np.diag([0.04, 0.25, 0.0004]))


class _Censored(_FakeEvaluator):
    """q proportional to E**0.5 and an N_U that is a lower bound (a test that had not liquefied)."""

    def observe(self, values, purpose="point", tests=None):
        f = super().observe(values, purpose, tests)
        return pd.concat([f, pd.DataFrame({"test_id": "c", "observable": ["N_U"], "x": [0.0], "model": [60.0],
                                           "censored": [True]})], ignore_index=True)


def test_prediction_intervals_by_the_delta_method():
    # ln q = 0.5 ln E + c: with var(ln E) = 0.04 the se of ln q is 0.5 * 0.2 = 0.1, exactly (linear in ln)
    ev = _Censored()
    obs, band = K.prediction_intervals(ev, {"E": 6e8}, {"knobs": ["E"], "matrix": [[0.04]]})
    assert ev.evaluations == 2  # the point and one per knob
    q = band.loc[band["observable"] == "q_backbone_kPa"]
    assert q["se_model"].to_numpy() == pytest.approx([0.1, 0.1], rel=1e-9)
    model = obs.loc[obs["observable"] == "q_backbone_kPa", "model"].to_numpy()
    z = 1.959963984540054
    assert q["model_lo"].to_numpy() == pytest.approx(model * math.exp(-0.1 * z))
    assert q["model_hi"].to_numpy() == pytest.approx(model * math.exp(0.1 * z))
    n = band.loc[band["observable"] == "N_U"].iloc[0]
    assert math.isnan(n["model_lo"]) and math.isnan(n["se_model"])  # a lower bound: no interval


def test_prediction_intervals_of_an_extension_are_ordered():
    class Extension(_FakeEvaluator):  # q < 0: its ln is that of the magnitude
        def observe(self, values, purpose="point", tests=None):
            f = super().observe(values, purpose, tests)
            return f.assign(model=-f["model"], x=-f["x"])

    _, band = K.prediction_intervals(Extension(), {"E": 6e8}, {"knobs": ["E"], "matrix": [[0.04]]})
    model = -100.0 * np.array([1.0, 2.0])
    assert (band["model_lo"].to_numpy() < model).all() and (model < band["model_hi"].to_numpy()).all()


def test_n_u_bounds_and_integers():
    measured = pd.DataFrame({"test_id": ["a", "b"], "observable": ["N_U", "N_U"], "x": [0.0, 0.0],
                             "measured": [20.0, 5.0]})
    # a: the model was stopped at 12 cycles without liquefying (a cap under the measured 20): no information;
    # b: stopped at 12 > 5: a lower bound that already says "too slow", kept
    model = pd.DataFrame({"test_id": ["a", "b"], "observable": ["N_U", "N_U"], "x": [0.0, 0.0],
                          "model": [12.0, 12.0], "censored": [True, True]})
    r = K.residuals(measured, model)
    assert r["error"].tolist() == pytest.approx([0.0, math.log(5 / 12)])


def test_an_integer_n_u_is_the_middle_of_its_cycle(tmp_path):
    meas = _meas(tmp_path)
    plan, _ = K.plan_of(meas, K.Settings(), 100.0)
    obs = K.measured_observables(meas, plan)
    assert obs.loc[obs["test_id"] == "w-1", "measured"].tolist() == [3.5]  # N_U = 4: the onset in (3, 4]


def test_a_cap_suggested_below_zero_is_no_cap():
    from liqdem import effects as fx

    cap = fx.get("twisting-limit").params[0]
    assert K.is_physical(0.3, cap) and not K.is_physical(-0.5, cap)
    alpha = fx.get("hertz").params[0]
    assert K.is_physical(0.4, alpha) and not K.is_physical(-0.1, alpha) and not K.is_physical(1.2, alpha)


# --- CSR-N points: stress-controlled DEM tests ----------------------------------------------------

def test_continuous_n_at_a_criterion_has_the_integer_n_as_ceiling():
    # single amplitudes 0.5, 1.5, 3.0 %: 2.5 % is reached in cycle 3, two thirds of the way from 1.5 to 3.0
    n = K.n_criterion_continuous([0.5, 1.5, 3.0, 8.0], 2.5)
    assert n == pytest.approx(2 + (2.5 - 1.5) / (3.0 - 1.5)) and math.ceil(n) == 3
    assert K.n_criterion_continuous([3.0], 2.5) == pytest.approx(2.5 / 3.0)  # from 0 at the start
    assert K.n_criterion_continuous([1.0, 2.0], 2.5) is None
    assert K.n_criterion_continuous([0.2, 0.95, 0.99], 0.95) == pytest.approx(2.0)  # met at the end of cycle 2
    ns = [K.n_criterion_continuous([0.5, 2.0 + d, 4.0], 2.5) for d in (0.0, 0.1, 0.2, 0.3)]
    assert np.all(np.diff(ns) < 0)  # a larger amplitude before the crossing: N moves smoothly earlier


def test_plan_of_csr_points_runs_stress_controlled_tests(tmp_path):
    """The LEAP-2017 points: one stress-controlled triaxial test each, at its CSR, criterion and void
    ratio, run to twice its N (capped); measured N is the middle of its cycle."""
    from liqdem.calibration.evaluator import Evaluator
    from liqdem.config import Config

    meas = M.load(["builtin:leap2017"])
    settings = K.Settings(particles=300, max_cycles=60, rate_factor=10.0)
    plan, notes = K.plan_of(meas, settings, 100.0)
    assert len(plan) == len(meas.csr) == 23 and {t.kind for t in plan} == {"csr"}
    by = {t.test_id: t for t in plan}
    t = by["GWU17-e0.515-csr0.600"]
    assert (t.csr, t.criterion, t.void_ratio, t.p0_kPa, t.cycles) == (0.6, "single-amplitude", 0.515, 100.0, 28)
    assert by["GWU17-e0.515-csr0.325"].cycles == 60 and any("0.325" in n and "capped" in n for n in notes)
    obs = K.measured_observables(meas, plan)
    assert set(obs["observable"]) == {"N_U"}
    row = obs.loc[obs["test_id"] == "GWU17-e0.515-csr0.600"].iloc[0]
    assert row["measured"] == 13.5 and math.isnan(row["strain_amp_pct"])
    ev = Evaluator(tmp_path, Config().to_dict(), settings, plan)
    cfg = ev.test_config({}, t, 1)
    assert (cfg.cyclic.control, cfg.cyclic.csr, cfg.cyclic.criterion, cfg.cyclic.max_cycles) == \
        ("stress", 0.6, "single-amplitude", 28)
    assert cfg.sample.void_ratio == 0.515 and cfg.sample.particles == 300
    assert cfg.cyclic.frequency_Hz == pytest.approx(10 * Config().cyclic.frequency_Hz)
    # the specimen is made at the point's void ratio with the base material
    assert ev.specimen_config(cfg).sample.void_ratio == 0.515
    assert K.paper_steps({"N_U"}, [])[0][0].knobs == ["eta_r"]


def test_drained_curves_are_run_drained_at_their_void_ratio(tmp_path):
    """The LEAP-2015 curves change volume: drained DEM compressions (and extensions), each on a specimen
    at its e0; a curve at constant volume (an undrained test) stays undrained at the base's void ratio."""
    from liqdem.calibration.evaluator import Evaluator
    from liqdem.config import Config

    meas = M.load(["builtin:leap2015"])
    plan, notes = K.plan_of(meas, K.Settings(particles=300), 100.0)
    assert len(plan) == 16 and all(t.kind == "monotonic" and t.drained for t in plan)
    assert sorted(t.test_id for t in plan if t.extension) == sorted(M.load(["builtin:leap2015:test_id=TE-*"]).backbones)
    assert {t.void_ratio for t in plan} == {0.584, 0.604, 0.724}
    assert sum("drained" in n for n in notes) == 16
    t = next(t for t in plan if t.test_id == "TC-e0.604-200")
    cfg = Evaluator(tmp_path, Config().to_dict(), K.Settings(particles=300), plan).test_config({}, t, 1)
    assert cfg.monotonic.drained and cfg.sample.void_ratio == 0.604
    assert cfg.sample.pressure_kPa == pytest.approx(t.p0_kPa) and 190 < t.p0_kPa < 210
    und = {p.test_id: p for p in K.plan_of(_meas(tmp_path), K.Settings(), 100.0)[0]}["m1"]
    assert not und.drained and und.void_ratio == 0.0
    assert not Evaluator(tmp_path, Config().to_dict(), K.Settings(), [und]).test_config({}, und, 1).monotonic.drained
