"""The equations of a fatigue model on measurements, and the score test of a candidate term.

An :class:`Equation` is y = X(terms) beta on the measured tests: ln N_U on the model's Wöhler terms
(paper eq. 6), or theta on a constant and the columns of theta effects. :func:`lm_scores` is the
Lagrange-multiplier (score) test of adding candidate directions to such an equation: the building
block of the diagnosis at the regression level (:func:`liqdem.analysis.compare.diagnose`) and at the
DEM level (:func:`liqdem.calibration.diagnose_dem`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from .model import FatigueModel
from .observables import CompareError, with_theta


@dataclass
class Equation:
    """One equation of the fatigue model, on the measurements: y = X(terms) beta."""

    observable: str  # "ln_N_U" or "theta"
    data: pd.DataFrame
    y: np.ndarray
    terms: list[str]  # the model's own terms
    given: np.ndarray  # the model's prediction as it stands (NaN where it has none)

    def design(self, terms, rows=None) -> np.ndarray:
        d = self.data if rows is None else self.data.loc[rows]
        return design_of(self.observable, d, terms)


def design_of(observable: str, data: pd.DataFrame, terms) -> np.ndarray:
    """The design matrix of an equation's terms (ln_N_U: the Wöhler terms; theta: const and the
    columns of theta effects)."""
    if observable == "ln_N_U":
        from .regression import design

        return design(data, terms)
    from ..effects import term_column

    cols = [np.ones(len(data)) if t == "const" else term_column(t, data) for t in terms]
    return np.column_stack(cols)


def equations(model: FatigueModel, meas) -> dict[str, Equation]:
    """The equations the model and the measurements share."""
    tests = with_theta(meas, model.delta_f)
    out = {}
    w = tests.loc[~tests["censored"] & tests["N_U"].notna()].reset_index(drop=True)
    if model.has_wohler and len(w):
        need = model.wohler_columns()
        missing = [c for c in need if c not in w or not np.all(np.isfinite(w[c].to_numpy(float)))]
        if missing:
            raise CompareError(f"the model {model.label} needs {', '.join(missing)}, which the measurements "
                               f"({', '.join(meas.sources)}) do not give for every test")
        out["ln_N_U"] = Equation("ln_N_U", w, np.log(w["N_U"].to_numpy(float)), list(model.terms),
                                 model.predict_ln_n_u(w))
    th = tests.loc[tests["theta"].notna()].reset_index(drop=True)
    if len(th):
        terms = list(model.theta_terms) if model.has_theta else ["const"]
        given = model.predict_theta(th) if model.has_theta else np.full(len(th), np.nan)
        out["theta"] = Equation("theta", th, th["theta"].to_numpy(float), terms, given)
    return out


def ols(y, X):
    """statsmodels OLS of y on X, fitted."""
    import statsmodels.api as sm

    return sm.OLS(y, X).fit()


def rms(r) -> float:
    """Root mean square (NaN for none)."""
    r = np.asarray(r, float)
    return float(np.sqrt(np.mean(r**2))) if r.size else math.nan


def cluster_lm(resid: np.ndarray, Zp: np.ndarray, groups) -> tuple[float, float, int, float]:
    """Cluster-robust score test: ``resid`` the restricted fit's residuals, ``Zp`` the candidate's
    directions with the restricted regressors partialled out, ``groups`` a label per row. The score
    Zp^T e is summed within each group into u_g (one per group, independent under the null, mean
    zero); their mean is tested by Hotelling's T^2 = G u_mean^T S^-1 u_mean (S their covariance
    about the mean, G - 1 degrees of freedom), F = T^2 (G - q) / (q (G - 1)) ~ F(q, G - q): for one
    parameter the one-sample t-test of the u_g, as a handful of clusters needs. Returns (T^2, p, q,
    ln p). (statsmodels' cluster branch of compare_lm_test leaves out a 1/n of its inner matrix,
    so it is not used.)"""
    from scipy.stats import f as f_dist

    Zp = np.asarray(Zp, float).reshape(len(resid), -1)
    q = Zp.shape[1]
    _, codes = np.unique(np.asarray(groups), return_inverse=True)
    G = int(codes.max()) + 1
    u = np.zeros((G, q))
    np.add.at(u, codes, Zp * np.asarray(resid, float)[:, None])
    if G <= q + 1:
        return math.nan, math.nan, q, math.nan
    mean = u.mean(axis=0)
    S = np.atleast_2d(np.cov(u, rowvar=False, ddof=1))
    if not np.all(np.isfinite(S)) or np.linalg.matrix_rank(S) < q:
        return math.nan, math.nan, q, math.nan
    t2 = float(G * mean @ np.linalg.solve(S, mean))
    F = t2 * (G - q) / (q * (G - 1))
    return t2, float(f_dist.sf(F, q, G - q)), q, float(f_dist.logsf(F, q, G - q))


def lm_scores(y: np.ndarray, X: np.ndarray, candidates: dict, groups=None) -> pd.DataFrame:
    """Score (LM) test of each candidate against the residual of y on X.

    The building block of :func:`diagnose`, for any sensitivity directions: ``candidates`` maps a
    name to its directions (a column, or n x q columns for an effect of q parameters): the design
    columns of a regression effect or, at the DEM level, finite-difference sensitivities of the
    observables. Columns of the result: candidate, df, lm, p_value, log_p, explained (R² of the
    auxiliary regression: the share of the restricted fit's residual sum of squares the candidate
    explains), coef and coef_se (lists: the candidate's coefficients in the full fit), testable.
    ``groups`` (a label per row): the score test cluster-robust over them (:func:`cluster_lm`), for
    rows that share an error within a group (the observables of one measured specimen); None: the
    rows' errors independent.
    """
    from scipy.stats import chi2

    restricted = ols(y, X)
    rows = []
    k = X.shape[1]
    for name, Z in candidates.items():
        Z = np.asarray(Z, float).reshape(len(y), -1)
        q = Z.shape[1]
        Xf = np.column_stack([X, Z])
        row = {"candidate": name, "df": q, "lm": math.nan, "p_value": math.nan, "log_p": math.nan,
               "explained": math.nan, "coef": [math.nan] * q, "coef_se": [math.nan] * q, "testable": False}
        # directions spanned by the model's own parameters (a constant pressure against the intercept) cannot
        # be told from a re-adjustment of those: not testable
        Zp = Z - X @ np.linalg.lstsq(X, Z, rcond=None)[0]
        scale = np.maximum(np.linalg.norm(Z - Z.mean(axis=0), axis=0), np.linalg.norm(Z, axis=0))
        tiny = np.linalg.norm(Zp, axis=0) <= 1e-8 * np.maximum(scale, 1e-300)
        if len(y) <= k + q or tiny.any() or np.linalg.matrix_rank(Xf) < k + q:
            rows.append(row)
            continue
        full = ols(y, Xf)
        if groups is None:
            lm, p, df = full.compare_lm_test(restricted)
            log_p = chi2.logsf(lm, df)
        else:
            lm, p, df, log_p = cluster_lm(restricted.resid, Zp, groups)
        row.update(lm=float(lm), p_value=float(p), log_p=float(log_p),
                   explained=float(1.0 - full.ssr / restricted.ssr) if restricted.ssr > 0 else math.nan,
                   coef=[float(v) for v in full.params[k:]], coef_se=[float(v) for v in full.bse[k:]], testable=True)
        rows.append(row)
    return pd.DataFrame(rows, columns=["candidate", "df", "lm", "p_value", "log_p", "explained", "coef", "coef_se",
                                       "testable"])
