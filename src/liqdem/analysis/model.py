"""The fatigue model that ``compare``, ``diagnose`` and ``synth`` work with.

A :class:`FatigueModel` is the paper's soil-damage model at the level of its two laws:

- the Wöhler regression ln N_U = sum_j beta_j x_j (eq. 6: x = ln eps, CC, D80, 1, and any term of
  the effect registry, :mod:`liqdem.effects`), and
- the degradation law (eq. 4) with its shape theta = theta0 (+ the terms of theta effects, e.g.
  k ln(N_U / 10)),

plus, when it comes from DEM runs, their observables per condition (q_max of the first cycle,
loop asymmetry, secant stiffness, theta) and a monotonic backbone. It is built from (see
:func:`load_model`):

- a parameter file written by ``liqdem export-params`` (.toml / .json): one ``[[wohler]]`` fit,
  chosen by ``model`` (eps, eps-cc, eps-d80, eps-cc-d80) and ``group`` ("100 kPa", "pooled",
  "pooled+p" for pooled with the pressure term), and theta0 from its ``[[theta]]`` rows;
- ``builtin:table7``: the paper's Table 7 (per pressure; the 200 kPa three-variable c corrected)
  with theta from Tables 5–6;
- a campaign folder (or a summary CSV): its Wöhler fits (as ``liqdem regress``) and its runs'
  observables per condition;
- a cyclic run directory (one condition) or a monotonic run directory (a backbone).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ..config import (
    ConfigError,
    tomllib,  # the standard library's, or tomli before Python 3.11
)
from .data import DataError
from .degradation import DELTA_F

BUILTIN_MODELS = ("table7",)
GROUP_HELP = "'100 kPa' (a per-pressure fit), 'pooled', or 'pooled+p' (pooled with the pressure term)"
MATCH_RTOL_EPS = 0.05  # a DEM condition matches a test within 5 % in amplitude ...
MATCH_RTOL_P0 = 0.10  # ... and 10 % in pressure


class ModelError(ConfigError):
    """A model that cannot be built as asked (bad input)."""


# A measured monotonic curve is compared with a run of a set within this of its pressure (|ln p ratio|,
# 10 %) and void ratio (the preparation's band is 0.003; the density series of a laboratory lie 0.02
# and more apart).
BACKBONE_MATCH = (float(np.log(1.1)), 0.015)


@dataclass
class FatigueModel:
    """Wöhler regression + degradation law (+ DEM observables); see the module text."""

    label: str
    source: str
    kind: str  # "regression", "campaign", "run", "monotonic run", "monotonic runs"
    terms: list[str] | None = None  # Wöhler design terms (liqdem.analysis.regression.design)
    coef: dict[str, float] | None = None  # by term
    se: dict[str, float] = field(default_factory=dict)
    sigma: float | None = None  # scatter of ln N_U about the fit, where known
    theta_terms: list[str] = field(default_factory=lambda: ["const"])
    theta_coef: dict[str, float] | None = None  # by term; "const" is theta0
    delta_f: float = DELTA_F
    p0_kPa: float | None = None  # pressure of a per-pressure fit
    conditions: pd.DataFrame | None = None  # DEM observables per (p0_kPa, strain_amp_pct)
    backbone: pd.DataFrame | None = None  # eps_zz_pct, q_kPa of a monotonic run
    notes: list[str] = field(default_factory=list)
    pressures_kPa: tuple[float, float] | None = None  # the confining pressures the law was fitted at
    # monotonic runs, each {"run", "p0_kPa", "e0", "drained", "extension", "curve"}: a measured curve is
    # compared with the run nearest its pressure (then its void ratio)
    backbones: list[dict] = field(default_factory=list)

    def backbone_for(self, p0_kPa: float | None, e0: float | None,
                     extension: bool | None = None) -> tuple[pd.DataFrame | None, str | None]:
        """The model curve for a measured one at ``p0_kPa`` and ``e0`` (either may be unknown) and
        the run it came from: of a set of runs, the one nearest in pressure, then in void ratio,
        within :data:`BACKBONE_MATCH` (else None and why); with ``extension`` given, only the runs of
        that direction (a measured curve says its own: its strain falls in extension)."""
        if not self.backbones:
            return self.backbone, None
        dp_max, de_max = BACKBONE_MATCH
        runs = self.backbones
        if extension is not None:
            runs = [b for b in runs if b["extension"] == extension]
            if not runs:
                return None, f"no {'extension' if extension else 'compression'} run among the model's"
        if p0_kPa is None and len({round(b["p0_kPa"], 6) for b in runs}) > 1:
            return None, "its p0 is unknown (no p0_kPa or p_kPa column) and the runs are at several pressures"

        def gaps(b):
            dp = abs(np.log(b["p0_kPa"] / p0_kPa)) if p0_kPa else 0.0
            de = abs(b["e0"] - e0) if e0 is not None and np.isfinite(e0) and np.isfinite(b["e0"]) else 0.0
            return dp, de

        near = [b for b in runs if gaps(b)[0] <= dp_max and gaps(b)[1] <= de_max]
        if not near:
            at = [f"{100 * (np.exp(dp_max) - 1):.0f} % of its p0 = {p0_kPa:g} kPa" if p0_kPa else None,
                  f"{de_max:g} of its e0 = {e0:g}" if e0 is not None and np.isfinite(e0) else None]
            way = "" if extension is None else ("extension " if extension else "compression ")
            return None, f"no {way}run within {' and '.join(a for a in at if a)}"
        # the nearest pressure first (pressures within 1 % count as one), then the nearest void ratio
        best = min(near, key=lambda b: (round(gaps(b)[0], 2), gaps(b)[1]))
        return best["curve"], best["run"]

    # --- Wöhler law ---------------------------------------------------------------------------
    @property
    def has_wohler(self) -> bool:
        return self.terms is not None and self.coef is not None

    def wohler_columns(self) -> list[str]:
        from .regression import needed_columns

        return needed_columns(self.terms or [])

    def predict_ln_n_u(self, table: pd.DataFrame) -> np.ndarray:
        """ln N_U at the rows of ``table``: the regression, or for a run the run's own N_U at its
        condition (NaN elsewhere)."""
        if self.has_wohler:
            from .regression import design

            X = design(table, self.terms)
            return X @ np.array([self.coef[t] for t in self.terms])
        out = np.full(len(table), math.nan)
        if self.conditions is not None:
            for i, (p0, eps) in enumerate(zip(table["p0_kPa"], table["strain_amp_pct"], strict=True)):
                c = self.match(p0, eps)
                if c is not None:
                    out[i] = c["ln_N_U_mean"]
        return out

    # --- degradation law ------------------------------------------------------------------------
    @property
    def has_theta(self) -> bool:
        return self.theta_coef is not None and "const" in self.theta_coef

    def predict_theta(self, table: pd.DataFrame) -> np.ndarray:
        """theta at the rows of ``table`` (which need N_U for a theta term such as theta-n); a DEM
        model gives its condition's mean theta where a condition matches."""
        from ..effects import term_column

        out = np.full(len(table), math.nan)
        if self.has_theta:
            out = np.full(len(table), float(self.theta_coef["const"]))
            for t in self.theta_terms:
                if t == "const":
                    continue
                out = out + float(self.theta_coef[t]) * term_column(t, table)
        if self.conditions is not None and "theta_mean" in self.conditions:
            for i, (p0, eps) in enumerate(zip(table["p0_kPa"], table["strain_amp_pct"], strict=True)):
                c = self.match(p0, eps)
                if c is not None and np.isfinite(c["theta_mean"]) and len(self.theta_terms) == 1:
                    out[i] = c["theta_mean"]
        return out

    # --- DEM conditions ------------------------------------------------------------------------
    def match(self, p0: float, eps: float):
        """The DEM condition (a row of ``conditions``) of a test, or None."""
        if self.conditions is None or self.conditions.empty:
            return None
        c = self.conditions
        ok = (np.abs(c["strain_amp_pct"] / eps - 1) <= MATCH_RTOL_EPS) & (np.abs(c["p0_kPa"] / p0 - 1) <= MATCH_RTOL_P0)
        if not ok.any():
            return None
        sub = c.loc[ok]
        k = int(np.argmin(np.abs(np.log(sub["strain_amp_pct"] / eps)) + np.abs(np.log(sub["p0_kPa"] / p0))))
        return sub.iloc[k]

    # --- effects --------------------------------------------------------------------------------
    def model_terms(self) -> set[str]:
        """All design terms of the model's two laws."""
        return {*(self.terms or []), *self.theta_terms}

    def missing_terms(self, effect) -> list[str]:
        """The terms of a regression effect the model does not have (none: the effect is in it)."""
        have = self.model_terms()
        return [t for t in effect.terms if t not in have]

    def effects_in(self) -> list[str]:
        """Registry effects whose terms are all in the model."""
        from ..effects import at_level

        return [e.name for e in at_level("regression") if not self.missing_terms(e)]

    def with_fit(self, terms, coef, se=None, sigma=None, theta_terms=None, theta_coef=None, label=None):
        """A copy with new coefficients (a refit)."""
        m = copy.copy(self)
        m.notes = list(self.notes)
        if terms is not None:
            m.terms, m.coef, m.se, m.sigma = list(terms), dict(coef), dict(se or {}), sigma
        if theta_terms is not None:
            m.theta_terms, m.theta_coef = list(theta_terms), dict(theta_coef)
        m.label = label or self.label
        return m

    def equation(self) -> str:
        from .regression import TERM_TEXT

        parts = []
        if self.has_wohler:
            parts.append("ln N_U = " + " ".join(
                f"{self.coef[t]:+.3g}" + ("" if t == "const" else f" {TERM_TEXT.get(t, t)}") for t in self.terms))
        if self.has_theta:
            parts.append("theta = " + " ".join(
                f"{self.theta_coef[t]:+.3g}" + ("" if t == "const" else " ln(N_U/10)") for t in self.theta_terms))
        return "; ".join(parts)

    def as_dict(self) -> dict:
        """A parameter document (readable by :func:`load_model` like an export-params file)."""
        from .regression import LETTERS, TERM_TEXT

        doc = {"meta": {"source": self.source, "label": self.label, "delta_f": self.delta_f}}
        if self.has_wohler:
            letters = [LETTERS.get(t, t) for t in self.terms]
            doc["wohler"] = [{
                "model": "refit", "group": "refit", "pressure_term": "ln_p0" in self.terms,
                "terms": [TERM_TEXT.get(t, t) for t in self.terms], "coefficients": letters,
                "params": {L: self.coef[t] for L, t in zip(letters, self.terms, strict=True)},
                "se": {L: self.se.get(t, math.nan) for L, t in zip(letters, self.terms, strict=True)},
                **({"sigma": self.sigma} if self.sigma is not None else {}),
                "status": "fitted", "effects": self.effects_in(),
            }]
        if self.has_theta:
            doc["theta_law"] = {"terms": list(self.theta_terms), "params": dict(self.theta_coef)}
        return doc


