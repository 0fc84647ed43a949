"""Fitting the DEM model to measurements: the residuals and their criteria, and the calibration's
steps of bounded nonlinear least squares.

**Residuals** (:func:`residuals`): the error of each observable, ln(measured / model) or a
difference, divided by the observable's scale sigma into a weighted residual (the scales from the
model's own ensemble of specimens where it has several, :func:`ensemble_sigma`); a DEM test that has
not liquefied when its cycles are over gives its cycle count as a lower bound of N_U (counted,
marked censored). :func:`criteria`: the rms error, AIC and BIC (Gaussian likelihood of the
weighted residuals, as statsmodels' OLS).

**calibrate** (:func:`calibrate`): steps of bounded nonlinear least squares
(``scipy.optimize.least_squares``, trust region, forward-difference Jacobian of real DEM runs) on
the weighted residuals. The paper's heuristic (:func:`paper_steps`): E and friction to the backbone
and the first cycle, then eta_r to N_U (repeated ``rounds`` times), then each added effect's
parameters together with those. Each step reports the rms error, AIC and BIC before and after.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ..config import Config
from .evaluator import Evaluator
from .plan import SIGMA, CalibrationError, Settings, knob, measured_observables, plan_of, transform, transform_rows


def residuals(measured: pd.DataFrame, model: pd.DataFrame, sigma: dict | None = None) -> pd.DataFrame:
    """Measured against model, row by row: error (ln ratio or difference) and the weighted residual."""
    sig = {k: v[1] for k, v in SIGMA.items()} | dict(sigma or {})
    t = measured.merge(model, on=["test_id", "observable", "x"], how="inner")
    err = np.empty(len(t))
    for obs in t["observable"].unique():
        sel = (t["observable"] == obs).to_numpy()
        err[sel] = transform(obs, t.loc[sel, "measured"]) - transform(obs, t.loc[sel, "model"])
    if "censored" in t:
        # a DEM test that has not liquefied when its cycles were over gives a lower bound of N_U: below the
        # measured N_U (a cycle cap under it) it says nothing, so it adds no error
        blind = (t["observable"] == "N_U").to_numpy() & t["censored"].fillna(False).astype(bool).to_numpy() & \
            (t["model"].to_numpy(float) <= t["measured"].to_numpy(float))
        err[blind] = 0.0
    t["error"] = err
    t["sigma"] = t["observable"].map(sig).astype(float)
    t["weighted"] = t["error"] / t["sigma"]
    return t


# the smallest scale an ensemble may give an observable's residual (in ln, or its own unit)
SIGMA_FLOOR = 0.01


def ensemble_sigma(model: pd.DataFrame, specimens: int) -> dict[str, float]:
    """Residual scales from the model's own ensemble (``model``: rows of :meth:`Evaluator.observe`
    with their ``spread``): per observable, the specimen-to-specimen standard deviation pooled over
    the tests, sqrt(mean spread^2), times sqrt(1 + 1/k). That is the scatter of the error of one
    measured specimen against the mean of k model specimens, when the measured specimens scatter
    as the model's do. Observables with no spread (one specimen) are left out; none is below
    SIGMA_FLOOR."""
    if specimens < 2 or "spread" not in model:
        return {}
    out = {}
    for obs, g in model.groupby("observable"):
        s2 = g["spread"].to_numpy(float) ** 2
        s2 = s2[np.isfinite(s2)]
        if s2.size:
            out[str(obs)] = max(float(np.sqrt(s2.mean()) * math.sqrt(1.0 + 1.0 / specimens)), SIGMA_FLOOR)
    return out


def noise_floor(files, calibration: str | Path, truth: dict, root: str | Path, executor=None) -> float:
    """The weighted rms error that the truth (knob -> value on the default model) leaves at the measured
    tests of ``files``, run on a calibration's specimens and with its residual scales: the noise
    that no model can go below. The DEM runs go into ``root``."""
    from .. import measurements as M
    from ..store import RunDir

    doc = RunDir(calibration).read()["calibration"]
    meas = M.load(files)
    settings = Settings(**doc["settings"])
    plan, _ = plan_of(meas, settings, 100.0)
    ev = Evaluator(root, Config().to_dict(), settings, plan, executor=executor)
    r = residuals(measured_observables(meas, plan), ev.observe(truth), doc["sigma"])
    return criteria(r["weighted"], 0)["rms"]


def criteria(weighted, k: int) -> dict:
    """rms of the weighted residuals, SSR, AIC and BIC (Gaussian likelihood with its scale fitted, as
    statsmodels' OLS: -2 ln L = n (ln(2 pi SSR / n) + 1)) for ``k`` fitted parameters."""
    w = np.asarray(weighted, dtype=float)
    n = len(w)
    ssr = float(np.sum(w**2))
    m2ll = n * (math.log(2 * math.pi * max(ssr, 1e-300) / n) + 1.0) if n else math.nan
    return {"n": n, "rms": math.sqrt(ssr / n) if n else math.nan, "SSR": ssr,
            "AIC": m2ll + 2 * k, "BIC": m2ll + k * math.log(n) if n else math.nan}


def summary_by_observable(res: pd.DataFrame) -> pd.DataFrame:
    """Per observable: tests, bias and rms of the error, rms of the weighted residual."""
    rows = []
    for obs, g in res.groupby("observable", sort=False):
        rows.append({"observable": obs, "n": len(g), "kind": SIGMA[obs][0], "bias": float(g["error"].mean()),
                     "rms": float(np.sqrt(np.mean(g["error"] ** 2))),
                     "rms_weighted": float(np.sqrt(np.mean(g["weighted"] ** 2)))})
    return pd.DataFrame(rows, columns=["observable", "n", "kind", "bias", "rms", "rms_weighted"])


@dataclass
class Step:
    name: str
    knobs: list[str]
    observables: list[str]


def paper_steps(available: set[str], added: list[str], rounds: int = 1) -> tuple[list[Step], list[str]]:
    """The paper's heuristic over the observables the measurements have: E and friction to the
    backbone and the first cycle, then eta_r to N_U (``rounds`` times), then the added knobs with
    the own ones to everything."""
    notes = []
    stiff = [o for o in ("q_backbone_kPa", "q_max_1_kPa", "secant_1_MPa") if o in available]
    steps = []
    for r in range(rounds):
        tag = f" (round {r + 1})" if rounds > 1 else ""
        if stiff:
            steps.append(Step(f"E, friction to {', '.join(stiff)}{tag}", ["E", "friction"], stiff))
        if "N_U" in available:
            steps.append(Step(f"eta_r to N_U{tag}", ["eta_r"], ["N_U"]))
    if not stiff:
        notes.append("no backbone and no first-cycle q_max or stiffness in the measurements: E and friction stay "
                     "as given")
    if "N_U" not in available:
        notes.append("no N_U in the measurements: eta_r stays as given")
    if added:
        own = [k for k, ok in (("E", bool(stiff)), ("friction", bool(stiff)), ("eta_r", "N_U" in available)) if ok]
        steps.append(Step(f"+ {', '.join(added)} (with {', '.join(own) or 'nothing else'})", [*added, *own],
                          sorted(available, key=list(SIGMA).index)))
    return steps, notes


@dataclass
class Calibration:
    values: dict[str, float]
    steps: pd.DataFrame
    residuals: pd.DataFrame  # every observable at the fitted values
    start: pd.DataFrame  # every observable at the start values
    sigma: dict[str, float]  # the residual scales used (given, else from the ensemble, else SIGMA's)
    covariance: dict  # {"knobs": [...], "matrix": [[...]]} of the fitted knobs (combine_covariances)


def combine_covariances(blocks: list[tuple[list[str], np.ndarray]]) -> dict:
    """The covariance of every knob fitted, from the steps' own (knobs, matrix in the knobs' units), in
    their order: a knob fitted again takes its later step's row and column, and knobs of different
    steps are taken as uncorrelated (each step holds the others fixed). NaN where a step had no
    standard error."""
    names: list[str] = []
    for knobs, _ in blocks:
        names += [n for n in knobs if n not in names]
    at = {n: i for i, n in enumerate(names)}
    out = np.zeros((len(names), len(names)))
    for knobs, m in blocks:
        idx = [at[n] for n in knobs]
        out[idx, :] = 0.0
        out[:, idx] = 0.0
        out[np.ix_(idx, idx)] = np.asarray(m, float)
    return {"knobs": names, "matrix": out.tolist()}


def _fit_step(ev: Evaluator, measured: pd.DataFrame, values: dict, step: Step, sigma, max_evals: int,
              k_before: int, k_after: int):
    """One step; ``k_before``/``k_after``: the distinct knobs fitted before it and once it is done."""
    from scipy.optimize import least_squares

    knobs = [knob(n) for n in step.knobs]
    origin = {k.name: values[k.name] for k in knobs}
    for k in knobs:
        if k.log and not origin[k.name] > 0:
            raise CalibrationError(f"knob {k.name} = {origin[k.name]:g}: a ln-fitted knob needs a start > 0")
    sel = measured.loc[measured["observable"].isin(step.observables)].reset_index(drop=True)
    if sel.empty:
        raise CalibrationError(f"step {step.name}: the measurements have none of {', '.join(step.observables)}")
    lo = np.array([k.to_x(k.lo, origin[k.name]) if not (k.log and k.lo <= 0) else -np.inf for k in knobs])
    hi = np.array([k.to_x(k.hi, origin[k.name]) for k in knobs])
    lo = np.minimum(lo, -1e-9)
    hi = np.maximum(hi, 1e-9)
    cache: dict[tuple, np.ndarray] = {}

    def vals(x) -> dict:
        v = dict(values)
        for k, xi in zip(knobs, x, strict=True):
            v[k.name] = float(min(max(k.from_x(float(xi), origin[k.name]), k.lo), k.hi))
        return v

    tests = set(sel["test_id"])  # an evaluation runs only the tests of the step's observables

    def weighted(obs: pd.DataFrame) -> np.ndarray:
        r = residuals(sel, obs, sigma)
        r = sel[["test_id", "observable", "x"]].merge(r, on=["test_id", "observable", "x"], how="left")
        return r["weighted"].to_numpy(float)

    def resid_many(xs, purposes) -> list[np.ndarray]:
        keys = [tuple(np.round(np.asarray(x, float), 12)) for x in xs]
        todo = {}
        for key, x, purpose in zip(keys, xs, purposes, strict=True):
            if key not in cache and key not in todo:
                todo[key] = (vals(x), purpose)
        for key, obs in zip(todo, ev.observe_many(list(todo.values()), tests), strict=True):
            cache[key] = weighted(obs)
        return [cache[key] for key in keys]

    def resid(x, purpose="point") -> np.ndarray:
        return resid_many([x], [purpose])[0]

    def jac(x, *_):
        f0 = resid(x)
        points, steps = [], []
        for j in range(len(knobs)):
            xh = np.array(x, float)
            h = 1.0 if xh[j] + 1.0 <= hi[j] else -1.0
            xh[j] += h
            points.append(xh)
            steps.append(h)
        # the knobs' points together: all their runs on the executor at once
        shifted = resid_many(points, [f"jacobian {k.name}" for k in knobs])
        J = np.empty((len(f0), len(knobs)))
        for j in range(len(knobs)):
            J[:, j] = (shifted[j] - f0) / steps[j]
        return J

    x0 = np.zeros(len(knobs))
    evaluations0 = ev.evaluations
    before = criteria(resid(x0), k_before)
    sol = least_squares(resid, x0, jac=jac, bounds=(lo, hi), method="trf", x_scale=1.0, xtol=2e-2, ftol=1e-3,
                        max_nfev=max_evals)
    after = criteria(resid(sol.x), k_after)
    new = vals(sol.x)
    # the knobs' covariance in the optimiser's units: the least-squares part, and the model specimens'
    nan = np.full((len(knobs), len(knobs)), np.nan)
    cov_fit, cov_spec = nan, nan
    try:
        J = jac(sol.x)
        cov_fit = np.linalg.inv(J.T @ J) * after["SSR"] / max(after["n"] - len(knobs), 1)
        if ev.settings.specimens > 1:
            frames = ev.observe_specimens(new, tests)
            # a row that is a cycle cap for any specimen (its residual a bound, blanked or not) or missing
            # for one says nothing of the specimens' scatter: left out
            capped = np.zeros(len(sel), bool)
            for o in frames:
                c = sel[["test_id", "observable", "x"]].merge(o, on=["test_id", "observable", "x"], how="left")
                capped |= c["censored"].fillna(True).astype(bool).to_numpy()
            cov_spec = specimen_covariance(J, [weighted(o) for o in frames], exclude=capped)
    except np.linalg.LinAlgError:
        pass
    unit = np.outer(*[np.array([k.step for k in knobs])] * 2)  # to the knobs' own units (ln for a ln-fitted one)
    cov_fit, cov_spec = cov_fit * unit, cov_spec * unit
    total = cov_fit + np.nan_to_num(cov_spec) if ev.settings.specimens > 1 else cov_fit

    def se(m) -> list[float]:
        return [float(math.sqrt(max(v, 0.0))) if np.isfinite(v) else math.nan for v in np.diag(m)]

    row = {"step": step.name, "knobs": ", ".join(step.knobs), "observables": ", ".join(step.observables),
           "n": after["n"], "rms_before": before["rms"], "rms_after": after["rms"], "AIC_before": before["AIC"],
           "AIC_after": after["AIC"], "BIC_before": before["BIC"], "BIC_after": after["BIC"],
           "evaluations": ev.evaluations - evaluations0, "nfev": int(sol.nfev), "status": sol.message,
           "values": ", ".join(f"{k.name} = {_fmt(new[k.name])}" + _uncertainty(k, *v)
                               for k, *v in zip(knobs, se(total), se(cov_fit), se(cov_spec), strict=True)),
           **{col: ", ".join(_fmt(v) for v in se(m))
              for col, m in (("se", total), ("se_fit", cov_fit), ("se_specimens", cov_spec))}}
    return new, row, total


def specimen_covariance(J: np.ndarray, per_specimen: list[np.ndarray], exclude=None) -> np.ndarray:
    """Covariance of the fitted knobs (in the optimiser's units) from which specimens the model ran on.

    ``per_specimen``: the weighted residuals at the fit with each of the model's k specimens alone
    (the same seeds in every test). The ensemble's mean residual is their mean (of ln, for the ln
    observables), so its covariance over draws of k specimens is D D^T / (k (k - 1)), D the
    specimens' deviations from the mean: the points of one test, and the tests sharing a seed,
    covary as the specimens make them. Linearised at the fit, the knobs move by -J^+ (r - r_fit), so
    their covariance is J^+ C J^+^T. With common random numbers the Jacobian holds no specimen
    noise, but the minimum does: this is that part, which the fit's own standard error (from the
    residuals' size, taken as independent) does not hold. ``exclude``: rows left out of D (a cycle
    cap); a row missing (NaN) for any specimen is left out too."""
    R = np.column_stack(per_specimen).astype(float)
    k = R.shape[1]
    if k < 2:
        raise ValueError("a specimen covariance needs two specimens or more")
    D = R - R.mean(axis=1, keepdims=True)
    out = ~np.all(np.isfinite(R), axis=1)
    if exclude is not None:
        out |= np.asarray(exclude, bool)
    D[out] = 0.0
    P = np.linalg.pinv(J)
    return P @ (D @ D.T / (k * (k - 1))) @ P.T


def _uncertainty(k, total: float, se: float, se_spec: float) -> str:
    """The interval text of a fitted knob: its standard error, and where the model has several specimens
    the total with the fit's and the specimens' parts."""
    ln = " in ln" if k.log else ""
    if not np.isfinite(se):
        return ""
    if not np.isfinite(se_spec):
        return f" (± {_fmt(se)}{ln})"
    return f" (± {_fmt(total)}{ln}: fit {_fmt(se)}, specimens {_fmt(se_spec)})"


def prediction_intervals(ev: Evaluator, values: dict, covariance: dict, purpose: str = "compare",
                         level: float = 0.95) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The model's observables at ``values`` and their intervals from the fitted knobs' ``covariance``
    (:func:`combine_covariances`' record): each knob is moved by its finite-difference step on the
    same specimens (one evaluation per knob, all on the executor at once), the gradient g of each
    observable (in ln for the ln-ratio observables) is taken from the differences, and its standard
    error is sqrt(g C g^T) (the delta method). Returns (the observation at ``values``, one row per
    test, observable and x with ``se_model``, ``model_lo`` and ``model_hi`` at ``level``). A DEM test
    that had not liquefied gives a lower bound of N_U, with no interval."""
    from scipy.stats import norm

    names = list(covariance["knobs"])
    C = np.asarray(covariance["matrix"], float).reshape(len(names), len(names))
    points, steps = [(dict(values), purpose)], []
    for n in names:
        k = knob(n)
        shifted = dict(values)
        shifted[n], sign = k.stepped(values[n])
        points.append((shifted, f"interval {n}"))
        steps.append(sign * k.step)  # in the knob's own units, as C
    frames = ev.observe_many(points)
    base = frames[0]
    keys = ["test_id", "observable", "x"]
    G = np.empty((len(base), len(names)))
    t0 = transform_rows(base["observable"], base["model"])
    for j, f in enumerate(frames[1:]):
        m = base[keys].merge(f[keys + ["model"]], on=keys, how="left")["model"]
        G[:, j] = (transform_rows(base["observable"], m) - t0) / steps[j]
    se = np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", G, C, G), 0.0))
    z = float(norm.ppf(0.5 + level / 2))
    ln = np.array([SIGMA[o][0] == "ln ratio" for o in base["observable"]])
    a = np.where(ln, base["model"] * np.exp(-z * se), base["model"] - z * se)
    b = np.where(ln, base["model"] * np.exp(z * se), base["model"] + z * se)
    lo, hi = np.minimum(a, b), np.maximum(a, b)  # an extension's q < 0: its ln is of the magnitude
    cens = base["censored"].fillna(False).astype(bool).to_numpy()
    out = base[keys].assign(se_model=np.where(cens, np.nan, se), model_lo=np.where(cens, np.nan, lo),
                            model_hi=np.where(cens, np.nan, hi))
    return base, out


def _fmt(v: float) -> str:
    return f"{v:.4g}"


def calibrate(ev: Evaluator, measured: pd.DataFrame, values: dict, steps: list[Step], sigma=None,
              max_evals: int = 12, on_step=None) -> Calibration:
    """Run the steps in turn from ``values`` (see the module text); ``on_step(row)`` after each. A step's
    ``evaluations`` are the points it ran every test at (its Jacobians and standard errors included),
    ``nfev`` the least-squares function evaluations that ``max_evals`` bounds."""
    for step in steps:
        missing = [n for n in step.knobs if n not in values]
        if missing:
            raise CalibrationError(f"step {step.name}: no start value for {', '.join(missing)}")
    rows = []
    fitted: set[str] = set()
    start_obs = ev.observe(values, "start")  # the same runs as the first step's start
    # with several specimens per test the residuals are scaled by the ensemble's own scatter, taken
    # once at the start and kept (a scale that moved with the knobs would move the minimum); a scale
    # given (--sigma) stays
    sigma = ensemble_sigma(start_obs, ev.settings.specimens) | dict(sigma or {})
    start = residuals(measured, start_obs, sigma)
    blocks = []
    for step in steps:
        values, row, cov = _fit_step(ev, measured, values, step, sigma, max_evals, len(fitted),
                                     len(fitted | set(step.knobs)))
        fitted |= set(step.knobs)
        rows.append(row)
        blocks.append((step.knobs, cov))
        if on_step:
            on_step(row)
    final = residuals(measured, ev.observe(values, "final"), sigma)
    return Calibration(values, pd.DataFrame(rows), final, start,
                       {k: v[1] for k, v in SIGMA.items()} | dict(sigma or {}), combine_covariances(blocks))
