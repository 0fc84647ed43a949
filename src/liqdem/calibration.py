"""The grain-scale model against measurements: DEM runs at the measured tests, the calibration of
contact parameters (``liqdem calibrate``) and the DEM-level comparison and diagnosis.

**The tests.** Every measured test becomes a DEM test at its condition (:func:`plan_of`): a
cyclic time series or a Wöhler point is a strain-controlled cyclic test at its confining pressure
and amplitude (to three significant digits: a time series gives the median of its peak strains;
run to the measured N_U times ``cycles_factor``, or as many cycles as the time
series has); a monotonic curve is an undrained compression to its largest strain at its
``p0_kPa`` (else its first ``p_kPa``). Specimens may be smaller and the loading faster than the laboratory's
(:class:`Settings`: particles, specimens per test, rate factor); the cost of every run is recorded.

**The observables** (:data:`SIGMA`), the same on both sides: ``N_U`` (interpolated between the
cycles around the onset, so that it is continuous in the parameters: the integer N_U is its
ceiling), ``q_max_1_kPa``, ``asymmetry_1`` (-q_min/q_max) and ``secant_1_MPa`` of the first cycle,
and ``q_backbone_kPa``, the monotonic q at fixed fractions of the curve's largest strain
(:data:`BACKBONE_FRACTIONS`: the small ones are the stiffness, the large ones the strength). The
error is ln(measured / model) (a difference for the asymmetry), divided by the observable's scale
sigma into a weighted residual; a DEM test that has not liquefied when its cycles are over gives
its cycle count as a lower bound of N_U (counted, marked censored).

**Knobs** (:func:`knob`): ``E`` (material.young_Pa, fitted in ln), ``friction``
(material.friction_deg), ``eta_r`` (material.rolling_limit) and any parameter of a DEM-level effect
of the registry, ``EFFECT.PARAM`` (or ``EFFECT`` for its first parameter): ``hertz.alpha``,
``k0-fabric.k0``, ``saturation.saturation`` ... Each has a finite-difference step, the unit in which
the optimiser moves. A specimen is prepared once per (pressure, seed and the ``sample`` knobs) with
the starting material, kept in the specimen cache, and each test applies the knobs' material to it,
servoed back to its confining pressure when the normal contact law changes
(:func:`liqdem.api.load_specimen`), as the paper reassigns the friction after preparation. Every DEM
run is a run directory under ``runs/``, named by a hash of its configuration: an evaluation that was
run before is read back, so an interrupted calibration, re-run, replays what it did and goes on.

**calibrate** (:func:`calibrate`): steps of bounded nonlinear least squares
(``scipy.optimize.least_squares``, trust region, forward-difference Jacobian of real DEM runs) on
the weighted residuals. The paper's heuristic (:func:`paper_steps`): E and friction to the backbone
and the first cycle, then eta_r to N_U (repeated ``rounds`` times), then each added effect's
parameters together with those. Each step reports the rms error, AIC and BIC (Gaussian likelihood
of the weighted residuals, as statsmodels' OLS) before and after.

**diagnose** (:func:`diagnose_dem`): at the model's parameters, the sensitivity of every observable
to each own knob and to a dose of each candidate effect the model lacks is measured by finite
differences of real runs; the residual is scored against each candidate by the Lagrange-multiplier
test of :func:`liqdem.analysis.compare.lm_scores`, the own knobs' sensitivities standing for the
re-adjustment of the model's parameters, exactly as at the regression level.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from .config import Config, ConfigError, from_dict

SIGMA = {  # observable -> (error kind, default scale of its weighted residual)
    "N_U": ("ln ratio", 0.25),
    "q_max_1_kPa": ("ln ratio", 0.05),
    "asymmetry_1": ("difference", 0.05),
    "secant_1_MPa": ("ln ratio", 0.1),
    "q_backbone_kPa": ("ln ratio", 0.05),
}
BACKBONE_FRACTIONS = (0.02, 0.05, 0.1, 0.25, 0.5, 1.0)
FIRST_CYCLE = ("q_max_1_kPa", "asymmetry_1", "secant_1_MPa")


class CalibrationError(ConfigError):
    """Measurements, knobs or settings that cannot be calibrated as asked (bad input)."""


class RunFailed(RuntimeError):
    """A DEM run of an evaluation failed (diverged) or no specimen could be made: not bad input."""


# --- knobs -------------------------------------------------------------------------------------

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


BASE_KNOBS = {
    "E": Knob("E", "contact Young modulus material.young_Pa (Pa), fitted in ln", 0.1, 1e6, 1e11, True,
              key="material.young_Pa"),
    "friction": Knob("friction", "interparticle friction angle of the tests material.friction_deg (deg)", 1.0,
                     1.0, 60.0, key="material.friction_deg"),
    "eta_r": Knob("eta_r", "rolling limit material.rolling_limit", 0.02, 0.0, 2.0, key="material.rolling_limit"),
}


def knob(name: str) -> Knob:
    """The knob called ``name``: a base knob or ``EFFECT.PARAM`` / ``EFFECT`` of a DEM-level effect."""
    from . import dem_effects  # noqa: F401  (registers the DEM-level effects)
    from . import effects as fx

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
    from .dem_effects import values_in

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

    from . import effects as fx
    from .dem_effects import values_in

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


# --- the tests ---------------------------------------------------------------------------------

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
    kind: str  # cyclic | monotonic
    p0_kPa: float
    strain_pct: float  # amplitude, or the final strain of a monotonic test
    cycles: int = 0
    points: tuple[float, ...] = ()  # strains (%) of the backbone observables


def n_u_continuous(q_max, delta_f: float) -> float | None:
    """N_U interpolated linearly in q_max / q_max(1) between the last cycle above delta_f and the
    first at or below it (its ceiling is the integer N_U); None when no cycle reaches delta_f."""
    from .measurements import liquefaction_cycle

    q = np.asarray(q_max, dtype=float)
    n = liquefaction_cycle(q, delta_f)
    if n is None:
        return None
    k = n - 1  # 0-based index of the onset cycle, k >= 1
    a, b = q[k - 1] / q[0], q[k] / q[0]
    frac = (a - delta_f) / (a - b) if a > b else 1.0
    return float(k + min(max(frac, 1e-9), 1.0))  # cycle numbers are 1-based: k + frac in (k, k + 1]


def plan_of(meas, settings: Settings, default_p0_kPa: float) -> tuple[list[PlanTest], list[str]]:
    """The DEM tests of a :class:`~liqdem.measurements.MeasurementSet` and notes on how they were made."""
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
        top = float(eps.max())
        if not top > 0:
            raise CalibrationError(f"monotonic test {tid}: largest eps_zz_pct {top:g}; the DEM runs a compression, "
                                   f"allowed a curve that reaches a strain > 0")
        tests.append(PlanTest(str(tid), "monotonic", p0, top, 0, tuple(f * top for f in BACKBONE_FRACTIONS)))
    if not tests:
        raise CalibrationError(f"the measurements ({', '.join(meas.sources)}) hold no test the DEM can run")
    return tests, notes


def _transform(obs: str, v):
    v = np.asarray(v, dtype=float)
    if SIGMA[obs][0] == "ln ratio":
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(v > 0, np.log(np.where(v > 0, v, 1.0)), np.nan)
    return v


def measured_observables(meas, plan: list[PlanTest], delta_f: float = 0.1) -> pd.DataFrame:
    """One row per (test, observable, x) of the measurements, with the test's condition."""
    rows = []
    tests = meas.tests.set_index("test_id")
    for pt in plan:
        base = {"test_id": pt.test_id, "kind": pt.kind, "p0_kPa": pt.p0_kPa, "strain_amp_pct": pt.strain_pct}
        if pt.kind == "monotonic":
            bb = meas.backbones[pt.test_id]
            q = np.interp(pt.points, bb["eps_zz_pct"].to_numpy(float), bb["q_kPa"].to_numpy(float))
            rows += [base | {"observable": "q_backbone_kPa", "x": float(x), "measured": float(v)}
                     for x, v in zip(pt.points, q, strict=True)]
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
    for r in rows:
        if SIGMA[r["observable"]][0] == "ln ratio" and not r["measured"] > 0:
            at = f" at {r['x']:.4g} %" if r["observable"] == "q_backbone_kPa" else ""
            raise CalibrationError(f"test {r['test_id']}: measured {r['observable']}{at} = {r['measured']:g}; its "
                                   f"error is a ln ratio, allowed > 0")
    return pd.DataFrame(rows, columns=["test_id", "kind", "p0_kPa", "strain_amp_pct", "observable", "x",
                                       "measured"])


