"""Which DEM-level effect the model lacks (``liqdem diagnose CALIBRATION``).

At the model's parameters, the sensitivity of every observable to each own knob and to a dose of
each candidate effect the model lacks is measured by finite differences of real runs; the residual
is scored against each candidate by the Lagrange-multiplier test of
:func:`liqdem.analysis.equations.lm_scores`, the own knobs' sensitivities standing for the
re-adjustment of the model's parameters, exactly as at the regression level.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from ..config import Config, from_dict
from .evaluator import Evaluator
from .fit import criteria, residuals
from .plan import CalibrationError, apply, knob, transform_rows


def candidates_of(base_cfg: Config, names=None) -> list:
    """The DEM-level effects a model lacks (all but those it holds at a dose), or those named."""
    from .. import effects as fx

    if names:
        out = [fx.get(n, "--candidates") for n in names]
        bad = [e.name for e in out if e.level != "dem"]
        if bad:
            raise CalibrationError(f"--candidates {', '.join(bad)}: not DEM-level effects")
        return out
    return [e for e in fx.at_level("dem") if e.is_absent(fx.values_in(e.name, base_cfg))]


@dataclass
class DemDiagnosis:
    table: pd.DataFrame
    baseline: dict
    threshold: float
    explanation: list[str]
    residuals: pd.DataFrame


def diagnose_dem(ev: Evaluator, measured: pd.DataFrame, values: dict, own: list[str], candidates: list,
                 dose_fraction: float = 0.5, alpha: float = 0.01, sigma=None, robust: bool = False) -> DemDiagnosis:
    """Rank the candidate effects by the score test on finite-difference sensitivities of real runs;
    ``robust``: the test cluster-robust over the measured tests (each one specimen, whose observables
    share its error: :func:`~liqdem.analysis.equations.cluster_lm`), not over independent observables."""
    from ..analysis.equations import lm_scores
    from ..effects import values_in

    if not 0 < alpha < 1:
        raise CalibrationError(f"--alpha {alpha:g}: allowed > 0 and < 1")
    if not 0 < dose_fraction <= 1:
        raise CalibrationError(f"--dose {dose_fraction:g}: allowed > 0 and <= 1 (a fraction of the typical dose)")
    if not own:
        raise CalibrationError("diagnose: name at least one own knob of the model (its re-adjustment is the "
                               "restricted fit)")
    keys = ["test_id", "observable", "x"]
    # every point of the diagnosis (the model, a step of each own knob, a dose of each candidate)
    # at once: all their runs on the executor together
    points = [(dict(values), "diagnose: model")]
    own_used, own_h = [], []
    for n in own:
        k = knob(n)
        v = dict(values)
        v[n], h = k.stepped(values[n])
        points.append((v, f"diagnose: {n}"))
        own_used.append(n)
        own_h.append(h)
    doses = {}
    cfg = from_dict(apply(ev.base, values))
    for eff in candidates:
        p = eff.params[0]
        now = values_in(eff.name, cfg)[p.name]
        if p.lo is not None and p.default == p.lo < 0 <= p.dose and now == p.default:
            dose = p.dose / dose_fraction  # a cap whose absent value is "no cap" (negative): a weaker cap is higher
        else:
            dose = now + dose_fraction * (p.dose - p.default)
        v = dict(values)
        v[f"{eff.name}.{p.name}"] = dose
        points.append((v, f"diagnose: {eff.name}"))
        doses[eff.name] = (p.name, now, dose)
    observed = ev.observe_many(points)
    base_obs = observed[0]
    res = residuals(measured, base_obs, sigma)
    sig = res.set_index(keys)["sigma"]

    def sens(obs: pd.DataFrame, h: float) -> np.ndarray:
        a = res[keys].merge(base_obs, on=keys, how="left")
        b = res[keys].merge(obs, on=keys, how="left")
        d = transform_rows(res["observable"], b["model"]) - transform_rows(res["observable"], a["model"])
        return d / sig.reindex(pd.MultiIndex.from_frame(res[keys])).to_numpy(float) / h

    X = np.column_stack([sens(obs, h) for obs, h in zip(observed[1:1 + len(own)], own_h, strict=True)])
    y = res["weighted"].to_numpy(float)
    cand = {eff.name: sens(obs, 1.0) for eff, obs in zip(candidates, observed[1 + len(own):], strict=True)}
    # a model N_U that is a cycle cap, at the model's point or at any step or dose, is a bound: its
    # finite differences (between caps, or from a cap) are no sensitivities, and its residual no
    # candidate can be seen to explain; it is left out of the test
    bound = np.zeros(len(y), bool)
    for obs in observed:
        if "censored" in obs:
            c = res[keys].merge(obs[keys + ["censored"]], on=keys, how="left")["censored"]
            bound |= c.fillna(False).astype(bool).to_numpy()
    keep = ~bound
    # robust: a measured test is one specimen, and its observables share that specimen's error
    groups = pd.factorize(res["test_id"])[0][keep] if robust else None
    sc = lm_scores(y[keep], X[keep], {k: v[keep] for k, v in cand.items()}, groups)
    m = int(sc["testable"].sum())
    threshold = alpha / m if m else alpha
    rows = []
    eff_by = {e.name: e.params[0] for e in candidates}
    for r in sc.itertuples():
        pname, now, dose = doses[r.candidate]
        c = r.coef[0] if r.testable else math.nan
        rows.append({"effect": r.candidate, "param": pname, "dose": dose, "lm": r.lm, "p_value": r.p_value,
                     "log_p": r.log_p, "explained": r.explained, "coef": c,
                     "suggested": _clip(now + c * (dose - now), eff_by[r.candidate]) if np.isfinite(c) else math.nan,
                     "physical": is_physical(now + c * (dose - now), eff_by[r.candidate]) if np.isfinite(c) else False,
                     "testable": bool(r.testable), "significant": bool(r.testable and r.p_value < threshold)})
    table = pd.DataFrame(rows)
    if len(table):
        order = np.lexsort((-table["lm"].fillna(0.0).to_numpy(),
                            np.where(table["testable"], table["log_p"].fillna(0.0), np.inf)))
        table = table.iloc[order].reset_index(drop=True)
        table.insert(0, "rank", _ranks(table["testable"]))
    base = criteria(y, len(own_used)) | {"own": ", ".join(own_used)}
    beta, *_ = np.linalg.lstsq(X[keep], y[keep], rcond=None)
    base["rms_readjusted"] = float(np.sqrt(np.mean((y[keep] - X[keep] @ beta) ** 2)))
    base["tested"] = int(keep.sum())
    base["rms_tested"] = float(np.sqrt(np.mean(y[keep] ** 2))) if keep.any() else math.nan
    base["bounds"] = sorted(set(res.loc[bound, "test_id"]))
    # the score statistic n R^2 cannot exceed the number of observables tested: the best p-value any
    # candidate could reach (one parameter)
    from scipy.stats import chi2

    # (the cluster-robust test, a t-test of the tests' scores, has no such bound)
    base["best_p"] = 0.0 if robust else float(chi2.sf(base["tested"], 1))
    base.update(_rival(table, y[keep], X[keep], {k: v[keep] for k, v in cand.items()}, groups))
    base["robust"] = bool(robust)
    if base.get("rival") and not base["p_first_after_rival"] < alpha and base["p_rival_after_first"] < alpha:
        # the next candidate explains what the first does and more (an encompassing test): it is named first
        first, rival = base.pop("first"), base["rival"]
        order = list(range(len(table)))
        a, b = (int(np.flatnonzero(table["effect"] == e)[0]) for e in (first, rival))
        order[a], order[b] = b, a
        table = table.iloc[order].reset_index(drop=True)
        table["rank"] = _ranks(table["testable"])
        base.update(rival=first, p_first_after_rival=base["p_rival_after_first"],
                    p_rival_after_first=base["p_first_after_rival"], encompassed=first)
    base.pop("first", None)
    diag = DemDiagnosis(table, base, threshold, [], res)
    diag.explanation = _explain(diag, alpha, m)
    return diag


def _rival(table: pd.DataFrame, y: np.ndarray, X: np.ndarray, cand: dict, groups=None) -> dict:
    """Whether the measurements tell the first significant, physical candidate from the next one: the
    score test of each with the other among the re-adjusted directions (its p-value after the other).
    Two effects that each explain the residual alone, and neither beyond the other, are confounded at
    these measurements. Empty when fewer than two candidates are significant and physical."""
    from ..analysis.equations import lm_scores

    if table.empty:
        return {}
    ok = table.loc[table["significant"] & table["physical"], "effect"].tolist()
    if len(ok) < 2:
        return {}
    a, b = ok[0], ok[1]
    p_a = lm_scores(y, np.column_stack([X, cand[b]]), {a: cand[a]}, groups)["p_value"].iloc[0]
    p_b = lm_scores(y, np.column_stack([X, cand[a]]), {b: cand[b]}, groups)["p_value"].iloc[0]
    return {"first": a, "rival": b, "p_first_after_rival": float(p_a), "p_rival_after_first": float(p_b)}


def _ranks(testable) -> list:
    """Ranks 1, 2, ... in the table's order, None for a candidate that cannot be tested."""
    return [i + 1 if t else None for i, t in enumerate(testable)]


