"""The switchable grain-scale effects (issue 8) against hand-computed cases.

Equal spheres of R = 1 mm, E = 1e8 Pa as in test_contact: kn = E R = 1e5 N/m. With the reference
pressure p_ref = 1e5 Pa and alpha = 0.5 the reference force is F_ref = p_ref (2R)^2 = 0.4 N and
the reference overlap delta_ref = (1 + alpha) F_ref / kn = 6e-6 m; at delta = 4 delta_ref the
tangent stiffness is kn sqrt(4) = 2e5 N/m and Fn = 2e5 * 2.4e-5 / 1.5 = 3.2 N.

Partial slip on the linear law at an overlap of 1e-5 m: Fn = 1 N, ks = 5e4 N/m, the Coulomb
limit tan(30 deg) Fn = 0.577 N; at m = 1/3 it is reached at the shear displacement
0.577 / (2/3 * 5e4) = 1.73e-5 m, 1.5 times the linear law's 1.15e-5 m.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import pytest
from conftest import DENSITY, E, R, TwoSpheres, mat_vector, system_from_cartesian

from liqdem.config import ConfigError, load
from liqdem.dem import System, contact_fabric, fabric_record, strain_control
from liqdem.dem.contact import (
    M_BETA,
    M_DENSITY,
    M_ETA_TW,
    M_EXPONENT,
    M_P_REF,
    M_ROLLING,
    M_SLIP,
    M_TWISTING,
    N_MATERIAL,
    complete_material,
    damping_ratio,
    material_vector,
    restitution_of,
)
from liqdem.dem.neighbours import random_gas
from liqdem.protocols.prepare import (
    build_material,
    build_system,
    consolidation_target,
    prepare,
    reconsolidate,
)
from liqdem.protocols.triaxial import CyclicTest, MonotonicTest, fluid_compliance

KN = 1e5
X = np.array([1.0, 0.0, 0.0])
DT = 1e-3


def hertz_mat(alpha=0.5, p_ref=1e5, **kw):
    m = mat_vector(**kw)
    m[M_EXPONENT] = alpha
    m[M_P_REF] = p_ref
    return m


# --- Hertz-Mindlin-like stiffness ------------------------------------------------------------


def test_hertz_force_and_stiffness_against_the_closed_form():
    alpha = 0.5
    d_ref = (1 + alpha) * 1e5 * (2 * R) ** 2 / KN
    assert d_ref == pytest.approx(6e-6)
    for ratio in (0.01, 0.25, 1.0, 4.0, 9.0):
        delta = ratio * d_ref
        c = TwoSpheres(R, R, (2 * R - delta) * X, hertz_mat(alpha)).step(DT)
        fn = KN * d_ref / (1 + alpha) * ratio ** (1 + alpha)
        # (the overlap from positions of 0.02 m carries a rounding error of ~1e-18 m)
        np.testing.assert_allclose(c.force[1], [fn, 0, 0], rtol=1e-9, atol=1e-18)
        np.testing.assert_allclose(c.force[0], [-fn, 0, 0], rtol=1e-9, atol=1e-18)
        # the servo stiffness sum carries the tangent stiffness: kn (delta/d_ref)^alpha |d|^2
        dist = 2 * R - delta
        assert c.sums[9] / dist**2 == pytest.approx(KN * ratio**alpha, rel=1e-9)
    c = TwoSpheres(R, R, (2 * R - 4 * d_ref) * X, hertz_mat(alpha)).step(DT)
    assert c.force[1, 0] == pytest.approx(3.2, rel=1e-12)
    # at the reference force the tangent stiffness is the linear law's
    d_at_fref = d_ref  # Fn(d_ref) = kn d_ref / 1.5 = F_ref = 0.4 N
    c = TwoSpheres(R, R, (2 * R - d_at_fref) * X, hertz_mat(alpha)).step(DT)
    assert c.force[1, 0] == pytest.approx(0.4, rel=1e-12)
    assert c.sums[9] / (2 * R - d_at_fref) ** 2 == pytest.approx(KN, rel=1e-12)


def test_hertz_unequal_spheres_scale_like_hertz():
    # Hertz: kn ~ sqrt(R* delta); the normalised law gives the same scaling for similar pairs
    alpha = 0.5
    f = []
    for scale in (1.0, 2.0):
        ri, rj = 1e-3 * scale, 2e-3 * scale
        c = TwoSpheres(ri, rj, (ri + rj - 1e-5 * scale) * X, hertz_mat(alpha)).step(DT)
        f.append(c.force[1, 0])
    # all lengths doubled: kn_lin doubles, delta_ref doubles -> Fn ~ kn_lin d_ref (delta/d_ref)^1.5 x 4
    assert f[1] / f[0] == pytest.approx(4.0, rel=1e-12)


def test_hertz_energy_is_the_integral_of_the_force():
    alpha = 0.5
    d_ref = 6e-6
    delta = 4 * d_ref
    c = TwoSpheres(R, R, (2 * R - delta) * X, hertz_mat(alpha))
    expected = KN * d_ref**2 / ((1 + alpha) * (2 + alpha)) * 4 ** (2 + alpha)  # 3.072e-5 J
    assert c.energy() == pytest.approx(3.072e-5, rel=1e-12)
    assert c.energy() == pytest.approx(expected, rel=1e-12)
    # dE/d delta = Fn by central differences
    h = 1e-9
    e_plus = TwoSpheres(R, R, (2 * R - delta - h) * X, hertz_mat(alpha)).energy()
    e_minus = TwoSpheres(R, R, (2 * R - delta + h) * X, hertz_mat(alpha)).energy()
    assert (e_plus - e_minus) / (2 * h) == pytest.approx(3.2, rel=1e-6)


def test_alpha_zero_is_the_linear_law():
    assert np.array_equal(material_vector(E, 0.5, 1, 1, 30, 0.47, -1, stiffness_exponent=0.0),
                          mat_vector())
    c_lin = TwoSpheres(R, R, (2 * R - 1e-5) * X, mat_vector()).step(DT)
    c_hz0 = TwoSpheres(R, R, (2 * R - 1e-5) * X, hertz_mat(0.0)).step(DT)
    np.testing.assert_array_equal(c_hz0.force, c_lin.force)
    # a vanishing dose tends to the linear law (through the extended kernel)
    c_tiny = TwoSpheres(R, R, (2 * R - 1e-5) * X, hertz_mat(1e-9)).step(DT)
    np.testing.assert_allclose(c_tiny.force, c_lin.force, rtol=1e-7)


def test_hertz_shear_uses_the_tangent_stiffness():
    # ks = nu k_tangent = 0.5 * 2e5 at delta = 4 d_ref: increment ks v dt = 0.1 N per step
    c = TwoSpheres(R, R, (2 * R - 2.4e-5) * X, hertz_mat(0.5))
    c.u[1] = [0.0, 1e-3, 0.0]
    c.step(DT, 3)
    np.testing.assert_allclose(c.fs, [0.0, -0.3, 0.0], rtol=1e-12, atol=1e-15)
    # Coulomb cap on the Hertz normal force: tan 30 * 3.2
    c.step(DT, 40)
    assert np.linalg.norm(c.fs) == pytest.approx(math.tan(math.radians(30)) * 3.2, rel=1e-12)


def _two_sphere_collision(mat, v0, ri=R, rj=R, dt_fraction=0.005, damping=0.0):
    """Head-on collision along x from a small gap; returns (v_rel after / v_rel before, contact
    steps, smallest normal force on sphere 1 while touching, kinetic energy after / before)."""
    H = np.eye(3) * 40 * max(ri, rj)
    x = np.array([[0.02, 0.02, 0.02], [0.02 + ri + rj + 1e-8, 0.02, 0.02]])
    m = DENSITY * 4 / 3 * np.pi * np.array([ri, rj]) ** 3
    mstar = m[0] * m[1] / m.sum()
    dt = dt_fraction * math.sqrt(mstar / KN)
    sysm = system_from_cartesian([ri, rj], H, x, mat, damping=damping, dt=dt)
    sysm.u[0] = [0.5 * v0, 0.0, 0.0]
    sysm.u[1] = [-0.5 * v0, 0.0, 0.0]
    ke0 = 0.5 * float(np.sum(m[:, None] * sysm.u**2))
    touched = 0
    fmin = np.inf
    ctrl = strain_control()
    for _ in range(200000):
        sysm.run(1, ctrl)
        if sysm.sums[12] > 0:
            touched += 1
            fmin = min(fmin, sysm.force[1, 0])
        elif touched:
            break
    v_after = sysm.u[1, 0] - sysm.u[0, 0]
    ke1 = 0.5 * float(np.sum(m[:, None] * sysm.u**2))
    return v_after / v0, touched, fmin, ke1 / ke0


def test_hertz_collision_conserves_energy_and_contact_time_shrinks_with_speed():
    mat = hertz_mat(0.5, nu=0.0, rolling=False, twisting=False)
    e_slow, n_slow, _, ke_slow = _two_sphere_collision(mat, 1e-5)
    e_fast, n_fast, _, ke_fast = _two_sphere_collision(mat, 32e-5)
    assert e_slow == pytest.approx(1.0, abs=2e-3)
    assert ke_fast == pytest.approx(1.0, abs=4e-3)
    # Hertz-like: contact time ~ v^(-alpha/(2+alpha)) = 32^(-0.2) = 0.5 (linear: independent of v)
    assert n_fast / n_slow == pytest.approx(0.5, rel=0.03)
    lin = mat_vector(nu=0.0, rolling=False, twisting=False)
    _, n1, _, _ = _two_sphere_collision(lin, 1e-5)
    _, n2, _, _ = _two_sphere_collision(lin, 32e-5)
    assert n2 / n1 == pytest.approx(1.0, rel=0.02)


# --- viscous contact damping -----------------------------------------------------------------


def test_damping_ratio_of_a_restitution():
    assert damping_ratio(1.0) == 0.0
    # without the no-tension cut-off: e = exp(-beta pi / sqrt(1 - beta^2)), beta = 0.21545 at 0.5
    le = math.log(0.5)
    b_free = -le / math.sqrt(math.pi**2 + le**2)
    assert math.exp(-b_free * math.pi / math.sqrt(1 - b_free**2)) == pytest.approx(0.5, rel=1e-12)
    # with it (the force, not the overlap, ends the contact), that beta would bounce at 0.5502
    assert restitution_of(b_free) == pytest.approx(0.5502, abs=1e-4)
    for e in (0.14, 0.3, 0.5, 0.8, 0.95):
        assert restitution_of(damping_ratio(e)) == pytest.approx(e, rel=1e-12)
    assert damping_ratio(0.5) == pytest.approx(0.25528, rel=1e-4)
    with pytest.raises(ValueError):
        damping_ratio(0.1)
    with pytest.raises(ValueError):
        material_vector(E, 0.5, 1, 1, 30, 0.47, -1, restitution=0.5)  # no density


@pytest.mark.parametrize("target", [0.8, 0.5])
def test_dashpot_gives_the_coefficient_of_restitution(target):
    mat = mat_vector(nu=0.0, rolling=False, twisting=False)
    mat[M_BETA] = damping_ratio(target)
    mat[M_DENSITY] = DENSITY
    e, steps, fmin, _ = _two_sphere_collision(mat, 1e-4)
    assert steps > 100
    assert e == pytest.approx(target, rel=0.01)
    assert fmin >= 0.0  # the dashpot never pulls: the total normal force stays compressive
    # unequal spheres: m* = mi mj / (mi + mj) keeps the same restitution
    e2, _, fmin2, _ = _two_sphere_collision(mat, 1e-4, ri=R, rj=2 * R)
    assert e2 == pytest.approx(target, rel=0.01)
    assert fmin2 >= 0.0


def test_dashpot_off_and_local_damping_alone():
    mat = mat_vector(nu=0.0, rolling=False, twisting=False)
    e, _, _, _ = _two_sphere_collision(mat, 1e-4)
    assert e == pytest.approx(1.0, abs=1e-3)
    e_local, _, _, _ = _two_sphere_collision(mat, 1e-4, damping=0.2)
    assert e_local < 0.9  # Cundall's local damping dissipates on its own, beside the dashpot


# --- partial slip (Mindlin-Deresiewicz) ----------------------------------------------------

FS_MAX = math.tan(math.radians(30.0))  # N, at Fn = 1 N
KS = 5e4


def slip_mat(m=1.0 / 3.0, **kw):
    mat = mat_vector(**kw)
    mat[M_SLIP] = m
    return mat


def slip_pair(m=1.0 / 3.0, **kw):
    return TwoSpheres(R, R, (2 * R - 1e-5) * X, slip_mat(m, **kw))


def mindlin_deresiewicz(s, m=1.0 / 3.0):
    """The shear force of a monotonic shear displacement s at constant Fn (closed form of
    dF/ds = ks (1 - F/F_max)^m from F = 0; at m = 1/3 Mindlin and Deresiewicz's curve)."""
    x = np.maximum(1.0 - (1.0 - m) * KS * np.asarray(s) / FS_MAX, 0.0)
    return FS_MAX * (1.0 - x ** (1.0 / (1.0 - m)))


def _loading_work(f, m=1.0 / 3.0):
    """The work of the shear force along the loading curve from 0 to the force f (closed form)."""
    x = 1.0 - f / FS_MAX
    prim = lambda y: y ** (1.0 - m) / (1.0 - m) - y ** (2.0 - m) / (2.0 - m)  # noqa: E731
    return FS_MAX**2 / KS * (prim(1.0) - prim(x))


@pytest.mark.parametrize("m", [1.0 / 3.0, 0.6])
def test_partial_slip_follows_the_closed_form_loading_curve(m):
    c = slip_pair(m)
    v = 2e-5  # increment ks v dt = 1e-3 N per step, small against the limit (explicit integration)
    c.u[1] = [0.0, v, 0.0]
    s_slip = FS_MAX / ((1.0 - m) * KS)  # where the closed form reaches the Coulomb limit
    steps = int(1.2 * s_slip / (v * DT))
    force = np.empty(steps)
    for k in range(steps):
        c.step(DT)
        force[k] = -c.fs[1]
    s = v * DT * np.arange(1, steps + 1)
    np.testing.assert_allclose(force, mindlin_deresiewicz(s, m), rtol=0, atol=2e-3 * FS_MAX)
    # softer than the linear law at every force, and sliding only from s_slip on
    assert np.all(force <= np.minimum(KS * s, FS_MAX) + 1e-12)
    assert force[s < 0.9 * s_slip].max() < FS_MAX * (1 - 1e-3)
    assert force[-1] == pytest.approx(FS_MAX, rel=1e-12)
    np.testing.assert_allclose(c.fs[[0, 2]], 0.0, atol=1e-15)  # the force stays along the motion


def test_partial_slip_unloads_at_the_initial_stiffness_and_reloads_softened():
    c = slip_pair()
    v = 2e-5
    c.u[1] = [0.0, v, 0.0]
    c.step(DT, 400)  # loaded to about 0.6 of the limit
    f_a = -c.fs[1]
    assert 0.4 * FS_MAX < f_a < 0.8 * FS_MAX
    # the first unloading step: exactly ks v dt, the linear law's
    c.u[1] = [0.0, -v, 0.0]
    c.step(DT)
    assert -c.fs[1] == pytest.approx(f_a - KS * v * DT, rel=1e-12)
    # a motion across the force does not make it grow (to first order): the initial stiffness too
    side = slip_pair()
    side.u[1] = [0.0, v, 0.0]
    side.step(DT, 400)
    fy = side.fs[1]
    side.u[1] = [0.0, 0.0, v]
    side.step(DT)
    assert side.fs[2] == pytest.approx(-KS * v * DT, rel=1e-12) and side.fs[1] == fy
    # past zero the spring loads the other way, on the loading curve again
    c.step(DT, int(f_a / (KS * v * DT)) - 1)
    assert abs(c.fs[1]) < KS * v * DT
    c.step(DT, 200)
    assert c.fs[1] == pytest.approx(float(mindlin_deresiewicz(200 * v * DT)), abs=2 * KS * v * DT)
    assert c.fs[1] < 200 * KS * v * DT - 5e-3  # below the linear law's 0.2 N


def test_partial_slip_dissipates_a_load_cycle_below_the_limit_and_the_linear_law_does_not():
    """Load from rest to f_a and back to zero force: the work of the shear force is the loading
    curve's (closed form) less the elastic energy f_a^2 / (2 ks) given back; the linear law gives
    all of it back."""
    v = 2e-5
    for m in (1.0 / 3.0, 0.0):
        c = slip_pair(m)
        e_normal = c.energy()
        work = 0.0
        c.u[1] = [0.0, v, 0.0]
        for _ in range(300):  # the work done on the spring (the force on 1 opposes its motion)
            before = -c.fs[1]
            c.step(DT)
            work += 0.5 * (before - c.fs[1]) * v * DT
        f_a = -c.fs[1]
        stored = c.energy() - e_normal
        assert stored == pytest.approx(f_a**2 / (2 * KS), rel=1e-12)  # what unloading can give back
        c.u[1] = [0.0, -v, 0.0]
        while -c.fs[1] > KS * v * DT:
            before = -c.fs[1]
            c.step(DT)
            work -= 0.5 * (before - c.fs[1]) * v * DT
        dissipated = work - (c.energy() - e_normal)
        if m == 0.0:
            assert abs(dissipated) < 1e-9 * f_a**2 / (2 * KS)
        else:
            expected = _loading_work(f_a) - f_a**2 / (2 * KS)
            assert expected > 0.1 * f_a**2 / (2 * KS)
            assert dissipated == pytest.approx(expected, rel=0.02)


def test_no_partial_slip_is_the_linear_law():
    assert np.array_equal(material_vector(E, 0.5, 1, 1, 30, 0.47, -1, slip_exponent=0.0), mat_vector())
    lin, none = equal_shear(mat_vector()), equal_shear(slip_mat(0.0))
    np.testing.assert_array_equal(none, lin)
    # a vanishing exponent tends to the linear law through the extended kernel
    np.testing.assert_allclose(equal_shear(slip_mat(1e-9)), lin, rtol=1e-6)
    for bad in (-0.1, 1.0):
        with pytest.raises(ValueError, match="slip exponent"):
            material_vector(E, 0.5, 1, 1, 30, 0.47, -1, slip_exponent=bad)


def equal_shear(mat, steps=8):
    c = TwoSpheres(R, R, (2 * R - 1e-5) * X, mat)
    c.u[1] = [0.0, 1e-3, 0.0]
    c.step(DT, steps)
    return np.concatenate([c.force.ravel(), c.fs])


def test_dashpot_uses_the_systems_density():
    mat = mat_vector()
    mat[M_BETA] = 0.2
    mat[M_DENSITY] = 1.0  # overwritten: the dashpot's masses are the integrator's
    sysm = system_from_cartesian([R, R], np.eye(3) * 0.04, [[0.01] * 3, [0.012, 0.01, 0.01]], mat)
    assert sysm.mat[M_DENSITY] == DENSITY
    sysm.mat[:] = mat
    sysm.run(1, strain_control())
    assert sysm.mat[M_DENSITY] == DENSITY


# --- the extended law in whole packings, serial and threaded -----------------------------------


def _packing(mat, parallel, n=150, seed=11):
    rng = np.random.default_rng(seed)
    r = rng.uniform(0.8e-4, 1.2e-4, n)
    side = (np.sum(4 / 3 * np.pi * r**3) / 0.5) ** (1 / 3)
    return System(r, np.eye(3) * side, rng.random((n, 3)), mat, 1e12, damping=0.2, parallel=parallel)


def _mat(**kw):
    return material_vector(6e8, 0.2, 2.0, 2.0, 20.0, 0.15, -1.0, density=1e12, **kw)


def test_tiny_dose_of_the_extended_law_tracks_the_linear_one():
    for steps, tol in ((0, 1e-8), (20, 1e-6)):
        runs = []
        for mat in (_mat(), _mat(stiffness_exponent=1e-10)):
            sysm = _packing(mat, parallel=False)
            sysm.run(steps, strain_control(rate=(1e-3, -2e-3, 1e-3)))
            runs.append(sysm.measure())
        assert runs[0]["contacts"] == runs[1]["contacts"]
        np.testing.assert_allclose(runs[1]["stress"], runs[0]["stress"], rtol=tol,
                                   atol=tol * abs(runs[0]["stress"]).max())


def test_extended_law_threaded_matches_serial():
    mat = _mat(stiffness_exponent=0.5, restitution=0.6, slip_exponent=1.0 / 3.0)
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    a = _packing(mat, parallel=False)
    b = _packing(mat, parallel=True)
    ctrl = strain_control(rate=(1e-3, -2e-3, 1e-3))
    a.run(200, ctrl)
    b.run(200, ctrl)
    ma, mb = a.measure(), b.measure()
    assert ma["contacts"] == mb["contacts"]
    np.testing.assert_allclose(mb["stress"], ma["stress"], rtol=1e-6, atol=1e-6 * abs(ma["stress"]).max())
    np.testing.assert_allclose(b.s, a.s, rtol=0, atol=1e-8)


def test_old_material_vectors_are_completed_as_absent():
    old = mat_vector()[:9]
    m = complete_material(old)
    assert m.shape == (N_MATERIAL,)
    assert m[M_EXPONENT] == 0.0 and m[M_BETA] == 0.0
    np.testing.assert_array_equal(m[:9], old)
    sysm = system_from_cartesian([R, R], np.eye(3) * 0.04, [[0.01] * 3, [0.012, 0.01, 0.01]], old)
    snap = sysm.snapshot()
    snap["mat"] = old
    sysm.restore(snap)  # a state saved before the effects existed
    assert sysm.mat.shape == (N_MATERIAL,)


# --- switches from the configuration, end to end -----------------------------------------------


def test_config_keys_reach_the_material_vector():
    m = build_material(load(None))
    assert m[M_EXPONENT] == 0.0 and m[M_BETA] == 0.0 and m[M_ROLLING] == 1.0 and m[M_TWISTING] == 1.0
    cfg = load(None, {"material.stiffness_exponent": "0.5", "material.stiffness_reference_kPa": 200,
                      "material.restitution": 0.5, "material.slip_exponent": 0.25, "material.rolling": "false",
                      "material.twisting": "false", "material.twisting_limit": 0.3})
    m = build_material(cfg)
    assert m[M_ETA_TW] == 0.3
    assert m[M_EXPONENT] == 0.5
    assert m[M_P_REF] == 2e5
    assert m[M_SLIP] == 0.25
    assert m[M_BETA] == pytest.approx(damping_ratio(0.5))
    assert m[M_DENSITY] == cfg.material.density_kg_m3
    assert m[M_ROLLING] == 0.0 and m[M_TWISTING] == 0.0
    for bad in ({"material.restitution": 0}, {"material.stiffness_exponent": -0.1},
                {"sample.k0": 0}, {"cyclic.saturation": 1.5}, {"material.slip_exponent": 1.0},
                {"monotonic.fluid_compliance_per_Pa": -1}):
        with pytest.raises(ConfigError):
            load(None, bad)


@pytest.mark.parametrize("switch", ["rolling", "twisting"])
def test_rolling_and_twisting_off_from_the_config(switch):
    rng = np.random.default_rng(7)
    r = rng.uniform(0.8e-4, 1.2e-4, 120)
    side = (np.sum(4 / 3 * np.pi * r**3) / 0.25) ** (1 / 3)
    H = np.eye(3) * side
    s = random_gas(r, H, rng)
    hist = {}
    for on in (True, False):
        cfg = load(None, {f"material.{switch}": on})
        sysm = build_system(cfg, r * 1.3, H, s)
        sysm.w[:] = np.random.default_rng(1).normal(0, 50, sysm.w.shape)
        sysm.run(50, strain_control(rate=(1e-3, -2e-3, 1e-3)))
        hist[on] = sysm.pairs.hist[: sysm.pairs.count]
    cols = slice(3, 6) if switch == "rolling" else slice(6, 7)
    other = slice(6, 7) if switch == "rolling" else slice(3, 6)
    assert np.abs(hist[True][:, cols]).max() > 0.0
    np.testing.assert_array_equal(hist[False][:, cols], 0.0)
    assert np.abs(hist[False][:, other]).max() > 0.0  # the other moment is still there


def test_twisting_off_rolling_on_two_spheres():
    c = TwoSpheres(R, R, (2 * R - 1e-5) * X, mat_vector(rolling=True, twisting=False))
    c.w[1] = [0.5, 0.0, 0.5]
    c.w[0] = [-0.5, 0.0, -0.5]
    c.step(DT, 8)  # below the rolling limit 0.47 R Fn = 4.7e-4 N m
    assert c.mt == 0.0
    np.testing.assert_allclose(c.mr, [0.0, 0.0, -8 * 5e-5], rtol=1e-9)
    np.testing.assert_allclose(c.torque[1], [0.0, 0.0, -4e-4], rtol=1e-9, atol=1e-18)


@pytest.mark.parametrize("alpha_r", [0.25, 2.0])
def test_rolling_stiffness_sets_the_rotation_at_which_the_rolling_limit_acts(alpha_r):
    """The rolling-stiffness effect through the configuration: the moment of two counter-rolling
    spheres grows as kr = alpha_r ks R^2 per radian up to the same cap eta_r R Fn, which it reaches at
    the rotation eta_r R Fn / kr, inversely proportional to alpha_r."""
    from liqdem.effects import effect_overrides

    cfg = load(None, {**effect_overrides([f"rolling-stiffness:alpha_r={alpha_r}"]), "material.young_Pa": E,
                      "material.stiffness_ratio": 0.5, "material.rolling_limit": 0.47})
    mat = build_material(cfg)
    c = TwoSpheres(R, R, (2 * R - 1e-5) * X, mat)  # Fn = kn 1e-5 = E R 1e-5 = 1 N
    kr = alpha_r * 0.5 * E * R * R**2
    cap = 0.47 * R * 1.0
    c.w[1] = [0.0, 0.0, 0.5]
    c.w[0] = [0.0, 0.0, -0.5]  # 1e-3 rad of relative rolling per step
    steps_to_cap = cap / (kr * 1e-3)
    for k in range(1, int(steps_to_cap) + 3):
        c.step(DT)
        np.testing.assert_allclose(np.linalg.norm(c.mr), min(kr * 1e-3 * k, cap), rtol=1e-9, err_msg=f"step {k}")
    assert np.linalg.norm(c.mr) == pytest.approx(cap, rel=1e-12)


# --- fabric ------------------------------------------------------------------------------------


def _lattice(spacing, n=3, r=R):
    """A periodic n^3 rectangular lattice with the given (x, y, z) spacings."""
    a = np.asarray(spacing, float)
    idx = np.array([(i, j, k) for i in range(n) for j in range(n) for k in range(n)], float)
    x = (idx + 0.5) * a
    return system_from_cartesian(np.full(len(x), r), np.diag(n * a), x, mat_vector())


def test_fabric_of_a_simple_cubic_lattice_is_isotropic():
    sysm = _lattice([2 * R - 1e-6] * 3)
    f = contact_fabric(sysm)
    assert f["contacts"] == 81  # 27 spheres x 6 neighbours / 2, across the periodic boundary too
    np.testing.assert_allclose(f["F"], np.eye(3) / 3, atol=1e-15)
    np.testing.assert_allclose(f["deviator"], 0.0, atol=1e-15)
    assert abs(f["F_q"]) < 1e-15


def test_fabric_of_contacts_in_layers():
    # touching in x and y, a gap along z: F = diag(1/2, 1/2, 0), F_q = -1/2
    sysm = _lattice([2 * R - 1e-6, 2 * R - 1e-6, 2 * R + 1e-5])
    f = fabric_record(sysm)
    assert f["contacts"] == 54
    assert (f["F_xx"], f["F_yy"], f["F_zz"]) == pytest.approx((0.5, 0.5, 0.0), abs=1e-15)
    assert f["F_q"] == pytest.approx(-0.5, abs=1e-15)
    # chains along z only: F_zz = 1
    f = fabric_record(_lattice([2 * R + 1e-5, 2 * R + 1e-5, 2 * R - 1e-6]))
    assert (f["F_xx"], f["F_zz"], f["F_q"], f["contacts"]) == pytest.approx((0.0, 1.0, 1.0, 27), abs=1e-15)


def test_fabric_of_one_oblique_contact():
    n = np.array([1.0, 2.0, 2.0]) / 3.0
    sysm = system_from_cartesian([R, R], np.eye(3) * 0.04, [[0.02] * 3, 0.02 + (2 * R - 1e-6) * n], mat_vector())
    np.testing.assert_allclose(contact_fabric(sysm)["F"], np.outer(n, n), atol=1e-15)


# --- K0 consolidation and a compressible pore fluid on small specimens ------------------------


# 500-particle specimens: a draw of 200 met this module's specimen-dependent preconditions (an
# isotropic fabric within the scatter allowed below, pore pressure enough to measure the fluid's
# volume change, a K0 cell wider than the neighbour search) for some seeds only, and which ones
# changed with the rounding of the kernels; at 500 the fabric's scatter is about 0.6 of that at 200
# (sqrt of the contact count) and the K0 cell a third wider
SMALL = {"sample.particles": 500, "sample.seed": 1, "sample.void_ratio": 0.64,
         "sample.void_ratio_tolerance": 0.01}


@pytest.fixture(scope="module")
def specimens():
    """Three 500-particle specimens of the same draw: isotropic, K0 = 0.5, K0 = 0.5 unloaded."""
    out = {}
    for name, extra in (("iso", {}), ("k0", {"sample.k0": 0.5}),
                        ("k0_unloaded", {"sample.k0": 0.5, "sample.k0_unload": True})):
        out[name] = prepare(load(None, {**SMALL, **extra}))
    return out


def _fresh(spec) -> System:
    s0 = spec.system
    snap = s0.snapshot()
    sysm = System(s0.r, snap["H"], snap["s"], snap["mat"], s0.density, damping=s0.damping, dt=s0.dt)
    sysm.restore(snap)
    return sysm


def test_k0_consolidation_target():
    assert consolidation_target(load(None)) == 1e5  # isotropic: the scalar p0 of before
    t = consolidation_target(load(None, {"sample.k0": 0.5}))
    np.testing.assert_allclose(t, [75e3, 75e3, 150e3])
    assert t.mean() == pytest.approx(1e5)


def test_k0_specimen_has_an_anisotropic_fabric(specimens):
    iso, k0, unl = (specimens[k].info for k in ("iso", "k0", "k0_unloaded"))
    # the K0 specimen is held at sigma_xx = sigma_yy = 0.5 sigma_zz, mean 100 kPa
    assert k0["sigma_kPa"] == pytest.approx([75.0, 75.0, 150.0], rel=0.01)
    assert k0["p_kPa"] == pytest.approx(100.0, rel=0.01)
    assert iso["sigma_kPa"] == pytest.approx([100.0] * 3, rel=0.01)
    assert abs(iso["fabric"]["F_q"]) < 0.03  # isotropic to the scatter of ~850 contacts
    f = k0["fabric"]
    assert f["F_zz"] > f["F_xx"] + 0.03 and f["F_zz"] > f["F_yy"] + 0.03
    # F_q of K0 less the isotropic one's, seeds 1-4 at 500 particles: 0.049-0.064; unloaded: 0.012-0.046
    assert f["F_q"] > iso["fabric"]["F_q"] + 0.03
    # unloaded to isotropic p0: isotropic stress, the fabric keeps part of its anisotropy
    assert unl["sigma_kPa"] == pytest.approx([100.0] * 3, rel=0.01)
    assert iso["fabric"]["F_q"] + 0.005 < unl["fabric"]["F_q"] < f["F_q"]
    assert [s["stage"] for s in unl["stages"]][-2:] == ["isotropic unloading", "test friction"]
    for info in (iso, k0, unl):
        assert abs(info["void_ratio"] - 0.64) <= 0.01


def test_fluid_compliance_from_the_config():
    assert fluid_compliance(load(None).cyclic) == 0.0
    cfg = load(None, {"cyclic.saturation": 0.99, "monotonic.fluid_compliance_per_Pa": 3e-9})
    assert fluid_compliance(cfg.cyclic) == pytest.approx(0.01 * (1 / 2e5 - 1 / 2.2e9), rel=1e-12)
    assert fluid_compliance(cfg.monotonic) == 3e-9
    assert CyclicTest.from_config(_fresh_dummy(), cfg).fluid_compliance == fluid_compliance(cfg.cyclic)


def _fresh_dummy() -> System:
    return system_from_cartesian([R, R], np.eye(3) * 0.04, [[0.01] * 3, [0.012, 0.01, 0.01]], mat_vector())


def test_constant_volume_without_compliance(specimens):
    sysm = _fresh(specimens["iso"])
    test = CyclicTest(sysm, 0.2, 0.083, max_cycles=1, samples_per_cycle=50, fluid_compliance=0.0)
    test.run_cycle()
    vol = np.prod(test.samples[:, 1:4], axis=1)
    assert np.max(np.abs(vol / test.volume0 - 1.0)) < 1e-9


def test_volume_follows_the_pore_fluid_in_a_cyclic_test(specimens):
    compliance = 2e-8  # K_f = 50 MPa
    runs = {}
    for c in (0.0, compliance):
        test = CyclicTest(_fresh(specimens["iso"]), 0.2, 0.083, max_cycles=1, samples_per_cycle=100,
                          fluid_compliance=c)
        runs[c] = (test, test.run_cycle())
    test, row = runs[compliance]
    obs = test.observe()
    eps_v = obs["eps_v_pct"].to_numpy() / 100.0
    du = test.p0 - obs["p_kPa"].to_numpy() * 1e3  # excess pore pressure, Pa
    # the fluid's volume change is resolved (1e-4 and more here, of the order of the strain 2e-3)
    assert np.abs(compliance * du).max() > 3e-5
    np.testing.assert_allclose(eps_v, compliance * du, rtol=0, atol=1e-3 * np.abs(compliance * du).max())
    # eps_xx = eps_yy, and the axial strain is the prescribed one
    h = test.samples[:, 1:4] / test.H0
    np.testing.assert_allclose(h[:, 0], h[:, 1], rtol=1e-12)
    assert obs["eps_zz_pct"].max() == pytest.approx(0.2, rel=0.01)
    # a compressible pore fluid lets the skeleton contract: less pore pressure per cycle
    assert row["r_u_max"] < 0.8 * runs[0.0][1]["r_u_max"]


def test_partial_slip_softens_a_specimen_and_dissipates_more_at_small_cyclic_strains(specimens):
    """One undrained cycle at 0.02 % on the same specimen with and without partial slip: its
    contacts carry shear forces from the preparation, so they load on the softened branch from the
    first strain on; the specimen is softer and its loop is wider (what the law is for: a modulus
    that falls and a damping that rises with the amplitude, before contacts slide)."""
    out = {}
    for m in (0.0, 1.0 / 3.0):
        sysm = _fresh(specimens["iso"])
        sysm.mat[M_SLIP] = m
        test = CyclicTest(sysm, 0.02, 0.083, max_cycles=1, samples_per_cycle=200)
        row = test.run_cycle()
        obs = test.observe()
        eps, q = obs["eps_zz_pct"].to_numpy() / 100.0, obs["q_kPa"].to_numpy()
        loop = abs(float(np.sum(0.5 * (q[1:] + q[:-1]) * np.diff(eps))))  # kPa, the energy of the cycle
        out[m] = (row["q_max_kPa"], loop)
    (q_lin, w_lin), (q_slip, w_slip) = out[0.0], out[1.0 / 3.0]
    assert q_slip < 0.97 * q_lin  # softer
    assert w_slip > 1.2 * w_lin  # more energy dissipated in the cycle


def test_volume_follows_the_pore_fluid_in_a_monotonic_test(specimens):
    compliance = 2e-8
    test = MonotonicTest(_fresh(specimens["iso"]), 0.05, samples=100, target_pct=0.3,
                         fluid_compliance=compliance)
    test.run()
    obs = test.observe()
    eps_v = obs["eps_v_pct"].to_numpy() / 100.0
    du = test.p0 - obs["p_kPa"].to_numpy() * 1e3
    assert np.abs(compliance * du).max() > 1e-5  # resolved: the check below is relative to it
    np.testing.assert_allclose(eps_v, compliance * du, rtol=0, atol=3e-3 * np.abs(compliance * du).max())


def test_reconsolidation_after_a_change_of_the_normal_law(specimens):
    cfg = load(None, {**SMALL, "material.stiffness_exponent": 0.5})
    sysm = _fresh(specimens["iso"])
    sysm.mat[:] = build_material(cfg)
    p_before = float(np.trace(sysm.measure()["stress"]) / 3)
    assert not 0.95e5 < p_before < 1.05e5  # the same overlaps carry other forces
    st = reconsolidate(sysm, cfg)
    np.testing.assert_allclose(st["sigma"], 1e5, rtol=cfg.numerics.stress_tolerance)
    assert st["unbalanced"] < cfg.numerics.unbalanced_tolerance
    assert abs(st["e"] - specimens["iso"].info["void_ratio"]) < 0.01
