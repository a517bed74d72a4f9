"""The large-strain solver (solvers/large_strain.py) against the 0-D stress-stretch ODE of the same
model (tests/finite_ode.py), against the linear path at small strain, and its Newton record."""
import json

import numpy as np
import pytest

import rheobatch as rb
from rheobatch.plan import prepare
from rheobatch.simulate import simulate
from rheobatch.solvers import large_strain as ls

from . import finite_ode
from .conftest import small_scene

KINDS = {
    "spring": [("spring", dict(E=300.0), 0.35)],
    "dashpot": [("dashpot", dict(c=200.0), 0.35)],
    "voigt": [("voigt", dict(E=300.0, c=600.0), 0.35)],
    "maxwell": [("maxwell", dict(E=300.0, c=500.0), 0.35)],
    "three-element": [("three-element", dict(E=300.0, c1=200.0, c2=500.0), 0.35)],
    "parallel": [("spring", dict(E=100.0), 0.3), ("three-element", dict(E=300.0, c1=600.0, c2=500.0), 0.4)],
}
PHASES = (8.0, 6.0, 6.0)


def homogeneous_plan(branches, strain, n_steps, dim=3, nodes=3, phases=PHASES, record_every=1):
    """A box between frictionless plates (support and plate free laterally: boundary.
    support_lateral and plate_lateral = "free"): its deformation under the push is homogeneous."""
    h = 0.02
    table = [dict(kind=k, poisson=nu, **p) for k, p, nu in branches]
    sc = rb.from_dict({
        "mesh": {"dim": dim, "nodes": [nodes] * dim, "spacing": [h] * dim},
        "boundary": {"plate_lateral": "free", "support_lateral": "free"},
        "material": {"branches": table, "density": 1000.0},
        "protocol": {"depth": strain * h * (nodes - 1), "t_push": phases[0], "t_keep": phases[1],
                     "t_release": phases[2]},
        "effects": {"inertia": False, "release": phases[2] > 0, "large_strain": True},
        "integrator": {"method": "quasi-static", "dt": phases[0] / n_steps},
        "output": {"dt": record_every * phases[0] / n_steps},
    })
    return prepare(sc)


def total_plate_stress(plan, f):
    """Nominal stress on the support [Pa], from the recorded support forces (signed like P_yy)."""
    m = plan.mesh
    area = m.extent(0) * (m.extent(2) if m.dim == 3 else m.thickness)
    return f.reshape(len(f), -1, m.dim)[:, :, plan.scene.boundary.axis].sum(axis=1) / area


@pytest.mark.kernels
@pytest.mark.parametrize("kind", list(KINDS))
@pytest.mark.parametrize("strain", [pytest.param(0.1, marks=pytest.mark.slow),
                                    pytest.param(0.3, marks=pytest.mark.slow),
                                    0.5])
def test_homogeneous_block_is_the_discrete_0d_step(kind, strain):
    """On a homogeneous deformation the FE step is the 0-D step: every element carries the same
    stretch, so the support stress equals the scheme written out for one material point (to
    round-off of the Newton tolerance), at 10, 30 and 50 % compression."""
    n = 8  # steps of 1 s: 8 push, 6 keep, 6 release
    plan = homogeneous_plan(KINDS[kind], strain, n)
    t, f, u, stats = ls.run(plan)
    bal = rb.solvers.common.balance(plan, plan.scene.material)
    td, P = finite_ode.discrete_history(KINDS[kind], strain, PHASES, PHASES[0] / n, bal)
    np.testing.assert_allclose(t, td, rtol=0, atol=1e-12)
    got = -total_plate_stress(plan, f)  # the support's reaction is minus the body's stress on it
    assert np.max(np.abs(got - P)) < 1e-8 * np.max(np.abs(P)), (kind, strain)  # Newton: RTOL 1e-9 per node
    assert stats["halved_steps"] == 0


@pytest.mark.kernels
@pytest.mark.parametrize("dim", [2])
@pytest.mark.parametrize("kind", ["spring", "three-element"])
def test_homogeneous_plane_strain_block_is_the_discrete_0d_step(kind, dim):
    n = 8
    plan = homogeneous_plan(KINDS[kind], 0.3, n, dim=dim)
    t, f, u, stats = ls.run(plan)
    bal = rb.solvers.common.balance(plan, plan.scene.material)
    _, P = finite_ode.discrete_history(KINDS[kind], 0.3, PHASES, PHASES[0] / n, bal, dim=dim)
    got = -total_plate_stress(plan, f)
    assert np.max(np.abs(got - P)) < 1e-8 * np.max(np.abs(P))  # Newton: RTOL 1e-9 per node


