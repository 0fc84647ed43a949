"""Monte Carlo campaigns (paper, section 3): many specimens, each with its own random grading,
tested at several confining pressures and strain amplitudes.

A campaign TOML has three tables: ``[campaign]`` (the grid, specimens per condition, master seed,
particles, loading frequency, cycle cap), ``[grading]`` (the mean curve and its randomisation) and
``[base]`` (any liqdem configuration, as sections ``[base.sample]`` ... or dotted keys). Every key
is validated as :mod:`liqdem.config` does; unknown keys are refused with a suggestion.

Run k of condition (pressure i, strain amplitude j) gets the seed drawn from
``SeedSequence(master, spawn_key=(i, j, k))`` (the same child as
``SeedSequence(master).spawn(.)[i].spawn(.)[j].spawn(.)[k]``), so its seed does not depend on the
worker count, the order the runs are executed in, or the number of specimens asked for. The seed
decides everything random about the run: the grading curve (from ``SeedSequence(seed).spawn(1)``)
and the specimen's radii and positions (``sample.seed``).

On disk::

    DIR/campaign.toml              the resolved campaign (rerunning compares against it)
    DIR/summary.csv                one row per run (:func:`liqdem.analysis.data.summarize_run`) + reason
    DIR/runs/<run_id>/             the cyclic run directory (run.toml, cycles.csv, ...) with
    DIR/runs/<run_id>/grading.csv  its random grading curve and
    DIR/runs/<run_id>/specimen/    its specimen (a ``liqdem sample`` run directory)

Run ids derive from the inputs: ``p100-e0.22-k007`` is specimen 7 of 100 kPa and 0.22 %.
A run is done when its ``run.toml`` says complete (or failed): rerunning a campaign skips those,
resumes interrupted cyclic tests from their last checkpoint and redoes interrupted preparations.
"""

from __future__ import annotations

import contextlib
import copy
import math
import os
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pandas as pd

from .config import SECTIONS, ConfigError, _check, _suggest, from_dict
from .executor import DaskExecutor, ProcessExecutor, cpu_count, is_broken
from .psd import Grading, GradingError, ottawa_f65, ottawa_f65_cov, random_grading, read_grading

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

CAMPAIGN_FILE = "campaign.toml"
SUMMARY_FILE = "summary.csv"
RUNS_DIR = "runs"
SPECIMEN_DIR = "specimen"
GRADING_FILE = "grading.csv"
LOCK_FILE = ".lock"
DONE = ("complete", "failed")

# keys of the liqdem configuration that the campaign sets per run
CONTROLLED = {
    ("sample", "pressure_kPa"): "campaign.pressures_kPa",
    ("sample", "seed"): "campaign.seed (each run gets its own)",
    ("sample", "grading"): "the [grading] table",
    ("cyclic", "strain_pct"): "campaign.strains_pct",
}
# campaign keys that stand for a key of the base configuration
SHARED = {"particles": ("sample", "particles"), "frequency_Hz": ("cyclic", "frequency_Hz"),
          "max_cycles": ("cyclic", "max_cycles")}


class CampaignError(ConfigError):
    """A bad campaign: the message names the key, the value and what is allowed."""


class CampaignAborted(RuntimeError):
    """The executor broke down (a worker process died); rerunning continues the campaign."""


def _key(name: str, kind: str, help: str, lo=None, hi=None, lo_open=False, choices=None, many=False,
         required=False, default=None):
    return SimpleNamespace(name=name, type=kind, help=help, many=many, required=required, default=default,
                           metadata={"lo": lo, "hi": hi, "lo_open": lo_open, "choices": choices})


CAMPAIGN_KEYS = {k.name: k for k in (
    _key("name", "str", "a label (default: the file's name)"),
    _key("pressures_kPa", "float", "confining pressures", 0, None, True, many=True, required=True),
    _key("strains_pct", "float", "axial strain amplitudes", 0, 20, True, many=True, required=True),
    _key("specimens", "int", "specimens per condition, or a list with one count per strain amplitude",
         1, 1_000_000, many=True, required=True),
    _key("seed", "int", "master seed of the per-run seeds", 0, None, default=1),
    _key("particles", "int", "spheres per specimen (sample.particles)", 2, 10_000_000),
    _key("frequency_Hz", "float", "loading frequency (cyclic.frequency_Hz)", 0, None, True),
    _key("max_cycles", "int", "cycle cap: a run not liquefied by then is censored (cyclic.max_cycles)", 1, None),
)}
GRADING_KEYS = {k.name: k for k in (
    _key("random", "bool", "a random curve per specimen (false: every specimen on the mean curve)", default=True),
    _key("curve", "str", "mean curve: 'ottawa-f65' or a CSV (diameter_mm, passing_pct, cov)",
         default="ottawa-f65"),
    _key("cov_scale", "float", "factor on the COV of every sieve", 0, None, default=1.0),
    _key("diameters_mm", "float", "sieves of an inline mean curve (with passing_pct and cov)", 0, None, True,
         many=True),
    _key("passing_pct", "float", "percent passing of an inline mean curve", 0, 100, many=True),
    _key("cov", "float", "COV of percent passing at each sieve of an inline curve", 0, None, many=True),
)}
TABLES = ("campaign", "grading", "base")
EXAMPLES = {"pressures_kPa": "[100]", "strains_pct": "[0.07, 0.1, 0.22]", "specimens": "10"}


