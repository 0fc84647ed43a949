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

from .data import DataError, load_campaign, read_cycles, summarize_run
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
    """theta per run and per condition of a campaign (Tables 5–6), with Figs. 7–8 if ``figures``."""
    table = load_campaign(path)
    runs = fit_runs(table, delta_f=delta_f, min_cycles=min_cycles)
    report = ThetaReport(table, runs, theta_statistics(runs))
    if figures is not None and runs["status"].isin(["fitted", "at bound"]).any():
        from ..plots import degradation_figures

        report.figures = degradation_figures(table, runs, figures, delta_f=delta_f)
    return report


def regress_campaign(path, models=None, censored: str = "exclude",
                     figures: str | Path | None = None) -> RegressionReport:
    """The Wöhler regressions of Table 7 (see :mod:`liqdem.analysis.regression`), with the
    eps–N_U and predicted–observed figures if ``figures``."""
    from . import regression as reg

    table = load_campaign(path)
    fits = reg.regress(table, models=models, censored=censored)
    report = RegressionReport(table, fits, reg.coefficient_table(fits), reg.counts(table), censored)
    if figures is not None:
        from ..plots import predicted_observed_figure, wohler_figure
        from .data import paper_nu_statistics

        report.figures = wohler_figure(table, fits, figures, measurements=paper_nu_statistics())
        report.figures += predicted_observed_figure(reg.predicted_observed(table, fits), figures)
    return report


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
    if draw < 0:
        raise DataError(f"--draw {draw}: must be >= 0")
    table = load_campaign(path)
    runs = fit_runs(table, delta_f=delta_f, min_cycles=min_cycles)
    fits = reg.regress(table, models=models, censored=censored)
    doc = prm.build_params(theta_statistics(runs), fits, source=str(path), delta_f=delta_f,
                           counts=reg.counts(table))
    if draw:
        doc["draws"] = prm.draw_params(doc, draw, seed)
    prm.write_params(out, doc)
    return doc
