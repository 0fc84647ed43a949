"""The Python API: the functions the command line calls, usable from notebooks.

Each function validates its input, creates a run directory, runs a protocol and records the
result; progress goes to an optional callback ``progress(stage, info)``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from .config import Config
from .store import STATE_FILE, RunDir, save_state, write_csv


def particles_table(system, diameters_mm=None) -> pd.DataFrame:
    x = system.positions
    return pd.DataFrame({
        "id": np.arange(system.n),
        "x_m": x[:, 0], "y_m": x[:, 1], "z_m": x[:, 2],
        "radius_m": system.r,
    })


def sample(cfg: Config, out: str | Path, force: bool = False, progress=None) -> RunDir:
    """Prepare a specimen (``liqdem sample``) into the run directory ``out``."""
    from .protocols.prepare import PreparationError, grading_from_config, prepare

    grading_from_config(cfg.sample.grading)  # bad grading: fail before anything is written
    run = RunDir.create(out, "sample", cfg, force=force)
    try:
        spec = prepare(cfg, progress)
    except PreparationError as exc:
        run.fail(str(exc))
        raise
    except BaseException as exc:  # interrupted or crashed: never left marked running as done
        run.fail(f"interrupted: {type(exc).__name__}: {exc}")
        raise
    write_csv(run.path / "particles.csv", particles_table(spec.system))
    save_state(run.path / STATE_FILE, spec.system)
    info = dict(spec.info)
    stages = info.pop("stages")
    grading = info.pop("grading")
    curve = info.pop("grading_curve")
    run.finish(info, stages=stages, grading={"specimen": grading, "curve": curve})
    return run
