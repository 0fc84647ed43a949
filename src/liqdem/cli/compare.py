"""``liqdem compare``, ``diagnose``, ``synth`` and ``effects``: the model against measurements, which effect
it lacks, adding it, and synthetic measurements with hidden effects (thin click commands over
:mod:`liqdem.analysis.compare`, :mod:`liqdem.analysis.model`, :mod:`liqdem.measurements` and
:mod:`liqdem.effects`).

Tables go to stdout (``--format table|csv|json``), the verdict, the explanation and notes to stderr.
Figures (PNG) go to ``-o``/``--figures DIR``, by default ``figures/`` in the current folder, never
into a folder of the input data (``--no-figures``: none). Bad input: one line ``error: ...`` on
stderr, exit 2, nothing written. No numba on this path.
"""

from __future__ import annotations

import math
from pathlib import Path

import click

from .common import (
    CENSORED,
    FORMATS,
    MODEL_NAMES,
    bad_input,
    emit_compact,
    executor_options,
    figures_folder,
    figures_note,
    guard,
    note,
    number_list,
    records,
)

KINDS = ("wohler", "cyclic", "monotonic", "csr")


def _measurement_options(fn):
    fn = click.option("--units", "units", multiple=True, metavar="NAME=UNIT,...",
                      help="the unit of a column: pressure kPa|MPa|Pa|psi, strain and CC %|-, length mm|m|um, "
                           "time s|min (e.g. p0_kPa=MPa)")(fn)
    fn = click.option("--columns", "columns", multiple=True, metavar="NAME=THEIRS,...",
                      help="which of the file's columns holds a quantity (e.g. N_U=Ncyc,p0_kPa=sigma3)")(fn)
    fn = click.option("--kind", type=click.Choice(KINDS), help="kind of every measurement file [from its columns]")(fn)
    return fn


def _model_options(fn):
    fn = click.option("--censored", default="exclude", show_default=True, metavar="exclude|tobit",
                      help="a campaign MODEL's Wöhler fits, or the CSR–N law of a folder of stress-controlled "
                           "runs: censored runs left out or in a Tobit likelihood")(fn)
    fn = click.option("--group", metavar="GROUP",
                      help="which fit of MODEL: '100 kPa', 'pooled' or 'pooled+p' (pooled with ln p0) "
                           "[pooled+p for measurements at several pressures, else the nearest pressure]")(fn)
    fn = click.option("--model", "wohler", metavar="NAME",
                      help=f"which Wöhler model of MODEL: {', '.join(MODEL_NAMES)} [the best R2 the measurements' "
                           f"columns allow]")(fn)
    return fn


def _load(model_spec, measurements, kind, columns, units, wohler, group, censored):
    from .. import measurements as M
    from ..analysis.model import load_model

    if not measurements:
        raise bad_input("MEASUREMENTS: give at least one measurement file (or builtin:paper)")
    if wohler is not None and wohler not in MODEL_NAMES:
        raise bad_input(f"--model {wohler}: unknown model; allowed {', '.join(MODEL_NAMES)}")
    if censored not in CENSORED:
        raise bad_input(f"--censored {censored}: allowed {', '.join(CENSORED)}")
    meas = guard(M.load, list(measurements), kind=kind, columns=list(columns), units=list(units))
    model = guard(load_model, model_spec, model=wohler, group=group, measurements=meas, censored=censored)
    return model, meas


def _figures_dir(figures, no_figures) -> Path | None:
    """The folder of the figures: --figures, else ./figures (never a folder of the input data)."""
    if no_figures:
        return None
    return figures_folder(Path(figures) if figures else Path("figures"))


def _check_save(save):
    if save is None:
        return None
    p = Path(save)
    if p.suffix.lower() not in (".toml", ".json"):
        raise bad_input(f"--save {save}: unknown format {p.suffix or '(no suffix)'}; allowed .toml, .json")
    if not p.parent.is_dir():
        raise bad_input(f"--save {save}: folder {p.parent} does not exist")
    return p


def _notes(model, meas):
    for n in [*model.notes, *meas.notes]:
        note(n)


