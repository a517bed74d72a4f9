"""The LRU used for the caches kept with meshes and scenes, and the BLAS thread pinning that
keeps dense results bit-reproducible."""
from __future__ import annotations

import os
import sys
import threading
from collections import OrderedDict
from contextlib import contextmanager


class LRU:
    def __init__(self, size: int = 16):
        self.size = size
        self._d: OrderedDict = OrderedDict()

    def get(self, key, make):
        if key in self._d:
            self._d.move_to_end(key)
            return self._d[key]
        value = make()
        self._d[key] = value
        if len(self._d) > self.size:
            self._d.popitem(last=False)
        return value

    def clear(self):
        self._d.clear()

    def __len__(self):
        return len(self._d)

    def __contains__(self, key):
        return key in self._d


_CONTROLLER = None
_MODULES = 0  # len(sys.modules) when _CONTROLLER was built
_LOCK = threading.Lock()
_DEPTH = 0  # one_blas_thread contexts open in this process
_SAVED: list = []  # [(library controller, its thread count before)] of the process-wide limit
_THREAD = threading.local()  # .depth, .saved: the same for the libraries whose limit is per thread


def _controller():
    """The threadpoolctl controller of the BLAS libraries loaded now.  A BLAS library loads
    with an extension module (scipy's own OpenBLAS comes with scipy.linalg, MKL with PARDISO),
    so it is rebuilt when modules were imported since (building one scans the loaded libraries:
    ~1 ms)."""
    global _CONTROLLER, _MODULES
    if _CONTROLLER is None or len(sys.modules) != _MODULES:
        from threadpoolctl import ThreadpoolController
        _CONTROLLER, _MODULES = ThreadpoolController(), len(sys.modules)
    return _CONTROLLER


def _per_thread(lib) -> bool:
    """Whether a BLAS library keeps its thread count per calling thread: MKL (measured with its
    Intel OpenMP layer: a limit set in one thread is not seen by another, nor by a thread started
    after it) and any BLAS on an OpenMP layer; OpenBLAS and BLIS on their own threads keep one
    count for the process."""
    return lib.internal_api == "mkl" or getattr(lib, "threading_layer", None) == "openmp"


def _blas(per_thread: bool) -> list:
    return [lib for lib in _controller().lib_controllers if lib.user_api == "blas" and _per_thread(lib) == per_thread]


def _set_from_this_thread(libs_counts) -> None:
    """Set each library's thread count so that it applies whichever thread runs this.
    threadpoolctl (3.6+) lets only one "controlling" thread change a process-wide OpenBLAS
    pool and silently ignores the others; the first thread ever to set a limit keeps that role
    unless it used a limiter as a context manager.  So a worker thread's limit (the sweep's
    local chunk thread, a user's thread pool) or its restore would be dropped.  All changes
    made here are serialised by _LOCK, so the role is cleared before and after."""
    import threadpoolctl
    clear = getattr(getattr(threadpoolctl, "OpenBLASController", None), "clear_controlling_thread", None)
    if clear is not None:
        clear(force=True)
    try:
        for lib, n in libs_counts:
            lib.set_num_threads(n)
    finally:
        if clear is not None:
            clear(force=True)


def _limit(libs) -> list:
    saved = [(lib, lib.get_num_threads()) for lib in libs]
    _set_from_this_thread([(lib, 1) for lib, n in saved if n is not None])
    return saved


def _restore(saved) -> None:
    _set_from_this_thread([(lib, n) for lib, n in saved if n is not None])


_FORKED = [False]  # a fork happened under the process-wide limit (rheobatch.forked's batches)


def _quiet_new_pools(saved) -> None:
    """After a fork under the limit: OpenBLAS shut its thread pool down for the fork, and the
    restore just re-created it; new pool threads spin ~0.1 s before they sleep, which slowed
    whatever ran next (the next batch) by up to that.  So the new pool is shut down again,
    as its own fork handler does, keeping the thread count: OpenBLAS re-creates it when a
    threaded call needs it, and the next fork joins it at once.  Only with no other Python
    thread (none can be inside a BLAS call)."""
    if threading.active_count() != 1:
        return
    for lib, n in saved:
        stop = getattr(getattr(lib, "dynlib", None), "blas_thread_shutdown_", None)
        if lib.internal_api == "openblas" and n and n > 1 and stop is not None:
            stop()


@contextmanager
def one_blas_thread():
    """Context manager: BLAS/LAPACK on one thread.  Dense results (eigh, Cholesky, products)
    can depend on the thread count at round-off, so everything whose bits must not depend
    on the machine load or on the executor (single runs vs batches vs sweeps) runs inside.
    A process-wide limit (OpenBLAS) is shared by nested and concurrent contexts: the first
    sets it, the last out restores it, whichever threads those are (a context inside a run
    costs nothing, and one thread's exit never lifts the limit under another that is still
    inside).  A per-thread limit (MKL) is set by each thread's first context and restored
    by its last."""
    global _DEPTH, _SAVED
    with _LOCK:
        if _DEPTH == 0:
            _SAVED = _limit(_blas(per_thread=False))
        _DEPTH += 1
        if getattr(_THREAD, "depth", 0) == 0:
            _THREAD.saved = _limit(_blas(per_thread=True))
        _THREAD.depth = getattr(_THREAD, "depth", 0) + 1
    try:
        yield
    finally:
        with _LOCK:
            _THREAD.depth -= 1
            if _THREAD.depth == 0:
                _restore(_THREAD.saved)
                _THREAD.saved = []
            _DEPTH -= 1
            if _DEPTH == 0:
                _restore(_SAVED)
                if _FORKED[0]:
                    _FORKED[0] = False
                    _quiet_new_pools(_SAVED)
                _SAVED = []


def _note_fork() -> None:
    if _DEPTH:
        _FORKED[0] = True


os.register_at_fork(before=_note_fork)
