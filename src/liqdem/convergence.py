"""Which specimen size and loading rate the model needs: one condition run at several sizes and
rates, each with a few seeds, against the reference (the largest size at the paper's rate).

A study (``liqdem converge``) runs a strain-controlled cyclic test at one confining pressure and
amplitude on ``particles`` x ``seeds`` specimens (each prepared once, with the base
configuration) at each loading rate ``rate_factors`` x ``cyclic.frequency_Hz``. Its observables
per run are those a calibration fits and a campaign reports: ln N_U (interpolated between the
cycles around the onset, :func:`liqdem.calibration.n_u_continuous`; a run not liquefied by its cap
gives its cycle count, marked censored), ln q_max,1 and theta, the shape of the degradation curve
(:func:`liqdem.analysis.degradation.fit_runs`).

**The verdict.** A setting (size, rate) agrees with the reference when, for every observable, the
90 % confidence interval of its difference from the reference's mean lies within ``tolerance``
reference standard deviations (an equivalence test: two one-sided t-tests at 5 %; paired seed by
seed when the setting runs the reference's specimens at another rate, Welch's otherwise): the
difference is shown to be smaller than what one specimen of the reference scatters anyway. With a
few seeds only a clear agreement passes; a setting that is not shown to agree is not used. A
setting whose runs are censored where the reference's are not (or the other way round) does not
agree. Of the settings that agree, the cheapest (particles / rate factor: the cost of a cycle) is
the one to use; the reference itself when none does.

On disk::

    DIR/study.toml                  the resolved study (a rerun compares against it)
    DIR/specimens/p<N>-s<seed>/     each specimen (a liqdem sample run directory)
    DIR/runs/p<N>-x<k>-s<seed>/     each cyclic run directory
    DIR/runs.csv                    one row per run: its observables
    DIR/settings.csv                one row per setting: means, standard deviations, differences, verdict
    DIR/converged.toml              the verdict: the settings to use, the reference, the cost ratio

Every run is a run directory of its own: a rerun reads back the finished ones and resumes the
interrupted cyclic tests from their checkpoints.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from .config import ConfigError, from_dict

STUDY_FILE = "study.toml"
# equivalence: the 90 % interval of every difference inside +-tolerance reference sd (shown to agree);
# estimate: the difference itself inside +-tolerance reference sd (not shown to disagree)
RULES = ("equivalence", "estimate")
VERDICT_FILE = "converged.toml"
OBSERVABLES = ("ln_N_U", "ln_q_max_1", "theta")
# what users call them (--observables): a calibration fits N_U and q_max,1 but never theta
OBSERVABLE_NAMES = {"N_U": "ln_N_U", "q_max_1": "ln_q_max_1", "theta": "theta"}


class ConvergeError(ConfigError):
    """A study that cannot be run as asked (bad input)."""


class RunFailed(RuntimeError):
    """The study's runs did not give what its verdict needs (not bad input)."""


