"""theta of stress-controlled runs (CSR levels): the stiffness degradation index delta_N = DA_1 / DA_N
(Idriss et al. 1978), fitted with eq. 4 and each run's own delta_f, per CSR level; fit-theta on a
folder of such runs, its figures, and what it refuses.

The runs are written by hand from the law itself (a closed form), so that what is recovered is known:
the law relative to its first cycle, delta(N / N_U; theta, delta_f) / delta(1 / N_U), as the ratio of
secants (q_max - q_min) / DA of cycle N to cycle 1 (the stress amplitude held, or falling in the
last cycles as a servo at its rate cap lets it).
"""

from __future__ import annotations

import io
import math

import numpy as np
import pandas as pd
import pytest
import tomli_w
from click.testing import CliRunner
from helpers import assert_one_error_line

from liqdem.analysis import DataError, fit_theta_campaign
from liqdem.analysis.degradation import STIFFNESS, delta_s, fit_runs, stiffness_index, theta_statistics
from liqdem.cli import main


def invoke(args):
    return CliRunner().invoke(main, [str(a) for a in args])


def stress_run(folder, run_id, csr, theta, n_u, delta_f, *, p0=100.0, test="triaxial", censored=False,
               rows=None, noise=0.0, rng=None, flat=False, sag=1.0):
    """A complete stress-controlled run directory whose secant moduli follow the law relative to the
    first cycle; ``sag``: the stress range of the last three cycles as a fraction of the target."""
    run = folder / "runs" / run_id
    run.mkdir(parents=True)
    rows = rows or n_u
    n = np.arange(1, rows + 1, dtype=float)
    delta = delta_s(np.minimum(n / n_u, 1.0), theta, delta_f) / delta_s(1.0 / n_u, theta, delta_f)
    if noise:
        delta[1:] *= np.exp(noise * rng.standard_normal(rows - 1))
    if flat:  # no stiffness lost
        delta[:] = 1.0
    amp = np.full(rows, 2 * csr * p0 / 2)  # the stress amplitude, half the range
    amp[-3:] *= sag
    da = 0.1 * (amp / amp[0]) / delta  # E_N / E_1 = (range_N / DA_N) / (range_1 / DA_1) = delta
    hi, lo = ("tau_max_kPa", "tau_min_kPa") if test == "simple-shear" else ("q_max_kPa", "q_min_kPa")
    prefix = "gamma" if test == "simple-shear" else "eps"
    cycles = pd.DataFrame({"cycle": n.astype(int), hi: amp, lo: -amp, "delta_s": 1.0,
                           f"{prefix}_double_amplitude_pct": da, f"{prefix}_single_amplitude_pct": 0.5 * da,
                           "r_u_max": np.minimum(1.0, 1.0 - delta)})
    cycles.to_csv(run / "cycles.csv", index=False)
    doc = {"kind": "cyclic", "status": "complete",
           "config": {"sample": {"pressure_kPa": p0, "seed": 1},
                      "cyclic": {"control": "stress", "test": test, "csr": csr, "max_cycles": rows}},
           "summary": {"csr": csr, "p0_kPa": p0, "N_U": "censored" if censored else int(n_u), "censored": censored,
                       "cycles_run": rows, "max_cycles": rows, "e0": 0.608}}
    (run / "run.toml").write_text(tomli_w.dumps(doc))
    return run


