"""Reading cyclic runs and campaigns: one summary row per run, and each run's cycles table.

A campaign folder holds ``campaign.toml``, ``runs/<run_id>/`` (cyclic run directories) and
``summary.csv`` (one row per run, columns :data:`SUMMARY_COLUMNS`). :func:`summarize_run` is the
single definition of a summary row: the campaign command writes ``summary.csv`` with it
(:func:`write_summary`), and :func:`load_campaign` rebuilds the table with it when there is no
``summary.csv``.

Summary columns (units in the names): ``p0_kPa`` is the confining pressure the specimen was
prepared at (the run's ``config.sample.pressure_kPa``, the campaign condition; the measured mean
stress at the start of the test when the config lacks it), ``strain_amp_pct`` the axial strain
amplitude, ``N_U`` the cycle of liquefaction (empty when ``censored``: the run reached its cycle
cap ``max_cycles`` without liquefying, so N_U > cycles_run), grading statistics D10..D80 (mm), Cu
and CC (percent by mass coarser than 0.2 mm) of the drawn specimen. ``test`` (triaxial or
simple-shear) and ``control`` (strain or stress) say what the run was; a stress-controlled run has
its cyclic stress ratio in ``csr``, no strain amplitude, and its N_U at ``cyclic.criterion``.
The eps–N_U analyses (Wöhler fits, theta, compare) read strain-controlled triaxial runs only
(:func:`strain_controlled`); the CSR–N ones (:mod:`liqdem.analysis.csr`) the stress-controlled.
"""

from __future__ import annotations

import math
from importlib import resources
from pathlib import Path

import numpy as np
import pandas as pd

from ..config import (
    ConfigError,  # the standard library's, or tomli before Python 3.11
)

SUMMARY_COLUMNS = [
    "run_id", "status", "seed", "p0_kPa", "strain_amp_pct", "e0", "D10_mm", "D50_mm", "D60_mm",
    "D80_mm", "Cu", "CC_pct", "N_U", "censored", "cycles_run", "max_cycles", "q_max_1_kPa", "wall_s",
    "test", "control", "csr",
]
CYCLE_COLUMNS = [
    "cycle", "q_max_kPa", "q_min_kPa", "p_at_qmax_kPa", "p_at_qmin_kPa", "p_end_kPa", "r_u",
    "r_u_max", "loop_area_kJ_m3", "secant_modulus_MPa", "asymmetry", "q_max_ratio", "delta_s",
]
# what the analyses need of a summary table (a CSV of measurements may hold only these; csr in place of
# strain_amp_pct for stress-controlled runs)
REQUIRED_COLUMNS = ["p0_kPa", "strain_amp_pct", "N_U"]
_GRADING = ("D10_mm", "D50_mm", "D60_mm", "D80_mm", "Cu", "CC_pct")
_RUN_KEYS = ("p0_kPa", "N_U", "censored", "cycles_run", "max_cycles")


class DataError(ConfigError):
    """Bad input data: the message names the file, the field and what is allowed."""


# --- one run ---------------------------------------------------------------------------------

def read_toml(path: Path) -> dict:
    """A TOML file (a run's ``run.toml``); DataError when it is missing or not TOML."""
    from .. import config

    return config.read_toml(path, DataError)


def read_run(run_dir: str | Path) -> dict:
    """The ``run.toml`` of a cyclic run directory (DataError if it is not one)."""
    run_dir = Path(run_dir)
    doc = read_toml(run_dir / "run.toml")
    if doc.get("kind") != "cyclic":
        raise DataError(f"{run_dir / 'run.toml'}: kind = {doc.get('kind')!r}; expected a cyclic run "
                        f"(kind = \"cyclic\")")
    return doc


def _num(value):
    if value is None or isinstance(value, bool):
        return None
    if isinstance(value, (int, float)):
        return value
    try:
        return float(value)
    except (TypeError, ValueError):
        return None


