"""``liqdem fit-theta``, ``regress``, ``export-params``: data on stdout, pipelines, round trips, bad input."""

from __future__ import annotations

import io
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from helpers import assert_one_error_line

from liqdem.analysis.params import read_params
from liqdem.analysis.synthetic import make_campaign
from liqdem.cli import main

THETA = {100.0: 0.7, 200.0: 0.9}
WOHLER = {"a": -1.8, "c": -20.0, "d": 5.0, "e": -0.4}


def invoke(args):
    return CliRunner().invoke(main, [str(a) for a in args])


def ok(res):
    assert res.exit_code == 0, (res.exit_code, res.stderr, res.exception)
    return res


@pytest.fixture(scope="module")
def camp(tmp_path_factory):
    path = tmp_path_factory.mktemp("cli") / "camp"
    return make_campaign(path, theta=THETA, wohler=WOHLER, noise_sd=0.15, p0_kPa=(100.0, 200.0),
                         strain_pct=(0.05, 0.1, 0.25), runs_per_condition=10, seed=3, max_cycles=60)


@pytest.fixture()
def fresh(tmp_path):
    """A small campaign of its own, for the commands that write figures or files."""
    return make_campaign(tmp_path / "camp", theta=0.8, wohler=WOHLER, noise_sd=0.15, p0_kPa=(100.0, 200.0),
                         strain_pct=(0.1, 0.25), runs_per_condition=4, seed=1)


def test_fit_theta_csv(camp):
    res = ok(invoke(["fit-theta", camp, "--format", "csv", "--no-figures"]))
    table = pd.read_csv(io.StringIO(res.stdout))
    assert len(table) == 6
    assert {"p0_kPa", "strain_amp_pct", "runs", "fitted", "censored", "theta_mean", "theta_cov"} <= set(table)
    for r in table.itertuples():
        if r.fitted:
            assert r.theta_mean == pytest.approx(THETA[r.p0_kPa], rel=0.02)
        else:  # every run censored at 0.05 %: the condition is listed, without a theta
            assert r.censored == r.runs and np.isnan(r.theta_mean)
    n_cens = int(pd.read_csv(camp / "summary.csv")["censored"].sum())
    assert n_cens > 0 and table["censored"].sum() == n_cens
    assert f"{n_cens} censored" in res.stderr  # counted and said, not silently dropped
    per_run = pd.read_csv(io.StringIO(ok(invoke(["fit-theta", camp, "--per-run", "--format", "csv",
                                                  "--no-figures"])).stdout))
    assert len(per_run) == 60 and (per_run["status"] == "censored").sum() == n_cens
    assert per_run.loc[per_run["status"] == "censored", "theta"].isna().all()


def test_fit_theta_single_run_json(camp):
    run = sorted((camp / "runs").iterdir())[-1]
    res = ok(invoke(["fit-theta", run, "--per-run", "--format", "json", "--no-figures"]))
    row = json.loads(res.stdout)
    assert row["run_id"] == run.name and row["status"] == "fitted"
    assert row["theta"] == pytest.approx(0.9, rel=0.05)


