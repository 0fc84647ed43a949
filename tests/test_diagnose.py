"""compare, diagnose and adding effects, proven on synthetic measurements with a hidden effect.

Each data set varies every candidate variable (pressure, e0, D80, CC, Cu) whether it has an effect
or not (liqdem.analysis.synthetic.make_measurements). For each hidden effect: diagnose ranks it first
and finds it significant (1 % family-wise, Bonferroni); adding it brings the rms of ln N_U (theta) to
within 1.5 x the noise; adding any other candidate on top of it does not pay for itself (BIC rises).
With no hidden effect, diagnose reports nothing significant.

The seeds are fixed (seed 1 for every data set). The criterion's false-pass rate is a property of BIC:
a spurious one-parameter effect passes when its LM statistic exceeds ln n (about 3 % at n = 120), so
over five wrong candidates about one data set in eight shows one passing (docs/compare.md).
"""

from __future__ import annotations

import io
import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from liqdem import effects as fx
from liqdem import measurements as M
from liqdem.analysis import compare as C
from liqdem.analysis.model import load_model
from liqdem.analysis.synthetic import make_measurements
from liqdem.cli import main

NOISE = 0.15
TESTS = 120
SEED = 1
HIDDEN = ["pressure", "d80", "e0", "cc", "cu"]


@pytest.fixture(scope="module")
def base():
    return load_model("builtin:table7", model="eps", group="100 kPa")


def _data(tmp_path_factory, base, spec, curves=False, n=TESTS):
    out = tmp_path_factory.mktemp("synth") / "data"
    effs = [fx.parse_spec(spec)] if spec else []
    make_measurements(out, base, effs, noise_sd=NOISE, n_tests=n, seed=SEED, curves=curves)
    files = [out / "wohler.csv", *([out / "cyclic.csv"] if curves else [])]
    return M.load(files), pd.read_csv(out / "truth.csv")


def invoke(args):
    return CliRunner().invoke(main, [str(a) for a in args])


def ok(res):
    assert res.exit_code == 0, (res.exit_code, res.stderr, res.exception)
    return res


@pytest.mark.parametrize("hidden", HIDDEN)
def test_hidden_effect_is_found_added_and_nothing_else_pays(tmp_path_factory, base, hidden):
    meas, _ = _data(tmp_path_factory, base, hidden)
    rep = C.diagnose(base, meas)
    t = rep.table
    first = t.iloc[0]
    assert first["effect"] == hidden and first["rank"] == 1
    assert first["significant"] and first["p_value"] < 1e-8 and first["explained"] > 0.4
    assert rep.m == 5  # theta-n cannot be tested without degradation curves, and says so
    assert "no degradation curves" in t.set_index("effect").loc["theta-n", "why"]
    assert not t.iloc[1:]["significant"].any()
    assert rep.explanation[-1].startswith(f"Missing: {hidden} ")
    refit = C.add_effects(base, meas, [hidden]).steps
    before, after = refit.iloc[-2], refit.iloc[-1]
    assert after["rms"] <= 1.5 * NOISE < before["rms"]
    assert after["dBIC"] < -20 and after["dAIC"] < -20 and after["verdict"].startswith("pays")
    for other in [e.name for e in fx.at_level("regression", "ln_N_U") if e.name != hidden]:
        step = C.add_effects(base, meas, [hidden, other]).steps.iloc[-1]
        assert step["step"] == f"+ {other}"
        assert step["dBIC"] > 0 and step["verdict"].startswith("does not pay"), (other, step.to_dict())