def summarize_run(run_dir: str | Path) -> dict:
    """One ``summary.csv`` row (keys :data:`SUMMARY_COLUMNS`, in order) from a cyclic run directory.

    A run that is not complete gets its status, seed and condition (from its config) and None
    elsewhere. ``N_U`` is an int, or None when the run is censored or not complete.
    """
    run_dir = Path(run_dir)
    doc = read_run(run_dir)
    status = str(doc.get("status", "unknown"))
    cfg = doc.get("config", {}) or {}
    sample = cfg.get("sample", {}) or {}
    cyc = cfg.get("cyclic", {}) or {}
    s = doc.get("summary", {}) or {}
    row = dict.fromkeys(SUMMARY_COLUMNS)
    row["run_id"] = run_dir.name
    row["status"] = status
    row["seed"] = doc.get("seed", sample.get("seed"))
    row["p0_kPa"] = _num(sample.get("pressure_kPa", s.get("p0_kPa")))
    row["max_cycles"] = s.get("max_cycles", cyc.get("max_cycles"))
    where = run_dir / "run.toml"
    row["test"], row["control"] = str(cyc.get("test", "triaxial")), str(cyc.get("control", "strain"))
    level = "csr" if row["control"] == "stress" else "strain_pct"
    if level == "csr":
        row["csr"] = _num(s.get("csr", cyc.get("csr")))
    else:
        row["strain_amp_pct"] = _num(s.get("strain_pct", cyc.get("strain_pct")))
    if status != "complete":
        return row
    missing = [k for k in (level, *_RUN_KEYS) if k not in s]
    if missing:
        raise DataError(f"{where}: [summary] lacks {', '.join(missing)}")
    censored = s["censored"]
    if not isinstance(censored, bool):
        raise DataError(f"{where}: summary.censored = {censored!r}; must be true or false")
    n_u = s["N_U"]
    if censored:
        if n_u not in ("censored", None) and not isinstance(n_u, int):
            raise DataError(f"{where}: summary.N_U = {n_u!r}; must be an integer or \"censored\"")
        n_u = None
    elif isinstance(n_u, bool) or not isinstance(n_u, int) or n_u < 1:
        raise DataError(f"{where}: summary.N_U = {n_u!r} with censored = false; must be an integer >= 1")
    row["N_U"] = n_u
    row["censored"] = censored
    row["e0"] = _num(s.get("e0"))
    for k in _GRADING:
        row[k] = _num(s.get(k))
    row["cycles_run"] = s["cycles_run"]
    row["q_max_1_kPa"] = _num(s.get("q_max_1_kPa"))
    row["wall_s"] = _num(s.get("wall_s"))
    if row["p0_kPa"] is None:
        row["p0_kPa"] = _num(s["p0_kPa"])
    return row


def write_summary(path: str | Path, rows: list[dict]) -> None:
    """Write ``summary.csv`` atomically from :func:`summarize_run` rows (N_U empty when censored)."""
    from ..store import write_csv

    table = pd.DataFrame(rows, columns=SUMMARY_COLUMNS)
    table["N_U"] = pd.array([None if v is None or (isinstance(v, float) and math.isnan(v)) else int(v)
                             for v in table["N_U"]], dtype="Int64")
    write_csv(Path(path), table)


def read_cycles(run_dir: str | Path) -> pd.DataFrame:
    """The ``cycles.csv`` of a run directory (DataError if missing or without cycle and delta_s)."""
    path = Path(run_dir) / "cycles.csv"
    try:
        table = pd.read_csv(path)
    except FileNotFoundError:
        raise DataError(f"{path}: no such file") from None
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise DataError(f"{path}: not a readable CSV ({exc})") from None
    missing = [c for c in ("cycle", "delta_s") if c not in table.columns]
    if missing:
        raise DataError(f"{path}: missing column(s) {', '.join(missing)}; a cycles table has "
                        f"{', '.join(CYCLE_COLUMNS)}")
    for c in ("cycle", "delta_s"):
        if not pd.api.types.is_numeric_dtype(table[c]):
            raise DataError(f"{path}: column {c} must be numeric")
    return table


def reference_kind(run_dir: str | Path) -> str | None:
    """What delta_s is relative to: "first cycle" or "monotonic backbone" (None if unsaid)."""
    return (read_run(run_dir).get("reference", {}) or {}).get("kind")


# --- campaigns ---------------------------------------------------------------------------------

def _as_bool(value, where: str) -> bool:
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, float, np.integer, np.floating)) and not pd.isna(value) and value in (0, 1):
        return bool(value)
    text = str(value).strip().lower()
    if text in ("true", "1", "yes"):
        return True
    if text in ("false", "0", "no", "", "nan", "none", "<na>"):
        return False
    raise DataError(f"{where}: censored = {value!r}; allowed true or false")