# --- building models --------------------------------------------------------------------------------

def _norm_group(group: str | None) -> tuple[str | None, bool | None]:
    """(group name as in the documents, pressure_term) of a --group text."""
    if group is None:
        return None, None
    g = str(group).strip().lower().replace(" ", "")
    if g in ("pooled", "pooled-p", "pooled-"):
        return "pooled", False
    if g in ("pooled+p", "pooled+lnp0", "pooled+pressure"):
        return "pooled", True
    num = g[:-3] if g.endswith("kpa") else g
    try:
        return f"{float(num):g} kPa", False
    except ValueError:
        raise ModelError(f"--group {group}: allowed {GROUP_HELP}") from None


def _group_text(w: dict) -> str:
    return w["group"] + (" + ln p0" if w.get("pressure_term") else "")


def _terms_of(w: dict) -> list[str]:
    from .regression import TEXT_TERM

    terms = []
    for t in w.get("terms", []):
        if t not in TEXT_TERM:
            raise ModelError(f"Wöhler fit {w.get('model')} {w.get('group')}: unknown term {t!r}")
        terms.append(TEXT_TERM[t])
    return terms


def _usable(w: dict) -> bool:
    params = w.get("params", {})
    letters = w.get("coefficients", [])
    return w.get("status", "fitted") in ("fitted", "not converged") and bool(letters) and \
        all(L in params and math.isfinite(float(params[L])) for L in letters)


