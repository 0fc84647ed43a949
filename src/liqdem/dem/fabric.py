"""Contact-normal fabric: F = <n (x) n> over the touching contacts (trace 1; I/3 if isotropic).

The deviator ``F - I/3`` measures the anisotropy of the contact network that stress and strain
histories leave behind (e.g. anisotropic, K0, consolidation: more contacts along the major
principal stress, F_zz > F_xx).
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import jit
from .neighbours import branch_vector


@jit
def fabric_sums(s, r, H, pi, pj, shift, npairs, out):
    """Add n (x) n of every touching pair to the 3x3 ``out`` (zeroed first); return the count."""
    for a in range(3):
        for b in range(3):
            out[a, b] = 0.0
    count = 0
    for p in range(npairs):
        i, j, d0, d1, d2 = branch_vector(p, s, H, pi, pj, shift)
        dist2 = d0 * d0 + d1 * d1 + d2 * d2
        rsum = r[i] + r[j]
        if dist2 >= rsum * rsum:
            continue
        inv = 1.0 / math.sqrt(dist2)
        n = (d0 * inv, d1 * inv, d2 * inv)
        for a in range(3):
            for b in range(3):
                out[a, b] += n[a] * n[b]
        count += 1
    return count


def contact_fabric(system) -> dict:
    """The fabric tensor of a :class:`~liqdem.dem.engine.System`'s current contacts.

    Returns ``F`` (3x3, trace 1), its ``deviator`` F - I/3, ``F_q = F_zz - (F_xx + F_yy)/2``
    (positive: more contacts along z, the fabric analogue of q) and the number of ``contacts``.
    """
    p = system.pairs
    out = np.zeros((3, 3))
    count = int(fabric_sums(system.s, system.r, system.H, p.pi, p.pj, p.shift, p.count, out))
    F = out / count if count else np.full((3, 3), np.nan)
    return {"F": F, "deviator": F - np.eye(3) / 3.0,
            "F_q": float(F[2, 2] - 0.5 * (F[0, 0] + F[1, 1])), "contacts": count}


def fabric_record(system) -> dict:
    """:func:`contact_fabric` as flat numbers for a run's summary."""
    f = contact_fabric(system)
    F = f["F"]
    return {"F_xx": float(F[0, 0]), "F_yy": float(F[1, 1]), "F_zz": float(F[2, 2]),
            "F_xy": float(F[0, 1]), "F_xz": float(F[0, 2]), "F_yz": float(F[1, 2]),
            "F_q": f["F_q"], "contacts": f["contacts"]}