@dataclass
class Study:
    """One condition at several sizes and rates."""

    pressure_kPa: float
    strain_pct: float
    particles: list[int]
    rate_factors: list[float]
    seeds: list[int]
    max_cycles: int
    tolerance: float = 1.0
    rule: str = "equivalence"  # how a setting agrees (RULES)
    base: dict = field(default_factory=dict)  # the liqdem configuration the runs start from
    observables: list[str] = field(default_factory=lambda: list(OBSERVABLE_NAMES))  # those the verdict judges

    def check(self) -> Study:
        sizes = ",".join(str(p) for p in self.particles)
        factors = ",".join(f"{k:g}" for k in self.rate_factors)
        if len(self.particles) < 1 or len(set(self.particles)) != len(self.particles):
            raise ConvergeError(f"--particles {sizes}: allowed distinct sizes")
        if any(p < 50 for p in self.particles):
            raise ConvergeError(f"--particles {sizes}: allowed sizes of at least 50")
        if len(set(self.rate_factors)) != len(self.rate_factors) or any(not k > 0 for k in self.rate_factors):
            raise ConvergeError(f"--rate-factors {factors}: allowed distinct factors > 0")
        if 1.0 not in self.rate_factors:
            raise ConvergeError(f"--rate-factors {factors}: include 1, the reference rate")
        for option, value, hi in (("--strain", self.strain_pct, 20.0), ("--pressure", self.pressure_kPa, 5e4)):
            if not (math.isfinite(value) and 0 < value <= hi):
                raise ConvergeError(f"{option} {value:g}: allowed > 0 and <= {hi:g}")
        if any(not math.isfinite(k) for k in self.rate_factors):
            raise ConvergeError(f"--rate-factors {','.join(f'{k:g}' for k in self.rate_factors)}: finite factors")
        if len(self.seeds) < 2:
            raise ConvergeError(f"--seeds {len(self.seeds)}: at least 2 (the verdict compares with the reference's "
                                f"seed scatter)")
        if not self.observables or any(o not in OBSERVABLE_NAMES for o in self.observables) \
                or len(set(self.observables)) != len(self.observables):
            raise ConvergeError(f"--observables {','.join(self.observables)}: allowed distinct names of "
                                f"{', '.join(OBSERVABLE_NAMES)}")
        if self.rule not in RULES:
            raise ConvergeError(f"--rule {self.rule}: allowed {', '.join(RULES)}")
        if not (math.isfinite(self.tolerance) and self.tolerance > 0):
            raise ConvergeError(f"--tolerance {self.tolerance}: allowed a number > 0 (reference standard deviations)")
        self.particles = sorted(int(p) for p in self.particles)
        self.rate_factors = sorted(float(k) for k in self.rate_factors)
        return self

    @property
    def reference(self) -> tuple[int, float]:
        return max(self.particles), 1.0

    def settings(self) -> list[tuple[int, float]]:
        return [(p, k) for p in self.particles for k in self.rate_factors]

    def specimen_config(self, particles: int, seed: int) -> dict:
        d = from_dict(self.base).to_dict()
        d["sample"].update(particles=int(particles), seed=int(seed), pressure_kPa=float(self.pressure_kPa))
        return from_dict(d).to_dict()

    def run_config(self, particles: int, factor: float, seed: int) -> dict:
        d = self.specimen_config(particles, seed)
        d["cyclic"].update(control="strain", strain_pct=float(self.strain_pct), max_cycles=int(self.max_cycles),
                           frequency_Hz=from_dict(self.base).cyclic.frequency_Hz * float(factor))
        return from_dict(d).to_dict()

    def to_dict(self) -> dict:
        return asdict(self)


def specimen_name(particles: int, seed: int) -> str:
    return f"p{particles}-s{seed}"


def run_name(particles: int, factor: float, seed: int) -> str:
    return f"p{particles}-x{factor:g}-s{seed}"


def check_study(study: Study) -> None:
    """Refuse, before anything runs, specimens that cannot be and cycles the time step cannot resolve."""
    from .api import check_sample
    from .plausibility import check_cycle

    for p in study.particles:
        cfg = from_dict(study.run_config(p, max(study.rate_factors), study.seeds[0]))
        check_cycle(cfg, check_sample(cfg))


def _completed(base):
    """A study's recorded base with the configuration keys added since it was written at their defaults
    (the rule for a new key: its default is the physics as it was, an effect absent), so that an older study of the
    same model is read as this one; a base the configuration cannot read is left as it is (another
    study)."""
    from .store import plain

    try:
        return plain(from_dict(base).to_dict())
    except (ValueError, TypeError, ArithmeticError):  # ConfigError is a ValueError
        return base


def open_folder(study: Study, out: Path) -> None:
    """Write ``study.toml`` into ``out``, or check that the folder holds this study (more seeds, sizes
    or rates may be added; nothing else may change)."""
    import tomli_w

    from .config import read_toml
    from .store import check_writable, differences, flat, plain, write_atomic

    check_writable(out, what="a folder for the study")
    file = out / STUDY_FILE
    if file.exists():
        old = read_toml(file, ConvergeError)
        new = plain(study.to_dict())
        if "base" in old:  # both completed: a base given in part is the configuration it makes
            old["base"], new["base"] = _completed(old["base"]), _completed(new["base"])
        judged = ("pressure_kPa", "strain_pct", "max_cycles", "base")  # tolerance, rule, observables: a new verdict
        diff = differences({k: old.get(k) for k in judged}, {k: new[k] for k in judged})
        if diff:
            key = diff[0]
            raise ConvergeError(f"-o {out}: holds another study ({key} = {flat(old).get(key)!r} there, "
                                f"{flat(new).get(key)!r} here); choose another folder")
    elif out.exists() and any(out.iterdir()):
        raise ConvergeError(f"-o {out}: folder is not empty and holds no {STUDY_FILE}; choose another folder")
    out.mkdir(parents=True, exist_ok=True)
    write_atomic(file, tomli_w.dumps(plain(study.to_dict())).encode())


