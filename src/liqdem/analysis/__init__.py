"""Analyses of cyclic runs and campaigns (paper, section 4): the degradation law and theta, the
Wöhler regressions, and parameters for macro models.

The functions here are what ``liqdem fit-theta``, ``liqdem regress`` and ``liqdem export-params``
call; each takes a campaign folder, a cyclic run directory or a summary CSV
(:func:`liqdem.analysis.data.load_campaign`). Figures are written only when ``figures`` names a
folder. No numba here: these import numpy, scipy, pandas, statsmodels and (for figures) matplotlib.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from .data import (
    DataError,
    decided,
    load_campaign,
    read_cycles,
    strain_controlled,
    stress_controlled,
    summarize_run,
)
from .degradation import (
    DELTA_F,
    ThetaFit,
    cycles_to,
    damage_at,
    delta_s,
    fit_runs,
    fit_theta,
    miner_history,
    miner_sum,
    theta_statistics,
)

__all__ = [
    "DELTA_F",
    "DataError",
    "RegressionReport",
    "ThetaFit",
    "ThetaReport",
    "cycles_to",
    "damage_at",
    "delta_s",
    "export_params",
    "fit_runs",
    "fit_theta",
    "fit_theta_campaign",
    "load_campaign",
    "miner_history",
    "miner_sum",
    "read_cycles",
    "regress_campaign",
    "regress_with_effects",
    "summarize_run",
    "theta_statistics",
]


@dataclass
class ThetaReport:
    table: pd.DataFrame  # the campaign's summary table
    runs: pd.DataFrame  # theta per run (every run, with its status)
    conditions: pd.DataFrame  # Tables 5-6
    figures: list[Path] = field(default_factory=list)


@dataclass
class RegressionReport:
    table: pd.DataFrame
    fits: list  # WohlerFit
    coefficients: pd.DataFrame  # Table 7 with standard errors and information criteria
    counts: dict  # runs liquefied / censored / not complete
    censored: str
    figures: list[Path] = field(default_factory=list)


def fit_theta_campaign(path, delta_f: float = DELTA_F, min_cycles: int = 2,
                       figures: str | Path | None = None) -> ThetaReport:
    """theta per run and per condition of a campaign (Tables 5–6), with Figs. 7–8 if ``figures``.

    Strain-controlled triaxial runs are fitted on their strength degradation index delta_s (eq. 4 with
    ``delta_f``), a campaign of stress-controlled runs (CSR levels, triaxial or simple shear) on their
    stiffness degradation index delta_N = E_sec,N / E_sec,1 relative to its first cycle, ending at
    each run's own delta_N at N_U (:mod:`liqdem.analysis.degradation`); one folder holds one kind."""
    table = load_campaign(path, loading="any")
    if (decided(table)["control"] == "stress").any():
        stress_controlled(table, path, "theta statistics group by one loading level: a folder of "
                                       "stress-controlled runs (CSR levels) or of strain-controlled triaxial runs")
    else:
        strain_controlled(table, path)
    runs = fit_runs(table, delta_f=delta_f, min_cycles=min_cycles)
    report = ThetaReport(table, runs, theta_statistics(runs))
    if figures is not None and runs["status"].isin(["fitted", "at bound"]).any():
        from .plots import degradation_figures

        report.figures = degradation_figures(table, runs, figures, delta_f=delta_f)
    return report


def regress_campaign(path, models=None, censored: str = "exclude",
                     figures: str | Path | None = None) -> RegressionReport:
    """The Wöhler regressions of Table 7 (see :mod:`liqdem.analysis.regression`), in ln eps for
    strain-controlled runs and in ln CSR for a campaign of CSR levels, with the eps–N_U (or CSR–N) and
    predicted–observed figures if ``figures``."""
    from . import regression as reg

    table = load_campaign(path, loading="any")
    try:
        models = reg.models_for(table, models)
    except reg.RegressionError as exc:
        raise DataError(f"{path}: {exc}") from None
    if reg.level_column(reg.model_terms(models[0])) == "strain_amp_pct":
        strain_controlled(table, path)
    fits = reg.regress(table, models=models, censored=censored)
    report = RegressionReport(table, fits, reg.coefficient_table(fits), reg.counts(table), censored)
    if figures is not None:
        from .data import paper_nu_statistics
        from .plots import predicted_observed_figure, wohler_figure

        paper = paper_nu_statistics() if reg.level_column(fits[0].terms) == "strain_amp_pct" else None
        report.figures = wohler_figure(table, fits, figures, measurements=paper)
        report.figures += predicted_observed_figure(reg.predicted_observed(table, fits), figures)
    return report