# --- the evaluator: DEM runs at the tests, memoised -------------------------------------------

def _hash(doc) -> str:
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()[:12]


EVAL_COLUMNS = ["evaluation", "purpose", "knobs", "test_id", "kind", "seed", "run_dir", "reused", "status",
                "N_U", "censored", "q_max_1_kPa", "asymmetry_1", "secant_1_MPa", "wall_s", "particle_steps"]


def _prepare_job(cfg: dict) -> tuple[str, str | None]:
    """In a worker: the cached specimen of a configuration, (its path, None), or ("", why) when the
    preparation cannot make it."""
    from . import api
    from .protocols.prepare import PreparationError

    try:
        return str(api.cached_specimen(from_dict(cfg)).path), None
    except PreparationError as exc:
        return "", str(exc)


def _simulated_s(kind: str, cfg: dict) -> float:
    """The simulated time of a DEM test (s): its cycles over the frequency, or its strain over the rate."""
    if kind == "cyclic":
        return cfg["cyclic"]["max_cycles"] / cfg["cyclic"]["frequency_Hz"]
    return cfg["monotonic"]["strain_pct"] / cfg["monotonic"]["rate_pct_s"]


def _run_job(kind: str, cfg: dict, specimen: str, path: str) -> None:
    """In a worker: one DEM test into its run directory (a cyclic one interrupted is resumed from its
    checkpoint); a diverged run is recorded as failed in its run.toml."""
    from . import api
    from .dem.engine import SimulationDiverged
    from .store import RunDir

    run = RunDir(path)
    status = run.status if run.exists() else None
    try:
        if kind == "cyclic" and status in ("running", "interrupted") and (Path(path) / "checkpoint.npz").exists():
            api.resume_cyclic(path)
        elif kind == "cyclic":
            api.cyclic(from_dict(cfg), specimen, path, force=True)
        else:
            api.monotonic(from_dict(cfg), specimen, path, force=True)
    except SimulationDiverged:
        pass