# --- the runs (in workers) ----------------------------------------------------------------------

def _sample_job(cfg: dict, path: str) -> str | None:
    """A specimen into ``path`` unless it is there; None, or why it could not be made."""
    from . import api
    from .protocols.prepare import PreparationError
    from .store import RunDir

    run = RunDir(path)
    try:
        if run.exists() and run.status == "complete":
            return None
        api.sample(from_dict(cfg), path, force=True)
    except PreparationError as exc:
        return str(exc)
    return None


def _cyclic_job(cfg: dict, specimen: str, path: str) -> None:
    """A cyclic test into ``path``: left as it is when finished, resumed when interrupted."""
    from . import api
    from .dem.engine import SimulationDiverged
    from .store import RunDir

    run = RunDir(path)
    if run.exists() and run.status in ("complete", "failed"):
        return
    try:
        api.cyclic_or_resume(from_dict(cfg), specimen, path)
    except SimulationDiverged:
        pass


def run_study(study: Study, out: str | Path, executor, message=None) -> pd.DataFrame:
    """Every specimen, then every cyclic test of the study (on ``executor``), then its tables and
    verdict in ``out``; returns the table of settings."""
    from .executor import run_all

    out = Path(out)
    open_folder(study, out)
    specs = [(p, s) for p in study.particles for s in study.seeds]
    if message:
        message(f"[converge] {len(specs)} specimens, {len(specs) * len(study.rate_factors)} cyclic tests")
    jobs = [(study.specimen_config(p, s), str(out / "specimens" / specimen_name(p, s))) for p, s in specs]
    # the largest first, so that the workers end together
    order = sorted(range(len(jobs)), key=lambda i: -specs[i][0])
    errors = run_all(executor, _sample_job, [jobs[i] for i in order], keys=[specimen_name(*specs[i]) for i in order])
    failed = {specs[i]: err for i, err in zip(order, errors, strict=True) if err}
    for (p, s), err in failed.items():
        if message:
            message(f"[converge] no specimen of {p} particles for seed {s}: {err}")
    runs = [(p, k, s) for p, k in study.settings() for s in study.seeds if (p, s) not in failed]
    cyc = [(study.run_config(p, k, s), str((out / "specimens" / specimen_name(p, s)).resolve()),
            str(out / "runs" / run_name(p, k, s))) for p, k, s in runs]
    order = sorted(range(len(runs)), key=lambda i: -runs[i][0] / runs[i][1])  # the costliest first
    run_all(executor, _cyclic_job, [cyc[i] for i in order], keys=[run_name(*runs[i]) for i in order])
    table = observe(study, out)
    settings = compare_settings(study, table)
    write_results(study, out, table, settings)
    return settings


# --- the observables and the verdict ---------------------------------------------------------

def observe(study: Study, out: Path) -> pd.DataFrame:
    """One row per finished cyclic run: its setting, seed and observables."""
    from .analysis.data import load_campaign
    from .analysis.degradation import fit_runs
    from .calibration import n_u_continuous
    from .store import RunDir

    delta_f = from_dict(study.base).cyclic.delta_f
    rows = []
    for p, k in study.settings():
        for s in study.seeds:
            path = out / "runs" / run_name(p, k, s)
            row = {"particles": p, "rate_factor": k, "seed": s, "run": run_name(p, k, s), "status": "missing"}
            if (path / "run.toml").exists():
                doc = RunDir(path).read()
                row["status"] = doc.get("status")
                if row["status"] == "complete":
                    summ = doc["summary"]
                    q = pd.read_csv(path / "cycles.csv")["q_max_kPa"]
                    n = n_u_continuous(q, delta_f)
                    row.update(N_U=float(n) if n is not None else float(summ["cycles_run"]), censored=n is None,
                               q_max_1_kPa=float(summ["q_max_1_kPa"]), e0=float(summ["e0"]),
                               inertial_number=float(summ["inertial_number"]), wall_s=float(summ["wall_s"]),
                               steps=int(summ["steps"]))
            rows.append(row)
    table = pd.DataFrame(rows)
    done = table.loc[table["status"] == "complete"]
    if done.empty:
        raise RunFailed("no cyclic run of the study finished")
    theta = fit_runs(load_campaign(out), delta_f=delta_f).set_index("run_id")["theta"]
    table["theta"] = table["run"].map(theta)
    table["ln_N_U"] = np.log(table["N_U"]) if "N_U" in table else np.nan
    table["ln_q_max_1"] = np.log(table["q_max_1_kPa"]) if "q_max_1_kPa" in table else np.nan
    return table