@pytest.mark.parametrize("theta", [0.4, 1.0, 2.5])
def test_the_law_is_recovered_from_the_secant_moduli(tmp_path, theta):
    """delta_N of runs written from the law gives its theta back, and delta_f is the run's own delta_N
    at N_U, also where the stress range sags in the last cycles (the secant, not the strain alone)."""
    for k, (n_u, sag) in enumerate(((60, 1.0), (25, 1.0), (25, 0.75))):
        stress_run(tmp_path, f"r{k}", 0.2, theta, n_u, 0.03, sag=sag)
    fits = fit_runs(fit_theta_campaign(tmp_path).table).set_index("run_id")
    assert (fits["index"] == STIFFNESS).all() and (fits["status"] == "fitted").all()
    d1 = {60: delta_s(1 / 60, theta, 0.03), 25: delta_s(1 / 25, theta, 0.03)}
    assert fits["delta_f"].to_numpy() == pytest.approx([0.03 / d1[60], 0.03 / d1[25], 0.03 / d1[25]], rel=1e-9)
    assert fits["theta"].to_numpy() == pytest.approx(theta, rel=1e-4)
    assert (fits["rmse"] < 1e-6).all()


def test_stiffness_index_is_the_secant_ratio():
    cycles = pd.DataFrame({"cycle": [1, 2, 3, 4], "tau_max_kPa": [10.0, 10.0, 8.0, 10.0],
                           "tau_min_kPa": [-10.0, -10.0, -8.0, -10.0],
                           "gamma_double_amplitude_pct": [0.2, 0.4, 0.8, 0.0]})
    d = stiffness_index(cycles).to_numpy()
    assert d[0] == 1.0 and d[1] == 0.5 and d[2] == pytest.approx(0.2) and math.isnan(d[3])
    with pytest.raises(ValueError, match="no stiffness columns"):
        stiffness_index(pd.DataFrame({"cycle": [1], "delta_s": [1.0]}))


def test_runs_that_cannot_be_fitted_say_why(tmp_path):
    """Each run the law cannot be fitted to has its own status, counted in its level, and none stops the
    command: too few cycles (N_U < 3: the shape lies in the cycles between the first and N_U), no first
    cycle, no cycle N_U, no stiffness columns, no stiffness loss."""
    stress_run(tmp_path, "ok", 0.2, 0.8, 20, 0.05)
    stress_run(tmp_path, "two", 0.2, 0.8, 2, 0.05)
    for name, drop in (("no-first", lambda c: c.loc[c["cycle"] != 1]), ("no-nu", lambda c: c.loc[c["cycle"] != 12]),
                       ("no-cols", lambda c: c.drop(columns=["q_min_kPa"]))):
        run = stress_run(tmp_path, name, 0.2, 0.8, 12, 0.05)
        drop(pd.read_csv(run / "cycles.csv")).to_csv(run / "cycles.csv", index=False)
    stress_run(tmp_path, "flat", 0.2, 0.8, 12, 0.05, flat=True)
    rep = fit_theta_campaign(tmp_path)
    status = rep.runs.set_index("run_id")["status"].to_dict()
    assert status == {"ok": "fitted", "two": "too few cycles", "no-first": "no first cycle", "no-nu": "no cycle N_U",
                      "no-cols": "no stiffness columns", "flat": "no stiffness loss"}
    row = rep.conditions.iloc[0]
    assert (row["fitted"], row["too_few_cycles"], row["other"]) == (1, 1, 4)


def test_an_unreadable_run_in_a_csr_campaign_is_counted_not_a_failure(tmp_path):
    """A campaign records a run it cannot read without its test or CSR: the complete runs decide that
    the folder holds stress-controlled runs, and the unreadable one is counted, not fitted."""
    for j in range(3):
        stress_run(tmp_path, f"r{j}", 0.2, 0.8, 15 + j, 0.05)
    rows = [{"run_id": f"r{j}", "p0_kPa": 100.0, "csr": 0.2, "test": "triaxial", "control": "stress",
             "status": "complete", "N_U": 15 + j, "censored": False, "cycles_run": 15 + j, "max_cycles": 15 + j}
            for j in range(3)]
    rows.append({"run_id": "lost", "p0_kPa": 100.0, "status": "unreadable"})
    for r in rows:
        r["strain_amp_pct"] = None  # a summary of CSR levels: the column is there, empty
    pd.DataFrame(rows).to_csv(tmp_path / "summary.csv", index=False)
    res = invoke(["fit-theta", tmp_path, "--format", "csv", "--no-figures"])
    assert res.exit_code == 0, (res.stderr, res.exception)
    table = pd.read_csv(io.StringIO(res.stdout))
    assert table["fitted"].sum() == 3 and table["runs"].sum() == 4