@dataclass(frozen=True)
class RunSpec:
    """One run of a campaign: a specimen at a condition."""

    run_id: str
    p_index: int
    e_index: int
    index: int
    pressure_kPa: float
    strain_pct: float
    seed: int


def run_seed(master: int, p_index: int, e_index: int, index: int) -> int:
    """The seed of run ``index`` of condition (``p_index``, ``e_index``): a 63-bit integer."""
    ss = np.random.SeedSequence(master, spawn_key=(p_index, e_index, index))
    return int(ss.generate_state(1, np.uint64)[0] >> np.uint64(1))


def grading_rng(seed: int) -> np.random.Generator:
    """The generator of a run's random grading (independent of the specimen's own draw)."""
    return np.random.default_rng(np.random.SeedSequence(seed).spawn(1)[0])


def run_id(pressure_kPa: float, strain_pct: float, index: int, width: int = 3) -> str:
    return f"p{pressure_kPa:g}-e{strain_pct:g}-k{index:0{width}d}"


@dataclass
class Campaign:
    """A validated campaign (see the module help)."""

    name: str
    pressures_kPa: tuple[float, ...]
    strains_pct: tuple[float, ...]
    specimens: tuple[int, ...]  # one count per strain amplitude
    seed: int
    particles: int
    frequency_Hz: float
    max_cycles: int
    random: bool
    curve_name: str
    cov_scale: float
    curve: Grading
    cov: np.ndarray
    base: dict = field(default_factory=dict)  # a full liqdem configuration (controlled keys at defaults)

    # --- the grid ------------------------------------------------------------------------------
    def conditions(self) -> list[tuple[float, float]]:
        return [(p, e) for p in self.pressures_kPa for e in self.strains_pct]

    def runs(self) -> list[RunSpec]:
        width = max(3, len(str(max(self.specimens) - 1)))
        out = []
        for i, p in enumerate(self.pressures_kPa):
            for j, e in enumerate(self.strains_pct):
                for k in range(self.specimens[j]):
                    out.append(RunSpec(run_id(p, e, k, width), i, j, k, p, e, run_seed(self.seed, i, j, k)))
        return out

    @property
    def total(self) -> int:
        return len(self.pressures_kPa) * sum(self.specimens)

    def grading_of(self, spec: RunSpec) -> Grading:
        """The run's grading: a random curve from its seed, or the mean curve."""
        if not self.random:
            return self.curve
        return random_grading(grading_rng(spec.seed), self.curve, self.cov, self.cov_scale,
                              name=f"grading of {spec.run_id}")

    def run_config(self, spec: RunSpec, grading: str) -> dict:
        """The full liqdem configuration of one run (``grading``: the curve's file or name)."""
        d = copy.deepcopy(self.base)
        d["sample"].update(pressure_kPa=spec.pressure_kPa, seed=spec.seed, particles=self.particles,
                           grading=grading)
        d["cyclic"].update(strain_pct=spec.strain_pct, frequency_Hz=self.frequency_Hz,
                           max_cycles=self.max_cycles)
        return d

    def job(self, spec: RunSpec, out: Path) -> dict:
        """What a worker needs to execute one run (plain data: it travels to other processes)."""
        path = out / RUNS_DIR / spec.run_id
        if self.random or self.curve_name != "ottawa-f65":
            g = self.grading_of(spec)
            grading = {"diameter_mm": g.diameters_mm.tolist(), "passing_pct": g.passing_pct.tolist()}
            name = str(path / GRADING_FILE)
        else:
            grading, name = None, "ottawa-f65"
        return {"run_id": spec.run_id, "path": str(path), "config": self.run_config(spec, name),
                "grading": grading}

    # --- the resolved form -----------------------------------------------------------------------
    def to_dict(self) -> dict:
        base = copy.deepcopy(self.base)
        for section, key in CONTROLLED:
            base[section].pop(key, None)
        for section, key in SHARED.values():
            base[section].pop(key, None)
        return {
            "campaign": {"name": self.name, "pressures_kPa": list(self.pressures_kPa),
                         "strains_pct": list(self.strains_pct), "specimens": list(self.specimens),
                         "seed": self.seed, "particles": self.particles, "frequency_Hz": self.frequency_Hz,
                         "max_cycles": self.max_cycles},
            "grading": {"random": self.random, "curve": self.curve_name, "cov_scale": self.cov_scale,
                        "diameters_mm": self.curve.diameters_mm.tolist(),
                        "passing_pct": self.curve.passing_pct.tolist(), "cov": self.cov.tolist()},
            "base": base,
        }

    def max_inertial_number(self) -> float:
        """The largest inertial number of the grid (fastest strain rate, lowest pressure) at the
        mean curve's D50."""
        from .dem import inertial_number

        rate = max(self.strains_pct) / 100.0 * 2.0 * math.pi * self.frequency_Hz
        d50 = self.curve.statistics()["D50_mm"] * 1e-3
        return inertial_number(rate, d50, self.base["material"]["density_kg_m3"], min(self.pressures_kPa) * 1e3)


# --- reading a campaign ---------------------------------------------------------------------------

