"""Time integration: momentum, energy, the cell update, the strain controller and damping."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import DENSITY, E, R, kinetic_energy, mat_vector, stored_energy

from liqdem.dem import SAMPLE_FIELDS, System, pwave_time_step, strain_control
from liqdem.dem.cell import advance_cell, det3, inverse3
from liqdem.dem.engine import _control, stress_control
from liqdem.dem.integrate import leapfrog
from liqdem.dem.neighbours import random_gas


def overlapping_packing(rng, n=60, solid_fraction=0.2, inflate=1.15, mat=None, **kw):
    """A gas at ``solid_fraction``, then every radius inflated: a packing with many overlaps."""
    r = rng.uniform(0.8, 1.2, n) * R
    solid = float(np.sum(4.0 / 3.0 * np.pi * r**3))
    H = np.eye(3) * (solid / solid_fraction) ** (1.0 / 3.0)
    s = random_gas(r, H, rng)
    mat = mat_vector() if mat is None else mat
    return System(r * inflate, H, s, mat, DENSITY, **kw)


def test_momentum_conserved_without_damping(rng):
    sysm = overlapping_packing(rng, damping=0.0)
    assert sysm.measure()["contacts"] > 20
    m = 1.0 / sysm.inv_m
    sysm.u[:] = rng.normal(0.0, 1e-4, sysm.u.shape)
    sysm.w[:] = rng.normal(0.0, 0.1, sysm.w.shape)
    p0 = (m[:, None] * sysm.u).sum(axis=0)
    u0 = sysm.u.copy()
    scale = 0.0
    for _ in range(20):
        sysm.run(10, strain_control())
        p = (m[:, None] * sysm.u).sum(axis=0)
        scale = max(scale, float(np.sum(m * np.linalg.norm(sysm.u, axis=1))))
        assert np.all(np.abs(p - p0) <= 1e-12 * scale), (p - p0) / scale
    # the contacts did change the particles' velocities, by more than their initial spread
    assert sysm.steps == 200
    assert np.median(np.linalg.norm(sysm.u - u0, axis=1)) > 1e-4


def _total_energy(sysm):
    """Kinetic energy at the full step (leapfrog: v_n = v_{n-1/2} + F_n dt / 2m) + springs."""
    sysm.measure()  # forces at the current positions
    u = sysm.u + 0.5 * sysm.dt * sysm.force * sysm.inv_m[:, None]
    w = sysm.w + 0.5 * sysm.dt * sysm.torque * sysm.inv_I[:, None]
    return kinetic_energy(sysm, u, w), stored_energy(sysm)


def test_energy_conserved_frictionless_undamped(rng):
    mat = mat_vector(nu=0.0, rolling=False, twisting=False)
    r_probe = np.array([0.8 * R])
    dt = 0.1 * pwave_time_step(r_probe * 1.15, E, DENSITY)  # min R / sqrt(E/rho) / 10
    sysm = overlapping_packing(rng, mat=mat, damping=0.0, dt=dt)
    kin0, pot0 = _total_energy(sysm)
    assert pot0 > 10 * kin0 > 0.0  # starts from rest (u = 0 is the velocity at -dt/2)
    total0 = kin0 + pot0
    kin_max = 0.0
    for _ in range(40):
        sysm.run(10, strain_control())
        kin, pot = _total_energy(sysm)
        kin_max = max(kin_max, kin)
        assert kin + pot == pytest.approx(total0, rel=0.005)
    assert kin_max > 0.3 * total0  # the springs did release their energy
    np.testing.assert_allclose(sysm.w, 0.0, atol=1e-12)  # central forces: no spin


def test_energy_decreases_with_damping(rng):
    mat = mat_vector(nu=0.0, rolling=False, twisting=False)
    sysm = overlapping_packing(rng, mat=mat, damping=0.3)
    total0 = sum(_total_energy(sysm))
    sysm.run(300, strain_control())
    assert sum(_total_energy(sysm)) < 0.5 * total0


def test_advance_cell_isochoric_diagonal_keeps_volume():
    H = np.array([[3.0, 0.4, -0.2], [0.1, 2.5, 0.3], [-0.3, 0.2, 2.0]]) * 1e-3
    v0 = det3(H)
    L = np.diag([0.3, -0.1, -0.2])
    dt = 1e-3
    for _ in range(2000):
        advance_cell(H, L, dt)
    assert abs(det3(H) / v0 - 1.0) < 1e-12
    # a diagonal L scales the rows exactly: H_ab(t) = H_ab(0) exp(L_aa t)
    H0 = np.array([[3.0, 0.4, -0.2], [0.1, 2.5, 0.3], [-0.3, 0.2, 2.0]]) * 1e-3
    np.testing.assert_allclose(H, np.diag(np.exp(np.diag(L) * 2.0)) @ H0, rtol=1e-12)


def test_advance_cell_simple_shear():
    # L = g e_x e_y^T is nilpotent: exp(L dt) = I + L dt exactly, H_xy += g dt H_yy per step
    H = np.eye(3) * 2.0
    L = np.zeros((3, 3))
    L[0, 1] = 0.5
    for _ in range(100):
        advance_cell(H, L, 1e-3)
    np.testing.assert_allclose(H, [[2.0, 0.1, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 2.0]], rtol=1e-12,
                               atol=1e-15)


def test_advance_cell_rotation_keeps_volume_and_shape():
    # an antisymmetric L is a rigid rotation about z at rate 0.2 rad/s
    H = np.diag([1.0, 2.0, 3.0])
    L = np.array([[0.0, -0.2, 0.0], [0.2, 0.0, 0.0], [0.0, 0.0, 0.0]])
    for _ in range(1000):
        advance_cell(H, L, 1e-3)
    c, s = math.cos(0.2), math.sin(0.2)
    rotation = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    np.testing.assert_allclose(H, rotation @ np.diag([1.0, 2.0, 3.0]), rtol=0, atol=1e-10)
    assert det3(H) == pytest.approx(6.0, rel=1e-10)


def test_inverse3_and_det3():
    H = np.array([[3.0, 0.4, -0.2], [0.1, 2.5, 0.3], [-0.3, 0.2, 2.0]])
    # det by the rule of Sarrus
    det = (3 * 2.5 * 2 + 0.4 * 0.3 * -0.3 + -0.2 * 0.1 * 0.2
           - (-0.2 * 2.5 * -0.3) - 0.4 * 0.1 * 2 - 3 * 0.3 * 0.2)
    assert det3(H) == pytest.approx(det, rel=1e-14)
    np.testing.assert_allclose(inverse3(H) @ H, np.eye(3), atol=1e-14)


def _free_pair():
    """Two spheres far apart in a cube: the cell deforms, nothing touches."""
    H = np.eye(3) * 0.02
    s = np.array([[0.25, 0.25, 0.25], [0.75, 0.75, 0.75]])
    return System([R, R], H, s, mat_vector(), DENSITY, dt=1e-3)


def test_strain_control_constant_rates():
    sysm = _free_pair()
    rates = (0.5, -0.2, 0.1)  # compression positive: L_kk = -rate_k
    samples = sysm.run(300, strain_control(rate=rates), sample_every=50)
    t = 300 * 1e-3
    np.testing.assert_allclose(np.diag(sysm.H), 0.02 * np.exp(-np.array(rates) * t), rtol=1e-12)
    np.testing.assert_allclose(np.diag(sysm.L), -np.array(rates), rtol=1e-15)
    assert sysm.t == pytest.approx(t, rel=1e-12)
    # sample rows at steps 0, 50, ..., 250 (the state before each of those steps)
    col = {name: k for k, name in enumerate(SAMPLE_FIELDS)}
    assert samples.shape == (6, len(SAMPLE_FIELDS))
    np.testing.assert_allclose(samples[:, col["t"]], np.arange(6) * 50 * 1e-3, rtol=1e-12,
                               atol=1e-15)
    np.testing.assert_allclose(samples[:, col["Hxx"]], 0.02 * np.exp(-0.5 * samples[:, col["t"]]),
                               rtol=1e-12)
    np.testing.assert_allclose(samples[:, col["rate_yy"]], -0.2, rtol=1e-15)
    np.testing.assert_array_equal(samples[:, col["contacts"]], 0.0)


def test_strain_control_cyclic_schedule():
    # rate(t) = a cos(w (t - t0)) sampled at mid-step:
    # ln(H/H0) = -(a/w) [sin(w (T - t0)) + sin(w t0)]
    sysm = _free_pair()
    a, w, t0 = 0.4, 2 * math.pi, 0.1
    sysm.run(1000, strain_control(amplitude=(a, -0.5 * a, -0.5 * a), omega=w, t0=t0))
    T = 1.0
    strain = (a / w) * (math.sin(w * (T - t0)) + math.sin(w * t0))
    expected = 0.02 * np.exp(-np.array([1.0, -0.5, -0.5]) * strain)
    np.testing.assert_allclose(np.diag(sysm.H), expected, rtol=1e-6)
    assert sysm.volume == pytest.approx(0.02**3, rel=1e-12)  # the three rates sum to zero


def test_stress_control_law():
    # rate = gain (target - sigma) / (K dt), K = sum kn d^2 n^4 / V, capped at max_rate
    ctrl = stress_control(target=(100.0, 100.0, 100.0), max_rate=0.5, gain=0.1,
                          axes=(True, True, False), rate=(0.0, 0.0, 0.25))
    sums = np.zeros(14)
    vol = 2.0
    sums[0] = 2.0 * 80.0  # sigma_xx = 80 Pa
    sums[4] = 2.0 * 150.0  # sigma_yy = 150 Pa
    sums[9] = 2.0 * 2.0e4  # K_x = 2e4 Pa
    sums[10] = 2.0 * 1.0e2  # K_y = 100 Pa: a large correction, capped
    L = np.zeros((3, 3))
    _control(L, ctrl, sums, vol, 0.0, 1e-3)
    assert -L[0, 0] == pytest.approx(0.1 * 20.0 / (2.0e4 * 1e-3), rel=1e-12)  # 0.1 /s
    assert -L[1, 1] == pytest.approx(-0.5, rel=1e-12)  # extension, at the cap
    assert -L[2, 2] == pytest.approx(0.25, rel=1e-12)  # strain-controlled axis
    sums[9] = 0.0  # no contacts: full rate towards the target
    _control(L, ctrl, sums, vol, 0.0, 1e-3)
    assert -L[0, 0] == pytest.approx(0.5, rel=1e-12)


def test_cundall_damping_in_leapfrog():
    # F_k <- F_k (1 - lambda sign(F_k (v_k + F_k dt / 2m))), then u += F dt / m, s += H^-1 u dt
    s = np.zeros((1, 3))
    u = np.array([[0.0, 1.0, -1.0]])
    w = np.zeros((1, 3))
    force = np.array([[2.0, 2.0, 2.0]])  # accelerating, accelerating, braking
    torque = np.zeros((1, 3))
    inv_m = np.array([0.5])
    inv_I = np.array([1.0])
    Hinv = np.eye(3) * 0.5
    dt, lam = 0.1, 0.2
    H = np.eye(3) * 2.0
    disp2 = leapfrog(s, u, w, force, torque, inv_m, inv_I, Hinv, H, dt, lam, np.zeros((1, 3)))
    np.testing.assert_allclose(u, [[0.1 * 0.8, 1.0 + 0.1 * 0.8, -1.0 + 0.1 * 1.2]], rtol=1e-14)
    np.testing.assert_allclose(s, 0.5 * 0.1 * u, rtol=1e-14)
    # the displacement since the reference, measured with the new cell H: |H s|^2
    assert disp2 == pytest.approx(np.sum((2.0 * s) ** 2), rel=1e-14)


def test_default_time_step_is_pwave_fraction():
    sysm = System([R, 0.5 * R], np.eye(3) * 0.02, [[0.2, 0.2, 0.2], [0.7, 0.7, 0.7]],
                  mat_vector(), DENSITY, dt_safety=0.5)
    # 0.5 * min R / sqrt(E / rho) = 0.5 * 5e-4 / 1e-2 = 0.025 s
    assert sysm.dt == pytest.approx(0.025, rel=1e-12)


def test_snapshot_restore_reproduces_a_run(rng):
    sysm = overlapping_packing(rng, damping=0.1)
    ctrl = strain_control(rate=(1e-3 / 0.05, 0.0, -5e-4 / 0.05))
    sysm.run(50, ctrl)
    snap = sysm.snapshot()
    sysm.run(120, ctrl)
    first = (sysm.s.copy(), sysm.u.copy(), sysm.w.copy(), sysm.H.copy(), sysm.measure()["stress"])
    sysm.restore(snap)
    assert sysm.steps == 50
    sysm.run(120, ctrl)
    second = (sysm.s, sysm.u, sysm.w, sysm.H, sysm.measure()["stress"])
    for a, b in zip(first, second, strict=True):
        np.testing.assert_array_equal(a, b)