def _cycle_options(fn):
    """--max-cycles and --cycles-factor: a calibration MODEL's cycle cap, raised (or lowered) for this
    command. Runs the calibration made are kept: one that liquefied is read back, one that ran out of
    cycles is continued from its last cycle."""
    fn = click.option("--cycles-factor", type=float, default=None,
                      help="calibration MODEL: a cyclic test runs to this multiple of the measured N (at least "
                           "N + 2) [the calibration's]")(fn)
    return click.option("--max-cycles", type=int, default=None,
                        help="calibration MODEL: the cycle cap of a DEM cyclic test [the calibration's]")(fn)


def _refuse_cycles(max_cycles, cycles_factor) -> None:
    for opt, v in (("--max-cycles", max_cycles), ("--cycles-factor", cycles_factor)):
        if v is not None:
            raise bad_input(f"{opt} {v:g}: only for a calibration folder as MODEL (DEM runs)")


@click.command("compare")
@click.argument("model_spec", metavar="MODEL")
@click.argument("measurements", nargs=-1, metavar="MEASUREMENTS...")
@_model_options
@_measurement_options
@click.option("--with", "with_effects", multiple=True, metavar="EFFECT",
              help="re-fit the model with this effect (repeat to add several in turn; see liqdem effects) and report "
                   "the error and AIC/BIC before and after")
@click.option("--save", type=click.Path(), help="with --with: write the re-fitted model (.toml/.json; a MODEL again)")
@click.option("--per-test", is_flag=True, help="one row per test and observable instead of the breakdown")
@click.option("--intervals", is_flag=True,
              help="calibration MODEL: 95 % intervals of the model's observables from its fitted knobs' covariance "
                   "(the delta method; one more evaluation per knob)")
@click.option("-o", "--figures", type=click.Path(), help="folder for the figures [./figures]")
@click.option("--no-figures", is_flag=True, help="write no figures")
@click.option("--density", type=click.Choice(("e0", "Dr", "none")), default=None,
              help="CSR–N points: match model and data on the void ratio e0 or the relative density Dr, each "
                   "between its own limits, or on neither [e0]")
