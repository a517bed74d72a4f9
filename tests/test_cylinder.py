"""The shipped gel cylinder (examples/cylinder, a gmsh mesh): the solvers and the estimator
work on an imported, unstructured mesh as on the box."""
from pathlib import Path

import numpy as np
import pytest

import rheobatch as rb
from rheobatch.identify import identify
from rheobatch.simulate import simulate

from .conftest import rel_err

SCENE = Path(__file__).resolve().parents[1] / "examples" / "cylinder" / "scene.toml"
COARSE = Path(__file__).resolve().parent / "data" / "cylinder-coarse.msh"  # 447 tets, make_mesh.py --size 5


@pytest.fixture(scope="module")
def cylinder():
    return rb.load(SCENE).replace(protocol={"t_push": 8.0, "t_keep": 6.0, "t_release": 6.0},
                                  output={"dt": 0.5})


def test_cylinder_scene_resolves(cylinder):
    sc = cylinder
    assert sc.mesh.n_elem == 3979 and sc.boundary.axis == 1 and sc.boundary.direction == -1
    assert sc.height == pytest.approx(0.02, rel=1e-9)
    assert not sc.warnings


@pytest.mark.kernels
def test_closed_form_equals_quasi_static(cylinder):
    """Exact for a uniform body while the strain is linear in time (push, keep); in release
    the recovery is exponential, which the step resolves only to its time discretisation."""
    sc = cylinder.replace(effects={"inertia": False}, integrator={"dt": 0.5})
    cf = simulate(sc, "closed-form")
    qs = simulate(sc, "quasi-static")
    assert qs.solver.startswith("sparse")
    pk = qs.times <= 14.0
    assert rel_err(qs.forces[pk], cf.forces[pk]) < 1e-8
    assert rel_err(qs.displacements[pk], cf.displacements[pk]) < 1e-8
    assert rel_err(qs.displacements, cf.displacements) < 1e-3


@pytest.mark.kernels
def test_estimator_recovers_closed_form_cylinder_data():
    sc = rb.load(SCENE).replace(effects={"inertia": False})  # t_p = 80 s, t_k = 60 s: well relaxed
    res = simulate(sc, "closed-form")
    est = identify(res.times, res.normal, res.u_final, sc.mesh, 80.0, 60.0, nodes=sc.boundary.support)
    truth = dict(E=300.0, c1=200.0, c2=500.0, gamma=0.35)
    for k, v in truth.items():
        assert abs(est.values[k] / v - 1) < 1e-8, (k, est.values[k])


def _order(results, sel):
    f = [r.total_fy[sel] for r in results]
    return float(np.log2(np.abs(f[0] - f[1]).max() / np.abs(f[1] - f[2]).max()))


@pytest.mark.kernels
def test_semi_implicit_time_convergence_orders(cylinder):
    """Observed orders from three halvings of the step (differences, no reference needed):
    the implicit velocity step is backward Euler in the momentum, first order where inertia
    matters (the free recovery of a heavy body); the quasi-static mean-stress balance is
    second order on a body that is not proportional (two layers).  On the coarse cylinder."""
    cylinder = cylinder.replace(mesh={"file": str(COARSE)})
    heavy = cylinder.replace(material={"density": 1e5}, protocol={"t_push": 2.0, "t_keep": 1.0, "t_release": 1.0},
                             output={"dt": 0.1, "displacements": False})
    rs = [simulate(heavy.replace(integrator={"dt": dt}), "semi-implicit") for dt in (0.025, 0.0125, 0.00625)]
    assert 0.8 < _order(rs, rs[0].times > 3.5) < 1.3
    layered = cylinder.replace(material={"layers": [{"y_top": 0.01, "E": 150.0, "c1": 100.0},
                                                    {"y_top": 0.02, "c2": 900.0, "poisson": 0.3}]},
                               effects={"inertia": False}, output={"dt": 0.4, "displacements": False})
    rs = [simulate(layered.replace(integrator={"dt": dt}), "quasi-static") for dt in (0.2, 0.1, 0.05)]
    assert 1.8 < _order(rs, rs[0].times >= 0) < 2.6