class Evaluator:
    """Runs the model (a base configuration with knob values) at the tests of a plan.

    ``root``: the folder whose ``runs/`` holds the DEM runs and whose ``evaluations.csv`` lists
    every evaluated run (rewritten whole after each; with ``append``, after the rows it held before,
    as a compare or diagnose adds to a calibration's). ``base``: the nested configuration of the
    model before the knobs; its material prepares the specimens. ``message``: a callback for one
    line per DEM run.
    """

    def __init__(self, root: str | Path, base: dict, settings: Settings, plan: list[PlanTest],
                 message=None, delta_f: float | None = None, append: bool = False, executor=None):
        from .executor import SerialExecutor

        self.root = Path(root).resolve()  # the workers (Dask's too) write the runs where this says
        self.executor = executor or SerialExecutor()
        self.base = base
        self.settings = settings.check()
        self.plan = plan
        self.message = message
        self.delta_f = float(delta_f if delta_f is not None else base.get("cyclic", {}).get("delta_f", 0.1))
        self.records: list[dict] = []
        self.evaluations = 0
        self._seeds: dict[tuple, int] = {}
        (self.root / "runs").mkdir(parents=True, exist_ok=True)
        old = self.root / "evaluations.csv"
        self.previous = pd.read_csv(old) if append and old.exists() and old.stat().st_size else None

    # configurations

    def test_config(self, values: dict, test: PlanTest, seed: int) -> Config:
        data = apply(self.base, values)
        s = self.settings
        data["sample"].update(pressure_kPa=test.p0_kPa, particles=s.particles, seed=seed,
                              void_ratio_tolerance=s.void_ratio_tolerance)
        if test.kind == "cyclic":
            data["cyclic"].update(strain_pct=test.strain_pct, max_cycles=test.cycles,
                                  frequency_Hz=from_dict(self.base).cyclic.frequency_Hz * s.rate_factor)
        else:
            data["monotonic"].update(strain_pct=test.strain_pct,
                                     rate_pct_s=from_dict(self.base).monotonic.rate_pct_s * s.rate_factor)
        return from_dict(data)

    def specimen_config(self, cfg: Config) -> Config:
        """The specimen a test runs on: its sample, prepared with the base material."""
        d = cfg.to_dict()
        d["material"] = from_dict(self.base).to_dict()["material"]
        return from_dict(d)

    def _specimen_key(self, values: dict, test: PlanTest, seed: int) -> tuple:
        cfg = self.specimen_config(self.test_config(values, test, seed))
        return (test.p0_kPa, seed, json.dumps(cfg.to_dict()["sample"], sort_keys=True))

    def _specimens(self, tasks: list[tuple]) -> dict[tuple, tuple[str, int]]:
        """The specimen of every task (values, test, seed, purpose): {key: (specimen path, seed used)},
        each prepared once, in parallel. A seed whose specimen cannot be made (the preparation says
        why) hands over to seed + 1000, + 2000, + 3000; the same substitution every time."""
        from .executor import run_all

        wanted: dict[tuple, tuple] = {}
        for values, test, seed, _ in tasks:
            wanted.setdefault(self._specimen_key(values, test, seed), (values, test, seed))
        found: dict[tuple, tuple[str, int]] = {}
        why: dict[tuple, str] = {}
        for attempt in range(4):
            todo = {}  # key -> (seed used, the specimen's configuration as JSON)
            for k, (values, test, seed) in wanted.items():
                if k not in found:
                    use = self._seeds.get(k, seed) + 1000 * attempt
                    cfg = self.specimen_config(self.test_config(values, test, use)).to_dict()
                    todo[k] = (use, json.dumps(cfg, sort_keys=True))
            if not todo:
                break
            order = list(dict.fromkeys(j for _, j in todo.values()))  # one preparation per configuration
            done = dict(zip(order, run_all(self.executor, _prepare_job, [(json.loads(j),) for j in order],
                                           keys=[f"specimen-{i}" for i in range(len(order))]), strict=True))
            for k, (use, j) in todo.items():
                values, test, seed = wanted[k]
                path, err = done[j]
                if path:
                    found[k] = (path, use)
                    if use != seed and k not in self._seeds and self.message:
                        self.message(f"seed {seed} at {test.p0_kPa:g} kPa gives no specimen; seed {use} stands in "
                                     f"for it")
                    self._seeds[k] = use
                else:
                    why[k] = (use, err)
        for k, (_values, test, seed) in wanted.items():
            if k not in found:
                last, err = why[k]
                raise RunFailed(f"test {test.test_id}: no specimen of {self.settings.particles} particles "
                                f"at {test.p0_kPa:g} kPa could be made (seeds {seed} to {last}): {err}")
        return found

    # the DEM runs

    def run_test(self, values: dict, test: PlanTest, seed: int, purpose: str) -> dict:
        return self.run_tests([(values, test, seed, purpose)])[0]

    def run_tests(self, tasks: list[tuple]) -> list[dict]:
        """Run the tasks (values, test, seed, purpose) on the executor and return their records in
        order. Each DEM run is a run directory named by a hash of its configuration: one run that is
        complete (or failed) is read back, one interrupted is resumed, the same run asked for twice
        runs once."""
        from .executor import run_all
        from .store import RunDir

        specimens = self._specimens(tasks)
        planned = []
        jobs: dict[str, tuple] = {}
        for values, test, seed, purpose in tasks:
            spec_path, used = specimens[self._specimen_key(values, test, seed)]
            cfg = self.test_config(values, test, used)
            key = _hash({"config": cfg.to_dict(), "prepared_with": self.specimen_config(cfg).to_dict()["material"],
                         "kind": test.kind, "points": test.points})
            name = f"{test.kind}-{test.p0_kPa:g}kPa-{test.strain_pct:g}pct-s{used}-{key}"
            path = self.root / "runs" / name
            run = RunDir(path)
            reused = (run.status if run.exists() else None) in ("complete", "failed") or str(path) in jobs
            if not reused:
                if self.message:
                    self.message(f"{purpose}: {test.kind} {test.test_id} at {test.p0_kPa:g} kPa, "
                                 f"{test.strain_pct:g} %, seed {used}")
                jobs[str(path)] = (test.kind, cfg.to_dict(), spec_path, str(path))
            planned.append((test, cfg, used, name, path, reused, purpose))
        # the longest first (simulated time: steps, for the same time step), so that the workers end together
        order = sorted(jobs, key=lambda p: -_simulated_s(jobs[p][0], jobs[p][1]))
        t0 = time.perf_counter()
        run_all(self.executor, _run_job, [jobs[p] for p in order], keys=[Path(p).name for p in order])
        elapsed = time.perf_counter() - t0
        out = []
        for test, cfg, used, name, path, reused, purpose in planned:
            doc = RunDir(path).read()
            summary = doc.get("summary", {})
            rec = {"test_id": test.test_id, "kind": test.kind, "seed": used, "run_dir": str(Path("runs") / name),
                   "reused": reused, "status": doc.get("status"), "purpose": purpose,
                   "wall_s": float(summary.get("wall_s", math.nan)) if not reused else 0.0,
                   "particle_steps": int(summary.get("steps", 0)) * self.settings.particles if not reused else 0}
            if doc.get("status") != "complete":
                raise RunFailed(f"test {test.test_id}: the DEM run {path} ended {doc.get('status')}: "
                                f"{doc.get('reason', '')}")
            rec.update(self._observe_run(path, test, cfg))
            rec["batch_wall_s"] = elapsed if not reused else 0.0  # the batch's, shared by its new runs
            out.append(rec)
        return out

    def _observe_run(self, path: Path, test: PlanTest, cfg: Config) -> dict:
        if test.kind == "monotonic":
            ts = pd.read_csv(path / "timeseries.csv")
            q = np.interp(test.points, ts["eps_zz_pct"].to_numpy(float), ts["q_kPa"].to_numpy(float))
            return {"backbone": [float(v) for v in q]}
        cyc = pd.read_csv(path / "cycles.csv")
        first = cyc.iloc[0]
        n_u = n_u_continuous(cyc["q_max_kPa"], self.delta_f)
        return {"N_U": float(n_u) if n_u is not None else float(len(cyc)), "censored": n_u is None,
                "q_max_1_kPa": float(first["q_max_kPa"]), "asymmetry_1": float(first["asymmetry"]),
                "secant_1_MPa": float(first["secant_modulus_MPa"])}

    # one evaluation: every test, every specimen

    def observe(self, values: dict, purpose: str = "point", tests=None) -> pd.DataFrame:
        """The model's observables at ``values`` (knob -> value): one row per (test, observable, x),
        the mean over the specimens (of ln for the ln-ratio observables). ``tests``: the test ids to
        run (all of the plan's when None)."""
        return self.observe_many([(values, purpose)], tests)[0]

    def observe_many(self, points: list[tuple[dict, str]], tests=None) -> list[pd.DataFrame]:
        """:meth:`observe` at several points (values, purpose), their runs all on the executor at once.
        Every point runs the same specimens (seeds ``seed`` .. ``seed + specimens - 1``), so that
        differences between points hold no specimen-to-specimen noise."""
        plan = [t for t in self.plan if tests is None or t.test_id in tests]
        seeds = [self.settings.seed + j for j in range(self.settings.specimens)]
        tasks = [(values, test, seed, purpose) for values, purpose in points for test in plan for seed in seeds]
        recs = iter(self.run_tests(tasks))
        frames = []
        for values, _ in points:
            self.evaluations += 1
            rows = []
            for test in plan:
                trecs = [next(recs) for _ in seeds]
                for r in trecs:
                    self.records.append({"evaluation": self.evaluations, "knobs": json.dumps(values, sort_keys=True),
                                         **{k: v for k, v in r.items() if k != "backbone"}})
                rows += self._point_rows(test, trecs)
            frames.append(pd.DataFrame(rows, columns=["test_id", "observable", "x", "model", "censored", "spread"]))
        self.save_records()
        return frames

    @staticmethod
    def _point_rows(test: PlanTest, recs: list[dict]) -> list[dict]:
        """The test's observables: the mean over its specimens (of ln for the ln-ratio observables) and
        ``spread``, their sample standard deviation in the same terms (NaN for one specimen)."""
        base = {"test_id": test.test_id}

        def spread(values) -> float:
            return float(np.std(values, ddof=1)) if len(values) > 1 else math.nan

        if test.kind == "monotonic":
            lq = np.log(np.maximum(np.array([r["backbone"] for r in recs]), 1e-12))
            return [base | {"observable": "q_backbone_kPa", "x": float(x), "model": float(np.exp(np.mean(lq[:, i]))),
                            "censored": False, "spread": spread(lq[:, i])}
                    for i, x in enumerate(test.points)]
        rows = []
        for obs in ("N_U", *FIRST_CYCLE):
            v = np.array([r[obs] for r in recs], dtype=float)
            ln = SIGMA[obs][0] == "ln ratio" and np.all(v > 0)
            t = np.log(v) if ln else v
            mean = float(np.exp(np.mean(t))) if ln else float(np.mean(v))
            rows.append(base | {"observable": obs, "x": 0.0, "model": mean, "spread": spread(t),
                                "censored": obs == "N_U" and any(r["censored"] for r in recs)})
        return rows

    def save_records(self) -> None:
        from .store import write_csv

        table = pd.DataFrame(self.records).reindex(columns=EVAL_COLUMNS + ["batch_wall_s"])
        if self.previous is not None:
            table = pd.concat([self.previous.reindex(columns=table.columns), table], ignore_index=True)
        write_csv(self.root / "evaluations.csv", table)

    def cost(self) -> dict:
        """What this evaluator ran (not the rows of ``evaluations.csv`` it appended to)."""
        t = pd.DataFrame(self.records)
        if t.empty:
            return {"dem_runs": 0, "reused_runs": 0, "wall_s": 0.0, "particle_steps": 0}
        new = t.loc[~t["reused"].astype(bool)]
        return {"dem_runs": int(len(new)), "reused_runs": int(len(t) - len(new)),
                "wall_s": float(new["wall_s"].sum()), "particle_steps": int(new["particle_steps"].sum())}


