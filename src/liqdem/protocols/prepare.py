"""Specimen preparation (paper, section 2.3).

Radii drawn from a grading; a non-overlapping gas in a cube; servo-controlled isotropic
compression to the confining pressure with a high (compaction) friction; friction reduced in
steps at constant pressure, re-equilibrating after each, until the void ratio reaches its target;
then the test friction. A friction step that overshoots the target is undone (the state before it
is restored) and retried with half the step, so the target is approached from above.

Anisotropic (K0) consolidation (``sample.k0 != 1``): compression and friction reduction hold
``sigma_xx = sigma_yy = k0 sigma_zz`` at the mean stress p0 (``sigma_zz = 3 p0 / (1 + 2 k0)``);
with ``sample.k0_unload`` the specimen is then servoed back to the isotropic p0 (at the friction
reached) before the test friction is set, so that it differs from an isotropic one by its
fabric only. The contact-normal fabric of the final state is recorded (``info["fabric"]``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..config import Config, ConfigError
from ..dem import System, fabric_record, material_vector, stress_control
from ..dem.engine import C_MAXRATE, C_TARGET
from ..dem.neighbours import CellTooSmall, morton_order, random_gas, row_order
from ..psd import Grading, ottawa_f65, read_grading, specimen_statistics

Progress = Callable[[str, dict], None]


class PreparationError(RuntimeError):
    """The requested specimen cannot be made (a void ratio out of reach, no equilibrium)."""


def grading_from_config(name: str) -> Grading:
    if name == "ottawa-f65":
        return ottawa_f65()
    path = Path(name)
    if not path.exists():
        raise ConfigError(f"sample.grading = {name!r}: not 'ottawa-f65' and no such file")
    return read_grading(path)


def build_material(cfg: Config, friction_deg: float | None = None) -> np.ndarray:
    """The kernels' material vector of the configured contact law."""
    m = cfg.material
    return material_vector(
        m.young_Pa, m.stiffness_ratio, m.rolling_stiffness, m.twisting_stiffness,
        m.friction_deg if friction_deg is None else friction_deg, m.rolling_limit,
        m.twisting_limit, rolling=m.rolling, twisting=m.twisting,
        stiffness_exponent=m.stiffness_exponent, reference_pressure=m.stiffness_reference_kPa * 1e3,
        restitution=m.restitution, density=m.density_kg_m3, slip_exponent=m.slip_exponent,
    )


def consolidation_target(cfg: Config):
    """The normal stresses (Pa) of consolidation: p0 (a scalar) if isotropic, else
    (k0 sigma_zz, k0 sigma_zz, sigma_zz) with mean p0."""
    p0 = cfg.sample.pressure_kPa * 1e3
    k0 = cfg.sample.k0
    if k0 == 1.0:
        return p0
    szz = 3.0 * p0 / (1.0 + 2.0 * k0)
    return np.array([k0 * szz, k0 * szz, szz])


def configure_threads(cfg: Config) -> None:
    """Set the number of threads of the parallel kernels (numerics.threads; 0: all cores), and one
    thread for a serial run (numerics.parallel false), which the neighbour search would otherwise
    take all cores for (it is threaded in either case, with the same list)."""
    import numba

    limit = numba.config.NUMBA_NUM_THREADS
    numba.set_num_threads(min(cfg.numerics.threads or limit, limit) if cfg.numerics.parallel else 1)


def build_system(cfg: Config, radii: np.ndarray, H: np.ndarray, s: np.ndarray,
                 friction_deg: float | None = None) -> System:
    """A :class:`System` with the configured contact law and numerics."""
    m = cfg.material
    mat = build_material(cfg, friction_deg)
    configure_threads(cfg)
    return System(radii, H, s, mat, m.density_kg_m3, damping=m.damping,
                  dt_safety=cfg.numerics.dt_safety, skin_factor=cfg.numerics.skin,
                  parallel=cfg.numerics.parallel)


@dataclass
class PreparedSpecimen:
    system: System
    diameters_mm: np.ndarray
    info: dict = field(default_factory=dict)


def _state(system: System) -> dict:
    m = system.measure()
    sig = np.diag(m["stress"])
    return {"sigma": sig, "p": float(sig.mean()), "e": m["void_ratio"],
            "unbalanced": m["unbalanced"], "coordination": m["coordination"],
            "contacts": m["contacts"]}


