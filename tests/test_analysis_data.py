"""Reading runs and campaigns: summarize_run is the one definition of a summary.csv row."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import tomli_w

from liqdem.analysis.data import (
    SUMMARY_COLUMNS,
    DataError,
    cycles_of,
    load_campaign,
    summarize_run,
    write_summary,
)
from liqdem.analysis.synthetic import make_campaign
from liqdem.config import Config


def cyclic_run(path, n_u=None, cycles=5, strain=0.1, p0=100.0, status="complete"):
    """A run directory as liqdem.api._run_cyclic writes it (first-cycle reference)."""
    path.mkdir(parents=True)
    cfg = Config().to_dict()
    cfg["cyclic"]["strain_pct"] = strain
    cfg["sample"]["pressure_kPa"] = p0
    censored = n_u is None
    summary = {
        "strain_pct": strain, "frequency_Hz": 0.0083, "p0_kPa": p0 * 0.998, "e0": 0.6081,
        "N_U": "censored" if censored else n_u, "censored": censored, "cycles_run": cycles, "max_cycles": cycles
        if censored else 200, "q_max_1_kPa": 41.5, "inertial_number": 2e-5, "dt_s": 1e-3, "steps": 1000,
        "steps_per_cycle": 200, "wall_s": 12.5, "particles": 3000, "D10_mm": 0.138, "D50_mm": 0.213,
        "D60_mm": 0.23, "D80_mm": 0.277, "Cu": 1.67, "CC_pct": 57.7,
    }
    doc = {"kind": "cyclic", "status": status, "created": "2026-01-01T00:00:00+00:00",
           "versions": {"liqdem": "0.1.0"}, "config": cfg, "specimen": "x", "reference": {"kind": "first cycle"},
           "warnings": []}
    if status == "complete":
        doc["summary"] = summary
    (path / "run.toml").write_text(tomli_w.dumps(doc))
    q = 41.5 * np.linspace(1.0, 0.08, cycles)
    pd.DataFrame({"cycle": np.arange(1, cycles + 1), "q_max_kPa": q, "q_max_ratio": q / q[0],
                  "delta_s": q / q[0]}).to_csv(path / "cycles.csv", index=False)
    return path


def test_summarize_a_run_as_the_api_writes_it(tmp_path):
    row = summarize_run(cyclic_run(tmp_path / "r1", n_u=5))
    assert list(row) == SUMMARY_COLUMNS
    assert row["run_id"] == "r1" and row["status"] == "complete" and row["seed"] == 1
    assert row["p0_kPa"] == 100.0  # the condition (the specimen's pressure), not the measured 99.8
    assert row["strain_amp_pct"] == 0.1 and row["N_U"] == 5 and row["censored"] is False
    assert row["D80_mm"] == 0.277 and row["CC_pct"] == 57.7 and row["wall_s"] == 12.5
    cens = summarize_run(cyclic_run(tmp_path / "r2", n_u=None, cycles=7))
    assert cens["N_U"] is None and cens["censored"] is True and cens["cycles_run"] == 7
    running = summarize_run(cyclic_run(tmp_path / "r3", status="running"))
    assert running["status"] == "running" and running["N_U"] is None and running["strain_amp_pct"] == 0.1


def test_load_a_single_run_and_a_scanned_folder(tmp_path):
    cyclic_run(tmp_path / "camp" / "runs" / "a", n_u=5)
    cyclic_run(tmp_path / "camp" / "runs" / "b", n_u=None, cycles=9)
    one = load_campaign(tmp_path / "camp" / "runs" / "a")
    assert len(one) == 1 and one["N_U"].iloc[0] == 5
    both = load_campaign(tmp_path / "camp")  # no summary.csv: scans runs/*/run.toml
    assert list(both["run_id"]) == ["a", "b"]
    assert both["censored"].tolist() == [False, True] and np.isnan(both["N_U"].iloc[1])
    assert len(cycles_of(both, "a")) == 5


def test_summary_csv_round_trip(tmp_path):
    path = make_campaign(tmp_path / "c", wohler={"a": -1.95, "d": -1.57}, p0_kPa=(100.0,), strain_pct=(0.05, 0.2),
                         runs_per_condition=4, seed=1, max_cycles=40)
    text = (path / "summary.csv").read_text().splitlines()
    assert text[0].split(",") == SUMMARY_COLUMNS
    from_csv = load_campaign(path)
    assert from_csv["censored"].any()
    # a censored run has an empty N_U cell, a liquefied one an integer
    cells = [line.split(",")[SUMMARY_COLUMNS.index("N_U")] for line in text[1:]]
    assert all(c == "" or c.isdigit() for c in cells) and "" in cells
    (path / "summary.csv").unlink()
    scanned = load_campaign(path)
    cols = [c for c in SUMMARY_COLUMNS if c not in ("run_id", "status")]
    pd.testing.assert_frame_equal(from_csv[cols].reset_index(drop=True), scanned[cols].reset_index(drop=True),
                                  check_dtype=False)
    write_summary(path / "summary.csv", [summarize_run(d) for d in scanned["run_dir"]])
    assert (path / "summary.csv").read_text().splitlines() == text


def test_same_seed_same_campaign(tmp_path):
    kw = dict(wohler={"a": -1.95, "d": -1.57}, p0_kPa=(100.0,), strain_pct=(0.1,), runs_per_condition=3, seed=9)
    a = load_campaign(make_campaign(tmp_path / "a", **kw))
    b = load_campaign(make_campaign(tmp_path / "b", **kw))
    cols = ["seed", "N_U", "D80_mm", "CC_pct", "q_max_1_kPa"]
    pd.testing.assert_frame_equal(a[cols], b[cols])
    pd.testing.assert_frame_equal(cycles_of(a, a["run_id"][0]), cycles_of(b, b["run_id"][0]))


def test_synthetic_runs_follow_the_liquefaction_criterion(tmp_path):
    path = make_campaign(tmp_path / "c", theta=1.5, wohler={"a": -1.95, "d": -1.57}, p0_kPa=(100.0,),
                         strain_pct=(0.07, 0.3), runs_per_condition=5, seed=4, delta_s_noise=0.03)
    t = load_campaign(path)
    for rid, n_u in zip(t["run_id"], t["N_U"], strict=True):
        c = cycles_of(t, rid)
        q = c["q_max_kPa"].to_numpy()
        assert len(c) == n_u and c["cycle"].iloc[-1] == n_u
        hit = np.nonzero(q <= 0.1 * q[0])[0]
        assert hit[0] + 1 == n_u  # the first cycle with q_max <= 0.1 q_max(1) is the last row


@pytest.mark.parametrize("case", ["missing", "not a run", "monotonic", "bad N_U", "N_U and not censored",
                                  "missing column", "bad censored"])
def test_bad_data_named(tmp_path, case):
    path = make_campaign(tmp_path / "c", wohler={"a": -1.95, "d": -1.57}, p0_kPa=(100.0,), strain_pct=(0.1,),
                         runs_per_condition=2, seed=1)
    summary = path / "summary.csv"
    table = pd.read_csv(summary, dtype=str, keep_default_na=False)
    needles = []
    if case == "missing":
        target, needles = tmp_path / "nope", ["nope", "no such file"]
    elif case == "not a run":
        (tmp_path / "empty").mkdir()
        target, needles = tmp_path / "empty", ["not a cyclic run directory or campaign folder"]
    elif case == "monotonic":
        run = path / "runs" / table["run_id"][0]
        (run / "run.toml").write_text((run / "run.toml").read_text().replace('kind = "cyclic"', 'kind = "monotonic"'))
        target, needles = run, ["run.toml", "monotonic", "cyclic"]
    else:
        if case == "bad N_U":
            table.loc[0, "N_U"] = "many"
            needles = ["summary.csv", table["run_id"][0], "N_U", "'many'", "number"]
        elif case == "N_U and not censored":
            table.loc[0, "N_U"] = ""
            needles = ["N_U is empty", "censored"]
        elif case == "missing column":
            table = table.drop(columns=["strain_amp_pct"])
            needles = ["missing column", "strain_amp_pct"]
        elif case == "bad censored":
            table.loc[0, "censored"] = "maybe"
            needles = ["censored", "'maybe'", "true or false"]
        table.to_csv(summary, index=False)
        target = path
    with pytest.raises(DataError) as err:
        load_campaign(target)
    for n in needles:
        assert n in str(err.value), (n, str(err.value))
