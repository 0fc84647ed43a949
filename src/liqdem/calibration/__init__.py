"""The grain-scale model against measurements: DEM runs at the measured tests, the calibration of
contact parameters (``liqdem calibrate``) and the DEM-level comparison and diagnosis.

- :mod:`~liqdem.calibration.plan`: the knobs (:func:`knob`, :func:`apply`), the settings of the DEM
  tests (:class:`Settings`), the DEM test standing for each measured one (:func:`plan_of`) and the
  measured observables (:func:`measured_observables`, :data:`SIGMA`);
- :mod:`~liqdem.calibration.evaluator`: :class:`Evaluator`, the model run at the plan's tests by
  real DEM runs on an executor, each a run directory named by a hash of its configuration and read
  back when it was run before;
- :mod:`~liqdem.calibration.fit`: residuals and criteria (:func:`residuals`, :func:`criteria`,
  :func:`ensemble_sigma`, :func:`noise_floor`) and the calibration's least-squares steps
  (:func:`paper_steps`, :func:`calibrate`);
- :mod:`~liqdem.calibration.diagnose`: which DEM-level effect the model lacks (:func:`diagnose_dem`);
- :mod:`~liqdem.calibration.synthesize`: measurement files made by the DEM (:func:`synthesize`).

Each module imports only those above it in this list; this package re-exports their public names.
"""

from __future__ import annotations

from .diagnose import DemDiagnosis, candidates_of, diagnose_dem, is_physical
from .evaluator import EVAL_COLUMNS, Evaluator, short_hash
from .fit import (
    SIGMA_FLOOR,
    Calibration,
    Step,
    calibrate,
    combine_covariances,
    criteria,
    ensemble_sigma,
    noise_floor,
    paper_steps,
    prediction_intervals,
    residuals,
    specimen_covariance,
    summary_by_observable,
)
from .plan import (
    BACKBONE_FRACTIONS,
    BASE_KNOBS,
    FIRST_CYCLE,
    SIGMA,
    CalibrationError,
    Knob,
    PlanTest,
    RunFailed,
    Settings,
    apply,
    knob,
    measured_observables,
    n_criterion_continuous,
    n_u_continuous,
    plan_of,
    synthetic_plan,
    transform,
    values_of,
)
from .synthesize import synthesize

__all__ = [
    "BACKBONE_FRACTIONS", "BASE_KNOBS", "EVAL_COLUMNS", "FIRST_CYCLE", "SIGMA", "SIGMA_FLOOR", "Calibration",
    "CalibrationError", "DemDiagnosis", "Evaluator", "Knob", "PlanTest", "RunFailed", "Settings", "Step",
    "apply", "calibrate", "candidates_of", "combine_covariances", "criteria", "diagnose_dem", "ensemble_sigma",
    "is_physical", "knob", "measured_observables", "n_criterion_continuous", "n_u_continuous", "noise_floor",
    "paper_steps", "plan_of", "prediction_intervals", "residuals", "short_hash", "specimen_covariance",
    "summary_by_observable", "synthesize", "synthetic_plan", "transform", "values_of",
]