@_cycle_options
@executor_options
@click.option("--format", "fmt", type=FORMATS, default="table", show_default=True)
def compare_cmd(model_spec, measurements, wohler, group, censored, kind, columns, units, with_effects, save,
                per_test, intervals, figures, no_figures, density, max_cycles, cycles_factor, workers, scheduler, fmt):
    """Compare MODEL with MEASUREMENTS: where does it fail?

    The same observables are extracted from both: N_U (error ln(measured/model)), the Wöhler slope per
    pressure, theta and the degradation curve q_max/q_max(1) of cyclic time series, q_max, loop asymmetry
    and secant stiffness of the first cycle (DEM models), the monotonic backbone (monotonic runs). The
    table gives the error (bias, rms) overall, by pressure, by amplitude and by condition; stderr a
    two-line verdict. Figures: measured against modelled, residuals against each condition variable.

    With --with EFFECT the model's own parameters and the effect's are re-fitted to the measurements,
    and the table gives the error, AIC and BIC of each step (an effect pays for itself when BIC falls).

    \b
    MODEL: a parameter file from export-params (.toml/.json), builtin:table7 (the paper's Table 7
    and Tables 5-6), a campaign folder, a cyclic or monotonic run directory, a folder of monotonic
    runs (each measured curve against the run within 10 % of its p0 and 0.015 of its e0), or a
    calibration folder (liqdem calibrate: the DEM model is run at the measured tests).
    MEASUREMENTS: CSV files with units in the column names: Wöhler points (p0_kPa,
    strain_amp_pct, N_U; optionally e0, D80_mm, CC_pct, Cu, test_id), cyclic time series (t_s,
    eps_zz_pct, q_kPa, p_kPa; optionally test_id), monotonic curves (eps_zz_pct, q_kPa); or
    builtin:paper (the paper's measured N_U: LEAP at 100 kPa, Vasko at 200 kPa).

    \b
    CSR–N points (CSR, N_U, criterion, p0_kPa; optionally test_type, e0, Dr_pct; builtin:leap2017,
    the LEAP-2017 GWU cyclic triaxial tests) are compared with MODEL a folder of stress-controlled
    cyclic runs (liqdem cyclic --csr): the law ln N = c0 + c1 ln CSR + c2 x (x: --density) is
    fitted to the runs and gives N at each measured test; the error is ln(N_measured / N_model).
    """
    from ..analysis import compare as C
    from ..effects import get
    from .calibrate import dem_compare, is_calibration

    if measurements and not is_calibration(model_spec):
        meas = _csr_measurements(measurements, kind, columns, units)
        if meas is not None:
            if with_effects or save or workers or scheduler or intervals:
                raise bad_input("--with, --save, --workers, --scheduler, --intervals: not for CSR–N points")
            return _csr_compare(model_spec, meas, density or "e0", per_test, fmt,
                                _figures_dir(figures, no_figures), censored)
    if density is not None:
        raise bad_input(f"--density {density}: only for CSR–N measurements (a csr file, e.g. builtin:leap2017)")
    if is_calibration(model_spec):
        if with_effects or save:
            raise bad_input("--with and --save refit a fatigue model; for a calibration folder add an effect with "
                            "liqdem calibrate --start MODEL --with EFFECT")
        return dem_compare(model_spec, measurements, kind, columns, units, per_test, fmt,
                           _figures_dir(figures, no_figures), workers, scheduler,
                           cycles={"max_cycles": max_cycles, "cycles_factor": cycles_factor}, intervals=intervals)
    if intervals:
        raise bad_input("--intervals: only for a calibration folder as MODEL (its knobs' covariance)")
    _refuse_cycles(max_cycles, cycles_factor)
    if workers or scheduler:
        raise bad_input("--workers, --scheduler: only for a calibration folder as MODEL (DEM runs)")
    out = _figures_dir(figures, no_figures)
    save_path = _check_save(save)
    if save_path is not None and not with_effects:
        raise bad_input("--save: only with --with (it writes the re-fitted model)")
    for e in with_effects:
        guard(get, e, "--with")
    model, meas = _load(model_spec, measurements, kind, columns, units, wohler, group, censored)
    rep = guard(C.compare, model, meas)
    refit = None
    if with_effects:
        refit = guard(C.add_effects, model, meas, list(with_effects))
        after = guard(C.compare, refit.model, meas)
    _notes(model, meas)
    for n in rep.not_compared:
        note(f"not compared: {n}")
    click.echo(f"model: {model.label}: {model.equation()}", err=True)
    for line in rep.verdict:
        click.echo(line, err=True)
    if refit is not None:
        click.echo(f"after adding {', '.join(with_effects)}: {refit.model.equation()}", err=True)
        for line in after.verdict:
            click.echo(line, err=True)
    paths = []
    if out is not None:
        from ..analysis.plots import compare_figures

        paths = compare_figures(rep, out)
        if refit is not None:
            paths += compare_figures(after, out, suffix="_with_" + "_".join(with_effects))
    if save_path is not None:
        from ..analysis.params import write_params

        write_params(save_path, refit.model.as_dict())
        click.echo(f"wrote {save_path}", err=True)
    figures_note(paths)
    if refit is not None:
        rows = records(refit.steps)
        if fmt == "table":
            rows = [{"observable": r["observable"], "step": r["step"], "params": r["params"], "n": r["n"],
                     "rms": r["rms"], "AIC": r["AIC"], "BIC": r["BIC"], "dAIC": r["dAIC"], "dBIC": r["dBIC"],
                     "added": r["added"], "p": r["p_value"], "verdict": r["verdict"]} for r in rows]
        emit_compact(rows, fmt, f"adding {', '.join(with_effects)} to {model.label}")
        return
    if per_test:
        table = rep.residuals.drop(columns=[c for c in ("N_U_measured",) if c in rep.residuals])
        emit_compact(records(table), fmt, "measured against modelled, per test")
        return
    rows = records(rep.summary)
    if fmt == "table":
        rows = [{"observable": r["observable"], "group": r["group"], "n": r["n"], "measured": r["measured"],
                 "model": r["model"], "bias": r["bias"], "rms": r["rms"], "error": r["error"]} for r in rows]
    emit_compact(rows, fmt, f"{model.label} against {', '.join(meas.sources)}")


