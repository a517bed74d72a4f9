"""Parallel-branch bodies (issue 14): each branch kind's exact update, closed form against
the time-stepping solvers, degenerate limits, partial recovery, and every path runs every
model."""
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import rheobatch as rb
from rheobatch.models import Branch, step_coefficients
from rheobatch.models.exact import update
from rheobatch.models.parameters import layout, with_values
from rheobatch.simulate import simulate

from .conftest import rel_err

KINDS = {"three-element": (8.0, 5.0, 40.0), "spring": (2.0,), "dashpot": (3.0,), "voigt": (2.0, 3.0),
         "maxwell": (2.0, 3.0)}


def body(*branches, poisson=0.3, **over):
    d = {"mesh": {"nodes": [3, 3, 3], "spacing": [0.02] * 3},
         "material": {"poisson": poisson, "density": 1000.0,
                      "branches": [dict(kind=k, **dict(zip(rb.models.KINDS[k], v))) for k, v in branches]},
         "protocol": {"depth": 0.01, "t_push": 8.0, "t_keep": 6.0, "t_release": 6.0},
         "effects": {"inertia": False}, "integrator": {"dt": 0.05}, "output": {"dt": 0.5}}
    for sec, vals in over.items():
        d.setdefault(sec, {}).update(vals)
    return rb.from_dict(d)


@pytest.mark.parametrize("kind", list(KINDS))
def test_exact_update_matches_a_reference_ode_over_a_random_protocol(kind):
    """Stepping the branch's exact update over random steps of a random piecewise-linear
    strain equals integrating its ODE (solve_ivp, rtol 1e-12) to 1e-8."""
    k, k1, k2 = Branch(kind, KINDS[kind], 0.3).moduli()
    rng = np.random.default_rng(7)
    dts = rng.uniform(0.01, 2.0, 40)
    rates = rng.normal(size=40)
    e, eD, t = 0.0, 0.0, 0.0
    for dt, r in zip(dts, rates):
        c = step_coefficients(np.array([k]), np.array([k1]), np.array([k2]), dt)[:, 0]
        eD_new, s_bar = update(eD, e, r, c)
        if np.isfinite(k2):
            a, b = k / (k1 + k2), k1 / (k1 + k2)
            sol = solve_ivp(lambda tt, y: [a * (e + r * tt - y[0]) + b * r, k2 * (a * (e + r * tt - y[0]) + b * r)],
                            (0, dt), [eD, 0.0], rtol=1e-12, atol=1e-14)
            assert abs(eD_new - sol.y[0, -1]) <= 1e-8 * max(1.0, abs(sol.y[0, -1]))
            assert abs(s_bar - sol.y[1, -1] / dt) <= 1e-8 * max(1.0, abs(sol.y[1, -1] / dt))
        else:  # no internal variable: the mean stress of k e + k1 de/dt over the step
            assert abs(s_bar - (k * (e + r * dt / 2) + k1 * r)) <= 1e-12 * max(1.0, abs(s_bar))
        e, eD, t = e + r * dt, eD_new, t + dt


@pytest.mark.kernels
@pytest.mark.parametrize("branches", [
    [("three-element", KINDS["three-element"])], [("spring", (2.0,)), ("dashpot", (3.0,))], [("voigt", (2.0, 3.0))],
    [("maxwell", (2.0, 3.0))], [("three-element", KINDS["three-element"]), ("spring", (2.0,))],
    [("three-element", (8.0, 5.0, 40.0)), ("three-element", (3.0, 2.0, 90.0))],
    [("maxwell", (2.0, 3.0)), ("voigt", (1.0, 4.0)), ("spring", (0.5,))]],
    ids=["three-element", "spring+dashpot", "voigt", "maxwell", "three-element+spring", "2x three-element",
         "maxwell+voigt+spring"])
def test_closed_form_equals_the_time_stepping_solvers(branches):
    """While the strain is linear in time (push, keep) the quasi-static scheme is exact for a
    uniform body; the modal and sparse solvers compute the same scheme."""
    sc = body(*branches)
    cf = simulate(sc, "closed-form")
    modal = simulate(sc.replace(integrator={"solver": "modal"}), "quasi-static")
    sparse = simulate(sc.replace(integrator={"solver": "sparse"}), "quasi-static")
    pk = cf.times <= 14.0
    assert rel_err(modal.forces[pk], cf.forces[pk]) < 1e-10
    assert rel_err(modal.displacements[pk], cf.displacements[pk]) < 1e-10
    assert rel_err(sparse.forces, modal.forces) < 1e-11 and rel_err(sparse.displacements, modal.displacements) < 1e-11
    dyn = sc.replace(effects={"inertia": True}, material={"density": 1.0})
    a = simulate(dyn.replace(integrator={"solver": "modal"}))
    b = simulate(dyn.replace(integrator={"solver": "sparse"}))
    assert rel_err(a.forces, b.forces) < 1e-10


