"""Compare a fatigue model with measurements, diagnose which effect it lacks, add it and refit.

**compare** (:func:`compare`) extracts the same observables from both sides, test by test:

- ``N_U``: the cycles to liquefaction (error: ln(measured / model), so 0.1 is about 10 %);
- ``wohler_slope``: per pressure, d ln N_U / d ln eps of the measurements and of the model at the
  same tests (OLS over the tests of that pressure; error: the difference);
- ``theta``: the degradation curve's shape, fitted per measured time series
  (:func:`liqdem.analysis.degradation.fit_theta_relative`) against the model's theta (difference);
- ``delta_s``: the degradation curve q_max(N_c) / q_max(1) cycle by cycle (1 < N_c < N_U) against
  the law relative to its first cycle, delta_s(N_c / N_U; theta) / delta_s(1 / N_U; theta), at the
  measured N_U (difference);
- ``q_max_1_kPa``, ``secant_1_MPa`` (ln ratio) and ``asymmetry_1`` = -q_min / q_max of the first
  cycle (difference), where the model is made of DEM runs at the test's condition;
- ``q_backbone_kPa`` point by point, ``q_peak_kPa``, ``E_ini_MPa`` (ln ratio) of a monotonic curve
  against a monotonic run of its direction (an extension curve, its strain falling, against an
  extension run, both in magnitude; a curve against a run of the other direction is not compared).

The error is given overall and by pressure, by amplitude and by condition (bias = mean error,
rms), with a two-line "where it fails" verdict.

**diagnose** (:func:`diagnose`) ranks the candidate effects of the registry (:mod:`liqdem.effects`,
those not already in the model) by how much of the residual each can explain once the model's own
parameters may re-adjust. For an equation y = X beta (ln N_U on the model's Wöhler terms; theta on
a constant), the model is first re-fitted to the measurements (the restricted fit: its residual e is
orthogonal to the columns of X); a candidate with sensitivity direction z (its design column) is
scored by the Lagrange-multiplier (score) test of adding z: LM = n R², R² of the auxiliary
regression of e on [X, z], chi-squared with one degree of freedom under "the effect is absent"
(statsmodels ``OLSResults.compare_lm_test``). R² is the explained fraction: the share of the
residual sum of squares that z, projected off the span of X, accounts for. Candidates are ranked
by LM (equivalently by p-value; each has one degree of freedom); an effect is significant when its
p-value is below alpha / m (Bonferroni over the m testable candidates; alpha = 0.01 by default), so
that with no effect missing the chance of naming one falsely is at most 1 %. A candidate whose
column is missing from the measurements, or constant, or spanned by the model's own terms (the
pressure term in data at one pressure) is listed as not testable, with why.

**adding effects** (:func:`add_effects`): the model's own parameters and the effects' parameters
are fitted to the measurements (OLS), step by step, and each step reports the rms error and
AIC/BIC (statsmodels; the change from the step before). An effect pays for itself when it lowers
BIC (the criterion that decides; AIC is shown too): a genuine effect lowers the error and BIC, a
spurious one barely lowers the error and raises BIC by about ln(n) - LM.

The observables and what the measurements give of them are in :mod:`liqdem.analysis.observables`,
the equations and the score test in :mod:`liqdem.analysis.equations`; their public names are
importable from here too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from .equations import Equation, equations, lm_scores, ols, rms
from .model import FatigueModel, ModelError
from .observables import (
    CONDITIONS,
    OBSERVABLES,
    CompareError,
    backbone_figures,
    is_extension,
    measured_theta,
    with_theta,
)

ALPHA = 0.01
COND_TEXT = {"p0_kPa": "p0", "strain_amp_pct": "eps", "e0": "e0", "D80_mm": "D80", "CC_pct": "CC", "Cu": "Cu"}
COND_UNIT = {"p0_kPa": " kPa", "strain_amp_pct": " %", "e0": "", "D80_mm": " mm", "CC_pct": " %", "Cu": ""}
EQUATION_OBS = {"ln_N_U": "N_U", "theta": "theta"}

__all__ = [
    "ALPHA", "CONDITIONS", "OBSERVABLES", "STEP_COLUMNS", "CompareError", "CompareReport", "DiagnoseReport",
    "Equation", "RefitReport", "add_effects", "breakdown", "compare", "diagnose", "equations", "explain",
    "lm_scores", "measured_theta", "verdict",
]


# --- compare ---------------------------------------------------------------------------------------

@dataclass
class CompareReport:
    model: FatigueModel
    measurements: object
    residuals: pd.DataFrame  # one row per test and observable
    curves: pd.DataFrame  # one row per cycle (delta_s) or backbone point
    slopes: pd.DataFrame  # Wöhler slope per pressure
    summary: pd.DataFrame  # the breakdown
    verdict: list[str]
    not_compared: list[str] = field(default_factory=list)
    figures: list = field(default_factory=list)


def _cond_cols(t: pd.DataFrame) -> dict:
    return {c: t[c].to_numpy(float) if c in t else np.full(len(t), np.nan) for c in CONDITIONS}


def _rows(obs: str, t: pd.DataFrame, measured, model) -> pd.DataFrame:
    measured = np.asarray(measured, float)
    model = np.asarray(model, float)
    kind = OBSERVABLES[obs][1]
    with np.errstate(divide="ignore", invalid="ignore"):
        err = np.log(measured / model) if kind == "ln ratio" else measured - model
    out = pd.DataFrame({"test_id": t["test_id"].to_numpy(), "observable": obs, "measured": measured, "model": model,
                        "error": err, **_cond_cols(t), "N_U_measured": t["N_U"].to_numpy(float)
                        if "N_U" in t else np.nan})
    return out.loc[np.isfinite(out["error"])]


def _slopes(model: FatigueModel, w: pd.DataFrame, pred_ln: np.ndarray) -> pd.DataFrame:
    import statsmodels.api as sm

    rows = []
    for p0 in sorted(w["p0_kPa"].unique()):
        sel = np.isclose(w["p0_kPa"].to_numpy(float), p0) & np.isfinite(pred_ln)
        le = np.log(w["strain_amp_pct"].to_numpy(float)[sel])
        if len(np.unique(np.round(le, 9))) < 2:
            continue
        X = sm.add_constant(le)
        meas = sm.OLS(np.log(w["N_U"].to_numpy(float)[sel]), X).fit()
        mod = sm.OLS(pred_ln[sel], X).fit()
        rows.append({"p0_kPa": float(p0), "n": int(sel.sum()), "measured": float(meas.params[1]),
                     "measured_se": float(meas.bse[1]) if sel.sum() > 2 else math.nan,
                     "model": float(mod.params[1])})
    return pd.DataFrame(rows, columns=["p0_kPa", "n", "measured", "measured_se", "model"])


def compare(model: FatigueModel, meas, figures=None) -> CompareReport:
    """The model against the measurements, observable by observable (see the module text)."""
    from .degradation import delta_s

    tests = with_theta(meas, model.delta_f)
    res, curves, not_compared = [], [], []
    w = tests.loc[~tests["censored"] & tests["N_U"].notna()].reset_index(drop=True)
    missing = [c for c in model.wohler_columns() if c not in w or not np.all(np.isfinite(w[c].to_numpy(float)))]
    if model.has_wohler and missing and len(w):
        raise CompareError(f"the model {model.label} needs {', '.join(missing)}, which the measurements "
                           f"({', '.join(meas.sources)}) do not give for every test")
    slopes = pd.DataFrame(columns=["p0_kPa", "n", "measured", "measured_se", "model"])
    if len(w):
        pred = model.predict_ln_n_u(w)
        ok = np.isfinite(pred)  # one set of tests for every N_U statistic (errors, slopes)
        if ok.any():
            wk, pk = w.loc[ok].reset_index(drop=True), pred[ok]
            res.append(_rows("N_U", wk, wk["N_U"], np.exp(pk)))
            slopes = _slopes(model, wk, pk)
            if not ok.all():
                not_compared.append(f"N_U: {len(w) - int(ok.sum())} tests at conditions the model "
                                    f"({model.label}) has no runs at")
        else:
            not_compared.append(f"N_U: the model ({model.label}) has no N_U at the measured conditions")
    curved = tests.loc[tests["test_id"].isin(list(meas.cycles))]
    if len(curved):
        th_model = model.predict_theta(curved)
        if np.isfinite(th_model).any():
            res.append(_rows("theta", curved, curved["theta"], th_model))
            for (tid, n_u), thm in zip(zip(curved["test_id"], curved["N_U"], strict=True), th_model, strict=True):
                if not (np.isfinite(thm) and np.isfinite(n_u) and n_u >= 2):
                    continue
                cyc = meas.cycles[tid]
                cyc = cyc.loc[(cyc["cycle"] > 1) & (cyc["cycle"] < n_u)]  # cycle 1 is 1 on both sides
                if cyc.empty:
                    continue
                D = cyc["cycle"].to_numpy(float) / n_u
                law = delta_s(D, thm, model.delta_f) / delta_s(1.0 / n_u, thm, model.delta_f)
                t = curved.loc[curved["test_id"] == tid].iloc[[0] * len(cyc)]
                r = _rows("delta_s", t, cyc["q_max_ratio"], law)
                r.insert(1, "x", cyc["cycle"].to_numpy(float)[: len(r)])
                curves.append(r)
        else:
            not_compared.append("theta and the degradation curves: the model has no theta")
        if model.conditions is not None:
            for obs in ("q_max_1_kPa", "asymmetry_1", "secant_1_MPa"):
                mod = [model.match(p, e) for p, e in zip(curved["p0_kPa"], curved["strain_amp_pct"], strict=True)]
                vals = np.array([np.nan if m is None else float(m.get(obs, np.nan)) for m in mod])
                if np.isfinite(vals).any():
                    res.append(_rows(obs, curved, curved[obs], vals))
        else:
            not_compared.append("q_max, loop asymmetry, secant stiffness: not in a regression model "
                                "(compare with a campaign folder or a run)")
    if meas.backbones:
        if model.backbone is None:
            not_compared.append("monotonic curves: the model has no backbone (compare with a monotonic run)")
        else:
            for tid, bb in meas.backbones.items():
                p0 = (float(bb["p0_kPa"].iloc[0]) if "p0_kPa" in bb else
                      float(bb["p_kPa"].iloc[0]) if "p_kPa" in bb else np.nan)
                e0 = float(bb["e0"].iloc[0]) if "e0" in bb else None
                ext = _falls(bb)
                mb, why = model.backbone_for(p0 if np.isfinite(p0) else None, e0, extension=ext)
                if mb is None:
                    not_compared.append(f"monotonic curve {tid}: {why}")
                    continue
                model_ext = _falls(mb)
                if ext != model_ext:
                    way = {True: "an extension", False: "a compression"}
                    not_compared.append(f"monotonic curve {tid}: {way[ext]}, the model's backbone is {way[model_ext]}")
                    continue
                if ext:  # an extension against an extension: both in magnitude (|eps_zz|, |q|)
                    bb, mb = _flipped(bb), _flipped(mb)
                mfig = backbone_figures(mb)
                # grouped by the nominal pressure (two significant digits: 99.92 and 100.02 kPa are 100)
                t = pd.DataFrame([{"test_id": tid, "N_U": np.nan,
                                   "p0_kPa": float(f"{p0:.2g}") if np.isfinite(p0) else np.nan}])
                fig = backbone_figures(bb)
                for obs in ("q_peak_kPa", "E_ini_MPa"):
                    res.append(_rows(obs, t, [fig[obs]], [mfig[obs]]))
                e = bb["eps_zz_pct"].to_numpy(float)
                inside = (e > 0.02 * e.max()) & (e <= mb["eps_zz_pct"].max()) & (e >= mb["eps_zz_pct"].min())
                qm = np.interp(e[inside], mb["eps_zz_pct"], mb["q_kPa"])
                tt = t.iloc[[0] * int(inside.sum())]
                r = _rows("q_backbone_kPa", tt, bb["q_kPa"].to_numpy(float)[inside], qm)
                r.insert(1, "x", e[inside][: len(r)])
                curves.append(r)
    residuals = pd.concat(res, ignore_index=True) if res else pd.DataFrame(columns=["test_id", "observable", "error"])
    curves_t = pd.concat(curves, ignore_index=True) if curves else pd.DataFrame(columns=["test_id", "observable",
                                                                                         "error"])
    if residuals.empty and curves_t.empty:
        raise CompareError(f"nothing to compare: the model ({model.label}) and the measurements "
                           f"({', '.join(meas.sources)}) share no observable; " + "; ".join(not_compared))
    summary = breakdown(residuals, curves_t, slopes)
    rep = CompareReport(model, meas, residuals, curves_t, slopes, summary, [], not_compared)
    rep.verdict = verdict(rep)
    if figures is not None:
        from .plots import compare_figures

        rep.figures = compare_figures(rep, figures)
    return rep


def _falls(curve: pd.DataFrame) -> bool:
    """Whether a monotonic curve is an extension: its axial strain falls (compression positive)."""
    return is_extension(curve["eps_zz_pct"])


def _flipped(curve: pd.DataFrame) -> pd.DataFrame:
    """An extension curve in magnitude: eps_zz_pct and q_kPa of the other sign."""
    out = curve.copy()
    out[["eps_zz_pct", "q_kPa"]] = -out[["eps_zz_pct", "q_kPa"]]
    return out


def _stats(obs: str, g: pd.DataFrame) -> dict:
    e = g["error"].to_numpy(float)
    kind = OBSERVABLES[obs][1]
    if kind == "ln ratio":
        meas, mod = float(np.exp(np.mean(np.log(g["measured"])))), float(np.exp(np.mean(np.log(g["model"]))))
    else:
        meas, mod = float(np.mean(g["measured"])), float(np.mean(g["model"]))
    return {"n": int(len(e)), "measured": meas, "model": mod, "bias": float(np.mean(e)),
            "rms": float(np.sqrt(np.mean(e**2))), "error": kind}


def breakdown(residuals: pd.DataFrame, curves: pd.DataFrame, slopes: pd.DataFrame) -> pd.DataFrame:
    """The error of each observable overall, by pressure, by amplitude and by condition."""
    rows = []
    both = pd.concat([residuals, curves], ignore_index=True)
    for obs in OBSERVABLES:
        if obs == "wohler_slope":
            for r in slopes.itertuples():
                d = r.measured - r.model
                rows.append({"observable": obs, "group": f"p0 = {r.p0_kPa:g} kPa", "p0_kPa": r.p0_kPa,
                             "strain_amp_pct": np.nan, "n": r.n, "measured": r.measured, "model": r.model,
                             "bias": d, "rms": abs(d), "error": "difference"})
            continue
        g = both.loc[both["observable"] == obs]
        if g.empty:
            continue
        rows.append({"observable": obs, "group": "all", "p0_kPa": np.nan, "strain_amp_pct": np.nan, **_stats(obs, g)})
        if g["p0_kPa"].notna().all() and g["p0_kPa"].nunique() > 1:
            for p0, gp in g.groupby("p0_kPa"):
                rows.append({"observable": obs, "group": f"p0 = {p0:g} kPa", "p0_kPa": p0, "strain_amp_pct": np.nan,
                             **_stats(obs, gp)})
        if g["strain_amp_pct"].notna().all() and g["strain_amp_pct"].nunique() > 1:
            for eps, ge in g.groupby("strain_amp_pct"):
                rows.append({"observable": obs, "group": f"eps = {eps:g} %", "p0_kPa": np.nan, "strain_amp_pct": eps,
                             **_stats(obs, ge)})
        if g["p0_kPa"].notna().all() and g["strain_amp_pct"].notna().all():
            conds = g.groupby(["p0_kPa", "strain_amp_pct"])
            if conds.ngroups > 1:
                for (p0, eps), gc in conds:
                    rows.append({"observable": obs, "group": f"{p0:g} kPa, {eps:g} %", "p0_kPa": p0,
                                 "strain_amp_pct": eps, **_stats(obs, gc)})
    cols = ["observable", "group", "p0_kPa", "strain_amp_pct", "n", "measured", "model", "bias", "rms", "error"]
    return pd.DataFrame(rows, columns=cols)


def _trend(g: pd.DataFrame):
    """The condition variable the error follows most closely: (name, r, p) or None."""
    from scipy.stats import pearsonr

    best = None
    for c in CONDITIONS:
        v = g[c].to_numpy(float)
        if not np.all(np.isfinite(v)) or np.ptp(v) <= 0 or len(v) < 3:
            continue
        x = np.log(v) if c in ("p0_kPa", "strain_amp_pct") else v
        e = g["error"].to_numpy(float)
        if np.ptp(e) <= 0:
            continue
        r, p = pearsonr(x, e)
        if best is None or abs(r) > abs(best[1]):
            best = (c, float(r), float(p))
    return best


def _worst_group(g: pd.DataFrame) -> str | None:
    """The pressure (else amplitude, else condition) whose errors are significantly larger than the
    others' (F-test of the mean squares about zero, p < 0.05), described; None if none is."""
    from scipy.stats import f as f_dist

    if len(g) < 4:
        return None
    for keys, text in ((["p0_kPa"], "p0 = {0:g} kPa"), (["strain_amp_pct"], "eps = {0:g} %"),
                       (["p0_kPa", "strain_amp_pct"], "{0:g} kPa, {1:g} %")):
        if not g[keys].notna().all().all():
            continue
        groups = list(g.groupby(keys))
        if len(groups) < 2 or len(groups) == len(g):
            continue
        ms = [(float(np.mean(x["error"] ** 2)), k, len(x), x) for k, x in groups]
        m_w, k_w, n_w, x_w = max(ms, key=lambda t: t[0])
        rest = g.drop(index=x_w.index)
        m_r = float(np.mean(rest["error"] ** 2))
        if m_r <= 0 or f_dist.sf(m_w / m_r, n_w, len(rest)) >= 0.05:
            continue
        k_w = k_w if isinstance(k_w, tuple) else (k_w,)
        return (text.format(*k_w) + f" (rms {np.sqrt(m_w):.2f}, bias {x_w['error'].mean():+.2f}; "
                f"{np.sqrt(m_r):.2f} elsewhere)")
    return None