# --- residuals and criteria -----------------------------------------------------------------------

def residuals(measured: pd.DataFrame, model: pd.DataFrame, sigma: dict | None = None) -> pd.DataFrame:
    """Measured against model, row by row: error (ln ratio or difference) and the weighted residual."""
    sig = {k: v[1] for k, v in SIGMA.items()} | dict(sigma or {})
    t = measured.merge(model, on=["test_id", "observable", "x"], how="inner")
    err = np.empty(len(t))
    for obs in t["observable"].unique():
        sel = (t["observable"] == obs).to_numpy()
        err[sel] = _transform(obs, t.loc[sel, "measured"]) - _transform(obs, t.loc[sel, "model"])
    if "censored" in t:
        # a DEM test that has not liquefied when its cycles were over gives a lower bound of N_U: below the
        # measured N_U (a cycle cap under it) it says nothing, so it adds no error
        blind = (t["observable"] == "N_U").to_numpy() & t["censored"].fillna(False).astype(bool).to_numpy() & \
            (t["model"].to_numpy(float) <= t["measured"].to_numpy(float))
        err[blind] = 0.0
    t["error"] = err
    t["sigma"] = t["observable"].map(sig).astype(float)
    t["weighted"] = t["error"] / t["sigma"]
    return t


# the smallest scale an ensemble may give an observable's residual (in ln, or its own unit)
SIGMA_FLOOR = 0.01