@pytest.mark.kernels
def test_elastic_base_matches_the_ode_at_any_step():
    """The spring's stress depends on the stretch alone, so any step gives the ODE's answer."""
    plan = homogeneous_plan(KINDS["spring"], 0.5, 4)
    t, f, u, stats = ls.run(plan)
    P, _, _ = finite_ode.history(KINDS["spring"], 0.5, *PHASES, t)
    got = -total_plate_stress(plan, f)
    assert np.max(np.abs(got[1:] - P[1:])) < 1e-8 * np.max(np.abs(P))  # the Newton tolerance


@pytest.mark.slow
@pytest.mark.parametrize("kind", list(KINDS))
@pytest.mark.parametrize("strain", [0.1, 0.3, 0.5])
def test_homogeneous_block_matches_the_ode(kind, strain):
    """Issue 23: the FE force history equals the 0-D stress-stretch ODE (Radau, rtol 1e-12) to
    1e-6 of the peak at 10, 30 and 50 % compression, for the elastic base, every branch kind and
    a two-branch body (push 8 s, keep 6 s, release 6 s).  Steps of 2.5 ms, recorded every fourth
    step: the scheme is second order except at the first step of a phase, where the recorded
    rate cannot be extrapolated across the phase start (as in the linear path)."""
    plan = homogeneous_plan(KINDS[kind], strain, 3200, nodes=2, record_every=4)
    t, f, u, stats = ls.run(plan, store_u=False)
    P, _, _ = finite_ode.history(KINDS[kind], strain, *PHASES, t)
    got = -total_plate_stress(plan, f)
    err = np.max(np.abs(got[1:] - P[1:])) / np.max(np.abs(P))
    assert err < 1e-6, err


@pytest.mark.kernels
@pytest.mark.parametrize("inertia", [False, True])
def test_small_strain_limit_is_the_linear_run(inertia):
    """Issue 23: a push of 1e-4 of the height gives the linear run's support forces (every node,
    push, keep and release) to a relative 1.4e-4, and the difference is proportional to the
    strain (slope 1 in log-log between pushes of 1e-5 and 1e-4): what is left is the geometric
    nonlinearity of the strain, not the scheme, which at small strain is the linear one."""
    diffs = []
    for push in (1e-5, 1e-4):
        over = dict(protocol={"depth": push * 0.04}, integrator={"solver": "sparse", "dt": 0.5, "method":
                                                                 "semi-implicit" if inertia else "quasi-static"})
        lin = simulate(small_scene(effects={"inertia": inertia}, **over))
        big = simulate(small_scene(effects={"inertia": inertia, "large_strain": True},
                                   **{**over, "integrator": {**over["integrator"], "solver": "auto"}}))
        assert big.solver.startswith("large-strain") and lin.solver.startswith("sparse")
        diffs.append(np.max(np.abs(big.forces - lin.forces)) / np.max(np.abs(lin.forces)))
    slope = np.log(diffs[1] / diffs[0]) / np.log(10.0)
    assert abs(slope - 1) < 0.01, (slope, diffs)
    assert 1e-4 < diffs[1] < 1.4e-4


@pytest.mark.kernels
def test_a_small_strain_run_warns_past_5_percent_strain():
    quiet = simulate(small_scene(protocol={"depth": 0.001}))  # 2.5 % push
    assert not any("peak nominal strain" in w for w in quiet.warnings)
    res = simulate(small_scene(protocol={"depth": 0.004}))  # 10 % push, about 12 % peak
    w = [w for w in res.warnings if "peak nominal strain" in w]
    assert len(w) == 1 and "effects.large_strain = true" in w[0] and "> 5 %" in w[0]
    big = simulate(small_scene(protocol={"depth": 0.004}, effects={"large_strain": True}, integrator={"dt": 0.5}))
    assert not any("peak nominal strain" in w for w in big.warnings)
    assert 0.1 < big.extra["peak_strain"] < 0.15