def _value(table: str, spec, value):
    if spec.type == "bool":
        return _check(table, spec, value)
    if not spec.many:
        return _check(table, spec, value)
    values = value if isinstance(value, list) else [value]
    if not values:
        raise CampaignError(f"{table}.{spec.name} = []: needs at least one value")
    out = []
    for k, v in enumerate(values):
        item = SimpleNamespace(name=f"{spec.name}[{k}]", type=spec.type, metadata=spec.metadata)
        out.append(_check(table, item, v))
    return out


def _table(data: dict, table: str, keys: dict) -> dict:
    given = data.get(table, {})
    if not isinstance(given, dict):
        raise CampaignError(f"[{table}] must be a table")
    for key in given:
        if key not in keys:
            raise CampaignError(f"unknown key {table}.{key}{_suggest(key, keys)}; keys of [{table}]: "
                                f"{', '.join(keys)}")
    values = {}
    for key, spec in keys.items():
        if key in given:
            values[key] = _value(table, spec, given[key])
        elif spec.required:
            raise CampaignError(f"{table}.{key}: missing; {spec.help}, e.g. {key} = {EXAMPLES.get(key, 10)}")
        else:
            values[key] = spec.default
    return values


def _base(given: Any) -> dict:
    """The base liqdem configuration: sections and/or dotted keys, validated by config.from_dict."""
    if given is None:
        given = {}
    if not isinstance(given, dict):
        raise CampaignError("[base] must be a table of liqdem configuration sections ([base.sample], ...)")
    data: dict = {}
    for key, value in given.items():
        if isinstance(value, dict):
            data.setdefault(key, {}).update(value)
        elif "." in key:
            section, sub = key.split(".", 1)
            data.setdefault(section, {})[sub] = value
        else:
            raise CampaignError(f"base.{key} = {value!r}: expected a section table ([base.sample], [base.cyclic], "
                                f"...) or a dotted key such as \"sample.void_ratio\"; sections: {', '.join(SECTIONS)}")
    for (section, key), where in CONTROLLED.items():
        if key in (data.get(section) or {}):
            raise CampaignError(f"base.{section}.{key}: set by the campaign, per run; use {where}")
    try:
        return from_dict(data).to_dict()
    except ConfigError as exc:
        raise CampaignError(f"[base] {exc}") from None


def _mean_curve(g: dict, root: Path) -> tuple[str, Grading, np.ndarray]:
    inline = [k for k in ("diameters_mm", "passing_pct", "cov") if g[k] is not None]
    name = g["curve"]
    try:
        if inline:
            if len(inline) < 3:
                missing = sorted({"diameters_mm", "passing_pct", "cov"} - set(inline))
                raise CampaignError(f"grading.{inline[0]}: an inline curve needs diameters_mm, passing_pct and cov "
                                    f"(missing {', '.join(missing)})")
            curve = Grading(np.array(g["diameters_mm"]), np.array(g["passing_pct"]), name=name)
            cov = np.array(g["cov"], dtype=float)
        elif name == "ottawa-f65":
            curve, cov = ottawa_f65(), ottawa_f65_cov()
        else:
            path = Path(name) if Path(name).is_absolute() else root / name
            if not path.exists():
                raise CampaignError(f"grading.curve = {name!r}: not 'ottawa-f65' and no such file ({path})")
            curve = read_grading(path, name=name)
            table = pd.read_csv(path, comment="#")
            if "cov" in table.columns:
                cov = table["cov"].to_numpy(dtype=float)
            elif not g["random"] or g["cov_scale"] == 0:
                cov = np.zeros(curve.passing_pct.size)
            else:
                raise CampaignError(f"grading.curve = {name!r}: has no cov column; a random grading needs the COV "
                                    f"of each sieve (or set grading.random = false)")
    except GradingError as exc:
        raise CampaignError(f"grading.curve: {exc}") from None
    if cov.shape != curve.passing_pct.shape:
        raise CampaignError(f"grading.cov: {cov.size} values for {curve.passing_pct.size} sieves; allowed: one per "
                            f"sieve")
    return name, curve, cov


def campaign_from_dict(data: dict, name: str = "campaign", root: str | Path = ".", check: bool = True) -> Campaign:
    """Validate a campaign (as read from TOML); relative file names are read from ``root``."""
    if not isinstance(data, dict):
        raise CampaignError("a campaign must be a table with [campaign], [grading] and [base]")
    data = dict(data)
    if data.get("grading") is False or data.get("grading") is True:
        data["grading"] = {"random": data["grading"]}
    for key in data:
        if key not in TABLES:
            raise CampaignError(f"unknown section [{key}]{_suggest(key, TABLES)}; sections: {', '.join(TABLES)}")
    c = _table(data, "campaign", CAMPAIGN_KEYS)
    g = _table(data, "grading", GRADING_KEYS)
    base = _base(data.get("base"))
    for key, (section, sub) in SHARED.items():
        given_base = sub in ((data.get("base") or {}).get(section) or {}) or \
            f"{section}.{sub}" in (data.get("base") or {})
        if c[key] is not None and given_base:
            raise CampaignError(f"campaign.{key} and base.{section}.{sub} both given; set it in one place")
        if c[key] is None:
            c[key] = base[section][sub]
    for key in ("pressures_kPa", "strains_pct"):
        seen = c[key]
        if len(set(seen)) != len(seen):
            raise CampaignError(f"campaign.{key} = {seen}: each value once")
        if len({f"{v:g}" for v in seen}) != len(seen):
            raise CampaignError(f"campaign.{key} = {seen}: values must differ in their first 6 digits (run ids)")
    counts = c["specimens"]
    if len(counts) == 1:
        counts = counts * len(c["strains_pct"])
    elif len(counts) != len(c["strains_pct"]):
        raise CampaignError(f"campaign.specimens = {c['specimens']}: one count, or one per strain amplitude "
                            f"({len(c['strains_pct'])} amplitudes)")
    curve_name, curve, cov = _mean_curve(g, Path(root))
    camp = Campaign(name=c["name"] or name, pressures_kPa=tuple(c["pressures_kPa"]),
                    strains_pct=tuple(c["strains_pct"]), specimens=tuple(counts), seed=c["seed"],
                    particles=c["particles"], frequency_Hz=c["frequency_Hz"], max_cycles=c["max_cycles"],
                    random=g["random"], curve_name=curve_name, cov_scale=g["cov_scale"], curve=curve, cov=cov,
                    base=base)
    # a COV too large for monotone curves, a gas cell too small: refused before anything is written
    try:
        random_grading(np.random.default_rng(0), curve, cov, camp.cov_scale,
                       name=f"grading.cov_scale = {camp.cov_scale:g}")
    except GradingError as exc:
        raise CampaignError(str(exc)) from None
    first = camp.runs()[0]
    if check:
        _check_specimen(camp, first)
    return camp


