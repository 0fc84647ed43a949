"""Grain-size distributions: sieve curves, their statistics, and radii drawn from them.

A curve is percent passing (by mass, as sieve curves are) at increasing sieve diameters, read
between sieves by linear interpolation in the diameter. It is used as a cumulative distribution:
by mass (the default: the drawn specimen's mass follows the curve) or by number.
Diameters are in mm here, as on a sieve report; the DEM gets radii in metres.
"""

from __future__ import annotations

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
        # mass density w/(b-a) on [a, b]; number density proportional to it / D^3
        density = w / (b - a)
        inv2a, inv2b = a**-2.0, b**-2.0
        wn = density * (inv2a - inv2b) / 2.0
        cum = np.concatenate([[0.0], np.cumsum(wn)]) / wn.sum()
        seg = np.clip(np.searchsorted(cum, v, side="right") - 1, 0, len(w) - 1)
        frac = (v - cum[seg]) / (cum[seg + 1] - cum[seg])
        return (inv2a[seg] - frac * (inv2a[seg] - inv2b[seg])) ** -0.5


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
    weight = d**3 if by == "mass" else np.ones_like(d)
    cum = (np.cumsum(weight) - 0.5 * weight) / weight.sum() * 100.0
    return _statistics(lambda pct: np.interp(pct, cum, d), lambda x: np.interp(x, d, cum))


def specimen_curve(diameters_mm, sieves_mm, by: str = "mass") -> np.ndarray:
    """Percent (by mass or number) of a specimen finer than each sieve."""
    d = np.asarray(diameters_mm, dtype=float)
    weight = d**3 if by == "mass" else np.ones_like(d)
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


def ottawa_f65() -> Grading:
    """The mean grading of Ottawa F-65 sand (paper, Table 2), shipped with the package."""
    with resources.as_file(resources.files("liqdem") / "data" / "ottawa_f65.csv") as path:
        return read_grading(path, name="ottawa-f65")


def ottawa_f65_cov() -> np.ndarray:
    """The coefficient of variation of percent passing at each sieve of Table 2."""
    with resources.as_file(resources.files("liqdem") / "data" / "ottawa_f65.csv") as path:
        return pd.read_csv(path, comment="#")["cov"].to_numpy()
