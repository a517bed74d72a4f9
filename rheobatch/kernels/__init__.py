"""Numba kernels (plain arrays and NamedTuples of arrays in, arrays out): element level
(element), the passes of one step (passes), the implicit and explicit time loops (implicit,
explicit), the modal loop (modal) and the sparse LDL^T factorization (ldl).

The package itself imports no numba (its structures live in kernels.types): numba's start-up
is most of a small run's time, so the element helpers below load on first use."""
_LAZY = ("_worst_volume_ratio", "element_force", "element_strain")


def __getattr__(name):
    if name in _LAZY:
        from . import element
        return getattr(element, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
