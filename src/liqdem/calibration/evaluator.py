"""The evaluator: the model (a base configuration with knob values) run at the tests of a plan by
real DEM runs, memoised on disk.

A specimen is prepared once per (pressure, seed and the ``sample`` knobs) with the starting
material, kept in the specimen cache, and each test applies the knobs' material to it, servoed back
to its confining pressure when the normal contact law changes (:func:`liqdem.api.load_specimen`),
as the paper reassigns the friction after preparation. Every DEM run is a run directory under
``runs/``, named by a hash of its configuration (:func:`short_hash`): an evaluation that was run
before is read back, so an interrupted calibration, re-run, replays what it did and goes on. The
runs go to an executor (:mod:`liqdem.executor`); the cost of every run is recorded in
``evaluations.csv``.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from pathlib import Path

import numpy as np
import pandas as pd

from ..config import Config, from_dict
from .plan import (
    FIRST_CYCLE,
    SIGMA,
    PlanTest,
    RunFailed,
    Settings,
    apply,
    interp_curve,
    n_criterion_continuous,
    n_u_continuous,
)


def short_hash(doc) -> str:
    """12 hex digits of the SHA-256 of a document as sorted JSON (the key in a DEM run's directory name,
    and the hashes of a calibration's inputs)."""
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()[:12]


EVAL_COLUMNS = ["evaluation", "purpose", "knobs", "test_id", "kind", "seed", "run_dir", "reused", "status",
                "N_U", "censored", "q_max_1_kPa", "asymmetry_1", "secant_1_MPa", "wall_s", "particle_steps"]


def _prepare_job(cfg: dict) -> tuple[str, str | None]:
    """In a worker: the cached specimen of a configuration, (its path, None), or ("", why) when the
    preparation cannot make it."""
    from .. import api
    from ..protocols.prepare import PreparationError

    try:
        return str(api.cached_specimen(from_dict(cfg)).path), None
    except PreparationError as exc:
        return "", str(exc)


def _simulated_s(kind: str, cfg: dict) -> float:
    """The simulated time of a DEM test (s): its cycles over the frequency, or its strain over the rate."""
    if kind in CYCLIC_KINDS:
        return cfg["cyclic"]["max_cycles"] / cfg["cyclic"]["frequency_Hz"]
    return cfg["monotonic"]["strain_pct"] / cfg["monotonic"]["rate_pct_s"]


# the kinds of plan test that are cyclic tests (strain- or stress-controlled)
CYCLIC_KINDS = ("cyclic", "csr")


def _run_job(kind: str, cfg: dict, specimen: str, path: str) -> None:
    """In a worker: one DEM test into its run directory (a cyclic one interrupted is resumed from its
    checkpoint); a diverged run is recorded as failed in its run.toml."""
    from .. import api
    from ..dem.engine import SimulationDiverged

    try:
        if kind in CYCLIC_KINDS:
            api.cyclic_or_resume(from_dict(cfg), specimen, path)
        else:
            api.monotonic(from_dict(cfg), specimen, path, force=True)
    except SimulationDiverged:
        pass


def _cycles_run(path: Path) -> int:
    """The cycles a cyclic run directory holds."""
    f = path / "cycles.csv"
    return len(pd.read_csv(f)) if f.exists() and f.stat().st_size else 0


def _continue_from(donor: Path, path: Path, cfg: Config) -> None:
    """A copy of the complete cyclic run ``donor`` at ``path``, set up to go on to ``cfg``'s cycle cap:
    it reads as a run of ``cfg`` interrupted at the donor's last cycle (its final state, which holds
    the test's state: the checkpoint), which the job resumes. Its ``continued_from`` records the
    donor and the cycles, steps and wall time it brought (not this run's work). Copied whole under a
    temporary name and renamed into place under a lock, so that an interruption, or another process
    of the same calibration folder, never leaves a copy that reads as a complete run."""
    import shutil
    import tempfile

    from ..store import STATE_FILE, RunDir, lock

    with lock(path.parent / f".{path.name}.lock"):
        if RunDir(path).exists():  # another process made it meanwhile
            return
        if path.exists():  # a folder without its run.toml: a job killed as it began
            shutil.rmtree(path)
        tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent)) / "run"
        shutil.copytree(donor, tmp)
        shutil.copyfile(tmp / STATE_FILE, tmp / "checkpoint.npz")  # its last cycle's end, with the test's state
        summary = RunDir(donor).read().get("summary", {})
        RunDir(tmp).update(status="interrupted", config=cfg.to_dict(),
                           continued_from={"run": donor.name, "cycles": _cycles_run(donor),
                                           "steps": int(summary.get("steps", 0)),
                                           "wall_s": float(summary.get("wall_s", 0.0))})
        tmp.rename(path)
        shutil.rmtree(tmp.parent, ignore_errors=True)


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
        from ..executor import SerialExecutor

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
        if test.void_ratio:
            data["sample"]["void_ratio"] = test.void_ratio
        if test.kind == "cyclic":
            data["cyclic"].update(strain_pct=test.strain_pct, max_cycles=test.cycles,
                                  frequency_Hz=from_dict(self.base).cyclic.frequency_Hz * s.rate_factor)
        elif test.kind == "csr":
            data["cyclic"].update(test="triaxial", control="stress", csr=test.csr, criterion=test.criterion,
                                  max_cycles=test.cycles,
                                  frequency_Hz=from_dict(self.base).cyclic.frequency_Hz * s.rate_factor)
        else:
            data["monotonic"].update(strain_pct=test.strain_pct, drained=test.drained,
                                     rate_pct_s=from_dict(self.base).monotonic.rate_pct_s * s.rate_factor)
            if test.extension:  # set only here: a compression's configuration (and run key) is as before
                data["monotonic"]["extension"] = True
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
        from ..executor import run_all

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
        from ..executor import run_all
        from ..store import RunDir

        specimens = self._specimens(tasks)
        planned = []
        jobs: dict[str, tuple] = {}
        for values, test, seed, purpose in tasks:
            spec_path, used = specimens[self._specimen_key(values, test, seed)]
            cfg = self.test_config(values, test, used)
            key = short_hash({"config": cfg.to_dict(), "prepared_with": self.specimen_config(cfg).to_dict()["material"],
                              "kind": test.kind, "points": test.points})
            level = (f"csr{test.csr:g}" if test.kind == "csr" else
                     f"ext{test.strain_pct:g}pct" if test.extension else f"{test.strain_pct:g}pct")
            name = f"{test.kind}-{test.p0_kPa:g}kPa-{level}-s{used}-{key}"
            path = self.root / "runs" / name
            run = RunDir(path)
            reused = (run.status if run.exists() else None) in ("complete", "failed") or str(path) in jobs
            since = ""
            if not reused and not run.exists() and test.kind in CYCLIC_KINDS:
                donor, covers = self._donor(name[: -len(key)], cfg, spec_path)
                if covers:  # the same test run before with another cycle cap already holds the answer
                    path, name, reused = donor, donor.name, True
                elif donor is not None:  # ... or ran out of cycles sooner: continue it to this cap
                    since = f" (continuing {donor.name} from cycle {_cycles_run(donor)})"
                    _continue_from(donor, path, cfg)
            if not reused:
                if self.message:
                    self.message(f"{purpose}: {test.kind} {test.test_id} at {test.p0_kPa:g} kPa, "
                                 f"{test.label}, seed {used}{since}")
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
            brought = doc.get("continued_from", {})  # a continued run's donor did that part of the work
            rec = {"test_id": test.test_id, "kind": test.kind, "seed": used, "run_dir": str(Path("runs") / name),
                   "reused": reused, "status": doc.get("status"), "purpose": purpose,
                   "wall_s": float(summary.get("wall_s", math.nan)) - float(brought.get("wall_s", 0.0))
                   if not reused else 0.0,
                   "particle_steps": (int(summary.get("steps", 0)) - int(brought.get("steps", 0)))
                   * self.settings.particles if not reused else 0}
            if doc.get("status") != "complete":
                raise RunFailed(f"test {test.test_id}: the DEM run {path} ended {doc.get('status')}: "
                                f"{doc.get('reason', '')}")
            rec.update(self._observe_run(path, test, cfg))
            rec["batch_wall_s"] = elapsed if not reused else 0.0  # the batch's, shared by its new runs
            out.append(rec)
        return out

    def _donor(self, prefix: str, cfg: Config, specimen: str) -> tuple[Path | None, bool]:
        """A complete run of the cyclic test ``cfg`` on ``specimen`` that differs from it only in its
        cycle cap (its directory name starts with ``prefix``), and whether it covers ``cfg``'s cap: it
        ran at least as many cycles, or ended before its own cap (liquefied, or stopped by its strain
        limit) or liquefied at it, so that its first cycles are the run ``cfg`` asks for; else the one that ran most
        (None when there is none), to continue. A cyclic test's cycles do not depend on its cap: a
        run continued to more cycles is the longer run bit for bit (``cyclic --resume --max-cycles``)."""
        from ..store import STATE_FILE, RunDir, holds_test_state

        want = cfg.to_dict()
        cap = want["cyclic"].pop("max_cycles")
        best, most = None, -1
        for p in sorted((self.root / "runs").glob(f"{prefix}*")):
            run = RunDir(p)
            try:
                doc = run.read()
                have = run.config(doc).to_dict()
            except Exception:  # noqa: BLE001 - an unreadable run is no donor; it is never written here
                continue
            own_cap = have["cyclic"].pop("max_cycles")
            if doc.get("status") != "complete" or doc.get("specimen") != specimen or have != want:
                continue
            n = _cycles_run(p)
            if n >= cap or n < own_cap or doc.get("summary", {}).get("censored") is False:
                return p, True
            if n > most and holds_test_state(p / STATE_FILE):
                best, most = p, n
        return best, False

    def _observe_run(self, path: Path, test: PlanTest, cfg: Config) -> dict:
        if test.kind == "monotonic":
            ts = pd.read_csv(path / "timeseries.csv")  # an extension's strain falls: q < 0 at its points < 0
            q = interp_curve(test.points, ts["eps_zz_pct"].to_numpy(float), ts["q_kPa"].to_numpy(float))
            return {"backbone": [float(v) for v in q]}
        cyc = pd.read_csv(path / "cycles.csv").iloc[: cfg.cyclic.max_cycles]  # a donor may have run longer
        if test.kind == "csr":
            from ..protocols.triaxial import CRITERIA, LaboratoryCriteria

            column = CRITERIA[test.criterion][0]
            n = n_criterion_continuous(cyc[column], LaboratoryCriteria.limits_of(cfg.cyclic)[test.criterion])
            return {"N_U": float(n) if n is not None else float(len(cyc)), "censored": n is None}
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

    def observe_specimens(self, values: dict, tests=None) -> list[pd.DataFrame]:
        """The observables at ``values`` of each specimen alone: one frame per seed, with the columns of
        :meth:`observe`'s. Meant for a point already evaluated, whose runs are read back; it counts no
        evaluation and adds no record (a run not made yet is made, as by :meth:`observe`)."""
        plan = [t for t in self.plan if tests is None or t.test_id in tests]
        seeds = [self.settings.seed + j for j in range(self.settings.specimens)]
        recs = iter(self.run_tests([(values, test, seed, "specimens") for test in plan for seed in seeds]))
        rows: list[list[dict]] = [[] for _ in seeds]
        for test in plan:
            for j, r in enumerate([next(recs) for _ in seeds]):
                rows[j] += self._point_rows(test, [r])
        return [pd.DataFrame(r, columns=["test_id", "observable", "x", "model", "censored", "spread"]) for r in rows]

    @staticmethod
    def _point_rows(test: PlanTest, recs: list[dict]) -> list[dict]:
        """The test's observables: the mean over its specimens (of ln for the ln-ratio observables) and
        ``spread``, their sample standard deviation in the same terms (NaN for one specimen)."""
        base = {"test_id": test.test_id}

        def spread(values) -> float:
            return float(np.std(values, ddof=1)) if len(values) > 1 else math.nan

        if test.kind == "monotonic":  # in ln of the magnitude, with the test's sign (q < 0 in extension)
            lq = np.log(np.maximum(test.sign * np.array([r["backbone"] for r in recs]), 1e-12))
            return [base | {"observable": "q_backbone_kPa", "x": float(x),
                            "model": test.sign * float(np.exp(np.mean(lq[:, i]))), "censored": False,
                            "spread": spread(lq[:, i])}
                    for i, x in enumerate(test.points)]
        rows = []
        for obs in ("N_U",) if test.kind == "csr" else ("N_U", *FIRST_CYCLE):  # a csr test's q is its target
            v = np.array([r[obs] for r in recs], dtype=float)
            ln = SIGMA[obs][0] == "ln ratio" and np.all(v > 0)
            t = np.log(v) if ln else v
            mean = float(np.exp(np.mean(t))) if ln else float(np.mean(v))
            rows.append(base | {"observable": obs, "x": 0.0, "model": mean, "spread": spread(t),
                                "censored": obs == "N_U" and any(r["censored"] for r in recs)})
        return rows

    def save_records(self) -> None:
        from ..store import write_csv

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
