"""Solvers against the closed form, the reference integrator and each other."""
import numpy as np
import pytest

import rheobatch as rb
from rheobatch.errors import SimulationError
from rheobatch.plan import prepare
from rheobatch.simulate import simulate
from rheobatch.solvers import explicit
from rheobatch.solvers.base import SetOutput

from . import speed_golden
from .conftest import rel_err, small_scene


@pytest.fixture(scope="module")
def speed_base():
    return np.load(speed_golden.FILE)


def critical_step(sc):
    return explicit.critical_step(prepare(sc, "explicit"), sc.material)


def run_explicit(sc, dt_crit):
    plan = prepare(sc, "explicit")
    out = SetOutput.for_plan(plan)
    explicit.run_set(plan, sc.material, out, dt_crit=dt_crit)
    return out.forces

LAYERED = {"layers": [{"y_top": 0.02, "E": 150.0, "c1": 100.0}, {"y_top": 0.04, "c2": 900.0, "poisson": 0.3}]}


@pytest.mark.kernels
@pytest.mark.parametrize("case", ["paper-case-1", "paper-case-2"])
@pytest.mark.parametrize("dt", [0.1, 1.0])
def test_quasi_static_matches_closed_form(case, dt):
    """For a uniform body the quasi-static scheme is exact (the strain is linear in time within
    a phase), so it must match the closed form at round-off for any step."""
    sc = rb.preset(case).replace(effects={"inertia": False}, integrator={"dt": dt})
    cf = simulate(sc, "closed-form")
    qs = simulate(sc, "quasi-static")
    assert cf.method == "closed-form" and qs.method == "quasi-static"
    np.testing.assert_array_equal(cf.times, qs.times)
    pk = qs.times <= sc.protocol.t_push + sc.protocol.t_keep
    assert rel_err(qs.total_fy[pk], cf.total_fy[pk]) < 1e-10
    assert rel_err(qs.forces[pk], cf.forces[pk]) < 1e-10
    assert rel_err(qs.displacements, cf.displacements) < 1e-10
    # in release the displacement relaxes exponentially (not linearly), so the step is no
    # longer exact there; the bottom force stays zero to 1e-9 of the peak
    assert np.max(np.abs(qs.total_fy[~pk])) < 1e-9 * np.max(np.abs(cf.total_fy))


def test_closed_form_matches_reference_quasi_static():
    sc = small_scene(effects={"inertia": False})
    cf = simulate(sc)
    assert cf.method == "closed-form"  # auto picks it for uniform quasi-static scenes
    ref = simulate(sc.replace(integrator={"rtol": 1e-11}), "reference")
    assert rel_err(cf.total_fy, ref.total_fy) < 1e-9
    assert rel_err(cf.displacements, ref.displacements) < 1e-9


@pytest.mark.kernels
@pytest.mark.parametrize("case", ["paper-case-1", "paper-case-2"])
def test_semi_implicit_light_inertia_matches_closed_form(case):
    sc = rb.preset(case).replace(material={"density": 1.0}, integrator={"dt": 0.1})
    si = simulate(sc)
    assert si.method == "semi-implicit"
    cf = simulate(sc, "closed-form")
    assert rel_err(si.total_fy, cf.total_fy) < 1e-4


@pytest.mark.kernels
@pytest.mark.parametrize("case", ["paper-case-1", "paper-case-2"])
def test_paper_cases_default_integrator_matches_reference(case, paper_refs):
    sc = rb.preset(case)
    res = simulate(sc)
    assert res.method == "semi-implicit" and res.effects["inertia"]
    ref = paper_refs[case]
    np.testing.assert_allclose(res.times, ref.times, rtol=0, atol=1e-9)
    assert rel_err(res.total_fy, ref.total_fy) < 1e-4


@pytest.fixture(scope="module")
def dense_reference():
    """The reference run (Radau, rtol 1e-10) of the heavy small body, stored in tests/data
    (tests.golden; test_golden regenerates it in the slow tier): its steps do not depend on
    integrator.dt."""
    from types import SimpleNamespace

    from .golden import load_dense_reference
    d = load_dense_reference()
    return SimpleNamespace(times=d["t"], total_fy=d["total_fy"])


@pytest.mark.kernels
def test_explicit_matches_reference_where_affordable(dense_reference):
    sc = small_scene(material={"density": 1e5}, integrator={"dt": 0.01})
    ex = simulate(sc, "explicit")
    assert ex.method == "explicit"
    ref = dense_reference
    assert rel_err(ex.total_fy, ref.total_fy) < 1e-3


