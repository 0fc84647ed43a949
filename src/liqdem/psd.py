"""Grain-size distributions: sieve curves, their statistics, and radii drawn from them.

A curve is percent passing (by mass, as sieve curves are) at increasing sieve diameters, read
between sieves by linear interpolation in the diameter. It is used as a cumulative distribution:
by mass (the default: the drawn specimen's mass follows the curve) or by number.
Diameters are in mm here, as on a sieve report; the DEM gets radii in metres.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from importlib import resources

import numpy as np
import pandas as pd

COARSE_LIMIT_MM = 0.2  # CC: percent by mass coarser than this (paper, section 4)


class GradingError(ValueError):
    """A grading curve that is not a valid cumulative distribution."""


@dataclass(frozen=True)
class Grading:
    """A grading curve: ``passing_pct`` (0..100, non-decreasing) at ``diameters_mm`` (increasing)."""

    diameters_mm: np.ndarray
    passing_pct: np.ndarray
    name: str = "grading"

    def __post_init__(self):
        d = np.asarray(self.diameters_mm, dtype=float)
        p = np.asarray(self.passing_pct, dtype=float)
        object.__setattr__(self, "diameters_mm", d)
        object.__setattr__(self, "passing_pct", p)
        if d.ndim != 1 or d.shape != p.shape or d.size < 2:
            raise GradingError(f"{self.name}: need at least two sieves with one passing value each")
        if not np.all(np.isfinite(d)) or not np.all(np.isfinite(p)):
            raise GradingError(f"{self.name}: sieve diameters and passing values must be finite")
        if np.any(d <= 0) or np.any(np.diff(d) <= 0):
            raise GradingError(f"{self.name}: sieve diameters must be positive and increasing")
        if np.any(np.diff(p) < 0):
            raise GradingError(f"{self.name}: percent passing must not decrease with diameter")
        if abs(p[0]) > 1e-9 or abs(p[-1] - 100.0) > 1e-9:
            raise GradingError(
                f"{self.name}: percent passing must run from 0 at the finest sieve to 100 at the "
                f"coarsest (got {p[0]:g} and {p[-1]:g})"
            )

    # --- the curve -----------------------------------------------------------------------
    def passing(self, d_mm):
        """Percent by mass finer than ``d_mm``."""
        return np.interp(d_mm, self.diameters_mm, self.passing_pct)

    def diameter_at(self, pct):
        """The diameter D_pct with ``pct`` percent finer (inverse of :meth:`passing`)."""
        pct = np.asarray(pct, dtype=float)
        # on a flat stretch of the curve, the smallest diameter with that passing value
        p, idx = np.unique(self.passing_pct, return_index=True)
        return np.interp(pct, p, self.diameters_mm[idx])

    @property
    def d_min(self) -> float:
        return float(self.diameters_mm[np.nonzero(self.passing_pct > 0)[0][0] - 1])

    @property
    def d_max(self) -> float:
        return float(self.diameters_mm[np.nonzero(self.passing_pct >= 100.0)[0][0]])

    def statistics(self) -> dict:
        """D10, D30, D50, D60, D80 (mm), Cu = D60/D10, Cc = D30^2/(D10 D60), CC (% > 0.2 mm)."""
        return _statistics(self.diameter_at, self.passing)

    # --- drawing a specimen ----------------------------------------------------------------
    def draw_diameters(self, n: int, rng: np.random.Generator, by: str = "mass",
                       stratified: bool = True) -> np.ndarray:
        """Draw ``n`` diameters (mm) from the curve read as a cumulative distribution.

        ``by="mass"``: the mass of the drawn specimen follows the curve (the number density is
        the curve's slope divided by D^3); ``by="number"``: the count does. ``stratified`` draws
        one uniform number in each of n equal probability strata (then shuffles), which keeps the
        random draw but removes most of its sampling noise on the specimen's D50 and D80.
        """
        if n < 1:
            raise ValueError("n must be at least 1")
        if by not in ("mass", "number"):
            raise ValueError(f"by must be 'mass' or 'number', not {by!r}")
        if stratified:
            v = (np.arange(n) + rng.random(n)) / n
            rng.shuffle(v)
        else:
            v = rng.random(n)
        d = self.diameters_mm
        dp = np.diff(self.passing_pct) / 100.0
        keep = dp > 0
        a, b, w = d[:-1][keep], d[1:][keep], dp[keep]
        if by == "number":
            cum = np.concatenate([[0.0], np.cumsum(w)])
            seg = np.clip(np.searchsorted(cum, v, side="right") - 1, 0, len(w) - 1)
            frac = (v - cum[seg]) / w[seg]
            return a[seg] + frac * (b[seg] - a[seg])
        # mass density w/(b-a) on [a, b]; number density proportional to it / D^3. Only IEEE-754
        # basic operations and sqrt, which round the same on every CPU: numpy's float power goes
        # to Intel's SVML on AVX-512 CPUs (X86_V4) and to libm elsewhere, which differ in the last
        # bit for about a quarter of the diameters, and so gave other packings from the same seed
        density = w / (b - a)
        inv2a, inv2b = 1.0 / (a * a), 1.0 / (b * b)
        wn = density * (inv2a - inv2b) / 2.0
        cum = np.concatenate([[0.0], np.cumsum(wn)]) / wn.sum()
        seg = np.clip(np.searchsorted(cum, v, side="right") - 1, 0, len(w) - 1)
        frac = (v - cum[seg]) / (cum[seg + 1] - cum[seg])
        return 1.0 / np.sqrt(inv2a[seg] - frac * (inv2a[seg] - inv2b[seg]))


def _statistics(diameter_at, passing) -> dict:
    d10, d30, d50, d60, d80 = (float(diameter_at(x)) for x in (10, 30, 50, 60, 80))
    return {
        "D10_mm": d10,
        "D30_mm": d30,
        "D50_mm": d50,
        "D60_mm": d60,
        "D80_mm": d80,
        "Cu": d60 / d10,
        "Cc": d30**2 / (d10 * d60),
        "CC_pct": 100.0 - float(passing(COARSE_LIMIT_MM)),
    }


def specimen_statistics(diameters_mm, by: str = "mass") -> dict:
    """The statistics of :meth:`Grading.statistics` for a drawn specimen.

    The specimen's cumulative curve (by mass or by number) puts each particle's share at the
    middle of its step, so a specimen drawn from a curve reproduces that curve's quantiles.
    """
    d = np.sort(np.asarray(diameters_mm, dtype=float))
    weight = d * d * d if by == "mass" else np.ones_like(d)
    cum = (np.cumsum(weight) - 0.5 * weight) / weight.sum() * 100.0
    return _statistics(lambda pct: np.interp(pct, cum, d), lambda x: np.interp(x, d, cum))


def specimen_curve(diameters_mm, sieves_mm, by: str = "mass") -> np.ndarray:
    """Percent (by mass or number) of a specimen finer than each sieve."""
    d = np.asarray(diameters_mm, dtype=float)
    weight = d * d * d if by == "mass" else np.ones_like(d)
    return np.array([weight[d < s].sum() for s in np.atleast_1d(sieves_mm)]) / weight.sum() * 100.0


def read_grading(path, name: str | None = None) -> Grading:
    """A grading from a CSV with columns ``diameter_mm`` and ``passing_pct`` ('#' comments)."""
    try:
        table = pd.read_csv(path, comment="#")
    except (OSError, pd.errors.ParserError) as exc:
        raise GradingError(f"{path}: cannot read grading ({exc})") from exc
    missing = {"diameter_mm", "passing_pct"} - set(table.columns)
    if missing:
        raise GradingError(f"{path}: missing column(s) {', '.join(sorted(missing))}")
    return Grading(table["diameter_mm"].to_numpy(), table["passing_pct"].to_numpy(),
                   name=name or str(path))


@functools.lru_cache(maxsize=1)
def ottawa_f65() -> Grading:
    """The mean grading of Ottawa F-65 sand (paper, Table 2), shipped with the package."""
    with resources.as_file(resources.files("liqdem") / "data" / "ottawa_f65.csv") as path:
        return read_grading(path, name="ottawa-f65")


def ottawa_f65_cov() -> np.ndarray:
    """The coefficient of variation of percent passing at each sieve of Table 2."""
    with resources.as_file(resources.files("liqdem") / "data" / "ottawa_f65.csv") as path:
        return pd.read_csv(path, comment="#")["cov"].to_numpy()


def random_grading(rng: np.random.Generator, mean: Grading | None = None, cov=None,
                   scale: float = 1.0, name: str = "random grading") -> Grading:
    """A random grading curve around ``mean`` with the coefficient of variation ``cov`` x ``scale``.

    Default: the Ottawa F-65 mean curve and COV of the paper's Table 2. The curve is built from
    the coarsest sieve down by independent ratios, P_i = P_(i+1) V_i with V_i in [0, 1], so every
    curve is monotone, 100 % at the coarsest sieve and 0 at the finest (where the mean is 0). Since
    E[P_i] and E[P_i^2] are products of the ratios' moments, each V_i is given the mean
    m_i / m_(i+1) and second moment E[P_i^2] / E[P_(i+1)^2]: an ensemble reproduces the mean and
    COV at every sieve exactly in expectation, with no clipping (clipping at 100 % would bias both,
    e.g. at the 0.425 mm sieve, mean 99.677 % and COV 0.007, where one standard deviation is twice
    the mean retained fraction).

    V_i is Beta distributed. Where the Beta of those moments would be singular at a bound (a shape
    parameter below 1: a small mean fraction with a large spread, like that 0.425 mm sieve) V_i is
    instead exactly at the bound with a probability pi and Beta(2, b) distributed away from it
    otherwise, with pi and b matching the same two moments: most curves then have nothing retained
    on that sieve and the others a little, which keeps the ensemble's sample COV close to its
    target. Where the finer sieve has the smaller COV than the next coarser one allows (the ratio
    would need a negative variance), V_i is taken as fixed and that sieve's COV is the coarser one's.
    """
    mean = ottawa_f65() if mean is None else mean
    cov = ottawa_f65_cov() if cov is None else np.asarray(cov, dtype=float)
    if cov.shape != mean.passing_pct.shape:
        raise GradingError(f"{name}: need one COV per sieve ({mean.passing_pct.size}), got {cov.size}")
    if not np.isfinite(scale) or scale < 0 or np.any(~np.isfinite(cov)) or np.any(cov < 0):
        raise GradingError(f"{name}: COV and its scale must be finite and >= 0")
    m = mean.passing_pct / 100.0
    c = cov * scale
    m2 = m**2 * (1.0 + c**2)
    p = np.empty_like(m)
    p[-1] = 1.0
    for i in range(m.size - 2, -1, -1):
        if m[i + 1] <= 0.0 or m[i] <= 0.0:
            p[i] = 0.0
            continue
        mu = min(m[i] / m[i + 1], 1.0)
        var = m2[i] / m2[i + 1] - mu**2
        p[i] = p[i + 1] * _unit_variate(rng, mu, var, f"{name}: sieve {mean.diameters_mm[i]:g} mm")
    p[0] = 0.0 if m[0] == 0.0 else p[0]
    pct = np.minimum(np.maximum.accumulate(p * 100.0), 100.0)
    pct[-1] = 100.0
    return Grading(mean.diameters_mm.copy(), pct, name=name)


def _unit_variate(rng: np.random.Generator, mu: float, var: float, where: str) -> float:
    """One number in [0, 1] with mean ``mu`` and variance ``var`` (see :func:`random_grading`)."""
    if mu >= 1.0 or mu <= 0.0 or var <= 1e-15:
        return mu
    spread = mu * (1.0 - mu)
    if var >= spread:
        raise GradingError(f"{where}: COV too large for a monotone curve (the ratio to the next "
                           f"coarser sieve needs a variance {var:.3g}, at most {spread:.3g} is "
                           f"possible); lower the COV or its scale")
    nu = spread / var - 1.0
    a, b = mu * nu, (1.0 - mu) * nu
    if min(a, b) >= 1.0:
        return float(rng.beta(a, b))
    # zero-inflated at the near bound: the gap g (1 - V, or V) is 0 with probability pi and
    # Beta(2, beta) otherwise, with E[g] and E[g^2] those of the target
    near_one = b < a
    g_mean = 1.0 - mu if near_one else mu
    ratio = (var + g_mean**2) / g_mean  # E[g^2] / E[g], the same with or without the zeros
    alpha = 2.0
    beta = (alpha + 1.0) / ratio - alpha - 1.0
    pi = 1.0 - g_mean * (alpha + beta) / alpha
    g = 0.0 if rng.random() < pi else float(rng.beta(alpha, beta))
    return 1.0 - g if near_one else g