def test_hidden_theta_effect_in_degradation_curves(tmp_path_factory, base):
    meas, truth = _data(tmp_path_factory, base, "theta-n", curves=True, n=80)
    rep = C.diagnose(base, meas)
    first = rep.table.iloc[0]
    assert first["effect"] == "theta-n" and first["significant"] and first["coef"][0] < 0
    assert rep.m == 6 and not rep.table.iloc[1:]["significant"].any()
    refit = C.add_effects(base, meas, ["theta-n"])
    after = refit.steps.iloc[-1]
    # the noise of theta: its scatter between tests plus the fit's, measured against the law that made it
    th = C.measured_theta(meas).merge(truth, on="test_id")
    th = th.loc[th["status"] == "fitted"]
    noise = float(np.sqrt(np.mean((th["theta"] - th["theta_law"]) ** 2)))
    assert after["rms"] <= 1.5 * noise < refit.steps.iloc[-2]["rms"]
    k = refit.coefficients.set_index("param").loc["k", "value"]
    assert k == pytest.approx(-0.09, abs=0.01)
    cmp_before = C.compare(base, meas).summary.set_index(["observable", "group"])
    cmp_after = C.compare(refit.model, meas).summary.set_index(["observable", "group"])
    assert cmp_after.loc[("delta_s", "all"), "rms"] < cmp_before.loc[("delta_s", "all"), "rms"]


def test_no_hidden_effect_nothing_significant(tmp_path_factory, base):
    meas, _ = _data(tmp_path_factory, base, None, curves=True, n=TESTS)
    rep = C.diagnose(base, meas)
    assert rep.m == 6 and rep.threshold == pytest.approx(0.01 / 6)
    assert not rep.table["significant"].any()
    assert rep.explanation[-1].startswith("Nothing significant is missing at the 0.01 level with a Bonferroni "
                                          "correction over 6 testable candidates")


def test_the_loop_on_the_command_line(tmp_path):
    data = tmp_path / "d80"
    res = ok(invoke(["synth", "-o", data, "--effect", "d80:c=-20", "--tests", TESTS, "--seed", SEED, "--format",
                     "json"]))
    row = json.loads(res.stdout)
    assert row["tests"] == TESTS and row["effects"] == "d80: c = -20"
    assert sorted(p.name for p in data.iterdir()) == ["synth.toml", "truth.csv", "wohler.csv"]
    again = ok(invoke(["synth", "-o", tmp_path / "again", "--effect", "d80:c=-20", "--tests", TESTS,
                       "--seed", SEED]))
    assert again.exit_code == 0 and (tmp_path / "again" / "wohler.csv").read_text() == (data / "wohler.csv").read_text()
    model = ["builtin:table7", data / "wohler.csv", "--model", "eps", "--group", "100 kPa"]
    res = ok(invoke(["diagnose", *model, "--format", "csv"]))
    table = pd.read_csv(io.StringIO(res.stdout))
    assert table["effect"].iloc[0] == "d80" and table["significant"].iloc[0]
    assert "Missing: d80" in res.stderr and "Bonferroni" in res.stderr
    res = ok(invoke(["compare", *model, "--figures", tmp_path / "figs"]))
    assert "where it fails" in res.stderr and "D80" in res.stderr  # the error follows D80
    assert sorted(p.name for p in (tmp_path / "figs").iterdir()) == ["compare_measured_model.png",
                                                                     "compare_residuals.png"]
    res = ok(invoke(["compare", *model, "--with", "d80", "--with", "e0", "--format", "json", "--no-figures",
                     "--save", tmp_path / "refit.toml"]))
    steps = json.loads(res.stdout)
    assert [s["step"] for s in steps] == ["model as given", "re-adjusted", "+ d80", "+ e0"]
    assert steps[2]["rms"] <= 1.5 * NOISE and steps[2]["dBIC"] < 0 < steps[3]["dBIC"]
    res = ok(invoke(["compare", tmp_path / "refit.toml", data / "wohler.csv", "--no-figures", "--format", "csv"]))
    s = pd.read_csv(io.StringIO(res.stdout)).set_index(["observable", "group"])
    assert s.loc[("N_U", "all"), "rms"] == pytest.approx(steps[3]["rms"], rel=1e-6)  # the saved model is the refit
    res = ok(invoke(["diagnose", tmp_path / "refit.toml", data / "wohler.csv"]))
    assert "Nothing significant is missing" in res.stderr