@click.command("diagnose")
@click.argument("model_spec", metavar="MODEL")
@click.argument("measurements", nargs=-1, metavar="MEASUREMENTS...")
@_model_options
@_measurement_options
@click.option("--alpha", type=float, default=0.01, show_default=True,
              help="family-wise significance level (Bonferroni over the testable candidates)")
@click.option("--candidates", metavar="EFFECT,...", help="calibration MODEL: the DEM-level effects to score [all "
                                                         "the model lacks]")
@click.option("--dose", type=float, default=0.5, show_default=True,
              help="calibration MODEL: the finite-difference dose, a fraction of each effect's typical dose")
@click.option("--robust", is_flag=True,
              help="calibration MODEL: the score test cluster-robust over the measured tests (each one specimen, "
                   "its observables sharing its error; Hotelling's T^2 of the tests' scores)")
@_cycle_options
@executor_options
@click.option("--format", "fmt", type=FORMATS, default="table", show_default=True)
def diagnose_cmd(model_spec, measurements, wohler, group, censored, kind, columns, units, alpha, candidates, dose,
                 robust, max_cycles, cycles_factor, workers, scheduler, fmt):
    """Which physical effect does MODEL lack? Rank the candidate effects by what they explain.

    Each effect of the registry that the model lacks (liqdem effects) is scored against the residual
    of the measurements once the model's own parameters re-adjust: a score (Lagrange multiplier) test,
    LM = n R2 of the auxiliary regression of the re-fitted model's residuals on [its terms, the
    effect's terms], chi-squared with one degree of freedom per effect parameter (statsmodels
    compare_lm_test). Per candidate: the explained fraction R2, the p-value, the sign of the fitted
    parameters; significant when p < alpha / m (Bonferroni over the m testable candidates). Effects
    the measurements cannot test (a column missing or constant) are listed with why. stderr: the
    plain-language verdict.

    With a calibration folder as MODEL the diagnosis is at the DEM level: the sensitivity of every
    observable to each of the model's fitted knobs and to a dose of each DEM-level effect it lacks is
    measured by finite differences of real DEM runs at the measured tests, and scored the same way.

    \b
    MODEL: a parameter file from export-params (.toml/.json), builtin:table7, a campaign folder, or a
    calibration folder (liqdem calibrate).
    MEASUREMENTS: as for liqdem compare.
    """
    from ..analysis import compare as C
    from .calibrate import dem_diagnose, is_calibration

    if not 0 < alpha < 1:
        raise bad_input(f"--alpha {alpha:g}: allowed > 0 and < 1")
    if is_calibration(model_spec):
        return dem_diagnose(model_spec, measurements, kind, columns, units, alpha, candidates, dose, fmt, workers,
                            scheduler, cycles={"max_cycles": max_cycles, "cycles_factor": cycles_factor},
                            robust=robust)
    _refuse_cycles(max_cycles, cycles_factor)
    if candidates or robust:
        raise bad_input(f"{'--candidates' if candidates else '--robust'}: only for a calibration folder as MODEL "
                        "(DEM level)")
    if workers or scheduler:
        raise bad_input("--workers, --scheduler: only for a calibration folder as MODEL (DEM runs)")
    model, meas = _load(model_spec, measurements, kind, columns, units, wohler, group, censored)
    rep = guard(C.diagnose, model, meas, alpha=alpha)
    _notes(model, meas)
    click.echo(f"model: {model.label}: {model.equation()}", err=True)
    for line in rep.explanation:
        click.echo(line, err=True)
    rows = records(rep.table.drop(columns=["coef", "log_p"]))
    if fmt == "table":
        rows = [{"rank": r["rank"], "effect": r["effect"], "params": r["params"], "n": r["n"], "LM": r["lm"],
                 "p": r["p_value"], "explained": r["explained"], "sign": r["sign"], "fitted": r["fitted"],
                 "significant": "yes" if r["significant"] else "", "note": r["why"]} for r in rows]
    emit_compact(rows, fmt, f"candidate effects for {model.label} (alpha {alpha:g}, Bonferroni over {rep.m}: "
                            f"p < {rep.threshold:.2g})")