def ensemble_sigma(model: pd.DataFrame, specimens: int) -> dict[str, float]:
    """Residual scales from the model's own ensemble (``model``: rows of :meth:`Evaluator.observe`
    with their ``spread``): per observable, the specimen-to-specimen standard deviation pooled over
    the tests, sqrt(mean spread^2), times sqrt(1 + 1/k). That is the scatter of the error of one
    measured specimen against the mean of k model specimens, when the measured specimens scatter
    as the model's do. Observables with no spread (one specimen) are left out; none is below
    SIGMA_FLOOR."""
    if specimens < 2 or "spread" not in model:
        return {}
    out = {}
    for obs, g in model.groupby("observable"):
        s2 = g["spread"].to_numpy(float) ** 2
        s2 = s2[np.isfinite(s2)]
        if s2.size:
            out[str(obs)] = max(float(np.sqrt(s2.mean()) * math.sqrt(1.0 + 1.0 / specimens)), SIGMA_FLOOR)
    return out


def noise_floor(files, calibration: str | Path, truth: dict, root: str | Path, executor=None) -> float:
    """The weighted rms error that the truth (knob -> value on the default model) leaves at the measured
    tests of ``files``, run on a calibration's specimens and with its residual scales: the noise
    that no model can go below. The DEM runs go into ``root``."""
    from . import measurements as M
    from .store import RunDir

    doc = RunDir(calibration).read()["calibration"]
    meas = M.load(files)
    settings = Settings(**doc["settings"])
    plan, _ = plan_of(meas, settings, 100.0)
    ev = Evaluator(root, Config().to_dict(), settings, plan, executor=executor)
    r = residuals(measured_observables(meas, plan), ev.observe(truth), doc["sigma"])
    return criteria(r["weighted"], 0)["rms"]


def criteria(weighted, k: int) -> dict:
    """rms of the weighted residuals, SSR, AIC and BIC (Gaussian likelihood with its scale fitted, as
    statsmodels' OLS: -2 ln L = n (ln(2 pi SSR / n) + 1)) for ``k`` fitted parameters."""
    w = np.asarray(weighted, dtype=float)
    n = len(w)
    ssr = float(np.sum(w**2))
    m2ll = n * (math.log(2 * math.pi * max(ssr, 1e-300) / n) + 1.0) if n else math.nan
    return {"n": n, "rms": math.sqrt(ssr / n) if n else math.nan, "SSR": ssr,
            "AIC": m2ll + 2 * k, "BIC": m2ll + k * math.log(n) if n else math.nan}


def summary_by_observable(res: pd.DataFrame) -> pd.DataFrame:
    """Per observable: tests, bias and rms of the error, rms of the weighted residual."""
    rows = []
    for obs, g in res.groupby("observable", sort=False):
        rows.append({"observable": obs, "n": len(g), "kind": SIGMA[obs][0], "bias": float(g["error"].mean()),
                     "rms": float(np.sqrt(np.mean(g["error"] ** 2))),
                     "rms_weighted": float(np.sqrt(np.mean(g["weighted"] ** 2)))})
    return pd.DataFrame(rows, columns=["observable", "n", "kind", "bias", "rms", "rms_weighted"])


# --- calibrate --------------------------------------------------------------------------------------

@dataclass
class Step:
    name: str
    knobs: list[str]
    observables: list[str]


def paper_steps(available: set[str], added: list[str], rounds: int = 1) -> tuple[list[Step], list[str]]:
    """The paper's heuristic over the observables the measurements have: E and friction to the
    backbone and the first cycle, then eta_r to N_U (``rounds`` times), then the added knobs with
    the own ones to everything."""
    notes = []
    stiff = [o for o in ("q_backbone_kPa", "q_max_1_kPa", "secant_1_MPa") if o in available]
    steps = []
    for r in range(rounds):
        tag = f" (round {r + 1})" if rounds > 1 else ""
        if stiff:
            steps.append(Step(f"E, friction to {', '.join(stiff)}{tag}", ["E", "friction"], stiff))
        if "N_U" in available:
            steps.append(Step(f"eta_r to N_U{tag}", ["eta_r"], ["N_U"]))
    if not stiff:
        notes.append("no backbone and no first-cycle q_max or stiffness in the measurements: E and friction stay "
                     "as given")
    if "N_U" not in available:
        notes.append("no N_U in the measurements: eta_r stays as given")
    if added:
        own = [k for k, ok in (("E", bool(stiff)), ("friction", bool(stiff)), ("eta_r", "N_U" in available)) if ok]
        steps.append(Step(f"+ {', '.join(added)} (with {', '.join(own) or 'nothing else'})", [*added, *own],
                          sorted(available, key=list(SIGMA).index)))
    return steps, notes


@dataclass
class Calibration:
    values: dict[str, float]
    steps: pd.DataFrame
    residuals: pd.DataFrame  # every observable at the fitted values
    start: pd.DataFrame  # every observable at the start values
    sigma: dict[str, float]  # the residual scales used (given, else from the ensemble, else SIGMA's)