def test_statistics_per_csr_level_with_scatter(tmp_path):
    """Per CSR level: the mean theta of runs drawn around it lies within 3 standard errors of the mean;
    censored runs and a run with no stiffness loss are counted, not fitted."""
    rng = np.random.default_rng(11)
    truth = {0.15: 0.5, 0.25: 1.5}
    for csr, theta in truth.items():
        for j in range(8):
            stress_run(tmp_path, f"c{csr}-{j}", csr, theta * math.exp(0.1 * rng.standard_normal()),
                       int(rng.integers(15, 40)), 0.04, test="simple-shear", noise=0.01, rng=rng)
    stress_run(tmp_path, "cens", 0.15, 1.0, 30, 0.04, censored=True, test="simple-shear")
    stress_run(tmp_path, "flat", 0.25, 1.0, 10, 0.5, test="simple-shear", flat=True)
    rep = fit_theta_campaign(tmp_path)
    cond = rep.conditions.set_index("csr")
    assert list(cond.index) == [0.15, 0.25] and cond["strain_amp_pct"].isna().all()
    for csr, theta in truth.items():
        r = cond.loc[csr]
        assert r["fitted"] == 8 and abs(r["theta_mean"] - theta) < 3 * r["theta_mean_se"] + 0.02 * theta
        runs = rep.runs.loc[(rep.runs["csr"] == csr) & (rep.runs["status"] == "fitted")]
        assert r["delta_f_mean"] == pytest.approx(runs["delta_f"].mean()) and 0.04 < r["delta_f_mean"] < 0.06
    assert cond.loc[0.15, "censored"] == 1 and cond.loc[0.25, "other"] == 1
    assert rep.runs.set_index("run_id").loc["flat", "status"] == "no stiffness loss"


def test_fit_theta_cli_on_csr_levels_with_figures(tmp_path):
    data = tmp_path / "camp"
    for j, csr in enumerate((0.2, 0.2, 0.3)):
        stress_run(data, f"r{j}", csr, 0.8, 20 - 5 * j, 0.05)
    res = invoke(["fit-theta", data, "--format", "csv", "-o", tmp_path / "figs"])
    assert res.exit_code == 0, res.stderr
    table = pd.read_csv(io.StringIO(res.stdout))
    assert list(table["csr"]) == [0.2, 0.3] and list(table["fitted"]) == [2, 1]
    assert "stiffness degradation index" in res.stderr
    assert (tmp_path / "figs" / "fig7_degradation_mean_p100kPa.png").exists()
    assert (tmp_path / "figs" / "fig8_degradation_runs_p100kPa.png").exists()
    table = invoke(["fit-theta", data, "--no-figures"])
    assert table.exit_code == 0 and "CSR" in table.stdout and "eps %" not in table.stdout


def test_a_folder_mixing_csr_and_strain_runs_is_refused(tmp_path):
    from liqdem.analysis.synthetic import make_campaign

    data = make_campaign(tmp_path / "camp", theta=0.8, p0_kPa=(100.0,), strain_pct=(0.1,), runs_per_condition=2,
                         seed=1)
    (data / "summary.csv").unlink()  # the folder is read run by run
    stress_run(data, "csr-run", 0.2, 0.8, 20, 0.05)
    assert_one_error_line(invoke(["fit-theta", data, "--no-figures"]), "one loading level")
    fits = pd.concat([fit_runs(fit_theta_campaign(data / "runs" / "csr-run").table),
                      fit_runs(fit_theta_campaign(data / "runs" / "p100-e0.1-000").table)])
    with pytest.raises(DataError, match="strain- and stress-controlled"):
        theta_statistics(fits)
