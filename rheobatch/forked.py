"""A large batch's sets in forked worker processes (runner.run with threads >= 2).

A modal set of the paper cube costs about 1.5 ms, most of it Python set-up that holds the GIL
(the time loop and the products release it), so a batch on two threads ran at 0.95-1.7 times
the speed of one; a set with its own Poisson ratio also builds its modal bases.  Processes
share no GIL: this process and workers - 1 forked ones take the sets one at a time from a
shared counter (so a process slowed by the machine's load, or this one by the fork, takes
fewer), each runs its sets from start to end into its own copy of the batch's output arrays,
and a worker writes each set's rows into this process's arrays as the set ends
(process_vm_writev; by the pipe where the kernel refuses it), then sends back its sets'
records (pickled, large arrays out of band: a deferred displacement history is its modal
records).  The first set runs here before the fork, so the kernels
are loaded and the caches its material fills (the modal basis of its Poisson ratio, shared by
every set with the same ratio) are inherited; its time decides whether forking pays.  A set
runs the same code on one BLAS thread wherever it runs, so the numbers equal a serial run's
bit for bit.

Page faults are what a fork costs here (about 4 us a 4 kB page on this VM, against 0.3 us to
copy one): after the fork every page either process writes is copied first.  So the output
arrays are fresh memory, untouched before the fork, in 2 MB pages where the kernel gives them
(zeros(): a set's 240 kB of forces then faults no page of its own), and shared memory is not
used (tmpfs pages are 4 kB here: faulting a 256-set batch's 60 MB cost more than its sets).

Forking is safe only where nothing the child needs is held by a thread that does not exist in
it: on Linux, from a process whose only Python thread is the caller (no lock of rheobatch or of
the logging module can be held elsewhere), before numba's parallel pool has started (the
sweep's rule, sweep.executors), and for the modal solver alone (serial numba kernels and
OpenBLAS; the sparse path may hold MKL's OpenMP threads).  Otherwise the sets run on threads.
"""
from __future__ import annotations

import gc
import io
import mmap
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
CLAIM_TIMEOUT_S = 60.0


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


HUGE = 2 * 2**20  # the kernel's large page (transparent huge pages, where madvise asks for them)


def zeros(shape: tuple) -> np.ndarray:
    """Zeroed float64 array for a forked batch's outputs: fresh private memory that nothing
    touched before the fork (a page written by both sides of a fork is copied, at a fault
    each), aligned to and advised for 2 MB pages.  np.zeros would reuse the heap's pages once
    glibc has raised its mmap threshold, and those are shared with a child from its fork on."""
    n = int(np.prod(shape, dtype=np.int64))
    if n * 8 < HUGE or sys.platform != "linux":
        return np.zeros(shape)
    m = mmap.mmap(-1, n * 8 + HUGE, flags=mmap.MAP_PRIVATE)
    off = -np.frombuffer(m, np.uint8, count=1).ctypes.data % HUGE
    try:
        m.madvise(mmap.MADV_HUGEPAGE)
    except (AttributeError, OSError):  # pragma: no cover - no transparent huge pages: 4 kB pages, still fresh
        pass
    return np.frombuffer(m, np.float64, count=n, offset=off).reshape(shape)


class _Claims:
    """The next set to run, for every process of a batch: a counter in memory shared through
    the fork, under a process-shared lock."""

    def __init__(self, ctx, first: int, n: int):
        self.n, self.lock = n, ctx.Lock()
        self.mem = mmap.mmap(-1, 8, flags=mmap.MAP_SHARED)
        self.next = np.frombuffer(self.mem, np.int64, count=1)
        self.next[0] = first

    def __iter__(self):
        while True:
            # held for microseconds: a wait this long means a worker died holding it
            if not self.lock.acquire(timeout=CLAIM_TIMEOUT_S):
                raise RuntimeError("a batch worker process died while claiming a set")
            try:
                i = int(self.next[0])
                self.next[0] = i + 1
            finally:
                self.lock.release()
            if i >= self.n:
                return
            yield i


class _Push:
    """A worker's rows written straight into its parent's arrays (the fork put both copies at
    the same addresses) with process_vm_writev, after each set: one copy, no pipe, done by the
    worker while the parent runs its own sets.  Where the kernel refuses it (ptrace rules:
    Yama's scope 1 lets a process write only into its descendants; seccomp), `ok` turns False
    and the parent reads the rows from the pipe."""

    _LIBC = None

    def __init__(self, arrays: list):
        self.pid, self.arrays = os.getppid(), arrays
        self.ok = _Push._libc() is not None

    @staticmethod
    def _libc():
        if _Push._LIBC is None:
            import ctypes
            try:
                f = ctypes.CDLL(None, use_errno=True).process_vm_writev
                f.restype = ctypes.c_ssize_t
                f.argtypes = [ctypes.c_int, ctypes.c_void_p, ctypes.c_ulong, ctypes.c_void_p, ctypes.c_ulong,
                              ctypes.c_ulong]
                _Push._LIBC = (ctypes, f)
            except (OSError, AttributeError):  # pragma: no cover - not glibc
                _Push._LIBC = False
        return _Push._LIBC or None

    def __call__(self, i: int) -> bool:
        """Whether set i's rows are now in the parent's arrays."""
        if not self.ok:
            return False
        ctypes, f = _Push._LIBC
        rows = [(a[i].ctypes.data, a[i].nbytes) for a in self.arrays]
        iov = (ctypes.c_size_t * (2 * len(rows)))(*[x for r in rows for x in r])
        if f(self.pid, ctypes.addressof(iov), len(rows), ctypes.addressof(iov), len(rows), 0) != sum(
                n for _, n in rows):
            self.ok = False  # EPERM or ENOSYS (a partial write is written again by the pipe)
        return self.ok