def _have(measurements, columns) -> bool:
    if measurements is None:
        return True
    t = measurements.wohler
    return all(c in t and np.all(np.isfinite(t[c].to_numpy(dtype=float))) for c in columns)


def select_wohler(doc: dict, source: str, model: str | None = None, group: str | None = None,
                  measurements=None) -> dict:
    """One ``[[wohler]]`` fit of a parameter document (see :func:`load_model` for the defaults)."""
    from .regression import MODELS, needed_columns

    if model is not None and model not in MODELS:
        raise ModelError(f"--model {model}: unknown model; allowed {', '.join(MODELS)}")
    fits = [w for w in doc.get("wohler", []) if _usable(w)]
    if not fits:
        raise ModelError(f"{source}: holds no fitted Wöhler model")
    gname, pterm = _norm_group(group)
    if gname is not None:
        fits_g = [w for w in fits if w["group"] == gname and bool(w.get("pressure_term")) == pterm]
        if not fits_g:
            have = sorted({_group_text(w) for w in fits})
            raise ModelError(f"--group {group}: {source} has no fitted model in that group; it has {', '.join(have)}")
        fits = fits_g
    else:
        pressures = None
        if measurements is not None:
            pressures = sorted({float(p) for p in measurements.wohler["p0_kPa"]})
        pooled_p = [w for w in fits if w["group"] == "pooled" and w.get("pressure_term")]
        groups = list(dict.fromkeys(_group_text(w) for w in fits))
        if pressures and len(pressures) > 1 and pooled_p:
            fits = pooled_p
        elif len(groups) > 1:
            per_p = [w for w in fits if w.get("p0_kPa") is not None]
            if per_p and pressures:
                target = math.exp(np.mean(np.log(pressures)))
                best = min({float(w["p0_kPa"]) for w in per_p}, key=lambda p: abs(math.log(p / target)))
                fits = [w for w in per_p if float(w["p0_kPa"]) == best]
            else:
                fits = [w for w in fits if _group_text(w) == groups[0]]
    if model is not None:
        chosen = [w for w in fits if w["model"] == model]
        if not chosen:
            raise ModelError(f"--model {model}: {source} has no fitted {model} model in group "
                             f"{_group_text(fits[0])}; it has {', '.join(sorted({w['model'] for w in fits}))}")
        return chosen[0]
    ok = [w for w in fits if _have(measurements, [c for c in needed_columns(_terms_of(w))
                                                  if c not in ("strain_amp_pct", "p0_kPa")])]
    if not ok:
        raise ModelError(f"{source}: every Wöhler model in group {_group_text(fits[0])} needs grading columns the "
                         f"measurements lack; give --model eps (or measurements with D80_mm, CC_pct)")

    def score(w):
        r2 = w.get("R2")
        return (r2 if r2 is not None and math.isfinite(float(r2)) else -math.inf, -len(w.get("coefficients", [])))

    return max(ok, key=score)