def is_physical(v: float, p) -> bool:
    """Whether a linearised suggestion is a dose of the effect: inside the parameter's range and, for a cap
    whose absent value is negative ("no cap"), a cap >= 0."""
    if p.lo is not None and p.default == p.lo < 0 <= p.dose:
        return bool(v >= 0.0 and (p.hi is None or v <= p.hi))
    return bool(_clip(v, p) == v)


def _clip(v: float, p) -> float:
    """A linearised suggestion, inside the parameter's range."""
    lo = -math.inf if p.lo is None else p.lo
    hi = math.inf if p.hi is None else p.hi
    return float(min(max(v, lo), hi))


def _explain(d: DemDiagnosis, alpha: float, m: int) -> list[str]:
    from .. import effects as fx

    b = d.baseline
    out = [f"weighted rms error {b['rms']:.3g} over {b['n']} observables as the model stands"]
    if b.get("bounds"):
        out[0] += f" ({b['rms_tested']:.3g} over the {b['tested']} tested)"
        out.append(f"Left out of the test: {b['n'] - b['tested']} observables whose model value is a cycle cap at "
                   f"the model's point or at a step of the diagnosis ({', '.join(b['bounds'])}: not liquefied when "
                   f"their cycles were over, so what moves them is not seen; raise --cycles-factor and "
                   f"--max-cycles).")
    out[0] += f", {b['rms_readjusted']:.3g} once its own knobs ({b['own'] or 'none'}) re-adjust linearly."
    t = d.table.loc[d.table["testable"]] if len(d.table) else d.table
    if t.empty:
        out.append("No candidate effect can be tested on these measurements.")
        return out
    level = f"at the {alpha:g} level, Bonferroni over {m} candidates (p < {d.threshold:.2g})"
    if b.get("robust"):
        level += ", the measured tests as independent specimens (cluster-robust)"
    if b.get("best_p", 0.0) >= d.threshold:
        out.append(f"These measurements cannot show any candidate significant {level}: with {b['tested']} "
                   f"observables tested the score statistic is at most {b['tested']}, p >= {b['best_p']:.2g}. "
                   f"The ranking and the suggested doses below are what they can say; more measured tests are "
                   f"needed to decide.")
    reverse = t.loc[t["significant"] & ~t["physical"]]
    if len(reverse):
        out.append("Significant but of the wrong sign (the fit would need the effect reversed, beyond its absent "
                   "value; not a candidate): " + ", ".join(f"{r.effect} (p = {r.p_value:.2g})"
                                                           for r in reverse.itertuples()) + ".")
    ok = t.loc[t["physical"] | ~t["significant"]]
    first = ok.iloc[0] if len(ok) else t.iloc[0]
    if not first["significant"]:
        out.append(f"Nothing significant is missing {level}: the strongest candidate, {first['effect']}, explains "
                   f"{100 * first['explained']:.1f} % of the residual (p = {first['p_value']:.2g}).")
        return out
    eff = fx.get(first["effect"])
    out.append(f"Missing: {eff.name} (p = {first['p_value']:.2g}, significant {level}); it explains "
               f"{100 * first['explained']:.0f} % of the residual left after the model's own knobs re-adjust, and the "
               f"linearised fit puts its {first['param']} near {first['suggested']:.3g}. {eff.explain} "
               f"Physics: {eff.physics} Add it: liqdem calibrate MEASUREMENTS --start MODEL --with "
               f"{eff.name}:{first['param']}={first['suggested']:.4g}.")
    if b.get("rival") and first["effect"] != b["rival"]:
        pa, pb, rival = b["p_first_after_rival"], b["p_rival_after_first"], b["rival"]
        if b.get("encompassed") == rival:
            alone = d.table.set_index("effect")["p_value"]
            out.append(f"{eff.name} is named before {rival}, whose p alone is lower ({alone[rival]:.2g} against "
                       f"{alone[eff.name]:.2g}): after {eff.name}, {rival} explains nothing more (p = {pb:.2g}), "
                       f"while {eff.name} still does after {rival} (p = {pa:.2g}).")
        elif not (np.isfinite(pa) and np.isfinite(pb)):
            out.append(f"But {eff.name} and {rival}, the next significant candidate, act in one direction at these "
                       f"measurements: after either, the other cannot be tested at all. Either may be the missing "
                       f"effect; tests where the two act differently are needed to decide.")
        elif not pa < alpha and not pb < alpha:
            out.append(f"But {eff.name} and {rival}, the next significant candidate, are not told apart by these "
                       f"measurements: after either, the other explains nothing more (p = {pa:.2g} for {eff.name} "
                       f"after {rival}, {pb:.2g} for {rival} after {eff.name}). Either may be the missing effect; "
                       f"tests where the two act differently are needed to decide.")
        elif not pa < alpha:
            out.append(f"But after {rival}, {eff.name} explains nothing more (p = {pa:.2g}) while {rival} still "
                       f"does after {eff.name} (p = {pb:.2g}): the measurements favour {rival}.")
        elif not pb < alpha:
            out.append(f"{eff.name} is told from the next significant candidate, {rival}: after {rival} it still "
                       f"explains the residual (p = {pa:.2g}), {rival} after it nothing more (p = {pb:.2g}): the "
                       f"measurements favour {eff.name}.")
        else:
            out.append(f"{eff.name} and {rival}, the next significant candidate, each explain what the other cannot "
                       f"(p = {pa:.2g} for {eff.name} after {rival}, {pb:.2g} for {rival} after {eff.name}): the "
                       f"measurements hold both, or an effect with something of each.")
    return out
