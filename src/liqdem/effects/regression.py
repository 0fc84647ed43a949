"""The regression-level effects of the registry (:mod:`liqdem.effects.registry`): terms a fatigue
model can lack, each one design column of the Wöhler regression (paper eq. 6, ``ln_N_U``) or of the
shape of the degradation law (eq. 4, ``theta``) times its parameter.

A synthetic dose shifts the observable by ``param * (column - reference)``, so that switching an
effect on leaves the observable unchanged at the reference condition (100 kPa, the Ottawa F-65
mean grading, e0 = 0.608, N_U = 10).

Importing this module registers the effects (once; :mod:`liqdem.effects` imports it).
"""

from __future__ import annotations

import numpy as np

from .registry import Effect, Parameter, register

P_REF_KPA = 100.0
N_REF = 10.0  # theta = theta0 + k ln(N_U / N_REF): theta0 is theta at N_U = 10
EPS_REF_PCT = 0.1  # the Wöhler slope's change with pressure pivots about this amplitude


def _col(table, name: str) -> np.ndarray:
    return np.asarray(table[name], dtype=float)


def _ln_p0(t):
    return np.log(_col(t, "p0_kPa") / P_REF_KPA)


def _ln_eps_ln_p0(t):
    return np.log(_col(t, "strain_amp_pct") / EPS_REF_PCT) * np.log(_col(t, "p0_kPa") / P_REF_KPA)


def _ln_n_u(t):
    return np.log(_col(t, "N_U") / N_REF)


register(Effect(
    name="pressure", level="regression", observable="ln_N_U", needs=("p0_kPa", "strain_amp_pct"), aliases=("p0",),
    params=(Parameter("e", "change of ln N_U at eps = 0.1 % per unit ln(p0 / 100 kPa)", 0.0, -0.5,
                      term="ln_p0", column=_ln_p0),
            Parameter("h", "change of the Wöhler slope a per unit ln(p0 / 100 kPa)", 0.0, 0.8,
                      term="ln_eps_ln_p0", column=_ln_eps_ln_p0)),
    enters="ln N_U += e ln(p0_kPa/100) + h ln(eps_pct/0.1) ln(p0_kPa/100): level and slope a + h ln(p0/100) "
           "of the Wöhler curve depend on p0",
    physics="The grain skeleton's stiffness and contact forces grow with the confining pressure, so the same strain "
            "amplitude is a different fraction of the threshold strain for pore-pressure build-up: N_U and its "
            "dependence on the amplitude (the Wöhler slope) change with p0.",
    explain="The Wöhler curve depends on the confining pressure: a model calibrated at one pressure carries its "
            "level and its slope d ln N_U / d ln eps to other pressures unchanged, and the data say they change "
            "(by e and h per unit ln(p0 / 100 kPa)).",
    rises="N_U at 0.1 % grows with the confining pressure", falls="N_U at 0.1 % falls as the confining pressure grows",
))

register(Effect(
    name="cc", level="regression", observable="ln_N_U", needs=("CC_pct",), aliases=("coarse-content",),
    params=(Parameter("b", "coefficient of the coarse content CC (percent by mass coarser than 0.2 mm)", 0.0, -0.06,
                      "1/%", term="CC_pct", column=lambda t: _col(t, "CC_pct"), reference=57.7),),
    enters="ln N_U += b CC_pct",
    physics="A larger share of coarse grains (CC, percent coarser than 0.2 mm) changes the packing and the force "
            "chains that carry the load, and with them how fast the skeleton contracts in cyclic shear.",
    explain="N_U depends on the coarse content of the grading: the share of grains coarser than 0.2 mm. Two "
            "specimens of the same sand at the same void ratio but with different coarse content liquefy after "
            "different numbers of cycles.",
    rises="N_U grows with the coarse content", falls="N_U falls as the coarse content grows",
))

register(Effect(
    name="d80", level="regression", observable="ln_N_U", needs=("D80_mm",),
    params=(Parameter("c", "coefficient of D80 (mm)", 0.0, -20.0, "1/mm", term="D80_mm",
                      column=lambda t: _col(t, "D80_mm"), reference=0.277),),
    enters="ln N_U += c D80_mm",
    physics="The size of the coarsest grains (D80) sets the length of the strong force chains; a coarser upper "
            "grading makes the skeleton collapse in fewer cycles at the same void ratio (the paper's Table 7: c of "
            "about -23 per mm).",
    explain="N_U depends on D80, the sieve size that 80 % of the grains pass: the coarse end of the grading. This "
            "is the grading term the paper's regressions found strongest.",
    rises="N_U grows with D80 (coarser sand lasts longer)",
    falls="N_U falls as D80 grows (coarser sand liquefies sooner)",
))

register(Effect(
    name="cu", level="regression", observable="ln_N_U", needs=("Cu",), aliases=("uniformity",),
    params=(Parameter("f", "coefficient of the coefficient of uniformity Cu = D60/D10", 0.0, 1.5, term="Cu",
                      column=lambda t: _col(t, "Cu"), reference=1.67),),
    enters="ln N_U += f Cu",
    physics="A wider grading (larger Cu = D60/D10) lets small grains sit in the voids between large ones, which "
            "changes the number of load-carrying contacts per grain and the skeleton's tendency to contract.",
    explain="N_U depends on how uniform the grading is (Cu = D60/D10): well-graded and uniform sands at the same "
            "void ratio do not carry cyclic loading alike.",
    rises="N_U grows with Cu (better graded sand lasts longer)", falls="N_U falls as Cu grows",
))

register(Effect(
    name="e0", level="regression", observable="ln_N_U", needs=("e0",), aliases=("density", "void-ratio"),
    params=(Parameter("g", "coefficient of the initial void ratio e0", 0.0, -8.0, term="e0",
                      column=lambda t: _col(t, "e0"), reference=0.608),),
    enters="ln N_U += g e0",
    physics="A looser specimen (higher void ratio e0) contracts more in shear, so under undrained loading its pore "
            "pressure builds up faster and it liquefies in fewer cycles.",
    explain="N_U depends on the initial density: specimens prepared looser or denser than the model's reference "
            "(e0 = 0.608) liquefy after fewer or more cycles than it predicts.",
    rises="N_U grows with the void ratio (unusual: looser lasts longer)",
    falls="N_U falls as the void ratio grows (looser sand liquefies sooner)",
))

register(Effect(
    name="theta-n", level="regression", observable="theta", needs=("N_U",), aliases=("degradation-shape",),
    params=(Parameter("k", "change of theta per unit ln(N_U / 10)", 0.0, -0.09, term="ln_N_U", column=_ln_n_u),),
    enters="theta = theta0 + k ln(N_U/10) in eq. 4",
    physics="Tests that last many cycles keep their strength longer and then collapse (a concave degradation curve, "
            "theta < 1), short ones degrade almost linearly (theta near 1): the shape of the degradation curve "
            "depends on N_U (the paper's Tables 5-6).",
    explain="The curve shape parameter theta of the degradation law is not one number: it changes with the number of "
            "cycles to liquefaction. A single theta makes the predicted strength fall too early in long tests and "
            "too late in short ones.",
    rises="theta grows with N_U (long tests degrade more linearly)",
    falls="theta falls as N_U grows (long tests hold their strength, then collapse)",
))