@pytest.mark.kernels
def test_explicit_substeps_below_its_limit_and_refuses_over_max_steps():
    sc = small_scene(material={"density": 1e5}, integrator={"dt": 1.0})
    dtc = critical_step(sc)
    ex = simulate(sc, "explicit")
    assert max(ex.dt) <= 0.9 * dtc * (1 + 1e-12)
    assert np.all(np.isfinite(ex.forces))
    with pytest.raises(SimulationError, match=r"critical step .* over integrator.max_steps = 100;"):
        simulate(sc.replace(integrator={"max_steps": 100}), "explicit")


@pytest.mark.kernels
def test_explicit_critical_step_is_sharp():
    """Above the computed limit the scheme does blow up (so the limit is not just conservative)."""
    sc = small_scene(material={"density": 1e5}, protocol={"t_push": 2.0, "t_keep": 2.0},
                     effects={"release": False}, output={"dt": 1.0})
    dtc = critical_step(sc)
    stable = run_explicit(sc.replace(integrator={"dt": 0.99 * dtc}), dt_crit=0.99 * dtc / 0.9)
    blown = run_explicit(sc.replace(integrator={"dt": 1.5 * dtc}), dt_crit=1.5 * dtc / 0.9)
    peak = np.abs(stable[:, 1::3].sum(axis=1)).max()
    assert np.all(np.isfinite(stable)) and peak < 1.0
    assert not np.all(np.isfinite(blown)) or np.abs(blown[:, 1::3].sum(axis=1)).max() > 1e6 * peak


def _order(errs, ratio=2.0):
    return np.log(errs[-2] / errs[-1]) / np.log(ratio)


@pytest.mark.stats
def test_convergence_orders():
    """Observed orders from three steps on a layered (non-proportional) quasi-static body."""
    sc = small_scene(effects={"inertia": False}, material=LAYERED)
    ref = simulate(sc.replace(integrator={"rtol": 1e-11}), "reference")
    orders = {}
    for iv in ("exact", "backward-euler"):
        errs = [rel_err(simulate(sc.replace(integrator={"dt": dt, "iv_update": iv}), "quasi-static").total_fy,
                        ref.total_fy) for dt in (0.2, 0.1, 0.05)]
        orders[iv] = _order(errs)
    assert 1.8 < orders["exact"] < 2.6, orders
    assert 0.8 < orders["backward-euler"] < 1.3, orders


@pytest.mark.stats
def test_semi_implicit_and_explicit_orders_with_inertia(dense_reference):
    """With inertia the implicit velocity step is backward Euler in the momentum: first order;
    symplectic Euler is first order too."""
    sc = small_scene(material={"density": 1e5})
    ref = dense_reference
    errs = [rel_err(simulate(sc.replace(integrator={"dt": dt}), "semi-implicit").total_fy, ref.total_fy)
            for dt in (0.02, 0.01, 0.005)]
    assert 0.8 < _order(errs) < 1.3
    dtc = critical_step(sc)
    errs = [rel_err(simulate(sc.replace(integrator={"dt": f * dtc}), "explicit").total_fy, ref.total_fy)
            for f in (0.4, 0.2, 0.1)]
    assert 0.8 < _order(errs) < 1.3


@pytest.mark.kernels
def test_effects_off_equal_negligible_effects():
    base = small_scene(effects={"inertia": False})
    a = simulate(base.replace(effects={"plastic_flow": False}), "quasi-static")
    b = simulate(base.replace(material={"c2": 1e12}), "quasi-static")
    assert rel_err(a.total_fy, b.total_fy) < 1e-7
    a = simulate(base.replace(effects={"voigt_viscosity": False}), "quasi-static")
    b = simulate(base.replace(material={"c1": 1e-9}), "quasi-static")
    assert rel_err(a.total_fy, b.total_fy) < 1e-7 and rel_err(a.u_final, b.u_final) < 1e-7
    dyn = small_scene(material={"density": 1e-6})
    a = simulate(dyn, "semi-implicit")
    b = simulate(dyn, "quasi-static")
    assert not b.effects["inertia"]
    assert rel_err(a.total_fy, b.total_fy) < 1e-7
    a = simulate(base.replace(effects={"release": False}))
    b = simulate(base)
    n = len(a.times)
    assert len(b.times) > n and not any(p["name"] == "release" for p in a.phases)
    assert rel_err(a.total_fy, b.total_fy[:n]) < 1e-12