def _normalise(table: pd.DataFrame, source: str) -> pd.DataFrame:
    """Types of a summary table: numbers as floats, censored as bool, N_U NaN when censored."""
    missing = [c for c in REQUIRED_COLUMNS if c not in table.columns]
    if missing == ["strain_amp_pct"] and "csr" in table.columns and \
            pd.to_numeric(table["csr"], errors="coerce").notna().all():  # stress-controlled runs: a CSR each
        missing = []
    if missing:
        raise DataError(f"{source}: missing column(s) {', '.join(missing)}; a summary table has "
                        f"{', '.join(SUMMARY_COLUMNS)}")
    t = table.copy()
    if "run_id" not in t.columns:
        t.insert(0, "run_id", [f"row{k + 1}" for k in range(len(t))])
    t["run_id"] = t["run_id"].astype(str)
    if "status" not in t.columns:
        t["status"] = "complete"
    t["status"] = t["status"].fillna("unknown").astype(str)
    for c in SUMMARY_COLUMNS:
        if c not in t.columns:
            t[c] = np.nan
    given = {c: t[c].notna() & (t[c].astype(str).str.strip() != "") for c in ("test", "control")}
    # a table of measurements, an older summary: triaxial; stress-controlled where a row has a CSR and no amplitude
    by_level = np.where(pd.to_numeric(t["csr"], errors="coerce").notna() &
                        pd.to_numeric(t["strain_amp_pct"], errors="coerce").isna(), "stress", "strain")
    t["test"] = t["test"].where(given["test"], "triaxial").astype(str)
    t["control"] = t["control"].where(given["control"], pd.Series(by_level, index=t.index)).astype(str)
    for c in ("p0_kPa", "strain_amp_pct", "e0", *_GRADING, "cycles_run", "max_cycles",
              "q_max_1_kPa", "wall_s", "N_U", "csr"):
        values = pd.to_numeric(t[c], errors="coerce")
        bad = values.isna() & t[c].notna() & (t[c].astype(str).str.strip() != "")
        if c == "N_U":
            bad &= t[c].astype(str).str.strip().str.lower() != "censored"
        if bad.any():
            k = int(np.nonzero(bad.to_numpy())[0][0])
            raise DataError(f"{source}: run {t['run_id'].iloc[k]}: {c} = {t[c].iloc[k]!r}; must be a number")
        t[c] = values.astype(float)
    t["censored"] = [_as_bool(v, f"{source}: run {rid}") for v, rid in zip(t["censored"], t["run_id"], strict=True)]
    done = t["status"] == "complete"
    t.loc[t["censored"], "N_U"] = np.nan
    lacking = done & ~t["censored"] & t["N_U"].isna()
    if lacking.any():
        rid = t.loc[lacking, "run_id"].iloc[0]
        raise DataError(f"{source}: run {rid}: N_U is empty but censored is false; give N_U (>= 1) or "
                        f"censored = true")
    bad_nu = done & (t["N_U"] < 1)
    if bad_nu.any():
        rid = t.loc[bad_nu, "run_id"].iloc[0]
        raise DataError(f"{source}: run {rid}: N_U must be >= 1")
    stress = t["control"] == "stress"
    for c, rows in (("p0_kPa", done), ("strain_amp_pct", done & ~stress), ("csr", done & stress)):
        bad = rows & ~(t[c] > 0)
        if bad.any():
            rid = t.loc[bad, "run_id"].iloc[0]
            raise DataError(f"{source}: run {rid}: {c} = {t.loc[bad, c].iloc[0]!r}; must be > 0")
    front = [c for c in SUMMARY_COLUMNS if c in t.columns]
    return t[front + [c for c in t.columns if c not in front]]


LOADINGS = ("strain", "stress", "any")


def decided(table: pd.DataFrame) -> pd.DataFrame:
    """The rows that say what kind of test a table holds: the complete runs where there are any (a run
    left unreadable, failed or pending may not know its test), else all."""
    done = table.loc[table["status"] == "complete"]
    return done if len(done) else table


def _refuse_other(table: pd.DataFrame, source, other, expected: str) -> pd.DataFrame:
    """``table``, or a DataError naming the first run of :func:`decided` rows where ``other(rows)`` holds."""
    rows = decided(table)
    bad = other(rows)
    if bad.any():
        r = rows.loc[bad].iloc[0]
        raise DataError(f"{source}: run {r['run_id']} is a {r['control']}-controlled {r['test']} test; {expected}")
    return table


def strain_controlled(table: pd.DataFrame, source) -> pd.DataFrame:
    """``table`` if every run in it is a strain-controlled triaxial test (what the eps–N_U analyses
    read), else a DataError naming the first that is not."""
    return _refuse_other(table, source, lambda r: (r["control"] != "strain") | (r["test"] != "triaxial"),
                         "N_U tables, theta and Woehler fits in eps read strain-controlled triaxial runs (a campaign "
                         "of CSR levels: liqdem regress fits its CSR-N law, liqdem compare it against CSR-N points)")


def stress_controlled(table: pd.DataFrame, source,
                      expected: str = "expected stress-controlled runs (cyclic.control = \"stress\", a campaign "
                                      "of csr levels)") -> pd.DataFrame:
    """``table`` if every run in it is stress-controlled (a CSR level, triaxial or simple shear), else a
    DataError naming the first that is not, ending with ``expected``."""
    return _refuse_other(table, source, lambda r: r["control"] != "stress", expected)


