"""Every tunable limit of rheobatch in one place (numba options live in _jit.py).

Limits that protect the user's machine read an environment variable, so a user with a
bigger machine raises them without editing code:
  RHEOBATCH_MAX_MEMORY_GB   refuse a run whose estimated peak memory exceeds this
                            (default: 75 % of this machine's physical memory)
"""
from __future__ import annotations

import math
import os
import sys

from .errors import InputError

# Estimated bytes per element of the mesh, its geometry, operators and CSR pattern, the run
# state and the sparse factors, and per DOF of the result histories; from the peak RSS of
# bench_scaling.py runs above the ~210 MB of an idle process (paper-case-1 protocol,
# outputs every 0.5 s): 13^3 cube 218 MB for 10,368 tets, 17^3 633 MB for 24,576, 25^3
# 2,021 MB for 82,944, the fine cylinder 710 MB for 26,613, i.e. 21-27 kB per tet, mostly
# PARDISO's factors; rounded up so the estimate is 15-40 % above what was measured.
BYTES_PER_ELEMENT = {2: 6000, 3: 24000}
BYTES_PER_DOF = 8000
# Memory the numeric factors of one run may hold at once (PARDISO): more step sizes than fit
# are refactored when needed again instead of kept
MAX_FACTOR_BYTES = 1.5 * 2**30
# Element-matrix entries (elements x (DOFs per element)^2) from which the CSR pattern, the
# element matrices and their assembly use the numba kernels (kernels/assembly.py) rather than
# numpy.  Below it numpy is fast enough (5 ms on the paper cube) and a command that runs no
# kernel (identify, report) does not pay numba's ~0.5 s import; above it the sort-based
# numpy pattern alone costs seconds (25^3 cube: 2.4 s against 0.07 s).  The choice depends
# only on the mesh, so a mesh always gets the same numbers.
KERNEL_ASSEMBLY_MIN_ENTRIES = 200_000  # ~1,400 tets: the paper cube (55,296) stays numpy
# Small jobs that run numpy twins of numba kernels while numba has not started in the process
# (its first call costs ~0.4 s even from the disk cache, longer than a small run): the modal
# time loop up to this many steps x interior DOFs (solvers/modal_numpy.py: ~30 us a step on
# the paper cube), and the inversion check up to this many elements (mesh/geometry.py)
NUMPY_LOOP_MAX_WORK = 2_000_000
NUMPY_CHECK_MAX_ELEMENTS = 50_000


def numba_started() -> bool:
    """Whether this process has imported numba (rheobatch imports it only to run a kernel):
    then a kernel costs no start-up and beats its numpy twin."""
    return "numba" in sys.modules


def physical_memory() -> int:
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):  # pragma: no cover
        return 8 << 30


def max_memory() -> float:
    """The memory limit [bytes]."""
    v = os.environ.get("RHEOBATCH_MAX_MEMORY_GB")
    if v:
        try:
            gb = float(v)
            if gb > 0 and math.isfinite(gb):
                return gb * 2**30
        except ValueError:
            pass
        raise InputError("RHEOBATCH_MAX_MEMORY_GB", f"must be a number of GiB > 0 (got {v!r})")
    return 0.75 * physical_memory()


def estimate_memory(n_elem: int, n_dof: int, dim: int) -> float:
    return BYTES_PER_ELEMENT[dim] * n_elem + BYTES_PER_DOF * n_dof


def _check(n_elem: int, n_nodes: int, dim: int, what: str):
    need = estimate_memory(n_elem, n_nodes * dim, dim)
    limit = max_memory()
    if need > limit:
        raise InputError(what, f"{n_elem:,} elements and {n_nodes:,} nodes need about {_gib(need)} GiB, over "
                         f"the limit of {_gib(limit)} GiB (set RHEOBATCH_MAX_MEMORY_GB to change it)")


def _gib(b: float) -> str:
    g = b / 2**30
    return f"{g:,.0f}" if g >= 100 else f"{g:.3g}"


def check_box_size(nodes: list[int], dim: int):
    """Refuse a built-in box too big for this machine before allocating any of it."""
    n_nodes = math.prod(nodes)
    cells = math.prod(n - 1 for n in nodes)
    _check(cells * (6 if dim == 3 else 2), n_nodes, dim, "mesh.nodes")


def check_mesh_size(mesh):
    _check(mesh.n_elem, mesh.n_nodes, mesh.dim, "mesh.file" if mesh.source != "generated" and
           not mesh.source.startswith(("box", "rectangle")) else "mesh.nodes")