def _factor(rms: float) -> str:
    return f"a factor {math.exp(rms):.2f}"


def verdict(rep: CompareReport) -> list[str]:
    """Two lines: where the model fails, and the overall error."""
    s = rep.summary
    overall = s.loc[s["group"] == "all"]
    if overall.empty and s.empty:
        return ["where it fails: nothing to compare", ""]
    scale = []
    for r in overall.itertuples():
        rel = r.rms if r.error == "ln ratio" else r.rms / max(abs(r.measured), 1e-12)
        scale.append((rel, r.observable))
    worst_obs = max(scale)[1] if scale else "wohler_slope"
    words = OBSERVABLES[worst_obs][0]
    part1 = f"where it fails: {words}"
    obs_rows = rep.residuals.loc[rep.residuals["observable"] == worst_obs]
    if obs_rows.empty:
        obs_rows = rep.curves.loc[rep.curves["observable"] == worst_obs]
    worst_group = _worst_group(obs_rows)
    if worst_group is not None:
        part1 += f" at {worst_group}"
    tr = _trend(obs_rows) if len(obs_rows) >= 3 else None
    if tr is not None and tr[2] < 0.01:
        c = COND_TEXT[tr[0]]
        c = f"ln {c}" if tr[0] in ("p0_kPa", "strain_amp_pct") else c
        part1 += f"; its error {'grows' if tr[1] > 0 else 'falls'} with {c} (r = {tr[1]:+.2f})"
    sl = rep.slopes
    if worst_obs == "N_U" and len(sl):
        d = (sl["measured"] - sl["model"]).abs()
        k = int(np.argmax(d.to_numpy()))
        r = sl.iloc[k]
        se = r["measured_se"]
        if d.iloc[k] > max(0.15, 3 * se if np.isfinite(se) else 0.0):
            part1 += (f"; the model's Wöhler slope d ln N_U/d ln eps is {r['model']:.2f} where the measurements at "
                      f"{r['p0_kPa']:g} kPa give {r['measured']:.2f}" + (f" ± {se:.2f}" if np.isfinite(se) else ""))
    bits = []
    for r in overall.itertuples():
        if r.observable == "N_U":
            bits.append(f"N_U off by {_factor(r.rms)} (rms of ln N_U {r.rms:.2f}, bias {r.bias:+.2f}) over {r.n} "
                        f"test{'s' if r.n != 1 else ''}")
        else:
            unit = " (ln ratio)" if r.error == "ln ratio" else ""
            bits.append(f"{r.observable} rms {r.rms:.3g}{unit}, bias {r.bias:+.3g} (n = {r.n})")
    sig = rep.model.sigma
    tail = f"; the model's own scatter of ln N_U is {sig:.2f}" if sig is not None and np.isfinite(sig) else ""
    worst = overall.loc[overall["observable"] == worst_obs]
    if worst_obs == "N_U" and sig is not None and np.isfinite(sig) and len(worst) and \
            float(worst["rms"].iloc[0]) <= 1.5 * sig and "slope" not in part1:
        part1 = part1.replace("where it fails: ", "no clear failure: the largest error is in ", 1) + \
            f"; the rms of ln N_U is within 1.5 x the model's own scatter ({sig:.2f})"
    return [part1 + ".", "overall: " + "; ".join(bits) + tail + "."]


