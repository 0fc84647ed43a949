"""The degradation law (eq. 4-5), its inverse, Miner's sum, and theta fitted back from synthetic runs."""

from __future__ import annotations

import math
import sys

import numpy as np
import pandas as pd
import pytest

from liqdem.analysis import load_campaign
from liqdem.analysis.degradation import (
    _jac_theta,
    cycles_to,
    damage_at,
    delta_s,
    fit_runs,
    fit_theta,
    miner_history,
    miner_sum,
    theta_statistics,
)
from liqdem.analysis.synthetic import make_campaign

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

# --- the law at hand-computed points ---------------------------------------------------------


@pytest.mark.parametrize("theta", [0.3, 0.7, 1.0, 1.6, 4.0])
def test_law_is_pinned_at_both_ends(theta):
    assert delta_s(0.0, theta) == pytest.approx(1.0, abs=1e-15)
    assert delta_s(1.0, theta) == pytest.approx(0.1, abs=1e-15)
    assert delta_s(1.0, theta, delta_f=0.25) == pytest.approx(0.25, abs=1e-15)


def test_theta_one_is_the_straight_line():
    D = np.linspace(0, 1, 11)
    np.testing.assert_allclose(delta_s(D, 1.0), 1.0 - 0.9 * D, atol=1e-15)


def test_law_values_by_hand():
    # theta = 0.5, D = 0.5: (1 - 0.5)^0.5 = 0.707107, 1 - that = 0.292893, squared 0.0857864
    assert delta_s(0.5, 0.5) == pytest.approx(1.0 - 0.9 * 0.0857864, abs=1e-6)  # 0.922808
    # theta = 2, D = 0.5: 1 - 0.25 = 0.75, sqrt = 0.866025
    assert delta_s(0.5, 2.0) == pytest.approx(1.0 - 0.9 * 0.866025, abs=1e-6)  # 0.220577
    # theta = 0.7, D = 0.25: 0.75^0.7 = 0.817604, 1 - that = 0.182396, ^(1/0.7) = 0.0879647
    assert delta_s(0.25, 0.7) == pytest.approx(1.0 - 0.9 * 0.0879647, abs=1e-6)  # 0.920832


def test_concave_below_one_convex_above():
    D = np.linspace(0.05, 0.95, 19)
    line = 1.0 - 0.9 * D
    assert np.all(delta_s(D, 0.7) > line)  # stays high, falls late (paper: theta < 1 for many cycles)
    assert np.all(delta_s(D, 1.5) < line)
    assert np.all(np.diff(delta_s(np.linspace(0, 1, 50), 0.7)) < 0)


def test_inverse_and_cycles_to():
    D = np.linspace(0, 1, 21)
    for theta in (0.4, 0.8, 1.0, 2.5):
        np.testing.assert_allclose(damage_at(delta_s(D, theta), theta), D, atol=1e-12)
    assert damage_at(0.55, 1.0) == pytest.approx(0.5)
    assert cycles_to(0.55, 20, 1.0) == pytest.approx(10.0)
    assert cycles_to(0.1, 37, 0.7) == pytest.approx(37.0)
    assert cycles_to(1.0, 37, 0.7) == pytest.approx(0.0)
    # theta = 0.5, delta = 0.922808 was reached at D = 0.5
    assert cycles_to(1.0 - 0.9 * 0.0857864, 30, 0.5) == pytest.approx(15.0, abs=1e-4)


def test_miner_sum_and_history():
    assert miner_sum([10, 5], [20, 10]) == pytest.approx(1.0)
    assert miner_sum([3, 4, 0], [12, 16, 2]) == pytest.approx(0.5)
    assert miner_sum([5], [math.inf]) == 0.0
    # constant amplitude: the history is the law itself, liquefied at cycle N_U
    h = miner_history(np.full(10, 10.0), 0.7)
    np.testing.assert_allclose(h["D"], np.arange(1, 11) / 10)
    np.testing.assert_allclose(h["delta_s"], delta_s(np.arange(1, 11) / 10, 0.7))
    assert h["liquefied"].tolist() == [False] * 9 + [True]
    # two blocks: 5 cycles at N_U = 10 (D = 0.5), then N_U = 4: two more cycles reach D = 1
    h = miner_history([10] * 5 + [4] * 3, 1.0)
    assert h["D"].iloc[4] == pytest.approx(0.5)
    assert h["D"].iloc[6] == pytest.approx(1.0)
    assert int(h.loc[h["liquefied"], "cycle"].iloc[0]) == 7
    assert h["delta_s"].iloc[-1] == pytest.approx(0.1)  # capped at delta_f past D = 1
    with pytest.raises(ValueError):
        miner_sum([1], [0])
    with pytest.raises(ValueError):
        delta_s(0.5, -1.0)


def test_analytic_jacobian_matches_finite_differences():
    D = np.array([0.0, 0.05, 0.3, 0.6, 0.95, 1.0])
    for theta in (0.3, 0.8, 1.7):
        h = 1e-6
        fd = (delta_s(D, theta + h) - delta_s(D, theta - h)) / (2 * h)
        np.testing.assert_allclose(_jac_theta(D, theta, 0.1), fd, atol=1e-7)


# --- theta fitted back ----------------------------------------------------------------------


