"""The DEM-level effects of the registry (:mod:`liqdem.effects.registry`): grain-scale physics the
paper's model lacks or may switch off, each a set of configuration keys.

Each effect maps its parameters to configuration overrides (``config_overrides(**values) ->
{"section.key": value}``, applied with :func:`liqdem.config.load`); with every parameter at its
default the effect is absent. For the effects the paper's model lacks (hertz, k0-fabric,
saturation, twisting-limit, restitution, partial-slip) and for rolling-stiffness (the paper's alpha_r = 2 as it
stands) "absent" is the configuration's own default, so the
overrides change nothing: the run is the paper's model bit for bit and shares its cached
specimen. Two effects are part of the paper's model already, ``rolling`` (eta_r = 0.15) and
``twisting`` (alpha_tw = 2, elastic): their absent value switches them off, and the default
configuration holds them at their typical dose. :func:`values_in` reads any effect's parameters
out of a configuration, so a caller can tell which effects a model holds and at what dose.

Which level each acts on, in the configuration: ``material.*`` (the contact law: every test, and
preparation), ``sample.*`` (preparation only: a new specimen) and ``cyclic.*``/``monotonic.*``
(the undrained tests).

Importing this module registers the effects (once; :mod:`liqdem.effects` imports it, after the
regression-level ones).
"""

from __future__ import annotations

from ..config import Config
from .registry import REGISTRY, Effect, Parameter, get, register


def _rolling(eta_r: float) -> dict:
    if eta_r == 0.0:
        return {"material.rolling": False}
    return {"material.rolling": True, "material.rolling_limit": eta_r}


def _twisting(alpha_tw: float) -> dict:
    if alpha_tw == 0.0:
        return {"material.twisting": False}
    return {"material.twisting": True, "material.twisting_stiffness": alpha_tw}


def _k0(k0: float, unload: float = 1.0) -> dict:
    if k0 == 1.0:
        return {"sample.k0": 1.0}  # the default: isotropic, whatever unload says
    return {"sample.k0": k0, "sample.k0_unload": bool(unload)}


def _saturation(saturation: float, pore_pressure_kPa: float = 200.0) -> dict:
    out = {}
    for section in ("cyclic", "monotonic"):
        out[f"{section}.saturation"] = saturation
        out[f"{section}.pore_pressure_kPa"] = pore_pressure_kPa
    return out


