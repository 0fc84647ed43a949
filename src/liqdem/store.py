"""Run directories on disk: ``run.toml`` + CSV tables + an ``.npz`` restart state.

A run directory is created with ``status = "running"`` before any work and marked
``"complete"`` (or ``"failed"``, with the reason) at the end; every file is written to a
temporary name and moved into place, so a file is either whole or absent, and an interrupted run
is never marked done.

One process writes a run directory at a time: :func:`writing` holds its ``.lock`` (flock, with the
writer's pid in it; the kernel releases it when the process dies, so a lock left by a killed run
is no lock). A run directory is checked (:func:`check_output`) before any work starts: a file in
the way, a folder that cannot be written, a run that is there already (finished, interrupted or
being written) are refused with one line. A ``run.toml`` or restart state that cannot be read is
bad input (:class:`~liqdem.config.ConfigError`) that names the file, never a traceback.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import math
import os
import platform
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import tomli_w

from . import __version__
from .config import (
    Config,
    ConfigError,
    from_dict,
    read_toml,  # the standard library's, or tomli before Python 3.11
)

RUN_FILE = "run.toml"
STATE_FILE = "state.npz"
CHECKPOINT_FILE = "checkpoint.npz"
LOCK_FILE = ".lock"
TABLE_FILES = ("particles.csv", "cycles.csv", "timeseries.csv")
SNAPSHOT_DIR = "vtk"  # the ParaView snapshots a test writes with --vtk-every (liqdem.vtk)
# the start of the test in a test's state files (state.npz, checkpoint.npz): reduced positions,
# cell matrix and time (absent from the files of runs made before they were kept, and of samples)
START_KEYS = {"s": "test_s0", "H": "test_H_start", "t": "test_t0"}
FIGURES_DIR = "figures"  # a run's own figures (liqdem.analysis.run_plots), listed in run.toml's ``figures``
UNFINISHED = ("running", "interrupted")


def flat(d: dict, prefix: str = "") -> dict:
    """A nested table as {"section.key": value}."""
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def differences(old: dict, new: dict) -> list[str]:
    """The dotted keys whose values differ between two nested tables (one missing counts), sorted."""
    a, b = flat(old), flat(new)
    return [k for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]


def plain(value: Any) -> Any:
    """Make a value TOML-writable: numpy scalars and arrays to Python, None and NaN dropped."""
    if isinstance(value, dict):
        return {str(k): plain(v) for k, v in value.items() if plain(v) is not None}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [plain(v) for v in list(value)]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, Path):
        return str(value)
    return value


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_UMASK = _umask()


def write_atomic(path: Path, data: bytes) -> None:
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes it private; a result file is as any other file
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_csv(path: Path, table: pd.DataFrame) -> None:
    write_atomic(path, table.to_csv(index=False, float_format="%.10g").encode())


def write_npz(path: Path, compress: bool = False, **arrays) -> None:
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".npz", dir=path.parent)
    os.close(fd)
    try:
        (np.savez_compressed if compress else np.savez)(tmp, **arrays)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def versions() -> dict:
    import numba

    return {"liqdem": __version__, "python": platform.python_version(), "numpy": np.__version__,
            "numba": numba.__version__}


class RunDir:
    """One run on disk."""

    def __init__(self, path: str | Path):
        self.path = Path(path)

    @property
    def run_file(self) -> Path:
        return self.path / RUN_FILE

    def exists(self) -> bool:
        return self.run_file.exists()

    def read(self) -> dict:
        """The run's ``run.toml`` (a ConfigError names the file when it cannot be read)."""
        if self.path.exists() and not self.path.is_dir():
            raise ConfigError(f"{self.path}: is a file, not a liqdem run directory")
        if not self.run_file.exists():
            raise ConfigError(f"{self.path}: not a liqdem run directory (no {RUN_FILE})")
        doc = read_toml(self.run_file, corrupt="unreadable, truncated or corrupt")
        _check_structure(self.run_file, doc)
        return doc

    @property
    def status(self) -> str | None:
        return self.read().get("status") if self.exists() else None

    def config(self, doc: dict | None = None) -> Config:
        """The run's configuration (of ``doc``, its run.toml already read, if given)."""
        try:
            return from_dict((self.read() if doc is None else doc).get("config", {}))
        except ConfigError as exc:
            raise ConfigError(f"{self.run_file}: its [config] is not valid ({exc})") from None

    @classmethod
    def create(cls, path: str | Path, kind: str, cfg: Config, force: bool = False,
               extra: dict | None = None) -> RunDir:
        """Start a run: refuses to replace a finished run unless ``force``."""
        run = cls(path)
        check_output(run.path, force=force)
        _make_dirs(run.path, "-o")
        if force:  # nothing of the replaced run may survive into the new one
            for stale in (RUN_FILE, STATE_FILE, CHECKPOINT_FILE, *TABLE_FILES):
                (run.path / stale).unlink(missing_ok=True)
            shutil.rmtree(run.path / SNAPSHOT_DIR, ignore_errors=True)
            run.remove_figures()
        doc = {
            "kind": kind,
            "status": "running",
            "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            "versions": versions(),
            "config": cfg.to_dict(),
        }
        doc.update(extra or {})
        run.write(doc)
        return run

    def write(self, doc: dict) -> None:
        write_atomic(self.run_file, tomli_w.dumps(plain(doc)).encode())

    def update(self, **fields) -> dict:
        doc = self.read()
        doc.update(fields)
        self.write(doc)
        return doc

    def finish(self, summary: dict, **fields) -> dict:
        """Mark the run complete with its summary; figures drawn of an earlier state of it (a resumed
        run) are removed with their record."""
        doc = self.read()
        for rel in doc.pop("figures", []):
            (self.path / rel).unlink(missing_ok=True)
        doc.update(status="complete", summary=summary, **fields)
        self.write(doc)
        return doc

    def remove_figures(self) -> None:
        """Remove the PNG files of the run's figures folder (and the folder once empty)."""
        folder = self.path / FIGURES_DIR
        if not folder.is_dir():
            return
        for png in folder.glob("*.png"):
            png.unlink(missing_ok=True)
        if not any(folder.iterdir()):
            folder.rmdir()

    def fail(self, reason: str) -> dict:
        return self.update(status="failed", reason=reason)


