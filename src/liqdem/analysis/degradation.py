"""The Allotey–El Naggar degradation law (paper, eq. 4–5), its inverse, Miner's sum, and theta fits.

The strength degradation index of cycle N_c is

    delta_s = 1 + (delta_f - 1) [1 - (1 - D)^theta]^(1/theta),     D = N_c / N_U,

with delta_f = 0.1 (the liquefaction onset) and theta the curve shape parameter: theta = 1 is a
straight line from (0, 1) to (1, delta_f); theta < 1 is concave (delta_s stays high, then falls
fast near liquefaction); theta > 1 convex. D is the damage: with variable amplitudes it adds up
by Miner's rule, D = sum_i 1 / N_U(eps_i) over the cycles done.

theta is fitted per test by bounded least squares on the points (N_c / N_U, delta_s(N_c)) for
N_c = 1 .. N_U (the cycles of ``cycles.csv``), with the standard error of the Gauss–Newton
covariance s^2 (J^T J)^-1, s^2 = SSR / (n - 1).

A stress-controlled test (CSR–N) holds its stress amplitude, so its strength does not degrade; its
stiffness does. Its degradation index is the stiffness degradation index of Idriss et al. (1978),

    delta_N = E_sec,N / E_sec,1,     E_sec = (stress_max - stress_min) / DA,

the secant of each cycle over its double-amplitude strain (q and the axial strain of a triaxial
test, tau and gamma of simple shear): DA_1 / DA_N while the amplitude is held (a specimen that has
lost its stiffness outruns the servo's rate cap, and the stress range of its last cycles falls
below the target). The law is fitted to it relative to its first cycle (:func:`fit_theta_relative`,
delta(N_c / N_U) / delta(1 / N_U) on the cycles 1 < N_c < N_U), ending at the run's own delta_N at
N_U (the cycle of its strain criterion; reported as its ``delta_f``, the law's own delta_f solved
for it, :func:`delta_f_ending_at`): both ends are set by the run, theta is the shape of the curve
between.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pandas as pd

DELTA_F = 0.1
THETA_BOUNDS = (0.05, 10.0)

__all__ = [
    "DELTA_F",
    "THETA_BOUNDS",
    "ThetaFit",
    "cycles_to",
    "damage_at",
    "delta_s",
    "fit_theta",
    "delta_f_ending_at",
    "fit_theta_relative",
    "miner_history",
    "miner_sum",
    "relative_law",
    "stiffness_index",
]


def _check_theta(theta) -> np.ndarray:
    t = np.asarray(theta, dtype=float)
    if np.any(~np.isfinite(t)) or np.any(t <= 0):
        raise ValueError(f"theta must be finite and > 0, got {theta!r}")
    return t


def _check_delta_f(delta_f: float) -> float:
    if not 0.0 <= delta_f < 1.0:
        raise ValueError(f"delta_f must be >= 0 and < 1, got {delta_f!r}")
    return float(delta_f)


def delta_s(D, theta, delta_f: float = DELTA_F):
    """The strength degradation index at damage ``D`` (eq. 4); D is clipped to [0, 1].

    Broadcasts over ``D`` and ``theta``; returns a float for scalar input.
    """
    t = _check_theta(theta)
    delta_f = _check_delta_f(delta_f)
    d = np.clip(np.asarray(D, dtype=float), 0.0, 1.0)
    u = 1.0 - (1.0 - d) ** t  # in [0, 1]
    out = 1.0 + (delta_f - 1.0) * u ** (1.0 / t)
    return float(out) if np.ndim(out) == 0 else out


def damage_at(delta, theta, delta_f: float = DELTA_F):
    """The damage D at which the law reaches ``delta`` (the inverse of :func:`delta_s`).

    D = 1 - (1 - x^theta)^(1/theta), x = (1 - delta) / (1 - delta_f); ``delta`` is clipped to
    [delta_f, 1] (D = 1 at and below the onset, 0 at and above 1).
    """
    t = _check_theta(theta)
    delta_f = _check_delta_f(delta_f)
    x = np.clip((1.0 - np.asarray(delta, dtype=float)) / (1.0 - delta_f), 0.0, 1.0)
    out = 1.0 - (1.0 - x**t) ** (1.0 / t)
    return float(out) if np.ndim(out) == 0 else out


def cycles_to(delta, n_u, theta, delta_f: float = DELTA_F):
    """The number of cycles (real-valued, N_c = D N_U) to degrade to ``delta`` at constant amplitude."""
    out = np.asarray(n_u, dtype=float) * damage_at(delta, theta, delta_f)
    return float(out) if np.ndim(out) == 0 else out


def miner_sum(n_cycles, n_u) -> float:
    """Miner's damage sum D = sum_i n_i / N_U,i of blocks of n_i cycles at amplitudes with N_U,i.

    D >= 1 means the history reaches liquefaction (delta_s = delta_f).
    """
    n = np.asarray(n_cycles, dtype=float)
    nu = np.asarray(n_u, dtype=float)
    if np.any(n < 0) or np.any(~np.isfinite(n)):
        raise ValueError("numbers of cycles must be finite and >= 0")
    if np.any(nu <= 0) or np.any(np.isnan(nu)):
        raise ValueError("N_U must be > 0 (use inf for an amplitude that never liquefies)")
    return float(np.sum(n / nu))


def miner_history(n_u_per_cycle, theta, delta_f: float = DELTA_F) -> pd.DataFrame:
    """Cycle-by-cycle degradation under a variable-amplitude history.

    ``n_u_per_cycle``: N_U at the amplitude of each cycle (from a Wöhler fit, e.g.
    :meth:`liqdem.analysis.regression.WohlerFit.predict_n_u`); ``theta``: a scalar or one value per
    cycle (theta of that cycle's amplitude). The damage after cycle k is D_k = sum_{i<=k} 1/N_U,i
    (Miner's rule) and delta_s_k = delta_s(min(D_k, 1), theta_k). Columns: cycle, n_u, D, delta_s,
    liquefied (D >= 1).
    """
    nu = np.atleast_1d(np.asarray(n_u_per_cycle, dtype=float))
    if np.any(nu <= 0) or np.any(np.isnan(nu)):
        raise ValueError("N_U must be > 0 (use inf for an amplitude that never liquefies)")
    t = np.broadcast_to(_check_theta(theta), nu.shape)
    D = np.cumsum(1.0 / nu)
    return pd.DataFrame({
        "cycle": np.arange(1, nu.size + 1),
        "n_u": nu,
        "D": D,
        "delta_s": delta_s(np.minimum(D, 1.0), t, delta_f),
        "liquefied": D >= 1.0 - 1e-12,
    })


# --- fitting theta -------------------------------------------------------------------------

@dataclass
class ThetaFit:
    """theta of one test: estimate, standard error and how good the fit is."""

    theta: float
    theta_se: float
    n_points: int
    rmse: float
    at_bound: bool
    status: str = "fitted"

    def as_dict(self) -> dict:
        return asdict(self)


def _jac_theta(D, theta, delta_f):
    """d delta_s / d theta at the points D (0 at D = 0 and D = 1, where the law is pinned)."""
    D = np.asarray(D, dtype=float)
    jac = np.zeros_like(D)
    inner = (D > 0) & (D < 1)
    if np.any(inner):
        d = D[inner]
        w = (1.0 - d) ** theta
        u = 1.0 - w
        g = u ** (1.0 / theta)
        du = -w * np.log1p(-d)
        dg = g * (-np.log(u) / theta**2 + du / (theta * u))
        jac[inner] = (delta_f - 1.0) * dg
    return jac


def fit_theta(n_c, delta, n_u, delta_f: float = DELTA_F, bounds=THETA_BOUNDS) -> ThetaFit:
    """Fit theta to the degradation curve ``delta`` (delta_s at cycles ``n_c``) of a test with N_U.

    Bounded least squares (``scipy.optimize.least_squares``, trust-region reflective) on
    delta_s(N_c / N_U; theta) - delta, started from the best of a log-spaced grid. Points at
    N_c > N_U are ignored. Needs at least one cycle before N_U; with a single point (no residual
    degree of freedom) the standard error is NaN.
    """
    from scipy.optimize import least_squares

    nc = np.asarray(n_c, dtype=float)
    y = np.asarray(delta, dtype=float)
    if nc.shape != y.shape:
        raise ValueError("n_c and delta must have the same length")
    if not (np.isfinite(n_u) and n_u > 0):
        raise ValueError(f"N_U must be finite and > 0, got {n_u!r}")
    keep = np.isfinite(nc) & np.isfinite(y) & (nc >= 0) & (nc <= n_u)
    D = nc[keep] / n_u
    y = y[keep]
    n = int(D.size)
    if n == 0 or not np.any((D > 0) & (D < 1)):
        return ThetaFit(math.nan, math.nan, n, math.nan, False, status="too few cycles")
    lo, hi = bounds

    def resid(p):
        return delta_s(D, p[0], delta_f) - y

    def jac(p):
        return _jac_theta(D, p[0], delta_f)[:, None]

    grid = np.geomspace(lo, hi, 41)
    sse = [float(np.sum(resid([g]) ** 2)) for g in grid]
    x0 = float(np.clip(grid[int(np.argmin(sse))], lo * (1 + 1e-9), hi * (1 - 1e-9)))
    res = least_squares(resid, [x0], jac=jac, bounds=([lo], [hi]), method="trf",
                        x_scale=[1.0], xtol=1e-12, ftol=1e-12, gtol=1e-12)
    theta = float(res.x[0])
    r = res.fun
    ssr = float(np.sum(r**2))
    J = _jac_theta(D, theta, delta_f)
    jtj = float(np.sum(J**2))
    dof = n - 1
    se = math.sqrt(ssr / dof / jtj) if dof > 0 and jtj > 0 else math.nan
    at_bound = bool(theta <= lo * (1 + 1e-6) or theta >= hi * (1 - 1e-6))
    return ThetaFit(theta, se, n, math.sqrt(ssr / n), at_bound,
                    status="at bound" if at_bound else "fitted")


# --- a campaign -----------------------------------------------------------------------------

RUN_FIT_COLUMNS = ["run_id", "p0_kPa", "strain_amp_pct", "csr", "N_U", "status", "n_points", "theta",
                   "theta_se", "rmse", "reference", "index", "delta_f"]
STRENGTH, STIFFNESS = "strength delta_s", "stiffness delta_N"
MIXED = ("a table of strain- and stress-controlled runs together: theta statistics group by one loading level, "
         "the strain amplitude or the CSR")
# a stress-controlled cycles table: double-amplitude strain and the stress range of each cycle
STIFFNESS_COLUMNS = {"triaxial": ("eps_double_amplitude_pct", "q_max_kPa", "q_min_kPa"),
                     "simple shear": ("gamma_double_amplitude_pct", "tau_max_kPa", "tau_min_kPa")}


def stiffness_index(cycles: pd.DataFrame) -> pd.Series:
    """delta_N = E_N / E_1 of a stress-controlled run's cycles table, E = (stress_max - stress_min) / DA
    the secant of each cycle over its double-amplitude strain (axial: q, or shear: tau), DA_1 / DA_N
    while the stress amplitude is held; NaN where a cycle has no positive E, all NaN without a first
    cycle. ValueError when the table lacks the columns (:data:`STIFFNESS_COLUMNS`)."""
    cols = next((c for c in STIFFNESS_COLUMNS.values() if set(c) <= set(cycles.columns)), None)
    if cols is None:
        raise ValueError("no stiffness columns: a stress-controlled cycles table has "
                         + " or ".join(", ".join(c) for c in STIFFNESS_COLUMNS.values()))
    da, hi, lo = (pd.to_numeric(cycles[c], errors="coerce") for c in cols)
    secant = ((hi - lo) / da).where((da > 0) & (hi - lo > 0))
    first = secant[cycles["cycle"] == 1]
    if first.empty or not np.isfinite(first.iloc[0]):
        return pd.Series(np.nan, index=cycles.index)
    return secant / float(first.iloc[0])


def _fit_stiffness(cyc: pd.DataFrame, n_u: int, min_cycles: int, bounds) -> dict:
    """theta of a stress-controlled run from its stiffness degradation index (module docstring):
    relative to its first cycle (:func:`fit_theta_relative`, from the cycles 1 < N_c < N_U, so
    N_U >= 3), delta_f the run's delta_N at N_U."""
    out = {"index": STIFFNESS, "reference": "first cycle"}
    try:
        delta = stiffness_index(cyc).to_numpy(dtype=float)
    except ValueError:
        return out | {"status": "no stiffness columns"}
    nc = cyc["cycle"].to_numpy(dtype=float)
    at_nu = delta[nc == n_u]
    if n_u < max(3, min_cycles) or len(cyc) < max(3, min_cycles):
        return out | {"status": "too few cycles"}
    if not np.isfinite(delta[nc == 1]).any():
        return out | {"status": "no first cycle"}
    if not at_nu.size or not np.isfinite(at_nu[0]):
        return out | {"status": "no cycle N_U"}
    if at_nu[0] >= 1.0:
        return out | {"status": "no stiffness loss"}
    fit = fit_theta_relative(nc, delta, float(n_u), bounds=bounds, end=float(at_nu[0]))
    return out | {"status": fit.status, "n_points": fit.n_points, "theta": fit.theta, "theta_se": fit.theta_se,
                  "rmse": fit.rmse, "delta_f": float(at_nu[0])}


def stress_table(table: pd.DataFrame) -> bool:
    """Whether a :func:`liqdem.analysis.data.load_campaign` table holds stress-controlled runs (its
    complete runs say; a run left unreadable or failed may not know its test). DataError if it holds
    both kinds."""
    from .data import DataError, decided

    if "control" not in table.columns:
        return False
    kinds = set(decided(table)["control"].astype(str))
    if {"stress", "strain"} <= kinds:
        raise DataError(MIXED)
    return kinds == {"stress"}


def fit_runs(table: pd.DataFrame, delta_f: float = DELTA_F, min_cycles: int = 2,
             bounds=THETA_BOUNDS) -> pd.DataFrame:
    """theta of every run of a :func:`liqdem.analysis.data.load_campaign` table.

    One row per run, none dropped: ``status`` is "fitted", "at bound" (theta at a bound of
    ``bounds``; kept in the statistics), "censored" (N_U unknown: the run did not liquefy),
    "too few cycles" (N_U < ``min_cycles`` or fewer than ``min_cycles`` rows up to N_U),
    "no cycles table", or the run's own status when it is not complete; for a stress-controlled run
    also "no stiffness columns" (its cycles table lacks the double amplitude or the stress range),
    "no first cycle", "no cycle N_U" (no finite delta_N there) and "no stiffness loss" (delta_N at
    N_U not below 1).
    ``reference``: what the run's index is relative to ("monotonic backbone", the paper's, or
    "first cycle", for which delta_s(1) = 1 by construction while the law gives delta_s(1 / N_U) < 1:
    a small bias of theta towards low values for runs of few cycles). ``index``: the strength
    degradation index delta_s (strain-controlled runs, with ``delta_f``) or the stiffness degradation
    index delta_N (stress-controlled runs: :func:`stress_table`; relative to the first cycle from the
    cycles 1 < N_c < N_U, so N_U >= 3, with the run's own delta_N at N_U as ``delta_f``; module
    docstring).
    """
    from .data import DataError, read_cycles, reference_kind

    if min_cycles < 2:
        raise ValueError("min_cycles must be >= 2 (one cycle before N_U and N_U itself)")
    stress = stress_table(table)
    rows = []
    for rec in table.to_dict("records"):
        row = {k: rec.get(k) for k in ("run_id", "p0_kPa", "strain_amp_pct", "csr", "N_U")}
        row.update(status=None, n_points=0, theta=math.nan, theta_se=math.nan, rmse=math.nan, reference=None,
                   index=STIFFNESS if stress else STRENGTH, delta_f=math.nan if stress else delta_f)
        n_u = rec.get("N_U")
        run_dir = rec.get("run_dir")
        has_dir = isinstance(run_dir, str) and (Path(run_dir) / "run.toml").exists()
        if has_dir and not stress:
            try:
                row["reference"] = reference_kind(run_dir)
            except DataError:
                pass
        if rec.get("status") != "complete":
            row["status"] = str(rec.get("status"))
        elif rec.get("censored"):
            row["status"] = "censored"
        elif not has_dir or not (Path(run_dir) / "cycles.csv").exists():
            row["status"] = "no cycles table"
        else:
            cyc = read_cycles(run_dir)
            cyc = cyc.loc[(cyc["cycle"] >= 1) & (cyc["cycle"] <= n_u)]
            row["n_points"] = int(len(cyc))
            if stress:
                row.update(_fit_stiffness(cyc, int(n_u), min_cycles, bounds))
            elif n_u < min_cycles or len(cyc) < min_cycles:
                row["status"] = "too few cycles"
            else:
                fit = fit_theta(cyc["cycle"].to_numpy(), cyc["delta_s"].to_numpy(), float(n_u),
                                delta_f=delta_f, bounds=bounds)
                row.update(status=fit.status, n_points=fit.n_points, theta=fit.theta,
                           theta_se=fit.theta_se, rmse=fit.rmse)
        rows.append(row)
    return pd.DataFrame(rows, columns=RUN_FIT_COLUMNS)


CONDITION_COLUMNS = ["p0_kPa", "strain_amp_pct", "csr", "runs", "fitted", "censored", "too_few_cycles",
                     "other", "N_U_mean", "theta_mean", "theta_sd", "theta_cov", "theta_mean_se",
                     "theta_se_median", "delta_f_mean"]


def level_of(fits: pd.DataFrame) -> str:
    """The column that names a run's loading level in a :func:`fit_runs` table: "csr" for
    stress-controlled runs, else "strain_amp_pct" (one kind per table: DataError if both)."""
    from .data import DataError

    kinds = set(fits["index"]) if "index" in fits.columns else {STRENGTH}
    if len(kinds) > 1:
        raise DataError(MIXED)
    return "csr" if kinds == {STIFFNESS} else "strain_amp_pct"


def theta_statistics(fits: pd.DataFrame) -> pd.DataFrame:
    """Tables 5–6: per condition (p0_kPa and the loading level: strain_amp_pct, or csr for
    stress-controlled runs), the mean, standard deviation and COV of the fitted theta, with the
    counts of runs fitted, censored, with too few cycles and other (not complete, no cycles table,
    no stiffness loss). ``theta_mean_se`` = sd / sqrt(fitted), the standard error of the mean;
    ``theta_se_median`` the median of the per-run standard errors (fit precision, to set against the
    scatter ``theta_sd`` between runs); ``delta_f_mean`` the mean delta_f of the fitted runs."""
    level = level_of(fits)
    rows = []
    for (p0, lev), g in fits.groupby(["p0_kPa", level], sort=True, dropna=False):
        ok = g["status"].isin(["fitted", "at bound"])
        th = g.loc[ok, "theta"].to_numpy(dtype=float)
        n = int(th.size)
        mean = float(np.mean(th)) if n else math.nan
        sd = float(np.std(th, ddof=1)) if n > 1 else math.nan
        rows.append({
            "p0_kPa": p0, "strain_amp_pct": lev if level == "strain_amp_pct" else math.nan,
            "csr": lev if level == "csr" else math.nan, "runs": int(len(g)), "fitted": n,
            "censored": int((g["status"] == "censored").sum()),
            "too_few_cycles": int((g["status"] == "too few cycles").sum()),
            "other": int((~ok & ~g["status"].isin(["censored", "too few cycles"])).sum()),
            "N_U_mean": float(g.loc[ok, "N_U"].mean()) if n else math.nan,
            "theta_mean": mean, "theta_sd": sd, "theta_cov": sd / mean if n > 1 else math.nan,
            "theta_mean_se": sd / math.sqrt(n) if n > 1 else math.nan,
            "theta_se_median": float(np.nanmedian(g.loc[ok, "theta_se"])) if n and g.loc[ok, "theta_se"].notna().any()
            else math.nan,
            "delta_f_mean": float(g.loc[ok, "delta_f"].mean()) if n and "delta_f" in g.columns else math.nan,
        })
    return pd.DataFrame(rows, columns=CONDITION_COLUMNS)


def delta_f_ending_at(end, theta, n_u):
    """The delta_f of eq. 4 whose law relative to its first cycle, delta(D) / delta(1 / N_U), ends at
    ``end`` at D = 1: delta_f = end (1 - u1) / (1 - end u1), u1 = [1 - (1 - 1/N_U)^theta]^(1/theta)."""
    t = _check_theta(theta)
    u1 = (1.0 - (1.0 - 1.0 / np.asarray(n_u, dtype=float)) ** t) ** (1.0 / t)
    out = end * (1.0 - u1) / (1.0 - end * u1)
    return float(out) if np.ndim(out) == 0 else out


def relative_law(n_c, n_u, theta, delta_f: float = DELTA_F, end: float | None = None):
    """eq. 4 relative to its first cycle at cycles ``n_c``: delta(N_c / N_U) / delta(1 / N_U), with
    ``delta_f``, or with the delta_f that ends it at ``end`` (:func:`delta_f_ending_at`)."""
    df = delta_f if end is None else delta_f_ending_at(end, theta, n_u)
    return delta_s(np.asarray(n_c, dtype=float) / n_u, theta, df) / delta_s(1.0 / n_u, theta, df)


def fit_theta_relative(n_c, ratio, n_u, delta_f: float = DELTA_F, bounds=THETA_BOUNDS,
                       end: float | None = None) -> ThetaFit:
    """theta of a degradation curve measured relative to its own first cycle.

    A laboratory time series gives q_max(N_c) / q_max(1), not delta_s (which is relative to the
    monotonic backbone). The law relative to its first cycle is delta_s(N_c / N_U) / delta_s(1 / N_U);
    it is fitted (bounded least squares, as :func:`fit_theta`) to the points 1 < N_c < N_U, which
    carry the shape: the first is 1 by construction and the last is set by the liquefaction
    criterion (q_max <= delta_f q_max(1)), not by theta. With ``end`` (the curve's own value at
    N_U, e.g. a stress-controlled run's delta_N), delta_f is solved for each theta so that the law
    ends there (:func:`delta_f_ending_at`): both ends pinned, the shape between fitted. Needs
    N_U >= 3.
    """
    from scipy.optimize import least_squares

    nc = np.asarray(n_c, dtype=float)
    y = np.asarray(ratio, dtype=float)
    if nc.shape != y.shape:
        raise ValueError("n_c and ratio must have the same length")
    if not (np.isfinite(n_u) and n_u > 0):
        raise ValueError(f"N_U must be finite and > 0, got {n_u!r}")
    if end is not None and not 0.0 < end < 1.0:
        raise ValueError(f"end must be > 0 and < 1, got {end!r}")
    keep = np.isfinite(nc) & np.isfinite(y) & (nc > 1) & (nc < n_u)
    nc, y = nc[keep], y[keep]
    n = int(nc.size)
    if n == 0:
        return ThetaFit(math.nan, math.nan, n, math.nan, False, status="too few cycles")
    lo, hi = bounds

    def law(theta):
        return relative_law(nc, n_u, theta, delta_f, end)

    grid = np.geomspace(lo, hi, 41)
    sse = [float(np.sum((law(g) - y) ** 2)) for g in grid]
    x0 = float(np.clip(grid[int(np.argmin(sse))], lo * (1 + 1e-9), hi * (1 - 1e-9)))
    res = least_squares(lambda p: law(p[0]) - y, [x0], bounds=([lo], [hi]), method="trf",
                        xtol=1e-12, ftol=1e-12, gtol=1e-12)
    theta = float(res.x[0])
    ssr = float(np.sum(res.fun**2))
    jtj = float(np.sum(res.jac**2))
    dof = n - 1
    se = math.sqrt(ssr / dof / jtj) if dof > 0 and jtj > 0 else math.nan
    at_bound = bool(theta <= lo * (1 + 1e-6) or theta >= hi * (1 - 1e-6))
    return ThetaFit(theta, se, n, math.sqrt(ssr / n), at_bound, status="at bound" if at_bound else "fitted")