@dataclass
class DiagnoseReport:
    model: FatigueModel
    table: pd.DataFrame  # one row per candidate, ranked
    baseline: pd.DataFrame  # per equation: n, rms as given, rms re-adjusted, own parameters
    alpha: float
    threshold: float  # alpha / m
    m: int
    explanation: list[str]


def _own_params(model: FatigueModel, eq: Equation) -> str:
    from .regression import LETTERS

    if eq.observable == "ln_N_U":
        return ", ".join(LETTERS.get(t, t) for t in eq.terms)
    return ", ".join("theta0" if t == "const" else "k" for t in eq.terms)


def _fitted_text(names, coef, se) -> str:
    return ", ".join(f"{n} = {c:.3g} ± {s:.2g}" for n, c, s in zip(names, coef, se, strict=True))


def diagnose(model: FatigueModel, meas, alpha: float = ALPHA) -> DiagnoseReport:
    """Rank the candidate effects by the score test (see the module text)."""
    from .. import effects as fx

    if not 0 < alpha < 1:
        raise CompareError(f"--alpha {alpha:g}: allowed > 0 and < 1")
    if not model.has_wohler and not model.has_theta:
        raise ModelError(f"MODEL {model.source}: a {model.kind} has no fitted law to re-adjust; diagnose takes a "
                         f"fitted regression (export-params file, builtin:table7) or a campaign folder")
    eqs = equations(model, meas)
    if not eqs:
        raise CompareError(f"the measurements ({', '.join(meas.sources)}) give neither N_U nor a degradation curve "
                           f"the model ({model.label}) can be diagnosed on")
    base_rows, rows = [], []
    for obs, eq in eqs.items():
        X = eq.design(eq.terms)
        given = eq.given[np.isfinite(eq.given)]
        row = {"observable": obs, "n": len(eq.y), "own": _own_params(model, eq),
               "rms_given": rms((eq.y - eq.given)[np.isfinite(eq.given)]) if given.size else math.nan,
               "rms_readjusted": math.nan, "sigma": math.nan}
        if len(eq.y) > X.shape[1] and np.linalg.matrix_rank(X) == X.shape[1]:
            base = ols(eq.y, X)
            row.update(rms_readjusted=rms(base.resid), sigma=float(np.sqrt(base.scale)))
        base_rows.append(row)
    for eff in fx.at_level("regression"):
        terms = model.missing_terms(eff)
        if not terms:
            continue  # in the model already
        names = [eff.param_of(t).name for t in terms]
        row = {"effect": eff.name, "observable": eff.observable, "params": ", ".join(names), "df": len(terms), "n": 0,
               "lm": math.nan, "p_value": math.nan, "explained": math.nan, "sign": "", "fitted": "",
               "testable": False, "significant": False, "why": "", "coef": None, "log_p": math.nan}
        eq = eqs.get(eff.observable)
        if eq is None:
            row["why"] = ("no N_U in the measurements" if eff.observable == "ln_N_U" else
                          "no degradation curves (cyclic time series) in the measurements")
            rows.append(row)
            continue
        missing = [c for c in eff.needs if c not in eq.data or not np.isfinite(eq.data[c].to_numpy(float)).any()]
        if missing:
            row["why"] = f"the measurements have no {', '.join(missing)}"
            rows.append(row)
            continue
        ok = np.all(np.isfinite(eq.data[list(eff.needs)].to_numpy(float)), axis=1)
        X = eq.design(eq.terms, ok)
        row["n"] = int(ok.sum())
        if ok.sum() <= X.shape[1] + len(terms) or np.linalg.matrix_rank(X) < X.shape[1]:
            row["why"] = (f"too few tests ({int(ok.sum())}) for the model's {X.shape[1]} parameters and "
                          f"{len(terms)} more")
            rows.append(row)
            continue
        sc = lm_scores(eq.y[ok], X, {eff.name: eff.columns_of(eq.data.loc[ok], terms)}).iloc[0]
        if not sc["testable"]:
            const = [c for c in eff.needs if np.ptp(eq.data.loc[ok, c].to_numpy(float)) == 0]
            row["why"] = (f"{', '.join(const)} {'is' if len(const) == 1 else 'are'} the same in every test"
                          if const else f"{', '.join(eff.needs)} do not vary apart from the model's own terms")
            row["why"] += ": the effect cannot be told from a re-adjustment of the model's own parameters"
            rows.append(row)
            continue
        signs = ["+" if c > 0 else "-" for c in sc["coef"]]
        row.update(lm=sc["lm"], p_value=sc["p_value"], log_p=sc["log_p"], explained=sc["explained"],
                   coef=sc["coef"], testable=True, fitted=_fitted_text(names, sc["coef"], sc["coef_se"]),
                   sign=signs[0] if len(signs) == 1 else ", ".join(f"{n} {g}" for n, g in zip(names, signs,
                                                                                              strict=True)))
        if ok.sum() < len(ok):
            row["why"] = f"on the {int(ok.sum())} of {len(ok)} tests that give {', '.join(eff.needs)}"
        rows.append(row)
    table = pd.DataFrame(rows)
    m = int(table["testable"].sum()) if len(table) else 0
    threshold = alpha / m if m else alpha
    if len(table):
        table["significant"] = table["testable"] & (table["p_value"] < threshold)
        key = np.where(table["testable"], table["log_p"].fillna(0.0), np.inf)
        order = np.lexsort((-table["lm"].fillna(0.0).to_numpy(), key))
        table = table.iloc[order].reset_index(drop=True)
        table.insert(0, "rank", [i + 1 if t else None for i, t in enumerate(table["testable"])])
    rep = DiagnoseReport(model, table, pd.DataFrame(base_rows), alpha, threshold, m, [])
    rep.explanation = explain(rep)
    return rep


