"""Measurement files made by the DEM (``liqdem synth --level dem``): the model with hidden effects
run at a plan of tests (:func:`liqdem.calibration.plan.synthetic_plan`), written as laboratory
files would be, with the truth beside them.
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pandas as pd

from .evaluator import Evaluator
from .plan import apply


def synthesize(ev: Evaluator, values: dict, out: str | Path, noise: float = 0.0, noise_seed: int = 0) -> list[Path]:
    """Measurement files made by the DEM at ``values`` for the evaluator's plan, one test per specimen
    (seeds ``seed`` .. ``seed + specimens - 1``; with several, the test ids end in ``-s<seed>``):
    ``cyclic.csv`` (every cyclic test's time series, one block per test_id) and ``monotonic.csv``,
    with the nominal ``p0_kPa``; ``truth.toml`` records the configuration that made them.

    ``noise``: each test's q is multiplied by exp(z), z ~ N(0, noise) drawn per test from
    ``noise_seed`` (the scatter of strength and stiffness between specimens; ratios such as the
    loop asymmetry and the cycle of liquefaction are kept)."""
    import tomli_w

    from ..store import plain, write_atomic, write_csv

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
    write_atomic(out / "truth.toml", tomli_w.dumps(plain(truth)).encode())
    return written