def _fit_step(ev: Evaluator, measured: pd.DataFrame, values: dict, step: Step, sigma, max_evals: int,
              k_before: int, k_after: int):
    """One step; ``k_before``/``k_after``: the distinct knobs fitted before it and once it is done."""
    from scipy.optimize import least_squares

    knobs = [knob(n) for n in step.knobs]
    origin = {k.name: values[k.name] for k in knobs}
    for k in knobs:
        if k.log and not origin[k.name] > 0:
            raise CalibrationError(f"knob {k.name} = {origin[k.name]:g}: a ln-fitted knob needs a start > 0")
    sel = measured.loc[measured["observable"].isin(step.observables)].reset_index(drop=True)
    if sel.empty:
        raise CalibrationError(f"step {step.name}: the measurements have none of {', '.join(step.observables)}")
    lo = np.array([k.to_x(k.lo, origin[k.name]) if not (k.log and k.lo <= 0) else -np.inf for k in knobs])
    hi = np.array([k.to_x(k.hi, origin[k.name]) for k in knobs])
    lo = np.minimum(lo, -1e-9)
    hi = np.maximum(hi, 1e-9)
    cache: dict[tuple, np.ndarray] = {}

    def vals(x) -> dict:
        v = dict(values)
        for k, xi in zip(knobs, x, strict=True):
            v[k.name] = float(min(max(k.from_x(float(xi), origin[k.name]), k.lo), k.hi))
        return v

    tests = set(sel["test_id"])  # an evaluation runs only the tests of the step's observables

    def resid_many(xs, purposes) -> list[np.ndarray]:
        keys = [tuple(np.round(np.asarray(x, float), 12)) for x in xs]
        todo = {}
        for key, x, purpose in zip(keys, xs, purposes, strict=True):
            if key not in cache and key not in todo:
                todo[key] = (vals(x), purpose)
        for key, obs in zip(todo, ev.observe_many(list(todo.values()), tests), strict=True):
            r = residuals(sel, obs, sigma)
            r = sel[["test_id", "observable", "x"]].merge(r, on=["test_id", "observable", "x"], how="left")
            cache[key] = r["weighted"].to_numpy(float)
        return [cache[key] for key in keys]

    def resid(x, purpose="point") -> np.ndarray:
        return resid_many([x], [purpose])[0]

    def jac(x, *_):
        f0 = resid(x)
        points, steps = [], []
        for j in range(len(knobs)):
            xh = np.array(x, float)
            h = 1.0 if xh[j] + 1.0 <= hi[j] else -1.0
            xh[j] += h
            points.append(xh)
            steps.append(h)
        # the knobs' points together: all their runs on the executor at once
        shifted = resid_many(points, [f"jacobian {k.name}" for k in knobs])
        J = np.empty((len(f0), len(knobs)))
        for j in range(len(knobs)):
            J[:, j] = (shifted[j] - f0) / steps[j]
        return J

    x0 = np.zeros(len(knobs))
    evaluations0 = ev.evaluations
    before = criteria(resid(x0), k_before)
    sol = least_squares(resid, x0, jac=jac, bounds=(lo, hi), method="trf", x_scale=1.0, xtol=2e-2, ftol=1e-3,
                        max_nfev=max_evals)
    after = criteria(resid(sol.x), k_after)
    new = vals(sol.x)
    se = [math.nan] * len(knobs)
    try:
        J = jac(sol.x)
        cov = np.linalg.inv(J.T @ J) * after["SSR"] / max(after["n"] - len(knobs), 1)
        se = [float(math.sqrt(max(cov[j, j], 0.0))) * k.step for j, k in enumerate(knobs)]
    except np.linalg.LinAlgError:
        pass
    row = {"step": step.name, "knobs": ", ".join(step.knobs), "observables": ", ".join(step.observables),
           "n": after["n"], "rms_before": before["rms"], "rms_after": after["rms"], "AIC_before": before["AIC"],
           "AIC_after": after["AIC"], "BIC_before": before["BIC"], "BIC_after": after["BIC"],
           "evaluations": ev.evaluations - evaluations0, "nfev": int(sol.nfev), "status": sol.message,
           "values": ", ".join(f"{k.name} = {_fmt(new[k.name])}" + (f" (± {_fmt(s)}{' in ln' if k.log else ''})"
                                                                    if np.isfinite(s) else "")
                               for k, s in zip(knobs, se, strict=True))}
    return new, row


def _fmt(v: float) -> str:
    return f"{v:.4g}"


def calibrate(ev: Evaluator, measured: pd.DataFrame, values: dict, steps: list[Step], sigma=None,
              max_evals: int = 12, on_step=None) -> Calibration:
    """Run the steps in turn from ``values`` (see the module text); ``on_step(row)`` after each. A step's
    ``evaluations`` are the points it ran every test at (its Jacobians and standard errors included),
    ``nfev`` the least-squares function evaluations that ``max_evals`` bounds."""
    for step in steps:
        missing = [n for n in step.knobs if n not in values]
        if missing:
            raise CalibrationError(f"step {step.name}: no start value for {', '.join(missing)}")
    rows = []
    fitted: set[str] = set()
    start_obs = ev.observe(values, "start")  # the same runs as the first step's start
    # with several specimens per test the residuals are scaled by the ensemble's own scatter, taken
    # once at the start and kept (a scale that moved with the knobs would move the minimum); a scale
    # given (--sigma) stays
    sigma = ensemble_sigma(start_obs, ev.settings.specimens) | dict(sigma or {})
    start = residuals(measured, start_obs, sigma)
    for step in steps:
        values, row = _fit_step(ev, measured, values, step, sigma, max_evals, len(fitted),
                                len(fitted | set(step.knobs)))
        fitted |= set(step.knobs)
        rows.append(row)
        if on_step:
            on_step(row)
    final = residuals(measured, ev.observe(values, "final"), sigma)
    return Calibration(values, pd.DataFrame(rows), final, start,
                       {k: v[1] for k, v in SIGMA.items()} | dict(sigma or {}))