def _check_specimen(camp: Campaign, spec: RunSpec) -> None:
    import tempfile

    from .protocols.prepare import draw_specimen
    from .store import write_csv

    g = camp.grading_of(spec)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / GRADING_FILE
        write_csv(path, pd.DataFrame({"diameter_mm": g.diameters_mm, "passing_pct": g.passing_pct}))
        cfg = from_dict(camp.run_config(spec, str(path)))
        try:
            draw_specimen(cfg)
        except ConfigError as exc:
            raise CampaignError(f"[base] {exc}") from None


def read_toml(path: str | Path) -> dict:
    p = Path(path)
    try:
        with p.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise CampaignError(f"{p}: no such file") from None
    except IsADirectoryError:
        raise CampaignError(f"{p}: is a folder without {CAMPAIGN_FILE}") from None
    except tomllib.TOMLDecodeError as exc:
        raise CampaignError(f"{p}: not valid TOML ({exc})") from None


def load_campaign_file(path: str | Path, check: bool = True) -> Campaign:
    """A campaign from its TOML file (or a campaign folder's ``campaign.toml``); ``check``: also
    draw the first specimen to refuse a gas cell that cannot hold it."""
    p = Path(path)
    if p.is_dir():
        p = p / CAMPAIGN_FILE
    name = p.parent.name if p.name == CAMPAIGN_FILE else p.stem
    data = read_toml(p)
    try:
        return campaign_from_dict(data, name=name, root=p.parent, check=check)
    except ConfigError as exc:
        raise CampaignError(f"{p}: {exc}") from None


def campaign_files(path: str | Path) -> list[Path]:
    """The campaign(s) of CONFIG_OR_FOLDER: one TOML, a campaign folder, or a folder of TOMLs."""
    p = Path(path)
    if p.is_file():
        return [p]
    if p.is_dir():
        if (p / CAMPAIGN_FILE).exists():
            return [p / CAMPAIGN_FILE]
        files = sorted(p.glob("*.toml"))
        if not files:
            raise CampaignError(f"{p}: a folder with no {CAMPAIGN_FILE} and no *.toml campaign files")
        return files
    raise CampaignError(f"{p}: no such file or folder")


# --- the campaign folder -------------------------------------------------------------------------

def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _differences(old: dict, new: dict) -> list[str]:
    a, b = _flat(old), _flat(new)
    return [k for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]


