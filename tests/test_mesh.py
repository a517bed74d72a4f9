import numpy as np
import pytest

from rheobatch import kernels
from rheobatch.mesh import STRAIN_I, STRAIN_J, STRAIN_W, box3d, rect2d

from .reference import force as ref_force
from .reference import strain as ref_strain


@pytest.fixture(params=["3d", "2d-up", "2d-down"])
def mesh(request):
    if request.param == "3d":
        return box3d(5, 5, 5, 0.01, 0.01, 0.01)
    return rect2d(5, 4, 0.01, 0.015, diagonal=request.param[3:], thickness=0.2)


def test_paper_mesh_counts():
    m = box3d(5, 5, 5, 0.01, 0.01, 0.01)
    assert (m.n_nodes, m.n_elem) == (125, 384)
    assert len(m.bottom_nodes) == len(m.top_nodes) == 25
    assert np.all(m.vol > 0)
    np.testing.assert_allclose(m.vol.sum(), 0.04**3, rtol=1e-13)
    # six equal tetrahedra per cube
    np.testing.assert_allclose(m.vol, 1e-6 / 6, rtol=1e-12)


def test_2d_counts_and_area():
    m = rect2d(5, 4, 0.01, 0.015, thickness=0.2)
    assert (m.n_nodes, m.n_elem) == (20, 24)
    np.testing.assert_allclose(m.vol.sum(), 0.04 * 0.045 * 0.2, rtol=1e-13)


def test_conforming_split_shares_faces():
    """Every interior face of the 6-tet split is shared by exactly two tetrahedra."""
    m = box3d(3, 3, 3, 1.0, 1.0, 1.0)
    faces = {}
    for tet in m.conn:
        for skip in range(4):
            f = tuple(sorted(np.delete(tet, skip)))
            faces[f] = faces.get(f, 0) + 1
    assert set(faces.values()) <= {1, 2}
    boundary = sum(1 for v in faces.values() if v == 1)
    assert boundary == 6 * 4 * 2  # 6 sides, 4 squares each, 2 triangles per square


@pytest.mark.kernels
def test_patch_test_homogeneous_strain(mesh):
    rng = np.random.default_rng(0)
    d = mesh.dim
    G = rng.normal(size=(d, d))
    u = (mesh.coords @ G.T).ravel()
    th, ep = kernels.element_strain(u, mesh.conn, mesh.grads)
    S = 0.5 * (G + G.T)
    np.testing.assert_allclose(th, np.trace(G), rtol=0, atol=1e-12)
    np.testing.assert_allclose(ep, np.broadcast_to(S[STRAIN_I[d], STRAIN_J[d]], ep.shape), rtol=0, atol=1e-12)
    # a homogeneous stress gives zero force at every interior node
    s_lam = np.full(mesh.n_elem, 1.3)
    s_mu = np.broadcast_to(S[STRAIN_I[d], STRAIN_J[d]], ep.shape).copy()
    f = kernels.element_force(mesh.conn, mesh.grads, mesh.vol, s_lam, s_mu, mesh.n_dof)
    x = mesh.coords
    interior = np.all((x > x.min(0) + 1e-9) & (x < x.max(0) - 1e-9), axis=1)
    if interior.any():
        assert np.max(np.abs(f.reshape(-1, d)[interior])) < 1e-12 * np.max(np.abs(f))


@pytest.mark.kernels
def test_kernels_match_numpy_reference(mesh):
    rng = np.random.default_rng(1)
    d = mesh.dim
    u = rng.normal(size=mesh.n_dof)
    th, ep = kernels.element_strain(u, mesh.conn, mesh.grads)
    th_r, ep_r = ref_strain(u, mesh.coords, mesh.conn)
    np.testing.assert_allclose(th, th_r, rtol=1e-11, atol=1e-11 * np.abs(th_r).max())
    np.testing.assert_allclose(ep, ep_r, rtol=1e-11, atol=1e-11 * np.abs(ep_r).max())
    s_lam = rng.normal(size=mesh.n_elem)
    s_mu = rng.normal(size=(mesh.n_elem, len(STRAIN_W[d])))
    f = kernels.element_force(mesh.conn, mesh.grads, mesh.vol, s_lam, s_mu, mesh.n_dof)
    f_r = ref_force(mesh.coords, mesh.conn, mesh.thickness, s_lam, s_mu)
    np.testing.assert_allclose(f, f_r, rtol=1e-11, atol=1e-12 * np.abs(f_r).max())


@pytest.mark.kernels
def test_zero_net_force_and_rigid_invariance(mesh):
    rng = np.random.default_rng(2)
    d = mesh.dim
    s_lam = rng.normal(size=mesh.n_elem)
    s_mu = rng.normal(size=(mesh.n_elem, len(STRAIN_W[d])))
    f = kernels.element_force(mesh.conn, mesh.grads, mesh.vol, s_lam, s_mu, mesh.n_dof)
    fn = f.reshape(-1, d)
    scale = np.abs(fn).max()
    np.testing.assert_allclose(fn.sum(axis=0), 0.0, atol=1e-12 * scale)
    # zero net moment (the stress is symmetric)
    x = mesh.coords
    if d == 3:
        M = np.cross(x, fn).sum(axis=0)
    else:
        M = (x[:, 0] * fn[:, 1] - x[:, 1] * fn[:, 0]).sum()
    np.testing.assert_allclose(M, 0.0, atol=1e-12 * scale)
    # infinitesimal rigid motions produce no strain
    W = rng.normal(size=(d, d))
    W = W - W.T
    u = (x @ W.T + rng.normal(size=d)).ravel()
    th, ep = kernels.element_strain(u, mesh.conn, mesh.grads)
    assert np.max(np.abs(th)) < 1e-12 and np.max(np.abs(ep)) < 1e-12