@click.command("synth")
@click.argument("model_spec", metavar="[MODEL]", required=False, default="builtin:table7")
@click.option("-o", "--output", required=True, type=click.Path(), help="folder to write the measurements into")
@click.option("--effect", "effect_specs", multiple=True, metavar="NAME[:param=value,...]",
              help="switch an effect on (repeat for several); without values at its typical dose (liqdem effects)")
@click.option("--noise", "noise_given", type=float, default=None,
              help="standard deviation of ln N_U [0.15]; --level dem: of a per-test factor on q [0]")
@click.option("--tests", "n_tests", type=int, default=60, show_default=True, help="number of tests")
@click.option("--seed", type=int, default=0, show_default=True,
              help="random seed; --level dem: the specimens' seed and the noise's")
@click.option("--pressures", metavar="KPA,...", help="confining pressures, kPa [50,100,200,400; --level dem: 100]")
@click.option("--strains", metavar="PCT,...", help="strain amplitudes, percent [0.05,0.07,0.1,0.15,0.2; --level "
                                                   "dem: 0.1]")
@click.option("--curves/--no-curves", default=None,
              help="also write cyclic time series (degradation curves) [when a theta effect is on]")
@click.option("--theta-sd", type=float, default=0.02, show_default=True, help="scatter of theta between tests")
@click.option("--model", "wohler", metavar="NAME", default=None, help="Wöhler model of MODEL [eps]")
@click.option("--group", metavar="GROUP", default=None, help="fit of MODEL ['100 kPa' for builtin:table7]")
@click.option("--level", type=click.Choice(["regression", "dem"]), default="regression", show_default=True,
              help="dem: measurements made by real DEM runs (cyclic.csv, monotonic.csv) with the DEM-level effects")
@click.option("--config", "config_path", type=click.Path(), help="--level dem: the DEM model (a liqdem TOML)")
@click.option("--set", "sets", multiple=True, metavar="SECTION.KEY=VALUE", help="--level dem: override a key")
@click.option("--cycles", type=int, default=2, show_default=True, help="--level dem: cycles of each cyclic test")
@click.option("--monotonic", type=float, default=None, help="--level dem: also a monotonic test to this strain "
                                                            "(%) at every pressure")
@click.option("--extension", type=float, default=None, help="--level dem: also an undrained extension to this axial "
                                                            "strain magnitude (%) at every pressure")
@click.option("--particles", type=int, default=None, help="--level dem: particles per specimen [500]")
@click.option("--rate-factor", type=float, default=None, help="--level dem: loading rate multiple [10]")
@click.option("--specimens", type=int, default=None,
              help="--level dem: tests per condition, one per specimen (seeds SEED, SEED+1, ...) [1]")