@pytest.mark.kernels
def test_switched_off_effects_allocate_no_state(monkeypatch):
    """Kelvin-Voigt runs carry no internal variables; quasi-static runs no mass."""
    from rheobatch import plan as plan_mod
    from rheobatch.solvers import common
    sc = small_scene(effects={"inertia": False, "plastic_flow": False})
    p = plan_mod.prepare(sc, "quasi-static")
    st = common.state(p, sc.material)
    assert st.thD.shape == (sc.mesh.n_elem, 0) and st.epD.shape == (sc.mesh.n_elem, 0, 6)
    full = plan_mod.prepare(small_scene(), "semi-implicit")
    assert common.state(full, full.scene.material).thD.shape == (sc.mesh.n_elem, 1)

    def no_mass(*a, **k):
        raise AssertionError("a quasi-static run built a mass matrix")
    monkeypatch.setattr(common, "lumped_mass", no_mass)
    res = simulate(sc, "quasi-static")
    assert res.effects == {**res.effects, "plastic_flow": False, "inertia": False}
    # closed form of the Kelvin-Voigt body: F = (d + (c1/E) d') K phi
    cf = simulate(sc, "closed-form")
    pk = res.times <= sc.protocol.t_push + sc.protocol.t_keep
    assert rel_err(res.total_fy[pk], cf.total_fy[pk]) < 1e-10
    # release: the body is stress free; the first step after the jump carries an O(dt) rate
    # error of the trapezoidal Kelvin-Voigt step (measured 6.6e-4 of the peak at dt = 0.05 s)
    assert np.max(np.abs(res.total_fy[~pk])) < 1e-3 * np.max(np.abs(cf.total_fy))


@pytest.mark.kernels
def test_plane_strain_equals_slab_with_z_held():
    base = rb.preset("paper-case-2").to_dict()
    h = 0.01
    s2 = rb.from_dict({**base, "mesh": {"dim": 2, "nodes": [5, 5], "spacing": [h, h], "thickness": h},
                       "effects": {"inertia": False}})
    s3 = rb.from_dict({**base, "mesh": {"dim": 3, "nodes": [5, 5, 2], "spacing": [h, h, h], "hold_z": True},
                       "effects": {"inertia": False}})
    r2, r3 = simulate(s2), simulate(s3)
    # same body, different simplex splits: equal to discretisation error (measured 1.1e-3 here,
    # 2.2e-4 at 17 x 17 nodes)
    assert abs(r2.total_fy.max() / r3.total_fy.max() - 1) < 2e-3
    # and each 2D integrator agrees with the 2D closed form
    qs2 = simulate(s2, "quasi-static")
    assert rel_err(qs2.total_fy, r2.total_fy) < 1e-10


@pytest.mark.kernels
def test_layers_with_equal_parameters_equal_uniform_body():
    sc = small_scene(effects={"inertia": False})
    lay = sc.replace(material={"layers": [{"y_top": 0.02}, {"y_top": 0.04}]})
    a, b = simulate(sc, "quasi-static"), simulate(lay, "quasi-static")
    np.testing.assert_allclose(a.forces, b.forces, rtol=0, atol=1e-14 * np.abs(a.forces).max())


@pytest.mark.kernels
def test_layered_semi_implicit_matches_reference():
    sc = small_scene(material=LAYERED)
    ref = simulate(sc.replace(integrator={"rtol": 1e-6}), "reference")  # 1e-6 suffices for a 2e-3 check
    si = simulate(sc.replace(integrator={"dt": 0.02}))
    assert rel_err(si.total_fy, ref.total_fy) < 2e-3


@pytest.mark.kernels
def test_lagrange_constraints_converge_to_exact():
    sc = small_scene()
    exact = simulate(sc)
    errs = [rel_err(simulate(sc.replace(effects={"constraints": "lagrange", "omega": om})).total_fy,
                    exact.total_fy) for om in (10.0, 100.0, 1000.0)]
    assert errs[0] > errs[1] > errs[2]
    assert errs[2] < 1e-6


