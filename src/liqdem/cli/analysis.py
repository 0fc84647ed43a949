"""``liqdem fit-theta``, ``liqdem regress``, ``liqdem export-params``: thin click commands over
:mod:`liqdem.analysis`.

Each reads a campaign folder (``summary.csv``, ``runs/<id>/``), a single cyclic run directory or a
summary CSV. Tables go to stdout (``--format table|csv|json``; csv and json carry every column,
the table a readable subset), notes to stderr. Figures (PNG and PDF) go to ``-o``/``--figures
DIR``, by default ``figures/`` in the current folder, never into the folder of the data read
(``--no-figures``: none). Bad input: one line ``error: ...`` on stderr, exit 2, nothing written.
Heavy imports (pandas, statsmodels, matplotlib) happen inside the commands; numba never.
"""

from __future__ import annotations

from pathlib import Path

import click

from .common import (
    CENSORED,
    CSR_MODEL_NAMES,
    FORMATS,
    MODEL_NAMES,
    bad_input,
    emit_compact,
    figures_folder,
    figures_note,
    guard,
    note,
    records,
)


def _check_data_path(path: str) -> None:
    p = Path(path)
    if not p.exists():
        raise bad_input(f"DIR {path}: no such file or directory; give a campaign folder, a cyclic run directory "
                        f"or a summary CSV")


def _figure_dir(figures: str | None, no_figures: bool) -> Path | None:
    """The folder of the figures: --figures, else ./figures (never the folder of the data read)."""
    if no_figures:
        return None
    return figures_folder(Path(figures) if figures else Path("figures"))


def _check_models(models, allowed=MODEL_NAMES) -> list[str] | None:
    for m in models:
        if m not in allowed:
            raise bad_input(f"--model {m}: unknown model; allowed {', '.join(allowed)}")
    return list(dict.fromkeys(models)) or None


def _check_censored(censored: str) -> str:
    if censored not in CENSORED:
        raise bad_input(f"--censored {censored}: allowed {', '.join(CENSORED)}")
    return censored


def _pm(v, se) -> str:
    if v is None:
        return ""
    return f"{v:.3g}±{se:.2g}" if se is not None else f"{v:.3g}"


@click.command("fit-theta")
@click.argument("path", metavar="DIR")
@click.option("--per-run", is_flag=True, help="one row per run (theta, its standard error, status), not per condition")
@click.option("--min-cycles", type=int, default=2, show_default=True,
              help="fit only runs with N_U >= this (others are reported as 'too few cycles')")
@click.option("--delta-f", type=float, default=0.1, show_default=True,
              help="liquefaction onset delta_f of eq. 4 (strain-controlled runs; a stress-controlled run's is its own)")
@click.option("-o", "--figures", type=click.Path(), help="folder for the figures [./figures]")
@click.option("--no-figures", is_flag=True, help="write no figures")
@click.option("--format", "fmt", type=FORMATS, default="table", show_default=True)
def fit_theta_cmd(path, per_run, min_cycles, delta_f, figures, no_figures, fmt):
    """theta of the degradation law (paper eq. 4) per run, and its mean and COV per condition
    (paper Tables 5-6).

    delta_s = 1 + (delta_f - 1) [1 - (1 - D)^theta]^(1/theta), D = N_c / N_U, fitted to each run's
    delta_s (cycles.csv) by bounded least squares, with its standard error. Censored runs (no N_U)
    and runs with too few cycles are counted and listed (--per-run), not dropped silently.
    Figures: mean degradation curves with the law (Fig. 7), every run with its fitted law (Fig. 8).

    Stress-controlled runs (a campaign of CSR levels) hold their stress amplitude; their stiffness
    degrades: theta is fitted to the stiffness degradation index delta_N = E_sec,N / E_sec,1 (Idriss
    et al. 1978; DA_1 / DA_N at a held amplitude) relative to its first cycle, with each run's
    delta_f its own delta_N at N_U, per CSR level (--delta-f applies to strain-controlled runs).
    """
    _check_data_path(path)
    if min_cycles < 2:
        raise bad_input(f"--min-cycles {min_cycles}: must be >= 2 (a cycle before N_U and N_U itself)")
    if not 0 <= delta_f < 1:
        raise bad_input(f"--delta-f {delta_f:g}: allowed >= 0 and < 1")
    out = _figure_dir(figures, no_figures)
    from ..analysis import DELTA_F, fit_theta_campaign
    from ..analysis.degradation import STRENGTH, level_of

    rep = guard(fit_theta_campaign, path, delta_f=delta_f, min_cycles=min_cycles, figures=out)
    runs = rep.runs
    skipped = runs.loc[~runs["status"].isin(["fitted", "at bound"])]
    if len(skipped):
        parts = ", ".join(f"{n} {s}" for s, n in skipped["status"].value_counts().items())
        note(f"{len(skipped)} of {len(runs)} runs not fitted ({parts})" +
             ("" if per_run else "; --per-run lists them"))
    bound = int((runs["status"] == "at bound").sum())
    if bound:
        note(f"{bound} runs with theta at a bound of the fit (0.05 or 10), kept in the statistics")
    first = int(((runs["reference"] == "first cycle") & runs["status"].isin(["fitted", "at bound"]) &
                 (runs["index"] == STRENGTH)).sum())
    if first:
        note(f"{first} runs give delta_s relative to their first cycle (delta_s(1) = 1); the paper's reference "
             f"is the monotonic backbone (liqdem cyclic --reference)")
    figures_note(rep.figures)
    if per_run:
        emit_compact(records(runs), fmt, "theta per run")
        return
    rows = records(rep.conditions)
    stress = level_of(runs) == "csr"
    if stress:
        note("stress-controlled runs: theta of the stiffness degradation index delta_N (the secant of a cycle over "
             "the first's), each run's delta_f its own delta_N at N_U (the cycle of its criterion)"
             + ("; --delta-f applies to strain-controlled runs" if delta_f != DELTA_F else ""))
    if fmt == "table":
        rows = [{"p0 kPa": r["p0_kPa"], **({"CSR": r["csr"]} if stress else {"eps %": r["strain_amp_pct"]}),
                 "runs": r["runs"], "fitted": r["fitted"],
                 "censored": r["censored"], "too few": r["too_few_cycles"], "other": r["other"],
                 "N_U mean": r["N_U_mean"], "theta mean": r["theta_mean"], "sd": r["theta_sd"],
                 "COV": r["theta_cov"], "se of mean": r["theta_mean_se"],
                 **({"delta_f mean": r["delta_f_mean"]} if stress else {})} for r in rows]
    emit_compact(rows, fmt, "theta per condition (Tables 5-6)")