def explain(rep: DiagnoseReport) -> list[str]:
    """Plain-language lines: the baseline, and the first candidate (or that nothing is missing)."""
    from .. import effects as fx

    out = []
    for b in rep.baseline.itertuples():
        words = "ln N_U" if b.observable == "ln_N_U" else "theta"
        if np.isfinite(b.rms_given):
            out.append(f"{words}: rms error {b.rms_given:.3g} as the model stands, {b.rms_readjusted:.3g} once its own "
                       f"parameters ({b.own}) re-adjust to these {b.n} tests.")
        else:
            out.append(f"{words}: rms {b.rms_readjusted:.3g} about the model re-fitted ({b.own}) to these {b.n} tests.")
    t = rep.table
    testable = t.loc[t["testable"]] if len(t) else t
    level = (f"at the {rep.alpha:g} level with a Bonferroni correction over {rep.m} testable candidate"
             f"{'s' if rep.m != 1 else ''} (p < {rep.threshold:.2g})")
    if testable.empty:
        out.append("No candidate effect can be tested on these measurements: " +
                   "; ".join(f"{r.effect}: {r.why}" for r in t.itertuples()) + ".")
        return out
    first = testable.iloc[0]
    eff = fx.get(first["effect"])
    if not first["significant"]:
        out.append(f"Nothing significant is missing {level}: the strongest candidate, {first['effect']}, explains "
                   f"{100 * first['explained']:.1f} % of the residual with p = {first['p_value']:.2g} "
                   f"({first['fitted']}).")
        return out
    direction = eff.rises if first["coef"][0] > 0 else eff.falls
    eq_words = "ln N_U" if eff.observable == "ln_N_U" else "theta"
    out.append(f"Missing: {eff.name} (p = {first['p_value']:.2g}, significant {level}). {eff.explain} "
               f"Here {direction}: {first['fitted']} in {eff.enters}; it explains {100 * first['explained']:.0f} % of "
               f"the residual of {eq_words} left after the model's own parameters re-adjust. Physics: {eff.physics}")
    sig = testable.iloc[1:].loc[testable.iloc[1:]["significant"]]
    if len(sig):
        out.append("Also significant (they may stand in for the first: add it and diagnose again): "
                   + ", ".join(f"{r.effect} (p = {r.p_value:.2g})" for r in sig.itertuples()) + ".")
    return out