def _theta0(doc: dict, p0: float | None) -> tuple[float | None, str]:
    rows = [t for t in doc.get("theta", []) if t.get("mean") is not None and math.isfinite(float(t["mean"]))]
    if p0 is not None and any(np.isclose(float(t["p0_kPa"]), p0) for t in rows):
        rows = [t for t in rows if np.isclose(float(t["p0_kPa"]), p0)]
    if not rows:
        return None, ""
    w = np.array([max(float(t.get("fitted", 1) or 1), 1.0) for t in rows])
    m = np.array([float(t["mean"]) for t in rows])
    where = f" at {p0:g} kPa" if p0 is not None else ""
    return float(np.sum(w * m) / np.sum(w)), f"theta0 = {np.sum(w * m) / np.sum(w):.3g}: mean of {len(rows)} " \
                                              f"conditions{where}"


def model_from_doc(doc: dict, source: str, model=None, group=None, measurements=None, kind="regression",
                   label_prefix="") -> FatigueModel:
    """A :class:`FatigueModel` from a parameter document (export-params, builtin:table7, a refit)."""
    from .regression import LETTERS

    w = select_wohler(doc, source, model, group, measurements)
    terms = _terms_of(w)
    letters = w["coefficients"]
    if [LETTERS.get(t) for t in terms] != list(letters):
        raise ModelError(f"{source}: Wöhler fit {w['model']} {w['group']}: terms and coefficients do not match")
    coef = {t: float(w["params"][L]) for t, L in zip(terms, letters, strict=True)}
    se = {t: float(w.get("se", {}).get(L, math.nan)) for t, L in zip(terms, letters, strict=True)}
    p0 = float(w["p0_kPa"]) if w.get("p0_kPa") is not None else None
    sigma = float(w["sigma"]) if w.get("sigma") is not None else None
    label = f"{label_prefix}{w['model']} ({_group_text(w)})"
    m = FatigueModel(label, source, kind, terms, coef, se, sigma, delta_f=float(doc.get("meta", {}).get("delta_f",
                                                                                                      DELTA_F)),
                     p0_kPa=p0)
    m.pressures_kPa = _pressures_of(doc)
    law = doc.get("theta_law")
    if law:
        m.theta_terms, m.theta_coef = list(law["terms"]), {k: float(v) for k, v in law["params"].items()}
    else:
        th, note = _theta0(doc, p0)
        if th is not None:
            m.theta_coef = {"const": th}
            m.notes.append(note)
    return m