@pytest.mark.kernels
@pytest.mark.parametrize("case", ["paper-case-1", "paper-case-2"])
def test_paper_cases_at_the_output_step_match_reference(case, paper_refs):
    """dt = output dt (0.5 s): the graded start (fine steps over 6 c1/E) keeps the first
    samples after each phase start accurate; without it case 1 was 5.8e-4 off there."""
    res = simulate(rb.preset(case).replace(integrator={"dt": 0.5}))
    assert rel_err(res.total_fy, paper_refs[case].total_fy) < 1e-5


def test_closed_form_pattern_is_cached_per_poisson_ratio_and_backends_agree():
    from rheobatch.solvers import closed_form, sparse
    sc = small_scene(effects={"inertia": False})
    plan = prepare(sc)
    phi = closed_form.unit_pattern(plan, 0.35)[0]
    # the pattern depends on the mesh, the boundary conditions and the Poisson ratio only
    assert closed_form.unit_pattern(prepare(sc.replace(material={"E": 3.0, "c2": 9.0})), 0.35)[0] is phi
    assert closed_form.unit_pattern(plan, 0.2)[0] is not phi
    # the LDL^T solve against SuperLU on the same free system
    fs = sparse.free_system(plan, 0)
    from rheobatch.models import lame
    lf, mf = lame(1.0, 0.35)
    A = fs.csr(fs.data(np.array([[lf, mf]]), None))
    b = np.random.default_rng(0).normal(size=fs.n)
    x = np.empty(fs.n)
    sparse._LibraryFactor(A, "superlu", "test").solve(b, x)
    Li, Lx, Dinv = sparse.ldl_factor(fs, A.data, "test")
    from rheobatch.kernels import ldl
    y = np.empty(fs.n)
    ldl._solve(fs.ldl.Lp, Li, Lx, Dinv, fs.ldl.perm, b, y, np.empty(fs.n))
    assert rel_err(y, x) < 1e-12


SLOW_BASE = {"bias0-modal-auto", "small-layers-auto-ldl"}  # tens of thousands of steps


@pytest.mark.kernels
@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n in SLOW_BASE else n
                                  for n in speed_golden.cases()])
def test_faster_paths_reproduce_the_code_before_them(name, speed_base):
    """Issue 24: every time-stepping path (modal numba loop, sparse LDL^T, PARDISO and SuperLU
    loops), model kind and dt setting gives the forces and displacements of the code before the
    speed work (commit 519a917, tests/speed_golden.py) to 1e-12 of the peak, at the same steps."""
    r = speed_golden.run_case(name)
    old = lambda k: speed_base[f"{name}/{k}"]  # noqa: E731
    assert r.steps == int(old("steps"))
    np.testing.assert_array_equal(r.times, old("t"))
    f = r.forces[::speed_golden.STRIDE]
    assert np.abs(f - old("f")).max() <= 1e-12 * np.abs(old("f")).max()
    assert np.abs(r.u_final - old("u")).max() <= 1e-12 * np.abs(old("u")).max()
    if f"{name}/disp" in speed_base:
        d = r.displacements[::speed_golden.DISP_STRIDE]
        assert np.abs(d - old("disp")).max() <= 1e-12 * np.abs(old("disp")).max()


def _library_run(sc, backend, monkeypatch, **cfg):
    from rheobatch import config
    from rheobatch.solvers import pardiso
    monkeypatch.setattr(config, "LDL_MAX_FREE", -1)
    if backend == "superlu":
        monkeypatch.setattr(pardiso, "available", lambda: False)
        monkeypatch.setattr(config, "LDL_MAX_FREE_WITHOUT_PARDISO", -1)
    for k, v in cfg.items():
        monkeypatch.setattr(config, k, v)
    return simulate(sc)


@pytest.mark.kernels
@pytest.mark.parametrize("backend", ["pardiso", "superlu"])
def test_factors_that_do_not_fit_run_in_stretches_with_the_same_bits(backend, monkeypatch):
    """A memory budget below one factor: each segment is its own stretch of the compiled loop,
    factors are dropped and made again when needed; the numbers are those of one call."""
    sc = small_scene(integrator={"dt": "auto", "solver": "sparse"})
    one = _library_run(sc, backend, monkeypatch)
    many = _library_run(sc, backend, monkeypatch, MAX_FACTOR_BYTES=1)
    assert one.solver == many.solver == f"sparse ({backend})"
    assert many.extra["factorizations"] > one.extra["factorizations"]
    np.testing.assert_array_equal(one.forces, many.forces)
    np.testing.assert_array_equal(one.u_final, many.u_final)