def equilibrate(system: System, ctrl: np.ndarray, target, cfg: Config, d50_m: float,
                stage: str, progress: Progress | None, chunk: int = 1000) -> dict:
    """Servo to ``target`` (Pa: one pressure, or the three normal stresses) until stresses and
    unbalanced force meet the tolerances."""
    num = cfg.numerics
    if np.ndim(target):
        target = np.asarray(target, dtype=float)
        p_target = float(target.mean())
    else:
        p_target = target
    gas_rate = num.gas_strain_per_step / system.dt
    rho = cfg.material.density_kg_m3
    steps = 0
    while True:
        st = _state(system)
        p = st["p"]
        # strain-rate cap: fast while the particles hardly touch, then the rate whose inertial
        # number at the target pressure is compression_inertial_number (a rate scaled on the
        # momentary pressure would crawl through the dilute stage, where p is tiny)
        if p < 0.01 * p_target:
            ctrl[C_MAXRATE] = gas_rate
        else:
            quasi_static = num.compression_inertial_number / (d50_m * math.sqrt(rho / p_target))
            ctrl[C_MAXRATE] = min(gas_rate, quasi_static)
        ok_stress = np.all(np.abs(st["sigma"] / target - 1.0) < num.stress_tolerance)
        if ok_stress and st["unbalanced"] < num.unbalanced_tolerance:
            st["steps"] = steps
            return st
        if steps >= num.max_stage_steps:
            raise PreparationError(
                f"{stage}: no equilibrium after {steps} steps (p = {p / 1e3:.2f} kPa, "
                f"unbalanced force {st['unbalanced']:.3g}); raise numerics.max_stage_steps"
            )
        system.run(chunk, ctrl)
        steps += chunk
        if progress:
            progress(stage, {**st, "steps": system.steps})


def reconsolidate(system: System, cfg: Config, progress: Progress | None = None) -> dict:
    """Servo a prepared specimen back to its consolidation stresses (``cfg.sample``: p0, K0 and
    whether it was unloaded) at its current material, and return the state reached.

    A test that changes the normal contact law of a specimen (``material.young_Pa``,
    ``material.stiffness_exponent``, ``material.stiffness_reference_kPa``) changes the forces at
    the existing overlaps, so the specimen starts at another pressure (a Hertz-like law at
    alpha = 0.5 put on a linear 100 kPa specimen gives about 80 kPa); this brings it back to p0
    first (its void ratio moves a little). Friction, rolling, twisting and the dashpot leave the
    forces of a specimen at rest as they are and need no reconsolidation.
    """
    sc = cfg.sample
    p0 = sc.pressure_kPa * 1e3
    target = p0 if (sc.k0 != 1.0 and sc.k0_unload) else consolidation_target(cfg)
    d50 = specimen_statistics(2e3 * system.r)["D50_mm"] * 1e-3
    ctrl = stress_control(target, max_rate=cfg.numerics.gas_strain_per_step / system.dt,
                          gain=cfg.numerics.servo_gain)
    return equilibrate(system, ctrl, target, cfg, d50, "reconsolidation", progress)


def draw_specimen(cfg: Config) -> tuple[np.ndarray, np.random.Generator]:
    """The specimen's diameters (mm) and the generator that places them; checks that they fit."""
    sc = cfg.sample
    grading = grading_from_config(sc.grading)
    rng = np.random.default_rng(np.random.SeedSequence(sc.seed))
    diameters = grading.draw_diameters(sc.particles, rng, by=sc.draw)
    side = sc.gas_cell_mm
    solid = float(np.sum(np.pi / 6.0 * (diameters * diameters * diameters)))
    if solid > 0.3 * side * side * side:
        raise ConfigError(
            f"sample.gas_cell_mm = {sc.gas_cell_mm:g}: too small for {sc.particles} particles "
            f"(solid fraction {solid / (side * side * side):.2f}); allowed: a cell with solid fraction <= 0.3"
        )
    return diameters, rng


# From this many particles on they are stored in rows (row_order) rather than along a Z-order
# curve: there their arrays outgrow the L2 cache (as for the contact loop's two-pass gather).
# Measured on the same 30 000-particle state in both orders: rows 3-15 % faster per step (this
# machine's noise is of that size); at 3000 and 10 000 particles the same speed. Below it the
# Morton order stays, and with it the specimens, and the results, it made.
ROW_ORDER_FROM = 6000


def memory_order(s: np.ndarray, diameters: np.ndarray, void_ratio: float) -> np.ndarray:
    """The order of the particles in memory, taken in the gas: the compression is affine, so
    neighbours in the specimen are neighbours in the gas's reduced coordinates."""
    if s.shape[0] < ROW_ORDER_FROM:
        return morton_order(s)
    side = math.pow((1.0 + void_ratio) * float(np.sum(np.pi / 6.0 * (diameters * diameters * diameters))), 1.0 / 3.0)
    return row_order(s, max(1, round(side / (2.0 * float(np.mean(diameters))))))