@contextlib.contextmanager
def _lock(path: Path, blocking: bool = True) -> Iterator[bool]:
    """An exclusive lock held on ``path`` (flock: released when the process dies)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX: no locking
        yield True
        return
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | (0 if blocking else fcntl.LOCK_NB))
        except BlockingIOError:
            yield False
            return
        try:
            os.ftruncate(fd, 0)
            os.write(fd, str(os.getpid()).encode())
        except OSError:  # pragma: no cover
            pass
        yield True
    finally:
        os.close(fd)


def check_folder(camp: Campaign, out: str | Path) -> bool:
    """Refuse a folder that is not this campaign's (nothing written); True if it holds it already.

    Rerunning with another ``specimens`` count is allowed (the seeds of the other runs do not
    change); any other difference is refused.
    """
    from .store import _plain

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise CampaignError(f"-o {out}: exists and is not a folder")
    file = out / CAMPAIGN_FILE
    if file.exists():
        new = _plain(camp.to_dict())
        old = _plain(campaign_from_dict(read_toml(file), name=camp.name, root=out, check=False).to_dict())
        diff = [k for k in _differences(old, new) if k not in ("campaign.specimens", "campaign.name")]
        if diff:
            k = diff[0]
            raise CampaignError(f"-o {out}: holds another campaign ({k} = {_flat(old).get(k)!r} there, "
                                f"{_flat(new).get(k)!r} here); choose another folder")
        return old == new
    if out.exists() and any(p for p in out.iterdir() if p.name != LOCK_FILE):
        raise CampaignError(f"-o {out}: folder is not empty and holds no {CAMPAIGN_FILE}; choose another folder")
    return False


def open_folder(camp: Campaign, out: str | Path) -> Path:
    """Create the campaign folder (or check that it holds this campaign) and write ``campaign.toml``."""
    import tomli_w

    from .store import _plain, write_atomic

    out = Path(out)
    if check_folder(camp, out):
        return out
    new = _plain(camp.to_dict())
    out.mkdir(parents=True, exist_ok=True)
    header = (f"# liqdem campaign {camp.name}: the resolved campaign ({camp.total} runs); rerun it with\n"
              f"#   liqdem montecarlo {out}\n")
    write_atomic(out / CAMPAIGN_FILE, (header + tomli_w.dumps(new)).encode())
    return out


# --- one run ---------------------------------------------------------------------------------------

def campaign_row(path: Path) -> dict:
    """The summary row of one run directory (``summarize_run``) with the failure reason."""
    from .analysis.data import DataError, summarize_run
    from .store import RunDir

    try:
        row = summarize_run(path)
    except DataError as exc:
        return {"run_id": path.name, "status": "unreadable", "reason": str(exc)}
    doc = RunDir(path).read()
    row["reason"] = doc.get("reason", "") if row["status"] != "complete" else ""
    return row


def execute_run(job: dict, retry_failed: bool = False) -> dict:
    """Do (or finish) one run of a campaign and return its summary row; never raises for a run
    that fails (it is recorded as failed, with the reason, in its ``run.toml``)."""
    path = Path(job["path"])
    path.mkdir(parents=True, exist_ok=True)
    with _lock(path / LOCK_FILE):  # a leftover worker of a killed campaign finishes (or dies) first
        return _execute(path, job, retry_failed)


def _execute(path: Path, job: dict, retry_failed: bool) -> dict:
    from . import api
    from .store import RunDir, write_csv

    run = RunDir(path)
    doc = run.read() if run.exists() else {}
    status = doc.get("status")
    if status == "complete" or (status == "failed" and not retry_failed):
        return campaign_row(path)
    stage = "preparation"
    try:
        cfg = from_dict(job["config"])
        if job["grading"] is not None and not (path / GRADING_FILE).exists():
            write_csv(path / GRADING_FILE, pd.DataFrame(job["grading"]))
        spec = RunDir(path / SPECIMEN_DIR)
        if not (spec.exists() and spec.status == "complete"):
            RunDir.create(path, "cyclic", cfg, force=True, extra={"stage": "specimen preparation"})
            api.sample(cfg, spec.path, force=True)
            doc = {}
        stage = "cyclic test"
        if doc.get("specimen") and doc.get("status") in ("running", "interrupted"):
            api.resume_cyclic(path)
        else:
            (path / "checkpoint.npz").unlink(missing_ok=True)
            api.cyclic(cfg, spec.path.resolve(), path, force=True)
    except Exception as exc:  # any failure of one run is recorded, the others go on
        reason = f"{stage}: {type(exc).__name__}: {exc}"
        if not run.exists():
            RunDir.create(path, "cyclic", from_dict(job["config"]), force=True)
        run.update(status="failed", reason=reason)
    return campaign_row(path)


# --- a campaign ------------------------------------------------------------------------------------

def summary_rows(camp: Campaign, out: Path, live: bool = False) -> dict[str, dict]:
    """Every run's row, rebuilt from the run directories; runs not started are ``pending``. Unless
    ``live`` (a campaign is running in the folder), a run left ``running`` (by a killed campaign)
    is ``interrupted``."""
    rows = {}
    for spec in camp.runs():
        path = out / RUNS_DIR / spec.run_id
        if (path / "run.toml").exists():
            row = campaign_row(path)
            if row["status"] == "running" and not live:
                row["status"] = "interrupted"
        else:
            row = {"run_id": spec.run_id, "status": "pending", "seed": spec.seed, "p0_kPa": spec.pressure_kPa,
                   "strain_amp_pct": spec.strain_pct, "max_cycles": camp.max_cycles}
        rows[spec.run_id] = row
    return rows


def write_summary(out: Path, rows: list[dict]) -> Path:
    """``summary.csv``: the columns of :data:`liqdem.analysis.data.SUMMARY_COLUMNS`, then ``reason``."""
    from .analysis.data import SUMMARY_COLUMNS
    from .store import write_csv

    table = pd.DataFrame(rows, columns=[*SUMMARY_COLUMNS, "reason"])
    table["N_U"] = pd.array([None if v is None or (isinstance(v, float) and math.isnan(v)) else int(v)
                             for v in table["N_U"]], dtype="Int64")
    path = Path(out) / SUMMARY_FILE
    write_csv(path, table)
    return path


def rebuild_summary(out: str | Path) -> pd.DataFrame:
    """Rebuild ``summary.csv`` of a campaign folder from its run directories."""
    out = Path(out)
    camp = load_campaign_file(out / CAMPAIGN_FILE)
    camp = load_campaign_file(out / CAMPAIGN_FILE, check=False)
    with _lock(out / LOCK_FILE, blocking=False) as free:
        rows = summary_rows(camp, out, live=not free)  # locked: a campaign is running here
        write_summary(out, list(rows.values()))
    return pd.read_csv(out / SUMMARY_FILE, dtype={"run_id": str})


def condition_table(rows: list[dict]) -> list[dict]:
    """Per condition: runs, complete, failed, censored, N_U mean and COV of the liquefied runs."""
    from .analysis.data import SUMMARY_COLUMNS

    t = pd.DataFrame(rows, columns=SUMMARY_COLUMNS)
    out = []
    for (p, e), g in t.groupby(["p0_kPa", "strain_amp_pct"], sort=True):
        done = g[g["status"] == "complete"]
        cens = done["censored"].astype(bool) if len(done) else pd.Series(dtype=bool)
        nu = pd.to_numeric(done.loc[~cens, "N_U"], errors="coerce").dropna().to_numpy(dtype=float)
        out.append({
            "p0_kPa": float(p), "strain_amp_pct": float(e), "runs": int(len(g)), "complete": int(len(done)),
            "failed": int((g["status"] == "failed").sum()), "censored": int(cens.sum()),
            "NU_mean": float(nu.mean()) if nu.size else math.nan,
            "NU_cov": float(nu.std(ddof=1) / nu.mean()) if nu.size > 1 else math.nan,
            "wall_s_mean": float(pd.to_numeric(done["wall_s"], errors="coerce").mean()) if len(done) else math.nan,
        })
    return out


@dataclass
class CampaignResult:
    out: Path
    rows: list[dict]
    ran: int
    skipped: int
    wall_s: float
    workers: int
    backend: str

    @property
    def failed(self) -> int:
        return sum(r["status"] == "failed" for r in self.rows)

    @property
    def unfinished(self) -> int:
        return sum(r["status"] not in DONE for r in self.rows)


def run_campaign(camp: Campaign, out: str | Path, workers: int | None = None, scheduler: str | None = None,
                 retry_failed: bool = False, progress: Callable[[str, dict], None] | None = None,
                 tick_s: float = 1.0) -> CampaignResult:
    """Run (or continue) a campaign into the folder ``out``; see the module help.

    ``progress(event, info)`` is called with ``"start"``, then ``"tick"`` about every ``tick_s``
    seconds and ``"run"`` when a run ends (``info["row"]``); info has the counts done, failed,
    running, pending and the estimated seconds left (``left_s``, None until a run has ended).
    """
    out = Path(out).resolve()
    check_folder(camp, out)
    out.mkdir(parents=True, exist_ok=True)
    with _lock(out / LOCK_FILE, blocking=False) as free:
        if not free:
            raise CampaignError(f"-o {out}: another liqdem montecarlo is running this campaign")
        open_folder(camp, out)
        return _run_locked(camp, out, workers, scheduler, retry_failed, progress, tick_s)


def _run_locked(camp, out, workers, scheduler, retry_failed, progress, tick_s) -> CampaignResult:
    t0 = time.perf_counter()
    specs = camp.runs()
    rows = summary_rows(camp, out)
    todo = [s for s in specs if rows[s.run_id]["status"] not in DONE
            or (retry_failed and rows[s.run_id]["status"] == "failed")]
    skipped = len(specs) - len(todo)
    resumed = sum(rows[s.run_id]["status"] in ("interrupted", "running") for s in todo)
    write_summary(out, list(rows.values()))
    state = {"total": len(specs), "skipped": skipped, "resumed": resumed, "todo": len(todo), "ran": 0,
             "out": str(out), "left_s": None}

    def counts(pending=()):
        vals = list(rows.values())
        state.update(done=sum(r["status"] == "complete" for r in vals),
                     failed=sum(r["status"] == "failed" for r in vals),
                     running=min(len(pending), state.get("workers", 1)), pending=len(pending),
                     elapsed_s=time.perf_counter() - t0)
        if state["ran"]:
            state["left_s"] = state["elapsed_s"] / state["ran"] * len(pending)
        return state

    if not todo:
        if progress:
            progress("start", {**counts(), "workers": 0, "backend": "none"})
        return CampaignResult(out, list(rows.values()), 0, skipped, time.perf_counter() - t0, 0, "none")
    if scheduler:
        ex = DaskExecutor(scheduler)
    else:
        ex = ProcessExecutor(min(workers or cpu_count(), len(todo)))
    state.update(workers=ex.workers, backend=ex.backend)
    if progress:
        progress("start", counts(todo))
    futures = {}
    try:
        for s in todo:
            futures[ex.submit(execute_run, camp.job(s, out), retry_failed, key=s.run_id)] = s
        pending = set(futures)
        while pending:
            done, pending = ex.wait(pending, tick_s)
            for f in done:
                s = futures[f]
                try:
                    row = f.result()
                except Exception as exc:  # the executor failed, not the run (which records its failures)
                    if is_broken(exc):
                        raise CampaignAborted(f"a worker process died ({type(exc).__name__}: {exc}); "
                                              f"{len(pending) + 1} run(s) unfinished, rerun to continue") from exc
                    row = _record_lost(out / RUNS_DIR / s.run_id, camp.job(s, out), exc)
                rows[s.run_id] = row
                state["ran"] += 1
                write_summary(out, list(rows.values()))
                if progress:
                    progress("run", {**counts(pending), "row": row})
            if progress and not done:
                progress("tick", counts(pending))
    except BaseException:
        ex.cancel(set(futures))
        rows.update(summary_rows(camp, out, live=False))
        write_summary(out, list(rows.values()))
        raise
    finally:
        with contextlib.suppress(Exception):
            ex.close()
    return CampaignResult(out, list(rows.values()), state["ran"], skipped, time.perf_counter() - t0,
                          ex.workers, ex.backend)


def _record_lost(path: Path, job: dict, exc: BaseException) -> dict:
    """A run whose worker was lost (e.g. Dask's KilledWorker after repeated crashes): failed."""
    from .store import RunDir

    path.mkdir(parents=True, exist_ok=True)
    run = RunDir(path)
    if not run.exists():
        RunDir.create(path, "cyclic", from_dict(job["config"]), force=True)
    if run.read().get("status") != "complete":
        run.update(status="failed", reason=f"worker lost: {type(exc).__name__}: {exc}")
    return campaign_row(path)


# --- the report (paper Tables 2-4, Figures 3-6) ----------------------------------------------------

def _campaign_table(out: Path) -> tuple[Campaign, pd.DataFrame]:
    from .analysis.data import load_campaign

    out = Path(out)
    camp = load_campaign_file(out / CAMPAIGN_FILE, check=False)
    if not (out / SUMMARY_FILE).exists():
        rebuild_summary(out)
    return camp, load_campaign(out)


def run_gradings(out: Path, camp: Campaign) -> tuple[np.ndarray, list[str]]:
    """Percent passing of every run's grading at the campaign's sieves (rows: runs on disk)."""
    curves, ids = [], []
    for spec in camp.runs():
        path = Path(out) / RUNS_DIR / spec.run_id / GRADING_FILE
        if path.exists():
            t = pd.read_csv(path)
            curves.append(np.interp(camp.curve.diameters_mm, t["diameter_mm"], t["passing_pct"]))
            ids.append(spec.run_id)
        elif not camp.random and (Path(out) / RUNS_DIR / spec.run_id).exists():
            curves.append(camp.curve.passing_pct.copy())
            ids.append(spec.run_id)
    return np.array(curves).reshape(-1, camp.curve.diameters_mm.size), ids


def _specimen_curves(out: Path, camp: Campaign, ids: list[str]) -> np.ndarray:
    from .psd import specimen_curve

    curves = []
    for rid in ids:
        path = Path(out) / RUNS_DIR / rid / SPECIMEN_DIR / "particles.csv"
        if path.exists():
            d = 2e3 * pd.read_csv(path, usecols=["radius_m"])["radius_m"].to_numpy()
            curves.append(specimen_curve(d, camp.curve.diameters_mm))
    return np.array(curves).reshape(-1, camp.curve.diameters_mm.size)


def _mean_cov(curves: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    if len(curves) == 0:
        n = curves.shape[1]
        return np.full(n, math.nan), np.full(n, math.nan)
    mean = curves.mean(axis=0)
    sd = curves.std(axis=0, ddof=1) if len(curves) > 1 else np.full(curves.shape[1], math.nan)
    with np.errstate(invalid="ignore", divide="ignore"):
        cov = np.where(mean > 0, sd / np.where(mean > 0, mean, 1.0), 0.0)
    return mean, cov


def grading_statistics(out: str | Path) -> pd.DataFrame:
    """Paper Table 2 for a campaign: mean and COV of percent passing at each sieve over the runs'
    grading curves (and over their drawn specimens, by mass), next to the target and Table 2."""
    out = Path(out)
    camp = load_campaign_file(out / CAMPAIGN_FILE, check=False)
    curves, ids = run_gradings(out, camp)
    spec = _specimen_curves(out, camp, ids)
    m, c = _mean_cov(curves)
    sm, sc = _mean_cov(spec)
    paper, paper_cov = ottawa_f65(), ottawa_f65_cov()
    on_paper = np.isclose(camp.curve.diameters_mm[:, None], paper.diameters_mm[None, :])
    rows = []
    for k, d in enumerate(camp.curve.diameters_mm):
        hit = np.nonzero(on_paper[k])[0]
        rows.append({
            "D_mm": float(d),
            "mean_pct_table2": float(paper.passing_pct[hit[0]]) if hit.size else math.nan,
            "cov_table2": float(paper_cov[hit[0]]) if hit.size else math.nan,
            "mean_pct_target": float(camp.curve.passing_pct[k]),
            "cov_target": float(camp.cov[k] * camp.cov_scale) if camp.random else 0.0,
            "mean_pct": float(m[k]), "cov": float(c[k]),
            "mean_pct_specimens": float(sm[k]), "cov_specimens": float(sc[k]),
            "curves": len(curves), "specimens": len(spec),
        })
    return pd.DataFrame(rows)


def nu_statistics(out: str | Path) -> pd.DataFrame:
    """Paper Tables 3-4 for a campaign: per condition the runs, failures, censored runs, mean and
    COV of N_U over the liquefied runs, next to the paper's DEM Monte Carlo and the experiments."""
    from .analysis.data import paper_nu_statistics

    _, table = _campaign_table(Path(out))
    rows = condition_table(table.to_dict("records"))
    paper = paper_nu_statistics()
    for r in rows:
        hit = paper[np.isclose(paper["p0_kPa"], r["p0_kPa"]) & np.isclose(paper["strain_amp_pct"],
                                                                         r["strain_amp_pct"])]
        r.pop("wall_s_mean")
        r["NU_mean_paper"] = float(hit["NU_mean_dem"].iloc[0]) if len(hit) else math.nan
        r["NU_cov_paper"] = float(hit["NU_cov_dem"].iloc[0]) if len(hit) else math.nan
        r["NU_exp"] = float(hit["NU_exp"].iloc[0]) if len(hit) else math.nan
    return pd.DataFrame(rows)


def report_figures(out: str | Path, folder: str | Path | None = None) -> list[Path]:
    """The paper's figures for a campaign, as PNG files in ``folder`` (default ``DIR/figures``):
    the grading envelope (Fig. 4), N_U distributions per strain amplitude (Fig. 5) and
    eps-N_U with the experimental curve (Figs. 3 and 6), one per confining pressure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    from .analysis.data import complete, paper_nu_statistics

    out = Path(out)
    camp, table = _campaign_table(out)
    folder = Path(folder) if folder else out / "figures"
    folder.mkdir(parents=True, exist_ok=True)
    written = []

    d = camp.curve.diameters_mm
    curves, _ = run_gradings(out, camp)
    fig, ax = plt.subplots(figsize=(6, 4.2))
    for c in curves:
        ax.plot(d, c, color="0.7", lw=0.6)
    if len(curves):
        ax.plot(d, curves.mean(axis=0), "r--", lw=1.8, label=f"mean of {len(curves)} generated curves")
    paper = ottawa_f65()
    ax.plot(paper.diameters_mm, paper.passing_pct, "ko", ms=4, mfc="none", label="Ottawa F-65 (Table 2)")
    ax.set_xscale("log")
    _plain_log_ticks(ax.xaxis)
    ax.set_xlabel("particle diameter D [mm]")
    ax.set_ylabel("percent passing [%]")
    ax.set_title(f"{camp.name}: generated grading curves (Fig. 4)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    written.append(_save(fig, folder / "fig4_grading_envelope.png"))

    done = complete(table)
    ref = paper_nu_statistics()
    for p in sorted(set(done["p0_kPa"])):
        at = done[np.isclose(done["p0_kPa"], p)]
        strains = sorted(set(at["strain_amp_pct"]))
        fig, axes = plt.subplots(1, len(strains), figsize=(3.2 * len(strains), 3.2), squeeze=False)
        for ax, e in zip(axes[0], strains, strict=True):
            g = at[np.isclose(at["strain_amp_pct"], e)]
            nu = g.loc[~g["censored"], "N_U"].to_numpy(dtype=float)
            if nu.size:
                bins = np.arange(nu.min() - 0.5, nu.max() + 1.5, max(1.0, np.ceil((nu.max() - nu.min() + 1) / 15)))
                ax.hist(nu, bins=bins, color="tab:blue", alpha=0.8, edgecolor="k")
                ax.axvline(nu.mean(), color="r", ls="--", label=f"mean {nu.mean():.2f}")
            cens = int(g["censored"].sum())
            ax.set_title(f"{e:g} %" + (f" ({cens} censored)" if cens else ""), fontsize=9)
            ax.set_xlabel("N_U")
            ax.xaxis.set_major_locator(MaxNLocator(integer=True))
            ax.yaxis.set_major_locator(MaxNLocator(integer=True))
            if nu.size:
                ax.legend(fontsize=7)
        axes[0][0].set_ylabel("runs")
        fig.suptitle(f"{camp.name}: N_U at {p:g} kPa (Fig. 5)", fontsize=10)
        written.append(_save(fig, folder / f"fig5_nu_distribution_p{p:g}kPa.png"))

        fig, ax = plt.subplots(figsize=(5.5, 4.2))
        liq = at[~at["censored"]]
        ax.plot(liq["N_U"], liq["strain_amp_pct"], ".", color="0.5", label="MCS runs")
        cens = at[at["censored"]]
        if len(cens):
            ax.plot(cens["max_cycles"], cens["strain_amp_pct"], ">", color="0.5", mfc="none",
                    label="censored (N_U > cap)")
        means = liq.groupby("strain_amp_pct")["N_U"].mean()
        ax.plot(means.to_numpy(), means.index.to_numpy(), "bs-", label="MCS mean (this campaign)")
        r = ref[np.isclose(ref["p0_kPa"], p)].sort_values("strain_amp_pct")
        if len(r):
            source = {100.0: "LEAP, El Ghoraiby et al. 2020", 200.0: "Vasko 2015"}.get(float(p), "paper")
            ax.plot(r["NU_exp"], r["strain_amp_pct"], "r-o", label=f"experiments ({source})")
            ax.plot(r["NU_mean_dem"], r["strain_amp_pct"], "g^--", mfc="none", label="paper's DEM mean")
        ax.set_xscale("log")
        ax.set_yscale("log")
        _plain_log_ticks(ax.xaxis)
        _plain_log_ticks(ax.yaxis)
        ax.set_xlabel("number of cycles to liquefaction N_U")
        ax.set_ylabel("axial strain amplitude [%]")
        fig_no = {100.0: "Fig. 3", 200.0: "Fig. 6"}.get(float(p), "Figs. 3, 6")
        ax.set_title(f"{camp.name}: eps - N_U at {p:g} kPa ({fig_no})", fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
        written.append(_save(fig, folder / f"fig3_6_eps_nu_p{p:g}kPa.png"))
    return written


def _plain_log_ticks(axis) -> None:
    from matplotlib.ticker import FuncFormatter, LogLocator

    axis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
    axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    axis.set_minor_formatter(FuncFormatter(lambda v, _: ""))


def _save(fig, path: Path) -> Path:
    import io

    import matplotlib.pyplot as plt

    from .store import write_atomic

    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png", dpi=130)
    plt.close(fig)
    write_atomic(path, buf.getvalue())
    return path