# --- diagnose at the DEM level ------------------------------------------------------------------------

def candidates_of(base_cfg: Config, names=None) -> list:
    """The DEM-level effects a model lacks (all but those it holds at a dose), or those named."""
    from . import dem_effects
    from . import effects as fx

    if names:
        out = [fx.get(n, "--candidates") for n in names]
        bad = [e.name for e in out if e.level != "dem"]
        if bad:
            raise CalibrationError(f"--candidates {', '.join(bad)}: not DEM-level effects")
        return out
    return [e for e in fx.at_level("dem") if e.is_absent(dem_effects.values_in(e.name, base_cfg))]


@dataclass
class DemDiagnosis:
    table: pd.DataFrame
    baseline: dict
    threshold: float
    explanation: list[str]
    residuals: pd.DataFrame


def diagnose_dem(ev: Evaluator, measured: pd.DataFrame, values: dict, own: list[str], candidates: list,
                 dose_fraction: float = 0.5, alpha: float = 0.01, sigma=None) -> DemDiagnosis:
    """Rank the candidate effects by the score test on finite-difference sensitivities of real runs."""
    from .analysis.compare import lm_scores
    from .dem_effects import values_in

    if not 0 < alpha < 1:
        raise CalibrationError(f"--alpha {alpha:g}: allowed > 0 and < 1")
    if not 0 < dose_fraction <= 1:
        raise CalibrationError(f"--dose {dose_fraction:g}: allowed > 0 and <= 1 (a fraction of the typical dose)")
    if not own:
        raise CalibrationError("diagnose: name at least one own knob of the model (its re-adjustment is the "
                               "restricted fit)")
    keys = ["test_id", "observable", "x"]
    # every point of the diagnosis (the model, a step of each own knob, a dose of each candidate)
    # at once: all their runs on the executor together
    points = [(dict(values), "diagnose: model")]
    own_used, own_h = [], []
    for n in own:
        k = knob(n)
        v = dict(values)
        v[n] = k.from_x(1.0, values[n])
        if v[n] > k.hi:
            v[n] = k.from_x(-1.0, values[n])
        points.append((v, f"diagnose: {n}"))
        own_used.append(n)
        own_h.append(1.0 if v[n] > values[n] else -1.0)
    doses = {}
    cfg = from_dict(apply(ev.base, values))
    for eff in candidates:
        p = eff.params[0]
        now = values_in(eff.name, cfg)[p.name]
        if p.lo is not None and p.default == p.lo < 0 <= p.dose and now == p.default:
            dose = p.dose / dose_fraction  # a cap whose absent value is "no cap" (negative): a weaker cap is higher
        else:
            dose = now + dose_fraction * (p.dose - p.default)
        v = dict(values)
        v[f"{eff.name}.{p.name}"] = dose
        points.append((v, f"diagnose: {eff.name}"))
        doses[eff.name] = (p.name, now, dose)
    observed = ev.observe_many(points)
    base_obs = observed[0]
    res = residuals(measured, base_obs, sigma)
    sig = res.set_index(keys)["sigma"]

    def sens(obs: pd.DataFrame, h: float) -> np.ndarray:
        a = res[keys].merge(base_obs, on=keys, how="left")
        b = res[keys].merge(obs, on=keys, how="left")
        d = np.empty(len(res))
        for name in res["observable"].unique():
            s = (res["observable"] == name).to_numpy()
            d[s] = _transform(name, b.loc[s, "model"]) - _transform(name, a.loc[s, "model"])
        return d / sig.reindex(pd.MultiIndex.from_frame(res[keys])).to_numpy(float) / h

    X = np.column_stack([sens(obs, h) for obs, h in zip(observed[1:1 + len(own)], own_h, strict=True)])
    y = res["weighted"].to_numpy(float)
    cand = {eff.name: sens(obs, 1.0) for eff, obs in zip(candidates, observed[1 + len(own):], strict=True)}
    sc = lm_scores(y, X, cand)
    m = int(sc["testable"].sum())
    threshold = alpha / m if m else alpha
    rows = []
    eff_by = {e.name: e.params[0] for e in candidates}
    for r in sc.itertuples():
        pname, now, dose = doses[r.candidate]
        c = r.coef[0] if r.testable else math.nan
        rows.append({"effect": r.candidate, "param": pname, "dose": dose, "lm": r.lm, "p_value": r.p_value,
                     "log_p": r.log_p, "explained": r.explained, "coef": c,
                     "suggested": _clip(now + c * (dose - now), eff_by[r.candidate]) if np.isfinite(c) else math.nan,
                     "physical": _physical(now + c * (dose - now), eff_by[r.candidate]) if np.isfinite(c) else False,
                     "testable": bool(r.testable), "significant": bool(r.testable and r.p_value < threshold)})
    table = pd.DataFrame(rows)
    if len(table):
        order = np.lexsort((-table["lm"].fillna(0.0).to_numpy(),
                            np.where(table["testable"], table["log_p"].fillna(0.0), np.inf)))
        table = table.iloc[order].reset_index(drop=True)
        table.insert(0, "rank", [i + 1 if t else None for i, t in enumerate(table["testable"])])
    base = criteria(y, len(own_used)) | {"own": ", ".join(own_used)}
    beta, *_ = np.linalg.lstsq(X, y, rcond=None)
    base["rms_readjusted"] = float(np.sqrt(np.mean((y - X @ beta) ** 2)))
    diag = DemDiagnosis(table, base, threshold, [], res)
    diag.explanation = _explain(diag, alpha, m)
    return diag


def _physical(v: float, p) -> bool:
    """Whether a linearised suggestion is a dose of the effect: inside the parameter's range and, for a cap
    whose absent value is negative ("no cap"), a cap >= 0."""
    if p.lo is not None and p.default == p.lo < 0 <= p.dose:
        return bool(v >= 0.0 and (p.hi is None or v <= p.hi))
    return bool(_clip(v, p) == v)


