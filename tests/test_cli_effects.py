"""The DEM-level effects of the registry and ``--effect`` (their configuration overrides)."""

from __future__ import annotations

import pytest

from liqdem.config import load, parse_set
from liqdem.effects import EffectError, at_level, effect_overrides, effect_sets, get

NAMES = ("hertz", "k0-fabric", "saturation", "rolling", "rolling-stiffness", "twisting", "twisting-limit",
         "restitution", "partial-slip")
IN_THE_PAPERS_MODEL = ("rolling", "twisting")


@pytest.fixture(autouse=True, scope="module")
def dem_effects():
    """liqdem.effects.dem, the DEM-level effects (liqdem.effects registers every level on import)."""
    import liqdem.effects.dem as module

    return module


def test_the_dem_effects_are_registered():
    assert {e.name for e in at_level("dem")} >= set(NAMES)
    for name in NAMES:
        eff = get(name)
        assert eff.level == "dem" and eff.physics and eff.enters and eff.explain
        assert eff.config_overrides is not None


@pytest.mark.parametrize("name", NAMES)
def test_absent_and_dosed(name, dem_effects):
    eff = get(name)
    default = load(None).to_dict()
    absent = load(None, eff.config_overrides(**eff.values())).to_dict()
    dosed_values = eff.values(dose=True)
    dosed = load(None, eff.config_overrides(**dosed_values))
    if name in IN_THE_PAPERS_MODEL:
        # absent switches it off; the paper's model holds it at its typical dose
        assert absent != default
        assert dosed.to_dict() == default
        assert eff.values(dose=True) == dem_effects.values_in(name, load(None))
    else:
        assert absent == default  # nothing changes: same numbers, same cached specimen
        assert dosed.to_dict() != default
        assert eff.is_absent(dem_effects.values_in(name, load(None)))
    assert dem_effects.values_in(name, dosed) == dosed_values  # the overrides read back


def test_effect_overrides_and_sets():
    o = effect_overrides(["hertz:alpha=0.3", "k0-fabric", "saturation:saturation=0.99", "rolling:eta_r=0",
                          "restitution:restitution=0.7"])
    assert o["material.stiffness_exponent"] == 0.3
    assert o["sample.k0"] == 0.5 and o["sample.k0_unload"] is True
    assert o["cyclic.saturation"] == 0.99 and o["monotonic.saturation"] == 0.99
    assert o["material.rolling"] is False
    assert o["material.restitution"] == 0.7
    cfg = load(None, parse_set(effect_sets(["hertz:alpha=0.3", "k0-fabric:k0=0.6,unload=0",
                                            "twisting-limit:eta_tw=0.2", "twisting:alpha_tw=0"])))
    assert cfg.material.stiffness_exponent == 0.3
    assert cfg.sample.k0 == 0.6 and cfg.sample.k0_unload is False
    assert cfg.material.twisting_limit == 0.2 and cfg.material.twisting is False
    assert effect_overrides([]) == {}


@pytest.mark.parametrize("spec, words", [
    ("hertz:alpha=2", "allowed 0 .. 1"),
    ("nosuch", "unknown effect"),
    ("hertz:beta=1", "unknown parameter"),
    ("hertz:alpha", "expected NAME:param=value"),
    ("restitution:restitution=0.01", "allowed"),
])
def test_bad_effects_are_bad_input(spec, words):
    with pytest.raises(EffectError, match=words):
        effect_overrides([spec])


def test_regression_effects_are_refused():
    regression = at_level("regression")
    if not regression:
        pytest.skip("no regression-level effect registered")
    with pytest.raises(EffectError, match="DEM-level"):
        effect_overrides([regression[0].name])
