"""Results: the support's normal force under its names (the old ones deprecated), and run.json's
record, where a solver's extra never collides with a field of the result."""
import numpy as np
import pytest

from rheobatch.simulate import simulate

from .conftest import small_scene


def test_normal_force_and_support_nodes_and_their_deprecated_names():
    sc = small_scene(effects={"inertia": False}, boundary={"support": "top", "plate": "bottom"})
    r = simulate(sc, "closed-form")
    assert r.direction == 1 and r.normal.max() > 0  # compression is positive whichever way the plate moves
    np.testing.assert_array_equal(r.normal, -r.forces[:, :, r.axis])
    np.testing.assert_array_equal(r.total_normal, r.normal.sum(axis=1))
    np.testing.assert_array_equal(r.total_fy, r.total_normal)
    np.testing.assert_array_equal(r.support_nodes, sc.boundary.support)
    with pytest.warns(DeprecationWarning, match=r"^fy is deprecated .*; use normal$"):
        np.testing.assert_array_equal(r.fy, r.normal)
    with pytest.warns(DeprecationWarning, match=r"^bottom_nodes is deprecated .*; use support_nodes$"):
        np.testing.assert_array_equal(r.bottom_nodes, r.support_nodes)


def test_meta_keeps_the_solvers_record_without_colliding_with_the_results_fields():
    r = simulate(small_scene(), "closed-form")
    r.extra = dict(r.extra, dt_crit=1.0, solver="not this", mine=3)
    m = r.meta()
    assert m["solver"] == r.solver and m["dt_crit"] is None and m["mine"] == 3
    assert list(m)[:3] == ["method", "solver", "effects"]


@pytest.mark.kernels
def test_the_main_paths_use_no_deprecated_name(tmp_path, capsys, case2_dir):
    """rheobatch's own code reads the normal force and support nodes by their new names: the
    library runs, a batch, the closed-form estimate, a fit, a sweep's rows and the command
    line raise no DeprecationWarning when it is an error."""
    import warnings

    import rheobatch as rb
    from rheobatch.sweep import rows, spec_from_dict

    from .cli_helpers import run_cli
    sc = small_scene()
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        for method in ("closed-form", "semi-implicit", "quasi-static"):
            r = rb.simulate(sc, method)
        rb.simulate_batch(sc, [dict(E=300.0), dict(E=200.0)])
        rb.estimate(sc, r)
        rb.fit(sc, rb.Measurements.from_result(r), rb.FitOptions(fix={"c1": 200.0, "c2": 500.0}))
        spec = spec_from_dict({"study": {"name": "w", "seed": 1, "chunk": 1}, "base": {"preset": "paper-case-2"},
                               "grid": {"mode": "product", "axes": {"E": [300.0]}}})
        assert rows.run_chunk(spec, 0).status.tolist() == ["ok"]
        assert run_cli(capsys, "simulate", "--preset", "paper-case-2", "--integrator", "closed-form",
                       "--out", tmp_path / "o")[0] == 0
        assert run_cli(capsys, "identify", case2_dir)[0] == 0


@pytest.mark.kernels
@pytest.mark.parametrize("loop, dt", [("numba", 0.05), ("numpy", 0.05), ("numba", "auto")])
def test_a_deferred_history_is_the_eager_one_bit_for_bit_formed_once(monkeypatch, loop, dt):
    """A modal run keeps its history as modal records until it is read; then it is formed once,
    with the bits of the eager product (the modal solver told not to defer: solvers.base)."""
    from rheobatch.result import Deferred
    from rheobatch.solvers import modal
    sc = small_scene(integrator={"dt": dt})
    lazy = simulate(sc, loop=loop)
    assert isinstance(lazy.__dict__["displacements"], Deferred)  # not formed by the run
    monkeypatch.setattr(modal, "DEFERS_HISTORY", False)
    eager = simulate(sc, loop=loop)
    assert isinstance(eager.__dict__["displacements"], np.ndarray)
    np.testing.assert_array_equal(lazy.forces, eager.forces)
    np.testing.assert_array_equal(lazy.u_final, eager.u_final)
    u = lazy.displacements
    np.testing.assert_array_equal(u, eager.displacements)
    assert lazy.displacements is u and isinstance(lazy.__dict__["displacements"], np.ndarray)  # formed once
    np.testing.assert_array_equal(u[-1], lazy.u_final)


@pytest.mark.kernels
def test_results_with_a_deferred_history_pickle_and_copy_as_plain_arrays():
    import copy
    import pickle

    from rheobatch.batch import simulate_batch
    from rheobatch.result import Deferred
    sc = small_scene()
    r = simulate(sc)
    shallow = copy.copy(r)
    assert isinstance(shallow.__dict__["displacements"], Deferred)
    deep = copy.deepcopy(r)
    back = pickle.loads(pickle.dumps(r))
    for other in (deep, back):
        assert isinstance(other.__dict__["displacements"], np.ndarray)
        np.testing.assert_array_equal(other.displacements, r.displacements)
    assert shallow.displacements is r.displacements  # one formed array for both
    b = simulate_batch(sc, [dict(E=300.0), dict(E=250.0, poisson=0.3)], store_u=True)
    one = b.single(1)  # deferred alone: the batch's history is not formed for it
    assert isinstance(one.__dict__["displacements"], Deferred) and isinstance(b.__dict__["displacements"], Deferred)
    np.testing.assert_array_equal(one.displacements, b.displacements[1])
    assert b.single(0).displacements.base is not None  # the formed batch's view, as before
    np.testing.assert_array_equal(b.single(0).displacements, simulate(sc).displacements)
