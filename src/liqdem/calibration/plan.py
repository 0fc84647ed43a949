"""What a calibration runs and measures: the knobs, the settings of the DEM tests, the DEM test that
stands for each measured test, and the measured observables.

**The tests.** Every measured test becomes a DEM test at its condition (:func:`plan_of`): a
cyclic time series or a Wöhler point is a strain-controlled cyclic test at its confining pressure
and amplitude (to three significant digits: a time series gives the median of its peak strains;
run to the measured N_U times ``cycles_factor``, or as many cycles as the time
series has); a monotonic curve is a compression to its largest strain at its ``p0_kPa`` (else its
first ``p_kPa``), or an extension (``monotonic.extension``) to its most negative strain where its strain
falls, drained when the curve's volumetric strain ``eps_v_pct`` moves (by more than
:data:`DRAINED_EPS_V_PCT`), undrained otherwise, on a specimen at the curve's ``e0`` where it gives
one; a CSR–N point is a stress-controlled cyclic triaxial test
at its CSR and p'0, its N at the measured criterion, on a specimen at the measured void ratio
(one to one, the paper's reading of density; the base's ``sample.void_ratio`` where the point
gives none). Specimens may be smaller and the loading faster than the laboratory's
(:class:`Settings`: particles, specimens per test, rate factor).

**The observables** (:data:`SIGMA`), the same on both sides: ``N_U`` (interpolated between the
cycles around the onset, so that it is continuous in the parameters: the integer N_U is its
ceiling; of a CSR–N point, N at its criterion, interpolated between the cycles around the one
whose strain or r_u reaches the limit, :func:`n_criterion_continuous`), ``q_max_1_kPa``,
``asymmetry_1`` (-q_min/q_max) and ``secant_1_MPa`` of the first cycle, and ``q_backbone_kPa``,
the monotonic q at fixed fractions of the curve's largest strain (:data:`BACKBONE_FRACTIONS`: the
small ones are the stiffness, the large ones the strength); of an extension, at the same fractions of
its most negative strain, q < 0 on both sides (compression positive, as the runs' time series). The
error is ln(measured / model) (of the magnitudes for an extension's q; a difference for the asymmetry,
:func:`transform`).

**Knobs** (:func:`knob`): ``E`` (material.young_Pa, fitted in ln), ``friction``
(material.friction_deg), ``eta_r`` (material.rolling_limit) and any parameter of a DEM-level effect
of the registry, ``EFFECT.PARAM`` (or ``EFFECT`` for its first parameter): ``hertz.alpha``,
``k0-fabric.k0``, ``saturation.saturation`` ... Each has a finite-difference step, the unit in which
the optimiser moves.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from ..analysis.observables import is_extension
from ..config import Config, ConfigError, from_dict

SIGMA = {  # observable -> (error kind, default scale of its weighted residual)
    "N_U": ("ln ratio", 0.25),
    "q_max_1_kPa": ("ln ratio", 0.05),
    "asymmetry_1": ("difference", 0.05),
    "secant_1_MPa": ("ln ratio", 0.1),
    "q_backbone_kPa": ("ln ratio", 0.05),
}
BACKBONE_FRACTIONS = (0.02, 0.05, 0.1, 0.25, 0.5, 1.0)
# a measured curve whose volumetric strain moves by more than this (percent) was drained
DRAINED_EPS_V_PCT = 0.02
FIRST_CYCLE = ("q_max_1_kPa", "asymmetry_1", "secant_1_MPa")


class CalibrationError(ConfigError):
    """Measurements, knobs or settings that cannot be calibrated as asked (bad input)."""


class RunFailed(RuntimeError):
    """A DEM run of an evaluation failed (diverged) or no specimen could be made: not bad input."""


@dataclass(frozen=True)
class Knob:
    """A parameter of the DEM model that calibration may move. ``key``: the config key of a base
    knob; ``effect``/``param``: a DEM-level effect's parameter. ``step``: the finite-difference
    step and the optimiser's unit (in ln for a ``log`` knob)."""

    name: str
    help: str
    step: float
    lo: float
    hi: float
    log: bool = False
    key: str | None = None
    effect: str | None = None
    param: str | None = None

    def to_x(self, value: float, origin: float) -> float:
        return (math.log(value / origin) if self.log else value - origin) / self.step

    def from_x(self, x: float, origin: float) -> float:
        return origin * math.exp(x * self.step) if self.log else origin + x * self.step

    def stepped(self, value: float) -> tuple[float, float]:
        """The value one finite-difference step from ``value`` (up, or down where up passes ``hi``) and the
        step's sign."""
        up = self.from_x(1.0, value)
        return (up, 1.0) if up <= self.hi else (self.from_x(-1.0, value), -1.0)


