"""``liqdem calibrate`` and the DEM level of ``compare``, ``diagnose`` and ``synth``: the grain-scale
model fitted to measurements by real DEM runs (thin click commands over :mod:`liqdem.calibration`).

A calibration folder (``-o DIR``) holds ``run.toml`` (kind ``calibrate``: the inputs, the settings,
the steps, the fitted knobs and the cost), ``calibrated.toml`` (the fitted model as a liqdem
configuration: ``liqdem cyclic --config DIR/calibrated.toml``), ``steps.csv``, ``residuals.csv``,
``evaluations.csv`` (every DEM run evaluated, with its observables and cost) and ``runs/`` (the DEM
runs). Given as MODEL to ``liqdem compare`` or ``liqdem diagnose`` it is the DEM model: its knobs
are run at the measurements' tests with its settings and specimens (new runs go into its
``runs/``, their rows are added to its ``evaluations.csv``). The summary (stderr, ``run.toml``)
gives the weighted rms, AIC and BIC over every observable at the start and at the fitted values;
``steps.csv`` those of each step over the step's observables. Tables go to stdout, progress and
verdicts to stderr; bad input: one ``error:`` line, exit 2, nothing written.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict
from pathlib import Path

import click

from ..config import from_dict
from .common import FORMATS, bad_input, emit_compact, executor_of, executor_options, guard, note, records

SETTING_OPTIONS = (  # option, Settings field, type, help
    ("--particles", "particles", int, "particles per specimen"),
    ("--specimens", "specimens", int, "specimens (seeds) per test; observables are their mean"),
    ("--seed", "seed", int, "first specimen seed"),
    ("--rate-factor", "rate_factor", float, "loading rate as a multiple of the configuration's"),
    ("--max-cycles", "max_cycles", int, "cycle cap of a DEM cyclic test"),
    ("--cycles-factor", "cycles_factor", float, "a cyclic test runs to this multiple of the measured N_U"),
    ("--void-ratio-tolerance", "void_ratio_tolerance", float, "accepted |e - target| of the specimens"),
)


def _settings_options(fn):
    from ..calibration import Settings

    d = Settings()
    real = {"particles": "3000", "rate_factor": "3.0"}  # builtin:converge-100kPa's (the default verdict)
    for opt, name, typ, text in reversed(SETTING_OPTIONS):
        default = f"{getattr(d, name)!r}" if name not in real else \
            f"{real[name]} (builtin:converge-100kPa) for measurements liqdem did not make, else {getattr(d, name)!r}"
        fn = click.option(opt, name, type=typ, default=None, help=f"{text} [{default}]")(fn)
    return fn


def _settings(given: dict, start: dict | None = None):
    from ..calibration import Settings

    vals = dict(start or {})
    vals.update({k: v for k, v in given.items() if v is not None})
    return guard(Settings(**vals).check)


def _converged(path, settings: dict) -> dict | None:
    """The verdict of ``--converged DIR``: its study's condition, the particles and the loading frequency
    it chose (which take the place of --particles and --rate-factor); None without the option."""
    if not path:
        return None
    from .. import convergence as CV

    given = [opt for opt, name in (("--particles", "particles"), ("--rate-factor", "rate_factor"))
             if settings.get(name) is not None]
    if given:
        raise bad_input(f"--converged {path} and {' and '.join(given)}: the study sets them; give one or the other")
    doc = guard(CV.read_verdict, path)
    study = str(path) if CV.is_builtin(path) else str(Path(path).resolve())
    return {"study": study, "condition": doc["condition"], "reference": doc["reference"],
            "particles": int(doc["converged"]["particles"]), "frequency_Hz": CV.verdict_frequency(doc)}


def _default_converged(measurements, converged, start, settings: dict):
    """``--converged`` as given, or its default: the built-in convergence study's verdict for
    measurements liqdem did not make, when neither --particles nor --rate-factor (nor --start, whose
    settings are taken over) is given. Measurements made by ``liqdem synth`` (a truth.toml beside
    them) keep the default settings: their own specimens are of the size they were made with."""
    from .. import convergence as CV

    if converged or start or any(settings.get(k) is not None for k in ("particles", "rate_factor")):
        return converged
    if any(not str(m).startswith("builtin:") and (Path(m).parent / "truth.toml").exists() for m in measurements):
        return None
    return CV.DEFAULT_VERDICT


def _with_verdict(sets, verdict: dict | None, cfg):
    """The settings with a converge verdict's particles and rate (its frequency over the model's)."""
    if verdict is None:
        return sets
    from dataclasses import replace

    verdict["rate_factor"] = verdict["frequency_Hz"] / cfg.cyclic.frequency_Hz
    return guard(replace(sets, particles=verdict["particles"], rate_factor=verdict["rate_factor"]).check)


def _sigma(items) -> dict:
    from ..calibration import SIGMA

    out = {}
    for item in items:
        for part in str(item).split(","):
            k, eq, v = part.partition("=")
            k = k.strip()
            if not eq or k not in SIGMA:
                raise bad_input(f"--sigma {part}: expected OBSERVABLE=VALUE with OBSERVABLE one of {', '.join(SIGMA)}")
            try:
                val = float(v)
            except ValueError:
                raise bad_input(f"--sigma {part}: {v!r} is not a number") from None
            if not val > 0:
                raise bad_input(f"--sigma {part}: must be > 0")
            out[k] = val
    return out


def _measurements(measurements, kind, columns, units):
    from .. import measurements as M

    if not measurements:
        raise bad_input("MEASUREMENTS: give at least one measurement file")
    return guard(M.load, list(measurements), kind=kind, columns=list(columns), units=list(units))


def is_calibration(spec) -> bool:
    p = Path(str(spec))
    if not (p.is_dir() and (p / "run.toml").exists()):
        return False
    from ..store import RunDir

    try:
        return RunDir(p).read().get("kind") == "calibrate"
    except Exception:  # an unreadable run.toml is the regular loader's error to report
        return False


def _open_calibration(path):
    """(base config dict, values, settings, fitted knobs, sigma, doc) of a complete calibration folder."""
    from ..store import RunDir

    doc = RunDir(path).read()
    if doc.get("status") != "complete":
        raise bad_input(f"MODEL {path}: a calibration that is {doc.get('status')}, not complete (re-run its command to "
                        f"finish it)")
    cal = doc["calibration"]
    return cal["base"], {k: float(v) for k, v in cal["values"].items()}, cal["settings"], cal["fitted"], \
        cal.get("sigma", {}), doc


def _run(fn, *args, **kwargs):
    """A call that runs the DEM: bad input exits 2, a DEM run that failed (diverged, no specimen) exits 1."""
    from ..calibration import RunFailed
    from ..executor import is_broken
    from .common import RunFailed as Failed

    try:
        return guard(fn, *args, **kwargs)
    except RunFailed as exc:
        raise Failed(str(exc)) from None
    except Exception as exc:
        if is_broken(exc):  # a worker process died (killed, out of memory): the runs it finished are kept
            raise Failed(f"a worker process died ({exc}); run the command again to go on") from None
        raise


def _echo(line: str) -> None:
    click.echo(line, err=True)


def _cost_line(cost: dict) -> str:
    return (f"cost: {cost['dem_runs']} DEM runs, {cost['wall_s']:.0f} s, {cost['particle_steps'] / 1e6:.1f} M "
            f"particle-steps (and {cost['reused_runs']} runs read back, done before)")


@click.command("calibrate")
@click.argument("measurements", nargs=-1, metavar="MEASUREMENTS...")
@click.option("-o", "--output", required=True, type=click.Path(), help="calibration folder (resumed when re-run)")
@click.option("--config", "config_path", type=click.Path(), help="the model to start from (a liqdem TOML)")
@click.option("--set", "sets", multiple=True, metavar="SECTION.KEY=VALUE", help="override a configuration key")
@click.option("--start", type=click.Path(), help="start from a calibration folder: its fitted model, settings and "
                                                 "specimens")
@click.option("--with", "with_effects", multiple=True, metavar="EFFECT[:param=start]",
              help="add a DEM-level effect and fit its parameter (from its absent value, or the start given)")
@click.option("--knobs", metavar="KNOB,...", help="fit these knobs in one step instead of the paper's steps "
                                                  "(E, friction, eta_r, EFFECT.PARAM)")
@click.option("--rounds", type=int, default=1, show_default=True, help="repeats of the paper's two steps")
@click.option("--max-evals", type=int, default=12, show_default=True,
              help="least-squares function evaluations per step (scipy max_nfev; each Jacobian adds one per knob; "
                   "an evaluation runs every test)")
@click.option("--sigma", multiple=True, metavar="OBS=VALUE,...", help="scale of an observable's residual")
@_settings_options
@click.option("--converged", type=click.Path(), metavar="DIR",
              help="the specimen size and loading rate of a liqdem converge study (its folder or converged.toml, "
                   "or builtin:converge-100kPa), in place of --particles and --rate-factor; recorded with the "
                   "calibration [builtin:converge-100kPa for measurements liqdem did not make, when neither "
                   "--particles nor --rate-factor is given]")
@click.option("--density", type=click.Choice(["e0", "Dr"]), default="e0", show_default=True,
              help="CSR–N points: each specimen at the point's void ratio e0 (one to one, the paper's reading) or "
                   "at the void ratio of its relative density Dr_pct between the DEM packing's own limits "
                   "(liqdem sample --limits; computed once per size and pressure, and cached)")
@click.option("--kind", type=click.Choice(["wohler", "cyclic", "monotonic", "csr"]),
              help="kind of every measurement file [from its columns]")
@click.option("--columns", multiple=True, metavar="NAME=THEIRS,...", help="as for liqdem compare")
@click.option("--units", multiple=True, metavar="NAME=UNIT,...", help="as for liqdem compare")
@click.option("--force", is_flag=True, help="replace a calibration folder")
@click.option("-q", "--quiet", is_flag=True, help="no line per DEM run")
@executor_options
@click.option("--format", "fmt", type=FORMATS, default="table", show_default=True)
def calibrate_cmd(measurements, output, config_path, sets, start, with_effects, knobs, rounds, max_evals, sigma,
                  converged, density, kind, columns, units, force, quiet, workers, scheduler, fmt, **settings):
    """Fit DEM parameters to measurements by real DEM runs (scipy least squares).

    Every measured test is run in the DEM at its condition (smaller specimens and faster loading
    allowed: --particles, --rate-factor); the knobs move to lower the weighted residuals of N_U, the
    first cycle's q_max, asymmetry and secant stiffness, and the monotonic backbone. The paper's two
    steps: E and friction to the backbone and first cycle, then eta_r to N_U; --with EFFECT then fits
    an added effect's parameter with them. Prints the error, AIC and BIC before and after each step
    and the cost. Re-running the command resumes: runs done are read back.
    """
    from .. import calibration as K
    from ..config import load, parse_set
    from ..effects import parse_spec, values_in
    from ..store import plain, write_atomic, write_csv

    if rounds < 1:
        raise bad_input(f"--rounds {rounds}: must be >= 1")
    if knobs and rounds != 1:
        raise bad_input(f"--rounds {rounds}: repeats the paper's steps; --knobs fits its knobs in one step")
    if max_evals < 1:
        raise bad_input(f"--max-evals {max_evals}: must be >= 1")
    meas = _measurements(measurements, kind, columns, units)
    sig = _sigma(sigma)
    converged_as_given = converged
    converged = _default_converged(measurements, converged, start, settings)
    verdict = _converged(converged, settings)
    start_doc = None
    if start:
        if not is_calibration(start):
            raise bad_input(f"--start {start}: not a calibration folder")
        if config_path or sets:
            raise bad_input("--start takes the model of the calibration folder; --config and --set cannot be given "
                            "with it")
        base, values0, set0, fitted0, sig0, start_doc = _open_calibration(start)
        cfg = guard(from_dict, K.apply(base, values0))
        sets_done = _settings(settings, set0)
        sig = sig0 | sig
    else:
        cfg = guard(load, config_path, guard(parse_set, sets))
        base = cfg.to_dict()
        sets_done = _settings(settings)
        values0 = {}
    sets_done = _with_verdict(sets_done, verdict, cfg)
    added, starts = [], {}
    for spec in with_effects:
        eff, vals = guard(parse_spec, spec, "--with", False)
        if eff.level != "dem":
            raise bad_input(f"--with {spec}: {eff.name} is a {eff.level}-level effect; calibrate adds DEM-level "
                            f"effects (liqdem effects --level dem)")
        kn = guard(K.knob, eff.name)
        given = ":" in spec
        if not given and not eff.is_absent(values_in(eff.name, cfg)):
            raise bad_input(f"--with {eff.name}: the model has it already (fit it with --knobs {kn.name})")
        if kn.name in added:
            raise bad_input(f"--with {spec}: {eff.name} is given twice")
        added.append(kn.name)
        if given:
            starts[kn.name] = vals[kn.param]
    if knobs:
        # canonical names (EFFECT -> EFFECT.PARAM), each once
        names = list(dict.fromkeys(guard(K.knob, k.strip()).name for k in knobs.split(",") if k.strip()))
        if not names:
            raise bad_input(f"--knobs {knobs!r}: name at least one knob (E, friction, eta_r, EFFECT.PARAM)")
        names += [n for n in added if n not in names]
        steps = [K.Step(f"{', '.join(names)} to everything", names, list(K.SIGMA))]
        step_notes = []
    else:
        steps, step_notes = None, []
    if density == "Dr" and meas.csr.empty:
        raise bad_input("--density Dr: the measurements hold no CSR–N point (it reads their relative density)")
    limits = _csr_limits(meas, density, base, sets_done)
    density_record = _density_record(density, limits)
    plan, plan_notes = guard(K.plan_of, meas, sets_done, cfg.sample.pressure_kPa, limits)
    measured = guard(K.measured_observables, meas, plan, cfg.cyclic.delta_f)
    available = set(measured["observable"])
    if steps is None:
        steps, step_notes = K.paper_steps(available, added, rounds)
    else:
        steps[0].observables = [o for o in steps[0].observables if o in available]
    if not steps:
        raise bad_input("nothing to calibrate: " + "; ".join(step_notes))
    all_knobs = list(dict.fromkeys(n for s in steps for n in s.knobs))
    values = guard(K.values_of, cfg, [K.knob(n) for n in all_knobs])
    values.update({n: v for n, v in values0.items()})
    values.update(starts)
    # what decides the calibration: a re-run resumes only with the same (the model and the measured
    # observables by hash, so that an edited file or another --set, --kind, --columns is caught)
    inputs = {"measurements": [str(m) for m in measurements], "steps": [s.name for s in steps],
              "start": str(start) if start else "", "values0": values, "settings": asdict(sets_done),
              "sigma": sig, "max_evals": max_evals, "model_hash": K.short_hash(base),
              "measured_hash": K.short_hash(measured.to_dict("list")),
              **({"converged": verdict} if verdict else {}), **density_record}
    executor = executor_of(workers, scheduler)  # before anything is written: a bad --scheduler writes nothing
    try:
        run, ev = _open_run(output, force, inputs, base, plan_notes + step_notes + meas.notes, K, sets_done, plan,
                            quiet, cfg, executor)
    except BaseException:
        executor.close()
        raise
    if verdict and not converged_as_given:
        c = verdict.get("condition", {})
        note(f"{sets_done.particles} particles at {sets_done.rate_factor:g} x the paper's rate: the setting the "
             f"built-in convergence study verified for strain-controlled tests at {c.get('pressure_kPa', 100):g} kPa "
             f"and {c.get('strain_pct', 0.1):g} % ({converged}, docs/convergence.md); at other conditions it is "
             f"the best evidence liqdem has, not a verdict. --particles and --rate-factor, or --converged, choose "
             f"another")
    _echo(f"{len(plan)} tests x {sets_done.specimens} specimens of {sets_done.particles} particles, rate x"
          f"{sets_done.rate_factor:g}; steps: " + "; ".join(s.name for s in steps)
          + f"; {executor.workers} worker(s) ({executor.backend})")

    def on_step(row):
        _echo(f"step {row['step']}: weighted rms {row['rms_before']:.3g} -> {row['rms_after']:.3g}, BIC "
              f"{row['BIC_before']:.1f} -> {row['BIC_after']:.1f} ({row['evaluations']} evaluations): "
              f"{row['values']}")

    try:
        cal = _run(K.calibrate, ev, measured, values, steps, sig, max_evals, on_step)
    except BaseException as exc:
        if not isinstance(exc, click.ClickException):
            run.update(status="interrupted", reason=f"{type(exc).__name__}: {exc}")
        else:
            run.update(status="failed", reason=str(exc.message))
        raise
    finally:
        executor.close()
    if sets_done.specimens > 1:
        _echo(f"residual scales from the model's ensemble of {sets_done.specimens} specimens (--sigma where given): "
              + ", ".join(f"{k} {v:.3g}" for k, v in cal.sigma.items() if k in set(cal.start["observable"])))
    fitted = list(dict.fromkeys(n for s in steps for n in s.knobs))
    before = K.criteria(cal.start["weighted"], 0)  # every observable, not only a step's
    after = K.criteria(cal.residuals["weighted"], len(fitted))
    final_cfg = K.apply(base, cal.values)
    write_atomic(Path(output) / "calibrated.toml", __import__("tomli_w").dumps(plain(final_cfg)).encode())
    write_csv(Path(output) / "steps.csv", cal.steps)
    write_csv(Path(output) / "residuals.csv", cal.residuals)
    cost = ev.cost()
    by_obs = K.summary_by_observable(cal.residuals)
    run.finish({"n": after["n"], "rms_before": before["rms"], "rms_after": after["rms"], "BIC_before": before["BIC"],
                "BIC_after": after["BIC"], "AIC_before": before["AIC"], "AIC_after": after["AIC"], **cost},
               calibration={"base": base, "values": cal.values, "settings": asdict(sets_done), "fitted": fitted,
                            "sigma": cal.sigma, "covariance": cal.covariance, "plan": [asdict(t) for t in plan],
                            **({"converged": verdict} if verdict else {}), **density_record},
               by_observable=records(by_obs))
    _echo(f"weighted rms {before['rms']:.3g} -> {after['rms']:.3g} over all {after['n']} observables; AIC "
          f"{before['AIC']:.1f} -> {after['AIC']:.1f}; BIC {before['BIC']:.1f} -> {after['BIC']:.1f} "
          f"({len(fitted)} knobs: {', '.join(fitted)})")
    _echo(_cost_line(cost))
    _echo(f"calibrated model: {Path(output) / 'calibrated.toml'} (liqdem cyclic --config ...); compare or diagnose "
          f"with MODEL {output}")
    rows = records(cal.steps[["step", "n", "rms_before", "rms_after", "AIC_after", "BIC_before", "BIC_after",
                              "evaluations", "values"]])
    emit_compact(rows, fmt, "calibration steps (weighted residuals)")



def _csr_limits(meas, density: str, base: dict, settings) -> dict | None:
    """With ``--density Dr``: the DEM packing's void-ratio limits (``liqdem sample --limits``, cached)
    at the calibration's size, grading and base material, at each p'0 of the CSR–N points; None
    for the one-to-one reading of e0."""
    if density != "Dr" or meas.csr.empty:
        return None
    import numpy as np
    import pandas as pd

    from .. import api

    dr = meas.csr["Dr_pct"] if "Dr_pct" in meas.csr else pd.Series(float("nan"), index=meas.csr.index)
    missing = list(meas.csr.loc[~np.isfinite(dr.astype(float)), "test_id"])
    if missing:  # before any DEM work
        raise bad_input(f"--density Dr: CSR–N point(s) {', '.join(map(str, missing[:5]))} give no Dr_pct; give it, "
                        f"or --density e0")
    out = {}
    for p0 in sorted({round(float(p), 3) for p in meas.csr["p0_kPa"]}):
        d = from_dict(base).to_dict()
        d["sample"].update(particles=settings.particles, pressure_kPa=p0)
        out[p0] = guard(api.packing_limits, from_dict(d), message=note)
    return out


def _density_record(density: str, limits: dict | None) -> dict:
    """What a calibration records of its density reading (nothing for the one-to-one default, so
    that calibrations made before the option resume as they were)."""
    if limits is None:
        return {}
    return {"density": density, "limits": {f"{p0:g}": {"e_min": v["e_min"], "e_max": v["e_max"]}
                                            for p0, v in limits.items()}}


def _open_run(output, force, inputs, base, notes, K, sets_done, plan, quiet, cfg, executor):
    """The calibration folder (a new one, or an interrupted one of the same inputs resumed) and its
    evaluator."""
    from ..store import RunDir, plain

    run = RunDir(output)
    if run.exists() and not force:
        doc = run.read()
        if doc.get("kind") != "calibrate":
            raise bad_input(f"-o {output}: holds a {doc.get('kind')} run; choose another folder or pass --force")
        if doc.get("status") == "complete":
            raise bad_input(f"-o {output}: holds a complete calibration; choose another folder or pass --force")
        if json.dumps(plain(doc.get("inputs", {})), sort_keys=True) != json.dumps(plain(inputs), sort_keys=True):
            raise bad_input(f"-o {output}: holds an interrupted calibration of other inputs; pass --force to replace "
                            "it")
        run.update(status="running")
        _echo(f"resuming the calibration in {output}: DEM runs done before are read back")
    else:
        run = guard(RunDir.create, output, "calibrate", from_dict(base), force=force, extra={"inputs": inputs})
        for stale in ("calibrated.toml", "steps.csv", "residuals.csv", "evaluations.csv"):  # of a replaced one
            (Path(output) / stale).unlink(missing_ok=True)
    for n in notes:
        note(n)
    ev = K.Evaluator(output, base, sets_done, plan, message=None if quiet else (lambda s: _echo(f"  run {s}")),
                     delta_f=cfg.cyclic.delta_f, executor=executor)
    return run, ev

def _at_measurements(model_spec, measurements, kind, columns, units, executor=None, cycles=None):
    """A calibration folder set up to run at other measurements: (values, fitted knobs, sigma, model config,
    measurements, plan, measured observables, evaluator appending to the folder's record). ``cycles``:
    max_cycles and cycles_factor in place of the calibration's (None: its own)."""
    from .. import calibration as K

    base, values, set0, fitted, sig, doc = _open_calibration(model_spec)
    meas = _measurements(measurements, kind, columns, units)
    settings = _settings(cycles or {}, set0)
    limits = _csr_limits(meas, doc["calibration"].get("density", "e0"), base, settings)
    if any(v is not None for v in (cycles or {}).values()):
        note(f"cyclic tests run to {settings.cycles_factor:g} x the measured N, at most {settings.max_cycles} "
             f"cycles (the calibration's: {set0.get('cycles_factor', K.Settings().cycles_factor):g} x, "
             f"{set0.get('max_cycles', K.Settings().max_cycles)})")
    cfg = from_dict(K.apply(base, values))
    plan, notes = guard(K.plan_of, meas, settings, cfg.sample.pressure_kPa, limits)
    for n in (*notes, *meas.notes):
        note(n)
    measured = guard(K.measured_observables, meas, plan, cfg.cyclic.delta_f)
    ev = K.Evaluator(model_spec, base, settings, plan, message=lambda s: _echo(f"  run {s}"),
                     delta_f=cfg.cyclic.delta_f, append=True, executor=executor)
    return values, fitted, sig, cfg, meas, plan, measured, ev


def dem_compare(model_spec, measurements, kind, columns, units, per_test, fmt, figures=None, workers=None,
                scheduler=None, cycles=None, intervals=False) -> None:
    """``liqdem compare CALIBRATION MEASUREMENTS``: the DEM model run at the measured tests; with
    ``intervals`` the 95 % intervals of its observables from the fitted knobs' covariance."""
    from .. import calibration as K

    covariance = None
    if intervals:
        covariance = _open_calibration(model_spec)[-1]["calibration"].get("covariance")
        if not covariance or not covariance.get("knobs"):
            raise bad_input(f"--intervals: the calibration {model_spec} records no covariance of its knobs (it "
                            "was fitted before liqdem recorded one, or fitted none); calibrate again into a new folder")
        if not all(math.isfinite(float(v)) for row in covariance["matrix"] for v in row):
            raise bad_input(f"--intervals: the covariance of {', '.join(covariance['knobs'])} recorded by {model_spec} "
                            f"is not finite (a step could not estimate its standard errors); no interval can be given")
    executor = executor_of(workers, scheduler)
    try:
        values, fitted, sig, cfg, meas, plan, measured, ev = _at_measurements(model_spec, measurements, kind,
                                                                              columns, units, executor, cycles)
        if covariance is None:
            res = K.residuals(measured, _run(ev.observe, values, "compare"), sig)
        else:
            obs, band = _run(K.prediction_intervals, ev, values, covariance)
            res = K.residuals(measured, obs, sig).merge(band, on=["test_id", "observable", "x"], how="left")
    finally:
        executor.close()
    crit = K.criteria(res["weighted"], len(fitted))
    by = K.summary_by_observable(res)
    _echo(f"model: DEM calibration {model_spec} ({', '.join(f'{k} = {v:.4g}' for k, v in values.items())})")
    _echo(f"weighted rms {crit['rms']:.3g} over {crit['n']} observables of {len(plan)} tests; worst: "
          + ", ".join(f"{r.observable} (rms {r.rms:.3g}, bias {r.bias:+.3g})"
                      for r in by.sort_values("rms_weighted", ascending=False).head(2).itertuples()))
    by_p = res.groupby("p0_kPa")["weighted"].apply(lambda w: float((w**2).mean() ** 0.5))
    if len(by_p) > 1:
        _echo("weighted rms by pressure: " + ", ".join(f"{p:g} kPa {v:.3g}" for p, v in by_p.items()))
    cens = res.loc[(res["observable"] == "N_U") & res["censored"].fillna(False).astype(bool)]
    if len(cens):
        note(f"{len(cens)} DEM tests had not liquefied when their cycles were over ({', '.join(cens['test_id'])}): "
             f"their N_U is a lower bound (raise --max-cycles or --cycles-factor of the calibration)")
    _echo(_cost_line(ev.cost()))
    if figures is not None:
        from ..analysis.plots import dem_compare_figure

        paths = dem_compare_figure(res, figures, title=f"DEM calibration {Path(model_spec).name} against "
                                                       f"{', '.join(meas.sources)}")
        if paths:
            _echo(f"figures: {', '.join(str(p) for p in paths)}")
    if covariance is not None:
        _echo(f"intervals: 95 % of each observable from the covariance of {', '.join(covariance['knobs'])} "
              f"(the calibration's, fit and specimens), by the delta method with one evaluation per knob")
        for r in res.loc[res["observable"] == "N_U"].itertuples():
            band = (f"[{r.model_lo:.3g}, {r.model_hi:.3g}]" if math.isfinite(r.model_lo) else "(a lower bound)")
            inside = "inside" if math.isfinite(r.model_lo) and r.model_lo <= r.measured <= r.model_hi else "outside"
            _echo(f"  {r.test_id}: N_U measured {r.measured:.3g}, model {r.model:.3g} {band}"
                  + (f", measured {inside}" if math.isfinite(r.model_lo) else ""))
    if per_test:
        cols = ["test_id", "observable", "x", "p0_kPa", "strain_amp_pct", "measured", "model", "censored", "error",
                "weighted"] + (["se_model", "model_lo", "model_hi"] if covariance is not None else [])
        emit_compact(records(res[cols]), fmt, "DEM model against the measurements, per test")
    else:
        emit_compact(records(by), fmt, "DEM model against the measurements, by observable")


def dem_diagnose(model_spec, measurements, kind, columns, units, alpha, candidates, dose, fmt, workers=None,
                 scheduler=None, cycles=None, robust=False) -> None:
    """``liqdem diagnose CALIBRATION MEASUREMENTS``: finite-difference sensitivities of real runs."""
    from .. import calibration as K

    executor = executor_of(workers, scheduler)
    try:
        values, own, sig, cfg, meas, plan, measured, ev = _at_measurements(model_spec, measurements, kind, columns,
                                                                           units, executor, cycles)
        names = [c.strip() for c in candidates.split(",") if c.strip()] if candidates else None
        cands = guard(K.candidates_of, cfg, names)
        _echo(f"model: DEM calibration {model_spec}; own knobs {', '.join(own)}; candidates "
              f"{', '.join(c.name for c in cands)}; {len(plan)} tests, {1 + len(own) + len(cands)} evaluations; "
              f"{executor.workers} worker(s) ({executor.backend})")
        d = _run(K.diagnose_dem, ev, measured, values, own, cands, dose, alpha, sig, robust)
    finally:
        executor.close()
    for line in d.explanation:
        _echo(line)
    _echo(_cost_line(ev.cost()))
    rows = records(d.table.drop(columns=["log_p"]))
    emit_compact(rows, fmt, f"DEM-level candidate effects (alpha {alpha:g}, Bonferroni: p < {d.threshold:.2g})")


def dem_synth(output, config_path, sets, effect_specs, pressures, strains, cycles, monotonic, seed, noise, force,
              fmt, settings, workers=None, scheduler=None, extension=None) -> None:
    """``liqdem synth --level dem``: measurement files made by DEM runs with hidden effects."""
    from .. import calibration as K
    from ..config import load, parse_set
    from ..effects import parse_spec

    out = Path(output)
    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not force:
        raise bad_input(f"-o {output}: exists and is not an empty folder; pass --force to write into it")
    if cycles < 1:
        raise bad_input(f"--cycles {cycles}: must be >= 1")
    if not 0 <= noise < math.inf:
        raise bad_input(f"--noise {noise:g}: allowed: a finite standard deviation of the "
                        f"noise, >= 0")
    if monotonic is not None and not monotonic > 0:
        raise bad_input(f"--monotonic {monotonic:g}: must be > 0 (the strain of the compression, %)")
    if extension is not None and not extension > 0:
        raise bad_input(f"--extension {extension:g}: must be > 0 (the magnitude of the extension's axial strain, %)")
    cfg = guard(load, config_path, guard(parse_set, sets))
    base = cfg.to_dict()
    sets_done = _settings(settings | {"seed": seed})
    values = {}
    for spec in effect_specs:
        eff, vals = guard(parse_spec, spec, "--effect", True)
        if eff.level != "dem":
            raise bad_input(f"--effect {spec}: {eff.name} is a {eff.level}-level effect; --level dem takes DEM-level "
                            f"effects (liqdem effects --level dem)")
        for p in eff.params:
            values[f"{eff.name}.{p.name}"] = vals[p.name]
    plan = K.synthetic_plan(pressures, strains, cycles, monotonic, extension)
    executor = executor_of(workers, scheduler)
    try:
        ev = K.Evaluator(out / "dem", base, sets_done, plan, message=lambda s: _echo(f"  run {s}"),
                         delta_f=cfg.cyclic.delta_f, executor=executor)
        files = _run(K.synthesize, ev, values, out, noise, seed)
    finally:
        executor.close()
    _echo(f"wrote {', '.join(str(f.name) for f in files)} and truth.toml in {output} (DEM runs in {out / 'dem'})")
    _echo(_cost_line(ev.cost()))
    emit_compact([{"folder": str(output), "tests": len(plan),
                   "effects": ", ".join(f"{k} = {v:g}" for k, v in values.items()) or "none",
                   "particles": sets_done.particles, "seed": seed, "noise": noise}], fmt, "DEM-made measurements")


COMMANDS = (calibrate_cmd,)


def register(group: click.Group) -> None:
    for cmd in COMMANDS:
        group.add_command(cmd)