@click.option("--void-ratio-tolerance", type=float, default=None, help="--level dem: |e - target| [0.02]")
@click.option("--force", is_flag=True, help="write into a folder that is not empty")
@executor_options
@click.option("--format", "fmt", type=FORMATS, default="table", show_default=True)
def synth_cmd(model_spec, output, effect_specs, noise_given, n_tests, seed, pressures, strains, curves, theta_sd,
              wohler, group, level, config_path, sets, cycles, monotonic, extension, particles, rate_factor, specimens,
              void_ratio_tolerance, force, workers, scheduler, fmt):
    """Synthetic measurements with hidden effects, to test compare and diagnose.

    Wöhler points (wohler.csv) from MODEL (default the paper's Table 7 eps model at 100 kPa) with the
    chosen effects switched on, plus noise on ln N_U, from a seed; the tests cover the pressures x
    strain amplitudes and draw e0, D80, CC and Cu independently, so every candidate variable varies
    whether it has an effect or not. With --curves (or a theta effect) also cyclic time series
    (cyclic.csv) whose peaks follow the degradation law. truth.csv holds each test's true ln N_U and
    theta, synth.toml the model, the effects and the settings.

    With --level dem the measurements are made by real DEM runs of the model (--config, --set) with
    the DEM-level effects switched on: a cyclic test of --cycles cycles at every pressure x amplitude
    (default 100 kPa, 0.1 %) and, with --monotonic (--extension), an undrained compression (extension) at every
    pressure, on
    specimens of --particles particles from --seed (calibrate with another seed: the specimens then
    differ as real ones do). truth.toml records the configuration that made them.
    """
    if level == "dem":
        from .calibrate import dem_synth

        if model_spec != "builtin:table7":
            raise bad_input(f"MODEL {model_spec}: --level dem takes its model from --config and --set")
        if wohler or group or curves is not None:
            raise bad_input("--model, --group, --curves/--no-curves: only at --level regression (--level dem writes "
                            "the time series of its runs)")
        settings = {"particles": particles, "rate_factor": rate_factor, "void_ratio_tolerance": void_ratio_tolerance,
                    "specimens": specimens}
        return dem_synth(output, config_path, sets, effect_specs, number_list(pressures, "--pressures") or [100.0],
                         number_list(strains, "--strains") or [0.1], cycles, monotonic, seed,
                         0.0 if noise_given is None else noise_given, force, fmt, settings, workers, scheduler,
                         extension)
    if workers or scheduler:
        raise bad_input("--workers, --scheduler: only at --level dem (the regression level runs no DEM)")
    if config_path or sets or monotonic or extension or particles or rate_factor or specimens or void_ratio_tolerance:
        raise bad_input("--config, --set, --monotonic, --extension, --particles, --rate-factor, --specimens, "
                        "--void-ratio-tolerance: only with --level dem")
    noise = 0.15 if noise_given is None else noise_given
    from ..analysis.model import load_model
    from ..analysis.synthetic import SYNTH_PRESSURES_KPA, SYNTH_STRAINS_PCT, make_measurements
    from ..effects import parse_spec

    if n_tests < 4:
        raise bad_input(f"--tests {n_tests}: must be >= 4")
    if not 0 <= noise < math.inf:
        raise bad_input(f"--noise {noise:g}: allowed: a finite standard deviation of ln N_U, >= 0")
    if not 0 <= theta_sd < math.inf:
        raise bad_input(f"--theta-sd {theta_sd:g}: allowed: a finite standard deviation of theta, >= 0")
    if seed < 0:
        raise bad_input(f"--seed {seed}: must be >= 0")
    if wohler is not None and wohler not in MODEL_NAMES:
        raise bad_input(f"--model {wohler}: unknown model; allowed {', '.join(MODEL_NAMES)}")
    ps = number_list(pressures, "--pressures") or SYNTH_PRESSURES_KPA
    es = number_list(strains, "--strains") or SYNTH_STRAINS_PCT
    effs = [guard(parse_spec, s) for s in effect_specs]
    if model_spec in ("builtin:table7", "table7"):
        wohler = wohler or "eps"
        group = group or "100 kPa"
    model = guard(load_model, model_spec, model=wohler, group=group)
    doc = guard(make_measurements, output, model, effs, noise_sd=noise, n_tests=n_tests, seed=seed, pressures=ps,
                strains=es, curves=curves, theta_sd=theta_sd, force=force)
    click.echo(f"wrote {', '.join(doc['files'])} and synth.toml in {output}", err=True)
    if doc["dropped_beyond_max_cycles"]:
        note(f"{doc['dropped_beyond_max_cycles']} tests beyond {doc['max_cycles']} cycles left out")
    effects_text = "; ".join(f"{k}: " + ", ".join(f"{p} = {v:g}" for p, v in vals.items())
                             for k, vals in doc["effects"].items()) or "none"
    emit_compact([{"folder": str(output), "tests": doc["tests"], "model": doc["model"]["label"],
                   "effects": effects_text, "noise_sd": noise, "seed": seed, "curves": doc["curves"]}], fmt,
                 "synthetic measurements")