@click.command("regress")
@click.argument("path", metavar="DIR")
@click.option("--model", "models", multiple=True, metavar="MODEL",
              help=f"one of {', '.join(MODEL_NAMES)} (strain-controlled runs) or {', '.join(CSR_MODEL_NAMES)} "
                   f"(a campaign of CSR levels); repeat for several [all four of the runs' kind]")
@click.option("--censored", default="exclude", show_default=True, metavar="exclude|tobit",
              help="censored runs: left out and counted (OLS), or in a censored-data likelihood (Tobit)")
@click.option("--with", "with_effects", multiple=True, metavar="EFFECT",
              help="re-fit each model with this effect of the registry added (repeat to add several in turn; "
                   "liqdem effects lists them) and report the error and AIC/BIC before and after")
@click.option("-o", "--figures", type=click.Path(), help="folder for the figures [./figures]")
@click.option("--no-figures", is_flag=True, help="write no figures")
@click.option("--format", "fmt", type=FORMATS, default="table", show_default=True)
def regress_cmd(path, models, censored, with_effects, figures, no_figures, fmt):
    """Wöhler regression ln N_U = a ln eps + b CC + c D80 + d (paper eq. 6, Table 7).

    eps in %, CC in % (by mass coarser than 0.2 mm), D80 in mm. Each model is fitted per
    confining pressure and, with several pressures, pooled, and pooled with the pressure term
    e ln(p0 / 100 kPa). Coefficients with standard errors, R2, AIC and BIC (statsmodels OLS).
    Censored runs are left out and counted (n_censored), or with --censored tobit fitted by a
    censored-data likelihood (N_U > cycles_run). Figures: eps - N_U with the regression lines and
    the paper's measurements (Figs. 3, 6), predicted against observed N_U.

    A campaign of CSR levels (stress-controlled runs) is fitted in ln CSR instead: models csr,
    csr-cc, csr-d80 and csr-cc-d80, ln N = a ln CSR + b CC + c D80 + d, N at the runs' criterion
    (cyclic.criterion), with the CSR - N figure.

    With --with EFFECT (e.g. pressure, d80, e0, theta-n; liqdem effects) each fit is repeated with the
    effect's terms added and the table gives, per fit and step, the rms error, AIC, BIC and their change:
    an effect pays for itself when BIC falls. An effect on theta (theta-n) regresses the runs' fitted
    theta on it, per pressure and pooled.
    """
    _check_data_path(path)
    models = _check_models(models, MODEL_NAMES + CSR_MODEL_NAMES)
    censored = _check_censored(censored)
    out = _figure_dir(figures, no_figures)
    from ..analysis import regress_campaign

    if with_effects:
        from ..analysis import regress_with_effects

        steps = guard(regress_with_effects, path, list(with_effects), models=models, censored=censored)
        rep = guard(regress_campaign, path, models=models, censored=censored, figures=out)
        figures_note(rep.figures)
        rows = records(steps)
        if fmt == "table":
            rows = [{k: r[k] for k in ("model", "group", "step", "n", "rms", "AIC", "BIC", "dAIC", "dBIC", "added")}
                    | {"p": r["p_value"], "verdict": r["verdict"]} for r in rows]
        emit_compact(rows, fmt, f"Wöhler regressions with {', '.join(with_effects)} "
                                f"({'OLS' if censored == 'exclude' else 'Tobit'})")
        return
    rep = guard(regress_campaign, path, models=models, censored=censored, figures=out)
    c = rep.counts
    if c["censored"]:
        if censored == "exclude":
            note(f"{c['censored']} censored runs (no liquefaction by the cycle cap) left out of the OLS fits, "
                 f"counted in n_censored; --censored tobit fits them by a censored likelihood")
        else:
            note(f"{c['censored']} censored runs enter the Tobit fits as N_U > cycles_run")
    if c["not_complete"]:
        note(f"{c['not_complete']} runs not complete, left out")
    bad = [f for f in rep.fits if f.status != "fitted"]
    for f in bad:
        note(f"{f.model} {f.group}{' + ln p0' if f.pressure_term else ''}: {f.status}")
    figures_note(rep.figures)
    rows = records(rep.coefficients)
    if fmt == "table":
        rows = [{"model": r["model"], "group": r["group"] + (" + ln p0" if r["pressure_term"] else ""),
                 "n": r["n"], "cens.": r["n_censored"],
                 **{L: _pm(r[L], r[f"{L}_se"]) for L in "abcde"},
                 "R2": r["R2"], "AIC": r["AIC"], "BIC": r["BIC"]} for r in rows]
        empty = [k for k in "abcde" if all(r[k] == "" for r in rows)]  # e.g. e with one pressure
        rows = [{k: v for k, v in r.items() if k not in empty} for r in rows]
    kind = "CSR–N regressions in ln CSR" if rep.fits and rep.fits[0].model.startswith("csr") else "Wöhler regressions"
    emit_compact(rows, fmt, f"{kind} ({'OLS' if censored == 'exclude' else 'Tobit'})")


