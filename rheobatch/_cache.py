"""The LRU used for the caches kept with meshes and scenes, and the BLAS thread pinning that
keeps dense results bit-reproducible."""
from __future__ import annotations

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
_DEPTH = 0  # one_blas_thread contexts open in this process (BLAS limits are process-wide)
_LIMITER = None


def _controller():
    """The threadpoolctl controller of the BLAS libraries loaded now.  A BLAS library loads
    with an extension module (scipy's own OpenBLAS comes with scipy.linalg), so it is rebuilt
    when modules were imported since (building one scans the loaded libraries: ~1 ms)."""
    global _CONTROLLER, _MODULES
    if _CONTROLLER is None or len(sys.modules) != _MODULES:
        from threadpoolctl import ThreadpoolController
        _CONTROLLER, _MODULES = ThreadpoolController(), len(sys.modules)
    return _CONTROLLER


def _from_this_thread(act):
    """Run act (a set or a restore of the limit) so that it applies whichever thread runs it.
    threadpoolctl (3.6+) lets only one "controlling" thread change a process-wide OpenBLAS
    pool and silently ignores the others; the first thread ever to set a limit keeps that role
    unless it used the limiter as a context manager.  So a worker thread's limit (the sweep's
    local chunk thread, a user's thread pool) or its restore would be dropped.  All changes
    made here are serialised by _LOCK, so the role is cleared before and after."""
    import threadpoolctl
    clear = getattr(getattr(threadpoolctl, "OpenBLASController", None), "clear_controlling_thread", None)
    if clear is not None:
        clear(force=True)
    try:
        return act()
    finally:
        if clear is not None:
            clear(force=True)


@contextmanager
def one_blas_thread():
    """Context manager: BLAS/LAPACK on one thread.  Dense results (eigh, Cholesky, products)
    can depend on the thread count at round-off, so everything whose bits must not depend
    on the machine load or on the executor (single runs vs batches vs sweeps) runs inside.
    The limit is process-wide, so nested and concurrent contexts share one: the first sets it,
    the last out restores it (a context inside a run costs nothing, and one thread's exit never
    lifts the limit under another that is still inside), whichever threads those are."""
    global _DEPTH, _LIMITER
    with _LOCK:
        if _DEPTH == 0:
            ctl = _controller()
            _LIMITER = _from_this_thread(lambda: ctl.limit(limits=1, user_api="blas"))
        _DEPTH += 1
    try:
        yield
    finally:
        with _LOCK:
            _DEPTH -= 1
            if _DEPTH == 0:
                _from_this_thread(_LIMITER.restore_original_limits)
                _LIMITER = None
