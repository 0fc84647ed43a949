"""The Numba DEM core: spheres in a deforming periodic cell.

No file I/O, configuration parsing or printing happens here; the protocols drive it.
"""

from .contact import material_vector
from .engine import (
    SAMPLE_FIELDS,
    SimulationDiverged,
    System,
    inertial_number,
    pwave_time_step,
    strain_control,
    stress_control,
    void_ratio,
)

__all__ = [
    "SAMPLE_FIELDS",
    "SimulationDiverged",
    "System",
    "inertial_number",
    "material_vector",
    "pwave_time_step",
    "stress_control",
    "strain_control",
    "void_ratio",
]
