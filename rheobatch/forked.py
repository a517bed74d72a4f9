"""A large batch's sets in forked worker processes (runner.run with threads >= 2).

A modal set of the paper cube costs about 2 ms, most of it Python set-up that holds the GIL
(the time loop and the products release it), so a batch on two threads ran at 0.95-1.7 times
the speed of one; a set with its own Poisson ratio also builds its modal bases.  Processes
share no GIL: each process (this one and workers - 1 forked ones) runs every `workers`-th set
from start to end into its own copy of the batch's output arrays, and a worker sends back its
sets' records and rows, which land straight in this process's arrays (shared memory would
take no huge pages here: faulting a 256-set batch's 60 MB of forces in 4 kB pages cost more
than the sets' time loops).  The first set runs here before the fork, so the kernels are
loaded and the caches its material fills (the modal basis of its Poisson ratio, shared by
every set with the same ratio) are inherited; its time decides whether forking pays.  A set
runs the same code on one BLAS thread wherever it runs, so the numbers equal a serial run's
bit for bit.

Forking is safe only where nothing the child needs is held by a thread that does not exist in
it: on Linux, from a process whose only Python thread is the caller (no lock of rheobatch or of
the logging module can be held elsewhere), before numba's parallel pool has started (the
sweep's rule, sweep.executors), and for the modal solver alone (serial numba kernels and
OpenBLAS; the sparse path may hold MKL's OpenMP threads).  Otherwise the sets run on threads.
"""
from __future__ import annotations

import gc
import io
import os
import pickle
import signal
import sys
import threading
import time

import numpy as np

MIN_SETS = 8  # smaller batches take threads
MIN_WORK_S = 0.05  # ... and so do batches whose other sets would take less at the first's pace:
# a fork and its exit cost about 10 ms here (a 170 MB process), and threads gain 10-30 %
SOLVERS = ("modal",)


def usable(solver: str, n: int, workers: int) -> bool:
    """Whether a batch of n sets of `solver` (its NAME) runs in `workers` forked processes."""
    if workers < 2 or n < MIN_SETS or solver not in SOLVERS:
        return False
    if sys.platform != "linux" or threading.active_count() != 1:
        return False
    return not numba_pool_started()


def numba_pool_started() -> bool:
    """Whether numba's parallel thread pool runs in this process (a fork would lose it)."""
    if "numba" not in sys.modules:
        return False
    try:
        import numba.np.ufunc.parallel as nbp
    except ImportError:  # pragma: no cover
        return True
    return bool(getattr(nbp, "_is_initialized", True))


def map_sets(fn, n: int, workers: int, arrays: list, rest) -> list:
    """[fn(i) for i < n]: set 0 here, timed; if the other sets would take less than
    MIN_WORK_S at its pace, rest(1) runs them (on threads: runner._map), else `workers` - 1
    forked processes and this one share them (process w takes i = w mod workers).  fn(i)
    writes row i of each of `arrays` (C-contiguous) and returns a small picklable value; a
    worker writes into its own copy and sends its rows back, straight into these arrays.
    Raises the exception of the lowest failing set, as a thread pool's map does."""
    import multiprocessing as mp

    from .solvers import common
    out = [None] * n
    t = time.perf_counter()
    with common.batch_thread():
        out[0] = fn(0)
    if (n - 1) * (time.perf_counter() - t) < MIN_WORK_S:
        return [out[0], *rest(1)]
    ctx = mp.get_context("fork")
    procs = []
    frozen = gc.get_freeze_count() == 0  # a caller's own frozen objects are left as they are
    if frozen:
        gc.freeze()  # the collector then leaves the objects of the fork alone: fewer pages copied on write
    for w in range(1, workers):
        recv, send = ctx.Pipe(duplex=False)
        p = ctx.Process(target=_work, args=(fn, range(w, n, workers), arrays, send), daemon=True)
        p.start()
        send.close()
        procs.append((p, recv))
    failed = {}
    try:
        for i, ok, value in _sets(fn, range(workers, n, workers)):
            (out.__setitem__ if ok else failed.__setitem__)(i, value)
        for p, recv in procs:
            try:
                got = recv.recv()
                pipe = io.FileIO(recv.fileno(), closefd=False)
                for i, ok, value in got:
                    if ok:
                        out[i] = value
                        for a in arrays:
                            _read_into(pipe, _bytes(a[i]))
                    else:
                        failed[i] = _received(value)
            except EOFError:
                p.join()
                raise RuntimeError(f"a batch worker process ended without its results (exit code {p.exitcode})") \
                    from None
            p.join()
    finally:
        if frozen:
            gc.unfreeze()
        for p, _ in procs:
            if p.is_alive():  # pragma: no cover - only after an interrupt
                p.terminate()
                p.join()
    if failed:
        raise failed[min(failed)]
    return out


def _bytes(row: np.ndarray) -> memoryview:
    return memoryview(row).cast("B")


def _read_into(pipe, view: memoryview) -> None:
    """Fill view from the pipe (raw reads: Connection.recv_bytes_into copies twice)."""
    pos = 0
    while pos < len(view):
        got = pipe.readinto(view[pos:])
        if not got:
            raise EOFError
        pos += got


def _write(fd: int, view: memoryview) -> None:
    pos = 0
    while pos < len(view):
        pos += os.write(fd, view[pos:])


def _sets(fn, idx) -> list:
    """[(i, True, fn(i)) or (i, False, its exception)] for i in idx, every set run."""
    from .solvers import common
    res = []
    with common.batch_thread():
        for i in idx:
            try:
                res.append((i, True, fn(i)))
            except Exception as e:  # noqa: BLE001 - raised by map_sets (an interrupt stops the batch)
                res.append((i, False, e))
    return res


def _work(fn, idx, arrays, conn) -> None:
    """A worker process's sets, in order: their records (a failed set's exception), then the
    rows each wrote.  Ctrl-C is the parent's to handle: it stops the workers."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    done = _sets(fn, idx)
    conn.send([(i, ok, v if ok else _sendable(v)) for i, ok, v in done])
    for i, ok, _ in done:
        if ok:
            for a in arrays:
                _write(conn.fileno(), _bytes(a[i]))
    conn.close()


def _sendable(e: BaseException):
    """e if it survives pickling, else its class, args and attributes (rheobatch's InputError
    takes two arguments, so pickle cannot rebuild it), else a RuntimeError naming it."""
    for value in (e, ("rebuild", type(e), e.args, dict(vars(e)))):
        try:
            pickle.loads(pickle.dumps(value))
            return value
        except Exception:  # noqa: BLE001
            pass
    return RuntimeError(f"{type(e).__name__}: {e}")


def _received(value) -> BaseException:
    """The exception a worker sent (_sendable)."""
    if isinstance(value, tuple):
        _, cls, args, state = value
        e = cls.__new__(cls)
        e.args = args
        e.__dict__.update(state)
        return e
    return value