@pytest.mark.kernels
def test_pardiso_with_the_nested_dissection_ordering_equals_its_metis_run_and_the_ldl(monkeypatch):
    """PARDISO factors with solvers.ordering's nested dissection (config.PARDISO_OWN_ORDERING)
    or with its own METIS: the same forces to 1e-12, and those of the numba LDL^T; the
    ordering PARDISO was given is a permutation of the block."""
    from rheobatch import config
    from rheobatch.solvers import sparse
    sc = small_scene(integrator={"dt": 0.5, "solver": "sparse"})
    own = _library_run(sc, "pardiso", monkeypatch, PARDISO_OWN_ORDERING=1)
    metis = _library_run(sc, "pardiso", monkeypatch, PARDISO_OWN_ORDERING=2**62)
    monkeypatch.undo()
    ldl = simulate(sc)
    assert own.solver == metis.solver == "sparse (pardiso)" and ldl.solver == "sparse (ldl)"
    assert rel_err(own.forces, metis.forces) < 1e-12 and rel_err(own.forces, ldl.forces) < 1e-12
    fs = sparse.free_system(prepare(sc), 0)
    assert sparse._pardiso_pattern(fs)[2] is None  # below the crossover: METIS
    monkeypatch.setattr(config, "PARDISO_OWN_ORDERING", 1)
    assert sparse._pardiso_pattern(fs)[2] is fs.perm
    np.testing.assert_array_equal(np.sort(fs.perm), np.arange(fs.n))


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["ldl", "pardiso"])
def test_parallel_element_passes_give_the_serial_bits(backend, monkeypatch):
    """kernels.fused: the parallel pass (prange over elements, per-node sums in element order)
    equals the serial one bit for bit, on 1 and 2 threads, with inertia and dt = auto (every
    pass kind: update, record, mean force), and a batch on 2 threads takes the serial pass."""
    import numba

    from rheobatch import config
    from rheobatch.batch import simulate_batch
    sc = rb.preset("paper-case-1").replace(integrator={"dt": "auto", "solver": "sparse"})
    if backend == "pardiso":
        monkeypatch.setattr(config, "LDL_MAX_FREE", -1)
    serial = simulate(sc)
    assert serial.extra["element_passes"] == "serial"
    monkeypatch.setattr(config, "PARALLEL_MIN_ELEMENTS", 0)
    for threads in (1, 2):
        numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
        try:
            par = simulate(sc)
        finally:
            numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
        assert par.extra["element_passes"] == ("parallel" if threads > 1 else "serial")
        np.testing.assert_array_equal(serial.forces, par.forces)
        np.testing.assert_array_equal(serial.displacements, par.displacements)
    batch = simulate_batch(sc, [{}, {"E": 9.0}], threads=2)
    assert [e["element_passes"] for e in batch.extra] == ["serial", "serial"]
    np.testing.assert_array_equal(batch.forces[0], serial.forces)


def test_mkl_is_located_by_rheobatch_and_a_wrong_path_is_one_clear_import_error(monkeypatch):
    """solvers.pardiso finds mkl_rt itself (no pypardiso internals); RHEOBATCH_MKL_RT overrides
    the search, and a path that is not MKL's runtime says how to fix it."""
    from rheobatch.solvers import pardiso
    monkeypatch.setenv("RHEOBATCH_MKL_RT", "/nonexistent/libmkl_rt.so")
    with pytest.raises(ImportError, match=r"^MKL's runtime library \(mkl_rt\) was not found: install the pardiso "
                                          r"extra .* or set RHEOBATCH_MKL_RT to its path$"):
        pardiso._find_mkl_rt()


@pytest.mark.parametrize("n,has_pardiso,backend", [
    (750, True, "ldl"), (751, True, "pardiso"), (751, False, "ldl"), (1000, False, "ldl"), (1001, False, "superlu")])
def test_sparse_backend_crossovers(monkeypatch, n, has_pardiso, backend):
    """The numba LDL^T up to config.LDL_MAX_FREE, then PARDISO; without PARDISO the LDL^T
    keeps the runs it still beats SuperLU on (config.LDL_MAX_FREE_WITHOUT_PARDISO)."""
    from types import SimpleNamespace

    from rheobatch.solvers import pardiso, sparse
    monkeypatch.setattr(pardiso, "available", lambda: has_pardiso)
    plan = SimpleNamespace(free_sets=[np.arange(10), np.arange(n)])
    assert sparse.choose_backend(plan) == backend
