"""Random gradings (paper, section 3.1): each curve valid, an ensemble reproduces Table 2."""

from __future__ import annotations

import numpy as np
import pytest

from liqdem import psd
from liqdem.psd import GradingError

# Table 2 of the paper (mm, mean % passing, COV)
SIEVES = [0.075, 0.106, 0.150, 0.250, 0.300, 0.425, 0.850]
MEAN = [0, 2.303, 12.937, 71.742, 87.089, 99.677, 100]
COV = [0, 0.067, 0.050, 0.029, 0.023, 0.007, 0]


def ensemble(n, seed, **kw):
    rng = np.random.default_rng(seed)
    kw.setdefault("mean", psd.ottawa_f65())  # the defaults, read once (not once per curve)
    kw.setdefault("cov", psd.ottawa_f65_cov())
    return np.array([psd.random_grading(rng, **kw).passing_pct for _ in range(n)])


def stats(curves):
    mean = curves.mean(axis=0)
    sd = curves.std(axis=0, ddof=1)
    cov = np.divide(sd, mean, out=np.zeros_like(sd), where=mean > 0)
    return mean, cov


def test_defaults_are_table_2():
    g = psd.ottawa_f65()
    np.testing.assert_allclose(g.diameters_mm, SIEVES)
    np.testing.assert_allclose(g.passing_pct, MEAN)
    np.testing.assert_allclose(psd.ottawa_f65_cov(), COV)


def test_each_curve_is_a_valid_grading():
    rng = np.random.default_rng(1)
    mean, cov = psd.ottawa_f65(), psd.ottawa_f65_cov()
    for _ in range(300):
        g = psd.random_grading(rng, mean, cov)
        p = g.passing_pct
        assert p[0] == 0.0 and p[-1] == 100.0
        assert np.all(np.diff(p) >= 0)
        np.testing.assert_allclose(g.diameters_mm, SIEVES)
        st = g.statistics()  # usable: D10..D80 inside the curve's range
        assert 0.075 < st["D10_mm"] < st["D50_mm"] < st["D80_mm"] < 0.85


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_ensemble_of_500_reproduces_table_2(seed):
    mean, cov = stats(ensemble(500, seed))
    assert np.max(np.abs(mean - MEAN)) < 1.0, mean
    for k, target in enumerate(COV):
        if target == 0:
            assert cov[k] == 0.0
        else:
            assert abs(cov[k] / target - 1.0) < 0.25, (SIEVES[k], cov[k], target)


def test_ensemble_unbiased_at_the_0425_sieve():
    # mean 99.677 %, COV 0.007: one standard deviation (0.70 pp) is twice the mean retained
    # fraction (0.32 %); clipping a symmetric perturbation at 100 % would bias the mean down
    # and the COV down. A large ensemble must sit on Table 2 there (and everywhere).
    mean, cov = stats(ensemble(20000, 11))
    np.testing.assert_allclose(mean, MEAN, atol=0.06)
    nz = np.array(COV) > 0
    np.testing.assert_allclose(cov[nz], np.array(COV)[nz], rtol=0.05)


def test_naive_clipping_would_fail_where_ours_passes():
    # the reason for the construction: a normal perturbation clipped at 100 % is biased at 0.425 mm
    rng = np.random.default_rng(5)
    clipped = np.minimum(99.677 * (1 + 0.007 * rng.standard_normal(20000)), 100.0)
    assert 99.677 - clipped.mean() > 0.1  # biased by more than 20 standard errors
    assert clipped.std() / clipped.mean() < 0.75 * 0.007  # COV more than 25 % low


def test_scale_factor_and_mean_curve():
    mean, cov = stats(ensemble(4000, 3, scale=0.5))
    nz = np.array(COV) > 0
    np.testing.assert_allclose(cov[nz], 0.5 * np.array(COV)[nz], rtol=0.1)
    np.testing.assert_allclose(mean, MEAN, atol=0.2)
    g = psd.random_grading(np.random.default_rng(0), scale=0.0)
    np.testing.assert_allclose(g.passing_pct, MEAN)


def test_reproducible_from_the_generator():
    a = psd.random_grading(np.random.default_rng(42)).passing_pct
    b = psd.random_grading(np.random.default_rng(42)).passing_pct
    c = psd.random_grading(np.random.default_rng(43)).passing_pct
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_custom_mean_curve():
    mean = psd.Grading([0.1, 0.2, 0.4, 0.8], [0, 30, 80, 100])
    curves = ensemble(3000, 9, mean=mean, cov=[0, 0.1, 0.03, 0])
    m, c = stats(curves)
    np.testing.assert_allclose(m, [0, 30, 80, 100], atol=0.5)
    np.testing.assert_allclose(c[1:3], [0.1, 0.03], rtol=0.1)


def test_infeasible_cov_is_refused():
    with pytest.raises(GradingError, match="COV too large"):
        psd.random_grading(np.random.default_rng(0), scale=100.0)
    with pytest.raises(GradingError, match="one COV per sieve"):
        psd.random_grading(np.random.default_rng(0), cov=[0.1, 0.2])
    with pytest.raises(GradingError, match=">= 0"):
        psd.random_grading(np.random.default_rng(0), scale=-1.0)