def _check_structure(path: Path, doc: dict) -> None:
    """Refuse a ``run.toml`` that lost part of what :meth:`RunDir.create` and :meth:`RunDir.finish` write
    (a file cut short can still be valid TOML): its kind and status, every section of its config, the
    summary of a finished run."""
    from .config import SECTIONS

    if not isinstance(doc.get("kind"), str) or not isinstance(doc.get("status"), str):
        raise ConfigError(f"{path}: not a liqdem run.toml, or truncated (no kind and status)")
    config = doc.get("config")
    missing = [s for s in SECTIONS if not isinstance(config, dict) or not isinstance(config.get(s), dict)]
    if missing:
        raise ConfigError(f"{path}: truncated or corrupt: its config lacks [{', '.join(missing)}]")
    if doc["status"] == "complete" and not isinstance(doc.get("summary"), dict):
        raise ConfigError(f"{path}: truncated or corrupt: a complete run without its [summary]")


# --- one writer per run directory -------------------------------------------------------------

_HELD: dict[Path, int] = {}  # the locks this process holds, by file: taking one again is no conflict


@contextlib.contextmanager
def lock(path: str | Path, blocking: bool = True) -> Iterator[bool]:
    """An exclusive lock held on the file ``path`` (flock: released when the process dies), with this
    process's pid written in it. Yields whether it was had (always with ``blocking``). A process may
    take a lock it holds already (a campaign's run, then the test in it)."""
    key = Path(path).resolve()
    if key in _HELD:
        _HELD[key] += 1
        try:
            yield True
        finally:
            _HELD[key] -= 1
        return
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX: no locking
        yield True
        return
    fd = os.open(key, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | (0 if blocking else fcntl.LOCK_NB))
        except BlockingIOError:
            yield False
            return
        with contextlib.suppress(OSError):
            os.ftruncate(fd, 0)
            os.write(fd, str(os.getpid()).encode())
        _HELD[key] = 1
        try:
            yield True
        finally:
            del _HELD[key]
    finally:
        os.close(fd)


def lock_holder(path: str | Path) -> int | None:
    """The pid of the process holding the lock file ``path`` now, or None when it is free (a lock
    left by a process that died is free: the kernel released it)."""
    path = Path(path)
    if not path.exists() or Path(path).resolve() in _HELD:
        return None
    with lock(path, blocking=False) as free:
        if free:
            return None
    try:
        return int(path.read_text().strip() or 0) or None
    except (OSError, ValueError):
        return None