# --- adding effects -------------------------------------------------------------------------------

@dataclass
class RefitReport:
    model: FatigueModel  # the model with the effects, fitted
    steps: pd.DataFrame
    coefficients: pd.DataFrame


STEP_COLUMNS = ["observable", "step", "params", "n", "rms", "sigma", "AIC", "BIC", "dAIC", "dBIC", "added", "p_value",
                "verdict"]


def add_effects(model: FatigueModel, meas, effects) -> RefitReport:
    """Fit the model's own parameters, then each effect in turn, to the measurements (see the module
    text). ``effects``: names. Each step's row: rms (sqrt(SSR/n)), sigma (sqrt(SSR/(n - k))), AIC,
    BIC and their change from the step before, the added parameters with standard errors, the p-value
    of the added parameters (F-test) and whether BIC falls."""
    from .. import effects as fx
    from .regression import LETTERS

    effs = [fx.get(n, "--with") for n in effects]
    if not effs:
        raise CompareError("--with: name at least one effect")
    for e in effs:
        if e.level != "regression":
            raise CompareError(f"--with {e.name}: a {e.level}-level effect; refits here are of the fatigue model "
                               f"(regression level)")
        if not model.missing_terms(e):
            raise CompareError(f"--with {e.name}: the model ({model.label}) has it already")
    if len({e.name for e in effs}) < len(effs):
        raise CompareError("--with: an effect is named twice")
    eqs = equations(model, meas)
    steps, coefs = [], []
    refit = model
    for obs in ("ln_N_U", "theta"):
        mine = [e for e in effs if e.observable == obs]
        if not mine:
            continue
        eq = eqs.get(obs)
        if eq is None:
            raise CompareError(f"--with {mine[0].name}: the measurements ({', '.join(meas.sources)}) give no "
                               f"{'N_U' if obs == 'ln_N_U' else 'degradation curves (cyclic time series)'}")
        need = sorted({c for e in mine for c in e.needs})
        missing = [c for c in need if c not in eq.data or not np.isfinite(eq.data[c].to_numpy(float)).any()]
        if missing:
            raise CompareError(f"--with {', '.join(e.name for e in mine)}: the measurements have no "
                               f"{', '.join(missing)}")
        ok = np.all(np.isfinite(eq.data[need].to_numpy(float)), axis=1)
        y = eq.y[ok]
        n = len(y)
        given = eq.given[ok]

        def letter(t, obs=obs):
            if obs == "ln_N_U":
                return LETTERS.get(t, t)
            return "theta0" if t == "const" else fx.by_term(t).param_of(t).name

        blank = dict.fromkeys(STEP_COLUMNS, math.nan) | {"added": "", "verdict": "", "observable": obs, "n": n}
        if np.isfinite(given).all():
            steps.append(blank | {"step": "model as given", "params": "", "rms": rms(y - given)})
        terms = list(eq.terms)
        prev = None
        for add in [None, *mine]:
            new = [] if add is None else [t for t in model.missing_terms(add) if t not in terms]
            terms = [*[t for t in terms if t != "const"], *new, *(["const"] if "const" in terms else [])]
            X = eq.design(terms, ok)
            if n <= X.shape[1] or np.linalg.matrix_rank(X) < X.shape[1]:
                what = f"--with {add.name}: {', '.join(add.needs)}" if add else \
                    f"the model's own terms ({', '.join(terms)})"
                raise CompareError(f"{what} cannot be fitted to these {n} tests (too few, or a column that does not "
                                   f"vary apart from the others)")
            res = ols(y, X)
            row = blank | {"step": "re-adjusted" if add is None else f"+ {add.name}",
                           "params": ", ".join(letter(t) for t in terms), "rms": rms(res.resid),
                           "sigma": float(np.sqrt(res.scale)), "AIC": float(res.aic), "BIC": float(res.bic)}
            if add is not None:
                j = [terms.index(t) for t in new]
                f_p = float(res.compare_f_test(prev)[1])
                row.update(dAIC=float(res.aic - prev.aic), dBIC=float(res.bic - prev.bic), p_value=f_p,
                           added=_fitted_text([letter(t) for t in new], res.params[j], res.bse[j]),
                           verdict="pays for itself (BIC falls)" if res.bic < prev.bic
                           else "does not pay for itself (BIC rises)")
            steps.append(row)
            prev = res
        for t, v, s_ in zip(terms, prev.params, prev.bse, strict=True):
            coefs.append({"observable": obs, "term": t, "param": letter(t), "value": float(v), "se": float(s_)})
        fitted = dict(zip(terms, map(float, prev.params), strict=True))
        if obs == "ln_N_U":
            refit = refit.with_fit(terms, fitted, dict(zip(terms, map(float, prev.bse), strict=True)),
                                   float(np.sqrt(prev.scale)))
        else:
            refit = refit.with_fit(None, None, theta_terms=terms, theta_coef=fitted)
    refit.label = f"{model.label} + {' + '.join(e.name for e in effs)} (re-fitted)"
    refit.kind = "regression"
    return RefitReport(refit, pd.DataFrame(steps, columns=STEP_COLUMNS), pd.DataFrame(coefs))