def regress_with_effects(path, effects, models=None, censored: str = "exclude", delta_f: float = DELTA_F,
                         min_cycles: int = 2) -> pd.DataFrame:
    """``liqdem regress --with``: each Wöhler fit of :func:`regress_campaign` re-fitted with the effects of
    the registry (:mod:`liqdem.effects`) added in turn, and for an effect on theta (theta-n) the runs'
    fitted theta regressed on it per pressure and pooled. One row per fit and step: n, rms (of ln N_U
    over the liquefied runs, or of theta), AIC, BIC, their change from the step before, the added
    parameters with standard errors, the p-value of the step (F-test; likelihood ratio for Tobit) and
    whether BIC falls (the effect pays for itself)."""
    import math

    import numpy as np

    from .. import effects as fx
    from . import regression as reg

    effs = [fx.get(e, "--with") for e in effects]
    for e in effs:
        if e.level != "regression":
            raise DataError(f"--with {e.name}: a {e.level}-level effect; regress fits the fatigue model")
    if len({e.name for e in effs}) < len(effs):
        raise DataError("--with: an effect is named twice")
    table = load_campaign(path, loading="any")
    if (decided(table)["control"] == "stress").any():
        raise DataError(f"{path}: --with {effects[0]}: the registry's effects extend the models in ln eps; for a "
                        f"campaign of CSR levels run liqdem regress without --with")
    strain_controlled(table, path)
    rows = []

    def step_row(model, group, step, fit_n, rms, aic, bic, prev, added="", p=math.nan):
        r = {"model": model, "group": group, "step": step, "n": fit_n, "rms": rms, "AIC": aic, "BIC": bic,
             "dAIC": math.nan, "dBIC": math.nan, "added": added, "p_value": p, "verdict": ""}
        if prev is not None and np.isfinite(aic) and np.isfinite(prev[0]):
            r.update(dAIC=aic - prev[0], dBIC=bic - prev[1],
                     verdict="pays for itself (BIC falls)" if bic < prev[1] else "does not pay for itself (BIC rises)")
        return r

    wohler_effs = [e for e in effs if e.observable == "ln_N_U"]
    if wohler_effs:
        from scipy.stats import chi2

        for base in reg.regress(table, models=models, censored=censored):
            group = base.group + (" + ln p0" if base.pressure_term else "")
            sub = table if base.p0_kPa is None else \
                table.loc[np.isclose(table["p0_kPa"].to_numpy(dtype=float), base.p0_kPa)]
            prev, prev_fit = None, None
            for j in range(len(wohler_effs) + 1):
                names = [e.name for e in wohler_effs[:j]]
                fit = base if j == 0 else reg.fit_wohler(sub, base.model, base.pressure_term, censored, base.group,
                                                         base.p0_kPa, effects=names)
                step = "fit" if j == 0 else f"+ {names[-1]}"
                if fit.status not in ("fitted", "not converged"):
                    rows.append(step_row(base.model, group, step, fit.n, math.nan, math.nan, math.nan, None)
                                | {"verdict": fit.status})
                    break
                liq, _ = reg.usable(sub, fit.terms)
                rms = float(np.sqrt(np.mean((np.log(liq["N_U"].to_numpy(dtype=float)) - fit.predict_ln_n_u(liq)) ** 2)))
                added, p = "", math.nan
                if j > 0 and prev_fit is not None:
                    new = [t for t in fit.terms if t not in prev_fit.terms]
                    added = ", ".join(f"{reg.LETTERS[t]} = {fit.params[reg.LETTERS[t]]:.3g} ± "
                                      f"{fit.se[reg.LETTERS[t]]:.2g}" for t in new)
                    p = float(chi2.sf(2 * (fit.llf - prev_fit.llf), len(new)))
                rows.append(step_row(base.model, group, step, fit.n, rms, fit.aic, fit.bic, prev, added, p))
                prev, prev_fit = (fit.aic, fit.bic), fit
    theta_effs = [e for e in effs if e.observable == "theta"]
    if theta_effs:
        import statsmodels.api as sm

        from .equations import design_of

        runs = fit_runs(table, delta_f=delta_f, min_cycles=min_cycles)
        ok = runs.loc[runs["status"].isin(["fitted", "at bound"]) & runs["N_U"].notna()]
        groups = [(f"{p:g} kPa", ok.loc[np.isclose(ok["p0_kPa"], p)]) for p in sorted(ok["p0_kPa"].unique())]
        if len(groups) > 1:
            groups.append(("pooled", ok))
        if not groups:
            raise DataError(f"--with {theta_effs[0].name}: {path} has no run with a fitted theta (cycles.csv)")
        for gname, g in groups:
            terms, prev, prev_res = ["const"], None, None
            y = g["theta"].to_numpy(dtype=float)
            for j in range(len(theta_effs) + 1):
                if j:
                    terms = [*terms[:-1], *theta_effs[j - 1].terms, "const"]
                X = design_of("theta", g, terms)
                step = "theta = theta0" if j == 0 else f"+ {theta_effs[j - 1].name}"
                if len(y) <= X.shape[1] or np.linalg.matrix_rank(X) < X.shape[1]:
                    rows.append(step_row("theta", gname, step, len(y), math.nan, math.nan, math.nan, None)
                                | {"verdict": "too few runs or a constant column"})
                    break
                res = sm.OLS(y, X).fit()
                added, p = "", math.nan
                if j:
                    new = theta_effs[j - 1].terms
                    idx = [terms.index(t) for t in new]
                    added = ", ".join(f"{theta_effs[j - 1].param_of(t).name} = {res.params[i]:.3g} ± {res.bse[i]:.2g}"
                                      for t, i in zip(new, idx, strict=True))
                    p = float(res.compare_f_test(prev_res)[1])
                rows.append(step_row("theta", gname, step, len(y), float(np.sqrt(np.mean(res.resid**2))),
                                     float(res.aic), float(res.bic), prev, added, p))
                prev, prev_res = (float(res.aic), float(res.bic)), res
    return pd.DataFrame(rows)


