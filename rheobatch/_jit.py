"""The one place that sets numba options for rheobatch.

cache=True keeps compiled kernels on disk between processes (first call in a
fresh environment pays the compile once).  fastmath stays off: the estimator
differences small exponentials and the tests compare against closed forms at
1e-10, where reassociation would show.
"""
import numba

JIT_OPTIONS = dict(cache=True, nogil=True, fastmath=False, error_model="numpy")

njit = numba.njit(**JIT_OPTIONS)
# Small per-element helpers are inlined at the numba-IR level: called from the
# element loops as separate functions they cost several times their own work.
njit_inline = numba.njit(inline="always", **JIT_OPTIONS)
# Element passes of single large runs over the elements in parallel (prange); only kernels
# whose results do not depend on the thread count (kernels.fused: per-element work, then
# per-node sums in a fixed order) take it.
njit_parallel = numba.njit(parallel=True, **JIT_OPTIONS)
