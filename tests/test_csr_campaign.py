"""CSR levels end to end on real DEM runs: a montecarlo campaign of stress-controlled tests (its
summary, report and CSR-N regression), and the calibration's evaluator on CSR-N points. Small,
fast specimens: what is asserted holds for any realization (the criteria's bookkeeping, the
continuous N against the integer one). The cycle caps leave room: CSR 0.6 on 150-particle
packings at e 0.608 +- 0.005 took N = 2 to 14 cycles to 2.5 % single amplitude over seeds 1-8
(0.083 Hz), against caps of 40."""

from __future__ import annotations

import json
import math
import textwrap

import pandas as pd
import pytest
from helpers import run_cli

from liqdem.store import RunDir

pytestmark = pytest.mark.slow

CAMPAIGN = """
[campaign]
name = "tiny-csr"
pressures_kPa = [100]
csr = [0.45, 0.6]
specimens = 2
seed = 7
particles = 150
frequency_Hz = 0.25
max_cycles = 40

[base.sample]
void_ratio_tolerance = 0.005

[base.cyclic]
samples_per_cycle = 50
timeseries_per_cycle = 10
"""


liqdem = run_cli  # the command line in a process of its own


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    root = tmp_path_factory.mktemp("csr-campaign")
    path = root / "tiny-csr.toml"
    path.write_text(textwrap.dedent(CAMPAIGN))
    out = root / "mc"
    res = liqdem("montecarlo", path, "-o", out, "--workers", "2", "--format", "json")
    assert res.returncode == 0, res.stderr
    return out, res


def test_csr_campaign_runs_stress_controlled_tests(campaign):
    out, res = campaign
    summary = pd.read_csv(out / "summary.csv", dtype={"run_id": str})
    assert list(summary["run_id"]) == ["p100-c0.45-k000", "p100-c0.45-k001", "p100-c0.6-k000", "p100-c0.6-k001"]
    assert (summary["status"] == "complete").all()
    assert (summary["control"] == "stress").all() and summary["strain_amp_pct"].isna().all()
    for row in summary.itertuples():
        doc = RunDir(out / "runs" / row.run_id).read()
        s = doc["summary"]
        assert doc["config"]["cyclic"]["control"] == "stress" and doc["config"]["cyclic"]["csr"] == row.csr
        assert s["q_amplitude_kPa"] == pytest.approx(2 * row.csr * s["p0_kPa"], rel=1e-9)
        # N_U of the summary is N at the campaign's criterion (2.5 % single amplitude by default)
        n = s["N_single_amplitude"]
        assert (row.censored and n == "censored") or (not row.censored and row.N_U == n)
        cycles = pd.read_csv(out / "runs" / row.run_id / "cycles.csv")
        if not row.censored:
            assert cycles["eps_single_amplitude_pct"].iloc[int(row.N_U) - 1] >= 2.5
            assert (cycles["eps_single_amplitude_pct"].iloc[:int(row.N_U) - 1] < 2.5).all()
    assert (~summary["censored"]).any()  # the bookkeeping above was checked on liquefied runs too
    stats = json.loads(res.stdout)
    rows = stats if isinstance(stats, list) else [stats]
    assert [r["csr"] for r in rows] == [0.45, 0.6] and all("strain_amp_pct" not in r for r in rows)


def test_csr_campaign_report_and_regression(campaign, tmp_path):
    out, _ = campaign
    res = liqdem("montecarlo", "report", out, "--figures", tmp_path / "rep", "--format", "json")
    assert res.returncode == 0, res.stderr
    nu = json.loads(res.stdout)["nu"]
    assert {r["csr"] for r in nu} == {0.45, 0.6}
    # the paper's tests were strain-controlled: nothing of its Tables 3-4 stands beside CSR levels
    assert all(r["NU_mean_paper"] is None or math.isnan(r["NU_mean_paper"]) for r in nu)
    assert (tmp_path / "rep" / "csr_n_p100kPa.png").exists()
    assert not (tmp_path / "rep" / "fig3_6_eps_nu_p100kPa.png").exists()
    res = liqdem("regress", out, "--model", "csr", "--censored", "tobit", "-o", tmp_path / "figs", "--format", "json")
    assert res.returncode == 0, res.stderr
    fit = json.loads(res.stdout)
    fit = fit if isinstance(fit, dict) else fit[0]
    assert fit["model"] == "csr" and fit["n"] == 4
    assert (tmp_path / "figs" / "csr_n_fits.png").exists()
    # theta of the stiffness degradation index per CSR level: every run counted, a fitted theta in bounds
    res = liqdem("fit-theta", out, "--no-figures", "--format", "json")
    assert res.returncode == 0 and "stiffness degradation index" in res.stderr, res.stderr
    levels = json.loads(res.stdout)
    assert sorted(r["csr"] for r in levels) == [0.45, 0.6] and sum(r["runs"] for r in levels) == 4
    for r in levels:
        assert r["fitted"] + r["censored"] + r["too_few_cycles"] + r["other"] == r["runs"]
        assert not r["fitted"] or 0.05 <= r["theta_mean"] <= 10.0
    res = liqdem("export-params", out, "-o", tmp_path / "p.toml")
    assert res.returncode == 2 and "stress-controlled" in res.stderr and "Traceback" not in res.stderr


def test_evaluator_on_a_csr_point(tmp_path, monkeypatch):
    """The calibration's DEM test of a CSR-N point: a stress-controlled run whose continuous N has the
    run's integer N at the criterion as its ceiling."""
    from liqdem import calibration as K
    from liqdem import measurements as M
    from liqdem.calibration.evaluator import Evaluator
    from liqdem.config import Config

    monkeypatch.setenv("LIQDEM_CACHE", str(tmp_path / "cache"))
    data = tmp_path / "data"
    data.mkdir()
    pd.DataFrame({"test_id": ["loose-0.6"], "CSR": [0.6], "N_U": [20], "criterion": ["single-amplitude"],
                  "p0_kPa": [100.0], "e0": [0.608]}).to_csv(data / "csr.csv", index=False)
    meas = M.load([data / "csr.csv"], kind="csr")
    settings = K.Settings(particles=150, rate_factor=10.0, max_cycles=40, void_ratio_tolerance=0.005)
    plan, _ = K.plan_of(meas, settings, 100.0)
    ev = Evaluator(tmp_path / "cal", Config().to_dict(), settings, plan)
    model = ev.observe({})
    assert model["observable"].tolist() == ["N_U"]
    row = ev.records[0]
    assert row["kind"] == "csr" and not row["censored"]
    doc = RunDir(tmp_path / "cal" / row["run_dir"]).read()
    assert doc["config"]["cyclic"]["control"] == "stress" and doc["config"]["cyclic"]["csr"] == 0.6
    assert math.ceil(model["model"].iloc[0]) == doc["summary"]["N_single_amplitude"]
    res = K.residuals(K.measured_observables(meas, plan), model)
    assert res["error"].iloc[0] == pytest.approx(math.log(19.5 / model["model"].iloc[0]))