def map_sets(fn, n: int, workers: int, arrays: list, rest) -> list:
    """[fn(i) for i < n]: set 0 here, timed; if the other sets would take less than
    MIN_WORK_S at its pace, rest(1) runs them (on threads: runner._map), else `workers` - 1
    forked processes and this one share them, each taking the next set when it is free.
    fn(i) writes row i of each of `arrays` (C-contiguous; best from zeros()) and returns a
    picklable value; a worker writes into its own copy, whose rows it then writes into these
    arrays.  Raises the exception of the lowest failing set, as a thread pool's map does."""
    import multiprocessing as mp

    from .solvers import common
    out = [None] * n
    t = time.perf_counter()
    with common.batch_thread():
        out[0] = fn(0)
    if (n - 1) * (time.perf_counter() - t) < MIN_WORK_S:
        return [out[0], *rest(1)]
    _reap()
    ctx = mp.get_context("fork")
    claims = _Claims(ctx, 1, n)
    procs = []
    frozen = gc.get_freeze_count() == 0  # a caller's own frozen objects are left as they are
    if frozen:
        gc.freeze()  # the collector then leaves the objects of the fork alone: fewer pages copied on write
    for _ in range(1, workers):
        recv, send = ctx.Pipe(duplex=False)
        p = ctx.Process(target=_work, args=(fn, claims, arrays, send), daemon=True)
        p.start()
        send.close()
        procs.append((p, recv))
    failed = {}
    try:
        for i, ok, value in _sets(fn, claims):
            (out.__setitem__ if ok else failed.__setitem__)(i, value)
        for p, conn in procs:
            try:
                pipe = io.FileIO(conn.fileno(), closefd=False)
                got, by_pipe = _receive(conn, pipe)
                for i, ok, value in got:
                    if ok:
                        out[i] = value
                    else:
                        failed[i] = _received(value)
                for i in by_pipe:
                    for a in arrays:
                        _read_into(pipe, _bytes(a[i]))
                conn.close()
            except EOFError:
                p.join()
                raise RuntimeError(f"a batch worker process ended without its results (exit code {p.exitcode})") \
                    from None
            _EXITING.append(p)  # it exits now: reaped by the next batch, not waited for here
    finally:
        if frozen:
            gc.unfreeze()
        for p, _ in procs:
            if p.is_alive() and p not in _EXITING:  # pragma: no cover - only after an interrupt
                p.terminate()
                p.join()
    if failed:
        raise failed[min(failed)]
    return out


_EXITING: list = []  # finished workers still tearing down their memory (a few ms each)


def _reap() -> None:
    while _EXITING:
        _EXITING.pop().join()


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


def _sets(fn, claims, after=None) -> list:
    """[(i, True, fn(i)) or (i, False, its exception)] for each set i this process claims;
    after(i) once set i ran."""
    from .solvers import common
    res = []
    with common.batch_thread():
        for i in claims:
            try:
                res.append((i, True, fn(i)))
            except Exception as e:  # noqa: BLE001 - raised by map_sets (an interrupt stops the batch)
                res.append((i, False, e))
            if after is not None and res[-1][1]:
                after(i)
    return res


def _work(fn, claims, arrays, conn) -> None:
    """A worker process's sets, as it claims them, each set's rows written into the parent's
    arrays as it ends (_Push); then their records (a failed set's exception), and the rows
    that could not be written so, by the pipe.  Ctrl-C is the parent's to handle: it stops
    the workers."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    push = _Push(arrays)
    pushed = set()

    def after(i):
        if push(i):
            pushed.add(i)
    done = _sets(fn, claims, after)
    by_pipe = [i for i, ok, _ in done if ok and i not in pushed]
    _send(conn, ([(i, ok, v if ok else _sendable(v)) for i, ok, v in done], by_pipe))
    for i in by_pipe:
        for a in arrays:
            _write(conn.fileno(), _bytes(a[i]))
    conn.close()


def _send(conn, value) -> None:
    """value pickled with its large buffers (numpy arrays: a deferred history's records) out of
    band, written raw after the pickle: no copy into the pickle and none out of it."""
    bufs = []
    data = pickle.dumps(value, protocol=5, buffer_callback=bufs.append)
    views = [b.raw() for b in bufs]
    conn.send_bytes(pickle.dumps((data, [v.nbytes for v in views])))
    for v in views:
        _write(conn.fileno(), v)


def _receive(conn, pipe):
    """The value _send wrote."""
    data, sizes = pickle.loads(conn.recv_bytes())
    bufs = []
    for size in sizes:
        b = np.empty(size, np.uint8)
        _read_into(pipe, memoryview(b))
        bufs.append(b)
    return pickle.loads(data, buffers=bufs)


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