def export_params(path, out: str | Path, models=None, censored: str = "exclude", draw: int = 0,
                  seed: int = 0, delta_f: float = DELTA_F, min_cycles: int = 2) -> dict:
    """Fit theta and the Wöhler models of a campaign and write them (``out``: .toml or .json) for
    macro models; with ``draw`` > 0 also that many random parameter sets (see
    :mod:`liqdem.analysis.params`). Returns the document written."""
    from . import params as prm
    from . import regression as reg

    out = Path(out)
    if out.suffix.lower() not in prm.FORMATS:
        raise DataError(f"-o {out}: unknown format {out.suffix or '(no suffix)'}; allowed .toml, .json")
    if out.exists() and out.is_dir():
        raise DataError(f"-o {out}: is a directory; give a file name ending in .toml or .json")
    if not out.parent.is_dir():
        raise DataError(f"-o {out}: folder {out.parent} does not exist")
    if not 0 <= draw <= prm.MAX_DRAWS:
        raise DataError(f"--draw {draw}: allowed 0 to {prm.MAX_DRAWS} (every draw is written into the parameter "
                        f"file; for more, draw from its distributions in the macro model)")
    table = load_campaign(path)
    runs = fit_runs(table, delta_f=delta_f, min_cycles=min_cycles)
    fits = reg.regress(table, models=models, censored=censored)
    counts = reg.counts(table)
    doc = prm.build_params(theta_statistics(runs), fits, source=str(path), delta_f=delta_f, counts=counts)
    if prm.fitted_counts(doc) == (0, 0):
        raise DataError(f"{path}: nothing to export: no condition has a fitted theta and no Wöhler model could be "
                        f"fitted ({', '.join(f'{v} {k}' for k, v in counts.items())}); a campaign needs liquefied "
                        f"runs of at least {min_cycles} cycles")
    if draw:
        doc["draws"] = prm.draw_params(doc, draw, seed)
    prm.write_params(out, doc)
    return doc