@pytest.mark.kernels
def test_simulate_states_the_model_peak_strain_and_iterations(tmp_path, capsys):
    from .cli_helpers import run_cli
    from .test_error_corpus import scene_with
    scene = tmp_path / "s.toml"
    scene.write_text(scene_with("effects", "large_strain = true"))
    code, out, err = run_cli(capsys, "simulate", scene, "--out", tmp_path / "o", "--dt", "0.5")
    assert code == 0, err
    line = next(ln for ln in out.splitlines() if ln.startswith("large strain:"))
    assert line.startswith("large strain: neo-Hookean base, Simo branches; peak nominal strain ")
    assert "iterations per step" in line
    run = json.loads((tmp_path / "o" / "run.json").read_text())
    assert run["solver"] == "large-strain (ldl)" and run["effects"]["large_strain"] is True
    assert run["newton_iterations"] >= run["newton_steps"] > 0 and run["peak_strain"] > 0.25


def test_closed_form_estimator_warns_with_the_strain_and_the_bias_to_expect():
    from rheobatch.identify import closed_form
    from rheobatch.models import finite
    assert finite.expected_bias(0.1)["E"] == pytest.approx(0.200)
    assert finite.expected_bias(0.025)["c2"] == pytest.approx(0.146 / 2)  # in proportion below 5 %
    assert finite.expected_bias(0.15)["E"] == pytest.approx((0.200 + 0.395) / 2)  # linear between points
    sc = small_scene(effects={"inertia": False}, protocol={"depth": 0.004})  # 10 % of 0.04 m
    est = closed_form.estimate(sc, simulate(sc, "closed-form"))
    w = [w for w in est.warnings if w.startswith("large strain:")]
    assert len(w) == 1 and "reaches 10 % nominal strain" in w[0] and "E +20 %" in w[0] and "c1 -116 %" in w[0]
    low = small_scene(effects={"inertia": False}, protocol={"depth": 0.001})
    warned = closed_form.estimate(low, simulate(low, "closed-form")).warnings
    assert not any(w.startswith("large strain") for w in warned)
    assert finite.estimator_warnings(low.replace(effects={"large_strain": True}))  # large-strain data: always


LAYERS = {"layers": [{"y_top": 0.02, "E": 150.0, "c1": 100.0}, {"y_top": 0.04, "c2": 900.0, "poisson": 0.3}]}


@pytest.mark.kernels
@pytest.mark.parametrize("case", ["layers", "branches", "plane strain", "lagrange", "free plate"])
def test_small_strain_limit_holds_for_every_body_and_protocol(case):
    """Layers (regions), parallel branches of several kinds, plane strain, the paper's Eq. 2
    constraints and a frictionless plate: at a push of 1e-5 the large-strain run is the linear
    run (sparse solver, the same steps) to a relative 3e-5, i.e. the geometric term alone."""
    over = dict(protocol={"depth": 1e-5 * 0.04}, integrator={"dt": 0.5, "solver": "sparse", "method": "quasi-static"},
                effects={"inertia": False})
    if case == "layers":
        over["material"] = LAYERS
    elif case == "branches":
        over["material"] = {"E": None, "c1": None, "c2": None, "branches": [
            {"kind": "spring", "E": 50.0}, {"kind": "maxwell", "E": 100.0, "c": 300.0, "poisson": 0.3},
            {"kind": "three-element", "E": 300.0, "c1": 200.0, "c2": 500.0}]}
    elif case == "plane strain":
        over["mesh"] = {"dim": 2, "nodes": [4, 4], "spacing": [0.04 / 3, 0.04 / 3]}
    elif case == "lagrange":
        over["effects"] = {"inertia": True, "constraints": "lagrange", "omega": 50.0}
        over["integrator"]["method"] = "semi-implicit"
    else:
        over["boundary"] = {"plate_lateral": "free"}
    lin = simulate(small_scene(**over))
    eff = {**over["effects"], "large_strain": True}
    big = simulate(small_scene(**{**over, "effects": eff, "integrator": {**over["integrator"], "solver": "auto"}}))
    assert big.solver.startswith("large-strain") and big.method == lin.method
    assert np.max(np.abs(big.forces - lin.forces)) < 3e-5 * np.max(np.abs(lin.forces))