def test_noise_free_curve_gives_theta_exactly():
    for n_u, theta in ((37, 0.69), (12, 0.83), (4, 0.9), (2, 0.75), (25, 1.4)):
        n = np.arange(1, n_u + 1)
        fit = fit_theta(n, delta_s(n / n_u, theta), n_u)
        assert fit.theta == pytest.approx(theta, rel=1e-6)
        assert fit.status == "fitted"


def test_one_point_before_liquefaction_fits_without_standard_error():
    fit = fit_theta([1], [delta_s(0.5, 0.8)], 2)  # only cycle 1 of N_U = 2: no residual dof
    assert fit.theta == pytest.approx(0.8, rel=1e-6)
    assert math.isnan(fit.theta_se)
    assert fit_theta([2], [0.1], 2).status == "too few cycles"  # only the pinned point D = 1


THETA = {(100.0, 0.07): 0.69, (100.0, 0.1): 0.83, (100.0, 0.22): 0.9, (200.0, 0.075): 0.72, (200.0, 0.2): 1.2}


def _true_theta(run_dir) -> float:
    with open(f"{run_dir}/run.toml", "rb") as fh:
        return tomllib.load(fh)["synthetic"]["theta"]


def _campaign(tmp_path_factory, name, **kw):
    path = tmp_path_factory.mktemp(name) / "camp"
    return make_campaign(path, **kw)


@pytest.fixture(scope="module")
def known_theta(tmp_path_factory):
    """Per condition a fixed theta, 24 runs each, delta_s noise 0.01 (relative to q_ref)."""
    paths = []
    for p0, strains in ((100.0, (0.07, 0.1, 0.22)), (200.0, (0.075, 0.2))):
        paths.append(_campaign(tmp_path_factory, f"theta{p0:g}", theta=THETA,
                               wohler={100: {"a": -1.95, "d": -1.57}, 200: {"a": -1.54, "d": -0.75}}[p0],
                               noise_sd=0.1, p0_kPa=(p0,), strain_pct=strains, runs_per_condition=24,
                               seed=int(p0), delta_s_noise=0.01))
    table = pd.concat([load_campaign(p) for p in paths], ignore_index=True)
    return table, fit_runs(table)


def test_theta_recovered_within_its_standard_error(known_theta):
    table, fits = known_theta
    ok = fits.loc[fits["status"] == "fitted"]
    assert len(ok) == len(fits) == 5 * 24
    truth = np.array([THETA[(p, e)] for p, e in zip(ok["p0_kPa"], ok["strain_amp_pct"], strict=True)])
    z = (ok["theta"].to_numpy() - truth) / ok["theta_se"].to_numpy()
    # the standard error is honest: ~68 % of the runs within 1 se, all within 4
    assert 0.55 < np.mean(np.abs(z) < 1) < 0.82, np.mean(np.abs(z) < 1)
    assert np.all(np.abs(z) < 4), z
    # and the estimate is close: within a few percent per run, within 1 % on the condition mean
    assert np.all(np.abs(ok["theta"].to_numpy() / truth - 1) < 0.08)
    stats = theta_statistics(fits)
    for r in stats.itertuples():
        true = THETA[(r.p0_kPa, r.strain_amp_pct)]
        assert abs(r.theta_mean - true) < max(3 * r.theta_mean_se, 1e-3), (r, true)
        assert abs(r.theta_mean / true - 1) < 0.01
        assert r.fitted == r.runs == 24


def test_theta_scatter_between_runs_recovered(tmp_path_factory):
    """Each run's theta lognormal around the mean with COV 0.06 (as Table 5's 0.07 % row)."""
    path = _campaign(tmp_path_factory, "thetacov", theta=0.69, theta_cov=0.06, wohler={"a": -1.95, "d": -1.57},
                     noise_sd=0.1, p0_kPa=(100.0,), strain_pct=(0.07,), runs_per_condition=60, seed=5)
    table = load_campaign(path)
    fits = fit_runs(table)
    truth = np.array([_true_theta(d) for d in table["run_dir"]])
    z = (fits["theta"].to_numpy() - truth) / fits["theta_se"].to_numpy()
    assert np.mean(np.abs(z) < 2) > 0.9
    st = theta_statistics(fits).iloc[0]
    assert st.theta_mean == pytest.approx(0.69, rel=0.03)
    assert st.theta_cov == pytest.approx(0.06, abs=0.015)


def test_runs_that_cannot_be_fitted_are_reported_not_dropped(tmp_path_factory):
    path = _campaign(tmp_path_factory, "unfit", theta=0.8, wohler={"a": -1.95, "d": -1.57}, noise_sd=0.3,
                     p0_kPa=(100.0,), strain_pct=(0.05, 0.3), runs_per_condition=12, seed=3, max_cycles=60)
    table = load_campaign(path)
    lost = table.loc[table["N_U"] >= 3, "run_id"].iloc[0]
    (path / "runs" / lost / "cycles.csv").unlink()
    fits = fit_runs(table, min_cycles=3)
    assert len(fits) == len(table)
    counts = fits["status"].value_counts().to_dict()
    n_cens = int(table["censored"].sum())
    assert n_cens > 0 and counts["censored"] == n_cens
    assert counts["too few cycles"] == int(((table["N_U"] < 3) & ~table["censored"]).sum()) > 0
    assert counts["no cycles table"] == 1
    st = theta_statistics(fits)
    assert st["runs"].sum() == len(table)
    assert (st["fitted"] + st["censored"] + st["too_few_cycles"] + st["other"]).sum() == len(table)
    assert np.all(np.isnan(fits.loc[fits["status"] != "fitted", "theta"]))
