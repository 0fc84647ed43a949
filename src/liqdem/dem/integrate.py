"""Leapfrog integration of the particles' fluctuating motion with Cundall's local damping.

Velocities are those of the half step. The stored translational velocity ``u`` is the
fluctuation about the cell's affine field; the affine part is carried by the reduced coordinates
(``x = H s``), so ``s <- s + H_old^-1 u dt`` while the cell advances to ``H_new``. Local damping
acts on each component of the force and torque (YADE's NewtonIntegrator ``cundallDamp2nd``):
``F_k <- F_k (1 - lambda sign(F_k (v_k + F_k dt / 2m)))``.

The same pass measures each particle's fluctuation displacement since the last neighbour-list
build, ``|H_new (s - s_ref)|``, and returns the largest (squared) for the Verlet criterion.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from ._jit import jit

BLOCK = 512  # particles per block of the parallel loop


@jit(inline="always")
def _damped(f, v, inv_m, dt, damping):
    # branch-free sign: the signs of the particles' forces are as good as random
    x = f * (v + 0.5 * dt * f * inv_m)
    sign = (1.0 if x > 0.0 else 0.0) - (1.0 if x < 0.0 else 0.0)
    return f * (1.0 - damping * sign)


@jit(inline="always")
def _advance(i, s, u, w, force, torque, inv_m, inv_I, Hinv, Hn, dt, damping, s_ref):
    im = inv_m[i]
    ii = inv_I[i]
    u0 = u[i, 0] + dt * im * _damped(force[i, 0], u[i, 0], im, dt, damping)
    u1 = u[i, 1] + dt * im * _damped(force[i, 1], u[i, 1], im, dt, damping)
    u2 = u[i, 2] + dt * im * _damped(force[i, 2], u[i, 2], im, dt, damping)
    u[i, 0] = u0
    u[i, 1] = u1
    u[i, 2] = u2
    w[i, 0] += dt * ii * _damped(torque[i, 0], w[i, 0], ii, dt, damping)
    w[i, 1] += dt * ii * _damped(torque[i, 1], w[i, 1], ii, dt, damping)
    w[i, 2] += dt * ii * _damped(torque[i, 2], w[i, 2], ii, dt, damping)
    s0 = s[i, 0] + dt * (Hinv[0, 0] * u0 + Hinv[0, 1] * u1 + Hinv[0, 2] * u2)
    s1 = s[i, 1] + dt * (Hinv[1, 0] * u0 + Hinv[1, 1] * u1 + Hinv[1, 2] * u2)
    s2 = s[i, 2] + dt * (Hinv[2, 0] * u0 + Hinv[2, 1] * u1 + Hinv[2, 2] * u2)
    s[i, 0] = s0
    s[i, 1] = s1
    s[i, 2] = s2
    a0 = s0 - s_ref[i, 0]
    a1 = s1 - s_ref[i, 1]
    a2 = s2 - s_ref[i, 2]
    dx = Hn[0, 0] * a0 + Hn[0, 1] * a1 + Hn[0, 2] * a2
    dy = Hn[1, 0] * a0 + Hn[1, 1] * a1 + Hn[1, 2] * a2
    dz = Hn[2, 0] * a0 + Hn[2, 1] * a1 + Hn[2, 2] * a2
    return dx * dx + dy * dy + dz * dz


@jit
def leapfrog(s, u, w, force, torque, inv_m, inv_I, Hinv, Hn, dt, damping, s_ref):
    """Advance velocities and reduced positions by one step; return the largest squared
    fluctuation displacement since the reference positions ``s_ref``."""
    dmax = 0.0
    for i in range(s.shape[0]):
        d2 = _advance(i, s, u, w, force, torque, inv_m, inv_I, Hinv, Hn, dt, damping, s_ref)
        dmax = max(dmax, d2)
    return dmax


@jit(parallel=True)
def leapfrog_parallel(s, u, w, force, torque, inv_m, inv_I, Hinv, Hn, dt, damping, s_ref):
    """:func:`leapfrog` on all threads (each particle is independent: same results)."""
    n = s.shape[0]
    nblocks = (n + BLOCK - 1) // BLOCK
    block_max = np.zeros(nblocks)
    for b in numba.prange(nblocks):
        m = 0.0
        for i in range(b * BLOCK, min(n, (b + 1) * BLOCK)):
            d2 = _advance(i, s, u, w, force, torque, inv_m, inv_I, Hinv, Hn, dt, damping, s_ref)
            m = max(m, d2)
        block_max[b] = m
    return block_max.max() if nblocks > 0 else 0.0


@jit
def mean_resultant(force):
    """Mean magnitude of the particles' resultant forces (numerator of the unbalanced ratio)."""
    n = force.shape[0]
    tot = 0.0
    for i in range(n):
        tot += math.sqrt(force[i, 0] ** 2 + force[i, 1] ** 2 + force[i, 2] ** 2)
    return tot / max(n, 1)
