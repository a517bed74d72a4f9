"""A large batch's sets in forked worker processes (runner.run with threads >= 2).

A modal set of the paper cube costs about 1.5 ms, most of it Python set-up that holds the GIL
(the time loop and the products release it), so a batch on two threads ran at 0.95-1.7 times
the speed of one; a set with its own Poisson ratio also builds its modal bases.  Processes
share no GIL: this process and workers - 1 forked ones take the sets one at a time from a
shared counter (so a process slowed by the machine's load, or this one by the fork and the
receiving, takes fewer), each runs its sets from start to end into its own copy of the
batch's output arrays, and a worker sends back its sets' records (pickled, large arrays out of
band: a deferred displacement history is its modal records) and the rows it wrote, read
straight into this process's arrays.  The first set runs here before the fork, so the kernels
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


class _Shared:
    """What the processes of a batch share through the fork: the next set to claim, and the
    sets finished so far in the order they finished, with the process that ran each (w + 1:
    process w, its rows written), under one process-shared lock (its release and acquire
    order the rows before the record)."""

    def __init__(self, ctx, first: int, n: int):
        self.n, self.lock = n, ctx.Lock()
        self.mem = mmap.mmap(-1, 8 * (2 + 2 * n), flags=mmap.MAP_SHARED)
        self.head = np.frombuffer(self.mem, np.int64, count=2)  # next set to claim, sets finished
        self.log = np.frombuffer(self.mem, np.int64, count=2 * n, offset=16).reshape(n, 2)  # (set, process + 1)
        self.head[0] = first

    def claims(self, me: int):
        """The sets process `me` runs, one at a time as it is free."""
        prev = None
        while True:
            with self.lock:
                if prev is not None:
                    self.log[self.head[1]] = prev, me + 1
                    self.head[1] += 1
                i = int(self.head[0])
                self.head[0] = i + 1
            if i >= self.n:
                return
            yield i
            prev = i

    def finished(self, since: int) -> np.ndarray:
        """(k, 2) the (set, process + 1) of the sets finished after the first `since`."""
        with self.lock:
            return self.log[since:self.head[1]].copy()


class _Pull:
    """The rows a worker wrote, read from its memory into this process's arrays (the fork put
    both copies at the same addresses) with process_vm_readv: one copy, no pipe, and done
    between this process's own sets while the worker runs on.  Where the kernel refuses it,
    `ok` turns False and the rows come by the pipe."""

    _LIBC = None

    def __init__(self, pid: int, arrays: list):
        self.pid, self.arrays, self.have = pid, arrays, set()
        self.ok = _Pull._libc() is not None

    @staticmethod
    def _libc():
        if _Pull._LIBC is None:
            import ctypes
            try:
                lib = ctypes.CDLL(None, use_errno=True)
                f = lib.process_vm_readv
                f.restype = ctypes.c_ssize_t
                f.argtypes = [ctypes.c_int, ctypes.c_void_p, ctypes.c_ulong, ctypes.c_void_p, ctypes.c_ulong,
                              ctypes.c_ulong]
                _Pull._LIBC = (ctypes, f)
            except (OSError, AttributeError):  # pragma: no cover - not glibc
                _Pull._LIBC = False
        return _Pull._LIBC or None

    def take(self, sets) -> None:
        """Read the rows of `sets` (finished by the worker) not read yet."""
        todo = [i for i in sets if i not in self.have]
        if not self.ok or not todo:
            return
        ctypes, f = _Pull._LIBC
        rows = [(a[i].ctypes.data, a[i].nbytes) for i in todo for a in self.arrays]
        for k in range(0, len(rows), 512):  # IOV_MAX is 1024
            part = rows[k:k + 512]
            iov = (ctypes.c_size_t * (2 * len(part)))(*[x for r in part for x in r])
            want = sum(n for _, n in part)
            if f(self.pid, ctypes.addressof(iov), len(part), ctypes.addressof(iov), len(part), 0) != want:
                self.ok = False  # EPERM (ptrace rules, seccomp) or ENOSYS: the pipe then
                return
        self.have.update(todo)


def map_sets(fn, n: int, workers: int, arrays: list, rest) -> list:
    """[fn(i) for i < n]: set 0 here, timed; if the other sets would take less than
    MIN_WORK_S at its pace, rest(1) runs them (on threads: runner._map), else `workers` - 1
    forked processes and this one share them, each taking the next set when it is free.
    fn(i) writes row i of each of `arrays` (C-contiguous; best from zeros()) and returns a
    picklable value; a worker writes into its own copy, whose rows land in these arrays.
    Raises the exception of the lowest failing set, as a thread pool's map does."""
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
    shared = _Shared(ctx, 1, n)
    procs = []
    frozen = gc.get_freeze_count() == 0  # a caller's own frozen objects are left as they are
    if frozen:
        gc.freeze()  # the collector then leaves the objects of the fork alone: fewer pages copied on write
    for w in range(1, workers):
        recv, send = ctx.Pipe(duplex=True)
        p = ctx.Process(target=_work, args=(fn, shared, w, arrays, send), daemon=True)
        p.start()
        send.close()
        procs.append((p, recv, _Pull(p.pid, arrays)))
    failed = {}
    try:
        seen = [0]

        def pull():  # between this process's sets: the rows the workers finished meanwhile
            new = shared.finished(seen[0])
            seen[0] += len(new)
            for w, (_, _, pulling) in enumerate(procs, 1):
                pulling.take(new[new[:, 1] == w + 1, 0].tolist())

        for i, ok, value in _sets(fn, shared.claims(0), pull):
            (out.__setitem__ if ok else failed.__setitem__)(i, value)
        for p, conn, pulling in procs:
            try:
                pipe = io.FileIO(conn.fileno(), closefd=False)
                got = _receive(conn, pipe)
                pulling.take([i for i, ok, _ in got if ok])
                rest_rows = [i for i, ok, _ in got if ok and i not in pulling.have]
                conn.send_bytes(pickle.dumps(rest_rows))
                for i, ok, value in got:
                    if ok:
                        out[i] = value
                    else:
                        failed[i] = _received(value)
                for i in rest_rows:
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
        for p, _, _ in procs:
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


def _sets(fn, claims, between=None) -> list:
    """[(i, True, fn(i)) or (i, False, its exception)] for each set i this process claims;
    between() after each."""
    from .solvers import common
    res = []
    with common.batch_thread():
        for i in claims:
            try:
                res.append((i, True, fn(i)))
            except Exception as e:  # noqa: BLE001 - raised by map_sets (an interrupt stops the batch)
                res.append((i, False, e))
            if between is not None:
                between()
    return res


def _work(fn, shared: _Shared, me: int, arrays, conn) -> None:
    """Worker process `me`: its sets, as it claims them; then their records (a failed set's
    exception), and the rows the parent asks for by the pipe (those it could not read from
    this process's memory).  Ctrl-C is the parent's to handle: it stops the workers."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    done = _sets(fn, shared.claims(me))
    _send(conn, [(i, ok, v if ok else _sendable(v)) for i, ok, v in done])
    for i in pickle.loads(conn.recv_bytes()):  # the parent has read the others: this memory may go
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
