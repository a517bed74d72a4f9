"""The large-strain element kernel (kernels/finite.py): against a plain-numpy neo-Hookean force,
its tangent against central differences, objectivity, the patch test and the small-strain limit
(the linear element)."""
import numpy as np
import pytest
import scipy.sparse as sp

from rheobatch.effects import Effects
from rheobatch.kernels import finite as kf
from rheobatch.mesh import Mesh, box3d, rect2d
from rheobatch.models import Branch, Material, RegionMaterial
from rheobatch.models.exact import lame

E, NU = 300.0, 0.35
SPRING = Material((RegionMaterial((Branch("spring", (E,), NU),), 1000.0),))
VISCOUS = Material((RegionMaterial((Branch.three_element(300.0, 200.0, 500.0, 0.35),
                                    Branch("voigt", (100.0, 50.0), 0.3)), 1000.0),))


def unstructured(dim, seed=0):
    """A box with its interior nodes moved at random: no two elements alike."""
    m = box3d(4, 4, 4, 0.01, 0.01, 0.01) if dim == 3 else rect2d(5, 5, 0.01, 0.01)
    x = m.coords.copy()
    lo, hi = x.min(0), x.max(0)
    inner = np.all((x > lo + 1e-9) & (x < hi - 1e-9), axis=1)
    x[inner] += np.random.default_rng(seed).uniform(-0.003, 0.003, (int(inner.sum()), dim))
    return Mesh(x, m.conn, node_sets=dict(m.node_sets))


class Kernel:
    """The kernel on a whole mesh, every DOF free (emap = the mesh pattern's positions)."""

    def __init__(self, mesh, material, dt=0.1, balance="end", state=None):
        self.m = mesh
        self.coef = material.coefficients(Effects(), [dt], balance=balance)[0]
        self.slot, n_slot = material.slots(Effects())
        self.dt = dt
        self.mean = balance == "mean"
        ne, ns = mesh.n_elem, mesh.n_strain
        self.region = np.zeros(ne, np.int64)
        rng = np.random.default_rng(1)
        self.thD = np.zeros((ne, n_slot)) if state is None else rng.normal(size=(ne, n_slot)) * state
        self.epD = np.zeros((ne, n_slot, ns)) if state is None else rng.normal(size=(ne, n_slot, ns)) * state
        self.th, self.ep = np.zeros(ne), np.zeros((ne, ns))
        self.rate = (np.zeros(ne), np.zeros((ne, ns)))
        self.indptr, self.indices, emap = mesh.pattern
        self.emap = np.array(emap)  # writable, as the solver passes it: one compiled specialization
        self.un = np.zeros(mesh.n_dof)

    def at(self, un):
        """Take un as the step's start (its measures become e_n)."""
        self.un = un.copy()
        self._run(kf.MEASURE, un)
        return self

    def _run(self, what, u1, w=0.0):
        m = self.m
        data = np.zeros(len(self.indices) + 1)
        f = np.zeros(m.n_dof)
        bad = kf._pass(what, m.conn, m.grads, m.vol, self.coef, self.region, self.slot, self.un, u1, self.th,
                       self.ep, self.thD, self.epD, *self.rate, *self.rate, *self.rate, self.dt, w, self.mean,
                       self.emap, data, f)
        assert bad == -1
        return f, sp.csr_matrix((data[:-1], self.indices, self.indptr), shape=(m.n_dof, m.n_dof))

    def force(self, u1):
        return self._run(kf.FORCE, u1)[0]

    def tangent(self, u1):
        return self._run(kf.TANGENT, u1)[1].toarray()


def neo_hookean_force(mesh, u, lam, mu):
    """f_a = sum_e V P G_a with P = mu (F - F^-T) + lam ln J F^-T, per element in numpy."""
    d = mesh.dim
    f = np.zeros(mesh.n_dof)
    U = u.reshape(-1, d)
    for e, nodes in enumerate(mesh.conn):
        G = mesh.grads[e]
        F = np.eye(d) + U[nodes].T @ G  # plane strain: F_zz = 1, and the in-plane P is this
        Fit = np.linalg.inv(F).T
        P = mu * (F - Fit) + lam * np.log(np.linalg.det(F)) * Fit
        for a, n in enumerate(nodes):
            f[n * d:(n + 1) * d] += mesh.vol[e] * P @ G[a]
    return f


def random_u(mesh, scale, seed=2):
    return np.random.default_rng(seed).normal(size=mesh.n_dof) * scale


