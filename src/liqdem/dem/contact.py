"""Contact laws and the contact loop.

The law is YADE's ``Law2_ScGeom6D_CohFrictPhys_CohesionMoment`` without cohesion, in its
incremental form, with the stiffnesses of ``Ip2_CohFrictMat_CohFrictMat_CohFrictPhys``:

* normal: ``Fn = kn * overlap``, no tension, ``kn = 2 E Ri Rj / (Ri + Rj)``;
* shear: incremental, rotated with the contact normal (and the mean spin about it), capped by
  Coulomb ``|Fs| <= tan(phi) Fn``, ``ks = nu kn``;
* rolling: incremental from the relative rolling rotation, ``kr = alpha_r ks Ri Rj``, capped at
  ``eta_r min(Ri, Rj) Fn``;
* twisting: incremental, ``ktw = alpha_tw ks Ri Rj``, capped at ``eta_tw min(Ri, Rj) Fn`` when
  ``eta_tw >= 0`` (``eta_tw < 0``: elastic, no limit, YADE's default).

Three switchable extensions, in :func:`hertz_dashpot_law`; the loop is compiled for the one law a
run uses (:func:`law_parameters`), so while all are absent the code is the linear law's, bit for
bit:

* pressure-dependent (Hertz–Mindlin-like) stiffness, exponent ``alpha`` (0: linear, 0.5: Hertz):
  the tangent stiffness ``k = kn (delta / delta_ref)^alpha`` and the normal force its integral,
  ``Fn = k delta / (1 + alpha)``, so the normal spring stores ``k delta^2 / ((1+alpha)(2+alpha))``
  and conserves energy. The reference overlap is the one at which the contact carries the reference
  force ``F_ref = p_ref (Ri + Rj)^2`` (about the mean contact force of a packing at the reference
  pressure ``p_ref``) with exactly the linear law's stiffness: ``delta_ref = (1 + alpha) F_ref / kn``.
  A specimen at ``p_ref`` therefore has about the linear law's stiffness, and the stiffness grows
  as ``p^(alpha/(1+alpha))`` (``p^(1/3)`` for Hertz). Shear, rolling and twisting use the current
  tangent stiffness: ``ks = nu k`` (incremental, as in YADE's Hertz–Mindlin).
* a viscous normal dashpot ``Fd = -c vn``, ``c = 2 beta sqrt(m* k)`` with ``m* = mi mj/(mi + mj)``
  from the particle density and the damping ratio ``beta`` from a coefficient of restitution
  ``e``: the total normal force is never tensile, so the contact ends when the force reaches zero
  and ``beta`` is the one that gives ``e`` exactly for the linear law with that cut-off
  (:func:`damping_ratio`; without the cut-off it would be ``-ln e / sqrt(pi^2 + ln^2 e)``), about
  ``e`` for the Hertz-like law. The Coulomb, rolling and twisting limits use the elastic normal
  force.
* partial slip (Mindlin–Deresiewicz micro-slip), exponent ``m`` (0: absent, 1/3: Mindlin and
  Deresiewicz): while an increment loads the shear spring (it makes ``|Fs|`` grow) the shear
  stiffness is ``ks (1 - |Fs| / (tan(phi) Fn))^m``, so the contact softens as its annulus of slip
  spreads and reaches the Coulomb limit at the shear displacement ``tan(phi) Fn / ((1 - m) ks)``
  (1.5 times the linear law's at m = 1/3), along ``Fs = tan(phi) Fn [1 - (1 - (1 - m) ks s /
  (tan(phi) Fn))^(1 / (1 - m))]``, Mindlin and Deresiewicz's curve for a constant normal force at
  m = 1/3. An increment that unloads the spring acts at the initial stiffness ``ks``. There is no
  memory of the turning point (the history holds the force alone): where Mindlin and Deresiewicz
  unload along a curve twice the loading one (Masing's rule), this law unloads elastically, so a
  cycle dissipates the area between the loading curve and the line of slope ``ks``, and the energy
  the spring can give back is ``|Fs|^2 / (2 ks)``, as in the linear law (:func:`contact_energy`).

Geometry: ``d = x_j + H n - x_i`` from i to j, ``normal = d / |d|``; the relative velocity at the
contact is that of YADE's ``ScGeom`` with ``avoidGranularRatcheting`` (lever arms Ri, Rj). The law
never sees the cell: the loop hands it the branch vector and the affine relative velocity L d.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import uint64 as _index

from ._jit import jit
from .neighbours import (
    H_FS,
    H_MR,
    H_MT,
    H_N,
    HISTORY,
    MAX_CHUNKS,
    PAIR_BLOCK,
    PARTICLES_PER_CHUNK,
    branch_vector,
)

# material parameter vector layout
(M_YOUNG, M_NU, M_ALPHA_R, M_ALPHA_TW, M_TAN_PHI, M_ETA_R, M_ETA_TW, M_ROLLING, M_TWISTING,
 M_EXPONENT, M_P_REF, M_BETA, M_DENSITY, M_SLIP) = range(14)
N_MATERIAL = 14
# the values that mean "absent" of the entries added after the first nine (older saved states
# hold only those nine, or thirteen): linear stiffness, p_ref 100 kPa, no dashpot, density
# unknown, no partial slip
MATERIAL_TAIL = (0.0, 1.0e5, 0.0, 0.0, 0.0)


def restitution_of(beta: float) -> float:
    """The coefficient of restitution of a linear spring-dashpot of damping ratio ``beta`` < 1
    whose total force never pulls: the contact ends when the force, not the overlap, reaches zero
    (Schwager & Poeschel 2007), e = exp(-beta / s (pi - atan2(2 beta s, 1 - 2 beta^2))),
    s = sqrt(1 - beta^2). Without the cut-off it would be exp(-beta pi / s)."""
    b = float(beta)
    if not 0.0 <= b < 1.0:
        raise ValueError(f"damping ratio {b!r}: allowed >= 0 and < 1")
    sq = math.sqrt(1.0 - b * b)
    return math.exp(-b / sq * (math.pi - math.atan2(2.0 * b * sq, 1.0 - 2.0 * b * b)))


RESTITUTION_MIN = 0.14  # about exp(-2), the restitution of the critically damped contact


def damping_ratio(restitution: float) -> float:
    """The damping ratio beta of the dashpot ``c = 2 beta sqrt(m* k)`` that gives the coefficient
    of restitution e of a linear contact with the no-tension cut-off (:func:`restitution_of`
    inverted; e = 1: 0). The formula without the cut-off, -ln e / sqrt(pi^2 + ln^2 e), gives a
    beta 5 % smaller at e = 0.8 and 16 % smaller at e = 0.5, and contacts that bounce back at
    e = 0.81 and 0.55 instead."""
    e = float(restitution)
    if not RESTITUTION_MIN <= e <= 1.0:
        raise ValueError(f"restitution {e!r}: allowed >= {RESTITUTION_MIN:g} and <= 1")
    if e == 1.0:
        return 0.0
    lo, hi = 0.0, 1.0 - 1e-15
    for _ in range(200):  # bisection: restitution_of falls monotonically with beta
        mid = 0.5 * (lo + hi)
        if restitution_of(mid) > e:
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-15:
            break
    return 0.5 * (lo + hi)


def complete_material(mat) -> np.ndarray:
    """A material vector of the current layout: an older, shorter one padded with "absent"."""
    m = np.asarray(mat, dtype=float)
    if m.shape[0] >= N_MATERIAL:
        return m.copy()
    out = np.empty(N_MATERIAL)
    out[: m.shape[0]] = m
    out[m.shape[0]:] = MATERIAL_TAIL[m.shape[0] - 9:]
    return out


def material_vector(young, nu, alpha_r, alpha_tw, friction_deg, eta_r, eta_tw, rolling=True, twisting=True,
                    stiffness_exponent=0.0, reference_pressure=1.0e5, restitution=1.0, density=0.0,
                    slip_exponent=0.0):
    """Pack the contact parameters for the kernels (angles in degrees, SI otherwise).

    ``stiffness_exponent`` alpha and ``reference_pressure`` p_ref (Pa): the pressure-dependent
    stiffness (alpha = 0: the linear law); ``restitution`` e (1: no dashpot) with the particle
    ``density`` (kg/m3) that gives the dashpot's masses; ``slip_exponent`` m: partial slip
    (0: none, 1/3: Mindlin–Deresiewicz; below 1).
    """
    m = np.zeros(N_MATERIAL)
    m[M_YOUNG] = young
    m[M_NU] = nu
    m[M_ALPHA_R] = alpha_r
    m[M_ALPHA_TW] = alpha_tw
    m[M_TAN_PHI] = math.tan(math.radians(friction_deg))
    m[M_ETA_R] = eta_r
    m[M_ETA_TW] = eta_tw
    m[M_ROLLING] = 1.0 if rolling else 0.0
    m[M_TWISTING] = 1.0 if twisting else 0.0
    m[M_EXPONENT] = stiffness_exponent
    m[M_P_REF] = reference_pressure
    m[M_BETA] = damping_ratio(restitution)
    m[M_DENSITY] = density
    if not 0.0 <= slip_exponent < 1.0:
        raise ValueError(f"slip exponent {slip_exponent!r}: allowed >= 0 and < 1")
    m[M_SLIP] = slip_exponent
    if m[M_BETA] > 0.0 and not density > 0.0:
        raise ValueError("a dashpot (restitution < 1) needs the particle density")
    return m


@jit(inline="always")
def _rotated(v0, v1, v2, ax0, ax1, ax2, tw0, tw1, tw2):
    """v - v x a, then minus its cross product with t (YADE's ScGeom::rotate), for a 3-vector."""
    c0 = v1 * ax2 - v2 * ax1
    c1 = v2 * ax0 - v0 * ax2
    c2 = v0 * ax1 - v1 * ax0
    v0 -= c0
    v1 -= c1
    v2 -= c2
    c0 = v1 * tw2 - v2 * tw1
    c1 = v2 * tw0 - v0 * tw2
    c2 = v0 * tw1 - v1 * tw0
    return v0 - c0, v1 - c1, v2 - c2


@jit(inline="always")
def _tangential(h, ri, rj, fn, ks, n0, n1, n2, vt0, vt1, vt2, wr0, wr1, wr2, wsum_n, dt,
                alpha_r, alpha_tw, tan_phi, eta_r, eta_tw, rolling, twisting, slip):
    """Shear force, rolling and twisting moments of one contact of normal force ``fn`` and shear
    stiffness ``ks`` (the initial one, with the partial slip of exponent ``slip``), from its history
    ``h`` (a 10-tuple in the layout of the history rows: shear force (3), rolling moment (3),
    twisting moment, normal of the last step (3)).

    Returns the new shear force on j (3), rolling moment (3) and twisting moment, then the moment
    on j (3); the new history's normal is ``n``. A pure function of its arguments: the loop loads
    and stores the history row (no array reaches the law, so no reference count is taken per
    pair; and the results are flat, which numba's parallel array analysis needs).
    """
    # rotate the stored vectors with the normal: axis o x n, and the twist about the normal
    o0, o1, o2 = h[H_N], h[H_N + 1], h[H_N + 2]
    ax0 = o1 * n2 - o2 * n1
    ax1 = o2 * n0 - o0 * n2
    ax2 = o0 * n1 - o1 * n0
    half_spin = 0.5 * dt * wsum_n
    tw0, tw1, tw2 = half_spin * n0, half_spin * n1, half_spin * n2
    f0, f1, f2 = _rotated(h[H_FS], h[H_FS + 1], h[H_FS + 2], ax0, ax1, ax2, tw0, tw1, tw2)

    # shear: keep the rotated force in the tangent plane, add the increment, cap by Coulomb
    # (in two statements, the same roundings as the one ``f0 - fdn * n0 - ks * vt0 * dt``)
    fdn = f0 * n0 + f1 * n1 + f2 * n2
    f0 = f0 - fdn * n0
    f1 = f1 - fdn * n1
    f2 = f2 - fdn * n2
    fmax = tan_phi * fn
    kt = ks
    if slip != 0.0:  # partial slip: an increment that loads the spring acts at the softened stiffness
        if fmax > 0.0 and f0 * vt0 + f1 * vt1 + f2 * vt2 < 0.0:
            kt = ks * max(1.0 - math.sqrt(f0 * f0 + f1 * f1 + f2 * f2) / fmax, 0.0) ** slip
    f0 = f0 - kt * vt0 * dt
    f1 = f1 - kt * vt1 * dt
    f2 = f2 - kt * vt2 * dt
    fs2 = f0 * f0 + f1 * f1 + f2 * f2
    if fs2 > fmax * fmax:
        scale = fmax / math.sqrt(fs2)
        f0 *= scale
        f1 *= scale
        f2 *= scale

    m0 = 0.0
    m1 = 0.0
    m2 = 0.0
    rmin = min(ri, rj)
    wn = wr0 * n0 + wr1 * n1 + wr2 * n2
    r0, r1, r2 = h[H_MR], h[H_MR + 1], h[H_MR + 2]
    if rolling:
        kr = alpha_r * ks * ri * rj
        r0, r1, r2 = _rotated(r0, r1, r2, ax0, ax1, ax2, tw0, tw1, tw2)
        rdn = r0 * n0 + r1 * n1 + r2 * n2
        r0 = r0 - rdn * n0 - kr * (wr0 - wn * n0) * dt
        r1 = r1 - rdn * n1 - kr * (wr1 - wn * n1) * dt
        r2 = r2 - rdn * n2 - kr * (wr2 - wn * n2) * dt
        mmax = eta_r * rmin * fn
        mr2 = r0 * r0 + r1 * r1 + r2 * r2
        if eta_r >= 0.0 and mr2 > mmax * mmax:
            scale = mmax / math.sqrt(mr2)
            r0 *= scale
            r1 *= scale
            r2 *= scale
        m0 += r0
        m1 += r1
        m2 += r2
    mt = h[H_MT]
    if twisting:
        ktw = alpha_tw * ks * ri * rj
        mt = mt - ktw * wn * dt
        if eta_tw >= 0.0:
            tmax = eta_tw * rmin * fn
            if mt > tmax:
                mt = tmax
            elif mt < -tmax:
                mt = -tmax
        m0 += mt * n0
        m1 += mt * n1
        m2 += mt * n2
    return f0, f1, f2, r0, r1, r2, mt, m0, m1, m2


@jit(inline="always")
def linear_rolling_law(h, ri, rj, overlap, n0, n1, n2, vt0, vt1, vt2, wr0, wr1, wr2, wsum_n,
                       dt, young, nu, alpha_r, alpha_tw, tan_phi, eta_r, eta_tw, rolling, twisting):
    """One contact of the paper's law, from its history ``h`` (10-tuple, see :func:`_tangential`).

    Inputs: radii, overlap (> 0), unit normal (i to j), tangential relative velocity of j with
    respect to i at the contact, relative angular velocity w_j - w_i, the spin (w_i + w_j).n,
    the time step and the material scalars. Returns (fx, fy, fz, mx, my, mz, kn, fs (3),
    mr (3), mt): the force on j (the opposite acts on i), the rolling + twisting moment on j (the
    opposite acts on i), the normal stiffness, and the contact's new shear force, rolling and
    twisting moments (its history, with the normal n).
    """
    kn = 2.0 * young * ri * rj / (ri + rj)
    ks = nu * kn
    fn = kn * overlap
    f0, f1, f2, r0, r1, r2, mt, m0, m1, m2 = _tangential(
        h, ri, rj, fn, ks, n0, n1, n2, vt0, vt1, vt2, wr0, wr1, wr2, wsum_n, dt,
        alpha_r, alpha_tw, tan_phi, eta_r, eta_tw, rolling, twisting, 0.0)
    return fn * n0 + f0, fn * n1 + f1, fn * n2 + f2, m0, m1, m2, kn, f0, f1, f2, r0, r1, r2, mt


@jit(inline="always")
def hertz_dashpot_law(h, ri, rj, overlap, n0, n1, n2, vn, vt0, vt1, vt2, wr0, wr1, wr2, wsum_n,
                      dt, young, nu, alpha_r, alpha_tw, tan_phi, eta_r, eta_tw, rolling, twisting,
                      exponent, p_ref, beta, density, slip):
    """The law with a pressure-dependent stiffness (``exponent`` alpha, ``p_ref``), a normal
    dashpot (``beta``, particle ``density``) and partial slip (exponent ``slip``): the same inputs
    as :func:`linear_rolling_law` plus the normal relative velocity ``vn`` (j from i, positive
    when separating); returns the same, ``kn`` the tangent normal stiffness. With alpha = 0,
    beta = 0 and slip = 0 it is the linear law (to rounding; the loop calls
    :func:`linear_rolling_law` then, so the paper's law stays bitwise what it was).
    """
    kn = 2.0 * young * ri * rj / (ri + rj)
    if exponent != 0.0:
        rsum = ri + rj
        delta_ref = (1.0 + exponent) * p_ref * rsum * rsum / kn
        kn = kn * (overlap / delta_ref) ** exponent
        fn = kn * overlap / (1.0 + exponent)
    else:
        fn = kn * overlap
    ks = nu * kn
    f0, f1, f2, r0, r1, r2, mt, m0, m1, m2 = _tangential(
        h, ri, rj, fn, ks, n0, n1, n2, vt0, vt1, vt2, wr0, wr1, wr2, wsum_n, dt,
        alpha_r, alpha_tw, tan_phi, eta_r, eta_tw, rolling, twisting, slip)
    if beta > 0.0:
        mi = density * ri * ri * ri
        mj = density * rj * rj * rj
        mstar = (4.0 / 3.0 * math.pi) * mi * mj / (mi + mj)
        fn = fn - 2.0 * beta * math.sqrt(mstar * kn) * vn
        if fn < 0.0:
            fn = 0.0
    return fn * n0 + f0, fn * n1 + f1, fn * n2 + f2, m0, m1, m2, kn, f0, f1, f2, r0, r1, r2, mt


@jit(inline="always")
def _geometry_tuple(H, L):
    return (H[0, 0], H[0, 1], H[0, 2], H[1, 0], H[1, 1], H[1, 2], H[2, 0], H[2, 1], H[2, 2],
            L[0, 0], L[0, 1], L[0, 2], L[1, 0], L[1, 1], L[1, 2], L[2, 0], L[2, 1], L[2, 2])


@jit(inline="always")
def _linear_law_tuple(mat):
    return (mat[M_YOUNG], mat[M_NU], mat[M_ALPHA_R], mat[M_ALPHA_TW], mat[M_TAN_PHI],
            mat[M_ETA_R], mat[M_ETA_TW], mat[M_ROLLING], mat[M_TWISTING])


@jit(inline="always")
def _extra_tuple(mat):
    return (mat[M_EXPONENT], mat[M_P_REF], mat[M_BETA], mat[M_DENSITY], mat[M_SLIP])


@jit(inline="always")
def _is_linear(mat):
    return mat[M_EXPONENT] == 0.0 and mat[M_BETA] == 0.0 and mat[M_SLIP] == 0.0


def law_parameters(mat) -> tuple:
    """(law, extra): the parameter tuples of the law a material vector asks for, for
    :func:`contact_loop`. ``law`` holds the linear law's nine numbers; ``extra`` is None while the
    stiffness exponent, the dashpot and partial slip are absent, else (exponent, p_ref, beta,
    density), and (exponent, p_ref, beta, density, slip) with partial slip: a tuple of another
    length is another type, so the loop without slip is compiled without its branch. Numba
    prunes the branch on ``extra is None`` when it compiles the loop, so the paper's law compiles
    to exactly the code it had, and a run compiles only the law it uses."""
    m = complete_material(mat)
    law = tuple(float(x) for x in m[:9])
    if m[M_EXPONENT] == 0.0 and m[M_BETA] == 0.0 and m[M_SLIP] == 0.0:
        return law, None
    extra = tuple(float(x) for x in m[M_EXPONENT:M_DENSITY + 1])
    return law, extra + ((float(m[M_SLIP]),) if m[M_SLIP] != 0.0 else ())


# The contact loop works on blocks of PAIR_BLOCK pairs in steps: a scalar gather puts the touching
# pairs' inputs into a block buffer (one row of BUFFER_STRIDE entries per field), the law
# runs over the buffer in place (contiguous rows and no branches the compiler cannot turn into
# selects: it is compiled to SIMD code, several contacts per instruction), and a scalar pass
# stores the histories and adds the forces to the particles. Buffer rows, inputs:
# branch vector (3), affine + fluctuating relative velocity u_j - u_i + L d (3), spins w_i (3)
# and w_j (3), radii Ri, Rj, the history row (HISTORY); after the law: force on j (in the
# velocity rows), torques on i and on j (in the spin rows), the new history, the normal stiffness.
# The law's pass has no sums across contacts: a SIMD reduction would add in an order that depends
# on how the compiler vectorised the loop (which differs between a kernel compiled in this process
# and one loaded from the cache); the scalar pass adds the stress sums contact by contact.
B_D, B_DV, B_WI, B_WJ, B_RI, B_RJ, B_H = 0, 3, 6, 9, 12, 13, 14
B_F, B_TI, B_TJ = B_DV, B_WI, B_WJ
B_KN = B_H + HISTORY  # written by the law: the normal stiffness
N_BUFFER_ROWS = B_KN + 1
# entries per buffer row: one cache line more than a block, so that the rows of one column do not
# all fall in the same few cache sets (a stride of a power of two bytes thrashes the L1 cache)
BUFFER_STRIDE = PAIR_BLOCK + 8
N_BLOCK_SUMS = 14  # stress (9), affine axial stiffness (3), contacts, sum of contact forces
# from this many particles on, the contact loops gather in two passes (:func:`_gather_two_pass`);
# measured here (1 MiB of L2 cache per core), the two gathers cost about the same at 6000
TWO_PASS_GATHER = 6000


@jit(inline="always")
def _at(row, q):
    """Index of entry q of a buffer row, unsigned (no negative-index wraparound code per access)."""
    return _index(row * BUFFER_STRIDE) + _index(q)


@jit(inline="always")
def _branch(p, s, pi, pj, shift, g):
    """(i, j, d) of pair ``p`` as unsigned indices and the branch vector, from the cell ``g``
    (:func:`liqdem.dem.neighbours.branch_vector` with H in a tuple; ``s`` and ``shift``
    flattened)."""
    i = _index(pi[p])
    j = _index(pj[p])
    ki = _index(3) * i
    kj = _index(3) * j
    kp = _index(3) * p
    a0 = s[kj] + shift[kp] - s[ki]
    a1 = s[kj + _index(1)] + shift[kp + _index(1)] - s[ki + _index(1)]
    a2 = s[kj + _index(2)] + shift[kp + _index(2)] - s[ki + _index(2)]
    return (i, j, g[0] * a0 + g[1] * a1 + g[2] * a2, g[3] * a0 + g[4] * a1 + g[5] * a2,
            g[6] * a0 + g[7] * a1 + g[8] * a2)


@jit(inline="always")
def _lose_history(p, hist):
    """Pair ``p`` is apart: its history (``hist`` flattened), if it has one, goes."""
    h = _index(HISTORY) * p
    n = h + _index(H_N)  # unsigned throughout: a signed offset brings wraparound code
    if hist[n] != 0.0 or hist[n + _index(1)] != 0.0 or hist[n + _index(2)] != 0.0:
        for c in range(HISTORY):
            hist[h + _index(c)] = 0.0


@jit(inline="always")
def _load_contact(q, p, i, j, d0, d1, d2, u, w, r, hist, g, buf):
    """The inputs of contact ``p`` (particles i, j, branch vector d) besides d into buffer column q
    (``u``, ``w``, ``hist`` flattened)."""
    ki = _index(3) * i
    kj = _index(3) * j
    buf[_at(B_DV, q)] = u[kj] - u[ki] + g[9] * d0 + g[10] * d1 + g[11] * d2
    buf[_at(B_DV + 1, q)] = u[kj + _index(1)] - u[ki + _index(1)] + g[12] * d0 + g[13] * d1 + g[14] * d2
    buf[_at(B_DV + 2, q)] = u[kj + _index(2)] - u[ki + _index(2)] + g[15] * d0 + g[16] * d1 + g[17] * d2
    for k in range(3):
        buf[_at(B_WI + k, q)] = w[ki + _index(k)]
        buf[_at(B_WJ + k, q)] = w[kj + _index(k)]
    buf[_at(B_RI, q)] = r[i]
    buf[_at(B_RJ, q)] = r[j]
    h = _index(HISTORY) * p
    for c in range(HISTORY):
        buf[_at(B_H + c, q)] = hist[h + _index(c)]


@jit(inline="always")
def _gather_one_pass(p0, p1, s, u, w, r, pi, pj, shift, hist, g, buf, idx):
    """The gather step on pairs p0 <= p < p1 (at most PAIR_BLOCK): the branch vector from the cell ``g``
    (H and L, row-major); each touching pair's inputs go to the next buffer column, its index to
    ``idx``; a pair that is not touching loses its history. Returns the number of touching pairs.
    ``s``, ``u``, ``w``, ``shift`` and ``hist`` are flattened (see :func:`_block`).

    One pass, a branch on whether the pair touches: the faster gather while the particles' arrays
    fit the L2 cache (see :func:`_gather_two_pass`).
    """
    nc = _index(0)
    for p in range(_index(p0), _index(p1)):  # unsigned indices: no negative-index wraparound
        i, j, d0, d1, d2 = _branch(p, s, pi, pj, shift, g)
        rsum = r[i] + r[j]
        if d0 * d0 + d1 * d1 + d2 * d2 >= rsum * rsum:
            _lose_history(p, hist)
            continue
        idx[nc] = p
        buf[_at(B_D, nc)] = d0
        buf[_at(B_D + 1, nc)] = d1
        buf[_at(B_D + 2, nc)] = d2
        _load_contact(nc, p, i, j, d0, d1, d2, u, w, r, hist, g, buf)
        nc += _index(1)
    return nc


@jit(inline="always")
def _gather_two_pass(p0, p1, s, u, w, r, pi, pj, shift, hist, live, g, buf, idx, apart):
    """:func:`_gather_one_pass` in two passes, with the same results bit for bit (``apart``: scratch
    for the indices of the pairs that lose their histories).

    ``live[p]`` is 0 only where pair p holds no history: it is set to whether the pair touches,
    and a pair that is apart is looked at only if it was live. A pair apart at its last step too
    (43 % of the working pairs at 30 000 particles) then costs no load from its history row,
    which would be a cache miss; the row is zero, so nothing changes.

    The first pass tests every pair and lists the touching ones without a branch (each pair is
    written to the next buffer column, and the column advances only if it touches); the second
    loads the listed contacts' velocities and histories. Whether a pair touches is not
    predictable, and in one pass each mispredicted branch holds back the loads of the contacts
    after it: once the particles no longer fit the L2 cache, their latencies add up, and the one
    pass costs about twice as much per pair at 30 000 particles as at 3000. The two passes cost
    about the same per pair at both sizes, but they store more: about 10 % more per step at 3000.
    """
    nc = _index(0)
    na = _index(0)
    for p in range(_index(p0), _index(p1)):  # unsigned indices: no negative-index wraparound
        i, j, d0, d1, d2 = _branch(p, s, pi, pj, shift, g)
        rsum = r[i] + r[j]
        touching = d0 * d0 + d1 * d1 + d2 * d2 < rsum * rsum
        idx[nc] = p
        buf[_at(B_D, nc)] = d0
        buf[_at(B_D + 1, nc)] = d1
        buf[_at(B_D + 2, nc)] = d2
        apart[na] = p
        was = live[p]
        live[p] = touching
        nc += _index(touching)
        na += _index(not touching) & _index(was)
    for m in range(na):
        _lose_history(apart[m], hist)
    for q in range(nc):
        p = idx[q]
        _load_contact(q, p, _index(pi[p]), _index(pj[p]), buf[_at(B_D, q)], buf[_at(B_D + 1, q)],
                      buf[_at(B_D + 2, q)], u, w, r, hist, g, buf)
    return nc


@jit(inline="always")
def _law(nc, buf, law, extra, dt):
    """The law step: the contact law of the ``nc`` buffered contacts, in place (see the buffer rows)."""
    for q in range(nc):
        d0 = buf[_at(B_D, q)]
        d1 = buf[_at(B_D + 1, q)]
        d2 = buf[_at(B_D + 2, q)]
        ri = buf[_at(B_RI, q)]
        rj = buf[_at(B_RJ, q)]
        dist = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        inv = 1.0 / dist
        n0 = d0 * inv
        n1 = d1 * inv
        n2 = d2 * inv
        # defensive (the gather's touching test computes the same distance): never a tensile force
        overlap = max(ri + rj - dist, 0.0)
        # velocity of j relative to i at the contact: fluctuation + affine (L d) + spins
        wi0, wi1, wi2 = buf[_at(B_WI, q)], buf[_at(B_WI + 1, q)], buf[_at(B_WI + 2, q)]
        wj0, wj1, wj2 = buf[_at(B_WJ, q)], buf[_at(B_WJ + 1, q)], buf[_at(B_WJ + 2, q)]
        c0 = -(rj * wj0 + ri * wi0)
        c1 = -(rj * wj1 + ri * wi1)
        c2 = -(rj * wj2 + ri * wi2)
        v0 = buf[_at(B_DV, q)] + (c1 * n2 - c2 * n1)
        v1 = buf[_at(B_DV + 1, q)] + (c2 * n0 - c0 * n2)
        v2 = buf[_at(B_DV + 2, q)] + (c0 * n1 - c1 * n0)
        vn = v0 * n0 + v1 * n1 + v2 * n2
        wsum_n = (wi0 + wj0) * n0 + (wi1 + wj1) * n1 + (wi2 + wj2) * n2
        h = (buf[_at(B_H, q)], buf[_at(B_H + 1, q)], buf[_at(B_H + 2, q)], buf[_at(B_H + 3, q)],
             buf[_at(B_H + 4, q)], buf[_at(B_H + 5, q)], buf[_at(B_H + 6, q)], buf[_at(B_H + 7, q)],
             buf[_at(B_H + 8, q)], buf[_at(B_H + 9, q)])
        if extra is None:  # pruned at compile time: one law per compiled loop
            fx, fy, fz, mx, my, mz, kn, f0, f1, f2, r0, r1, r2, mt = linear_rolling_law(
                h, ri, rj, overlap, n0, n1, n2,
                v0 - vn * n0, v1 - vn * n1, v2 - vn * n2,
                wj0 - wi0, wj1 - wi1, wj2 - wi2, wsum_n, dt,
                law[0], law[1], law[2], law[3], law[4], law[5], law[6], law[7] != 0.0, law[8] != 0.0,
            )
        else:
            fx, fy, fz, mx, my, mz, kn, f0, f1, f2, r0, r1, r2, mt = hertz_dashpot_law(
                h, ri, rj, overlap, n0, n1, n2, vn,
                v0 - vn * n0, v1 - vn * n1, v2 - vn * n2,
                wj0 - wi0, wj1 - wi1, wj2 - wi2, wsum_n, dt,
                law[0], law[1], law[2], law[3], law[4], law[5], law[6], law[7] != 0.0, law[8] != 0.0,
                extra[0], extra[1], extra[2], extra[3], 0.0 if len(extra) == 4 else extra[len(extra) - 1],
            )
        buf[_at(B_H + H_FS, q)] = f0
        buf[_at(B_H + H_FS + 1, q)] = f1
        buf[_at(B_H + H_FS + 2, q)] = f2
        buf[_at(B_H + H_MR, q)] = r0
        buf[_at(B_H + H_MR + 1, q)] = r1
        buf[_at(B_H + H_MR + 2, q)] = r2
        buf[_at(B_H + H_MT, q)] = mt
        buf[_at(B_H + H_N, q)] = n0
        buf[_at(B_H + H_N + 1, q)] = n1
        buf[_at(B_H + H_N + 2, q)] = n2
        # torques of the force about each centre: lever arms to the middle of the overlap
        li = ri - 0.5 * overlap
        lj = rj - 0.5 * overlap
        tx = n1 * fz - n2 * fy
        ty = n2 * fx - n0 * fz
        tz = n0 * fy - n1 * fx
        buf[_at(B_F, q)] = fx
        buf[_at(B_F + 1, q)] = fy
        buf[_at(B_F + 2, q)] = fz
        buf[_at(B_TI, q)] = -li * tx - mx
        buf[_at(B_TI + 1, q)] = -li * ty - my
        buf[_at(B_TI + 2, q)] = -li * tz - mz
        buf[_at(B_TJ, q)] = -lj * tx + mx
        buf[_at(B_TJ + 1, q)] = -lj * ty + my
        buf[_at(B_TJ + 2, q)] = -lj * tz + mz
        buf[_at(B_KN, q)] = kn


@jit(inline="always")
def _add_contact_sums(acc, row, buf, q):
    """Add buffered contact q to the sums ``acc[row]`` (N_BLOCK_SUMS: sum of F_j (x) d row-major,
    the affine axial stiffness sums kn |d|^2 n_k^4, the number of contacts, the sum of contact
    force magnitudes)."""
    d0 = buf[_at(B_D, q)]
    d1 = buf[_at(B_D + 1, q)]
    d2 = buf[_at(B_D + 2, q)]
    fx = buf[_at(B_F, q)]
    fy = buf[_at(B_F + 1, q)]
    fz = buf[_at(B_F + 2, q)]
    n0 = buf[_at(B_H + H_N, q)]
    n1 = buf[_at(B_H + H_N + 1, q)]
    n2 = buf[_at(B_H + H_N + 2, q)]
    kn = buf[_at(B_KN, q)]
    acc[row, 0] += fx * d0
    acc[row, 1] += fx * d1
    acc[row, 2] += fx * d2
    acc[row, 3] += fy * d0
    acc[row, 4] += fy * d1
    acc[row, 5] += fy * d2
    acc[row, 6] += fz * d0
    acc[row, 7] += fz * d1
    acc[row, 8] += fz * d2
    acc[row, 9] += kn * d0 * d0 * n0 * n0
    acc[row, 10] += kn * d1 * d1 * n1 * n1
    acc[row, 11] += kn * d2 * d2 * n2 * n2
    acc[row, 12] += 1.0
    acc[row, 13] += math.sqrt(fx * fx + fy * fy + fz * fz)


@jit(inline="always")
def _store_history(nc, buf, idx, hist):
    """The buffered contacts' new histories into their rows (``hist`` flattened)."""
    for q in range(nc):
        h = _index(HISTORY) * idx[q]
        for c in range(HISTORY):
            hist[h + _index(c)] = buf[_at(B_H + c, q)]


@jit(inline="always")
def _block(p0, p1, s, u, w, r, pi, pj, shift, hist, live, g, law, extra, dt, buf, idx, apart):
    """Pairs p0 <= p < p1: gather, law, histories stored; returns the number of touching pairs,
    whose forces and torques the buffer then holds (the caller adds them to the particles). The
    gather is the two-pass one from TWO_PASS_GATHER particles on (``apart``: its scratch;
    ``live``: which pairs may hold a history, kept by that gather alone).

    ``s``, ``u``, ``w``, ``shift`` and ``hist`` come flattened (:func:`_flat`): their rows are then
    indexed with constant strides, which spares a multiplication by a row length held in a
    register (or reloaded from the stack) at every access."""
    if r.shape[0] >= TWO_PASS_GATHER:
        nc = _gather_two_pass(p0, p1, s, u, w, r, pi, pj, shift, hist, live, g, buf, idx, apart)
    else:
        nc = _gather_one_pass(p0, p1, s, u, w, r, pi, pj, shift, hist, g, buf, idx)
    _law(nc, buf, law, extra, dt)
    _store_history(nc, buf, idx, hist)
    return nc


@jit(inline="always")
def _load6(ff, tf, k):
    """Force and torque of the particle at flat index k (= 3 i), as one 6-tuple."""
    return (ff[k], ff[k + _index(1)], ff[k + _index(2)], tf[k], tf[k + _index(1)],
            tf[k + _index(2)])


@jit(inline="always")
def _store6(ff, tf, k, a):
    ff[k] = a[0]
    ff[k + _index(1)] = a[1]
    ff[k + _index(2)] = a[2]
    tf[k] = a[3]
    tf[k + _index(1)] = a[4]
    tf[k + _index(2)] = a[5]


@jit(inline="always")
def _minus_force_plus_torque_i(a, buf, q):
    """The running sums of i (``a``: force and torque, see :func:`_load6`) after buffered
    contact q: the force on i is -F. The contact loops' scatter keeps the sums of i in registers
    while i stays the same: the pairs are sorted by i and j > i, so these are the same additions
    in the same order as through memory. (The switch to a new i stays inline in each loop: as a
    function returning the tuple from two branches it cost 25 % of the serial loop.)"""
    return (a[0] - buf[_at(B_F, q)], a[1] - buf[_at(B_F + 1, q)], a[2] - buf[_at(B_F + 2, q)],
            a[3] + buf[_at(B_TI, q)], a[4] + buf[_at(B_TI + 1, q)], a[5] + buf[_at(B_TI + 2, q)])


@jit(inline="always")
def _add_to_j(ff, tf, kj, buf, q):
    """Buffered contact q's force and torque on j, added at flat index kj (= 3 j)."""
    for k in range(3):
        ff[kj + _index(k)] += buf[_at(B_F + k, q)]
        tf[kj + _index(k)] += buf[_at(B_TJ + k, q)]


@jit(inline="always")
def _flat(s, u, w, shift, hist, force, torque):
    """The contact loops' row arrays as flat views (C order: the same memory)."""
    return (s.reshape(-1), u.reshape(-1), w.reshape(-1), shift.reshape(-1), hist.reshape(-1),
            force.reshape(-1), torque.reshape(-1))


@jit
def contact_forces(s, u, w, r, H, L, pi, pj, shift, hist, npairs, mat, dt, force, torque, sums):
    """Forces and torques of every pair of the list; stress and servo stiffness sums.

    ``force`` and ``torque`` are overwritten. ``sums`` receives: [0:9] sum of F_j (x) d (row-major),
    [9:12] the affine axial stiffness sums kn |d|^2 n_k^4, [12] the number of contacts,
    [13] the sum of contact force magnitudes. Serial: each pair adds to both particles.
    """
    live = np.ones(npairs, dtype=np.uint8)  # any pair may hold a history
    if _is_linear(mat):
        contact_loop(s, u, w, r, H, L, pi, pj, shift, hist, live, npairs, _linear_law_tuple(mat),
                     None, dt, force, torque, sums, True)
    else:
        contact_loop(s, u, w, r, H, L, pi, pj, shift, hist, live, npairs, _linear_law_tuple(mat),
                     _extra_tuple(mat), dt, force, torque, sums, True)


@jit
def contact_loop(s, u, w, r, H, L, pi, pj, shift, hist, live, npairs, law, extra, dt, force, torque,
                 sums, with_sums):
    """:func:`contact_forces` with the law's parameters as tuples (:func:`law_parameters`),
    compiled for one law. ``sums`` is written only ``with_sums``: a step that needs neither the
    stress nor the stiffness (strain control between samples) skips their 14 sums per contact,
    and the forces and histories are the same bit for bit either way. ``live`` (one per pair,
    uint8): 0 only where the pair holds no history (:func:`_gather_two_pass`, which updates it;
    all ones is always right)."""
    n = s.shape[0]
    for i in range(n):
        for k in range(3):
            force[i, k] = 0.0
            torque[i, k] = 0.0
    # a fresh array, not a view of sums: the compiler then knows the forces' stores miss it
    acc = np.zeros((1, N_BLOCK_SUMS))
    g = _geometry_tuple(H, L)
    buf = np.empty(N_BUFFER_ROWS * BUFFER_STRIDE)
    idx = np.empty(PAIR_BLOCK, dtype=np.uint64)
    apart = np.empty(PAIR_BLOCK, dtype=np.uint64)
    sf, uf, wf, shf, hf, ff, tf = _flat(s, u, w, shift, hist, force, torque)
    for p0 in range(0, npairs, PAIR_BLOCK):
        nc = _block(p0, min(npairs, p0 + PAIR_BLOCK), sf, uf, wf, r, pi, pj, shf, hf, live, g, law,
                    extra, dt, buf, idx, apart)
        if with_sums:
            for q in range(nc):
                _add_contact_sums(acc, 0, buf, q)
        if nc == 0:
            continue
        ki = _index(3) * _index(pi[idx[0]])  # i's sums in registers (_minus_force_plus_torque_i)
        a = _load6(ff, tf, ki)
        for q in range(nc):
            p = idx[q]
            k = _index(3) * _index(pi[p])
            if k != ki:
                _store6(ff, tf, ki, a)
                ki = k
                a = _load6(ff, tf, ki)
            a = _minus_force_plus_torque_i(a, buf, q)
            _add_to_j(ff, tf, _index(3) * _index(pj[p]), buf, q)
        _store6(ff, tf, ki, a)
    if with_sums:
        for k in range(N_BLOCK_SUMS):
            sums[k] = acc[0, k]


@jit(inline="always")
def parallel_chunks(n):
    """The number of particle chunks of the threaded contact loop: fixed by ``n`` alone, so the
    results do not depend on the number of threads."""
    return max(1, min(n // PARTICLES_PER_CHUNK, MAX_CHUNKS))



# the threaded contact loop's phases hold at least this many chunks each (direct_span), so that
# a phase has work for several threads
MIN_CHUNKS_PER_PHASE = 6
# direct_span takes the fewest phases that leave at most this share of the pairs' contributions
# more to the foreign list than the most phases allowed would
SPAN_TOLERANCE = 0.01


@jit
def direct_span(pi, pj, npairs, n):
    """The ``span`` of :func:`contact_loop_parallel` for a pair list sorted by i: how many chunks
    after its own a chunk adds the forces on j to directly. The contributions to chunks farther
    on go through the list of foreign contributions, which costs extra stores and a pass;
    every phase (``span + 1`` in all) costs a fork and join of the threads. It is the smallest
    span whose foreign contributions are within SPAN_TOLERANCE of the pairs of those at the
    largest span allowed, which leaves MIN_CHUNKS_PER_PHASE chunks to each phase (0, one phase,
    below that). A function of the pair list alone, so the results do not depend on the threads.
    In rows (about two grain diameters thick, prepare.memory_order) the span covers the slab
    above a particle's; what remains foreign are mostly the pairs across the cell's boundary."""
    nchunks = parallel_chunks(n)
    most = nchunks // MIN_CHUNKS_PER_PHASE - 1
    if most <= 0 or npairs == 0:
        return 0
    at = np.zeros(most + 2, dtype=np.int64)  # at[d]: the pairs d chunks apart (the last: farther)
    for p in range(npairs):
        d = _chunk_of(pj[p], n, nchunks) - _chunk_of(pi[p], n, nchunks)
        at[min(max(d, 0), most + 1)] += 1
    beyond = np.zeros(most + 1, dtype=np.int64)  # beyond[k]: the pairs more than k chunks apart
    beyond[most] = at[most + 1]
    for k in range(most - 1, -1, -1):
        beyond[k] = beyond[k + 1] + at[k + 1]
    for k in range(most + 1):
        if beyond[k] - beyond[most] <= SPAN_TOLERANCE * npairs:
            return k
    return most


@jit(inline="always")
def _chunk_start(c, n, nchunks):
    """First particle of chunk c: j is in chunk floor(j nchunks / n)."""
    return (c * n + nchunks - 1) // nchunks


@jit(inline="always")
def _chunk_of(j, n, nchunks):
    """The chunk of particle j: the c with _chunk_start(c) <= j < _chunk_start(c + 1)."""
    return (j * nchunks) // n


@jit(parallel=True)
def contact_loop_parallel(s, u, w, r, H, L, pi, pj, shift, hist, live, npairs, law, extra, dt,
                          force, torque, sums, with_sums, start, foreign, foreign_j, chunk_sums,
                          span):
    """:func:`contact_loop` on all threads, with results independent of the number of threads;
    ``sums`` is written only ``with_sums``, ``live`` as in :func:`contact_loop`.

    The particles are cut into :func:`parallel_chunks` fixed ranges; a chunk owns the pairs whose
    i is in its range (the pair list is sorted by i: ``start``). Pass 1 takes the chunks in
    ``span + 1`` phases, chunk c in phase ``c % (span + 1)``, the chunks of a phase one per task:
    a chunk's pairs in blocks, as in :func:`contact_loop`, the force on j added straight to j
    when j is in the chunk or in one of the ``span`` chunks after it (no other chunk of the phase
    writes there), else put in the chunk's list of foreign contributions (``foreign``: force and
    torque on j, ``foreign_j``: j; at the chunk's own pair slots, at most one per pair). Then the
    foreign contributions are grouped by the chunk of j, in source order (a counting sort: pass 1
    counts them per source and destination chunk, and the slots are filled one source chunk per
    task), and pass 2, one chunk per task, adds them to its particles. Every sum is taken in an
    order fixed by the pair list and ``span``, which the thread count does not change; ``span``
    (:func:`direct_span`) changes the order only, by rounding. The pairs are those of ``start``
    (the list sorted by i, ``start[n] == npairs``, as the pair list keeps it).
    """
    n = s.shape[0]
    g = _geometry_tuple(H, L)
    nchunks = parallel_chunks(n)
    phases = min(span, nchunks - 1) + 1
    # counts[src, c]: the foreign contributions of chunk src to the particles of chunk c
    counts = np.empty((nchunks, nchunks), dtype=np.int64)
    for c in numba.prange(nchunks):
        for i in range(_chunk_start(c, n, nchunks), _chunk_start(c + 1, n, nchunks)):
            for k in range(3):
                force[i, k] = 0.0
                torque[i, k] = 0.0
        for k in range(N_BLOCK_SUMS):
            chunk_sums[c, k] = 0.0
    for phase in range(phases):
        for t in numba.prange((nchunks - phase + phases - 1) // phases):
            c = phase + t * phases
            lo = _chunk_start(c, n, nchunks)
            hi = _chunk_start(c + 1, n, nchunks)
            direct = _chunk_start(min(c + phases, nchunks), n, nchunks)  # j < direct: straight to j
            buf = np.empty(N_BUFFER_ROWS * BUFFER_STRIDE)
            idx = np.empty(PAIR_BLOCK, dtype=np.uint64)
            apart = np.empty(PAIR_BLOCK, dtype=np.uint64)
            first = start[lo]
            last = start[hi]
            nf = first
            mine = np.zeros(nchunks, dtype=np.int64)  # counts[c], in no cache line of another task
            sf, uf, wf, shf, hf, ff, tf = _flat(s, u, w, shift, hist, force, torque)
            for p0 in range(first, last, PAIR_BLOCK):
                nc = _block(p0, min(last, p0 + PAIR_BLOCK), sf, uf, wf, r, pi, pj, shf, hf, live,
                            g, law, extra, dt, buf, idx, apart)
                if with_sums:
                    for q in range(nc):
                        _add_contact_sums(chunk_sums, c, buf, q)
                if nc == 0:
                    continue
                ki = _index(3) * _index(pi[idx[0]])  # i (the chunk's own) as in contact_loop
                a = _load6(ff, tf, ki)
                for q in range(nc):
                    p = idx[q]
                    k = _index(3) * _index(pi[p])
                    if k != ki:
                        _store6(ff, tf, ki, a)
                        ki = k
                        a = _load6(ff, tf, ki)
                    a = _minus_force_plus_torque_i(a, buf, q)
                    j = pj[p]
                    if j < direct:  # j > i >= lo
                        _add_to_j(ff, tf, _index(3) * _index(j), buf, q)
                    else:
                        for k in range(3):
                            foreign[nf, k] = buf[_at(B_F + k, q)]
                            foreign[nf, 3 + k] = buf[_at(B_TJ + k, q)]
                        foreign_j[nf] = j
                        mine[_chunk_of(j, n, nchunks)] += 1
                        nf += 1
                _store6(ff, tf, ki, a)
            for dest in range(nchunks):
                counts[c, dest] = mine[dest]
    # the foreign contributions grouped by the chunk of j, each group in source order: a counting
    # sort whose counts came with pass 1; the slots of (src, c) follow those of (src - 1, c)
    group = np.empty(nchunks + 1, dtype=np.int64)
    fill = np.empty((nchunks, nchunks), dtype=np.int64)
    total = 0
    for c in range(nchunks):
        group[c] = total
        for src in range(nchunks):
            fill[src, c] = total
            total += counts[src, c]
    group[nchunks] = total
    order = np.empty(total, dtype=np.int64)
    for src in numba.prange(nchunks):
        first = start[_chunk_start(src, n, nchunks)]
        sent = 0  # the source's foreign contributions, at its pair slots from first on
        for c in range(nchunks):
            sent += counts[src, c]
        for e in range(first, first + sent):
            c = _chunk_of(foreign_j[e], n, nchunks)
            order[fill[src, c]] = e
            fill[src, c] += 1
    for c in numba.prange(nchunks):
        for m in range(group[c], group[c + 1]):
            e = order[m]
            j = foreign_j[e]
            for k in range(3):
                force[j, k] += foreign[e, k]
                torque[j, k] += foreign[e, 3 + k]
    if with_sums:
        for k in range(N_BLOCK_SUMS):
            sums[k] = 0.0
        for c in range(nchunks):
            for k in range(N_BLOCK_SUMS):
                sums[k] += chunk_sums[c, k]


@jit
def contact_energy(s, r, H, pi, pj, shift, hist, npairs, mat):
    """Elastic energy stored in the contacts: normal, shear, rolling, twisting springs (the
    tangential springs at the current tangent stiffness)."""
    e = 0.0
    for p in range(npairs):
        i, j, d0, d1, d2 = branch_vector(p, s, H, pi, pj, shift)
        dist = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        ri = r[i]
        rj = r[j]
        overlap = ri + rj - dist
        if overlap <= 0.0:
            continue
        kn = 2.0 * mat[M_YOUNG] * ri * rj / (ri + rj)
        alpha = mat[M_EXPONENT]
        if alpha != 0.0:
            delta_ref = (1.0 + alpha) * mat[M_P_REF] * (ri + rj) ** 2 / kn
            kn = kn * (overlap / delta_ref) ** alpha  # tangent stiffness
            e += kn * overlap * overlap / ((1.0 + alpha) * (2.0 + alpha))
        else:
            e += 0.5 * kn * overlap * overlap
        ks = mat[M_NU] * kn
        h = hist[p]
        if ks > 0.0:
            e += 0.5 * (h[0] ** 2 + h[1] ** 2 + h[2] ** 2) / ks
            kr = mat[M_ALPHA_R] * ks * ri * rj
            if kr > 0.0:
                e += 0.5 * (h[3] ** 2 + h[4] ** 2 + h[5] ** 2) / kr
            ktw = mat[M_ALPHA_TW] * ks * ri * rj
            if ktw > 0.0:
                e += 0.5 * h[6] ** 2 / ktw
    return e
