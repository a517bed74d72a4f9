"""MKL PARDISO for large sparse systems, called through ctypes with arrays built once.

MKL's runtime library (mkl_rt, from the `mkl` wheel that the `pardiso` extra installs with
pypardiso) is located here (_find_mkl_rt) and called directly: pypardiso's own solve converts
and checks the matrix on every call, which costs about a third of a solve at 83k tetrahedra,
and its way of finding MKL is an internal of that package.  The matrix is real symmetric
positive definite (mtype 2, upper triangle, 0-based indices), ordered by METIS, with no
iterative refinement (a direct SPD solve needs none).  One analysis per free-DOF pattern
serves every step size: each numeric factor of the pattern lives in its own slot (PARDISO's
maxfct / mnum).  The time loop solves from compiled code (kernels.implicit, kind
PARDISO) through function_address(), with the handle memory pt, the arrays ia, ja and the
solve's iparm of the patterns here.

The factorization runs in conditional numerical reproducibility mode (iparm[33] = 2: the
same bits on 1 or 2 threads and in every call); the solve with iparm[33] = 0 gives the same
bits (measured: identical solutions on 1 and 2 threads, repeated, against solves in CNR mode),
so solve_iparm has it off.  The analysis runs outside CNR mode on one MKL thread
(mkl_set_num_threads_local): its factor then solves faster (one solve, alternating in one
process: 9^3 cube, 1,701 free DOFs, 0.24 against 0.47 ms; 13^3, 5,577, 1.0-1.3 against
1.6-1.7 ms; 25^3, 43,125, 29.6 against 33.7 ms), and as the analysis is serial the factor's
bits are the same on 1 or 2 threads (measured; outside CNR on 2 threads the analysis depends
on the thread count).  A run factors on one thread anyway (runner.run: one_blas_thread); an
analysis in CNR mode on 2 threads followed by a run's one-thread factorization crashed (25^3).
"""
from __future__ import annotations

import ctypes

import numpy as np

from .. import config
from ..errors import SimulationError

_LIB = None
_RT = None  # the mkl_rt library itself (thread settings)


def available() -> bool:
    try:
        _mkl()
        return True
    except ImportError:
        return False


def function_address() -> int:
    """The address of MKL's pardiso, for compiled code (kernels.implicit.FunctionAddress)."""
    return ctypes.cast(_mkl(), ctypes.c_void_p).value


def _find_mkl_rt() -> ctypes.CDLL:
    """MKL's runtime library: RHEOBATCH_MKL_RT (or pypardiso's PYPARDISO_MKL_RT) if set, else the
    environment's own lib folder (where the mkl wheel puts it), else the system's loader path,
    else anywhere below the environment or the user site.  ImportError when there is none."""
    import glob
    import os
    import site
    import sys
    from ctypes.util import find_library
    given = os.environ.get("RHEOBATCH_MKL_RT") or os.environ.get("PYPARDISO_MKL_RT")

    def candidates():
        # in order, each place searched only if the ones before had none: the recursive search
        # of the environment took 0.5 s
        if given:
            yield given
            return
        for base in (sys.prefix, site.USER_BASE):
            yield from sorted(glob.glob(f"{base}/[Ll]ib*/*mkl_rt*"), key=len)
        yield from (x for x in (find_library("mkl_rt"), find_library("mkl_rt.1")) if x)
        for base in (sys.prefix, site.USER_BASE):
            yield from sorted(glob.glob(f"{base}/[Ll]ib*/**/*mkl_rt*", recursive=True), key=len)
    for path in candidates():
        try:
            lib = ctypes.CDLL(path)
            lib.pardiso  # noqa: B018  (AttributeError: not MKL's runtime)
            return lib
        except (OSError, AttributeError):
            continue
    raise ImportError("MKL's runtime library (mkl_rt) was not found: install the pardiso extra "
                      "(pip install 'rheobatch[pardiso]') or set RHEOBATCH_MKL_RT to its path")


def _mkl():
    global _LIB, _RT
    if _LIB is None:
        _RT = _find_mkl_rt()
        f = _RT.pardiso
        p_i32 = ctypes.POINTER(ctypes.c_int32)
        f.argtypes = [ctypes.POINTER(ctypes.c_int64), p_i32, p_i32, p_i32, p_i32, p_i32, ctypes.c_void_p, p_i32, p_i32,
                      p_i32, p_i32, p_i32, p_i32, ctypes.c_void_p, ctypes.c_void_p, p_i32]
        f.restype = None
        _LIB = f
    return _LIB