def test_paper_200kpa_the_calibrated_model_fails_by_its_slope():
    meas = M.load("builtin:paper")
    model = load_model("builtin:table7", group="100 kPa", measurements=meas)
    assert model.terms == ["ln_eps", "const"]  # the paper's data give no grading: the eps model
    rep = C.compare(model, meas)
    s = rep.slopes.set_index("p0_kPa")
    assert s.loc[200.0, "model"] == pytest.approx(-1.95)
    assert s.loc[200.0, "measured"] > -1.0 and s.loc[100.0, "measured"] == pytest.approx(-1.96, abs=0.05)
    assert "p0 = 200 kPa" in rep.verdict[0] and "slope" in rep.verdict[0]
    d = C.diagnose(model, meas)
    assert d.table["effect"].iloc[0] == "pressure" and d.m == 1
    assert "e0 is the same in every test" in d.table.set_index("effect").loc["e0", "why"]  # all at e0 = 0.608
    refit = C.add_effects(model, meas, ["pressure"]).steps
    assert refit["rms"].iloc[-1] < 0.6 * refit["rms"].iloc[-2] and refit["dBIC"].iloc[-1] < 0
    alone = M.load("builtin:vasko")  # one pressure: the pressure effect cannot be told from a and d
    d200 = C.diagnose(model, alone)
    assert d200.m == 0 and "No candidate effect can be tested" in d200.explanation[-1]


def test_regress_with_effects_on_a_campaign(tmp_path):
    from liqdem.analysis.synthetic import make_campaign

    camp = make_campaign(tmp_path / "camp", theta=0.8, wohler={"a": -1.8, "c": -20.0, "d": 5.0, "e": -0.4},
                         noise_sd=0.15, p0_kPa=(100.0, 200.0), strain_pct=(0.1, 0.25), runs_per_condition=12, seed=2)
    res = ok(invoke(["regress", camp, "--model", "eps", "--with", "pressure", "--with", "theta-n", "--no-figures",
                     "--format", "csv"]))
    t = pd.read_csv(io.StringIO(res.stdout))
    pooled = t.loc[(t["model"] == "eps") & (t["group"] == "pooled")].set_index("step")
    assert pooled.loc["+ pressure", "dBIC"] < -10 and pooled.loc["+ pressure", "rms"] < pooled.loc["fit", "rms"]
    assert t.loc[(t["group"] == "100 kPa") & (t["step"] == "+ pressure"), "verdict"].str.contains("rank").all()
    theta = t.loc[t["model"] == "theta"]
    assert set(theta["group"]) == {"100 kPa", "200 kPa", "pooled"}
    bad = invoke(["regress", camp, "--with", "no-such-effect"])
    assert bad.exit_code == 2 and len(bad.stderr.strip().splitlines()) == 1 and "unknown effect" in bad.stderr


def test_compare_a_campaign_and_a_run(tmp_path):
    from liqdem.analysis.synthetic import make_campaign

    camp = make_campaign(tmp_path / "camp", theta=0.8, wohler={"a": -1.9, "d": -1.5}, noise_sd=0.1,
                         p0_kPa=(100.0,), strain_pct=(0.1, 0.2), runs_per_condition=6, seed=5)
    base = load_model("builtin:table7", model="eps", group="100 kPa")
    make_measurements(tmp_path / "m", base, noise_sd=0.1, n_tests=10, seed=3, pressures=(100.0,),
                      strains=(0.1, 0.2), curves=True)
    files = [tmp_path / "m" / "wohler.csv", tmp_path / "m" / "cyclic.csv"]
    res = ok(invoke(["compare", camp, *files, "--no-figures", "--format", "csv"]))
    s = pd.read_csv(io.StringIO(res.stdout))
    assert {"N_U", "theta", "delta_s", "q_max_1_kPa", "asymmetry_1", "secant_1_MPa"} <= set(s["observable"])
    run = sorted((camp / "runs").iterdir())[0]
    res = ok(invoke(["compare", run, *files, "--no-figures", "--format", "csv"]))
    s = pd.read_csv(io.StringIO(res.stdout))
    n = s.set_index(["observable", "group"]).loc[("N_U", "all"), "n"]
    assert 0 < n < 10  # only the tests at the run's condition
    assert "no N_U" not in res.stderr
    bad = invoke(["diagnose", run, *files])
    assert bad.exit_code == 2 and "no fitted law" in bad.stderr


