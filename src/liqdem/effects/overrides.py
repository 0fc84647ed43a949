"""``--effect NAME[:param=value,...]`` of ``liqdem sample``, ``cyclic`` and ``monotonic``: DEM-level
effects of the registry turned into configuration overrides.

``--effect hertz`` switches an effect on at its typical dose, ``--effect hertz:alpha=0.3`` at a
chosen one, ``--effect rolling:eta_r=0`` off. The overrides go where ``--set`` values go (and are
checked the same way), after them.
"""

from __future__ import annotations

from typing import Any

from .registry import EffectError, at_level, parse_spec


def effect_overrides(specs, where: str = "--effect") -> dict[str, Any]:
    """``["hertz:alpha=0.3", "k0-fabric"]`` -> {"material.stiffness_exponent": 0.3, "sample.k0": 0.5, ...}."""
    out: dict[str, Any] = {}
    for spec in specs or ():
        eff, values = parse_spec(spec, where)
        if eff.level != "dem" or eff.config_overrides is None:
            known = ", ".join(e.name for e in at_level("dem"))
            raise EffectError(f"{where} {spec}: {eff.name} is a {eff.level}-level effect; {where} takes the "
                              f"DEM-level ones: {known}")
        out.update(eff.config_overrides(**values))
    return out


def effect_sets(specs, where: str = "--effect") -> tuple[str, ...]:
    """The same as ``--set`` items: ("material.stiffness_exponent=0.3", ...)."""
    return tuple(f"{k}={str(v).lower() if isinstance(v, bool) else repr(v)}"
                 for k, v in effect_overrides(specs, where).items())
