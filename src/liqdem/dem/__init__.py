"""The Numba DEM core: spheres in a deforming periodic cell.

No file I/O, configuration parsing or printing happens here; the protocols drive it.
"""

from ._jit import guard_cache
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
from .engine import run_steps as _run_steps
from .fabric import contact_fabric, fabric_record

# before any kernel is loaded from the cache: drop kernels built from other sources (see _jit)
guard_cache(_run_steps)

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