def load_campaign(path: str | Path, loading: str = "strain") -> pd.DataFrame:
    """The summary table of a campaign folder, a single cyclic run directory, or a summary CSV.

    A campaign folder: its ``summary.csv`` if present, else one :func:`summarize_run` row per
    ``runs/*/run.toml``. A column ``run_dir`` gives each run's directory (None when there is none,
    e.g. for a CSV of measurements); ``table.attrs["source"]`` the path read. ``loading``: "strain"
    (the default) refuses runs that are not strain-controlled triaxial tests
    (:func:`strain_controlled`), "stress" those that are not stress-controlled, "any" neither.
    """
    p = Path(path)
    if not p.exists():
        raise DataError(f"{p}: no such file or directory")
    if p.is_file():
        if p.suffix.lower() != ".csv":
            raise DataError(f"{p}: expected a campaign folder, a cyclic run directory or a summary CSV")
        table = _read_summary_csv(p)
        table["run_dir"] = None
    elif (p / "run.toml").exists():
        table = _normalise(pd.DataFrame([summarize_run(p)]), str(p / "run.toml"))
        table["run_dir"] = str(p)
    elif (p / "summary.csv").exists():
        table = _read_summary_csv(p / "summary.csv")
        table["run_dir"] = [str(p / "runs" / rid) if (p / "runs" / rid / "run.toml").exists() else None
                            for rid in table["run_id"]]
    else:
        runs = sorted((p / "runs").glob("*/run.toml")) if (p / "runs").is_dir() else []
        if not runs:
            raise DataError(f"{p}: not a cyclic run directory or campaign folder (no run.toml, summary.csv "
                            f"or runs/*/run.toml)")
        table = _normalise(pd.DataFrame([summarize_run(r.parent) for r in runs]), str(p / "runs"))
        table["run_dir"] = [str(r.parent) for r in runs]
    if table.empty:
        raise DataError(f"{p}: holds no runs")
    if loading not in LOADINGS:
        raise ValueError(f"loading {loading!r}: allowed {', '.join(LOADINGS)}")
    if loading == "strain":
        strain_controlled(table, p)
    elif loading == "stress":
        stress_controlled(table, p)
    table.attrs["source"] = str(p)
    return table


def _read_summary_csv(path: Path) -> pd.DataFrame:
    try:
        table = pd.read_csv(path, comment="#", dtype={"run_id": str})
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise DataError(f"{path}: not a readable CSV ({exc})") from None
    return _normalise(table, str(path))


def cycles_of(table: pd.DataFrame, run_id: str) -> pd.DataFrame | None:
    """The cycles table of one run of a :func:`load_campaign` table (None without a run directory)."""
    row = table.loc[table["run_id"] == run_id]
    if row.empty:
        raise KeyError(run_id)
    run_dir = row["run_dir"].iloc[0]
    if run_dir is None or not (Path(run_dir) / "cycles.csv").exists():
        return None
    return read_cycles(run_dir)


def complete(table: pd.DataFrame) -> pd.DataFrame:
    """The runs that finished (status complete)."""
    return table.loc[table["status"] == "complete"]


def conditions(table: pd.DataFrame) -> list[tuple[float, float]]:
    """The (p0_kPa, strain_amp_pct) conditions of the complete runs, sorted."""
    t = complete(table)
    return sorted({(float(p), float(e)) for p, e in zip(t["p0_kPa"], t["strain_amp_pct"], strict=True)})


# --- the paper's tables, shipped as package data -----------------------------------------------

def _package_csv(name: str) -> pd.DataFrame:
    with resources.as_file(resources.files("liqdem") / "data" / name) as path:
        return pd.read_csv(path, comment="#")


def paper_nu_statistics() -> pd.DataFrame:
    """Paper Tables 3–4: N_U mean and COV of the DEM Monte Carlo per condition, and the experiments'
    N_U (LEAP at 100 kPa, Vasko 2015 at 200 kPa)."""
    return _package_csv("paper_nu_statistics.csv")


def paper_theta_statistics() -> pd.DataFrame:
    """Paper Tables 5–6: mean and COV of theta per condition."""
    return _package_csv("paper_theta_statistics.csv")


def paper_regression(corrected: bool = True) -> pd.DataFrame:
    """Paper Table 7 (ln N_U = a ln eps + b CC + c D80 + d); ``corrected``: the 200 kPa
    three-variable c as -29.24 (printed +29.24, a lost minus sign: with +29.24 the model predicts
    ln N_U about 16 higher than the others at the mean grading)."""
    t = _package_csv("paper_regression.csv")
    if corrected:
        sel = (t["model"] == "eps-cc-d80") & (t["p0_kPa"] == 200)
        t.loc[sel, "c"] = -t.loc[sel, "c"].abs()
    return t