@pytest.mark.kernels
def test_batched_runs_of_branch_bodies_equal_single_runs():
    sc = body(("three-element", KINDS["three-element"]), ("spring", (2.0,)))
    mats = [sc.material, with_values(sc.material, layout(sc.material, sc.regions), {"b1.E": 5.0, "gamma": 0.2})]
    res = rb.simulate_batch(sc.replace(effects={"inertia": True}), mats, threads=2)
    for i, m in enumerate(mats):
        one = simulate(sc.replace(effects={"inertia": True}).with_material(m), loop="numba")
        np.testing.assert_array_equal(res.forces[i], one.forces)


@pytest.mark.kernels
def test_one_branch_table_is_the_shortcut_bit_for_bit():
    a = rb.from_dict({"material": {"poisson": 0.3, "branches": [{"kind": "three-element", "E": 8.0, "c1": 5.0,
                                                                 "c2": 40.0}]}})
    b = rb.from_dict({"material": {"poisson": 0.3, "E": 8.0, "c1": 5.0, "c2": 40.0}})
    assert a.material == b.material
    np.testing.assert_array_equal(simulate(a).forces, simulate(b).forces)


def test_degenerate_limits():
    """c2 -> inf turns a three-element branch into a Voigt branch, c1 -> 0 into a Maxwell one.
    The differences are first order in E t / c2 (1.1e-10 here) and in c1 / c2 (2.5e-11)."""
    voigt = simulate(body(("voigt", (8.0, 5.0))), "closed-form")
    big_c2 = simulate(body(("three-element", (8.0, 5.0, 1e12))), "closed-form")
    assert rel_err(big_c2.forces, voigt.forces) < 1e-9
    maxwell = simulate(body(("maxwell", (8.0, 40.0))), "closed-form")
    small_c1 = simulate(body(("three-element", (8.0, 1e-9, 40.0))), "closed-form")
    pk = maxwell.times <= 14.0
    assert rel_err(small_c1.forces[pk], maxwell.forces[pk]) < 1e-8


@pytest.mark.kernels
def test_a_spring_in_parallel_recovers_part_of_the_deformation():
    """Held to full relaxation, the three-element body keeps all of it (as the paper's Fig. 5);
    a spring in parallel makes it recover the fraction the closed form predicts."""
    proto = {"protocol": {"depth": 0.01, "t_push": 20.0, "t_keep": 300.0, "t_release": 40.0},
             "output": {"dt": 1.0}}
    bare = body(("three-element", (8.0, 5.0, 40.0)), **proto)
    cf = simulate(bare, "closed-form")
    top = bare.boundary.plate * 3 + 1
    assert abs(cf.displacements[-1].ravel()[top].mean() / -0.01 - 1) < 1e-9
    spring = body(("three-element", (8.0, 5.0, 40.0)), ("spring", (2.0,)), **proto)
    cf = simulate(spring, "closed-form")
    kept = cf.displacements[-1].ravel()[top].mean() / -0.01
    assert 0.05 < kept < 0.95  # part of it only
    fine = simulate(spring.replace(integrator={"dt": 0.002}), "quasi-static")
    assert abs(fine.displacements[-1].ravel()[top].mean() / -0.01 - kept) < 1e-6


@pytest.mark.parametrize("bad,msg", [
    ({"branches": [{"kind": "springs", "E": 1.0}]}, "material.branches[0].kind: must be one of three-element, spring, "
                                                   "dashpot, voigt, maxwell (got 'springs')"),
    ({"branches": [{"kind": "spring", "c": 1.0}]}, "material.branches[0].c: unknown key for a spring branch (allowed: "
                                                   "E, poisson)"),
    ({"branches": [{"kind": "maxwell", "E": 1.0}]}, "material.branches[0].c: is required for a maxwell branch [Pa*s]"),
    ({"branches": [{"kind": "spring", "E": -1.0}]}, "material.branches[0].E: must be > 0 (got -1.0)"),
    ({"branches": [{"kind": "spring", "E": 1.0, "poisson": 0.5}]},
     "material.branches[0].poisson: must be in (-1, 0.5)"),
    ({"branches": [{"kind": "spring", "E": "x"}]}, "material.branches[0].E: must be an integer or a number"),
    ({"branches": []}, "material.branches: needs at least one branch table"),
    ({"E": 3.0, "branches": [{"kind": "spring", "E": 1.0}]}, "material.E: the body is given by material.branches"),
])
def test_branch_errors(bad, msg):
    with pytest.raises(rb.InputError) as e:
        rb.from_dict({"material": bad})
    assert str(e.value).startswith(msg), str(e.value)