@pytest.mark.kernels
def test_small_strain_limit_holds_on_a_measured_displacement_table():
    """A protocol given as a displacement table (ramp, hold, partial unload; bilateral plate)."""
    def scene(large):
        return rb.from_dict({"mesh": {"nodes": [3, 3, 3], "spacing": [0.02] * 3},
                             "material": {"E": 300.0, "c1": 200.0, "c2": 500.0, "poisson": 0.35},
                             "protocol": {"displacement": [[0, 0], [4, 4e-7], [8, 4e-7], [12, 2e-7]],
                                          "contact": "bilateral"},
                             "effects": {"inertia": False, "large_strain": large},
                             "integrator": {"solver": "auto" if large else "sparse", "dt": 0.5,
                                            "method": "quasi-static"}, "output": {"dt": 0.5}})
    lin, big = simulate(scene(False)), simulate(scene(True))
    assert big.solver.startswith("large-strain")
    assert np.max(np.abs(big.forces - lin.forces)) < 3e-5 * np.max(np.abs(lin.forces))


def test_predictor_order_counts_the_velocities_of_the_run():
    from types import SimpleNamespace
    run = SimpleNamespace(prev=("push", 0.5), same_steps=1)
    assert [ls._Run._predictor_order(SimpleNamespace(prev=("push", 0.5), same_steps=k), "push", 0.5)
            for k in (1, 2, 3, 4, 5)] == [0, 1, 2, 3, 3]
    assert ls._Run._predictor_order(run, "push", 0.25) == 0  # a halved step
    assert ls._Run._predictor_order(run, "keep", 0.5) == 0  # another phase


@pytest.mark.kernels
def test_accelerated_library_backend_gives_the_ldl_forces_in_fewer_iterations(monkeypatch):
    """The Anderson-accelerated kept factor (the library backends' path) on a 3 x 3 plane-strain body through
    push, keep and release: the forces of the unaccelerated LDL^T run to the tolerance, in fewer
    Newton iterations than the same backend without acceleration."""
    sc = small_scene(mesh={"dim": 2, "nodes": [3, 3], "spacing": [0.02, 0.02]},
                     effects={"large_strain": True, "inertia": False},
                     protocol={"depth": 0.012, "t_push": 2.0, "t_keep": 1.0, "t_release": 1.0},
                     integrator={"method": "quasi-static", "dt": 0.5})
    plan = prepare(sc)
    _, f_ldl, _, st_ldl = ls.run(plan, store_u=False, backend="ldl")
    _, f_acc, _, st_acc = ls.run(plan, store_u=False, backend="superlu")
    monkeypatch.setitem(ls.ANDERSON_DEPTH, "superlu", 0)
    _, f_plain, _, st_plain = ls.run(plan, store_u=False, backend="superlu")
    peak = np.max(np.abs(f_ldl))
    assert st_ldl["newton_steps"] == st_acc["newton_steps"] == st_plain["newton_steps"]  # no halving
    assert np.max(np.abs(f_acc - f_ldl)) < 1e-8 * peak
    assert np.max(np.abs(f_plain - f_ldl)) < 1e-8 * peak
    assert st_acc["iterations_per_step"] < st_plain["iterations_per_step"] - 0.5


@pytest.mark.parametrize("smooth, jitter, best", [(0.0, 1.0, 0), (1.0, 1e-4, 1), (2.0, 0.0, ls.PREDICTOR_ORDER)])
def test_the_next_step_takes_the_order_that_predicted_this_one_best(smooth, jitter, best):
    """A step-to-step jitter (period 2 dt: every extrapolation order doubles it) favours order 0;
    a quadratic history with a little jitter order 1 (exact for the quadratic); a quartic one
    the highest order (exact only there), after which the next step may go higher."""
    from types import SimpleNamespace
    dt, n = 0.3, 6

    def u(k):
        t = k * dt
        quad = t**2 if smooth == 1.0 else 0.0
        quart = t**4 if smooth == 2.0 else 0.0
        return np.array([quad + quart + jitter * (-1) ** k])

    v = [(u(k) - u(k - 1)) / dt for k in (n, n - 1, n - 2, n - 3)]
    run = SimpleNamespace(u=u(n), v=v[0], v_old=v[1:], best_order=None)
    ls._Run._choose_order(run, u(n + 1), dt, 3)
    assert run.best_order == best
