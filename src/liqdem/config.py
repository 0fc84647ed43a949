"""Typed configuration with the paper's Table 1 as defaults.

A configuration is a set of sections (dataclasses); every key has a type, a range or a set of
allowed values, a unit in its name and a line of help. TOML files and ``--set section.key=value``
overrides go through the same validation, which names the field, the value and what is allowed.
Units follow the command line: kPa, percent, mm, degrees; the protocols convert to SI.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


class ConfigError(ValueError):
    """Bad input: the message names the field, the value and what is allowed."""


def _f(default, help, lo=None, hi=None, lo_open=False, choices=None):
    return field(default=default, metadata={"help": help, "lo": lo, "hi": hi, "lo_open": lo_open,
                                            "choices": choices})


@dataclass
class Material:
    """Contact law and particles (YADE CohFrictMat names in brackets)."""

    young_Pa: float = _f(6.0e8, "contact Young modulus, kn = 2 E Ri Rj/(Ri+Rj) [young]", 0, None, True)
    stiffness_ratio: float = _f(0.2, "ks / kn [poisson]", 0, 10)
    rolling_stiffness: float = _f(2.0, "alpha_r: kr = alpha_r ks Ri Rj [alphaKr]", 0, None)
    twisting_stiffness: float = _f(2.0, "alpha_tw: ktw = alpha_tw ks Ri Rj [alphaKtw]", 0, None)
    rolling_limit: float = _f(0.15, "eta_r: |Mr| <= eta_r min(Ri,Rj) Fn; negative: no limit [etaRoll]", -1, None)
    twisting_limit: float = _f(-1.0, "eta_tw: |Mt| <= eta_tw min(Ri,Rj) Fn; negative: no limit [etaTwist]", -1, None)
    rolling: bool = _f(True, "rolling resistance on")
    twisting: bool = _f(True, "twisting resistance on")
    friction_deg: float = _f(17.0, "interparticle friction angle of the tests", 0, 89)
    density_kg_m3: float = _f(1.0e12, "particle density (scaled for quasi-static runs)", 0, None, True)
    damping: float = _f(0.2, "Cundall local damping coefficient", 0, 0.99)
    stiffness_exponent: float = _f(0.0, "alpha: pressure-dependent contact stiffness k = kn (delta/delta_ref)^alpha, "
                                        "Fn = k delta/(1+alpha); 0: linear law, 0.5: Hertz-Mindlin", 0, 1)
    stiffness_reference_kPa: float = _f(100.0, "p_ref: where the pressure-dependent stiffness equals the linear "
                                               "law's, delta_ref = (1+alpha) p_ref (Ri+Rj)^2 / kn", 0, None, True)
    restitution: float = _f(1.0, "coefficient of restitution of a viscous normal dashpot beside the local "
                                 "damping; 1: no dashpot", 0.14, 1)
    slip_exponent: float = _f(0.0, "m: partial slip (Mindlin-Deresiewicz), the shear stiffness while loading "
                                   "ks (1 - |Fs|/(tan(phi) Fn))^m, unloading ks; 0: none, 1/3: Mindlin-Deresiewicz",
                              0, 0.9)


@dataclass
class Sample:
    """Specimen preparation (paper, section 2.3)."""

    pressure_kPa: float = _f(100.0, "isotropic confining pressure", 0, None, True)
    void_ratio: float = _f(0.608, "target void ratio after friction reduction", 0, None, True)
    particles: int = _f(3000, "number of spheres", 2, 10_000_000)
    seed: int = _f(1, "seed of the random draw of radii and positions", 0, None)
    grading: str = _f("ottawa-f65", "grading curve: 'ottawa-f65' or a CSV file (diameter_mm, passing_pct)")
    draw: str = _f("mass", "read the grading as a distribution by mass or by number",
                   choices=("mass", "number"))
    gas_cell_mm: float = _f(40.0, "side of the cube holding the initial gas of particles", 0, None, True)
    compaction_friction_deg: float = _f(30.0, "friction angle during isotropic compression", 0, 89)
    void_ratio_tolerance: float = _f(0.003, "accepted |e - target|", 0, None, True)
    k0: float = _f(1.0, "anisotropic (K0) consolidation: sigma_xx = sigma_yy = k0 sigma_zz at the mean stress "
                        "pressure_kPa during compression and friction reduction; 1: isotropic", 0, 5, True)
    k0_unload: bool = _f(False, "after K0 consolidation return to the isotropic pressure before the test, so that "
                                "only the fabric differs")


@dataclass
class Numerics:
    """Time step, neighbour search, servo and equilibrium criteria."""

    dt_safety: float = _f(0.5, "time step as a fraction of the p-wave step min R / sqrt(E/rho)", 0, 1, True)
    skin: float = _f(0.3, "Verlet skin as a fraction of the mean radius", 0, None, True)
    unbalanced_tolerance: float = _f(0.005, "equilibrium: unbalanced-force ratio below this", 0, None, True)
    stress_tolerance: float = _f(0.005, "equilibrium: each normal stress within this fraction of its target",
                                 0, None, True)
    servo_gain: float = _f(0.1, "stress servo: fraction of the stress error corrected per step", 0, 1, True)
    compression_inertial_number: float = _f(0.01, "largest inertial number while compressing", 0, None, True)
    gas_strain_per_step: float = _f(1e-4, "largest strain per step while the particles do not touch", 0, 0.01, True)
    quasi_static_inertial_number: float = _f(1e-3, "warn when a test's inertial number exceeds this", 0, None, True)
    max_stage_steps: int = _f(400_000, "give up a stage (compression, one friction step) after this many steps",
                              1000, None)
    friction_stage_steps: int = _f(2000, "steps run after each friction reduction before equilibrium is checked",
                                   0, None)
    parallel: bool = _f(False, "threaded kernels: results independent of the thread count (not bitwise equal "
                               "to the serial kernels, which sum in another order); false: one thread")
    threads: int = _f(0, "threads of the parallel kernels; 0: all cores", 0, None)


@dataclass
class Cyclic:
    """Cyclic undrained triaxial test: strain-controlled (paper, eq. 1-2) or stress-controlled."""

    test: str = _f("triaxial", "the test: cyclic triaxial (axial strain eps_zz, deviator q) or cyclic simple shear "
                               "in the x-z plane at constant volume (shear strain gamma, tau, CSR = tau / sigma'v0; "
                               "consolidate the specimen with sample.k0 for the laboratory's K0 state)",
                   choices=("triaxial", "simple-shear"))
    control: str = _f("strain", "what the loading prescribes: the axial strain (eps_max, the paper's test, "
                                "N_U by q_max(N) <= delta_f q_max(1)) or the deviator stress (CSR, N_U by "
                                "the strain or pore-pressure criterion)", choices=("strain", "stress"))
    strain_pct: float = _f(0.1, "strain amplitude: axial eps_max (triaxial) or shear gamma_max (simple shear)",
                           0, 20, True)
    csr: float = _f(0.2, "stress control: cyclic stress ratio, q_ampl / (2 p'0) (triaxial) or tau_ampl / "
                         "sigma'v0 (simple shear)", 0, 5, True)
    criterion: str = _f("single-amplitude", "stress control: the criterion whose cycle is N_U (all three are "
                                            "reported): single-amplitude axial strain, double-amplitude axial "
                                            "strain or r_u", choices=("single-amplitude", "double-amplitude",
                                                                      "pore-pressure"))
    single_amplitude_pct: float = _f(2.5, "stress control: liquefied when max |eps_zz| in a cycle reaches this",
                                     0, 50, True)
    double_amplitude_pct: float = _f(5.0, "stress control: liquefied when eps_max - eps_min in a cycle reaches "
                                          "this", 0, 100, True)
    shear_single_amplitude_pct: float = _f(3.0, "stress-controlled simple shear: liquefied when max |gamma| in a "
                                                "cycle reaches this (3.5 is the other common choice)", 0, 50, True)
    shear_double_amplitude_pct: float = _f(6.0, "stress-controlled simple shear: liquefied when gamma_max - "
                                                "gamma_min in a cycle reaches this", 0, 100, True)
    r_u_limit: float = _f(0.95, "stress control: liquefied when r_u = 1 - p'/p'0 in a cycle reaches this", 0, 1,
                          True)
    strain_limit_pct: float = _f(10.0, "stress control: the test stops when |eps_zz| (or |gamma|) reaches this "
                                       "(criteria not met by then are censored)", 0, 50, True)
    max_rate_strain_pct: float = _f(5.0, "stress control: the axial (or shear) strain rate is capped at 2 pi f x this, "
                                         "the peak rate of a strain cycle of this amplitude (a liquefied "
                                         "specimen then strains at most pi times this double amplitude in a "
                                         "cycle)", 0, None, True)
    frequency_Hz: float = _f(0.0083, "loading frequency f", 0, None, True)
    max_cycles: int = _f(200, "cycle cap: a run that has not liquefied by then is censored", 1, None)
    delta_f: float = _f(0.1, "liquefaction onset: q_max(N) <= delta_f q_max(1)", 0, 1, True)
    samples_per_cycle: int = _f(400, "recorded states per cycle (cycle figures)", 20, None)
    timeseries_per_cycle: int = _f(100, "rows per cycle kept in timeseries.csv", 4, None)
    fluid_compliance_per_Pa: float = _f(0.0, "undrained with a compressible pore fluid: eps_v = C (p0 - p'); "
                                             "0: constant volume", 0, None)
    saturation: float = _f(1.0, "degree of saturation S: adds C = (1-S)(1/p_abs - 1/K_w) (Wood's mixture less "
                                "the water's own compliance); 1: fully saturated", 0, 1, True)
    pore_pressure_kPa: float = _f(200.0, "absolute pore pressure p_abs of the gas phase (atmosphere + back "
                                         "pressure)", 0, None, True)


@dataclass
class Monotonic:
    """Monotonic triaxial compression (backbone curve) or extension."""

    strain_pct: float = _f(1.0, "final axial strain", 0, 50, True)
    rate_pct_s: float = _f(0.0052, "axial strain rate (default: the peak rate of a 0.1 % cycle at 0.0083 Hz)",
                           0, None, True)
    drained: bool = _f(False, "lateral stresses held at the confining pressure instead of constant volume")
    extension: bool = _f(False, "triaxial extension: the axial strain decreases (strain_pct and the strains of the "
                                "summary are then of extension, q < 0)")
    samples: int = _f(2000, "recorded states over the test", 20, None)
    fluid_compliance_per_Pa: float = _f(0.0, "undrained with a compressible pore fluid: eps_v = C (p0 - p'); "
                                             "0: constant volume", 0, None)
    saturation: float = _f(1.0, "degree of saturation S: adds C = (1-S)(1/p_abs - 1/K_w) (Wood's mixture less "
                                "the water's own compliance); 1: fully saturated", 0, 1, True)
    pore_pressure_kPa: float = _f(200.0, "absolute pore pressure p_abs of the gas phase (atmosphere + back "
                                         "pressure)", 0, None, True)


SECTIONS: dict[str, type] = {"material": Material, "sample": Sample, "numerics": Numerics,
                             "cyclic": Cyclic, "monotonic": Monotonic}


@dataclass
class Config:
    material: Material = field(default_factory=Material)
    sample: Sample = field(default_factory=Sample)
    numerics: Numerics = field(default_factory=Numerics)
    cyclic: Cyclic = field(default_factory=Cyclic)
    monotonic: Monotonic = field(default_factory=Monotonic)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def replace(self, section: str, **changes) -> Config:
        """A copy with keys of one section changed (validated)."""
        data = self.to_dict()
        for key, value in changes.items():
            data[section][key] = value
        return from_dict(data)


def check_value(section: str, f: dataclasses.Field, value: Any) -> Any:
    """``value`` of the key ``f`` of a section, checked against its type and range and converted to it
    (a ConfigError names ``section.key``, the value and what is allowed)."""
    name = f"{section}.{f.name}"
    kind = f.type if isinstance(f.type, type) else {"float": float, "int": int, "bool": bool,
                                                     "str": str}[f.type]
    meta = f.metadata
    if kind is bool:
        if isinstance(value, str) and value.lower() in ("true", "false"):
            value = value.lower() == "true"
        if not isinstance(value, bool):
            raise ConfigError(f"{name} = {value!r}: must be true or false")
        return value
    if kind in (int, float):
        if isinstance(value, bool) or not isinstance(value, (int, float, str)):
            raise ConfigError(f"{name} = {value!r}: must be {'a number' if kind is float else 'an integer'}")
        if isinstance(value, str):
            try:
                value = float(value) if kind is float else int(value)
            except ValueError:
                what = "a number" if kind is float else "an integer"
                raise ConfigError(f"{name} = {value!r}: must be {what}") from None
        if kind is int and (not isinstance(value, int) and not (isinstance(value, float) and value.is_integer())):
            raise ConfigError(f"{name} = {value!r}: must be an integer")
        value = kind(value)
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f"{name} = {value!r}: must be finite")
        lo, hi = meta.get("lo"), meta.get("hi")
        allowed = _range_text(lo, hi, meta.get("lo_open"))
        if lo is not None and (value < lo or (meta.get("lo_open") and value == lo)):
            raise ConfigError(f"{name} = {value!r}: allowed {allowed}")
        if hi is not None and value > hi:
            raise ConfigError(f"{name} = {value!r}: allowed {allowed}")
        return value
    if not isinstance(value, str):
        raise ConfigError(f"{name} = {value!r}: must be a string")
    choices = meta.get("choices")
    if choices and value not in choices:
        raise ConfigError(f"{name} = {value!r}: allowed {', '.join(choices)}")
    return value


def _range_text(lo, hi, lo_open) -> str:
    if lo is not None and hi is not None:
        return f"{'>' if lo_open else '>='} {lo:g} and <= {hi:g}"
    if lo is not None:
        return f"{'>' if lo_open else '>='} {lo:g}"
    return f"<= {hi:g}"


def suggest(word: str, options) -> str:
    """The hint " (did you mean ...?)" for the option closest to a mistyped word, or an empty string."""
    close = difflib.get_close_matches(word, list(options), n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def from_dict(data: dict, sections: dict[str, type] | None = None) -> Config:
    """Validate a nested dict (as read from TOML) into a :class:`Config`."""
    sections = sections or SECTIONS
    if not isinstance(data, dict):
        raise ConfigError("configuration must be a table of sections")
    unknown = set(data) - set(sections)
    for key in sorted(unknown):
        raise ConfigError(f"unknown section [{key}]{suggest(key, sections)}; sections: {', '.join(sections)}")
    built = {}
    for sname, cls in sections.items():
        given = data.get(sname, {}) or {}
        if not isinstance(given, dict):
            raise ConfigError(f"[{sname}] must be a table")
        fields = {f.name: f for f in dataclasses.fields(cls)}
        for key in given:
            if key not in fields:
                raise ConfigError(f"unknown key {sname}.{key}{suggest(key, fields)}; keys of "
                                  f"[{sname}]: {', '.join(fields)}")
        values = {k: check_value(sname, fields[k], v) for k, v in given.items()}
        built[sname] = cls(**values)
    return Config(**built)


def read_toml(path: str | Path, error: type[Exception] = ConfigError, folder: str = "is a folder, not a TOML file",
              corrupt: str = "not valid TOML, truncated or corrupt") -> dict:
    """A TOML file, or ``error`` (one line naming the file) when it is missing, a folder, not TOML
    or not UTF-8, or cannot be read."""
    p = Path(path)
    try:
        with p.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise error(f"{p}: no such file") from None
    except IsADirectoryError:
        raise error(f"{p}: {folder}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise error(f"{p}: {corrupt} ({exc})") from None
    except OSError as exc:
        raise error(f"{p}: cannot be read ({exc.strerror or exc})") from None


def load(path: str | Path | None = None, overrides: dict[str, Any] | None = None,
         base: dict | None = None) -> Config:
    """Defaults (or ``base``, e.g. a specimen's config), then the TOML file, then ``overrides``
    ({"section.key": value})."""
    import copy

    data: dict = copy.deepcopy(base) if base else {}
    if path is not None:
        p = Path(path)
        try:
            with p.open("rb") as fh:
                filed = tomllib.load(fh)
        except FileNotFoundError:
            raise ConfigError(f"--config {p}: no such file") from None
        except IsADirectoryError:
            raise ConfigError(f"--config {p}: is a folder; give a TOML file") from None
        except UnicodeDecodeError as exc:
            raise ConfigError(f"--config {p}: not a text (UTF-8) file ({exc.reason} at byte {exc.start})") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"--config {p}: not valid TOML ({exc})") from None
        except OSError as exc:
            raise ConfigError(f"--config {p}: cannot be read ({exc.strerror or exc})") from None
        # a run's saved run.toml holds the config under [config]
        if "config" in filed and isinstance(filed["config"], dict):
            filed = filed["config"]
        for section, table in filed.items():
            if isinstance(table, dict) and isinstance(data.get(section), dict):
                data[section].update(table)
            else:
                data[section] = table
    for dotted, value in (overrides or {}).items():
        if "." not in dotted:
            raise ConfigError(f"--set {dotted}: expected section.key=value")
        section, key = dotted.split(".", 1)
        data.setdefault(section, {})[key] = value
    return from_dict(data)


def parse_set(items) -> dict[str, Any]:
    """``["sample.seed=3", ...]`` -> {"sample.seed": "3"} (values validated by :func:`load`)."""
    out = {}
    for item in items or ():
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected section.key=value")
        k, v = item.split("=", 1)
        out[k.strip()] = v.strip()
    return out
