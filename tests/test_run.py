"""run(plan, materials): batches equal single runs, the thread count does not change results,
every set passes the same checks, and layered bodies batch too."""
import numpy as np
import pytest

import rheobatch as rb
from rheobatch.batch import simulate_batch
from rheobatch.simulate import simulate

from .conftest import small_scene

LAYERED = {"layers": [{"y_top": 0.02, "E": 150.0, "c1": 100.0}, {"y_top": 0.04, "c2": 900.0, "poisson": 0.3}]}


@pytest.mark.kernels
def test_batch_equals_single_runs_bitwise():
    sc = small_scene()
    params = [dict(E=300.0, c1=200.0, c2=500.0, poisson=0.35), dict(E=80.0, c1=20.0, c2=900.0, poisson=0.2),
              dict(E=300.0, c1=200.0, c2=500.0, poisson=0.45, density=10.0)]
    res = simulate_batch(sc, params)
    assert res.ok.all() and res.method == "semi-implicit"
    for i, p in enumerate(params):
        single = simulate(sc.replace(material=p), loop="numba")
        np.testing.assert_array_equal(res.forces[i], single.forces)
        np.testing.assert_array_equal(res.u_final[i], single.u_final)
        np.testing.assert_array_equal(res.times, single.times)


@pytest.mark.kernels
def test_batch_thread_count_does_not_change_results():
    sc = rb.preset("paper-case-2").replace(integrator={"dt": 0.5})
    params = [dict(E=300.0 * (1 + 0.1 * k), c1=200.0) for k in range(4)]
    a = simulate_batch(sc, params, threads=1)
    b = simulate_batch(sc, params, threads=2)
    np.testing.assert_array_equal(a.forces, b.forces)


def test_batch_quasi_static_matches_closed_form():
    sc = small_scene(effects={"inertia": False})
    res = simulate_batch(sc, [dict(E=50.0, c2=800.0)])
    cf = simulate(sc.replace(material=dict(E=50.0, c2=800.0)), "closed-form")
    pk = res.times <= 14.0
    np.testing.assert_allclose(res.forces[0][pk], cf.forces[pk], rtol=0, atol=1e-10 * np.abs(cf.forces).max())


@pytest.mark.kernels
def test_sparse_and_layered_batches_agree_with_single_runs_on_any_thread_count():
    for sc in (small_scene(integrator={"solver": "sparse"}), small_scene(material=LAYERED)):
        params = [dict(E=300.0, c1=200.0), dict(E=80.0, c1=20.0, poisson=0.2), dict(E=120.0, c1=200.0)]
        a = simulate_batch(sc, params, threads=1)
        b = simulate_batch(sc, params, threads=2)
        assert a.ok.all()
        np.testing.assert_array_equal(a.forces, b.forces)
        np.testing.assert_array_equal(a.u_final, b.u_final)
        for i, p in enumerate(params):
            np.testing.assert_array_equal(a.forces[i], simulate(sc.replace(material=p)).forces)


@pytest.mark.kernels
def test_batches_and_single_runs_share_the_inversion_check():
    """A Kelvin-Voigt push deep enough to fold an element fails in both (it used to pass in
    batches, which checked only the last state)."""
    from rheobatch.errors import SimulationError
    sc = rb.preset("paper-case-1").replace(effects={"plastic_flow": False}, protocol={"depth": 0.039},
                                           integrator={"dt": 0.5})
    with pytest.raises(SimulationError, match=r"^element \d+ inverted at t = "):
        simulate(sc)
    res = simulate_batch(sc, [dict(E=8.0)])
    assert not res.ok[0] and res.errors[0].startswith("element ")


@pytest.mark.kernels
def test_a_material_that_overflows_fails_alone_in_a_batch_and_raises_alone():
    """Issue 20: E = c1 = 1e308 overflows the step coefficients; every solver used to fail its own
    way (a RuntimeError from the modal solver, LinAlgError in the closed form)."""
    from rheobatch.errors import SimulationError
    sc = small_scene()
    bad = dict(E=1e308, c1=1e308)
    res = simulate_batch(sc, [dict(E=300.0), bad])
    assert res.ok.tolist() == [True, False] and res.errors[1].startswith("material values out of range: three-element "
                                                                          "E = 1e+308, c1 = 1e+308")
    np.testing.assert_array_equal(res.forces[0], simulate(sc.replace(material=dict(E=300.0))).forces)
    assert not res.forces[1].any() and res.solver == "modal"
    for method in ("closed-form", "semi-implicit", "quasi-static", "explicit", "reference"):
        with pytest.raises(SimulationError, match=r"^material values out of range: "):
            simulate(sc.replace(material=bad), method)


