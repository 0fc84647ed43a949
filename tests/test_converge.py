"""``liqdem converge``: the verdict by hand on a made-up table, bad input, and a tiny real study that
resumes without running again."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from helpers import assert_one_error_line, run_cli

from liqdem import convergence as CV
from liqdem.cli import main
from liqdem.config import Config


def _study(**kw):
    args = {"pressure_kPa": 100.0, "strain_pct": 0.1, "particles": [500, 3000], "rate_factors": [1.0, 10.0],
            "seeds": [1, 2, 3], "max_cycles": 60, "base": Config().to_dict()} | kw
    return CV.Study(**args).check()


def _table(values: dict) -> pd.DataFrame:
    """Runs of each setting: {(particles, factor): [(N_U, q_max_1, theta), ...]}."""
    rows = []
    for (p, k), runs in values.items():
        for s, (n, q, th) in enumerate(runs, start=1):
            rows.append({"particles": p, "rate_factor": k, "seed": s, "run": CV.run_name(p, k, s), "status": "complete",
                         "N_U": n, "censored": False, "q_max_1_kPa": q, "theta": th, "ln_N_U": math.log(n),
                         "ln_q_max_1": math.log(q)})
    return pd.DataFrame(rows)


def test_the_verdict_by_hand():
    """Both rules on a made-up table: the estimate rule on the mean difference, the equivalence rule on
    its 90 % interval (paired over the seeds for another rate on the reference's specimens)."""
    from scipy.stats import t as student

    ref = [(12.0, 80.0, 0.8), (14.0, 85.0, 0.9), (16.0, 90.0, 1.0)]
    t = _table({(3000, 1.0): ref,
                # the same specimens a little faster: every observable shifted by the same small amount
                (3000, 10.0): [(n * 1.02, q * 1.001, th + 0.01) for n, q, th in ref],
                (500, 1.0): [(30.0, 84.0, 0.9), (34.0, 85.0, 0.9), (38.0, 86.0, 0.9)],  # N_U far off
                (500, 10.0): [(14.0, 85.0, 0.9), (14.5, 85.0, 0.91), (13.5, 85.0, 0.89)]})  # near the middle
    est = CV.compare_settings(_study(rule="estimate"), t).set_index(["particles", "rate_factor"])
    eqv = CV.compare_settings(_study(), t).set_index(["particles", "rate_factor"])
    ln_ref = np.log([12.0, 14.0, 16.0])
    z = math.log(1.02) / ln_ref.std(ddof=1)
    assert est.loc[(3000, 10.0), "ln_N_U_z"] == pytest.approx(z)
    assert eqv.loc[(3000, 10.0), "ln_N_U_lo"] == pytest.approx(z) == eqv.loc[(3000, 10.0), "ln_N_U_hi"]  # paired: exact
    # unpaired (another size): Welch's interval of the difference of means
    a, b = np.log([14.0, 14.5, 13.5]), ln_ref
    va, vb = a.var(ddof=1) / 3, b.var(ddof=1) / 3
    df = (va + vb) ** 2 / (va**2 / 2 + vb**2 / 2)
    half = student.ppf(0.95, df) * math.sqrt(va + vb) / b.std(ddof=1)
    d = (a.mean() - b.mean()) / b.std(ddof=1)
    assert eqv.loc[(500, 10.0), "ln_N_U_lo"] == pytest.approx(d - half)
    assert eqv.loc[(500, 10.0), "ln_N_U_hi"] == pytest.approx(d + half)
    for s in (est, eqv):
        assert s.loc[(3000, 10.0), "agrees"] and s.loc[(3000, 1.0), "agrees"] and s.loc[(3000, 1.0), "reference"]
        assert not s.loc[(500, 1.0), "agrees"] and "ln_N_U" in s.loc[(500, 1.0), "why"]
    # three seeds near the reference's mean: agrees by its estimate, but is not shown to (a wide interval)
    assert est.loc[(500, 10.0), "agrees"] and not eqv.loc[(500, 10.0), "agrees"]
    assert est.loc[(500, 10.0), "cost"] == pytest.approx(500 / 10 / 3000)
    assert CV.verdict(est.reset_index()) == {"particles": 500, "rate_factor": 10.0,
                                             "cost_of_reference": pytest.approx(500 / 30000)}
    assert CV.verdict(eqv.reset_index())["particles"] == 3000 and CV.verdict(eqv.reset_index())["rate_factor"] == 10
    # one run is not a seed scatter; censoring that the reference does not show is a disagreement
    t2 = t.loc[~((t["particles"] == 500) & (t["rate_factor"] == 10.0) & (t["seed"] > 1))].copy()
    t2.loc[(t2["particles"] == 3000) & (t2["rate_factor"] == 10.0) & (t2["seed"] == 1), "censored"] = True
    s2 = CV.compare_settings(_study(rule="estimate"), t2).set_index(["particles", "rate_factor"])
    assert not s2.loc[(500, 10.0), "agrees"] and "1 finished run" in s2.loc[(500, 10.0), "why"]
    assert not s2.loc[(3000, 10.0), "agrees"] and "censored" in s2.loc[(3000, 10.0), "why"]
    assert CV.verdict(s2.reset_index())["particles"] == 3000 and CV.verdict(s2.reset_index())["rate_factor"] == 1.0


@pytest.mark.parametrize("args, words", [
    (["--rate-factors", "3,10"], ["--rate-factors", "include 1"]),
    (["--rate-factors", "1,1"], ["--rate-factors", "distinct"]),
    (["--particles", "500,x"], ["--particles", "separated by commas"]),
    (["--particles", "20"], ["--particles", "at least 50"]),
    (["--seeds", "1"], ["--seeds"]),
    (["--tolerance", "0"], ["--tolerance", "> 0"]),
    (["--rule", "vote"], ["--rule"]),
    (["--set", "sample.void_ratoi=0.6"], ["sample.void_ratoi"]),
])
def test_bad_input_is_one_line_and_writes_nothing(tmp_path, args, words):
    out = tmp_path / "study"
    res = CliRunner().invoke(main, ["converge", "-o", str(out), *args])
    assert_one_error_line(res, *words)
    assert not out.exists()


@pytest.mark.slow
def test_a_tiny_study_end_to_end_and_resumed(tmp_path):
    out = tmp_path / "study"
    args = ["converge", "--strain", "0.3", "--particles", "150,200",
            "--rate-factors", "1,10", "--seeds", "2", "--max-cycles", "20", "-o", str(out), "--workers", "2",
            "--format", "csv"]
    env_cache = {"LIQDEM_CACHE": str(tmp_path / "cache")}
    res = run_cli(*args, env=env_cache, timeout=1800)
    assert res.returncode == 0, res.stderr
    runs = pd.read_csv(out / "runs.csv")
    assert len(runs) == 2 * 2 * 2 and (runs["status"] == "complete").all()
    # the rates share their specimens: the same packing at each factor (its e0)
    for (p, s), g in runs.groupby(["particles", "seed"]):
        assert g["e0"].nunique() == 1, (p, s)
    # a faster loading has a larger inertial number, in proportion
    for _, g in runs.groupby(["particles", "seed"]):
        i = g.set_index("rate_factor")["inertial_number"]
        assert i[10.0] / i[1.0] == pytest.approx(10.0, rel=0.3)
    settings = pd.read_csv(out / "settings.csv")
    assert settings.loc[settings["reference"], ["particles", "rate_factor"]].values.tolist() == [[200, 1.0]]
    verdict = CV.read_verdict(out)
    agreeing = {(a["particles"], a["rate_factor"]) for a in verdict["agreeing"]}
    assert (verdict["converged"]["particles"], verdict["converged"]["rate_factor"]) in agreeing | {(200, 1.0)}
    assert agreeing == {(int(r.particles), float(r.rate_factor)) for r in settings.itertuples() if r.agrees}
    stamp = {p: p.stat().st_mtime_ns for p in (out / "runs").glob("*/run.toml")}
    again = run_cli(*args, env=env_cache)
    assert again.returncode == 0, again.stderr
    assert {p: p.stat().st_mtime_ns for p in (out / "runs").glob("*/run.toml")} == stamp  # nothing ran again
    pd.testing.assert_frame_equal(pd.read_csv(out / "settings.csv"), settings)
    # calibrate takes the study's size and rate, and records where they came from
    data = tmp_path / "data"
    data.mkdir()
    (data / "csr.csv").write_text("test_id,CSR,N_U,criterion,p0_kPa,e0\nloose,0.5,6,single-amplitude,100,0.608\n")
    cal = tmp_path / "cal"
    res = run_cli("calibrate", data / "csr.csv", "--converged", out, "-o", cal, "--max-evals", "1", "--knobs",
                  "eta_r", "--max-cycles", "20", "-q", env=env_cache, timeout=900)
    assert res.returncode == 0, res.stderr
    from liqdem.store import RunDir

    doc = RunDir(cal).read()
    chosen = verdict["converged"]
    assert doc["calibration"]["settings"]["particles"] == chosen["particles"]
    assert doc["calibration"]["settings"]["rate_factor"] == chosen["rate_factor"]
    assert doc["calibration"]["converged"]["study"] == str(out.resolve())
    assert doc["calibration"]["converged"]["condition"] == {"pressure_kPa": 100.0, "strain_pct": 0.3}


def test_calibrate_refuses_converged_with_its_own_settings(tmp_path):
    res = CliRunner().invoke(main, ["calibrate", "builtin:leap2017", "--converged", str(tmp_path), "--particles", "300",
                                    "-o", str(tmp_path / "cal")])
    assert_one_error_line(res, "--converged", "--particles", "give one or the other")
    res = CliRunner().invoke(main, ["calibrate", "builtin:leap2017", "--converged", str(tmp_path), "-o",
                                    str(tmp_path / "cal")])
    assert_one_error_line(res, "converged.toml")
    assert not (tmp_path / "cal").exists()


def test_only_the_judged_observables_decide():
    """--observables: a setting off in theta alone agrees when theta is not judged (a calibration's
    study), and is still reported; an unknown name is refused."""
    ref = [(12.0, 80.0, 0.70), (14.0, 85.0, 0.75), (16.0, 90.0, 0.80)]
    t = _table({(3000, 1.0): ref, (3000, 10.0): [(n, q, th + 0.3) for n, q, th in ref],
                (500, 1.0): ref, (500, 10.0): ref})
    every = CV.compare_settings(_study(), t).set_index(["particles", "rate_factor"])
    fits = CV.compare_settings(_study(observables=["N_U", "q_max_1"]), t).set_index(["particles", "rate_factor"])
    assert not every.loc[(3000, 10.0), "agrees"] and "theta" in every.loc[(3000, 10.0), "why"]
    assert fits.loc[(3000, 10.0), "agrees"] and fits.loc[(3000, 10.0), "theta_z"] > 3
    with pytest.raises(CV.ConvergeError, match="--observables N_U,eta"):
        _study(observables=["N_U", "eta"])


def test_the_builtin_verdict_follows_from_its_runs():
    """builtin:converge-100kPa, calibrate's default setting for real data: its verdict is what the
    rule gives on the runs shipped beside it (recomputed here, not read)."""
    from importlib import resources

    doc = CV.read_verdict(CV.DEFAULT_VERDICT)
    runs = pd.read_csv(resources.files("liqdem") / "data" / "converge_100kPa_0.1pct_runs.csv")
    study = _study(particles=[500, 1000, 3000], rate_factors=[1.0, 3.0, 10.0], seeds=doc["seeds"],
                   observables=doc["observables"], tolerance=doc["tolerance_sd"], rule=doc["rule"])
    v = CV.verdict(CV.compare_settings(study, runs))
    assert (v["particles"], v["rate_factor"]) == (doc["converged"]["particles"], doc["converged"]["rate_factor"])
    assert len(runs) == 36 and (runs["status"] == "complete").all()
    assert doc["converged"]["frequency_Hz"] == pytest.approx(Config().cyclic.frequency_Hz * v["rate_factor"])
    with pytest.raises(CV.ConvergeError, match="builtin:converge-100kPa"):
        CV.read_verdict("builtin:nothing")


@pytest.mark.parametrize("name, stem", [("converge-100kPa", "converge_100kPa_0.1pct"),
                                        ("converge-200kPa", "converge_200kPa_0.2pct")])
def test_every_builtin_verdict_follows_from_its_runs(name, stem):
    """Each shipped study's verdict is what its rule gives on its own runs, at its own condition."""
    from importlib import resources

    doc = CV.read_verdict(f"builtin:{name}")
    runs = pd.read_csv(resources.files("liqdem") / "data" / f"{stem}_runs.csv")
    study = _study(particles=[500, 1000, 3000], rate_factors=[1.0, 3.0, 10.0], seeds=doc["seeds"],
                   observables=doc["observables"], tolerance=doc["tolerance_sd"], rule=doc["rule"])
    v = CV.verdict(CV.compare_settings(study, runs))
    assert (v["particles"], v["rate_factor"]) == (doc["converged"]["particles"], doc["converged"]["rate_factor"])
    assert len(runs) == 36 and (runs["status"] == "complete").all() and not runs["censored"].any()
    assert f"{doc['condition']['pressure_kPa']:g}kPa" in name.replace("converge-", "")


def test_calibrate_defaults_to_the_builtin_verdict_for_real_data(tmp_path):
    """Measurements liqdem did not make get the verified setting; measurements made by synth, and a
    calibration given its own size or rate, keep theirs."""
    from liqdem.cli.calibrate import _default_converged

    assert _default_converged(["builtin:leap"], None, None, {}) == CV.DEFAULT_VERDICT
    assert _default_converged([tmp_path / "lab.csv"], None, None, {"particles": None}) == CV.DEFAULT_VERDICT
    assert _default_converged(["builtin:leap"], None, None, {"particles": 300}) is None
    assert _default_converged(["builtin:leap"], None, None, {"rate_factor": 3.0}) is None
    assert _default_converged(["builtin:leap"], "study", None, {}) == "study"
    assert _default_converged(["builtin:leap"], None, "cal", {}) is None  # --start: the start's settings
    (tmp_path / "truth.toml").write_text("")
    assert _default_converged([tmp_path / "cyclic.csv"], None, None, {}) is None


def test_calibrate_help_names_the_builtin_verdicts_setting():
    """--help gives the default the built-in verdict sets (written out there, so checked here)."""
    from liqdem.cli.calibrate import _settings_options

    doc = CV.read_verdict(CV.DEFAULT_VERDICT)["converged"]
    opts = {o.name: o.help for o in _settings_options(lambda **kw: None).__click_params__}
    assert opts["particles"].startswith("particles per specimen") and f"[{doc['particles']} " in opts["particles"]
    assert f"[{float(doc['rate_factor'])!r} " in opts["rate_factor"]


def test_an_older_study_of_the_same_model_is_this_study(tmp_path):
    """A study written before a configuration key was added (its base lacks the key) is the same study
    when the key's default holds; a base that differs in a value is another study."""
    import tomli_w

    from liqdem.config import tomllib
    from liqdem.store import plain

    study = _study()
    out = tmp_path / "study"
    CV.open_folder(study, out)
    doc = tomllib.loads((out / CV.STUDY_FILE).read_text())
    assert doc["base"]["material"].pop("slip_exponent") == 0.0  # as a version before partial slip wrote it
    (out / CV.STUDY_FILE).write_text(tomli_w.dumps(doc))
    CV.open_folder(study, out)  # accepted, and written again complete
    assert tomllib.loads((out / CV.STUDY_FILE).read_text())["base"] == plain(study.to_dict())["base"]
    (out / CV.STUDY_FILE).write_text(tomli_w.dumps(doc))  # the older file again
    other = _study(base=Config().to_dict() | {"material": Config().to_dict()["material"] | {"slip_exponent": 0.3}})
    with pytest.raises(CV.ConvergeError, match="holds another study"):  # the new key at another value
        CV.open_folder(other, out)
    partial = _study(base={"material": {"friction_deg": Config().material.friction_deg}})
    CV.open_folder(partial, out)  # a base given in part: the configuration it makes, this study
    CV.open_folder(partial, out)
    for key, value in (("friction_deg", 25.0), ("no_such_key", 1.0)):  # another value; a key unknown here
        changed = tomllib.loads(tomli_w.dumps(doc))
        changed["base"]["material"][key] = value
        (out / CV.STUDY_FILE).write_text(tomli_w.dumps(changed))
        with pytest.raises(CV.ConvergeError, match="holds another study"):
            CV.open_folder(study, out)