class PardisoPattern:
    """One SPD sparsity pattern (the upper triangle of a FreeSystem's block), its analysis,
    and numeric factors in slots."""

    def __init__(self, indptr: np.ndarray, indices: np.ndarray, what: str = "system", pt: np.ndarray | None = None,
                 perm: np.ndarray | None = None):
        self.f = _mkl()
        n = len(indptr) - 1
        rows = np.repeat(np.arange(n), np.diff(indptr))
        upper = indices >= rows
        self.src = np.flatnonzero(upper)  # positions of the upper triangle in the full CSR data
        self.ia = np.zeros(n + 1, np.int32)
        np.cumsum(np.bincount(rows[upper], minlength=n), out=self.ia[1:])
        self.ja = np.ascontiguousarray(indices[upper], np.int32)
        self.n = n
        self.what = what
        self.pt = np.zeros(64, np.int64) if pt is None else pt  # PARDISO's handle: must not move
        self.pt[:] = 0
        self.iparm = np.zeros(64, np.int32)
        ip = self.iparm
        ip[0] = 1  # our settings, not the defaults
        ip[1] = 2  # nested dissection (METIS), unless the caller gives its ordering
        # perm[k]: the row of the block that comes k-th (PARDISO's user permutation, iparm[4] = 1)
        self.perm = None if perm is None else np.ascontiguousarray(perm, np.int32)
        ip[4] = 0 if perm is None else 1
        ip[7] = 0  # no iterative refinement
        ip[9] = 8  # pivot perturbation 1e-8 (not used for SPD, set as documented)
        ip[17] = -1  # report the factor's nonzeros
        # Conditional numerical reproducibility: without it two solves in one process, or 1 vs 2
        # threads, differ in the last bits (measured); its cost is not measurable from 17^3 on.
        ip[33] = 2
        ip[34] = 1  # 0-based indices
        self.slots = {}  # key -> mnum
        self.max_slots = config.PARDISO_MAX_SLOTS
        self.free_slots = list(range(1, self.max_slots + 1))
        self._b = np.zeros(n)
        self._x = np.zeros(n)
        self._analysed = False
        self._data = None

    @property
    def solve_iparm(self) -> np.ndarray:
        """iparm for solves from compiled code: as the factorization's, CNR off (see the module)."""
        ip = self.iparm.copy()
        ip[33] = 0
        ip[4] = 0  # the ordering is the analysis's: a solve neither reads nor writes perm
        return ip

    def analyse(self, data_full: np.ndarray) -> None:
        """The symbolic analysis (once): after it factor_nonzeros() is the factor's size."""
        if not self._analysed:
            self.iparm[33] = 0  # see the module: one thread, outside CNR mode
            prev = _RT.MKL_Set_Num_Threads_Local(1)
            try:
                e = self._call(11, 1, np.ascontiguousarray(data_full[self.src]))
            finally:
                _RT.MKL_Set_Num_Threads_Local(prev)
                self.iparm[33] = 2
            if e != 0:
                raise SimulationError(f"{self.what}: PARDISO analysis failed (error {e})")
            self._analysed = True

    def _call(self, phase: int, mnum: int, a: np.ndarray, b=None, x=None):
        err = ctypes.c_int32(0)
        i32 = ctypes.c_int32
        b = self._b if b is None else b
        x = self._x if x is None else x
        self.f(self.pt.ctypes.data_as(ctypes.POINTER(ctypes.c_int64)), ctypes.byref(i32(self.max_slots)),
               ctypes.byref(i32(mnum)), ctypes.byref(i32(2)), ctypes.byref(i32(phase)), ctypes.byref(i32(self.n)),
               a.ctypes.data, self.ia.ctypes.data_as(ctypes.POINTER(i32)), self.ja.ctypes.data_as(ctypes.POINTER(i32)),
               None if self.perm is None else self.perm.ctypes.data_as(ctypes.POINTER(i32)), ctypes.byref(i32(1)),
               self.iparm.ctypes.data_as(ctypes.POINTER(i32)), ctypes.byref(i32(0)),
               b.ctypes.data, x.ctypes.data, ctypes.byref(err))
        return err.value

    def factor(self, key, data_full: np.ndarray) -> int:
        """Numeric factorization of the matrix with these (full CSR) values into a slot."""
        a = np.ascontiguousarray(data_full[self.src])
        self.analyse(data_full)
        if not self.free_slots:
            raise RuntimeError("internal: no free PARDISO slot")
        mnum = self.free_slots.pop(0)
        e = self._call(22, mnum, a)
        if e != 0:
            self.free_slots.insert(0, mnum)
            raise SimulationError(f"{self.what}: system matrix is not positive definite (PARDISO error {e})")
        self.slots[key] = (mnum, a)
        return mnum

    def solve(self, key, b: np.ndarray, x: np.ndarray) -> None:
        mnum, a = self.slots[key]
        e = self._call(33, mnum, a, np.ascontiguousarray(b), x)
        if e != 0:  # pragma: no cover
            raise SimulationError(f"{self.what}: PARDISO solve failed (error {e})")

    def drop(self, key) -> None:
        mnum, a = self.slots.pop(key)
        self._call(0, mnum, a)  # release this factor's memory
        self.free_slots.insert(0, mnum)

    def factor_nonzeros(self) -> int:
        return int(self.iparm[17])

    def close(self) -> None:
        if self._analysed:
            self._call(-1, 1, np.zeros(len(self.ja)))
            self._analysed = False

    def __del__(self):  # pragma: no cover
        try:
            self.close()
        except Exception:
            pass