def compare_settings(study: Study, table: pd.DataFrame) -> pd.DataFrame:
    """Per setting and observable: the mean and standard deviation over its seeds, the difference from
    the reference's mean (``_diff``, and ``_z`` in reference standard deviations) with its 90 %
    confidence interval (``_lo``, ``_hi``, in reference standard deviations) and whether that
    interval lies inside +-tolerance: an equivalence test (two one-sided t-tests at 5 %), paired
    seed by seed where the setting runs the reference's specimens (the same size), Welch's
    otherwise. A setting agrees when every observable the study judges (``study.observables``) is
    equivalent; the others are reported all the same."""
    done = table.loc[table["status"] == "complete"]
    ref_p, ref_k = study.reference
    ref = done.loc[(done["particles"] == ref_p) & (done["rate_factor"] == ref_k)]
    if len(ref) < 2:
        raise RunFailed(f"the reference ({ref_p} particles at the paper's rate) has {len(ref)} finished run(s); "
                        f"its seed scatter needs 2 at least")
    judged = {OBSERVABLE_NAMES[o] for o in study.observables}
    rows = []
    for p, k in study.settings():
        g = done.loc[(done["particles"] == p) & (done["rate_factor"] == k)]
        row = {"particles": p, "rate_factor": k, "runs": len(g), "censored": int(g["censored"].sum()) if len(g) else 0,
               "cost": p / k / (ref_p / ref_k), "reference": (p, k) == (ref_p, ref_k)}
        agree = len(g) >= 2
        why = [] if agree else [f"{len(g)} finished run(s)"]
        if len(g) and bool(g["censored"].any()) != bool(ref["censored"].any()):
            agree = False
            why.append("censored runs where the reference has none" if g["censored"].any()
                       else "liquefied where the reference's runs are censored")
        for obs in OBSERVABLES:
            a = g.set_index("seed")[obs].dropna()
            b = ref.set_index("seed")[obs].dropna()
            s_ref = float(b.std(ddof=1)) if len(b) > 1 else math.nan
            d, lo, hi = _difference(a, b, paired=p == ref_p)
            scale = s_ref if s_ref > 0 else math.nan
            row.update({f"{obs}_mean": float(a.mean()) if len(a) else math.nan,
                        f"{obs}_sd": float(a.std(ddof=1)) if len(a) > 1 else math.nan,
                        f"{obs}_diff": d, f"{obs}_z": d / scale if not row["reference"] else 0.0,
                        f"{obs}_lo": lo / scale, f"{obs}_hi": hi / scale})
            if row["reference"] or obs not in judged:
                continue
            tol = study.tolerance
            lo, hi = (row[f"{obs}_lo"], row[f"{obs}_hi"]) if study.rule == "equivalence" else (row[f"{obs}_z"],) * 2
            if not (-tol <= lo and hi <= tol):
                agree = False
                why.append(f"{obs} {row[f'{obs}_z']:+.2f} sd, 90 % CI [{row[f'{obs}_lo']:+.2f}, "
                           f"{row[f'{obs}_hi']:+.2f}]" if math.isfinite(row[f"{obs}_z"]) else f"{obs}: no value")
        row["agrees"] = agree
        row["why"] = "; ".join(why)
        rows.append(row)
    return pd.DataFrame(rows)


