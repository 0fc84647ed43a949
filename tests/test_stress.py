"""Stress, coordination and void ratio of simple-cubic lattices, computed by hand.

Eight equal spheres of radius R at the reduced positions {1/4, 3/4}^3 of a cube of side 2a form a
simple-cubic lattice of spacing a. With a = 2R (1 - x) every sphere touches its six neighbours
(two of them are the same sphere seen through two images), the overlap is 2R - a = 2 R x and
Fn = kn 2 R x with kn = E R. Along x there are 8 contacts (8 spheres x 2 / 2), each with
F_x d_x = Fn a, in a volume V = 8 a^3:

    sigma_xx = 8 Fn a / (8 a^3) = Fn / a^2 = E x / (2 (1 - x)^2).

The void ratio is e = (V - Vs) / Vs = a^3 / (4/3 pi R^3) - 1 = 6 (1 - x)^3 / pi - 1.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from conftest import DENSITY, E, R, mat_vector

from liqdem.dem import SAMPLE_FIELDS, System, strain_control

CORNERS = np.array(list(itertools.product((0.25, 0.75), repeat=3)))


def lattice(H, mat=None, **kw):
    mat = mat_vector() if mat is None else mat
    return System(np.full(8, R), H, CORNERS, mat, DENSITY, damping=0.0, dt=1e-3, **kw)


@pytest.mark.parametrize("x", [1e-3, 1e-2, 5e-2])
def test_simple_cubic_lattice_stress(x):
    a = 2 * R * (1 - x)
    sysm = lattice(np.eye(3) * 2 * a)
    m = sysm.measure()
    assert m["contacts"] == 24
    assert m["coordination"] == pytest.approx(6.0)
    sigma = E * x / (2 * (1 - x) ** 2)  # x = 1e-2: 51015.2 Pa
    np.testing.assert_allclose(m["stress"], sigma * np.eye(3), rtol=1e-9, atol=1e-9 * sigma)
    assert m["unbalanced"] < 1e-9  # every sphere is pushed equally from both sides
    assert m["void_ratio"] == pytest.approx(6 * (1 - x) ** 3 / math.pi - 1, rel=1e-12)


def test_void_ratio_of_touching_lattice():
    # x = 0: the classic simple-cubic packing, e = 6 / pi - 1 = 0.909859
    sysm = lattice(np.eye(3) * 4 * R)
    m = sysm.measure()
    assert m["void_ratio"] == pytest.approx(0.9098593171027440, rel=1e-12)
    volume, solid = (4 * R) ** 3, 8 * 4.0 / 3.0 * math.pi * R**3
    assert m["void_ratio"] == pytest.approx((volume - solid) / solid, rel=1e-12)


def test_orthorhombic_lattice_stress():
    # spacings a_x = 1.98 R, a_y = 1.99 R overlap; a_z = 2.05 R does not touch
    ax, ay, az = 1.98 * R, 1.99 * R, 2.05 * R
    sysm = lattice(np.diag([2 * ax, 2 * ay, 2 * az]))
    m = sysm.measure()
    assert m["contacts"] == 16
    kn = E * R
    vol = ax * ay * az  # 8 contacts per axis, V = 8 ax ay az
    expected = np.diag([kn * (2 * R - ax) * ax / vol, kn * (2 * R - ay) * ay / vol, 0.0])
    # sigma_xx = 1e5 * 2e-5 * 1.98e-3 / (1.98 * 1.99 * 2.05e-9) = 490.2 kPa
    assert expected[0, 0] == pytest.approx(490.2e3, rel=1e-3)
    np.testing.assert_allclose(m["stress"], expected, rtol=1e-9, atol=1e-6)


def test_same_lattice_in_a_sheared_cell():
    # columns 2a e_x, 2a (e_x + e_y), 2a e_z span the same lattice: the same stress
    x = 1e-2
    a = 2 * R * (1 - x)
    H = 2 * a * np.array([[1.0, 1.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    sysm = lattice(H)
    m = sysm.measure()
    assert m["contacts"] == 24
    sigma = E * x / (2 * (1 - x) ** 2)
    np.testing.assert_allclose(m["stress"], sigma * np.eye(3), rtol=1e-9, atol=1e-9 * sigma)
    assert m["unbalanced"] < 1e-9


def test_loose_lattice_carries_no_stress():
    sysm = lattice(np.eye(3) * 4.02 * R)
    m = sysm.measure()
    assert m["contacts"] == 0
    np.testing.assert_array_equal(m["stress"], 0.0)
    assert m["coordination"] == 0.0


def test_sample_rows_report_the_lattice_stress():
    x = 1e-2
    a = 2 * R * (1 - x)
    sysm = lattice(np.eye(3) * 2 * a)
    rows = sysm.run(3, strain_control(), sample_every=1)
    col = {name: k for k, name in enumerate(SAMPLE_FIELDS)}
    sigma = E * x / (2 * (1 - x) ** 2)
    assert rows.shape[0] == 3
    for name in ("sxx", "syy", "szz"):
        np.testing.assert_allclose(rows[:, col[name]], sigma, rtol=1e-9)
    for name in ("sxy", "sxz", "syz"):
        np.testing.assert_allclose(rows[:, col[name]], 0.0, atol=1e-9 * sigma)
    np.testing.assert_array_equal(rows[:, col["contacts"]], 24)
    assert np.all(rows[:, col["unbalanced"]] < 1e-9)
    np.testing.assert_allclose(rows[:, col["Hxx"]], 2 * a, rtol=1e-15)
    # the lattice is in equilibrium: nothing moves
    np.testing.assert_allclose(sysm.u, 0.0, atol=1e-15)


def test_lattice_under_affine_compression():
    # a lattice just touching along z and loose along x, y (a = 2.005 R), compressed along z by
    # the strain controller: a_z = 2R exp(-rate t), sigma_zz = 8 Fn a_z / V = kn (2R - a_z) / a^2
    a = 2.005 * R
    sysm = lattice(np.diag([2 * a, 2 * a, 4 * R]))
    assert sysm.measure()["contacts"] == 0
    rate = 1e-2  # 1e-5 strain per step
    sysm.run(100, strain_control(rate=(0.0, 0.0, rate)))
    az = 2 * R * math.exp(-rate * 100 * 1e-3)
    m = sysm.measure()
    expected = E * R * (2 * R - az) / a**2
    assert expected == pytest.approx(49.73e3, rel=1e-3)  # 1e5 N/m * 1.999e-6 m / 4.020e-6 m2
    assert m["contacts"] == 8
    assert m["stress"][2, 2] == pytest.approx(expected, rel=1e-6)
    assert abs(m["stress"][0, 0]) < 1e-9 * expected
    np.testing.assert_allclose(sysm.u, 0.0, atol=1e-15)  # the lattice follows the cell


def test_stress_servo_finds_the_lattice_spacing():
    # servo the touching lattice to p = 100 kPa: E x / (2 (1 - x)^2) = p, i.e.
    # c x^2 - (1 + 2c) x + c = 0 with c = 2 p / E = 2e-3  ->  x = 1.99203e-3
    from liqdem.dem import stress_control

    p = 1e5
    c = 2 * p / E
    x = ((1 + 2 * c) - math.sqrt((1 + 2 * c) ** 2 - 4 * c * c)) / (2 * c)
    assert x == pytest.approx(1.99203e-3, rel=1e-5)
    sysm = lattice(np.eye(3) * 4 * R)
    sysm.run(400, stress_control(p, max_rate=1.0, gain=0.3))
    m = sysm.measure()
    np.testing.assert_allclose(np.diag(m["stress"]), p, rtol=1e-6)
    np.testing.assert_allclose(np.diag(sysm.H), 4 * R * (1 - x), rtol=1e-9)
    assert m["contacts"] == 24
