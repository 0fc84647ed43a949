"""The effects: named, switchable pieces of physics a liqdem model may lack.

- :mod:`~liqdem.effects.registry`: :class:`Effect`, :class:`Parameter`, the registry and its
  look-ups (:func:`get`, :func:`at_level`, :func:`parse_spec` ...);
- :mod:`~liqdem.effects.regression`: the regression-level effects (terms of the fatigue model);
- :mod:`~liqdem.effects.dem`: the DEM-level effects (configuration keys of the grain-scale model)
  and :func:`values_in`, the dose of an effect that a configuration holds;
- :mod:`~liqdem.effects.overrides`: ``--effect NAME[:param=value]`` as configuration overrides.

Importing this package registers every effect, the regression-level ones first. Nothing heavy is
imported (no numba, no pandas).
"""

from __future__ import annotations

# isort: off
# the order of registration is the order of every listing (liqdem effects): regression level first
from . import regression  # noqa: F401
from . import dem  # noqa: F401
# isort: on
from .dem import values_in
from .overrides import effect_overrides, effect_sets
from .registry import (
    LEVELS,
    OBSERVABLES,
    REGISTRY,
    Effect,
    EffectError,
    Parameter,
    at_level,
    by_term,
    get,
    parse_spec,
    register,
    term_column,
)

__all__ = [
    "LEVELS", "OBSERVABLES", "REGISTRY", "Effect", "EffectError", "Parameter", "at_level", "by_term",
    "effect_overrides", "effect_sets", "get", "parse_spec", "register", "term_column", "values_in",
]
