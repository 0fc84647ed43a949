"""Triaxial protocols: constant volume, reversibility, liquefaction, the N_U criterion, resume."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest

from liqdem import api
from liqdem.config import load
from liqdem.protocols.triaxial import CyclicTest, liquefaction_cycle

FAST = 0.083  # Hz: ten times the paper's rate, still quasi-static (inertial number < 1e-3)


@pytest.fixture(scope="module")
def specimen(tmp_path_factory):
    """A 200-particle specimen of the paper's sand at 100 kPa, e = 0.608; the checks below hold for
    any seed (measured over seeds 1-6), not only this one."""
    out = tmp_path_factory.mktemp("spec") / "s200"
    cfg = load(None, {"sample.particles": 200, "sample.seed": 4})
    api.sample(cfg, out)
    return out


def _system(specimen):
    system, _ = api.load_specimen(specimen)
    return system


def test_specimen_meets_targets(specimen):
    s = api.RunDir(specimen).read()["summary"]
    assert abs(s["p_kPa"] - 100.0) < 1.0
    assert all(abs(x - 100.0) < 2.0 for x in s["sigma_kPa"])
    assert abs(s["void_ratio"] - 0.608) <= 0.003
    assert s["unbalanced"] < 0.01


def test_volume_constant_during_cyclic_loading(specimen):
    system = _system(specimen)
    v0 = system.volume
    test = CyclicTest(system, 0.2, FAST, max_cycles=1, samples_per_cycle=50)
    test.run_cycle()
    hs = test.samples[:, 1:4]
    vol = np.prod(hs, axis=1)
    assert np.max(np.abs(vol / v0 - 1.0)) < 1e-9
    assert abs(system.volume / v0 - 1.0) < 1e-9
    # the axial strain really cycled: amplitude 0.2 % reached within sampling
    eps = test.observe()["eps_zz_pct"]
    assert eps.max() == pytest.approx(0.2, rel=0.01)
    assert eps.min() == pytest.approx(-0.2, rel=0.01)


def test_small_strain_loop_nearly_reversible(specimen):
    """At 0.005 % the loop is nearly elastic. Measured over seeds 1-6 of 200 particles: loop area
    0.008-0.081 of the loop's elastic energy, the return to the starting q within 0.022 q_amp, p'
    within 0.2 %, asymmetry 0.95-1.07. (At 0.0005 % q_amp is about 0.7 kPa, of the order of the
    deviator a specimen starts with inside the stress tolerance, and the checks measured that.)"""
    system = _system(specimen)
    amp = 0.005
    test = CyclicTest(system, amp, FAST, max_cycles=1, samples_per_cycle=200)
    row = test.run_cycle()
    obs = test.observe()
    q_amp = 0.5 * (row["q_max_kPa"] - row["q_min_kPa"])
    # dissipated energy small against the elastic energy of the loop: q_amp * eps_amp / 2
    elastic = 0.5 * q_amp * amp / 100.0
    assert row["loop_area_kJ_m3"] < 0.15 * elastic
    assert abs(obs["q_kPa"].iloc[-1] - obs["q_kPa"].iloc[0]) < 0.05 * q_amp
    assert abs(row["p_end_kPa"] / (test.p0 / 1e3) - 1.0) < 0.01
    assert row["asymmetry"] == pytest.approx(1.0, abs=0.15)


def test_liquefies_and_reports(specimen, tmp_path):
    cfg = load(None, {"cyclic.strain_pct": 0.22, "cyclic.frequency_Hz": FAST,
                      "cyclic.max_cycles": 30})
    run = api.cyclic(cfg, specimen, tmp_path / "c")
    doc = run.read()
    assert doc["status"] == "complete"
    s = doc["summary"]
    cycles = pd.read_csv(run.path / "cycles.csv")
    assert isinstance(s["N_U"], int) and 1 < s["N_U"] <= 30
    assert len(cycles) == s["N_U"]
    ratio = cycles["q_max_kPa"] / cycles["q_max_kPa"].iloc[0]
    assert ratio.iloc[-1] <= 0.1 and (ratio.iloc[:-1] > 0.1).all()
    assert (cycles["r_u"].iloc[-1] > 0.8)  # effective stress nearly gone at liquefaction
    assert s["inertial_number"] < 1e-3
    ts = pd.read_csv(run.path / "timeseries.csv")
    assert {"t_s", "eps_zz_pct", "q_kPa", "p_kPa", "void_ratio", "coordination"} <= set(ts)
    assert doc["reference"]["kind"] == "first cycle"


def test_liquefaction_criterion_on_synthetic_series():
    assert liquefaction_cycle([100, 60, 30, 10.5, 9.9, 5]) == 5
    assert liquefaction_cycle([100, 60, 10.0]) == 3  # "reduced to 10 %": <= counts
    assert liquefaction_cycle([100, 90, 80]) is None  # censored
    assert liquefaction_cycle([]) is None
    assert liquefaction_cycle([50, 4], delta_f=0.1) == 2


def test_censored_at_cycle_cap(specimen, tmp_path):
    cfg = load(None, {"cyclic.strain_pct": 0.02, "cyclic.frequency_Hz": FAST,
                      "cyclic.max_cycles": 2, "cyclic.samples_per_cycle": 40})
    run = api.cyclic(cfg, specimen, tmp_path / "c")
    s = run.read()["summary"]
    assert s["N_U"] == "censored" and s["censored"] is True and s["cycles_run"] == 2


def test_monotonic_undrained_and_drained(specimen, tmp_path):
    cfg = load(None, {"monotonic.strain_pct": 0.3, "monotonic.rate_pct_s": 0.05,
                      "monotonic.samples": 200})
    und = api.monotonic(cfg, specimen, tmp_path / "m").read()["summary"]
    cfg_d = cfg.replace("monotonic", drained=True)
    run_d = api.monotonic(cfg_d, specimen, tmp_path / "d")
    dr = run_d.read()["summary"]
    ts = pd.read_csv(run_d.path / "timeseries.csv")
    assert und["q_peak_kPa"] > 0 and dr["q_peak_kPa"] > 0
    assert und["initial_stiffness_MPa"] > 0
    assert "q_at_0.2pct_kPa" in und and "q_at_0.4pct_kPa" not in und
    # drained: lateral stresses held at p0 by the servo
    late = ts.iloc[len(ts) // 2:]
    assert np.allclose(late["sxx_kPa"], 100.0, rtol=0.03)
    assert np.allclose(late["syy_kPa"], 100.0, rtol=0.03)


def test_reference_backbone_gives_delta_s(specimen, tmp_path):
    cfg = load(None, {"monotonic.strain_pct": 0.25, "monotonic.rate_pct_s": 0.05,
                      "monotonic.samples": 200})
    ref = api.monotonic(cfg, specimen, tmp_path / "m")
    q_ref = np.interp(0.22, *pd.read_csv(ref.path / "timeseries.csv")[["eps_zz_pct", "q_kPa"]]
                      .to_numpy().T)
    cfg_c = load(None, {"cyclic.strain_pct": 0.22, "cyclic.frequency_Hz": FAST,
                        "cyclic.max_cycles": 2, "cyclic.samples_per_cycle": 40})
    run = api.cyclic(cfg_c, specimen, tmp_path / "c", reference=ref.path)
    cycles = pd.read_csv(run.path / "cycles.csv")
    assert run.read()["reference"]["kind"] == "monotonic backbone"
    assert np.allclose(cycles["delta_s"], cycles["q_max_kPa"] / q_ref)


def test_resume_after_kill_gives_the_same_result(specimen, tmp_path):
    args = ["--strain", "0.22", "--frequency", str(FAST), "--max-cycles", "30", "-q",
            "--format", "json"]
    full = tmp_path / "full"
    subprocess.run([sys.executable, "-m", "liqdem.cli", "cyclic", str(specimen), *args,
                    "-o", str(full)], check=True, capture_output=True)
    cut = tmp_path / "cut"
    proc = subprocess.Popen([sys.executable, "-m", "liqdem.cli", "cyclic", str(specimen), *args,
                             "-o", str(cut)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 300
    while time.time() < deadline:  # kill it once two cycles are checkpointed
        if (cut / "cycles.csv").exists() and len(pd.read_csv(cut / "cycles.csv")) >= 2:
            break
        if proc.poll() is not None:
            break
        time.sleep(0.05)
    killed = proc.poll() is None
    if killed:
        os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    if not killed:
        pytest.skip("the run finished before it could be killed")
    assert api.RunDir(cut).read()["status"] == "running"
    res = subprocess.run([sys.executable, "-m", "liqdem.cli", "cyclic", "--resume", str(cut),
                          "-q", "--format", "json"], check=True, capture_output=True, text=True)
    a = pd.read_csv(full / "cycles.csv")
    b = pd.read_csv(cut / "cycles.csv")
    assert api.RunDir(cut).read()["summary"]["N_U"] == api.RunDir(full).read()["summary"]["N_U"]
    pd.testing.assert_frame_equal(a, b)
    assert '"N_U"' in res.stdout