BASE_KNOBS = {
    "E": Knob("E", "contact Young modulus material.young_Pa (Pa), fitted in ln", 0.1, 1e6, 1e11, True,
              key="material.young_Pa"),
    "friction": Knob("friction", "interparticle friction angle of the tests material.friction_deg (deg)", 1.0,
                     1.0, 60.0, key="material.friction_deg"),
    "eta_r": Knob("eta_r", "rolling limit material.rolling_limit", 0.02, 0.0, 2.0, key="material.rolling_limit"),
}


def knob(name: str) -> Knob:
    """The knob called ``name``: a base knob or ``EFFECT.PARAM`` / ``EFFECT`` of a DEM-level effect."""
    from .. import effects as fx

    text = str(name).strip()
    if text in BASE_KNOBS:
        return BASE_KNOBS[text]
    ename, _, pname = text.partition(".")
    try:
        eff = fx.get(ename, "knob")
    except fx.EffectError:
        dem = [e.name for e in fx.at_level("dem")]
        raise CalibrationError(f"knob {text!r}: unknown; allowed {', '.join(BASE_KNOBS)} or EFFECT.PARAM of a "
                               f"DEM-level effect ({', '.join(dem)})") from None
    if eff.level != "dem":
        raise CalibrationError(f"knob {text!r}: {eff.name} is a {eff.level}-level effect; DEM calibration takes "
                               f"the DEM-level ones ({', '.join(e.name for e in fx.at_level('dem'))})")
    par = eff.params[0] if not pname else next((p for p in eff.params if p.name == pname), None)
    if par is None:
        raise CalibrationError(f"knob {text!r}: {eff.name} has no parameter {pname!r}; it has "
                               f"{', '.join(p.name for p in eff.params)}")
    span = abs(par.dose - par.default) or 1.0
    lo = par.lo if par.lo is not None else -1e9
    hi = par.hi if par.hi is not None else 1e9
    return Knob(f"{eff.name}.{par.name}", par.help, 0.2 * span, lo, hi, effect=eff.name, param=par.name)


def values_of(cfg: Config, knobs) -> dict[str, float]:
    """The knobs' values in a configuration."""
    from ..effects import values_in

    out = {}
    d = cfg.to_dict()
    for k in knobs:
        if k.key:
            section, key = k.key.split(".")
            out[k.name] = float(d[section][key])
        else:
            out[k.name] = float(values_in(k.effect, cfg)[k.param])
    return out


def apply(base: dict, values: dict[str, float]) -> dict:
    """The nested configuration ``base`` with the knobs set to ``values`` (knob name -> value)."""
    import copy

    from .. import effects as fx
    from ..effects import values_in

    data = copy.deepcopy(base)
    cfg = from_dict(data)
    by_effect: dict[str, dict] = {}
    for name, v in values.items():
        k = knob(name)
        if not k.lo <= v <= k.hi:
            raise CalibrationError(f"knob {name} = {v:g}: allowed {k.lo:g} .. {k.hi:g}")
        if k.key:
            section, key = k.key.split(".")
            data[section][key] = float(v)
            if k.name == "eta_r":
                data["material"]["rolling"] = True
        else:
            by_effect.setdefault(k.effect, values_in(k.effect, cfg))[k.param] = float(v)
    for ename, vals in by_effect.items():
        for dotted, v in fx.get(ename).config_overrides(**vals).items():
            section, key = dotted.split(".")
            data[section][key] = v
    from_dict(data)  # validate
    return data


