"""The rheological model behind one interface: branch kinds (branches), their exact per-step
update (exact), and the material of a body by region (material)."""
from .branches import KINDS, UNITS, Branch
from .exact import COEF_NAMES, N_COEF, lame, step_coefficients
from .material import Material, RegionMaterial

__all__ = ["KINDS", "UNITS", "Branch", "COEF_NAMES", "N_COEF", "lame", "step_coefficients", "Material",
           "RegionMaterial"]