@click.command("export-params")
@click.argument("path", metavar="DIR")
@click.option("-o", "--output", required=True, type=click.Path(), help="parameter file to write: .toml or .json")
@click.option("--model", "models", multiple=True, metavar="MODEL",
              help=f"Wöhler models to export: {', '.join(MODEL_NAMES)} [all four]")
@click.option("--censored", default="exclude", show_default=True, metavar="exclude|tobit",
              help="how the Wöhler fits treat censored runs (as in regress)")
@click.option("--draw", type=int, default=0, show_default=True,
              help="also draw this many random parameter sets from the fitted distributions")
@click.option("--seed", type=int, default=0, show_default=True, help="seed of the draws")
@click.option("--min-cycles", type=int, default=2, show_default=True, help="as in fit-theta")
@click.option("--format", "fmt", type=FORMATS, default="table", show_default=True)
def export_params_cmd(path, output, models, censored, draw, seed, min_cycles, fmt):
    """Write the fitted theta statistics and Wöhler coefficients for macro models (TOML or JSON).

    [[theta]]: per condition the mean, sd and COV of theta and the lognormal (mu_ln, sigma_ln)
    with that mean and COV. [[wohler]]: per model and group the coefficients a..e, their standard
    errors and covariance, sigma (residual sd of ln N_U), R2, AIC, BIC. --draw N adds N parameter
    sets: theta from its lognormal, the Wöhler coefficients from the multivariate normal of their
    covariance (estimation uncertainty).
    """
    _check_data_path(path)
    models = _check_models(models)
    censored = _check_censored(censored)
    if seed < 0:
        raise bad_input(f"--seed {seed}: must be >= 0")
    if min_cycles < 2:
        raise bad_input(f"--min-cycles {min_cycles}: must be >= 2")
    from ..analysis import export_params
    from ..analysis.params import fitted_counts

    doc = guard(export_params, path, output, models=models, censored=censored, draw=draw, seed=seed,
                min_cycles=min_cycles)
    click.echo(f"wrote {output}", err=True)
    theta, wohler = fitted_counts(doc)
    emit_compact([{"file": str(output), "theta_conditions": len(doc.get("theta", [])), "theta_fitted": theta,
                   "wohler_models": len(doc.get("wohler", [])), "wohler_fitted": wohler, "draws": draw}], fmt,
                 "parameters exported")


COMMANDS = (fit_theta_cmd, regress_cmd, export_params_cmd)


def register(group: click.Group) -> None:
    """Add the analysis commands to the ``liqdem`` group."""
    for cmd in COMMANDS:
        group.add_command(cmd)
