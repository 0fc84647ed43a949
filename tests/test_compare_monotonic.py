"""``liqdem compare`` with a folder of monotonic runs as MODEL: each measured curve against the run
nearest its pressure and void ratio, and curves without such a run reported, not compared."""

from __future__ import annotations

import math

import pandas as pd
import pytest
from click.testing import CliRunner

from liqdem.cli import main


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Drained compressions to 1.5 % of 150-particle specimens at 100 and 200 kPa."""
    root = tmp_path_factory.mktemp("monotonic")
    for p in (100, 200):
        spec = root / f"s{p}"
        res = CliRunner().invoke(main, ["sample", "--particles", "150", "--pressure", str(p), "-o", str(spec), "-q",
                                        "--no-figures"])
        assert res.exit_code == 0, res.output
        res = CliRunner().invoke(main, ["monotonic", str(spec), "--drained", "--strain", "1.5", "--rate", "0.05",
                                        "-o", str(root / "model" / f"d{p}"), "-q", "--no-figures"])
        assert res.exit_code == 0, res.output
    return root


def _measured_from(runs, tmp_path, shift=None):
    """The runs' own curves as measurements (the 200 kPa one scaled by ``shift``), and one at 700 kPa."""
    blocks = []
    for p in (100, 200):
        ts = pd.read_csv(runs / "model" / f"d{p}" / "timeseries.csv")
        q = ts["q_kPa"] * (shift if (shift and p == 200) else 1.0)
        blocks.append(pd.DataFrame({"test_id": f"T{p}", "p0_kPa": float(p), "eps_zz_pct": ts["eps_zz_pct"],
                                    "q_kPa": q}))
    far = blocks[0].copy()
    far["test_id"], far["p0_kPa"] = "T700", 700.0
    path = tmp_path / "curves.csv"
    pd.concat([*blocks, far]).to_csv(path, index=False)
    return path


def test_each_curve_is_compared_with_the_run_at_its_pressure(runs, tmp_path):
    data = _measured_from(runs, tmp_path, shift=1.5)
    res = CliRunner().invoke(main, ["compare", str(runs / "model"), str(data), "--per-test", "--format", "csv",
                                    "--no-figures"])
    assert res.exit_code == 0, res.output
    table = pd.read_csv(pd.io.common.StringIO(res.stdout))
    peaks = table.loc[table["observable"] == "q_peak_kPa"].set_index("test_id")
    # the 100 kPa curve is the 100 kPa run's own: no error; the 200 kPa one is 1.5 times its run's
    assert peaks.loc["T100", "error"] == pytest.approx(0.0, abs=1e-12)
    assert peaks.loc["T200", "error"] == pytest.approx(math.log(1.5), rel=1e-9)
    assert "T700" not in set(table["test_id"])
    assert "monotonic curve T700: no compression run within 10 % of its p0 = 700 kPa" in res.stderr


def test_a_folder_without_monotonic_runs_is_refused(tmp_path):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "run.toml").write_text('kind = "cyclic"\nstatus = "complete"\n')
    res = CliRunner().invoke(main, ["compare", str(tmp_path), "builtin:leap2015", "--no-figures"])
    assert res.exit_code == 2
    assert "without a complete monotonic run" in res.stderr and len(res.stderr.strip().splitlines()) == 1


def test_a_curve_without_pressure_is_not_matched_to_runs_at_several(runs, tmp_path):
    ts = pd.read_csv(runs / "model" / "d100" / "timeseries.csv")
    path = tmp_path / "bare.csv"
    pd.DataFrame({"eps_zz_pct": ts["eps_zz_pct"], "q_kPa": ts["q_kPa"]}).to_csv(path, index=False)
    res = CliRunner().invoke(main, ["compare", str(runs / "model"), str(path), "--no-figures"])
    assert res.exit_code == 2, res.output
    assert "its p0 is unknown" in res.stderr


def test_a_folder_mixing_drained_and_undrained_runs_is_refused(runs, tmp_path):
    import shutil

    mixed = tmp_path / "mixed"
    shutil.copytree(runs / "model", mixed)
    doc = (mixed / "d200" / "run.toml").read_text()
    (mixed / "d200" / "run.toml").write_text(doc.replace("drained = true", "drained = false", 1))
    res = CliRunner().invoke(main, ["compare", str(mixed), "builtin:leap2015", "--no-figures"])
    assert res.exit_code == 2 and "mixes drained and undrained" in res.stderr, res.stderr


def test_curves_are_compared_with_runs_of_their_direction(runs, tmp_path):
    """An extension curve (its strain falling) is compared with extension runs, in magnitude: a run's
    own curve has no error; against compression runs it is not compared, and the reason is said; a
    folder of runs of both directions meets each curve with the runs of its own."""
    res = CliRunner().invoke(main, ["monotonic", str(runs / "s100"), "--drained", "--extension", "--strain", "1.0",
                                    "--rate", "0.05", "-o", str(tmp_path / "ext" / "e100"), "-q", "--no-figures"])
    assert res.exit_code == 0, res.output
    ts = pd.read_csv(tmp_path / "ext" / "e100" / "timeseries.csv")
    own = tmp_path / "own.csv"
    pd.DataFrame({"test_id": "E100", "p0_kPa": 100.0, "eps_zz_pct": ts["eps_zz_pct"], "q_kPa": ts["q_kPa"]}).to_csv(
        own, index=False)
    tc = "builtin:leap2015:test_id=TC-e0.604-100"
    res = CliRunner().invoke(main, ["compare", str(tmp_path / "ext"), str(own), tc, "--per-test", "--format", "csv",
                                    "--no-figures"])
    assert res.exit_code == 0, res.output
    table = pd.read_csv(pd.io.common.StringIO(res.stdout))
    assert set(table["test_id"]) == {"E100"} and set(table["observable"]) == {"q_peak_kPa", "E_ini_MPa"}
    assert (table["measured"] > 0).all() and table["error"].abs().max() == pytest.approx(0.0, abs=1e-12)
    assert "monotonic curve TC-e0.604-100: no compression run among the model's" in res.stderr
    res = CliRunner().invoke(main, ["compare", str(runs / "model"), "builtin:leap2015:e0=0.604,p0_kPa=100",
                                    "--per-test", "--format", "csv", "--no-figures"])
    assert res.exit_code == 0, res.output
    assert set(pd.read_csv(pd.io.common.StringIO(res.stdout))["test_id"]) == {"TC-e0.604-100"}
    assert "monotonic curve TE-e0.604-100: no extension run among the model's" in res.stderr
    # a single run as the model: a curve of the other direction is not compared, and the reason is said
    res = CliRunner().invoke(main, ["compare", str(tmp_path / "ext" / "e100"), tc, "--no-figures"])
    assert "monotonic curve TC-e0.604-100: a compression, the model's backbone is an extension" in res.stderr
    # one folder of both directions: each curve meets the run of its own direction
    import shutil

    both = tmp_path / "both"
    shutil.copytree(runs / "model", both)
    shutil.copytree(tmp_path / "ext" / "e100", both / "e100")
    res = CliRunner().invoke(main, ["compare", str(both), str(own), str(_measured_from(runs, tmp_path)), "--per-test",
                                    "--format", "csv", "--no-figures"])
    assert res.exit_code == 0, res.output
    peaks = pd.read_csv(pd.io.common.StringIO(res.stdout)).query("observable == 'q_peak_kPa'").set_index("test_id")
    assert set(peaks.index) == {"E100", "T100", "T200"}
    assert peaks["error"].abs().max() == pytest.approx(0.0, abs=1e-12)  # each the run's own curve
