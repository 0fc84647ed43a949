"""The effect registry: the named, switchable pieces of physics a liqdem model may lack.

Every effect has

- a ``name`` (what ``--with NAME`` and ``--effect NAME[:param=value]`` take);
- its parameters (:class:`Parameter`), each with a ``default`` that means "absent": with every
  parameter at its default the model is the model without the effect;
- a sentence of ``physics`` and, for ``diagnose``, a plain-language ``explain`` paragraph and what
  a positive / negative parameter means (``rises`` / ``falls``);
- the ``level`` it acts on, and how it enters the model (``enters``, a formula in words):

  * ``"regression"``: a term of the fatigue model, the Wöhler regression (paper eq. 6,
    ``observable = "ln_N_U"``) or the shape of the degradation law (eq. 4, ``observable = "theta"``).
    It enters as one design column ``column(table)`` of that equation times its one parameter, so
    the sensitivity of the observable to a small dose of the effect *is* the column. The column is
    named ``term`` (the name :func:`liqdem.analysis.regression.design` knows it by); ``needs`` are
    the measurement columns it reads. A synthetic dose shifts the observable by
    ``param * (column - reference)``, so that switching an effect on leaves the observable unchanged
    at the reference condition (100 kPa, the Ottawa F-65 mean grading, e0 = 0.608, N_U = 10).
  * ``"dem"``: a part of the grain-scale model (the next step: Hertz–Mindlin contact stiffness,
    fabric from K0 consolidation, partial saturation, twisting, viscous damping, rolling). It enters
    through ``dem_apply(config, **params) -> config`` (or, declaratively, ``config_overrides(**params)
    -> {"section.key": value}`` applied with :func:`liqdem.config.load`); its sensitivity is measured
    by finite differences of real runs with a small dose (``Parameter.dose``). ``column`` and
    ``term`` stay None for these, ``dem_apply`` / ``config_overrides`` stay None for regression
    effects.

Only effects that work end to end at their level are registered: the regression-level ones by
:mod:`liqdem.effects.regression`, the DEM-level ones by :mod:`liqdem.effects.dem`; importing
:mod:`liqdem.effects` registers both, in that order. The registry is open (:func:`register`).
This module imports nothing heavy (no numba, no pandas at import time).
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from ..config import ConfigError

LEVELS = ("regression", "dem")
OBSERVABLES = ("ln_N_U", "theta")


class EffectError(ConfigError):
    """An unknown effect, parameter or value (bad input: the message says what is allowed)."""


@dataclass(frozen=True)
class Parameter:
    """One parameter of an effect. ``default`` means absent; ``dose`` is the value used when the effect
    is switched on without a value (``liqdem synth --effect NAME``), a typical size of the effect.

    A parameter of a regression effect is the coefficient of one design column: ``term`` names it
    (as :func:`liqdem.analysis.regression.design` knows it), ``column(table)`` computes it and a dose
    shifts the observable by ``value * (column - reference)``.
    """

    name: str
    help: str
    default: float = 0.0
    dose: float = 0.0
    unit: str = ""
    lo: float | None = None
    hi: float | None = None
    term: str | None = None
    column: Callable | None = None
    reference: float = 0.0

    def check(self, value: float, where: str) -> float:
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise EffectError(f"{where}: {self.name} = {value!r}; must be a number") from None
        if not math.isfinite(v):
            raise EffectError(f"{where}: {self.name} = {value!r}; must be finite")
        if (self.lo is not None and v < self.lo) or (self.hi is not None and v > self.hi):
            lo = "-inf" if self.lo is None else f"{self.lo:g}"
            hi = "inf" if self.hi is None else f"{self.hi:g}"
            raise EffectError(f"{where}: {self.name} = {v:g}; allowed {lo} .. {hi}")
        return v


@dataclass(frozen=True)
class Effect:
    """A named, documented, switchable piece of physics (see the module text)."""

    name: str
    level: str
    physics: str
    enters: str
    params: tuple[Parameter, ...]
    explain: str = ""
    rises: str = ""  # what a positive (first) parameter means, in words
    falls: str = ""  # what a negative one means
    # regression level: the equation it enters and the measurement columns its terms read
    observable: str | None = None
    needs: tuple[str, ...] = ()
    # DEM level (the next step): either hook; None for regression effects
    dem_apply: Callable | None = None
    config_overrides: Callable | None = None
    aliases: tuple[str, ...] = ()

    def __post_init__(self):
        if self.level not in LEVELS:
            raise ValueError(f"effect {self.name}: level {self.level!r}; allowed {', '.join(LEVELS)}")
        if not self.params:
            raise ValueError(f"effect {self.name}: needs at least one parameter")
        if self.level == "regression":
            if self.observable not in OBSERVABLES:
                raise ValueError(f"effect {self.name}: a regression effect needs an observable of {OBSERVABLES}")
            if any(p.term is None or p.column is None for p in self.params):
                raise ValueError(f"effect {self.name}: each parameter of a regression effect needs a term and a column")
        elif self.dem_apply is None and self.config_overrides is None:
            raise ValueError(f"effect {self.name}: a DEM effect needs dem_apply or config_overrides")

    @property
    def terms(self) -> list[str]:
        """The design columns of a regression effect, one per parameter."""
        return [p.term for p in self.params]

    def param_of(self, term: str) -> Parameter:
        return next(p for p in self.params if p.term == term)

    def values(self, given: Mapping | None = None, where: str | None = None, dose: bool = False) -> dict:
        """All parameters: the defaults (absent), or the doses with ``dose``, updated by ``given``
        (checked: unknown names and out-of-range values raise :class:`EffectError`)."""
        where = where or f"effect {self.name}"
        out = {p.name: (p.dose if dose else p.default) for p in self.params}
        known = {p.name: p for p in self.params}
        for k, v in (given or {}).items():
            if k not in known:
                raise EffectError(f"{where}: unknown parameter {k!r}; {self.name} has {', '.join(known)}")
            out[k] = known[k].check(v, where)
        return out

    def is_absent(self, values: Mapping) -> bool:
        return all(float(values.get(p.name, p.default)) == p.default for p in self.params)

    def columns_of(self, table, terms=None) -> np.ndarray:
        """The design columns (n x terms) of a regression effect for the rows of ``table``."""
        ps = self.params if terms is None else [self.param_of(t) for t in terms]
        return np.column_stack([np.asarray(p.column(table), dtype=float) for p in ps])

    def contribution(self, table, values: Mapping) -> np.ndarray:
        """What a dose ``values`` adds to the observable: sum of value * (column - reference)."""
        out = np.zeros(len(table))
        for p in self.params:
            v = float(values.get(p.name, p.default))
            if v != 0.0:
                out += v * (np.asarray(p.column(table), dtype=float) - p.reference)
        return out

    def describe(self) -> dict:
        """A flat row for listings."""
        pars = ", ".join(f"{p.name}: {p.help} (absent {p.default:g}, typical {p.dose:g}"
                         f"{' ' + p.unit if p.unit else ''})" for p in self.params)
        return {"effect": self.name, "level": self.level, "observable": self.observable or "",
                "enters": self.enters, "parameters": pars, "needs": ", ".join(self.needs), "physics": self.physics}


REGISTRY: dict[str, Effect] = {}
_ALIASES: dict[str, str] = {}


def register(effect: Effect) -> Effect:
    """Add an effect (by name and aliases); a name may be registered once."""
    for key in (effect.name, *effect.aliases):
        if key in REGISTRY or key in _ALIASES:
            raise ValueError(f"effect {key!r} is registered already")
    REGISTRY[effect.name] = effect
    for a in effect.aliases:
        _ALIASES[a] = effect.name
    return effect


def get(name: str, where: str = "effect") -> Effect:
    """The effect called ``name`` (or an alias); :class:`EffectError` naming the known ones otherwise."""
    key = str(name).strip()
    key = _ALIASES.get(key, key)
    if key in REGISTRY:
        return REGISTRY[key]
    known = list(REGISTRY) + list(_ALIASES)
    close = difflib.get_close_matches(key, known, n=1)
    hint = f" (did you mean {close[0]}?)" if close else ""
    raise EffectError(f"{where} {name}: unknown effect{hint}; known: {', '.join(REGISTRY)}")


def at_level(level: str, observable: str | None = None) -> list[Effect]:
    """The registered effects of a level (and observable), in registration order."""
    return [e for e in REGISTRY.values() if e.level == level and (observable is None or e.observable == observable)]


def by_term(term: str) -> Effect | None:
    """The regression effect that has the design column ``term`` (None if none)."""
    for e in REGISTRY.values():
        if e.level == "regression" and term in e.terms:
            return e
    return None


def term_column(term: str, table) -> np.ndarray:
    """The design column ``term`` of a regression effect for the rows of ``table``."""
    e = by_term(term)
    if e is None:
        raise KeyError(term)
    return np.asarray(e.param_of(term).column(table), dtype=float)


def parse_spec(spec: str, where: str = "--effect", dose: bool = True) -> tuple[Effect, dict]:
    """``NAME`` or ``NAME:param=value[,param=value]`` -> (effect, all its parameter values).

    Without values an effect gets its typical dose (``dose=True``) or stays absent.
    """
    text = str(spec).strip()
    name, _, rest = text.partition(":")
    eff = get(name, where)
    given = {}
    if rest.strip():
        for item in rest.split(","):
            k, eq, v = item.partition("=")
            if not eq or not k.strip():
                raise EffectError(f"{where} {text}: expected NAME:param=value[,param=value], got {item!r}")
            given[k.strip()] = v.strip()
    return eff, eff.values(given, where=f"{where} {text}", dose=dose)
