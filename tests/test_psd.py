"""Grading curves: the Ottawa F-65 statistics by hand, specimens drawn from curves, bad curves."""

from __future__ import annotations

import numpy as np
import pytest

from liqdem import psd
from liqdem.psd import Grading, GradingError

# Linear interpolation in the diameter between the sieves of Table 2 (mm, % passing):
#   D10 between 0.106/2.303 and 0.150/12.937: 0.106 + 0.044 * (10 - 2.303) / 10.634   = 0.137848
#   D50 between 0.150/12.937 and 0.250/71.742: 0.150 + 0.100 * (50 - 12.937) / 58.805  = 0.213027
#   D60 same sieves:                            0.150 + 0.100 * (60 - 12.937) / 58.805  = 0.230032
#   D80 between 0.250/71.742 and 0.300/87.089: 0.250 + 0.050 * (80 - 71.742) / 15.347  = 0.276904
#   passing(0.2 mm) = 12.937 + 0.5 * 58.805 = 42.3395  ->  CC = 57.6605 %
D10, D50, D60, D80 = 0.137848, 0.213027, 0.230032, 0.276904


def test_ottawa_f65_curve_statistics():
    st = psd.ottawa_f65().statistics()
    assert st["D10_mm"] == pytest.approx(D10, abs=2e-6)
    assert st["D50_mm"] == pytest.approx(D50, abs=2e-6)
    assert st["D60_mm"] == pytest.approx(D60, abs=2e-6)
    assert st["D80_mm"] == pytest.approx(D80, abs=2e-6)
    assert st["Cu"] == pytest.approx(D60 / D10, rel=1e-5)  # 1.66874
    assert st["CC_pct"] == pytest.approx(57.6605, abs=1e-9)


def test_ottawa_f65_curve_shape():
    g = psd.ottawa_f65()
    np.testing.assert_allclose(g.diameters_mm, [0.075, 0.106, 0.150, 0.250, 0.300, 0.425, 0.850])
    np.testing.assert_allclose(g.passing_pct, [0, 2.303, 12.937, 71.742, 87.089, 99.677, 100])
    assert g.passing(0.2) == pytest.approx(42.3395, abs=1e-9)
    assert g.diameter_at(0.0) == pytest.approx(0.075)
    assert g.diameter_at(100.0) == pytest.approx(0.850)
    assert g.d_min == 0.075 and g.d_max == 0.850
    assert psd.ottawa_f65_cov().shape == (7,)


@pytest.mark.parametrize("seed", [1, 2, 3, 4, 5])
def test_specimen_by_mass_reproduces_d50_d80(seed):
    g = psd.ottawa_f65()
    d = g.draw_diameters(3000, np.random.default_rng(seed), by="mass")
    assert d.shape == (3000,)
    assert np.all((d >= 0.075) & (d <= 0.850))
    st = psd.specimen_statistics(d, by="mass")
    assert st["D50_mm"] == pytest.approx(D50, rel=0.03)
    assert st["D80_mm"] == pytest.approx(D80, rel=0.03)
    assert st["D10_mm"] == pytest.approx(D10, rel=0.03)
    # and the whole curve, by mass, within a percentage point at every sieve
    np.testing.assert_allclose(psd.specimen_curve(d, g.diameters_mm, by="mass"), g.passing_pct,
                               atol=1.0)


@pytest.mark.parametrize("stratified,tol", [(True, 0.1), (False, 3.0)])
def test_specimen_by_number_follows_the_curve_in_count(stratified, tol):
    g = psd.ottawa_f65()
    for seed in (1, 2, 3):
        d = g.draw_diameters(3000, np.random.default_rng(seed), by="number", stratified=stratified)
        # percent of the particles (by count) finer than each sieve
        counted = np.array([(d < s).mean() * 100 for s in g.diameters_mm])
        np.testing.assert_allclose(counted, g.passing_pct, atol=tol)


def test_by_mass_and_by_number_on_one_segment():
    # one segment 0.1-0.2 mm, 0 -> 100 %. By number: uniform, mean 0.15, half finer than 0.15.
    # By mass: mass fraction finer than D is linear in D, so the number density is ~ D^-3 and the
    # count fraction finer than 0.15 is (0.1^-2 - 0.15^-2) / (0.1^-2 - 0.2^-2) = 0.740741.
    g = Grading([0.1, 0.2], [0.0, 100.0])
    d = g.draw_diameters(20000, np.random.default_rng(1), by="number")
    assert d.mean() == pytest.approx(0.15, abs=1e-4)
    assert (d < 0.15).mean() == pytest.approx(0.5, abs=1e-3)
    d = g.draw_diameters(20000, np.random.default_rng(1), by="mass")
    assert (d < 0.15).mean() == pytest.approx((100 - 1 / 0.0225) / 75, abs=1e-3)
    assert psd.specimen_curve(d, [0.15], by="mass")[0] == pytest.approx(50.0, abs=0.1)


def test_draw_is_reproducible_and_seed_dependent():
    g = psd.ottawa_f65()
    a = g.draw_diameters(500, np.random.default_rng(9))
    b = g.draw_diameters(500, np.random.default_rng(9))
    c = g.draw_diameters(500, np.random.default_rng(10))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_draw_rejects_bad_arguments():
    g = psd.ottawa_f65()
    with pytest.raises(ValueError, match="at least 1"):
        g.draw_diameters(0, np.random.default_rng(1))
    with pytest.raises(ValueError, match="mass' or 'number"):
        g.draw_diameters(10, np.random.default_rng(1), by="volume")


@pytest.mark.parametrize("diameters,passing,match", [
    ([0.1, 0.2, 0.3], [0, 60, 50], "must not decrease"),
    ([0.1, 0.2, 0.3], [0, 50, 90], "100"),
    ([0.1, 0.2, 0.3], [5, 50, 100], "0 at the finest"),
    ([0.1, 0.3, 0.2], [0, 50, 100], "increasing"),
    ([0.1, 0.1, 0.2], [0, 50, 100], "increasing"),
    ([-0.1, 0.1, 0.2], [0, 50, 100], "positive"),
    ([0.1, 0.2, 0.3], [0, np.nan, 100], "finite"),
    ([0.1], [100], "at least two"),
    ([0.1, 0.2], [0, 50, 100], "at least two"),
])
def test_invalid_gradings_raise(diameters, passing, match):
    with pytest.raises(GradingError, match=match):
        Grading(diameters, passing, name="bad")


def test_read_grading_errors(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("diameter_mm,percent\n0.1,0\n0.2,100\n")
    with pytest.raises(GradingError, match="passing_pct"):
        psd.read_grading(bad)
    with pytest.raises(GradingError, match="cannot read"):
        psd.read_grading(tmp_path / "missing.csv")
    dec = tmp_path / "dec.csv"
    dec.write_text("# a comment\ndiameter_mm,passing_pct\n0.1,0\n0.2,70\n0.3,60\n0.4,100\n")
    with pytest.raises(GradingError, match="must not decrease"):
        psd.read_grading(dec)
    good = tmp_path / "good.csv"
    good.write_text("# a comment\ndiameter_mm,passing_pct\n0.1,0\n0.2,50\n0.4,100\n")
    g = psd.read_grading(good)
    assert g.statistics()["D50_mm"] == pytest.approx(0.2)
    assert g.diameter_at(75.0) == pytest.approx(0.3)
