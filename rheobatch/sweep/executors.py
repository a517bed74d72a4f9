"""Where a sweep's chunks run: in this process, in a pool of local worker processes (this
process one of the workers), or on a dask cluster.  Every executor gives the same rows."""
from __future__ import annotations

import contextlib
import os
import pickle
import threading
import time
from collections import deque
from pathlib import Path

from ..errors import InputError, SimulationError
from . import rows
from .chunks import write_chunk

PR_SET_PDEATHSIG = 1  # linux/prctl.h
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")


class WorkerDied(SimulationError):
    """A worker process ended without answering (killed, out of memory)."""

    def __init__(self, exitcode):
        how = f"signal {-exitcode}" if exitcode is not None and exitcode < 0 else f"exit code {exitcode}"
        super().__init__(f"a worker process died ({how}); finished chunks are kept; rerun to resume")


class LocalPool:
    """Worker processes that each run one chunk at a time, sent over the worker's own pipe,
    write it (atomically, as the caller does) and answer with its index.  The pool owns its
    processes: it sees one die, and it kills them all at once on Ctrl-C.

    Workers die with this process (see _worker_init) and ignore Ctrl-C: only this process
    acts on it."""

    def __init__(self, spec, out: Path, n: int):
        ctx = _start_method()
        parent = os.getpid()
        self.procs, self.conns, self.busy = [], [], {}
        with _single_threaded_children():
            for _ in range(n):
                here, there = ctx.Pipe()
                p = ctx.Process(target=_worker_main, args=(there, spec, Path(out), parent), daemon=True,
                                name="rheobatch-sweep-worker")
                p.start()
                there.close()
                self.procs.append(p)
                self.conns.append(here)

    def give(self, i: int, k: int) -> None:
        """Send chunk k to worker i."""
        self.conns[i].send(k)
        self.busy[i] = k

    def next_done(self) -> tuple[int, int, dict]:
        """(worker, chunk, its manifest record) of the next chunk finished; raises a worker's
        error, or WorkerDied."""
        from multiprocessing.connection import wait
        waiting = {self.conns[i]: i for i in self.busy}
        sentinels = {self.procs[i].sentinel: i for i in self.busy}
        ready = wait([*waiting, *sentinels])
        dead = None
        for r in sorted(ready, key=lambda r: r not in waiting):  # answers before deaths
            if r not in waiting:
                dead = sentinels[r]
                break
            try:
                status, payload = r.recv()
            except EOFError:  # it died while answering: its exit code says how
                dead = waiting[r]
                break
            i = waiting[r]
            k = self.busy.pop(i)
            if status == "error":
                raise payload
            return i, k, payload
        self.procs[dead].join(timeout=5)
        raise WorkerDied(self.procs[dead].exitcode)

    def kill(self) -> None:
        """End every worker now (Ctrl-C, a worker's failure): their unfinished chunks are rerun."""
        for p in self.procs:
            with contextlib.suppress(Exception):
                p.kill()
        self.close()

    def close(self) -> None:
        for c in self.conns:
            with contextlib.suppress(OSError):
                c.send(None)
            c.close()
        for p in self.procs:
            p.join(timeout=5)
        self.busy.clear()


def _worker_main(conn, spec, out: Path, parent_pid: int) -> None:
    _worker_init(parent_pid)
    while True:
        try:
            k = conn.recv()
        except EOFError:
            return
        if k is None:
            return
        _exit_if_orphaned(parent_pid)
        try:
            conn.send(("done", write_chunk(out, k, rows.run_chunk(spec, k), spec)))
        except BaseException as e:  # sent to the parent, which raises it
            conn.send(("error", _picklable(e)))


def _picklable(e: BaseException) -> BaseException:
    """The exception itself where it survives pickling, else a RuntimeError with its traceback."""
    try:
        pickle.loads(pickle.dumps(e))
        return e
    except Exception:
        import traceback
        return RuntimeError("in a worker process:\n" + "".join(traceback.format_exception(e)))


def run_local(spec, todo: list[int], workers: int, out: Path, finished, recorded) -> None:
    """The calling process is one of the workers: a thread of it runs chunks from the back
    of the queue while workers - 1 worker processes take them from the front, one at a
    time each, and write their own chunk files (`recorded(k, record)` is called for each, in
    this thread; `finished(k, df)` for this process's own).  A spawned worker needs about 1.5 s to import
    and load the compiled kernels; this way those seconds are not lost, and at the end
    nobody waits for a chunk queued behind another.

    On Ctrl-C the workers are killed at once, and this process finishes (and keeps) the chunk
    its thread is running before it stops."""
    queue = deque(todo)
    lock = threading.Lock()
    local_error: list = []
    stop = threading.Event()

    def take(front: bool):
        with lock:
            return (queue.popleft() if front else queue.pop()) if queue and not stop.is_set() else None

    def local():
        try:
            while (k := take(front=False)) is not None:
                df = rows.run_chunk(spec, k)
                with lock:
                    finished(k, df)  # also after Ctrl-C: a complete chunk is worth keeping
        except BaseException as e:  # re-raised in the calling thread
            local_error.append(e)

    pool = LocalPool(spec, out, workers - 1)  # forked before this module starts a thread
    th = threading.Thread(target=local, name="rheobatch-local-chunks")
    ok = False
    try:
        for i in range(workers - 1):
            if (k := take(front=True)) is not None:
                pool.give(i, k)
        th.start()
        while pool.busy:
            i, k, rec = pool.next_done()
            with lock:
                recorded(k, rec)
            if not local_error and (nk := take(front=True)) is not None:
                pool.give(i, nk)
        ok = True
    finally:
        stop.set()
        if ok:
            pool.close()
        else:
            pool.kill()
        # this thread's current chunk is finished, not abandoned: a thread left running in
        # native code while the interpreter exits aborts the process
        if th.is_alive():
            th.join()
    if local_error:
        raise local_error[0]


