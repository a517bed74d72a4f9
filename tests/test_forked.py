"""rheobatch.forked: a batch's sets in forked processes give the serial numbers bit for bit
(shared and per-set Poisson ratios), write into the parent's arrays, and raise a worker's
exception as it was (the lowest failing set's)."""
import numpy as np
import pytest

from rheobatch import forked
from rheobatch.batch import simulate_batch
from rheobatch.errors import InputError
from rheobatch.solvers import modal

from .conftest import small_scene

PARAMS = [dict(E=300.0 * (1 + 0.1 * k), c1=200.0 + 10 * k) for k in range(5)]


@pytest.fixture
def always_fork(monkeypatch):
    """Fork for any batch of two or more sets, whatever ran in this process before."""
    monkeypatch.setattr(forked, "MIN_SETS", 2)
    monkeypatch.setattr(forked, "MIN_WORK_S", 0.0)
    monkeypatch.setattr(forked, "numba_pool_started", lambda: False)
    # a Dask test earlier in this worker leaves distributed's IO loop and tqdm's monitor
    # threads running (idle): the one-thread rule would then keep every batch on threads
    monkeypatch.setattr(forked.threading, "active_count", lambda: 1)


@pytest.mark.procs
@pytest.mark.parametrize("shared", [True, False])
def test_forked_sets_equal_serial_ones(always_fork, shared):
    # per-set ratios: the worker builds the bases of 0.3 itself, this process those of 0.4
    params = [dict(p, poisson=0.35 if shared else (0.3 if k % 2 else 0.4)) for k, p in enumerate(PARAMS)]
    sc = small_scene()
    a = simulate_batch(sc, params, threads=1, store_u=True)
    assert forked.usable("modal", len(params), 2)
    b = simulate_batch(sc, params, threads=2, store_u=True)  # sets 1 and 3 in the worker
    assert a.ok.all() and b.ok.all() and b.solver == "modal"
    np.testing.assert_array_equal(a.forces, b.forces)
    np.testing.assert_array_equal(a.displacements, b.displacements)
    assert a.steps == b.steps and [e["modes"] for e in a.extra] == [e["modes"] for e in b.extra]


@pytest.mark.procs
def test_a_worker_exception_is_raised_as_it_was(always_fork, monkeypatch):
    run_set = modal.run_set

    def failing(plan, material, out):
        if material.regions[0].branches[0].get("E") > 380.0:  # sets 3 and 5 (the worker), 4 (here)
            raise InputError("material.E", f"refused {material.regions[0].branches[0].get('E'):g}")
        return run_set(plan, material, out)
    monkeypatch.setattr(modal, "run_set", failing)
    with pytest.raises(InputError, match=r"^material.E: refused 390$") as e:
        simulate_batch(small_scene(), PARAMS + [dict(E=900.0)], threads=2)
    assert e.value.field == "material.E"


@pytest.mark.procs
def test_rows_come_by_the_pipe_where_the_kernel_refuses_a_write_into_the_parent(always_fork, monkeypatch):
    """process_vm_writev can be refused (ptrace rules, seccomp): the worker then sends its rows
    by the pipe, and the batch is the same."""
    params = [dict(p, poisson=0.35) for p in PARAMS]
    sc = small_scene()
    a = simulate_batch(sc, params, threads=1, store_u=True)
    monkeypatch.setattr(forked._Push, "_libc", staticmethod(lambda: None))
    b = simulate_batch(sc, params, threads=2, store_u=True)
    np.testing.assert_array_equal(a.forces, b.forces)
    np.testing.assert_array_equal(a.u_final, b.u_final)
    np.testing.assert_array_equal(a.displacements, b.displacements)


def test_outputs_of_a_forked_batch_are_fresh_zeroed_writable_memory():
    a = forked.zeros((3, 2**20 // 8))  # 3 MB: past the 2 MB page
    assert a.shape == (3, 2**20 // 8) and a.dtype == np.float64 and a.flags.c_contiguous and a.flags.writeable
    assert a.ctypes.data % forked.HUGE == 0 and not a.any()
    a[1] = 2.0
    assert a.sum() == 2.0 * a.shape[1]
    assert forked.zeros((2, 3)).base is None  # small outputs: np.zeros


@pytest.mark.procs
def test_a_forked_batch_leaves_no_new_blas_threads_spinning(always_fork):
    """A fork shuts OpenBLAS's pool down and restoring the thread count re-creates it, whose
    new threads spin ~0.1 s (it slowed the next batch): the new pool is shut down again, and
    the thread counts are those before the batch."""
    import os

    from threadpoolctl import threadpool_info
    counts = [i["num_threads"] for i in threadpool_info()]
    simulate_batch(small_scene(), PARAMS, threads=2)  # OpenBLAS's pool in use before the fork
    before = set(os.listdir("/proc/self/task"))
    simulate_batch(small_scene(), PARAMS, threads=2)
    assert set(os.listdir("/proc/self/task")) - before == set()
    assert [i["num_threads"] for i in threadpool_info()] == counts