def _first_existing(path: Path) -> Path:
    p = path.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def check_writable(path: str | Path, option: str = "-o", what: str = "a directory for the run") -> None:
    """Refuse a folder to be written that is a file, lies under a file, or cannot be written."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ConfigError(f"{option} {path}: is a file; give {what}")
    base = _first_existing(path)
    if not base.is_dir():
        raise ConfigError(f"{option} {path}: {base} is a file, not a folder; give {what}")
    if not os.access(base, os.W_OK | os.X_OK):
        raise ConfigError(f"{option} {path}: {base} cannot be written (permission denied)")


def check_output(path: str | Path, force: bool = False, option: str = "-o") -> None:
    """Refuse, before any work, a run directory that cannot be this run's: a file in the way, a
    folder that cannot be written, a run being written by another process, and (unless ``force``)
    a run that is there already or a folder that holds other files."""
    path = Path(path)
    check_writable(path, option)
    holder = lock_holder(path / LOCK_FILE)
    if holder is not None:
        raise ConfigError(f"{option} {path}: a liqdem process (pid {holder}) is writing a run there now; wait for it "
                          f"to end or choose another directory")
    run = RunDir(path)
    if run.exists() and not force:
        try:
            doc = run.read()
        except ConfigError:
            raise ConfigError(f"{option} {path}: holds a run whose {RUN_FILE} cannot be read; pass --force to "
                              f"replace it") from None
        kind, status = doc.get("kind"), doc.get("status")
        if status in UNFINISHED:  # nobody holds its lock: its process is gone
            if kind == "cyclic":
                raise ConfigError(f"{option} {path}: holds an interrupted cyclic run ({doc.get('cycles_done', 0)} "
                                  f"cycles done; its process is gone); continue it with `liqdem cyclic --resume "
                                  f"{path}`, or pass --force to start it again")
            raise ConfigError(f"{option} {path}: holds an interrupted {kind} run (its process is gone); pass --force "
                              f"to start it again")
        raise ConfigError(f"{option} {path}: already holds a {status} {kind} run; choose another directory or pass "
                          f"--force to replace it")
    if path.is_dir() and not run.exists() and not force and \
            any(p.name != LOCK_FILE for p in path.iterdir()):
        raise ConfigError(f"{option} {path}: directory is not empty; pass --force to use it")


def _make_dirs(path: Path, option: str) -> list[Path]:
    """Create ``path`` and its missing parents; the folders made, outermost first."""
    made = []
    p = path.absolute()
    while not p.exists():
        made.append(p)
        p = p.parent
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"{option} {path}: cannot be created ({exc.strerror or exc})") from None
    return made[::-1]


@contextlib.contextmanager
def writing(path: str | Path, option: str = "-o") -> Iterator[Path]:
    """Be the one writer of the run directory ``path`` while the block runs: its ``.lock`` is held
    (a second writer is refused, even with --force). A directory this made and left without a
    ``run.toml`` (the run was refused before it began) is removed again."""
    path = Path(path)
    made = _make_dirs(path, option)
    try:
        with lock(path / LOCK_FILE, blocking=False) as free:
            if not free:
                raise ConfigError(f"{option} {path}: a liqdem process (pid {lock_holder(path / LOCK_FILE)}) is "
                                  f"writing a run there now; wait for it to end or choose another directory")
            try:
                yield path
            finally:
                if made and not (path / RUN_FILE).exists():
                    (path / LOCK_FILE).unlink(missing_ok=True)
    finally:
        if made and not (path / RUN_FILE).exists():
            for d in reversed(made):
                with contextlib.suppress(OSError):
                    d.rmdir()


# --- restart states ------------------------------------------------------------------------------

def save_state(path: Path, system, start: dict | None = None, test_state: dict | None = None,
               compress: bool = False) -> None:
    """The restart state of a :class:`liqdem.dem.System` (numpy arrays only, no pickle), and the
    state at the start of the test (``start``: ``s``, ``H``, ``t``; :data:`START_KEYS`) if given.
    ``test_state``: a cyclic test's own state (``test_*`` arrays): its checkpoint, or the state file of
    a finished run, which can so be continued to more cycles. ``compress``: for a file kept (a test's
    samples grow with its cycles), not for a checkpoint rewritten every cycle."""
    snap = system.snapshot()
    extra = {} if start is None else {START_KEYS[k]: np.asarray(start[k]) for k in START_KEYS}
    extra |= {f"test_{k}": v for k, v in (test_state or {}).items()}
    write_npz(path, compress=compress, radii=system.r, density=np.array(system.density),
              damping=np.array(system.damping), skin=np.array(system.skin), **snap, **extra)


def holds_test_state(path: Path) -> bool:
    """Whether a state file holds a cyclic test's own state (:func:`save_state` ``test_state``; the
    state files of runs finished by older versions do not), so that its run can go on."""
    import zipfile

    try:
        with zipfile.ZipFile(path) as z:
            return "test_cycles.npy" in z.namelist()  # not only the start of the test (START_KEYS)
    except (OSError, zipfile.BadZipFile):
        return False


def start_of(arrays: dict) -> dict | None:
    """The start of the test (``s``, ``H``, ``t``) recorded in a state file's arrays, or None."""
    if not all(key in arrays for key in START_KEYS.values()):
        return None
    return {k: arrays[key] for k, key in START_KEYS.items()}


def load_state(path: Path):
    """Rebuild the :class:`liqdem.dem.System` saved by :func:`save_state`."""
    from .dem import System

    snap = read_npz(path)
    try:
        system = System(snap["radii"], snap["H"], snap["s"], snap["mat"], float(snap["density"]),
                        damping=float(snap["damping"]), dt=float(snap["clock"][1]))
        system.skin = float(snap["skin"])
        system.restore(snap)
    except (KeyError, IndexError, TypeError, ValueError) as exc:
        raise ConfigError(f"{path}: not a restart state of liqdem ({type(exc).__name__}: {exc})") from None
    return system


def read_npz(path: Path) -> dict[str, np.ndarray]:
    """Every array of an ``.npz`` file (a ConfigError names the file when it is missing, truncated or
    corrupt)."""
    import zipfile

    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise ConfigError(f"{path}: no restart state") from None
    except (EOFError, OSError, ValueError, KeyError, zipfile.BadZipFile) as exc:
        raise ConfigError(f"{path}: unreadable restart state, truncated or corrupt ({type(exc).__name__}: "
                          f"{exc or 'empty file'})") from None