def test_effects_listing_and_registry_contract():
    res = ok(invoke(["effects", "--level", "regression", "--format", "json"]))
    rows = json.loads(res.stdout)
    assert [r["effect"] for r in rows] == ["pressure", "cc", "d80", "cu", "e0", "theta-n"]
    for e in fx.at_level("regression"):
        assert e.physics and e.enters and e.explain and e.rises and e.falls
        assert e.is_absent(e.values())  # the defaults mean "absent"
        assert not e.is_absent(e.values(dose=True))
        assert e.dem_apply is None and e.config_overrides is None  # regression effects: no DEM hook
    with pytest.raises(fx.EffectError, match="unknown parameter 'x'"):
        fx.parse_spec("d80:x=1")
    with pytest.raises(fx.EffectError, match="did you mean d80"):
        fx.get("d8")
    res = invoke(["synth", "-o", "/nonexistent/never", "--effect", "d80:c=abc"])
    assert res.exit_code == 2 and len(res.stderr.strip().splitlines()) == 1 and "must be a number" in res.stderr


def test_a_dem_effect_registers_through_a_hook():
    """The next step's DEM effects register the same way (a config hook instead of a column)."""
    e = fx.Effect(name="_test-hertz", level="dem", physics="p", enters="kn grows with overlap",
                  params=(fx.Parameter("on", "switch", 0.0, 1.0),),
                  config_overrides=lambda on: {"material.hertz": bool(on)})
    assert e.config_overrides(**e.values(dose=True)) == {"material.hertz": True}
    with pytest.raises(ValueError, match="needs dem_apply or config_overrides"):
        fx.Effect(name="_bad", level="dem", physics="p", enters="x", params=(fx.Parameter("a", "a"),))


def test_no_numba_on_the_import_path(tmp_path):
    code = ("import sys\nfrom liqdem.cli import main\n"
            f"for args in (['diagnose', 'builtin:table7', 'builtin:paper'], ['compare', 'builtin:table7', "
            f"'builtin:paper', '--figures', {str(tmp_path / 'f')!r}], ['synth', '-o', {str(tmp_path / 's')!r}]):\n"
            "    try:\n        main(args)\n    except SystemExit as e:\n        assert e.code == 0, e.code\n"
            "assert 'numba' not in sys.modules, 'numba imported'\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr


def test_compare_a_monotonic_curve_with_a_monotonic_run(tmp_path):
    run = tmp_path / "mono"
    run.mkdir()
    (run / "run.toml").write_text('kind = "monotonic"\nstatus = "complete"\n[config.sample]\npressure_kPa = 100.0\n')
    eps = np.linspace(0, 1.0, 101)
    pd.DataFrame({"eps_zz_pct": eps, "q_kPa": 120 * np.tanh(eps / 0.2)}).to_csv(run / "timeseries.csv", index=False)
    meas = tmp_path / "backbone.csv"
    pd.DataFrame({"eps_zz_pct": eps[::5], "q_kPa": 1.1 * 120 * np.tanh(eps[::5] / 0.2)}).to_csv(meas, index=False)
    res = ok(invoke(["compare", run, meas, "--format", "json", "--figures", tmp_path / "f"]))
    rows = {r["observable"]: r for r in json.loads(res.stdout)}
    assert rows["q_peak_kPa"]["bias"] == pytest.approx(np.log(1.1), rel=1e-6)
    assert rows["q_backbone_kPa"]["rms"] == pytest.approx(np.log(1.1), rel=1e-6)
    assert rows["E_ini_MPa"]["bias"] == pytest.approx(np.log(1.1), abs=0.02)
    assert (tmp_path / "f" / "compare_backbone.png").exists()
    per = ok(invoke(["compare", run, meas, "--per-test", "--format", "csv", "--no-figures"]))
    assert set(pd.read_csv(io.StringIO(per.stdout))["observable"]) == {"q_peak_kPa", "E_ini_MPa"}
