"""Leapfrog integration of the particles' fluctuating motion with Cundall's local damping.

Velocities are those of the half step. The stored translational velocity ``u`` is the
fluctuation about the cell's affine field; the affine part is carried by the reduced coordinates
(``x = H s``), so ``s <- s + H_old^-1 u dt`` while the cell advances to ``H_new``. Local damping
acts on each component of the force and torque (YADE's NewtonIntegrator ``cundallDamp2nd``):
``F_k <- F_k (1 - lambda sign(F_k (v_k + F_k dt / 2m)))``.

The velocity updates are SIMD loops over the flattened arrays (the inverse masses given per
component); so is the position update, which also measures each particle's fluctuation
displacement since the last neighbour-list build, ``|H_new (s - s_ref)|``, and since the last
selection of the working list, ``|H_new (s - s_near)|``; a second loop returns the largest of
each (squared) for the Verlet criteria.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import uint64 as _index

from ._jit import jit

BLOCK = 512  # particles per block of the parallel loop


@jit(inline="always")
def _damped(f, v, inv_m, dt, damping):
    # branch-free sign: the signs of the particles' forces are as good as random
    x = f * (v + 0.5 * dt * f * inv_m)
    sign = (1.0 if x > 0.0 else 0.0) - (1.0 if x < 0.0 else 0.0)
    return f * (1.0 - damping * sign)


@jit(inline="always")
def _kick(v, f, inv_m3, dt, damping, i0, i1):
    """v <- v + dt F_damped / m for particles i0 <= i < i1, component by component over the
    flattened arrays; ``inv_m3`` holds each particle's inverse mass three times (so the loop is
    SIMD code)."""
    vf = v.reshape(-1)
    ff = f.reshape(-1)
    for k in range(_index(3 * i0), _index(3 * i1)):  # unsigned: no negative-index wraparound
        im = inv_m3[k]
        vf[k] += dt * im * _damped(ff[k], vf[k], im, dt, damping)


@jit(inline="always")
def per_component(inv_m, n):
    """The inverse masses (or inertias) per velocity component: each particle's three times;
    an array that already has 3 n entries is returned as it is."""
    return inv_m if inv_m.shape[0] == 3 * n else np.repeat(inv_m, 3)


@jit(inline="always")
def _displacement2(s0, s1, s2, ref, k, h):
    """|H (s - ref_i)|^2 of the new reduced position (s0, s1, s2), ``ref`` flattened (k = 3 i),
    H row-major in ``h``."""
    b0 = s0 - ref[k]
    b1 = s1 - ref[k + _index(1)]
    b2 = s2 - ref[k + _index(2)]
    dx = h[0] * b0 + h[1] * b1 + h[2] * b2
    dy = h[3] * b0 + h[4] * b1 + h[5] * b2
    dz = h[6] * b0 + h[7] * b1 + h[8] * b2
    return dx * dx + dy * dy + dz * dz


@jit(inline="always")
def _largest(d, i0, i1):
    """max(0, d[i0:i1]) in four interleaved running maxima (exact in any order; four chains
    instead of one)."""
    m0 = 0.0
    m1 = 0.0
    m2 = 0.0
    m3 = 0.0
    i = _index(i0)
    end = _index(i1)
    while i + _index(4) <= end:
        m0 = max(m0, d[i])
        m1 = max(m1, d[i + _index(1)])
        m2 = max(m2, d[i + _index(2)])
        m3 = max(m3, d[i + _index(3)])
        i += _index(4)
    while i < end:
        m0 = max(m0, d[i])
        i += _index(1)
    return max(max(m0, m1), max(m2, m3))


@jit(inline="always")
def _drift(s, u, Hinv, Hn, dt, s_ref, s_near, i0, i1, d_ref, d_near):
    """s <- s + H_old^-1 u dt for particles i0 <= i < i1; return the largest squared fluctuation
    displacements |H_new (s - s_ref)|^2 and |H_new (s - s_near)|^2 among them (``d_ref``,
    ``d_near``: scratch arrays of n entries that receive each particle's).

    The update loop has no reduction and takes the arrays flattened (stride 3), so it is SIMD
    code; the maxima follow in a second loop. About 2.5 times faster than one scalar loop that
    keeps the maxima, with the same results bit for bit.
    """
    a00, a01, a02 = dt * Hinv[0, 0], dt * Hinv[0, 1], dt * Hinv[0, 2]
    a10, a11, a12 = dt * Hinv[1, 0], dt * Hinv[1, 1], dt * Hinv[1, 2]
    a20, a21, a22 = dt * Hinv[2, 0], dt * Hinv[2, 1], dt * Hinv[2, 2]
    hn = (Hn[0, 0], Hn[0, 1], Hn[0, 2], Hn[1, 0], Hn[1, 1], Hn[1, 2], Hn[2, 0], Hn[2, 1], Hn[2, 2])
    sf = s.reshape(-1)
    uf = u.reshape(-1)
    rf = s_ref.reshape(-1)
    nf = s_near.reshape(-1)
    for i in range(_index(i0), _index(i1)):  # unsigned: no negative-index wraparound
        k = _index(3) * i  # and unsigned offsets: k + 1 would be signed, with wraparound code
        k1 = k + _index(1)
        k2 = k + _index(2)
        u0, u1, u2 = uf[k], uf[k1], uf[k2]
        s0 = sf[k] + (a00 * u0 + a01 * u1 + a02 * u2)
        s1 = sf[k1] + (a10 * u0 + a11 * u1 + a12 * u2)
        s2 = sf[k2] + (a20 * u0 + a21 * u1 + a22 * u2)
        sf[k] = s0
        sf[k1] = s1
        sf[k2] = s2
        d_ref[i] = _displacement2(s0, s1, s2, rf, k, hn)
        d_near[i] = _displacement2(s0, s1, s2, nf, k, hn)
    return _largest(d_ref, i0, i1), _largest(d_near, i0, i1)


@jit
def leapfrog(s, u, w, force, torque, inv_m, inv_I, Hinv, Hn, dt, damping, s_ref):
    """Advance velocities and reduced positions by one step; return the largest squared
    fluctuation displacement since the reference positions ``s_ref``. ``inv_m``, ``inv_I``: per
    particle (n), or per component (3 n, see :func:`per_component`: what the engine passes)."""
    n = s.shape[0]
    return leapfrog_two_references(s, u, w, force, torque, inv_m, inv_I, Hinv, Hn, dt, damping, s_ref,
                                   s_ref, np.empty(n), np.empty(n))[0]


@jit
def leapfrog_two_references(s, u, w, force, torque, inv_m, inv_I, Hinv, Hn, dt, damping, s_ref, s_near,
                            d_ref, d_near):
    """:func:`leapfrog`, returning the largest squared fluctuation displacements since two
    references: ``s_ref`` (the pair list's build) and ``s_near`` (the working list's selection).
    ``d_ref``, ``d_near``: scratch of n entries each (the time-step loop allocates them once)."""
    n = s.shape[0]
    _kick(u, force, per_component(inv_m, n), dt, damping, 0, n)
    _kick(w, torque, per_component(inv_I, n), dt, damping, 0, n)
    return _drift(s, u, Hinv, Hn, dt, s_ref, s_near, 0, n, d_ref, d_near)


@jit(parallel=True)
def leapfrog_parallel(s, u, w, force, torque, inv_m, inv_I, Hinv, Hn, dt, damping, s_ref, s_near,
                      d_ref, d_near):
    """:func:`leapfrog_two_references` on all threads (each particle is independent: same results)."""
    n = s.shape[0]
    nblocks = (n + BLOCK - 1) // BLOCK
    block_max = np.zeros(nblocks)
    block_near = np.zeros(nblocks)
    inv_m3 = per_component(inv_m, n)
    inv_I3 = per_component(inv_I, n)
    for b in numba.prange(nblocks):
        i0 = b * BLOCK
        i1 = min(n, i0 + BLOCK)
        _kick(u, force, inv_m3, dt, damping, i0, i1)
        _kick(w, torque, inv_I3, dt, damping, i0, i1)
        dm, dn = _drift(s, u, Hinv, Hn, dt, s_ref, s_near, i0, i1, d_ref, d_near)
        block_max[b] = dm
        block_near[b] = dn
    if nblocks == 0:
        return 0.0, 0.0
    return block_max.max(), block_near.max()


@jit
def mean_resultant(force):
    """Mean magnitude of the particles' resultant forces (numerator of the unbalanced ratio)."""
    n = force.shape[0]
    tot = 0.0
    for i in range(n):
        tot += math.sqrt(force[i, 0] ** 2 + force[i, 1] ** 2 + force[i, 2] ** 2)
    return tot / max(n, 1)
