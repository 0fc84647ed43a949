"""The campaign folder: its ``campaign.toml``, its lock and its ``summary.csv``.

On disk::

    DIR/campaign.toml              the resolved campaign (rerunning compares against it)
    DIR/summary.csv                one row per run (:func:`liqdem.analysis.data.summarize_run`) + reason
    DIR/.lock                      held (flock, :func:`liqdem.store.lock`) while a campaign runs in the folder
    DIR/runs/<run_id>/             the cyclic run directory (run.toml, cycles.csv, ...) with
    DIR/runs/<run_id>/grading.csv  its random grading curve and
    DIR/runs/<run_id>/specimen/    its specimen (a ``liqdem sample`` run directory)

A run is done when its ``run.toml`` says complete (or failed). The summary is rebuilt from the run
directories, never the other way round.
"""

from __future__ import annotations

import math
from pathlib import Path

import pandas as pd

from ..store import LOCK_FILE, differences, flat, lock, plain
from .file import CAMPAIGN_FILE, RUNS_DIR, Campaign, CampaignError, campaign_from_dict, load_campaign_file, read_toml

SUMMARY_FILE = "summary.csv"
DONE = ("complete", "failed")


def check_folder(camp: Campaign, out: str | Path) -> bool:
    """Refuse a folder that is not this campaign's (nothing written); True if it holds it already.

    Rerunning with another ``specimens`` count is allowed (the seeds of the other runs do not
    change); any other difference is refused.
    """
    from ..config import ConfigError
    from ..store import check_writable

    out = Path(out)
    try:
        check_writable(out, what="a folder for the campaign")
    except ConfigError as exc:
        raise CampaignError(str(exc)) from None
    file = out / CAMPAIGN_FILE
    if file.exists():
        new = plain(camp.to_dict())
        old = plain(campaign_from_dict(read_toml(file), name=camp.name, root=out, check=False).to_dict())
        diff = [k for k in differences(old, new) if k not in ("campaign.specimens", "campaign.name")]
        if diff:
            k = diff[0]
            raise CampaignError(f"-o {out}: holds another campaign ({k} = {flat(old).get(k)!r} there, "
                                f"{flat(new).get(k)!r} here); choose another folder")
        return old == new
    if out.exists() and any(p for p in out.iterdir() if p.name != LOCK_FILE):
        raise CampaignError(f"-o {out}: folder is not empty and holds no {CAMPAIGN_FILE}; choose another folder")
    return False


def open_folder(camp: Campaign, out: str | Path) -> Path:
    """Create the campaign folder (or check that it holds this campaign) and write ``campaign.toml``."""
    import tomli_w

    from ..store import write_atomic

    out = Path(out)
    if check_folder(camp, out):
        return out
    new = plain(camp.to_dict())
    out.mkdir(parents=True, exist_ok=True)
    header = (f"# liqdem campaign {camp.name}: the resolved campaign ({camp.total} runs); rerun it with\n"
              f"#   liqdem montecarlo {out}\n")
    write_atomic(out / CAMPAIGN_FILE, (header + tomli_w.dumps(new)).encode())
    return out


def campaign_row(path: Path) -> dict:
    """The summary row of one run directory (``summarize_run``) with the failure reason."""
    from ..analysis.data import DataError, summarize_run
    from ..config import ConfigError
    from ..store import RunDir

    try:
        row = summarize_run(path)
        doc = RunDir(path).read()
    except (DataError, ConfigError) as exc:
        return {"run_id": path.name, "status": "unreadable", "reason": str(exc)}
    row["reason"] = doc.get("reason", "") if row["status"] != "complete" else ""
    return row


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
                   "strain_amp_pct": spec.strain_pct, "csr": spec.csr, "max_cycles": camp.max_cycles,
                   "test": camp.base["cyclic"]["test"], "control": camp.control}
        rows[spec.run_id] = row
    return rows


def write_summary(out: Path, rows: list[dict]) -> Path:
    """``summary.csv``: the columns of :data:`liqdem.analysis.data.SUMMARY_COLUMNS`, then ``reason``."""
    from ..analysis.data import SUMMARY_COLUMNS
    from ..store import write_csv

    table = pd.DataFrame(rows, columns=[*SUMMARY_COLUMNS, "reason"])
    table["N_U"] = pd.array([None if v is None or (isinstance(v, float) and math.isnan(v)) else int(v)
                             for v in table["N_U"]], dtype="Int64")
    path = Path(out) / SUMMARY_FILE
    write_csv(path, table)
    return path


def rebuild_summary(out: str | Path) -> pd.DataFrame:
    """Rebuild ``summary.csv`` of a campaign folder from its run directories."""
    out = Path(out)
    camp = load_campaign_file(out / CAMPAIGN_FILE, check=False)  # its specimens were checked when it ran
    with lock(out / LOCK_FILE, blocking=False) as free:
        rows = summary_rows(camp, out, live=not free)  # locked: a campaign is running here
        write_summary(out, list(rows.values()))
    return pd.read_csv(out / SUMMARY_FILE, dtype={"run_id": str})