# A friction step is halved down to this before the packing is taken to collapse past the band
# at any smaller one.
MIN_FRICTION_STEP_DEG = 0.01
# The damping of the friction reduction after such a collapse, one path after another: at the
# configured 0.2 a 150-particle packing near its threshold released its elastic energy into an
# avalanche (e 0.658 -> 0.645 for 0.001 deg less); at 0.7 the same step moved e by 0.001.
# Over 100 seeds at 150 particles and e = 0.608, 49 needed a second path and 3 the seventh (0.9);
# 0.95 and 0.97 are there for the rarer ones that need more.
RECOVERY_DAMPING = (0.35, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.97)


def _damping_levels(configured: float) -> list[float]:
    return [configured] + [d for d in RECOVERY_DAMPING if d > configured]


class _Collapse(Exception):
    """A friction reduction in which the packing collapses past the band however little the
    friction falls."""

    def __init__(self, record: dict):
        super().__init__(record)
        self.record = record


def _reduce_friction(system: System, ctrl: np.ndarray, consolidation, cfg: Config, d50: float,
                     st: dict, progress: Progress | None) -> tuple[float, dict, list[dict]]:
    """Lower the friction in steps at the consolidation stresses until e is in the upper third
    of the band; return the friction, the state and the stages. A step that overshoots the band
    is undone and halved; below MIN_FRICTION_STEP_DEG the path ends in a :class:`_Collapse`."""
    sc = cfg.sample
    target, tol = sc.void_ratio, sc.void_ratio_tolerance
    phi = sc.compaction_friction_deg
    e_loosest = st["e"]
    stages: list[dict] = []
    damping = system.damping
    step = max(phi / 8.0, 0.5)
    last = [(phi, st["e"])]
    # stop inside the upper third of the band: the last step then cannot overshoot far
    while st["e"] > target + tol / 3.0:
        if phi <= 0.0:
            raise PreparationError(
                f"sample.void_ratio = {target:g}: unreachable at {sc.pressure_kPa:g} kPa; "
                f"friction reduction reached e from {e_loosest:.4f} down to {st['e']:.4f} "
                f"(frictionless); allowed here: {st['e']:.3f} to {e_loosest:.3f}"
            )
        # aim by the secant of e(phi) once two points are known, never more than the step
        if len(last) >= 2:
            de = last[-2][1] - last[-1][1]
            dphi = last[-2][0] - last[-1][0]
            if de > 1e-6 and dphi > 0:
                aim = 0.8 * (st["e"] - target) * dphi / de
                step = min(max(aim, 0.05), 2.0 * dphi)
        saved = system.snapshot()
        while True:
            trial = max(phi - step, 0.0)
            system.set_friction(trial)
            system.run(cfg.numerics.friction_stage_steps, ctrl)  # let the packing respond
            st_new = equilibrate(system, ctrl, consolidation, cfg, d50, f"friction {trial:.2f} deg",
                                 progress)
            if st_new["e"] >= target - tol:
                break
            system.restore(saved)  # overshoot: undo the step and take half of it
            step *= 0.5
            if step < MIN_FRICTION_STEP_DEG:
                if st["e"] <= target + 2.0 * tol / 3.0:
                    # the last stable state is in the band, if above where a path stops: keep it
                    return phi, st, stages
                raise _Collapse({"friction_above_deg": phi, "e_above": st["e"],
                                 "friction_below_deg": trial, "e_below": st_new["e"]})
        phi, st = trial, st_new
        last.append((phi, st["e"]))
        stages.append({"stage": "friction", "friction_deg": phi, "void_ratio": st["e"],
                       "steps": system.steps, "damping": damping})
    return phi, st, stages


def prepare(cfg: Config, progress: Progress | None = None) -> PreparedSpecimen:
    """Make the specimen that ``cfg.sample`` describes; raises PreparationError if impossible."""
    try:
        return _prepare(cfg, progress)
    except CellTooSmall as exc:  # a cell that K0 consolidation (or a small draw) narrows too far
        raise PreparationError(
            f"sample.particles = {cfg.sample.particles}: {exc} (sample.k0 = {cfg.sample.k0:g}); allowed: more "
            f"particles"
        ) from None


@dataclass
class Compressed:
    """A specimen compressed from the gas to its consolidation stresses at one friction."""

    system: System
    diameters_mm: np.ndarray
    d50_m: float
    ctrl: np.ndarray  # the stress servo that holds it there
    state: dict  # _state at equilibrium


def compress(cfg: Config, friction_deg: float, progress: Progress | None = None,
             stage: str = "compression") -> Compressed:
    """Draw ``cfg.sample``'s particles into a gas and compress it, at the friction ``friction_deg``,
    to the consolidation stresses (:func:`consolidation_target`), until equilibrium."""
    sc = cfg.sample
    diameters, rng = draw_specimen(cfg)
    radii = diameters * 0.5e-3
    side = sc.gas_cell_mm * 1e-3
    H = np.eye(3) * side
    s = random_gas(radii, H, rng)
    order = memory_order(s, diameters, sc.void_ratio)
    s, radii, diameters = s[order], radii[order], diameters[order]
    system = build_system(cfg, radii, H, s, friction_deg=friction_deg)
    d50 = specimen_statistics(diameters)["D50_mm"] * 1e-3
    consolidation = consolidation_target(cfg)
    ctrl = stress_control(consolidation, max_rate=cfg.numerics.gas_strain_per_step / system.dt,
                          gain=cfg.numerics.servo_gain)
    st = equilibrate(system, ctrl, consolidation, cfg, d50, stage, progress)
    return Compressed(system, diameters, d50, ctrl, st)