def _pressures_of(doc: dict) -> tuple[float, float] | None:
    """(lowest, highest) confining pressure of the fits and conditions of a parameter document."""
    ps = [float(e["p0_kPa"]) for key in ("wohler", "theta") for e in doc.get(key, [])
          if isinstance(e, dict) and e.get("p0_kPa") is not None and math.isfinite(float(e["p0_kPa"]))]
    return (min(ps), max(ps)) if ps else None


# A law is used at most this factor beyond the pressures it was fitted at: farther is no
# extrapolation but a mistake (most often a pressure in Pa or MPa read as kPa).
PRESSURE_REACH = 10.0


def check_pressures(model: FatigueModel, measurements) -> None:
    """Refuse measurements at a confining pressure more than PRESSURE_REACH beyond the pressures of
    the model's law (one line naming the test, its p0 and the allowed range)."""
    if model.pressures_kPa is None or measurements is None or not len(measurements.tests):
        return
    lo, hi = model.pressures_kPa[0] / PRESSURE_REACH, model.pressures_kPa[1] * PRESSURE_REACH
    t = measurements.tests
    p0 = t["p0_kPa"].to_numpy(float)
    bad = np.flatnonzero(np.isfinite(p0) & ((p0 < lo) | (p0 > hi)))
    if bad.size:
        k = int(bad[0])
        fitted = model.pressures_kPa
        at = f"{fitted[0]:g} kPa" if fitted[0] == fitted[1] else f"{fitted[0]:g}-{fitted[1]:g} kPa"
        raise ModelError(f"{t['source'].iloc[k]}: test {t['test_id'].iloc[k]}, p0_kPa = {p0[k]:g}: outside the "
                         f"reach of {model.label}, fitted at {at}; allowed: {lo:g}-{hi:g} kPa (a factor "
                         f"{PRESSURE_REACH:g} either side; a pressure in Pa or MPa? give --units p0_kPa=Pa)")


def table7_doc() -> dict:
    """The paper's Table 7 and Tables 5–6 as a parameter document."""
    from .data import paper_regression, paper_theta_statistics
    from .regression import MODELS, TERM_TEXT, model_terms

    wohler = []
    for r in paper_regression(corrected=True).itertuples():
        terms = model_terms(r.model)
        letters = [{"ln_eps": "a", "CC_pct": "b", "D80_mm": "c", "const": "d"}[t] for t in terms]
        params = {L: float(getattr(r, L)) for L in letters}
        wohler.append({"model": r.model, "group": f"{r.p0_kPa:g} kPa", "p0_kPa": float(r.p0_kPa),
                       "pressure_term": False, "terms": [TERM_TEXT[t] for t in terms], "coefficients": letters,
                       "params": params, "R2": float(r.R2), "status": "fitted"})
    assert all(w["model"] in MODELS for w in wohler)
    theta = [{"p0_kPa": float(r.p0_kPa), "strain_amp_pct": float(r.strain_amp_pct), "mean": float(r.theta_mean),
              "cov": float(r.theta_cov)} for r in paper_theta_statistics().itertuples()]
    return {"meta": {"source": "seed paper, Table 7 (regressions) and Tables 5-6 (theta)", "delta_f": DELTA_F},
            "wohler": wohler, "theta": theta}


def _read_doc(path: Path) -> dict:
    try:
        if path.suffix.lower() == ".toml":
            with path.open("rb") as fh:
                return tomllib.load(fh)
        import json

        with path.open() as fh:
            return json.load(fh)
    except (OSError, ValueError) as exc:
        raise ModelError(f"{path}: not a readable parameter file ({exc})") from None


