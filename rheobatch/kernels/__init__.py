"""Numba kernels (plain arrays and NamedTuples of arrays in, arrays out): element level
(element), the passes of one step (passes), the implicit and explicit time loops (implicit,
explicit), the modal loop (modal) and the sparse LDL^T factorization (ldl)."""
from .element import _worst_volume_ratio, element_force, element_strain  # noqa: F401
