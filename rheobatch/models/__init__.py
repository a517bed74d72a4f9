"""The rheological model behind one interface: branch kinds (branches), their exact per-step
update (exact), and the material of a body by region (material)."""
from .branches import KINDS, UNITS, Branch
from .exact import COEF_NAMES, N_COEF, lame, step_coefficients
from .material import Material, RegionMaterial

__all__ = [
           "COEF_NAMES",
           "KINDS",
           "N_COEF",
           "UNITS",
           "Branch",
           "Material",
           "RegionMaterial",
           "lame",
           "step_coefficients",
]