@click.command("effects")
@click.option("--level", type=click.Choice(["regression", "dem"]), help="only the effects of this level")
@click.option("--format", "fmt", type=FORMATS, default="table", show_default=True)
def effects_cmd(level, fmt):
    """The effect registry: every effect's name, level, parameters (0 = absent), how it enters the model
    and its physics."""
    from ..effects import REGISTRY

    rows = [e.describe() for e in REGISTRY.values() if level is None or e.level == level]
    if fmt == "table":
        rows = [{k: r[k] for k in ("effect", "level", "enters", "parameters")} for r in rows]
    emit_compact(rows, fmt, "effects")


COMMANDS = (compare_cmd, diagnose_cmd, synth_cmd, effects_cmd)


def _csr_measurements(measurements, kind, columns, units):
    """The measurements if they are CSR–N points (all of them), None if none is; mixing is an error."""
    from .. import measurements as M

    meas = guard(M.load, list(measurements), kind=kind, columns=list(columns), units=list(units))
    if meas.csr.empty:
        return None
    if not meas.tests.empty or meas.backbones:
        raise bad_input("MEASUREMENTS: CSR–N points together with other kinds; compare them separately")
    criteria = sorted(set(meas.csr["criterion"]))
    types = sorted(set(meas.csr["test_type"]))
    if len(criteria) > 1 or len(types) > 1:
        raise bad_input(f"MEASUREMENTS: CSR–N points of several criteria or test types "
                        f"({', '.join(criteria + types)}); compare one at a time")
    return meas


def _csr_compare(model_spec, meas, density, per_test, fmt, out, censored="exclude"):
    """CSR–N points against the law fitted to the stress-controlled DEM runs of MODEL."""
    from ..analysis import csr

    criterion = meas.csr["criterion"].iloc[0]
    test_type = meas.csr["test_type"].iloc[0]
    dem, notes = guard(csr.dem_points, model_spec, criterion)
    kept = dem.loc[dem["test_type"] == test_type].reset_index(drop=True)
    if kept.empty:
        raise bad_input(f"MODEL {model_spec}: no {test_type} runs for the {test_type} measurements")
    levels = sorted(set(kept["criterion"]))
    if len(levels) > 1:
        raise bad_input(f"MODEL {model_spec}: its runs count N to different levels ({'; '.join(levels)}); give runs "
                        f"of one criterion level")
    for n in notes:
        note(n)
    dem_p0 = kept["p0_kPa"].to_numpy(dtype=float)
    far = [p for p in sorted(set(meas.csr["p0_kPa"])) if not any(abs(p / q - 1.0) <= 0.1 for q in dem_p0)]
    if far:
        note(f"measured tests at p0 = {', '.join(f'{p:g}' for p in far)} kPa, the DEM runs at "
             f"{', '.join(f'{q:.0f}' for q in sorted(set(dem_p0.round())))} kPa: the law has no pressure term")
    law = guard(csr.fit_law, kept, None if density == "none" else density, censored)
    res = guard(csr.compare_points, law, meas.csr)
    series = csr.DENSITY_COLUMN.get(density) or ("e0" if res["e0"].notna().all() else None)
    table = csr.summary(res, series)  # per density series, with --density none too
    how = ("left out" if censored == "exclude" else "in the fit as lower bounds (Tobit)")
    click.echo(f"model: {len(kept)} DEM runs, {law.n} fitted ({law.censored} not reaching the criterion, {how}): "
               f"{law.equation()}, {'rms' if censored == 'exclude' else 'sigma'} of ln N about it {law.rmse:.3f}, "
               f"CSR = a N^-b with b = {law.b:.3f}; criterion: {kept['criterion'].iloc[0]}", err=True)
    overall = table.iloc[0]
    click.echo(f"measured against model: ln(N_measured / N_model) bias {overall['bias_ln']:+.3f}, rms "
               f"{overall['rms_ln']:.3f} (a factor {overall['factor']:.2f}) over {int(overall['n'])} tests", err=True)
    if out is not None:
        from ..analysis.plots import csr_figure

        figures_note(csr_figure(law, kept, res, out))
    emit_compact(records(res if per_test else table), fmt,
                 "CSR–N: measured against the DEM law" + (", per test" if per_test else ""))


def register(group: click.Group) -> None:
    """Add compare, diagnose, synth and effects to the ``liqdem`` group."""
    for cmd in COMMANDS:
        group.add_command(cmd)