@pytest.mark.procs
def test_one_thread_batches_leave_numba_pool_unstarted():
    """Sweep workers are forked only while numba's thread pool has not started; a batch must
    not start it (checked in a fresh interpreter)."""
    import subprocess
    import sys
    code = ("import numba.np.ufunc.parallel as p; from rheobatch.batch import simulate_batch; "
            "from tests.conftest import small_scene; "
            "simulate_batch(small_scene(), [dict(E=300.0), dict(E=200.0)], threads=2); print(p._is_initialized)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


def _blas_threads(per_thread: bool) -> set:
    """The thread counts, as this thread sees them, of the loaded BLAS libraries whose limit is
    process-wide (OpenBLAS) or per thread (MKL)."""
    from rheobatch import _cache
    return {lib.get_num_threads() for lib in _cache._blas(per_thread)}


def test_blas_limit_is_shared_by_nested_and_concurrent_contexts():
    """_cache.one_blas_thread: contexts inside a run cost nothing, and a process-wide limit is
    lifted only when the last context (in any thread) exits."""
    import threading

    from rheobatch import _cache

    before = _blas_threads(False)
    inside, release = threading.Event(), threading.Event()

    def other():
        with _cache.one_blas_thread():
            inside.set()
            release.wait(10)

    t = threading.Thread(target=other)
    with _cache.one_blas_thread():
        with _cache.one_blas_thread():
            assert _blas_threads(False) == {1} and _cache._DEPTH == 2
        t.start()
        inside.wait(10)
    assert _blas_threads(False) == {1} and _cache._DEPTH == 1  # the other thread is still inside
    release.set()
    t.join()
    assert _blas_threads(False) == before and _cache._DEPTH == 0


def test_blas_limit_applies_in_a_worker_thread_after_the_main_thread_set_one():
    """threadpoolctl lets only its "controlling" thread change OpenBLAS's process-wide pool:
    once the main thread had set and restored a limit, a worker thread's context (the sweep's
    local chunk thread, a user's thread pool) was silently ignored and its BLAS ran threaded;
    and the restore of the last context out, in a worker thread, was dropped (BLAS stayed on
    one thread)."""
    import threading

    from rheobatch import _cache

    before = _blas_threads(False)
    with _cache.one_blas_thread():
        pass
    seen = []

    def worker():
        with _cache.one_blas_thread():
            seen.append(_blas_threads(False))
        seen.append(_blas_threads(False))

    t = threading.Thread(target=worker)
    t.start()
    t.join()
    assert seen == [{1}, before] and _blas_threads(False) == before


def test_a_per_thread_blas_is_limited_in_each_thread_that_enters():
    """MKL (PARDISO's) keeps its thread count per calling thread: a limit set by the main
    thread's context did not reach a worker thread's BLAS, and a worker's restore did not
    restore the main thread's (which then stayed on one thread)."""
    import threading

    from rheobatch import _cache
    from rheobatch.solvers import pardiso
    if not pardiso.available():
        pytest.skip("MKL is not installed (the pardiso extra)")
    if not _cache._blas(per_thread=True):
        pytest.skip("no BLAS with a per-thread limit is loaded")
    before = _blas_threads(True)
    inside, release, seen = threading.Event(), threading.Event(), []

    def other():
        seen.append(_blas_threads(True))
        with _cache.one_blas_thread():
            seen.append(_blas_threads(True))
            inside.set()
            release.wait(10)
        seen.append(_blas_threads(True))

    t = threading.Thread(target=other)
    with _cache.one_blas_thread():
        assert _blas_threads(True) == {1}
        t.start()
        inside.wait(10)
    assert _blas_threads(True) == before  # this thread's last context is out; the other's is in
    release.set()
    t.join()
    assert seen == [before, {1}, before] and _blas_threads(True) == before