@pytest.mark.parametrize("dim", [2, 3])
def test_spring_force_is_the_neo_hookean_force(dim):
    m = unstructured(dim)
    u = random_u(m, 3e-4)  # element strains of ~10 %
    lam, mu = lame(E, NU)
    want = neo_hookean_force(m, u, float(lam), float(mu))
    got = Kernel(m, SPRING).at(np.zeros(m.n_dof)).force(u)
    assert np.max(np.abs(got - want)) < 1e-11 * np.max(np.abs(want))


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("balance", ["end", "mean"])
def test_tangent_against_central_differences(dim, balance):
    """End balance: the exact tangent.  Mean balance: the symmetric approximation, off by
    O(|F_n+1 - F_n|): a ten times smaller step is ten times closer."""
    m = unstructured(dim)
    un = random_u(m, 5e-4)
    errs = []
    for step in (1e-5, 1e-6):
        k = Kernel(m, VISCOUS, balance=balance, state=1e-2).at(un)
        u1 = un + random_u(m, step, seed=3)
        K = k.tangent(u1)
        h = 1e-8
        fd = np.empty_like(K)
        for j in range(m.n_dof):
            e = np.zeros(m.n_dof)
            e[j] = h
            fd[:, j] = (k.force(u1 + e) - k.force(u1 - e)) / (2 * h)
        np.testing.assert_allclose(K, K.T, rtol=0, atol=1e-12 * np.abs(K).max())
        errs.append(np.abs(K - fd).max() / np.abs(K).max())
    if balance == "end":
        assert max(errs) < 1e-6
    else:
        assert 7 < errs[0] / errs[1] < 14 and errs[1] < 2e-3


def rotation(dim, axis=2):
    if dim == 2:
        return np.array([[0.0, -1.0], [1.0, 0.0]])
    R = np.zeros((3, 3))
    i, j = [a for a in range(3) if a != axis]
    R[i, j], R[j, i], R[axis, axis] = -1.0, 1.0, 1.0
    return R


@pytest.mark.parametrize("dim", [2, 3])
def test_rigid_rotation_of_90_degrees_gives_no_force(dim):
    m = unstructured(dim)
    Q = rotation(dim)
    u = (m.coords @ Q.T - m.coords).ravel()
    k = Kernel(m, VISCOUS, state=None).at(np.zeros(m.n_dof))
    f = k.force(u)
    # the scale: the force of a 1 % strain of the same body
    ref = np.max(np.abs(k.force((0.01 * m.coords).ravel())))
    assert np.max(np.abs(f)) < 1e-13 * ref


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("balance", ["end", "mean"])
def test_rotating_a_deformed_state_rotates_its_forces(dim, balance):
    """The stress is a functional of C alone: rotating both configurations of a step (and the
    branch states, which live in the reference configuration, stay) rotates every nodal force."""
    m = unstructured(dim)
    Q = rotation(dim, axis=0)
    un = random_u(m, 5e-4)
    u1 = un + random_u(m, 2e-4, seed=4)
    turn = lambda u: ((m.coords + u.reshape(-1, dim)) @ Q.T - m.coords).ravel()  # noqa: E731
    a = Kernel(m, VISCOUS, balance=balance, state=1e-2).at(un)
    f = a.force(u1).reshape(-1, dim)
    b = Kernel(m, VISCOUS, balance=balance, state=1e-2).at(turn(un))
    g = b.force(turn(u1)).reshape(-1, dim)
    assert np.max(np.abs(g - f @ Q.T)) < 1e-12 * np.max(np.abs(f))


@pytest.mark.parametrize("dim", [2, 3])
def test_patch_test_homogeneous_deformation_on_an_unstructured_mesh(dim):
    """Boundary nodes moved by a homogeneous 25 % deformation, the interior solved by Newton
    (naive, in scipy): the interior reproduces the homogeneous field, and the interior nodal
    forces of the exact field vanish."""
    m = unstructured(dim, seed=5)
    Fh = np.eye(dim) + np.array([[-0.25, 0.1, 0.05], [0.08, 0.2, -0.1], [0.0, 0.12, -0.15]])[:dim, :dim]
    exact = (m.coords @ Fh.T - m.coords).ravel()
    x = m.coords
    lo, hi = x.min(0), x.max(0)
    inner = np.flatnonzero(np.all((x > lo + 1e-9) & (x < hi - 1e-9), axis=1))
    free = (inner[:, None] * dim + np.arange(dim)).ravel()
    k = Kernel(m, SPRING).at(np.zeros(m.n_dof))
    assert np.max(np.abs(k.force(exact)[free])) < 1e-12 * np.max(np.abs(k.force(exact)))
    u = exact.copy()
    u[free] += random_u(m, 3e-4, seed=6)[free]  # the interior disturbed by ~5 % of an element
    for _ in range(30):
        r = k.force(u)[free]
        if np.max(np.abs(r)) < 1e-13 * np.max(np.abs(k.force(exact))):
            break
        K = k.tangent(u)[np.ix_(free, free)]
        u[free] -= np.linalg.solve(K, r)
    assert np.max(np.abs(u - exact)) < 1e-12 * np.max(np.abs(exact))


@pytest.mark.parametrize("dim", [2, 3])
def test_small_strain_is_the_linear_element(dim):
    """At strains of 1e-7 the force is the linear element's K u to a relative 1e-6 (the rest is
    the geometric term, of the order of the strain), and the tangent at rest is K exactly."""
    m = unstructured(dim)
    lam, mu = (float(x) for x in lame(E, NU))
    K = (lam * m.J_lambda + mu * m.J_mu).toarray()
    k = Kernel(m, SPRING).at(np.zeros(m.n_dof))
    np.testing.assert_allclose(k.tangent(np.zeros(m.n_dof)), K, rtol=0, atol=1e-12 * np.abs(K).max())
    for scale in (1e-9, 1e-11):
        u = random_u(m, scale)
        f, lin = k.force(u), K @ u
        assert np.max(np.abs(f - lin)) < 1e-6 * np.max(np.abs(lin))