@pytest.mark.kernels
def test_assembled_operators_energy(mesh):
    """(1/2) u^T (lambda J_lambda + mu J_mu) u = sum V (lambda/2 tr(eps)^2 + mu eps:eps)."""
    rng = np.random.default_rng(3)
    d = mesh.dim
    u = rng.normal(size=mesh.n_dof)
    lam, mu = 2.7, 1.1
    K = mesh.assemble(lam, mu)
    th, ep = kernels.element_strain(u, mesh.conn, mesh.grads)
    energy = np.sum(mesh.vol * (lam / 2 * th**2 + mu * (ep**2 @ STRAIN_W[d])))
    np.testing.assert_allclose(0.5 * u @ (K @ u), energy, rtol=1e-12)
    assert abs(K - K.T).max() < 1e-12 * abs(K).max()


def test_dense_assembly_equals_sparse(mesh):
    np.testing.assert_allclose(mesh.assemble_dense(1.7, 0.3), mesh.assemble(1.7, 0.3).toarray(), rtol=0, atol=1e-14)


@pytest.mark.parametrize("path", ["numpy", "kernel"])
def test_worst_volume_ratio_matches_numpy_determinants(mesh, path):
    from rheobatch.mesh import worst_volume_ratio
    # the numba kernel (the caller's choice, or a large mesh), or its numpy twin
    u = np.random.default_rng(3).normal(0.0, 0.3 * mesh.height, mesh.n_dof)
    ue = u.reshape(-1, mesh.dim)[mesh.conn]
    det = np.linalg.det(np.eye(mesh.dim)[None] + np.einsum("eai,eaj->eij", ue, mesh.grads))
    e, d = worst_volume_ratio(mesh, u, kernel=path == "kernel")
    assert e == int(np.argmin(det)) and d == pytest.approx(det.min(), rel=1e-12)


def test_the_inversion_checks_loop_is_the_callers_or_the_meshs_never_the_processs(monkeypatch):
    """Determinism: worst_volume_ratio takes the kernel when the caller says kernel=True, numpy
    when it says False, and by default by the mesh's size alone; whether this process has
    started numba (config.numba_started, which it once consulted) plays no part."""
    from rheobatch import config
    from rheobatch.mesh import worst_volume_ratio
    m = box3d(2, 2, 2, 0.01, 0.01, 0.01)
    u = np.zeros(m.n_dof)  # undeformed: numpy's ratio is exactly 1
    monkeypatch.setattr(kernels, "_worst_volume_ratio", lambda *a: (0, 2.0))  # a stand-in that says it ran
    for started in (True, False):
        monkeypatch.setattr(config, "numba_started", lambda: started)
        assert worst_volume_ratio(m, u) == (0, 1.0)
        assert worst_volume_ratio(m, u, kernel=False) == (0, 1.0)
        assert worst_volume_ratio(m, u, kernel=True) == (0, 2.0)
    monkeypatch.setattr(config, "NUMPY_CHECK_MAX_ELEMENTS", m.n_elem - 1)
    assert worst_volume_ratio(m, u) == (0, 2.0)


def test_the_runners_inversion_check_follows_the_runs_loop(monkeypatch):
    """The runner checks a "numba" run (the library's default) with the compiled phase-end
    checks and a run with loop="auto" (the command line's) by the mesh's size: numpy on a small
    mesh; whether numba has started plays no part."""
    from rheobatch import config
    from rheobatch.simulate import simulate

    from .conftest import small_scene
    from rheobatch.kernels import checks
    seen = []
    real = checks._phase_end_checks
    monkeypatch.setattr(checks, "_phase_end_checks", lambda *a: seen.append(1) or real(*a))
    for started in (True, False):
        monkeypatch.setattr(config, "numba_started", lambda: started)
        seen.clear()
        simulate(small_scene(), "closed-form")
        assert seen
        seen.clear()
        simulate(small_scene(), "closed-form", loop="auto")
        assert not seen


@pytest.mark.kernels
def test_local_operators_match_the_strain_operator_product():
    """The written-out element matrices against 2 V Bs^T W Bs and V b b^T built from Bs."""
    from rheobatch.mesh.box import box3d, rect2d
    from rheobatch.mesh.geometry import STRAIN_W, local_operators, symmetric_gradient_operator
    for m in (rect2d(4, 3, 0.01, 0.02), box3d(3, 4, 3, 0.01, 0.02, 0.015)):
        ne, nen, d = m.grads.shape
        b = m.grads.reshape(ne, nen * d)
        Bs = symmetric_gradient_operator(m.grads)
        jl_ref = m.vol[:, None, None] * b[:, :, None] * b[:, None, :]
        jm_ref = 2.0 * m.vol[:, None, None] * np.einsum("eci,c,ecj->eij", Bs, STRAIN_W[d], Bs)
        scale = np.abs(jm_ref).max()
        for kernel in (False, True):
            jl, jm = local_operators(m.grads, m.vol, kernel=kernel)
            np.testing.assert_allclose(jl, jl_ref, rtol=0, atol=1e-14 * scale)
            np.testing.assert_allclose(jm, jm_ref, rtol=0, atol=1e-14 * scale)


def test_describe_states_dimension_and_thickness():
    assert box3d(3, 3, 3, 0.01, 0.01, 0.01).describe() == "mesh: 3D, 48 tetrahedra, 27 nodes (box 3x3x3)"
    assert rect2d(3, 2, 0.01, 0.01, thickness=0.005).describe() == (
        "mesh: 2D plane strain, 0.005 m thick (mesh.thickness), 4 triangles, 6 nodes (rectangle 3x2)")