EFFECTS = (
    Effect(
        name="hertz", level="dem", aliases=("hertz-mindlin",),
        params=(Parameter("alpha", "stiffness exponent: tangent contact stiffness ~ overlap^alpha (0.5: Hertz)",
                          0.0, 0.5, "", 0.0, 1.0),),
        config_overrides=lambda alpha: {"material.stiffness_exponent": alpha},
        enters="material.stiffness_exponent = alpha: k = kn (delta/delta_ref)^alpha, Fn = k delta/(1+alpha), "
               "ks = nu k; delta_ref = (1+alpha) p_ref (Ri+Rj)^2 / kn, p_ref = material.stiffness_reference_kPa",
        physics="Real grains touch on a contact area that grows with the load (Hertz-Mindlin), so each contact "
                "stiffens as it is pressed and the skeleton's stiffness grows with the confining pressure, "
                "about as p^(alpha/(1+alpha)) (p^(1/3) for Hertz); the linear law's stiffness is the same at "
                "every pressure.",
        explain="The specimen's stiffness should depend on the confining pressure. A linear contact law "
                "calibrated at 100 kPa keeps its stiffness at 200 kPa; with Hertz-like contacts the specimen at "
                "the reference pressure keeps about the calibrated stiffness, and a specimen at a higher "
                "pressure is stiffer (and one at a lower pressure softer).",
        rises="alpha > 0: the skeleton stiffens with pressure (softer below p_ref, stiffer above)",
        falls="alpha cannot fall below 0, the linear law",
    ),
    Effect(
        name="k0-fabric", level="dem", aliases=("k0", "fabric", "anisotropy"),
        params=(Parameter("k0", "sigma_xx / sigma_zz = sigma_yy / sigma_zz held during consolidation", 1.0, 0.5,
                          "", 0.05, 5.0),
                Parameter("unload", "1: return to the isotropic pressure before the test (only the fabric "
                                    "differs); 0: test from the K0 stress state", 1.0, 1.0, "", 0.0, 1.0)),
        config_overrides=_k0,
        enters="sample.k0 = k0, sample.k0_unload = unload: preparation servoes sigma_xx = sigma_yy = k0 sigma_zz "
               "at the mean stress p0 through compression and friction reduction (then back to p0 isotropic)",
        physics="Sand deposited and consolidated under one-dimensional (K0) conditions has more contacts and "
                "stronger force chains along the vertical than across it; this fabric anisotropy stays after the "
                "stresses are made isotropic and makes the response to triaxial compression and extension "
                "differ.",
        explain="The specimens were consolidated anisotropically: their contact network is oriented along the "
                "axis of consolidation (F_zz > F_xx in the run's fabric tensor). Compression and extension half "
                "cycles then do not mirror each other, the loop is asymmetric and the pore pressure builds up at "
                "another rate than in an isotropically prepared specimen.",
        rises="k0 > 1: more contacts across the axis, stiffer and stronger in extension than in compression",
        falls="k0 < 1: more contacts along the axis, stiffer and stronger in compression than in extension",
    ),
    Effect(
        name="saturation", level="dem", aliases=("partial-saturation", "fluid-compressibility"),
        params=(Parameter("saturation", "degree of saturation S of the pores", 1.0, 0.999, "", 0.5, 1.0),
                Parameter("pore_pressure_kPa", "absolute pore pressure of the gas (atmosphere + back pressure)",
                          200.0, 200.0, "kPa", 1.0, None)),
        config_overrides=_saturation,
        enters="cyclic.saturation, monotonic.saturation = S: undrained tests let the volume change as "
               "eps_v = C (p0 - p'), C = 1/K_f - 1/K_w = (1-S)(1/p_abs - 1/K_w) (Wood's mixture)",
        physics="A little gas in the pores makes the pore fluid compressible (Wood: 1/K_f = S/K_w + (1-S)/p_abs), "
                "so an undrained specimen is not held at constant volume: it contracts as the pore pressure "
                "rises (dV/V = -du/K_f), which slows the build-up of pore pressure.",
        explain="The specimens were not fully saturated, or the test system was compliant: the volume changed "
                "during undrained loading. A constant-volume model then builds up pore pressure too fast and "
                "liquefies in too few cycles, most at small strain amplitudes.",
        rises="saturation cannot rise above 1, the incompressible pore fluid of constant volume",
        falls="less saturated: the volume follows the pore fluid, pore pressure builds up slower, more cycles "
              "to liquefaction",
    ),
    Effect(
        name="rolling", level="dem", aliases=("rolling-resistance",),
        params=(Parameter("eta_r", "rolling limit |Mr| <= eta_r min(Ri,Rj) Fn (0: no rolling resistance; "
                                   "negative: no limit)", 0.0, 0.15, "", -1.0, None),),
        config_overrides=_rolling,
        enters="material.rolling = eta_r > 0, material.rolling_limit = eta_r (kr = alpha_r ks Ri Rj); in the "
               "paper's model at eta_r = 0.15",
        physics="Angular grains and contact areas resist rolling: a moment up to eta_r min(Ri,Rj) Fn opposes the "
                "relative rotation of touching spheres, standing in for the shape of real sand grains.",
        explain="The grains resist rolling over each other more (or less) than the model assumes: rolling "
                "resistance sets how much the skeleton can rearrange without sliding, its strength and its "
                "contractancy in cyclic shear (the paper calibrates eta_r to the number of cycles).",
        rises="more rolling resistance: a stronger, more dilative skeleton",
        falls="a negative eta_r: rolling resisted elastically without a limit",
    ),
    Effect(
        name="rolling-stiffness", level="dem", aliases=("rolling-spring", "contact-width"),
        params=(Parameter("alpha_r", "rolling stiffness kr = alpha_r ks Ri Rj (the paper's model: 2, YADE's alphaKr)",
                          2.0, 0.25, "", 0.0, None),),
        config_overrides=lambda alpha_r: {"material.rolling_stiffness": alpha_r},
        enters="material.rolling_stiffness = alpha_r (kr = alpha_r ks Ri Rj); the rolling limit eta_r min(Ri,Rj) Fn "
               "unchanged, reached at the relative rotation eta_r min(Ri,Rj) Fn / kr",
        physics="How stiffly a contact resists rolling and how large a moment it can carry are two properties of "
                "the grains' shape: the stiffness grows with the square of the contact's width, the limit with "
                "the eccentricity of its normal force (Iwashita and Oda 1998). Ai et al. (2011) tie the two as "
                "kr = 2.25 kn eta_r^2 R^2, i.e. alpha_r = 2.25 eta_r^2 kn/ks, 0.25 for eta_r = 0.15 and ks/kn = "
                "0.2; the paper's model takes YADE's alpha_r = 2, eight times stiffer. A softer rolling spring "
                "lets small rotations roll nearly freely and brings the limit in only at larger ones.",
        explain="The grains resist small rolling rotations less (or more) stiffly than the model assumes, apart from "
                "how much rolling resistance they have: the rolling stiffness sets how much rotation the contacts "
                "take before their rolling limit acts, so it moves the response at small cyclic strains (how fast "
                "pore pressure builds) while the rolling limit keeps the large-strain strength.",
        rises="stiffer rolling: the rolling limit acts at smaller rotations, from the smallest strains on",
        falls="softer rolling: small rotations roll nearly freely, the rolling limit acts only at larger ones",
    ),
    Effect(
        name="twisting", level="dem", aliases=("twisting-resistance",),
        params=(Parameter("alpha_tw", "twisting stiffness ktw = alpha_tw ks Ri Rj (0: no twisting resistance)",
                          0.0, 2.0, "", 0.0, None),),
        config_overrides=_twisting,
        enters="material.twisting = alpha_tw > 0, material.twisting_stiffness = alpha_tw; in the paper's model "
               "(YADE's CohFrictMat default) at alpha_tw = 2, elastic",
        physics="Touching grains resist spinning against each other about their contact normal with a moment "
                "ktw times the relative twist.",
        explain="The resistance of contacts to relative spin matters: with it the skeleton is stiffer against "
                "rearrangements that twist contacts.",
        rises="more twisting resistance: a stiffer skeleton",
        falls="alpha_tw cannot fall below 0, no twisting resistance",
    ),
    Effect(
        name="twisting-limit", level="dem", aliases=("twisting-plastic",),
        params=(Parameter("eta_tw", "twisting limit |Mt| <= eta_tw min(Ri,Rj) Fn (negative: elastic, no limit)",
                          -1.0, 0.15, "", -1.0, None),),
        config_overrides=lambda eta_tw: {"material.twisting_limit": eta_tw},
        enters="material.twisting_limit = eta_tw (YADE's etaTwist; -1: no limit)",
        physics="The twisting moment of a contact cannot grow without bound: like friction and rolling it is "
                "capped by the normal force, eta_tw min(Ri,Rj) Fn, beyond which the contact spins plastically "
                "and dissipates energy.",
        explain="The contacts' twisting moments are capped (plastic twisting): an elastic twisting spring "
                "without a limit stores and returns energy that real contacts dissipate.",
        rises="a higher cap: closer to the elastic twisting of YADE's default",
        falls="a negative eta_tw: no cap (elastic)",
    ),
    Effect(
        name="partial-slip", level="dem", aliases=("mindlin-deresiewicz", "micro-slip"),
        params=(Parameter("m", "partial-slip exponent: shear stiffness while loading ks (1 - |Fs|/(tan(phi) Fn))^m "
                               "(1/3: Mindlin-Deresiewicz)", 0.0, 1.0 / 3.0, "", 0.0, 0.9),),
        config_overrides=lambda m: {"material.slip_exponent": m},
        enters="material.slip_exponent = m: an increment that loads the shear spring acts at ks (1 - |Fs|/(tan(phi) "
               "Fn))^m, one that unloads it at ks; the Coulomb limit reached at the shear displacement "
               "tan(phi) Fn / ((1-m) ks)",
        physics="Two elastic grains pressed together and then sheared do not stick and then slide at once: slip "
                "starts at the rim of the contact area and spreads inwards as the shear force grows (Mindlin and "
                "Deresiewicz 1953), so the contact's shear stiffness falls from its elastic value to zero as the "
                "force approaches the Coulomb limit, as (1 - |Fs|/(mu Fn))^(1/3), and a load cycle dissipates "
                "energy at any amplitude. The linear law is elastic up to the limit and then slides at once.",
        explain="The contacts' shear response should be nonlinear before they slide: the specimen's stiffness "
                "should fall and its damping rise gradually with the strain amplitude (micro-slip), where the linear "
                "law keeps every contact elastic until it slides. Contacts that carry shear load soften from the "
                "smallest strains on, the energy lost per cycle grows most at small amplitudes, and the strength at "
                "large strain falls a little (contacts not yet sliding mobilise less than the full friction).",
        rises="m > 0: contacts soften as they approach sliding, from the smallest shear forces on (1/3: "
              "Mindlin-Deresiewicz)",
        falls="m cannot fall below 0, the linear law (elastic up to sliding)",
    ),
    Effect(
        name="restitution", level="dem", aliases=("viscous-damping", "dashpot"),
        params=(Parameter("restitution", "coefficient of restitution of a normal dashpot (1: none)", 1.0, 0.5, "",
                          0.14, 1.0),),
        config_overrides=lambda restitution: {"material.restitution": restitution},
        enters="material.restitution = e: a normal dashpot Fd = -2 beta sqrt(m* k) vn beside the local damping, "
               "beta from e, the total normal force never tensile",
        physics="Colliding grains lose part of their approach velocity (restitution e < 1) to plastic "
                "deformation and waves at the contact; a viscous dashpot at each contact dissipates it, in "
                "proportion to the normal relative velocity.",
        explain="The model lacks dissipation at the contacts in proportion to their velocity: Cundall's local "
                "damping alone acts on the particles' accelerations and leaves collisions elastic.",
        rises="restitution cannot exceed 1, no dashpot",
        falls="lower restitution: more viscous dissipation at the contacts",
    ),
)

