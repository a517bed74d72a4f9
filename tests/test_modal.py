"""The modal solver against the sparse element path (a second implementation of the same scheme)."""
import numpy as np
import pytest

import rheobatch as rb
from rheobatch.errors import InputError
from rheobatch.plan import prepare
from rheobatch.simulate import simulate
from rheobatch.solvers import modal

from .conftest import rel_err, small_scene

VARIANTS = {
    "case-2 parameters": {},
    "quasi-static": {"effects": {"inertia": False}},
    "kelvin-voigt": {"effects": {"plastic_flow": False}},
    "maxwell": {"effects": {"voigt_viscosity": False}},
    "maxwell quasi-static (balance end)": {"effects": {"voigt_viscosity": False, "inertia": False}},
    "no release": {"effects": {"release": False}},
    "no keep": {"protocol": {"t_keep": 0.0, "t_release": 4.0}},
    "lagrange": {"effects": {"constraints": "lagrange", "omega": 30.0}},
    "backward-euler update": {"integrator": {"iv_update": "backward-euler"}},
    "poisson 0": {"material": {"poisson": 0.0}},
    "poisson 0.499": {"material": {"poisson": 0.499}},
    "negative poisson": {"material": {"poisson": -0.5}},
    "hold z": {"mesh": {"hold_z": True}},
    "2D": {"mesh": {"dim": 2, "nodes": [4, 3], "spacing": [0.02, 0.02]}},
    "2D down, thick": {"mesh": {"dim": 2, "nodes": [3, 4], "spacing": [0.02, 0.015], "diagonal": "down",
                                "thickness": 0.3}},
    "light, coarse step": {"material": {"density": 1.0}, "integrator": {"dt": 0.5}},
    "heavy": {"material": {"density": 1e6}},
}


def _both(sc, method=None):
    dense = simulate(sc.replace(integrator={"solver": "sparse"}), method)
    mod = simulate(sc.replace(integrator={"solver": "modal"}), method)
    return dense, mod


@pytest.mark.kernels
@pytest.mark.parametrize("name", list(VARIANTS))
def test_modal_equals_sparse_element_path(name):
    sc = small_scene(**VARIANTS[name])
    method = "quasi-static" if not sc.effects.inertia else "semi-implicit"
    dense, mod = _both(sc, method)
    assert dense.solver == "sparse (ldl)" and mod.solver == "modal"
    assert dense.steps == mod.steps
    np.testing.assert_array_equal(dense.times, mod.times)
    assert rel_err(mod.forces, dense.forces) < 1e-11
    assert rel_err(mod.displacements, dense.displacements) < 1e-11
    assert rel_err(mod.u_final, dense.u_final) < 1e-11


@pytest.mark.kernels
@pytest.mark.parametrize("case", ["paper-case-1", "paper-case-2"])
def test_modal_equals_sparse_on_paper_cases(case):
    dense, mod = _both(rb.preset(case).replace(integrator={"dt": 0.5}))
    assert rel_err(mod.forces, dense.forces) < 1e-12
    assert rel_err(mod.displacements, dense.displacements) < 1e-12


@pytest.mark.kernels
def test_auto_picks_modal_for_uniform_and_sparse_for_layers():
    assert simulate(small_scene()).solver == "modal"
    layered = small_scene(material={"layers": [{"y_top": 0.02, "E": 150.0}, {"y_top": 0.04}]})
    assert simulate(layered).solver == "sparse (ldl)"
    with pytest.raises(InputError, match=r"^integrator.solver: 'modal' needs a uniform body \(non-uniform material\)"):
        simulate(layered.replace(integrator={"solver": "modal"}))


@pytest.mark.kernels
def test_basis_diagonalises_the_pencil_and_is_reused():
    sc = small_scene()
    plan = prepare(sc)
    m = sc.mesh
    b = modal.basis(plan, 0.35)
    # depends on mesh, boundary conditions and Poisson ratio only: cached with the mesh
    assert modal.basis(prepare(sc.replace(material={"E": 1.0, "c1": 2.0, "density": 5.0})), 0.35) is b
    assert modal.basis(plan, 0.2) is not b
    from rheobatch.models import lame
    lf, mf = lame(1.0, 0.35)
    K = m.assemble(float(lf), float(mf)).toarray()
    M1 = modal.unit_mass(m)
    I = b.I
    np.testing.assert_allclose(b.Phi.T @ (M1[I, None] * b.Phi), np.eye(len(I)), atol=1e-10)
    np.testing.assert_allclose(b.Phi.T @ K[np.ix_(I, I)] @ b.Phi, np.diag(b.lam), atol=1e-9 * b.lam.max())
    # the cache does not change results
    first = simulate(sc)
    m.cache.clear()
    again = simulate(sc)
    np.testing.assert_array_equal(first.forces, again.forces)


@pytest.mark.kernels
def test_mirror_split_equals_plain_eigendecomposition(monkeypatch):
    """The x <-> z symmetry of square boxes halves the eigenproblem; results must not change."""
    sc = rb.preset("paper-case-2").replace(integrator={"dt": 0.5}, protocol={"t_push": 20.0, "t_keep": 10.0})
    plan = prepare(sc)
    sc.mesh.cache.clear()
    b = modal.basis(plan, 0.35)
    assert b.mirror is not None
    Q = np.random.default_rng(0).normal(size=(7, len(b.I)))
    np.testing.assert_allclose(b.nodal(Q), Q @ b.Phi.T, rtol=0, atol=1e-12 * np.abs(Q @ b.Phi.T).max())
    split = simulate(sc)
    sc.mesh.cache.clear()
    monkeypatch.setattr(modal, "_mirror", lambda *a: None)
    plain = simulate(sc)
    sc.mesh.cache.clear()
    assert rel_err(split.forces, plain.forces) < 1e-12 and rel_err(split.displacements, plain.displacements) < 1e-12


@pytest.mark.parametrize("mesh,symmetric", [({}, True), ({"nodes": [4, 3, 3]}, False),
                                            ({"spacing": [0.02, 0.02, 0.03]}, False), ({"hold_z": True}, False),
                                            ({"dim": 2, "nodes": [3, 3], "spacing": [0.02, 0.02]}, False)])
def test_mirror_found_only_where_the_body_is_symmetric(mesh, symmetric):
    sc = small_scene(mesh=mesh)
    sc.mesh.cache.clear()
    assert (modal.basis(prepare(sc), 0.35).mirror is not None) == symmetric