def _dem_conditions(table: pd.DataFrame, delta_f: float) -> pd.DataFrame:
    """Per (p0, eps): runs, liquefied, mean ln N_U and the first-cycle observables of the runs."""
    from .data import read_cycles
    from .degradation import fit_runs

    done = table.loc[table["status"] == "complete"].copy()
    first = {"q_max_1_kPa": [], "asymmetry_1": [], "secant_1_MPa": []}
    for rec in done.to_dict("records"):
        vals = {"q_max_1_kPa": rec.get("q_max_1_kPa"), "asymmetry_1": math.nan, "secant_1_MPa": math.nan}
        d = rec.get("run_dir")
        if isinstance(d, str) and (Path(d) / "cycles.csv").exists():
            c = read_cycles(d)
            if len(c):
                row = c.iloc[0]
                vals["q_max_1_kPa"] = float(row.get("q_max_kPa", vals["q_max_1_kPa"] or math.nan))
                vals["asymmetry_1"] = float(row.get("asymmetry", math.nan))
                vals["secant_1_MPa"] = float(row.get("secant_modulus_MPa", math.nan))
        for k in first:
            first[k].append(np.nan if vals[k] is None else float(vals[k]))
    for k, v in first.items():
        done[k] = v
    fits = fit_runs(done, delta_f=delta_f) if len(done) else pd.DataFrame(columns=["run_id", "theta", "status"])
    th = dict(zip(fits["run_id"], np.where(fits["status"].isin(["fitted", "at bound"]), fits["theta"], np.nan),
                  strict=True))
    done["theta"] = [th.get(r, np.nan) for r in done["run_id"]]
    rows = []
    for (p0, eps), g in done.groupby(["p0_kPa", "strain_amp_pct"], sort=True):
        liq = g.loc[~g["censored"].astype(bool)]
        ln = np.log(liq["N_U"].to_numpy(dtype=float))
        rows.append({"p0_kPa": float(p0), "strain_amp_pct": float(eps), "runs": len(g), "liquefied": len(liq),
                     "ln_N_U_mean": float(ln.mean()) if len(ln) else math.nan,
                     "ln_N_U_sd": float(ln.std(ddof=1)) if len(ln) > 1 else math.nan,
                     **{k: float(np.nanmean(g[k])) if g[k].notna().any() else math.nan
                        for k in ("q_max_1_kPa", "asymmetry_1", "secant_1_MPa", "theta")}})
    out = pd.DataFrame(rows)
    return out.rename(columns={"theta": "theta_mean"})


def load_model(spec, model: str | None = None, group: str | None = None, measurements=None,
               censored: str = "exclude", delta_f: float = DELTA_F) -> FatigueModel:
    """The :class:`FatigueModel` of MODEL (see the module text).

    Defaults: ``group`` the pooled fit with the pressure term when the measurements span several
    pressures and the source has it, else the per-pressure fit nearest the measurements' pressures;
    ``model`` the fit with the best R² among those whose covariates the measurements have.
    """
    m = _load_model(spec, model, group, measurements, censored, delta_f)
    check_pressures(m, measurements)
    return m


def _load_model(spec, model, group, measurements, censored, delta_f) -> FatigueModel:
    text = str(spec)
    name = text.split(":", 1)[1] if text.startswith("builtin:") else text
    if text.startswith("builtin:") or (name in BUILTIN_MODELS and not Path(text).exists()):
        if name not in BUILTIN_MODELS:
            raise ModelError(f"MODEL {text}: unknown built-in model; known: "
                             f"{', '.join('builtin:' + b for b in BUILTIN_MODELS)}")
        return model_from_doc(table7_doc(), "builtin:table7", model, group, measurements,
                              label_prefix="paper Table 7, ")
    p = Path(text)
    if not p.exists():
        raise ModelError(f"MODEL {text}: no such file or directory; give a parameter file (.toml/.json from "
                         f"export-params), a campaign folder, a run directory or builtin:table7")
    if p.is_file() and p.suffix.lower() in (".toml", ".json"):
        return model_from_doc(_read_doc(p), str(p), model, group, measurements)
    if p.is_dir() and (p / "run.toml").exists():
        return _run_model(p, delta_f)
    if p.is_dir() and not (p / "campaign.toml").exists() and any(p.glob("*/run.toml")):
        return _monotonic_runs_model(p)
    from . import regression as reg
    from .data import load_campaign
    from .degradation import fit_runs, theta_statistics
    from .params import build_params

    try:
        table = load_campaign(p)
    except DataError as exc:
        raise ModelError(f"MODEL {exc}") from None
    fits = reg.regress(table, censored=censored)
    doc = build_params(theta_statistics(fit_runs(table, delta_f=delta_f)), fits, source=str(p), delta_f=delta_f)
    m = model_from_doc(doc, str(p), model, group, measurements, kind="campaign", label_prefix="campaign ")
    m.conditions = _dem_conditions(table, delta_f)
    c = reg.counts(table)
    if c["censored"]:
        m.notes.append(f"{c['censored']} censored runs of the campaign left out of its Wöhler fits")
    return m


