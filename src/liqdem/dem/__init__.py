"""The Numba DEM core: spheres in a deforming periodic cell.

No file I/O, configuration parsing or printing happens here; the protocols drive it.
"""

from .contact import material_vector
from .engine import (
    SAMPLE_FIELDS,
    SimulationDiverged,
    System,
    fluid_control,
    inertial_number,
    pwave_time_step,
    strain_control,
    stress_control,
    void_ratio,
)
from .fabric import contact_fabric, fabric_record

__all__ = [
    "SAMPLE_FIELDS",
    "SimulationDiverged",
    "System",
    "contact_fabric",
    "fabric_record",
    "fluid_control",
    "inertial_number",
    "material_vector",
    "pwave_time_step",
    "stress_control",
    "strain_control",
    "void_ratio",
]
