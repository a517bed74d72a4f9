"""The LRU used for the caches kept with meshes and scenes, and the BLAS thread pinning that
keeps dense results bit-reproducible."""
from __future__ import annotations

from collections import OrderedDict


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


def one_blas_thread():
    """Context manager: BLAS/LAPACK on one thread.  Dense results (eigh, Cholesky, products)
    can depend on the thread count at round-off, so everything whose bits must not depend
    on the machine load or on the executor (single runs vs batches vs sweeps) runs inside."""
    global _CONTROLLER
    if _CONTROLLER is None:
        from threadpoolctl import ThreadpoolController
        _CONTROLLER = ThreadpoolController()
    return _CONTROLLER.limit(limits=1, user_api="blas")