def _backbone_of(p: Path, doc: dict) -> dict:
    ts = pd.read_csv(p / "timeseries.csv")
    cfg = doc.get("config", {})
    s = doc.get("summary", {})
    return {"run": p.name, "p0_kPa": float(s.get("p0_kPa", cfg.get("sample", {}).get("pressure_kPa"))),
            "e0": float(s.get("e0", np.nan)), "drained": bool(cfg.get("monotonic", {}).get("drained", False)),
            "extension": bool(cfg.get("monotonic", {}).get("extension", False)),
            "curve": ts[[c for c in ("eps_zz_pct", "q_kPa", "eps_v_pct", "p_kPa") if c in ts]]}


def _monotonic_runs_model(p: Path) -> FatigueModel:
    """A folder of monotonic runs (one level deep): each measured curve against the run nearest it."""
    from .data import read_toml

    runs, skipped = [], []
    for rt in sorted(p.glob("*/run.toml")):
        doc = read_toml(rt)
        if doc.get("kind") != "monotonic":
            skipped.append(f"{rt.parent.name} (a {doc.get('kind')} run)")
        elif doc.get("status") != "complete" or not (rt.parent / "timeseries.csv").exists():
            skipped.append(f"{rt.parent.name} (status {doc.get('status')})")
        else:
            runs.append(_backbone_of(rt.parent, doc))
    if not runs:
        raise ModelError(f"MODEL {p}: a folder without a complete monotonic run (nor a campaign.toml); "
                         f"give a run directory, a campaign folder or a folder of monotonic runs")
    if len({b["drained"] for b in runs}) > 1:  # a measured curve may not say which it is: one drainage per folder
        raise ModelError(f"MODEL {p}: mixes drained and undrained runs; give a folder of one drainage (a measured "
                         f"curve is met by the runs of its direction, compression or extension, but need not say "
                         f"whether it was drained)")
    m = FatigueModel(f"{len(runs)} monotonic runs in {p.name}", str(p), "monotonic runs",
                     backbone=runs[0]["curve"], backbones=runs)
    if skipped:
        m.notes.append(f"left out of the monotonic runs: {', '.join(skipped)}")
    kinds = {("drained" if b["drained"] else "undrained") + (" extension" if b["extension"] else " compression")
             for b in runs}
    m.notes.append(f"each measured curve is compared with the run of its direction nearest its p0 (then e0): "
                   f"{', '.join(sorted(kinds))}")
    return m


def _run_model(p: Path, delta_f: float) -> FatigueModel:
    from .data import load_campaign, read_toml

    doc = read_toml(p / "run.toml")
    kind = doc.get("kind")
    if kind == "monotonic":
        if doc.get("status") != "complete" or not (p / "timeseries.csv").exists():
            raise ModelError(f"MODEL {p}: a monotonic run that is not complete (no timeseries.csv)")
        ts = pd.read_csv(p / "timeseries.csv")
        p0 = (doc.get("config", {}).get("sample", {}) or {}).get("pressure_kPa")
        return FatigueModel(f"monotonic run {p.name}", str(p), "monotonic run", p0_kPa=p0,
                            backbone=ts[[c for c in ("eps_zz_pct", "q_kPa", "eps_v_pct", "p_kPa") if c in ts]])
    if kind != "cyclic":
        raise ModelError(f"MODEL {p}: a {kind} run; a run as MODEL is a cyclic or a monotonic one")
    table = load_campaign(p)
    cond = _dem_conditions(table, delta_f)
    m = FatigueModel(f"cyclic run {p.name}", str(p), "run", conditions=cond, delta_f=delta_f)
    r = table.iloc[0]
    m.p0_kPa = float(r["p0_kPa"])
    if bool(r["censored"]):
        m.notes.append(f"run {p.name} did not liquefy in {int(r['cycles_run'])} cycles: no N_U to compare")
    return m
