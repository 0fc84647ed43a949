"""Shared helpers for the DEM-core tests.

Units are chosen so that the expected numbers are easy to write by hand: radius R = 1 mm,
contact Young modulus E = 1e8 Pa, so that two equal spheres have kn = E R = 1e5 N/m and an
overlap of 1e-5 m carries Fn = 1 N.
"""

from __future__ import annotations

import numpy as np
import pytest

from liqdem.dem import contact
from liqdem.dem.engine import N_SUMS, System
from liqdem.dem.neighbours import HISTORY

R = 1e-3  # m
E = 1e8  # Pa
DENSITY = 1e12  # kg/m3, the package's scaled quasi-static density


def mat_vector(young=E, nu=0.5, alpha_r=1.0, alpha_tw=1.0, friction_deg=30.0, eta_r=0.47,
               eta_tw=-1.0, rolling=True, twisting=True):
    return contact.material_vector(young, nu, alpha_r, alpha_tw, friction_deg, eta_r, eta_tw,
                                   rolling=rolling, twisting=twisting)


class TwoSpheres:
    """Two spheres and one pair (0, 1, image shift n) fed straight to ``contact_forces``.

    ``xi`` and ``d`` are Cartesian: sphere 0 at ``xi`` and the (image of) sphere 1 at ``xi + d``.
    The positions are not advanced by :meth:`step`: the kernel is called repeatedly on the same
    geometry with the given velocities, which accumulates the incremental springs exactly.
    """

    def __init__(self, ri, rj, d, mat, H=None, xi=None, shift=(0, 0, 0)):
        self.r = np.array([ri, rj], dtype=float)
        self.H = np.eye(3) * 40.0 * max(ri, rj) if H is None else np.array(H, dtype=float)
        xi = 0.5 * self.H.sum(axis=1) if xi is None else np.asarray(xi, dtype=float)
        Hinv = np.linalg.inv(self.H)
        si = Hinv @ xi
        sj = Hinv @ (xi + np.asarray(d, dtype=float)) - np.asarray(shift, dtype=float)
        self.s = np.array([si, sj])
        self.u = np.zeros((2, 3))
        self.w = np.zeros((2, 3))
        self.L = np.zeros((3, 3))
        self.mat = np.asarray(mat, dtype=float)
        self.pi = np.array([0], dtype=np.int32)
        self.pj = np.array([1], dtype=np.int32)
        self.shift = np.array([shift], dtype=np.int32)
        self.hist = np.zeros((1, HISTORY))
        self.force = np.zeros((2, 3))
        self.torque = np.zeros((2, 3))
        self.sums = np.zeros(N_SUMS)

    def set_branch(self, d):
        """Move sphere 1 so that the branch vector becomes ``d`` (history kept)."""
        Hinv = np.linalg.inv(self.H)
        xi = self.H @ self.s[0]
        self.s[1] = Hinv @ (xi + np.asarray(d, dtype=float)) - self.shift[0]

    def step(self, dt, nsteps=1):
        for _ in range(nsteps):
            contact.contact_forces(self.s, self.u, self.w, self.r, self.H, self.L, self.pi,
                                   self.pj, self.shift, self.hist, 1, self.mat, dt, self.force,
                                   self.torque, self.sums)
        return self

    def energy(self):
        return contact.contact_energy(self.s, self.r, self.H, self.pi, self.pj, self.shift,
                                      self.hist, 1, self.mat)

    @property
    def fs(self):
        """Stored shear force (on sphere 1)."""
        return self.hist[0, 0:3].copy()

    @property
    def mr(self):
        """Stored rolling moment (on sphere 1)."""
        return self.hist[0, 3:6].copy()

    @property
    def mt(self):
        """Stored twisting moment (scalar, along the normal, on sphere 1)."""
        return float(self.hist[0, 6])


def system_from_cartesian(radii, H, x, mat, density=DENSITY, **kw) -> System:
    """A :class:`System` with particles at Cartesian positions ``x`` (rows)."""
    H = np.array(H, dtype=float)
    s = np.asarray(x, dtype=float) @ np.linalg.inv(H).T
    return System(radii, H, s, mat, density, **kw)


def pair_set(pi, pj, shift, count=None):
    """The pairs of a list as a set of (i, j, n0, n1, n2)."""
    count = len(pi) if count is None else count
    return {(int(pi[k]), int(pj[k]), int(shift[k, 0]), int(shift[k, 1]), int(shift[k, 2]))
            for k in range(count)}


def brute_set(s, r, H, gap):
    from liqdem.dem.neighbours import brute_force_pairs

    rows = brute_force_pairs(np.ascontiguousarray(s), np.ascontiguousarray(r),
                             np.ascontiguousarray(H, dtype=float), float(gap))
    return {tuple(int(v) for v in row) for row in rows}


def kinetic_energy(system: System, u=None, w=None) -> float:
    u = system.u if u is None else u
    w = system.w if w is None else w
    m = 1.0 / system.inv_m
    inertia = 1.0 / system.inv_I
    return float(0.5 * np.sum(m[:, None] * u**2) + 0.5 * np.sum(inertia[:, None] * w**2))


def stored_energy(system: System) -> float:
    p = system.pairs
    return float(contact.contact_energy(system.s, system.r, system.H, p.pi, p.pj, p.shift,
                                        p.hist, p.count, system.mat))


@pytest.fixture
def rng():
    return np.random.default_rng(20240611)


@pytest.fixture(scope="session")
def specimens(tmp_path_factory):
    """Three 200-particle specimens of the paper's sand at 100 kPa, e = 0.608 (seeds 1-3), for the
    tests of the laboratory protocols; they assert what holds for any realization."""
    from liqdem import api
    from liqdem.config import load

    root = tmp_path_factory.mktemp("specimens200")
    out = []
    for seed in (1, 2, 3):
        path = root / f"s{seed}"
        api.sample(load(None, {"sample.particles": 200, "sample.seed": seed}), path)
        out.append(path)
    return out
