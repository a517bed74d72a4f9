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