def test_regress_csv_in_a_pipeline(camp):
    res = ok(invoke(["regress", camp, "--format", "csv", "--no-figures"]))
    table = pd.read_csv(io.StringIO(res.stdout))  # stdout is data only
    assert len(table) == 16
    assert {"model", "group", "a", "a_se", "R2", "AIC", "BIC", "n_censored"} <= set(table)
    n_cens = int(pd.read_csv(camp / "summary.csv")["censored"].sum())
    assert "censored runs" in res.stderr and str(n_cens) in res.stderr
    row = table.loc[(table["model"] == "eps-d80") & (table["group"] == "pooled") & table["pressure_term"]].iloc[0]
    assert row["n_censored"] == n_cens and row["n"] == 60 - n_cens
    one = pd.read_csv(io.StringIO(ok(invoke(["regress", camp, "--model", "eps", "--format", "csv",
                                              "--no-figures", "--censored", "tobit"])).stdout))
    assert len(one) == 4 and (one["method"] == "Tobit").all() and (one["n"] == 60).sum() == 2
    # through a real pipe, as `liqdem regress DIR --format csv | ...`
    exe = Path(sys.executable).with_name("liqdem")
    liqdem = str(exe) if exe.exists() else f"{sys.executable} -m liqdem.cli"
    reader = "import csv, sys; t = list(csv.DictReader(sys.stdin)); print(len(t), all(r['c'] for r in t))"
    cmd = f"{liqdem} regress {camp} --model eps-d80 --format csv --no-figures | {sys.executable} -c \"{reader}\""
    out = subprocess.run(cmd, shell=True, capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["4", "True"]


def test_regress_table_and_json(camp):
    res = ok(invoke(["regress", camp, "--model", "eps", "--no-figures"]))
    assert "Wöhler regressions" in res.stdout and "pooled + ln p0" in res.stdout
    rows = json.loads(ok(invoke(["regress", camp, "--format", "json", "--no-figures"])).stdout)
    assert len(rows) == 16 and rows[0]["b"] is None  # NaN as null: valid JSON


def test_figures_default_in_the_current_folder_elsewhere_or_none(fresh, tmp_path, monkeypatch):
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    ok(invoke(["regress", fresh, "--model", "eps", "--model", "eps-d80"]))
    ok(invoke(["fit-theta", fresh, "-o", tmp_path / "figs"]))
    assert not (fresh / "figures").exists()  # never into the folder of the data read
    names = sorted(p.name for p in (work / "figures").iterdir())
    assert names == ["fig3_6_wohler_fits.pdf", "fig3_6_wohler_fits.png", "predicted_observed.pdf",
                     "predicted_observed.png"]
    assert (work / "figures" / "fig3_6_wohler_fits.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    names = sorted(p.name for p in (tmp_path / "figs").iterdir())
    for stem in ("fig7_degradation_mean_p100kPa", "fig8_degradation_runs_p100kPa", "fig7_degradation_mean_p200kPa",
                 "fig8_degradation_runs_p200kPa"):
        assert f"{stem}.png" in names and f"{stem}.pdf" in names
    ok(invoke(["fit-theta", fresh, "--no-figures"]))
    assert len(list((work / "figures").iterdir())) == 4


@pytest.mark.parametrize("suffix", [".toml", ".json"])
def test_export_params_round_trip(camp, tmp_path, suffix):
    out = tmp_path / f"params{suffix}"
    res = ok(invoke(["export-params", camp, "-o", out, "--format", "json"]))
    assert json.loads(res.stdout)["file"] == str(out)
    doc = read_params(out)
    assert doc["meta"]["delta_f"] == 0.1 and "lognormal" in doc["meta"]["theta_distribution"]
    theta = pd.read_csv(io.StringIO(ok(invoke(["fit-theta", camp, "--format", "csv", "--no-figures"])).stdout))
    assert len(doc["theta"]) == len(theta)
    for t, r in zip(doc["theta"], theta.itertuples(), strict=True):
        assert (t["p0_kPa"], t["strain_amp_pct"], t["runs"]) == (r.p0_kPa, r.strain_amp_pct, r.runs)
        if r.fitted:
            assert t["mean"] == pytest.approx(r.theta_mean, rel=1e-9)
            assert t["cov"] == pytest.approx(r.theta_cov, rel=1e-9)
        else:  # listed with its counts; TOML has no NaN to hold a mean
            assert "mean" not in t and t["censored"] == r.censored
    coef = pd.read_csv(io.StringIO(ok(invoke(["regress", camp, "--format", "csv", "--no-figures"])).stdout))
    assert len(doc["wohler"]) == len(coef)
    for w, r in zip(doc["wohler"], coef.itertuples(), strict=True):
        assert (w["model"], w["group"], w["pressure_term"]) == (r.model, r.group, r.pressure_term)
        assert w["params"]["a"] == pytest.approx(r.a, rel=1e-9)
        assert w["se"]["a"] == pytest.approx(r.a_se, rel=1e-9)
        k = len(w["coefficients"])
        assert np.array(w["cov"]).shape == (k, k)
        assert np.sqrt(np.diag(w["cov"])) == pytest.approx([w["se"][L] for L in w["coefficients"]], rel=1e-6)


def test_export_params_draws(camp, tmp_path):
    a, b, c = tmp_path / "a.json", tmp_path / "b.toml", tmp_path / "c.json"
    ok(invoke(["export-params", camp, "-o", a, "--draw", 4000, "--seed", 5, "--model", "eps-d80"]))
    ok(invoke(["export-params", camp, "-o", b, "--draw", 4000, "--seed", 5, "--model", "eps-d80"]))
    ok(invoke(["export-params", camp, "-o", c, "--draw", 10, "--seed", 6, "--model", "eps-d80"]))
    da, db = read_params(a), read_params(b)
    assert da["draws"] == db["draws"]  # same seed, same draws, whatever the format
    assert read_params(c)["draws"]["theta"][0]["values"] != da["draws"]["theta"][0]["values"][:10]
    draws = da["draws"]
    assert draws["n"] == 4000 and len(draws["wohler"]) == 4
    fitted = [t for t in da["theta"] if t["fitted"]]
    assert 0 < len(fitted) == len(draws["theta"]) < len(da["theta"])  # all-censored conditions: nothing to draw
    for t, d in zip(fitted, draws["theta"], strict=True):
        assert (t["p0_kPa"], t["strain_amp_pct"]) == (d["p0_kPa"], d["strain_amp_pct"])
        v = np.array(d["values"])
        assert v.size == 4000 and np.all(v > 0)
        assert v.mean() == pytest.approx(t["mean"], rel=0.01)
        if t.get("cov"):
            assert v.std() / v.mean() == pytest.approx(t["cov"], rel=0.08)
    for w, d in zip(da["wohler"], draws["wohler"], strict=True):
        X = np.column_stack([d[L] for L in w["coefficients"]])
        assert X.mean(axis=0) == pytest.approx([w["params"][L] for L in w["coefficients"]],
                                               abs=0.1 * max(w["se"].values()))
        np.testing.assert_allclose(np.cov(X.T), w["cov"], rtol=0.1, atol=1e-3 * np.max(np.abs(w["cov"])))


def test_help_of_every_command():
    for cmd in ("fit-theta", "regress", "export-params"):
        res = ok(invoke([cmd, "--help"]))
        assert "DIR" in res.stdout and "--format" in res.stdout


def test_models_of_the_cli_are_the_library_models():
    from liqdem.analysis.regression import MODELS
    from liqdem.cli.common import MODEL_NAMES

    assert tuple(MODELS) == MODEL_NAMES


def test_no_numba_on_the_import_path(fresh, tmp_path):
    camp = fresh
    code = (
        "import sys\nfrom liqdem.cli import main\n"
        f"for args in (['fit-theta', {str(camp)!r}, '--format', 'csv'],\n"
        f"             ['regress', {str(camp)!r}, '--model', 'eps', '--format', 'csv'],\n"
        f"             ['export-params', {str(camp)!r}, '-o', {str(tmp_path / 'p.toml')!r}, '--draw', '3']):\n"
        "    try:\n        main(args + ['--figures', " + repr(str(tmp_path / "f")) + "] if args[0] == 'regress'"
        " else args + ['--no-figures'] if args[0] == 'fit-theta' else args)\n"
        "    except SystemExit as e:\n        assert e.code == 0, e.code\n"
        "assert 'numba' not in sys.modules, 'numba imported'\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr


# --- bad input: one line, exit 2, nothing written ------------------------------------------------



def _bad_summary(path):
    t = pd.read_csv(path / "summary.csv", dtype=str, keep_default_na=False)
    t.loc[2, "N_U"] = "lots"
    t.to_csv(path / "summary.csv", index=False)
    return t["run_id"][2]


BAD = {
    "missing dir": (lambda p, t: (["regress", t / "nope"], ["nope", "no such file"])),
    "not a campaign": (lambda p, t: (["fit-theta", t / "empty"], ["not a cyclic run directory or campaign"])),
    "unknown model": (lambda p, t: (["regress", p, "--model", "eps-e50"],
                                    ["--model eps-e50", "eps, eps-cc, eps-d80, eps-cc-d80"])),
    "unknown censored": (lambda p, t: (["regress", p, "--censored", "drop"], ["--censored drop", "exclude, tobit"])),
    "min cycles": (lambda p, t: (["fit-theta", p, "--min-cycles", "1"], ["--min-cycles 1", ">= 2"])),
    "delta_f": (lambda p, t: (["fit-theta", p, "--delta-f", "1.5"], ["--delta-f 1.5", "< 1"])),
    "figures is a file": (lambda p, t: (["regress", p, "--figures", p / "summary.csv"],
                                        ["--figures", "is a file"])),
    "output suffix": (lambda p, t: (["export-params", p, "-o", t / "params.yaml"], ["params.yaml", ".toml, .json"])),
    "output folder": (lambda p, t: (["export-params", p, "-o", t / "no" / "params.toml"], ["does not exist"])),
    "negative draws": (lambda p, t: (["export-params", p, "-o", t / "x.toml", "--draw", "-1"],
                                     ["--draw -1", "0 to 10000"])),
    "bad summary value": (lambda p, t: (["regress", p], ["summary.csv", _bad_summary(p), "N_U", "'lots'", "number"])),
    "bad summary value, export": (lambda p, t: (["export-params", p, "-o", t / "x.json"],
                                                 ["N_U", "'lots'", _bad_summary(p)])),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_input_exits_2_with_one_line_and_writes_nothing(case, fresh, tmp_path):
    (tmp_path / "empty").mkdir()
    before = sorted(p for p in tmp_path.rglob("*"))
    args, needles = BAD[case](fresh, tmp_path)
    if "bad summary value" in case:
        before = sorted(p for p in tmp_path.rglob("*"))
    assert_one_error_line(invoke(args), *needles)
    assert sorted(p for p in tmp_path.rglob("*")) == before  # no figures, no parameter file


def test_regress_of_csr_levels_and_what_refuses_them(tmp_path):
    """regress fits a table of stress-controlled runs in ln CSR and draws its CSR-N figure; fit-theta
    reads it (and fits nothing: a table has no cycles); export-params and an eps model refuse it with
    one line."""
    rng = np.random.default_rng(5)
    rows = [{"run_id": f"r{k}", "p0_kPa": 100.0, "csr": c, "control": "stress",
             "N_U": max(1, round(math.exp(-3 * math.log(c) - 2 + rng.normal(0, 0.2)))), "censored": False}
            for k, c in enumerate(np.repeat([0.2, 0.3, 0.4], 5))]
    data = tmp_path / "data"
    data.mkdir()
    pd.DataFrame(rows).to_csv(data / "csr.csv", index=False)
    res = invoke(["regress", data / "csr.csv", "--model", "csr", "-o", tmp_path / "figs", "--format", "json"])
    ok(res)
    doc = json.loads(res.stdout)
    fit = doc if isinstance(doc, dict) else doc[0]
    assert fit["model"] == "csr" and fit["n"] == 15 and abs(fit["a"] + 3) < 4 * fit["a_se"]
    assert (tmp_path / "figs" / "csr_n_fits.png").exists()
    assert sorted(p.name for p in data.iterdir()) == ["csr.csv"]
    assert_one_error_line(invoke(["regress", data / "csr.csv", "--model", "eps", "--no-figures"]), "--model eps",
                          "stress-controlled", "allowed csr")
    res = ok(invoke(["fit-theta", data / "csr.csv", "--no-figures", "--format", "csv"]))  # no cycles tables
    assert "15 no cycles table" in res.stderr and pd.read_csv(io.StringIO(res.stdout))["fitted"].sum() == 0
    assert_one_error_line(invoke(["export-params", data / "csr.csv", "-o", tmp_path / "p.toml"]),
                          "stress-controlled triaxial test")


def test_a_csr_table_without_a_control_column_and_regress_with(tmp_path):
    """A table of CSR and N_U alone is read as stress-controlled runs; regress --with refuses it."""
    rows = [{"p0_kPa": 100.0, "csr": c, "N_U": n, "censored": False}
            for c, n in ((0.2, 30), (0.2, 26), (0.3, 9), (0.3, 11), (0.4, 4), (0.4, 5))]
    path = tmp_path / "csr.csv"
    pd.DataFrame(rows).to_csv(path, index=False)
    res = ok(invoke(["regress", path, "--model", "csr", "--no-figures", "--format", "json"]))
    fit = json.loads(res.stdout)
    fit = fit if isinstance(fit, dict) else fit[0]
    assert fit["model"] == "csr" and fit["n"] == 6 and fit["a"] < 0
    assert_one_error_line(invoke(["regress", path, "--with", "pressure", "--no-figures"]), "--with pressure",
                          "CSR levels", "without --with")
