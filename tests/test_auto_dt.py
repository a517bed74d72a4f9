"""integrator.dt = "auto": the steps it picks reach integrator.tolerance against the reference
integrator (Radau), on the paper cases, on 20 random points of the bias grid and on a layered
body, and a looser tolerance buys fewer steps."""
import numpy as np
import pytest

import rheobatch as rb
from rheobatch import plan
from rheobatch.simulate import simulate

from .conftest import rel_err
from .golden import LAYERS, bias_point_scene, layered_scene, load_bias_points_reference, load_layered_reference


def force_error(res, ref_t, ref_f) -> float:
    assert np.allclose(res.times, ref_t, rtol=0, atol=1e-9)
    return rel_err(res.total_fy, ref_f)


def n_steps(sc, method=None) -> int:
    p = plan.prepare(sc, method)
    return sum(s.n_steps for s in p.steps_for(sc.material))


@pytest.mark.kernels
@pytest.mark.parametrize("case", ["paper-case-1", "paper-case-2"])
@pytest.mark.parametrize("tol", [1e-2, 1e-3, 1e-4, 1e-5])
def test_paper_cases_reach_the_tolerance(case, tol, paper_refs):
    sc = rb.preset(case).replace(integrator={"dt": "auto", "tolerance": tol})
    res = simulate(sc)
    ref = paper_refs[case]
    err = force_error(res, ref.times, ref.total_fy)
    assert err <= tol, err
    # the step-doubling estimate written to run.json is of the right size: neither far below
    # the error (it would hide it) nor far above (it would make users ask for needless steps)
    g = res.extra["graded_start"]
    assert g["doublings"] >= 1 and g["error_check"] == "step doubling (order 1)"
    # (below 2e-6 the reference's own error, rtol 1e-7, dominates the measured one)
    assert g["error_estimate"] <= tol and (err < 2e-6 or g["error_estimate"] >= err / 10), (err, g["error_estimate"])


def test_a_looser_tolerance_takes_fewer_steps():
    sc = rb.preset("paper-case-1")
    steps = [n_steps(sc.replace(integrator={"tolerance": t})) for t in (1e-5, 1e-4, 1e-3)]
    assert steps[0] > steps[1] > steps[2], steps


@pytest.mark.stats
@pytest.mark.parametrize("tol", [1e-3, 1e-4])
def test_bias_grid_points_reach_the_tolerance(tol):
    """20 random points of the bias study's grid (E 4-16 Pa, c1 2-20 Pa*s, c2 20-640 Pa*s,
    nu 0.3-0.49, all three phase lengths): the tolerance holds at every one.  The step rule
    alone misses it by up to 46 x here (a soft body rings after the release); the step
    doubling that checks every auto run catches that."""
    errs, ests = [], []
    for ref in load_bias_points_reference():
        sc = bias_point_scene(ref["point"]).replace(integrator={"dt": "auto", "tolerance": tol})
        res = simulate(sc)
        errs.append(force_error(res, ref["t"], ref["total_fy"]))
        ests.append(res.extra["graded_start"]["error_estimate"])
    assert max(errs) <= tol, np.round(np.array(errs) / tol, 2)
    # the estimate follows the error where the error matters: within 6 x (measured 4.8 x at
    # tolerance 1e-3, 1.1 x at 1e-4)
    big = np.array(errs) > tol / 10
    assert np.all(np.array(ests)[big] >= np.array(errs)[big] / 6), (errs, ests)


@pytest.mark.kernels
@pytest.mark.parametrize("inertia", [True, False], ids=["inertia", "quasi-static"])
@pytest.mark.parametrize("body", sorted(LAYERS))
def test_layered_bodies_reach_the_tolerance(body, inertia):
    """Two layers are not proportional: the coarse steps shorten to the fastest relaxation;
    quasi-static, the run checks itself by step doubling (body A's recovery error is 18 x
    what the rule for uniform bodies predicts) and says so in its record."""
    sc = layered_scene(body, inertia).replace(integrator={"dt": "auto", "tolerance": 1e-4})
    ref_t, ref_f = load_layered_reference(body, inertia)
    res = simulate(sc)
    assert res.method == ("semi-implicit" if inertia else "quasi-static")
    err = force_error(res, ref_t, ref_f)
    assert err <= 1e-4, err
    g = res.extra["graded_start"]
    assert g["doublings"] >= 1 and g["error_check"] == f"step doubling (order {1 if inertia else 2})"
    assert g["error_estimate"] <= 1e-4 and (err <= 1e-5 or g["error_estimate"] >= err / 3), (err, g["error_estimate"])


def test_tolerance_outside_the_validated_range_is_refused():
    with pytest.raises(rb.InputError, match=r"integrator.tolerance: must be in \[1e-5, 1e-2\] \(got 1e-06\)"):
        rb.preset("paper-case-1").replace(integrator={"tolerance": 1e-6})