def _clip(v: float, p) -> float:
    """A linearised suggestion, inside the parameter's range."""
    lo = -math.inf if p.lo is None else p.lo
    hi = math.inf if p.hi is None else p.hi
    return float(min(max(v, lo), hi))


def _explain(d: DemDiagnosis, alpha: float, m: int) -> list[str]:
    from . import effects as fx

    b = d.baseline
    out = [f"weighted rms error {b['rms']:.3g} over {b['n']} observables as the model stands, "
           f"{b['rms_readjusted']:.3g} once its own knobs ({b['own'] or 'none'}) re-adjust linearly."]
    t = d.table.loc[d.table["testable"]] if len(d.table) else d.table
    if t.empty:
        out.append("No candidate effect can be tested on these measurements.")
        return out
    level = f"at the {alpha:g} level, Bonferroni over {m} candidates (p < {d.threshold:.2g})"
    reverse = t.loc[t["significant"] & ~t["physical"]]
    if len(reverse):
        out.append("Significant but of the wrong sign (the fit would need the effect reversed, beyond its absent "
                   "value; not a candidate): " + ", ".join(f"{r.effect} (p = {r.p_value:.2g})"
                                                           for r in reverse.itertuples()) + ".")
    ok = t.loc[t["physical"] | ~t["significant"]]
    first = ok.iloc[0] if len(ok) else t.iloc[0]
    if not first["significant"]:
        out.append(f"Nothing significant is missing {level}: the strongest candidate, {first['effect']}, explains "
                   f"{100 * first['explained']:.1f} % of the residual (p = {first['p_value']:.2g}).")
        return out
    eff = fx.get(first["effect"])
    out.append(f"Missing: {eff.name} (p = {first['p_value']:.2g}, significant {level}); it explains "
               f"{100 * first['explained']:.0f} % of the residual left after the model's own knobs re-adjust, and the "
               f"linearised fit puts its {first['param']} near {first['suggested']:.3g}. {eff.explain} "
               f"Physics: {eff.physics} Add it: liqdem calibrate MEASUREMENTS --start MODEL --with "
               f"{eff.name}:{first['param']}={first['suggested']:.4g}.")
    return out


# --- synthetic measurements made by the DEM -------------------------------------------------------

def synthetic_plan(pressures, strains, cycles: int, monotonic_pct: float | None) -> list[PlanTest]:
    """The tests of a DEM-made measurement set: a cyclic test of ``cycles`` cycles at every (pressure,
    amplitude), and a monotonic compression to ``monotonic_pct`` at every pressure (None: none)."""
    plan = []
    for p0 in pressures:
        for eps in strains:
            plan.append(PlanTest(f"cyc-{p0:g}kPa-{eps:g}pct", "cyclic", float(p0), float(eps), int(cycles)))
        if monotonic_pct:
            top = float(monotonic_pct)
            plan.append(PlanTest(f"mono-{p0:g}kPa", "monotonic", float(p0), top, 0,
                                 tuple(f * top for f in BACKBONE_FRACTIONS)))
    return plan


def synthesize(ev: Evaluator, values: dict, out: str | Path, noise: float = 0.0, noise_seed: int = 0) -> list[Path]:
    """Measurement files made by the DEM at ``values`` for the evaluator's plan, one test per specimen
    (seeds ``seed`` .. ``seed + specimens - 1``; with several, the test ids end in ``-s<seed>``):
    ``cyclic.csv`` (every cyclic test's time series, one block per test_id) and ``monotonic.csv``,
    with the nominal ``p0_kPa``; ``truth.toml`` records the configuration that made them.

    ``noise``: each test's q is multiplied by exp(z), z ~ N(0, noise) drawn per test from
    ``noise_seed`` (the scatter of strength and stiffness between specimens; ratios such as the
    loop asymmetry and the cycle of liquefaction are kept)."""
    import tomli_w

    from .store import _plain, write_atomic, write_csv

    out = Path(out)
    rng = np.random.default_rng(noise_seed)
    factors = {}
    blocks: dict[str, list[pd.DataFrame]] = {"cyclic": [], "monotonic": []}
    several = ev.settings.specimens > 1
    # one measured test per specimen, all run on the executor at once
    tasks = [(values, test, ev.settings.seed + j, "synthesize")
             for test in ev.plan for j in range(ev.settings.specimens)]
    for (_, test, seed, _), rec in zip(tasks, ev.run_tests(tasks), strict=True):
        ev.records.append({"evaluation": 1, "knobs": json.dumps(values, sort_keys=True),
                           **{k: v for k, v in rec.items() if k != "backbone"}})
        ts = pd.read_csv(ev.root / rec["run_dir"] / "timeseries.csv")
        cols = ["t_s", "eps_zz_pct", "q_kPa", "p_kPa"] if test.kind == "cyclic" else \
            ["eps_zz_pct", "q_kPa", "eps_v_pct", "p_kPa"]
        t = ts[cols].copy()
        tid = f"{test.test_id}-s{seed}" if several else test.test_id
        factors[tid] = float(np.exp(rng.normal(0.0, noise))) if noise > 0 else 1.0
        t["q_kPa"] *= factors[tid]
        t.insert(0, "test_id", tid)
        t["p0_kPa"] = test.p0_kPa
        blocks[test.kind].append(t)
    ev.save_records()
    written = []
    out.mkdir(parents=True, exist_ok=True)
    for kind, parts in blocks.items():
        if parts:
            write_csv(out / f"{kind}.csv", pd.concat(parts, ignore_index=True))
            written.append(out / f"{kind}.csv")
    truth = {"values": values, "settings": asdict(ev.settings), "noise": noise, "noise_seed": noise_seed,
             "q_factors": factors, "config": apply(ev.base, values)}
    write_atomic(out / "truth.toml", tomli_w.dumps(_plain(truth)).encode())
    return written
