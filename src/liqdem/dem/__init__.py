"""The Numba DEM core: spheres in a deforming periodic cell.

No file I/O, configuration parsing or printing happens here; the protocols drive it.
"""

import importlib
import pkgutil

from . import _jit
from .contact import material_vector
from .engine import (
    SAMPLE_FIELDS,
    SimulationDiverged,
    System,
    deviator_control,
    fluid_control,
    inertial_number,
    pwave_time_step,
    shear_control,
    strain_control,
    stress_control,
    void_ratio,
)
from .fabric import contact_fabric, fabric_record

# before any kernel is loaded from the cache: it must be built from these sources (see _jit)
_jit.stamp_kernels([importlib.import_module(f"{__name__}.{m.name}") for m in pkgutil.iter_modules(__path__)])

__all__ = [
    "SAMPLE_FIELDS",
    "SimulationDiverged",
    "System",
    "contact_fabric",
    "deviator_control",
    "fabric_record",
    "fluid_control",
    "inertial_number",
    "material_vector",
    "pwave_time_step",
    "shear_control",
    "stress_control",
    "strain_control",
    "void_ratio",
]
