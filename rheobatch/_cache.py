"""The LRU used for the caches kept with meshes and scenes, and the BLAS thread pinning that
keeps dense results bit-reproducible."""
from __future__ import annotations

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
_LOCK = threading.Lock()
_DEPTH = 0  # one_blas_thread contexts open in this process (BLAS limits are process-wide)
_LIMITER = None


@contextmanager
def one_blas_thread():
    """Context manager: BLAS/LAPACK on one thread.  Dense results (eigh, Cholesky, products)
    can depend on the thread count at round-off, so everything whose bits must not depend
    on the machine load or on the executor (single runs vs batches vs sweeps) runs inside.
    The limit is process-wide, so nested and concurrent contexts share one: the first sets it,
    the last out restores it (a context inside a run costs nothing, and one thread's exit never
    lifts the limit under another that is still inside)."""
    global _CONTROLLER, _DEPTH, _LIMITER
    with _LOCK:
        if _DEPTH == 0:
            if _CONTROLLER is None:
                from threadpoolctl import ThreadpoolController
                _CONTROLLER = ThreadpoolController()
            _LIMITER = _CONTROLLER.limit(limits=1, user_api="blas")
        _DEPTH += 1
    try:
        yield
    finally:
        with _LOCK:
            _DEPTH -= 1
            if _DEPTH == 0:
                _LIMITER.restore_original_limits()
                _LIMITER = None