def _worker_init(parent_pid: int) -> None:
    """Workers die with the sweep process: the kernel sends SIGKILL when it dies (Linux
    prctl PR_SET_PDEATHSIG), and every task first checks that it is still alive (other
    systems, and a parent that died before prctl took effect).  Ctrl-C reaches the whole
    process group; only the parent acts on it (it kills the workers), so workers ignore it."""
    import signal
    import sys
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        import ctypes
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    _exit_if_orphaned(parent_pid)


def _exit_if_orphaned(parent_pid: int) -> None:
    if os.getppid() != parent_pid:
        os._exit(1)


def _start_method():
    """fork where it is safe, spawn otherwise.  A forked worker starts in milliseconds with
    the kernels loaded; a spawned one needs about 1.5 s (imports, numba's first cache
    load), which is a sixth of a 1,000-point sweep.  Forking is safe on Linux as long as no
    thread pool that the child would use exists yet: BLAS re-initialises after a fork, the
    workers run numba single-threaded (its parallel pool must not have started here), and
    the chunk threads of this module start only after the workers are forked."""
    import multiprocessing as mp
    import sys

    from ..forked import numba_pool_started
    if sys.platform == "linux" and not numba_pool_started():
        return mp.get_context("fork")
    return mp.get_context("spawn")


def _single_threaded_children():
    """Workers are the parallelism: each must use one thread for BLAS and numba, or two
    workers on two cores oversubscribe them (measured: 2 workers slower than 1).  Spawned
    children read these variables at import, so they are set around the pool's start."""
    return _env(**{k: "1" for k in THREAD_VARS})


def run_dask(spec, todo, scheduler, workers, finished, wait_s: float = 60.0) -> None:
    """Chunks on a dask cluster: the scheduler at `scheduler`, or a LocalCluster of `workers`
    processes.  The scheduler must answer within wait_s seconds, and a cluster left without
    workers for wait_s seconds stops the sweep (finished chunks are kept).  The cluster's
    processes ignore Ctrl-C: this process stops them, so no worker prints a traceback."""
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise InputError("--executor", "dask needs the optional extra: pip install 'rheobatch[dask]'") from None
    import logging
    # a Ctrl-C that lands in a wait inside dask makes its event loop thread log an error page
    # about the interrupted call; the line this sweep prints says what happened
    loop_log = logging.getLogger("tornado.application")
    level = loop_log.level
    loop_log.setLevel(logging.CRITICAL)
    cluster = None
    if scheduler:
        try:
            client = Client(scheduler, timeout=f"{wait_s}s")
        except (OSError, TimeoutError, ValueError) as e:
            reason = " ".join(str(e).split()) or type(e).__name__
            raise InputError("--scheduler", f"cannot reach the dask scheduler at {scheduler} within {wait_s:g} s "
                             f"({reason[:160]})") from None
    else:
        # the cluster's processes inherit both: Ctrl-C is this process's to act on, and a
        # stopped sweep's workers would log each cancelled task
        with _ignoring_ctrl_c(), _env(DASK_LOGGING__DISTRIBUTED="error"):
            cluster = LocalCluster(n_workers=max(1, workers), threads_per_worker=1, processes=True,
                                   dashboard_address=None)
        client = Client(cluster)
    try:
        futs = {client.submit(rows.run_chunk, spec, k, key=f"chunk-{spec.digest}-{k}", pure=False): k for k in todo}
        no_worker_since, checked = None, time.monotonic()
        while futs:
            # polled here, not waited for in dask's event loop: a Ctrl-C then lands in this
            # loop, not in a callback of the loop (which logs it as an error)
            done = [f for f in futs if f.done()]
            for f in done:
                finished(futs.pop(f), f.result())
            if done:
                no_worker_since = None
                continue
            time.sleep(0.02)
            if time.monotonic() - checked < 1.0:
                continue
            checked = time.monotonic()
            if client.scheduler_info(n_workers=-1).get("workers"):
                no_worker_since = None
            elif no_worker_since is None:
                no_worker_since = checked
            elif checked - no_worker_since >= wait_s:
                raise SimulationError(f"--scheduler: no dask worker for {wait_s:g} s; finished chunks are kept; "
                                      "rerun to resume")
    except BaseException:
        _quiet_dask()
        raise
    else:
        loop_log.setLevel(level)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


@contextlib.contextmanager
def _ignoring_ctrl_c():
    import signal
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


@contextlib.contextmanager
def _env(**values):
    old = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _quiet_dask() -> None:
    """A stopped sweep's cluster goes down without a page of log lines."""
    import logging
    for name in ("distributed", "tornado", "asyncio"):
        logging.getLogger(name).setLevel(logging.CRITICAL)
