"""Meshes: the Mesh with its named sets (base), structured boxes (box), built-in cylinders
(cylinder), linear-simplex geometry (geometry), set rules (sets) and import from files
through meshio (read)."""
from .base import Mesh, oriented
from .box import box3d, rect2d
from .geometry import (STRAIN_I, STRAIN_J, STRAIN_W, element_geometry, local_operators, quality, scaled_jacobian,
                       worst_volume_ratio)

__all__ = [
                       "STRAIN_I",
                       "STRAIN_J",
                       "STRAIN_W",
                       "Mesh",
                       "box3d",
                       "element_geometry",
                       "local_operators",
                       "oriented",
                       "quality",
                       "rect2d",
                       "scaled_jacobian",
                       "worst_volume_ratio",
]
