"""The one place that sets numba options for rheobatch.

cache=True keeps compiled kernels on disk between processes (first call in a
fresh environment pays the compile once).  fastmath stays off: the estimator
differences small exponentials and the tests compare against closed forms at
1e-10, where reassociation would show.
"""
import numba

JIT_OPTIONS = dict(cache=True, nogil=True, fastmath=False, error_model="numpy")

njit = numba.njit(**JIT_OPTIONS)
# Dense triangular solves are dot products; letting LLVM reassociate them is
# what vectorises the loop.  The order is still fixed per build, so a run is
# bit-for-bit repeatable and serial and parallel batches agree.
njit_reduce = numba.njit(**{**JIT_OPTIONS, "fastmath": {"reassoc", "contract"}})
# Small per-element helpers are inlined at the numba-IR level: called from the
# element loops as separate functions they cost several times their own work.
njit_inline = numba.njit(inline="always", **JIT_OPTIONS)