for _effect in EFFECTS:
    if _effect.name not in REGISTRY:
        register(_effect)


def values_in(name: str, cfg: Config) -> dict:
    """The parameters of the DEM-level effect ``name`` that the configuration ``cfg`` holds (its
    defaults where the effect is absent), e.g. ``{"eta_r": 0.15}`` for rolling in the paper's model."""
    m, s = cfg.material, cfg.sample
    table = {
        "hertz": lambda: {"alpha": m.stiffness_exponent},
        "k0-fabric": lambda: {"k0": s.k0, "unload": 1.0 if (s.k0_unload or s.k0 == 1.0) else 0.0},
        "saturation": lambda: {"saturation": cfg.cyclic.saturation,
                               "pore_pressure_kPa": cfg.cyclic.pore_pressure_kPa},
        "rolling": lambda: {"eta_r": m.rolling_limit if m.rolling else 0.0},
        "rolling-stiffness": lambda: {"alpha_r": m.rolling_stiffness},
        "twisting": lambda: {"alpha_tw": m.twisting_stiffness if m.twisting else 0.0},
        "twisting-limit": lambda: {"eta_tw": m.twisting_limit},
        "restitution": lambda: {"restitution": m.restitution},
        "partial-slip": lambda: {"m": m.slip_exponent},
    }
    eff = get(name)
    if eff.name not in table:
        raise KeyError(f"{name}: not a DEM-level effect of this module")
    return table[eff.name]()
