"""The periodic cell: a 3x3 matrix H whose columns are the cell's edge vectors.

Particles are stored in reduced (fractional) coordinates ``s``, their position being ``x = H s``;
a homogeneous deformation of the cell therefore carries every particle with the affine field, and
only the fluctuation of a particle's motion is integrated. The cell deforms under a velocity
gradient L, ``dH/dt = L H``.
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import jit


@jit
def inverse3(H):
    """Inverse of a 3x3 matrix (cofactor formula)."""
    a, b, c = H[0, 0], H[0, 1], H[0, 2]
    d, e, f = H[1, 0], H[1, 1], H[1, 2]
    g, h, i = H[2, 0], H[2, 1], H[2, 2]
    det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    out = np.empty((3, 3))
    out[0, 0] = (e * i - f * h) / det
    out[0, 1] = (c * h - b * i) / det
    out[0, 2] = (b * f - c * e) / det
    out[1, 0] = (f * g - d * i) / det
    out[1, 1] = (a * i - c * g) / det
    out[1, 2] = (c * d - a * f) / det
    out[2, 0] = (d * h - e * g) / det
    out[2, 1] = (b * g - a * h) / det
    out[2, 2] = (a * e - b * d) / det
    return out


@jit
def det3(H):
    return (
        H[0, 0] * (H[1, 1] * H[2, 2] - H[1, 2] * H[2, 1])
        - H[0, 1] * (H[1, 0] * H[2, 2] - H[1, 2] * H[2, 0])
        + H[0, 2] * (H[1, 0] * H[2, 1] - H[1, 1] * H[2, 0])
    )


@jit
def perpendicular_widths(H):
    """Distance between opposite faces of the cell along each reduced axis: V / |a_j x a_k|.

    A reduced coordinate s_k changes by at most |x| / width_k over a distance |x|, which is what
    sizes the bins of the neighbour search in a sheared cell.
    """
    vol = abs(det3(H))
    w = np.empty(3)
    for k in range(3):
        j = (k + 1) % 3
        l = (k + 2) % 3
        cx = H[1, j] * H[2, l] - H[2, j] * H[1, l]
        cy = H[2, j] * H[0, l] - H[0, j] * H[2, l]
        cz = H[0, j] * H[1, l] - H[1, j] * H[0, l]
        w[k] = vol / math.sqrt(cx * cx + cy * cy + cz * cz)
    return w


@jit
def advance_cell(H, L, dt):
    """H <- exp(L dt) H.

    A diagonal L (every triaxial path) is exponentiated exactly, so an isochoric gradient
    (trace zero) keeps det H constant to rounding; a general L uses the Taylor series to third
    order, which is exact to far below rounding for the strain increments of one time step.
    """
    diagonal = True
    for a in range(3):
        for b in range(3):
            if a != b and L[a, b] != 0.0:
                diagonal = False
    if diagonal:
        for a in range(3):
            g = math.exp(L[a, a] * dt)
            for b in range(3):
                H[a, b] *= g
        return
    A = L * dt
    A2 = A @ A
    E = np.eye(3) + A + 0.5 * A2 + (A2 @ A) / 6.0
    Hn = E @ H
    for a in range(3):
        for b in range(3):
            H[a, b] = Hn[a, b]


def cube(side: float) -> np.ndarray:
    """The cell matrix of a cube of the given side."""
    return np.eye(3) * float(side)