@dataclass
class Settings:
    """How the measured tests are run in the DEM (every figure of a calibration depends on these)."""

    particles: int = 500
    specimens: int = 1
    seed: int = 1
    rate_factor: float = 10.0
    max_cycles: int = 60
    cycles_factor: float = 2.0
    void_ratio_tolerance: float = 0.02

    def check(self) -> Settings:
        rules = {"particles": (50, "an integer >= 50"), "specimens": (1, "an integer >= 1"),
                 "seed": (0, "an integer >= 0"), "max_cycles": (1, "an integer >= 1")}
        for name, (lo, text) in rules.items():
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or v < lo:
                raise CalibrationError(f"--{name.replace('_', '-')} {v!r}: allowed {text}")
        for name in ("rate_factor", "cycles_factor", "void_ratio_tolerance"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise CalibrationError(f"--{name.replace('_', '-')} {v!r}: allowed a number > 0")
        if self.cycles_factor < 1:
            raise CalibrationError(f"--cycles-factor {self.cycles_factor!r}: allowed >= 1")
        return self


@dataclass(frozen=True)
class PlanTest:
    """One DEM test standing for one measured test."""

    test_id: str
    kind: str  # cyclic | monotonic | csr (a stress-controlled cyclic test)
    p0_kPa: float
    strain_pct: float  # amplitude, or the final strain of a monotonic test (0 for a csr test)
    cycles: int = 0
    points: tuple[float, ...] = ()  # strains (%) of the backbone observables
    csr: float = 0.0  # a csr test's cyclic stress ratio q_ampl / (2 p'0)
    criterion: str = ""  # a csr test's criterion of N (cyclic.criterion)
    void_ratio: float = 0.0  # the specimen's void ratio (0: the base configuration's)
    drained: bool = False  # a monotonic test: drained (else undrained, at constant volume)
    # a monotonic test: an extension (monotonic.extension; strain_pct is then its magnitude, the points < 0)
    extension: bool = False

    @property
    def label(self) -> str:
        """The test's loading in a few characters: ``0.1 %``, ``-15 %`` (an extension) or ``CSR 0.2``."""
        if self.kind == "csr":
            return f"CSR {self.csr:g}"
        return f"-{self.strain_pct:g} %" if self.extension else f"{self.strain_pct:g} %"

    @property
    def sign(self) -> float:
        """The sign of the test's axial strain and q: -1 for an extension, else 1."""
        return -1.0 if self.extension else 1.0


def n_u_continuous(q_max, delta_f: float) -> float | None:
    """N_U interpolated linearly in q_max / q_max(1) between the last cycle above delta_f and the
    first at or below it (its ceiling is the integer N_U); None when no cycle reaches delta_f."""
    from ..cycles import liquefaction_cycle

    q = np.asarray(q_max, dtype=float)
    n = liquefaction_cycle(q, delta_f)
    if n is None:
        return None
    k = n - 1  # 0-based index of the onset cycle, k >= 1
    a, b = q[k - 1] / q[0], q[k] / q[0]
    frac = (a - delta_f) / (a - b) if a > b else 1.0
    return float(k + min(max(frac, 1e-9), 1.0))  # cycle numbers are 1-based: k + frac in (k, k + 1]


def n_criterion_continuous(figure, limit: float) -> float | None:
    """N at a stress-controlled test's criterion, continuous: the first cycle n whose ``figure`` (its
    single or double strain amplitude, or its largest r_u) reaches ``limit``, less the part of the
    cycle still to go, (limit - f(n-1)) / (f(n) - f(n-1)) interpolated with f(0) = 0 (the start: no
    strain, no pore pressure); in (n - 1, n], so that its ceiling is the integer N. None when no cycle
    reaches the limit."""
    f = np.asarray(figure, dtype=float)
    hit = np.nonzero(f >= limit)[0]
    if hit.size == 0:
        return None
    k = int(hit[0])  # 0-based: cycle k + 1
    before = float(f[k - 1]) if k else 0.0
    frac = (limit - before) / (f[k] - before) if f[k] > before else 1.0
    return float(k + min(max(frac, 1e-9), 1.0))


def plan_of(meas, settings: Settings, default_p0_kPa: float,
            csr_limits: dict | None = None) -> tuple[list[PlanTest], list[str]]:
    """The DEM tests of a :class:`~liqdem.measurements.MeasurementSet` and notes on how they were made.

    ``csr_limits``: None reads a CSR-N point's e0 one to one (the paper's reading); else a map from
    a point's p'0 (kPa, to 3 digits) to the DEM packing's own void-ratio limits there
    (:func:`liqdem.api.packing_limits`), and a point's specimen is prepared at the void ratio of its
    relative density ``Dr_pct`` between them."""
    tests, notes = [], []
    for t in meas.tests.itertuples():
        if not (np.isfinite(t.p0_kPa) and np.isfinite(t.strain_amp_pct)):
            notes.append(f"test {t.test_id}: no confining pressure or amplitude, left out")
            continue
        if np.isfinite(t.N_U) and not t.censored:
            cycles = max(int(math.ceil(settings.cycles_factor * t.N_U)), int(t.N_U) + 2)
        else:
            cycles = int(t.cycles_run) if np.isfinite(t.cycles_run) else settings.max_cycles
        if cycles > settings.max_cycles:
            notes.append(f"test {t.test_id}: {cycles} cycles wanted, capped at --max-cycles {settings.max_cycles}")
            cycles = settings.max_cycles
        amp = float(f"{t.strain_amp_pct:.3g}")  # a time series' median peak strain, to its nominal value
        tests.append(PlanTest(str(t.test_id), "cyclic", float(t.p0_kPa), amp, cycles))
    for tid, bb in meas.backbones.items():
        eps = bb["eps_zz_pct"].to_numpy(float)
        if "p0_kPa" in bb:
            p0 = float(bb["p0_kPa"].iloc[0])
        elif "p_kPa" in bb and float(bb["p_kPa"].iloc[0]) > 0:
            p0 = float(bb["p_kPa"].iloc[0])
        else:
            p0 = default_p0_kPa
            notes.append(f"monotonic test {tid}: no p_kPa, run at sample.pressure_kPa = {p0:g}")
        extension = is_extension(eps)  # the reader has checked that the strain goes one way
        top = float(eps.min() if extension else eps.max())
        if extension and not top < 0:
            raise CalibrationError(f"monotonic test {tid}: its strain falls, to eps_zz_pct {top:g}; the DEM runs an "
                                   f"extension from 0, allowed a falling curve that reaches a strain < 0")
        if not extension and not top > 0:
            raise CalibrationError(f"monotonic test {tid}: largest eps_zz_pct {top:g}; the DEM runs a compression, "
                                   f"allowed a curve that reaches a strain > 0")
        ev = bb["eps_v_pct"].to_numpy(float) if "eps_v_pct" in bb else np.zeros(1)
        drained = bool(np.nanmax(np.abs(ev)) > DRAINED_EPS_V_PCT)
        e0 = float(bb["e0"].iloc[0]) if "e0" in bb and np.isfinite(bb["e0"].iloc[0]) else 0.0
        if drained:
            notes.append(f"monotonic test {tid}: drained (its volumetric strain reaches "
                         f"{np.nanmax(np.abs(ev)):.3g} %)")
        tests.append(PlanTest(str(tid), "monotonic", p0, abs(top), 0, tuple(f * top for f in BACKBONE_FRACTIONS),
                              void_ratio=float(f"{e0:.3g}") if e0 else 0.0, drained=drained, extension=extension))
    for t in meas.csr.itertuples():
        if t.test_type != "triaxial":
            notes.append(f"CSR-N point {t.test_id}: a {t.test_type} test; calibrate runs stress-controlled triaxial "
                         f"tests only, left out")
            continue
        cycles = max(int(math.ceil(settings.cycles_factor * t.N_U)), int(t.N_U) + 2)
        if cycles > settings.max_cycles:
            notes.append(f"CSR-N point {t.test_id}: {cycles} cycles wanted, capped at --max-cycles "
                         f"{settings.max_cycles}")
            cycles = settings.max_cycles
        if csr_limits is None:
            e0 = float(f"{t.e0:.3g}") if np.isfinite(t.e0) else 0.0  # to 3 digits: points at one e0 share specimens
        else:
            e0 = void_ratio_at_relative_density(t, csr_limits)
        tests.append(PlanTest(str(t.test_id), "csr", float(t.p0_kPa), 0.0, cycles, csr=float(t.CSR),
                              criterion=str(t.criterion), void_ratio=e0))
    if not tests:
        raise CalibrationError(f"the measurements ({', '.join(meas.sources)}) hold no test the DEM can run")
    return tests, notes


def void_ratio_at_relative_density(point, csr_limits: dict) -> float:
    """The DEM void ratio (3 digits) of a CSR-N point's relative density ``Dr_pct`` between the
    packing's limits at its p'0 (``csr_limits``: p'0 -> {e_min, e_max})."""
    from ..protocols.limits import void_ratio_of

    dr = float(getattr(point, "Dr_pct", math.nan))
    if not np.isfinite(dr):
        raise CalibrationError(f"CSR-N point {point.test_id}: no Dr_pct; --density Dr reads each point's relative "
                               f"density (give Dr_pct, or --density e0)")
    limits = csr_limits[round(float(point.p0_kPa), 3)]
    return float(f"{void_ratio_of(limits, dr / 100.0):.3g}")


# observables that keep the test's sign (an extension's q < 0 on both sides): their ln ratio is that of
# the magnitudes (the model's value has the test's sign by construction, Evaluator._point_rows)
SIGNED = ("q_backbone_kPa",)


def transform(obs: str, v):
    """A value of ``obs`` on the scale its error is taken in: ln for a ln-ratio observable (NaN where
    not > 0; of the magnitude for a :data:`SIGNED` one, NaN at 0), itself for a difference."""
    v = np.asarray(v, dtype=float)
    if obs in SIGNED:
        v = np.abs(v)
    if SIGMA[obs][0] == "ln ratio":
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(v > 0, np.log(np.where(v > 0, v, 1.0)), np.nan)
    return v


def transform_rows(observables, v) -> np.ndarray:
    """:func:`transform` of each row's value by its own observable."""
    observables, v = np.asarray(observables), np.asarray(v, dtype=float)
    out = np.empty(len(v))
    for obs in pd.unique(observables):
        sel = observables == obs
        out[sel] = transform(obs, v[sel])
    return out


def interp_curve(points, eps, q) -> np.ndarray:
    """q of a monotonic curve (``eps``, ``q``: its axial strain one way, rising or falling) at the strains
    ``points``, linear between its rows."""
    eps, q = np.asarray(eps, dtype=float), np.asarray(q, dtype=float)
    if is_extension(eps):  # np.interp wants rising strains
        eps, q = eps[::-1], q[::-1]
    return np.interp(points, eps, q)


def measured_observables(meas, plan: list[PlanTest], delta_f: float = 0.1) -> pd.DataFrame:
    """One row per (test, observable, x) of the measurements, with the test's condition."""
    rows = []
    tests = meas.tests.set_index("test_id")
    points = meas.csr.set_index("test_id")
    for pt in plan:
        base = {"test_id": pt.test_id, "kind": pt.kind, "p0_kPa": pt.p0_kPa,
                "strain_amp_pct": pt.strain_pct if pt.kind != "csr" else math.nan}
        if pt.kind == "csr":  # an integer N says the criterion was met in cycle N: (N - 1, N], its middle
            rows.append(base | {"observable": "N_U", "x": 0.0, "measured": float(points.loc[pt.test_id, "N_U"]) - 0.5})
            continue
        if pt.kind == "monotonic":
            bb = meas.backbones[pt.test_id]
            q = interp_curve(pt.points, bb["eps_zz_pct"].to_numpy(float), bb["q_kPa"].to_numpy(float))
            rows += [base | {"observable": "q_backbone_kPa", "x": float(x), "measured": float(v)}
                     for x, v in zip(pt.points, q, strict=True)]
            if pt.extension and not (q < 0).all():
                x, v = next((x, v) for x, v in zip(pt.points, q, strict=True) if not v < 0)
                raise CalibrationError(f"test {pt.test_id}: measured q_backbone_kPa at {x:.4g} % = {v:g}; an "
                                       f"extension's q is compared in ln of its magnitude, allowed < 0")
            continue
        t = tests.loc[pt.test_id]
        n_u = float(t["N_U"]) if np.isfinite(t["N_U"]) and not t["censored"] else math.nan
        cont = None
        if pt.test_id in meas.cycles and np.isfinite(n_u):
            cont = n_u_continuous(meas.cycles[pt.test_id]["q_max_kPa"], delta_f)
            cont = cont if cont is not None and math.ceil(cont) == round(n_u) else None
        # an integer N_U (a Wöhler point) says the onset fell in (N - 1, N]: its middle, as the continuous one
        n_u = cont if cont is not None else n_u - 0.5
        if np.isfinite(n_u):
            rows.append(base | {"observable": "N_U", "x": 0.0, "measured": n_u})
        for obs in FIRST_CYCLE:
            v = float(t[obs]) if obs in t and t[obs] is not None else math.nan
            if np.isfinite(v):
                rows.append(base | {"observable": obs, "x": 0.0, "measured": v})
    extensions = {pt.test_id for pt in plan if pt.kind == "monotonic" and pt.extension}
    for r in rows:
        if SIGMA[r["observable"]][0] == "ln ratio" and not r["measured"] > 0 and \
                not (r["test_id"] in extensions and r["observable"] in SIGNED):  # checked < 0 above
            at = f" at {r['x']:.4g} %" if r["observable"] == "q_backbone_kPa" else ""
            raise CalibrationError(f"test {r['test_id']}: measured {r['observable']}{at} = {r['measured']:g}; its "
                                   f"error is a ln ratio, allowed > 0")
    return pd.DataFrame(rows, columns=["test_id", "kind", "p0_kPa", "strain_amp_pct", "observable", "x",
                                       "measured"])




def synthetic_plan(pressures, strains, cycles: int, monotonic_pct: float | None,
                   extension_pct: float | None = None) -> list[PlanTest]:
    """The tests of a DEM-made measurement set: a cyclic test of ``cycles`` cycles at every (pressure,
    amplitude), a monotonic compression to ``monotonic_pct`` and an undrained extension to an axial
    strain of ``-extension_pct`` at every pressure (None: none)."""
    plan = []
    for p0 in pressures:
        for eps in strains:
            plan.append(PlanTest(f"cyc-{p0:g}kPa-{eps:g}pct", "cyclic", float(p0), float(eps), int(cycles)))
        for name, pct, extension in (("mono", monotonic_pct, False), ("ext", extension_pct, True)):
            if pct:
                top, sign = float(pct), -1.0 if extension else 1.0
                plan.append(PlanTest(f"{name}-{p0:g}kPa", "monotonic", float(p0), top, 0,
                                     tuple(sign * f * top for f in BACKBONE_FRACTIONS), extension=extension))
    return plan