def _prepare(cfg: Config, progress: Progress | None) -> PreparedSpecimen:
    sc = cfg.sample
    t_start = time.perf_counter()
    grading = grading_from_config(sc.grading)
    packed = compress(cfg, sc.compaction_friction_deg, progress)
    system, diameters, d50, ctrl = packed.system, packed.diameters_mm, packed.d50_m, packed.ctrl
    p0 = sc.pressure_kPa * 1e3
    consolidation = consolidation_target(cfg)
    st = st0 = packed.state
    stages = [{"stage": "compression", "friction_deg": sc.compaction_friction_deg,
               "void_ratio": st["e"], "steps": system.steps}]
    target, tol = sc.void_ratio, sc.void_ratio_tolerance
    if st["e"] < target - tol:
        raise PreparationError(
            f"sample.void_ratio = {target:g}: unreachable; compression at "
            f"{sc.compaction_friction_deg:g} deg friction already gives e = {st['e']:.4f} "
            f"(friction reduction only densifies; raise sample.compaction_friction_deg)"
        )
    # friction reduction, along one path after another: each from the compressed state, at a
    # higher damping than the one before, until one ends inside the band
    compressed = system.snapshot()
    collapses = []
    for damping in _damping_levels(cfg.material.damping):
        system.restore(compressed)
        system.damping = damping
        try:
            phi, st, path = _reduce_friction(system, ctrl, consolidation, cfg, d50, st0, progress)
            break
        except _Collapse as c:
            collapses.append({"damping": damping, **c.record})
    else:
        worst = collapses[-1]
        tried = ", ".join(f"{c['damping']:g}" for c in collapses)
        raise PreparationError(
            f"sample.void_ratio = {target:g}: unreachable with this specimen; at every damping of "
            f"the friction reduction ({tried}) the packing collapses past the band (at {worst['damping']:g}: "
            f"from e = {worst['e_above']:.4f} at {worst['friction_above_deg']:.3f} deg to "
            f"e = {worst['e_below']:.4f}); allowed here: e above {min(c['e_above'] for c in collapses):.3f} "
            f"(try more particles or another seed)"
        )
    system.damping = cfg.material.damping
    stages.extend(path)

    e_reduced = st["e"]
    test_target = consolidation
    if sc.k0 != 1.0 and sc.k0_unload:
        ctrl[C_TARGET:C_TARGET + 3] = p0
        test_target = p0
        st = equilibrate(system, ctrl, p0, cfg, d50, "isotropic unloading", progress)
        stages.append({"stage": "isotropic unloading", "friction_deg": phi, "void_ratio": st["e"],
                       "steps": system.steps})
    test_phi = cfg.material.friction_deg
    system.set_friction(test_phi)
    st = equilibrate(system, ctrl, test_target, cfg, d50, f"test friction {test_phi:g} deg", progress)
    stages.append({"stage": "test friction", "friction_deg": test_phi, "void_ratio": st["e"],
                   "steps": system.steps})
    wall = time.perf_counter() - t_start
    info = {
        "void_ratio": st["e"],
        "sigma_kPa": [float(x) / 1e3 for x in st["sigma"]],
        "p_kPa": st["p"] / 1e3,
        "coordination": st["coordination"],
        "unbalanced": st["unbalanced"],
        "dt_s": system.dt,
        "steps": system.steps,
        "wall_s": wall,
        "particle_steps_per_s": system.steps * system.n / wall,
        "friction_at_target_deg": phi,
        "cell_side_mm": [float(x) * 1e3 for x in np.diag(system.H)],
        "stages": stages,
        "collapses": collapses,
        "grading": specimen_statistics(diameters),
        "grading_curve": grading.statistics(),
        "fabric": fabric_record(system),
    }
    if abs(st["e"] - target) > tol:
        raise PreparationError(
            f"sample.void_ratio = {target:g}: missed; e = {st['e']:.4f} after the test friction "
            f"{test_phi:g} deg was set (friction reduction stopped at {phi:.3f} deg with "
            f"e = {e_reduced:.4f}); allowed: a target the packing can hold at the "
            f"test friction, or a test friction at or above {phi:.3f} deg"
        )
    return PreparedSpecimen(system, diameters, info)
