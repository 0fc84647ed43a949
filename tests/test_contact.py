"""The contact law of two spheres against hand-computed numbers (YADE CohFrictMat conventions).

Equal spheres of R = 1 mm with E = 1e8 Pa: kn = 2 E R R / 2R = E R = 1e5 N/m; with nu = 0.5,
ks = 5e4 N/m; with alpha_r = alpha_tw = 1, kr = ktw = ks R^2 = 0.05 N m/rad.
An overlap of 1e-5 m carries Fn = 1 N.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import R, TwoSpheres, mat_vector, system_from_cartesian

KN = 1e5
KS = 5e4
KR = 0.05
DELTA = 1e-5  # overlap giving Fn = 1 N
FN = 1.0
DT = 1e-3
X = np.array([1.0, 0.0, 0.0])


def equal_pair(mat=None, delta=DELTA, direction=X):
    mat = mat_vector() if mat is None else mat
    n = np.asarray(direction, float) / np.linalg.norm(direction)
    return TwoSpheres(R, R, (2 * R - delta) * n, mat)


# --- normal force and energy -------------------------------------------------------------


def test_normal_force_equal_spheres_oblique():
    n = np.array([1.0, 2.0, 2.0]) / 3.0
    c = equal_pair(direction=n).step(DT)
    np.testing.assert_allclose(c.force[1], FN * n, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(c.force[0], -FN * n, rtol=1e-9, atol=1e-15)
    # a central force has no moment about either centre
    np.testing.assert_allclose(c.torque, 0.0, atol=1e-18)
    assert c.sums[12] == 1.0
    # sum F (x) d of the one contact: Fn |d| n n
    dist = 2 * R - DELTA
    np.testing.assert_allclose(c.sums[:9].reshape(3, 3), FN * dist * np.outer(n, n), rtol=1e-9,
                               atol=1e-18)
    assert c.sums[13] == pytest.approx(FN, rel=1e-9)


def test_normal_force_unequal_spheres():
    # kn = 2 E Ri Rj/(Ri+Rj) = 2e8 * 2e-6 / 3e-3 = 133333.33 N/m; overlap 3e-5 -> Fn = 4 N
    c = TwoSpheres(1e-3, 2e-3, (3e-3 - 3e-5) * X, mat_vector()).step(DT)
    np.testing.assert_allclose(c.force[1], [4.0, 0, 0], rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(c.force[0], [-4.0, 0, 0], rtol=1e-9, atol=1e-15)


def test_normal_force_through_system_measure():
    # same pair inside a System: force arrays and the stress sigma = F d / V
    ri, rj = 1e-3, 2e-3
    side = 0.08
    H = np.eye(3) * side
    x = np.array([[0.04, 0.04, 0.04], [0.04 + 3e-3 - 3e-5, 0.04, 0.04]])
    sysm = system_from_cartesian([ri, rj], H, x, mat_vector(), damping=0.0, dt=DT)
    m = sysm.measure()
    assert m["contacts"] == 1
    np.testing.assert_allclose(sysm.force[1], [4.0, 0, 0], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(sysm.force[0], [-4.0, 0, 0], rtol=1e-9, atol=1e-12)
    expected = np.zeros((3, 3))
    expected[0, 0] = 4.0 * (3e-3 - 3e-5) / side**3  # = 23.203125 Pa
    np.testing.assert_allclose(m["stress"], expected, rtol=1e-9, atol=1e-9)
    assert m["coordination"] == pytest.approx(1.0)


def test_normal_energy():
    # 0.5 kn delta^2 = 0.5 * 133333.33 * (3e-5)^2 = 6e-5 J
    c = TwoSpheres(1e-3, 2e-3, (3e-3 - 3e-5) * X, mat_vector())
    assert c.energy() == pytest.approx(6e-5, rel=1e-9)
    c = equal_pair(delta=2e-5)
    assert c.energy() == pytest.approx(0.5 * KN * 4e-10, rel=1e-9)  # 2e-5 J


def test_no_tension_when_apart():
    c = TwoSpheres(R, R, (2 * R + 1e-9) * X, mat_vector())
    c.u[1] = [0.0, 1e-3, 0.0]
    c.step(DT, 5)
    np.testing.assert_array_equal(c.force, 0.0)
    np.testing.assert_array_equal(c.torque, 0.0)
    assert c.sums[12] == 0.0
    assert c.energy() == 0.0
    np.testing.assert_array_equal(c.hist, 0.0)


def test_no_tension_system():
    H = np.eye(3) * 40 * R
    x = np.array([[0.02, 0.02, 0.02], [0.02 + 2 * R + 1e-7, 0.02, 0.02]])
    sysm = system_from_cartesian([R, R], H, x, mat_vector())
    assert sysm.pairs.count == 1  # in the Verlet list (gap < skin) but not touching
    m = sysm.measure()
    assert m["contacts"] == 0
    np.testing.assert_array_equal(m["stress"], 0.0)
    np.testing.assert_array_equal(sysm.force, 0.0)


# --- shear and Coulomb -------------------------------------------------------------------


def test_shear_grows_then_saturates_at_coulomb():
    c = equal_pair()
    v = 1e-3  # sphere 1 slides along +y: increment ks v dt = 0.05 N per step
    c.u[1] = [0.0, v, 0.0]
    cap = math.tan(math.radians(30.0)) * FN  # 0.57735 N, reached between steps 11 and 12
    lever = R - 0.5 * DELTA
    for k in range(1, 21):
        c.step(DT)
        fs = min(0.05 * k, cap)
        np.testing.assert_allclose(c.fs, [0.0, -fs, 0.0], rtol=1e-9, atol=1e-15,
                                   err_msg=f"step {k}")
        np.testing.assert_allclose(c.force[1], [FN, -fs, 0.0], rtol=1e-9, atol=1e-15)
        np.testing.assert_allclose(c.force[0], [-FN, fs, 0.0], rtol=1e-9, atol=1e-15)
        # friction at the contact point turns both spheres about +z (lever R - delta/2)
        np.testing.assert_allclose(c.torque[1], [0.0, 0.0, lever * fs], rtol=1e-9, atol=1e-18)
        np.testing.assert_allclose(c.torque[0], [0.0, 0.0, lever * fs], rtol=1e-9, atol=1e-18)
    assert np.linalg.norm(c.fs) == pytest.approx(cap, rel=1e-12)


def test_shear_energy_below_the_limit():
    c = equal_pair()
    c.u[1] = [0.0, 1e-3, 0.0]
    c.step(DT, 4)  # Fs = 0.2 N
    # 0.5 kn delta^2 + 0.5 Fs^2/ks = 5e-6 + 4e-7
    assert c.energy() == pytest.approx(5.4e-6, rel=1e-9)


def test_coulomb_cap_follows_normal_force():
    c = equal_pair()
    c.u[1] = [0.0, 1e-3, 0.0]
    c.step(DT, 20)
    c.set_branch((2 * R - 0.5 * DELTA) * X)  # Fn -> 0.5 N
    c.step(DT)
    assert np.linalg.norm(c.fs) == pytest.approx(math.tan(math.radians(30.0)) * 0.5, rel=1e-9)
    np.testing.assert_allclose(c.force[1, 0], 0.5, rtol=1e-9)


def test_history_lost_when_contact_opens():
    c = equal_pair()
    c.u[1] = [0.0, 1e-3, 0.0]
    c.step(DT, 6)
    assert np.linalg.norm(c.fs) == pytest.approx(0.3, rel=1e-9)
    c.set_branch((2 * R + 1e-7) * X)
    c.step(DT)
    np.testing.assert_array_equal(c.hist, 0.0)
    c.set_branch((2 * R - DELTA) * X)
    c.step(DT)  # a new contact: one increment only
    np.testing.assert_allclose(c.fs, [0.0, -0.05, 0.0], rtol=1e-9)


def test_shear_force_follows_a_rotating_normal():
    c = equal_pair()
    c.u[1] = [0.0, 1e-3, 0.0]
    c.step(DT, 4)  # Fs = (0, -0.2, 0)
    c.u[:] = 0.0
    theta = 1e-3
    n = np.array([math.cos(theta), math.sin(theta), 0.0])
    c.set_branch((2 * R - DELTA) * n)
    c.step(DT)
    # the stored force turned by theta about z, still tangent: 0.2 (sin t, -cos t, 0)
    np.testing.assert_allclose(c.fs, 0.2 * np.array([math.sin(theta), -math.cos(theta), 0.0]),
                               rtol=1e-6, atol=1e-12)
    assert abs(c.fs @ n) < 1e-15


def test_shear_force_turns_with_the_mean_spin():
    # YADE's twist_axis: both spheres spinning about the normal at w turn the stored shear
    # force by w dt per step about the normal; there is no relative twist (wj - wi = 0).
    c = equal_pair()
    c.u[1] = [0.0, 1e-3, 0.0]
    c.step(DT, 4)  # (0, -0.2, 0)
    c.u[:] = 0.0
    c.w[:] = [1.0, 0.0, 0.0]  # w dt = 1e-3 rad per step
    c.step(DT, 100)
    angle = 0.1
    np.testing.assert_allclose(c.fs, [0.0, -0.2 * math.cos(angle), -0.2 * math.sin(angle)],
                               rtol=1e-4, atol=1e-7)
    assert c.mt == 0.0


def test_affine_velocity_loads_the_shear_spring():
    # no particle velocity, the cell shears: L_xy = g, branch along y -> (L d)_x = g |d|
    g = 0.5
    c = equal_pair(direction=(0.0, 1.0, 0.0))
    c.L[0, 1] = g
    c.step(DT, 3)
    dist = 2 * R - DELTA
    np.testing.assert_allclose(c.fs, [-3 * KS * g * dist * DT, 0.0, 0.0], rtol=1e-9)


# --- rolling -----------------------------------------------------------------------------


def _roll(c, wz):
    """Counter-rotating equal spheres about z: no sliding at the contact, w_j - w_i = 2 wz."""
    c.w[1] = [0.0, 0.0, wz]
    c.w[0] = [0.0, 0.0, -wz]


def test_rolling_moment_grows_then_saturates():
    c = equal_pair(mat_vector(eta_r=0.47))
    _roll(c, 0.5)  # relative rotation 1e-3 rad per step -> kr * 1e-3 = 5e-5 N m per step
    cap = 0.47 * R * FN  # 4.7e-4 N m, reached between steps 9 and 10
    for k in range(1, 16):
        c.step(DT)
        mr = min(5e-5 * k, cap)
        np.testing.assert_allclose(c.mr, [0.0, 0.0, -mr], rtol=1e-9, atol=1e-18,
                                   err_msg=f"step {k}")
        np.testing.assert_allclose(c.torque[1], [0.0, 0.0, -mr], rtol=1e-9, atol=1e-18)
        np.testing.assert_allclose(c.torque[0], [0.0, 0.0, mr], rtol=1e-9, atol=1e-18)
        np.testing.assert_array_equal(c.fs, 0.0)  # pure rolling: no sliding
        np.testing.assert_allclose(c.force[1], [FN, 0.0, 0.0], rtol=1e-12)
    # energy: normal + 0.5 Mr^2 / kr
    assert c.energy() == pytest.approx(0.5 * KN * DELTA**2 + 0.5 * cap**2 / KR, rel=1e-9)


def test_rolling_limit_uses_the_smaller_radius():
    # Ri = 2 mm, Rj = 1 mm: kn = 133333.33, Fn = 4 N at 3e-5; cap = eta_r min(R) Fn = 1.88e-3
    ri, rj = 2e-3, 1e-3
    c = TwoSpheres(ri, rj, (3e-3 - 3e-5) * X, mat_vector(eta_r=0.47))
    wj = 1.0
    c.w[1] = [0.0, 0.0, wj]
    c.w[0] = [0.0, 0.0, -wj * rj / ri]  # no sliding: ri wi + rj wj = 0
    c.step(10 * DT, 30)
    assert np.linalg.norm(c.mr) == pytest.approx(0.47 * 1e-3 * 4.0, rel=1e-9)
    np.testing.assert_allclose(c.fs, 0.0, atol=1e-15)


def test_rolling_without_limit_when_eta_r_negative():
    c = equal_pair(mat_vector(eta_r=-1.0))
    _roll(c, 0.5)
    c.step(DT, 40)
    np.testing.assert_allclose(c.mr, [0.0, 0.0, -40 * 5e-5], rtol=1e-9)


def test_rolling_off_gives_no_moment():
    c = equal_pair(mat_vector(rolling=False, twisting=False))
    c.w[1] = [0.5, 0.0, 0.5]
    c.w[0] = [-0.5, 0.0, -0.5]  # relative rolling and twisting, no sliding
    c.step(DT, 10)
    np.testing.assert_array_equal(c.hist[0, 3:7], 0.0)
    np.testing.assert_array_equal(c.torque, 0.0)
    np.testing.assert_allclose(c.force[1], [FN, 0.0, 0.0], rtol=1e-12)
    assert c.energy() == pytest.approx(0.5 * KN * DELTA**2, rel=1e-12)


def test_rolling_off_twisting_on():
    c = equal_pair(mat_vector(rolling=False, twisting=True))
    c.w[1] = [0.5, 0.0, 0.5]
    c.w[0] = [-0.5, 0.0, -0.5]
    c.step(DT, 10)
    np.testing.assert_array_equal(c.mr, 0.0)
    assert c.mt == pytest.approx(-10 * 5e-5, rel=1e-9)
    np.testing.assert_allclose(c.torque[1], [-5e-4, 0.0, 0.0], rtol=1e-9, atol=1e-18)


# --- twisting ----------------------------------------------------------------------------


def _twist(c, wx):
    c.w[1] = [wx, 0.0, 0.0]
    c.w[0] = [-wx, 0.0, 0.0]


def test_twisting_elastic_without_limit():
    c = equal_pair(mat_vector(eta_tw=-1.0))
    _twist(c, 0.5)  # relative twist 1e-3 rad per step -> 5e-5 N m per step
    c.step(DT, 50)
    assert c.mt == pytest.approx(-2.5e-3, rel=1e-9)  # far above eta_r R Fn: no cap
    np.testing.assert_allclose(c.torque[1], [-2.5e-3, 0.0, 0.0], rtol=1e-9, atol=1e-18)
    np.testing.assert_allclose(c.torque[0], [2.5e-3, 0.0, 0.0], rtol=1e-9, atol=1e-18)
    np.testing.assert_array_equal(c.mr, 0.0)
    np.testing.assert_array_equal(c.fs, 0.0)
    assert c.energy() == pytest.approx(0.5 * KN * DELTA**2 + 0.5 * 2.5e-3**2 / KR, rel=1e-9)


def test_twisting_capped_when_eta_tw_nonnegative():
    c = equal_pair(mat_vector(eta_tw=0.33))
    _twist(c, 0.5)
    cap = 0.33 * R * FN  # 3.3e-4 N m, reached between steps 6 and 7
    for k in range(1, 12):
        c.step(DT)
        assert c.mt == pytest.approx(-min(5e-5 * k, cap), rel=1e-9), f"step {k}"
    _twist(c, -0.5)  # unloading is elastic from the cap
    c.step(DT)
    assert c.mt == pytest.approx(-cap + 5e-5, rel=1e-9)
