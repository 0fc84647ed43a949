"""theta of stress-controlled runs (CSR levels): the stiffness degradation index delta_N = DA_1 / DA_N
(Idriss et al. 1978), fitted with eq. 4 and each run's own delta_f, per CSR level; fit-theta on a
folder of such runs, its figures, and what it refuses.

The runs are written by hand from the law itself (a closed form), so that what is recovered is known:
double amplitudes DA_N = DA_1 / delta(N / N_U; theta, delta_f) for N >= 2, DA_1 the first cycle's.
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

from liqdem.analysis import fit_theta_campaign
from liqdem.analysis.degradation import STIFFNESS, delta_s, fit_runs, stiffness_index, theta_statistics
from liqdem.cli import main


def invoke(args):
    return CliRunner().invoke(main, [str(a) for a in args])


def stress_run(folder, run_id, csr, theta, n_u, delta_f, *, p0=100.0, test="triaxial", censored=False,
               rows=None, noise=0.0, rng=None, flat=False):
    """A complete stress-controlled run directory whose double amplitudes follow the law."""
    run = folder / "runs" / run_id
    run.mkdir(parents=True)
    rows = rows or n_u
    n = np.arange(1, rows + 1, dtype=float)
    delta = delta_s(np.minimum(n / n_u, 1.0), theta, delta_f)
    delta[0] = 1.0  # the first cycle is the reference
    if flat:  # no stiffness lost
        delta[:] = 1.0
    if noise:
        delta[1:] *= np.exp(noise * rng.standard_normal(rows - 1))
    da1 = 0.1
    prefix = "gamma" if test == "simple-shear" else "eps"
    cycles = pd.DataFrame({"cycle": n.astype(int), "q_max_kPa": 2 * csr * p0, "delta_s": 1.0,
                           f"{prefix}_double_amplitude_pct": da1 / delta,
                           f"{prefix}_single_amplitude_pct": 0.5 * da1 / delta,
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
def test_the_law_is_recovered_from_the_double_amplitudes(tmp_path, theta):
    """delta_N = DA_1 / DA_N of runs written from the law gives its theta back, and delta_f is the run's
    own delta_N at N_U; the first cycle's delta_N = 1 (not the law's delta(1 / N_U)) biases theta only
    a little for runs of many cycles, more for few."""
    for k, n_u in enumerate((60, 25)):
        stress_run(tmp_path, f"r{k}", 0.2, theta, n_u, 0.03)
    fits = fit_runs(fit_theta_campaign(tmp_path).table)
    assert (fits["index"] == STIFFNESS).all() and (fits["status"] == "fitted").all()
    assert np.allclose(fits["delta_f"], 0.03)
    long, short = fits.set_index("run_id").loc[["r0", "r1"], "theta"]
    assert long == pytest.approx(theta, rel=0.03)
    assert short == pytest.approx(theta, rel=0.1)
    assert short <= long <= theta * (1 + 1e-6)  # the bias is towards low values, and less with more cycles


def test_stiffness_index_is_da1_over_da():
    cycles = pd.DataFrame({"cycle": [1, 2, 3], "gamma_double_amplitude_pct": [0.2, 0.4, 0.0]})
    d = stiffness_index(cycles).to_numpy()
    assert d[0] == 1.0 and d[1] == 0.5 and math.isnan(d[2])
    with pytest.raises(ValueError, match="double_amplitude"):
        stiffness_index(pd.DataFrame({"cycle": [1], "delta_s": [1.0]}))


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
        assert r["delta_f_mean"] == pytest.approx(0.04, rel=0.05)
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
    with pytest.raises(ValueError, match="strain- and stress-controlled"):
        theta_statistics(fits)