def _difference(a: pd.Series, b: pd.Series, paired: bool, level: float = 0.90) -> tuple[float, float, float]:
    """(mean difference a - b, the bounds of its ``level`` confidence interval): paired over the seeds
    both have (the same specimens at another rate), else Welch's; NaN where the data cannot say."""
    from scipy.stats import t as student

    if paired:
        common = a.index.intersection(b.index)
        d = (a[common] - b[common]).to_numpy(float)
        if d.size < 2:
            return math.nan, math.nan, math.nan
        se, df = float(d.std(ddof=1) / math.sqrt(d.size)), d.size - 1
        mean = float(d.mean())
    else:
        x, y = a.to_numpy(float), b.to_numpy(float)
        if x.size < 2 or y.size < 2:
            return math.nan, math.nan, math.nan
        vx, vy = x.var(ddof=1) / x.size, y.var(ddof=1) / y.size
        se = math.sqrt(vx + vy)
        df = (vx + vy) ** 2 / (vx**2 / (x.size - 1) + vy**2 / (y.size - 1)) if vx + vy > 0 else 1.0
        mean = float(x.mean() - y.mean())
    q = float(student.ppf(0.5 + level / 2, df)) * se
    return mean, mean - q, mean + q


def verdict(settings: pd.DataFrame) -> dict:
    """The cheapest setting that agrees with the reference (the reference when none does)."""
    ok = settings.loc[settings["agrees"].astype(bool)]
    best = ok.sort_values(["cost", "particles"]).iloc[0] if len(ok) else settings.loc[settings["reference"]].iloc[0]
    return {"particles": int(best["particles"]), "rate_factor": float(best["rate_factor"]),
            "cost_of_reference": float(best["cost"])}


def write_results(study: Study, out: Path, table: pd.DataFrame, settings: pd.DataFrame) -> dict:
    import tomli_w

    from .store import plain, write_atomic, write_csv

    write_csv(out / "runs.csv", table)
    write_csv(out / "settings.csv", settings)
    ref_p, ref_k = study.reference
    v = verdict(settings)
    v["frequency_Hz"] = from_dict(study.base).cyclic.frequency_Hz * v["rate_factor"]
    doc = {"condition": {"pressure_kPa": study.pressure_kPa, "strain_pct": study.strain_pct},
           "reference": {"particles": ref_p, "rate_factor": ref_k}, "tolerance_sd": study.tolerance,
           "rule": study.rule, "observables": list(study.observables),
           "seeds": list(study.seeds), "converged": v,
           "agreeing": [{"particles": int(r.particles), "rate_factor": float(r.rate_factor)}
                        for r in settings.itertuples() if r.agrees]}
    write_atomic(out / VERDICT_FILE, tomli_w.dumps(plain(doc)).encode())
    return doc


def verdict_frequency(doc: dict) -> float:
    """The loading frequency (Hz) a verdict chose: its rate factor times its study's frequency
    (``converged.frequency_Hz``; a verdict without it: times the default cyclic.frequency_Hz)."""
    v = doc["converged"]
    if "frequency_Hz" in v:
        return float(v["frequency_Hz"])
    from .config import Config

    return Config().cyclic.frequency_Hz * float(v["rate_factor"])


# the verdicts shipped with liqdem (``builtin:NAME``): studies measured for the project, their
# provenance in the file
BUILTIN_VERDICTS = {"converge-100kPa": "converge_100kPa_0.1pct.toml", "converge-200kPa": "converge_200kPa_0.2pct.toml"}
DEFAULT_VERDICT = "builtin:converge-100kPa"  # calibrate's setting for measurements liqdem did not make


def is_builtin(path) -> bool:
    return str(path).startswith("builtin:")


def read_verdict(path: str | Path) -> dict:
    """The ``converged.toml`` of a study folder (or the file itself), or a built-in verdict
    (``builtin:NAME``, :data:`BUILTIN_VERDICTS`): its condition and settings."""
    from importlib import resources

    from .config import read_toml

    if is_builtin(path):
        name = str(path).split(":", 1)[1]
        if name not in BUILTIN_VERDICTS:
            raise ConvergeError(f"{path}: no such built-in verdict; allowed "
                                f"{', '.join('builtin:' + n for n in BUILTIN_VERDICTS)}")
        p = Path(str(resources.files("liqdem") / "data" / BUILTIN_VERDICTS[name]))
    else:
        p = Path(path)
    file = p / VERDICT_FILE if p.is_dir() else p
    doc = read_toml(file, ConvergeError, folder=f"is a folder without {VERDICT_FILE}")
    if "converged" not in doc:
        raise ConvergeError(f"{file}: not a liqdem converge verdict (no [converged])")
    return doc
