"""The semi-implicit / quasi-static scheme for uniform bodies, stepped in a modal basis.

Same discrete equations as the element path (semi_implicit.run with
kernels._run_implicit): implicit velocities, the exact internal-variable
update, the same phases and graded starts.  For a uniform Eq. 1 body they
reduce to one stiffness pattern Khat = K(E = 1 Pa) and one lumped mass
pattern M1 (rho = 1), so the generalised eigenvectors of (Khat_II, M1_II)
over the interior free DOFs diagonalise the system matrix of every step
size at once: one eigendecomposition per run replaces one factorisation
per step size, and a step costs O(n) instead of O(n^2).  The basis depends
only on the mesh, the Poisson ratio and the constraints, so it is cached
per process (sweeps over E, c1, c2 and density reuse it).

modal_kernels explains the DOF sets and the step.  Bodies with more than
one material (layers) keep the element path.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import modal_kernels
from .._cache import LRU, mesh_key, one_blas_thread
from ..errors import SimulationError
from ..material import lame
from ..scene import Scene
from .plan import Phase, top_y_dofs

# eigh costs about 10x a Cholesky factorisation; past this size a run with a
# few step sizes is cheaper on the element path's dense inverses
MAX_MODAL_FREE = 1500
BASIS_CACHE = LRU(16)
MIRROR_CACHE = LRU(16)


@dataclass(frozen=True, eq=False)
class Basis:
    """Everything a modal run needs that depends only on mesh, Poisson ratio and constraints."""

    I: np.ndarray  # interior free DOFs (free in every phase)
    T: np.ndarray  # top-face y DOFs
    lam: np.ndarray  # (nI,) eigenvalues of (Khat_II, M1_II) (unit E and density)
    Phi: np.ndarray  # (nI, nI) M1-orthonormal eigenvectors
    BTt: np.ndarray  # (nT, nI) Khat_TI Phi
    KTT: np.ndarray  # (nT, nT)
    mT: np.ndarray  # (nT,) unit-density lumped masses of T
    R_I: np.ndarray  # (nb, nI) Khat_bI Phi: bottom forces of modal stresses
    R_T: np.ndarray  # (nb, nT) Khat_bT
    mirror: tuple | None = None  # (fixed, pair, image, s, ve, vo): Phi in its even/odd blocks

    def nodal(self, Q: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Interior nodal values Q Phi^T (rows, nI) of modal coordinates Q (rows, nI), written
        into out[:, I] when out (rows, ndof) is given; with a mirror symmetry as two
        half-size products (Phi is block-structured)."""
        cols = self.I if out is not None else np.arange(len(self.I))
        if out is None:
            out = np.empty((Q.shape[0], len(self.I)))
        if self.mirror is None:
            out[:, cols] = Q @ self.Phi.T
            return out
        fixed, pair, image, s, ve, vo = self.mirror
        ne, nf = ve.shape[1], len(fixed)
        Ue = Q[:, :ne] @ ve.T
        Uo = Q[:, ne:] @ vo.T
        r = np.sqrt(0.5)
        E = Ue[:, nf:]
        out[:, cols[fixed]] = Ue[:, :nf] * s[fixed]
        out[:, cols[pair]] = (E + Uo) * (r * s[pair])
        out[:, cols[image]] = (E - Uo) * (r * s[image])
        return out

    def forces(self, sig: np.ndarray, sigT: np.ndarray) -> np.ndarray:
        """(rows, nb) bottom forces of modal and top-DOF stresses."""
        return sig @ self.R_I.T + sigT @ self.R_T.T


def unit_mass(scene: Scene) -> np.ndarray:
    """(ndof,) lumped nodal masses for density 1 kg/m^3."""
    return np.repeat(scene.mesh.lumped_volume, scene.mesh.dim)


def eligible(scene: Scene, base: list[Phase]) -> str | None:
    """None if the modal path applies to this scene, else the reason it does not."""
    if not scene.material.uniform:
        return "non-uniform material"
    T = top_y_dofs(scene)
    I = base[0].free
    if len(I) > MAX_MODAL_FREE:
        return f"{len(I)} free DOFs > {MAX_MODAL_FREE}"
    IT = np.union1d(I, T)
    outside = np.setdiff1d(np.arange(scene.mesh.n_dof), T)
    for p in base:
        if not (np.array_equal(p.free, I) or np.array_equal(p.free, IT)):
            return f"phase {p.name}: free set is neither the interior nor interior + top"
        if np.any(p.vc[outside] != 0) or np.any(p.gc0[outside] != 0):
            return f"phase {p.name}: moving constraints outside the top face"
    return None


def basis(scene: Scene, I: np.ndarray, T: np.ndarray, bdofs: np.ndarray) -> Basis:
    key = (mesh_key(scene), float(scene.material.nu[0]), I.tobytes(), T.tobytes(), bdofs.tobytes())
    with one_blas_thread():
        return BASIS_CACHE.get(key, lambda: _basis(scene, I, T, bdofs))


def _basis(scene: Scene, I: np.ndarray, T: np.ndarray, bdofs: np.ndarray) -> Basis:
    m = scene.mesh
    lf, mf = lame(1.0, scene.material.nu[0])
    K = m.assemble_dense(float(lf), float(mf))  # a few hundred DOFs: dense slicing is cheapest
    m1 = unit_mass(scene)
    s = 1.0 / np.sqrt(m1[I])
    perm = MIRROR_CACHE.get((mesh_key(scene), I.tobytes(), T.tobytes()), lambda: _mirror(m, m1, I, T))
    lam, psi, halves = _eigh_with_mirror(s[:, None] * K[np.ix_(I, I)] * s[None, :], perm)
    if lam.min() <= 0:
        raise SimulationError("the interior stiffness is not positive definite (degenerate mesh or material)")
    Phi = s[:, None] * psi
    Kb = K[bdofs]
    b = Basis(I=I, T=T, lam=lam, Phi=Phi, BTt=np.ascontiguousarray(K[np.ix_(T, I)] @ Phi), KTT=K[np.ix_(T, T)],
              mT=m1[T], R_I=np.ascontiguousarray(Kb[:, I] @ Phi), R_T=np.ascontiguousarray(Kb[:, T]),
              mirror=None if halves is None else (*halves[:3], s, *halves[3:]))
    return b


def _mirror(mesh, m1: np.ndarray, I: np.ndarray, T: np.ndarray) -> np.ndarray | None:
    """The x <-> z reflection as a permutation of the interior DOFs (positions within I), if
    it maps the mesh, both stiffness operators, the masses and the DOF sets onto themselves
    (3D boxes with a square cross-section: the main-diagonal tetrahedra are symmetric under
    it).  It holds for every Poisson ratio when it holds for J_lambda and J_mu."""
    if mesh.dim != 3:
        return None
    c = mesh.coords
    q = np.round((c - c.min(axis=0)) / max(float(np.ptp(c)), 1e-300) * 1e6).astype(np.int64)
    code = lambda a: (a[:, 0] * 1_000_003 + a[:, 1]) * 1_000_003 + a[:, 2]  # noqa: E731
    c0, c1 = code(q), code(q[:, [2, 1, 0]])
    order = np.argsort(c0)
    img = order[np.clip(np.searchsorted(c0[order], c1), 0, len(c0) - 1)]
    if not np.array_equal(c0[img], c1):
        return None
    dof = (img[:, None] * 3 + np.array([2, 1, 0])[None, :]).ravel()
    pos = np.full(len(dof), -1)
    pos[I] = np.arange(len(I))
    if np.any(pos[dof[I]] < 0) or not np.array_equal(np.sort(dof[T]), np.sort(T)):
        return None
    for K in (mesh.assemble_dense(1.0, 0.0), mesh.assemble_dense(0.0, 1.0)):
        if not np.allclose(K[np.ix_(dof, dof)], K, rtol=0, atol=1e-12 * np.abs(K).max()):
            return None
    if not np.allclose(m1[dof], m1, rtol=1e-12, atol=0):
        return None
    return pos[dof[I]]


def mirror_split(perm: np.ndarray):
    """(fixed, pair, image) of a symmetry permutation (an involution): its fixed points, and
    the pairs d < Pd = image."""
    i = np.arange(len(perm))
    pair = i[perm > i]
    return i[perm == i], pair, perm[pair]


def even_block(A: np.ndarray, fixed: np.ndarray, pair: np.ndarray, image: np.ndarray):
    """(Ae, i1, i2, c): A on the even subspace, basis e_d (fixed points) and (e_d + e_Pd)/sqrt 2
    (pairs); a vector b projects to c (b[i1] + b[i2])."""
    i1 = np.concatenate([fixed, pair])
    i2 = np.concatenate([fixed, image])
    c = np.concatenate([np.full(len(fixed), 0.5), np.full(len(pair), np.sqrt(0.5))])
    S = A.take(i1, axis=0) + A.take(i2, axis=0)  # take: a third of the cost of np.ix_ here
    return c[:, None] * c[None, :] * (S.take(i1, axis=1) + S.take(i2, axis=1)), i1, i2, c


def _eigh_with_mirror(A: np.ndarray, perm: np.ndarray | None):
    """(lam, psi, halves) with A psi = psi diag(lam).  With a symmetry permutation (A[perm][:,
    perm] = A, perm an involution) A splits into half-size problems on the even and odd
    subspaces (eigh is cubic: this halves its cost here); psi is then [even | odd] and
    halves = (fixed, pair, image, ve, vo) describes it: even basis e_d (fixed points) and
    (e_d + e_Pd)/sqrt 2 (pairs d, Pd = image), odd basis (e_d - e_Pd)/sqrt 2."""
    if perm is None:
        lam, psi = np.linalg.eigh(A)
        return lam, psi, None
    n = len(A)
    fixed, pair, image = mirror_split(perm)
    r = np.sqrt(0.5)
    Ae = even_block(A, fixed, pair, image)[0]
    D = A.take(pair, axis=0) - A.take(image, axis=0)
    Ao = 0.5 * (D.take(pair, axis=1) - D.take(image, axis=1))
    le, ve = np.linalg.eigh(Ae)
    lo, vo = np.linalg.eigh(Ao)
    psi = np.zeros((n, n))
    ne = len(le)
    psi[fixed, :ne] = ve[:len(fixed)]
    psi[pair, :ne] = r * ve[len(fixed):]
    psi[image, :ne] = r * ve[len(fixed):]
    psi[pair, ne:] = r * vo
    psi[image, ne:] = -r * vo
    return np.concatenate([le, lo]), psi, (fixed, pair, image, ve, vo)


SCALED = np.array([1.0, 1.0, 0.0, 0.0, 1.0, 1.0])  # a1, a2, kap, eta carry the Lame factor; omx, cr do not


def scalar_coefficients(scene: Scene, coef: np.ndarray) -> np.ndarray:
    """(n_phase, 6) coefficients for a unit Lame pair from the element coefficients
    (n_phase, 2, 6, ne) of a uniform body, after checking they have that structure."""
    lf, mf = (float(x) for x in lame(1.0, scene.material.nu[0]))
    c = coef[:, 1, :, 0] / np.where(SCALED > 0, mf, 1.0)
    # a structural check, not a rounding one: cancellation in the coefficients of extreme
    # material ratios differs between the modes at the 1e-12 level
    scale = np.abs(coef).max(axis=(0, 3), keepdims=True) + 1e-300
    ok = np.all(np.abs(coef[:, 1] - coef[:, 1, :, :1]) <= 1e-9 * scale[:, 1])
    if lf != 0:
        ok &= np.all(np.abs(coef[:, 0] - (c * np.where(SCALED > 0, lf, 1.0))[:, :, None]) <= 1e-9 * scale[:, 0])
    if not ok:
        raise RuntimeError("internal: element coefficients of a uniform body are not proportional")
    return np.ascontiguousarray(c)


def phase_arrays(scene: Scene, plist: list[Phase], c: np.ndarray, b: Basis, rho: float):
    """Per-phase arrays in the order _run_modal takes them (after flow)."""
    nT = len(b.T)
    tfree = np.array([len(p.free) > len(b.I) for p in plist], np.bool_)
    S, sidx, seen = [np.zeros((nT, nT))], [], {}
    for i, p in enumerate(plist):
        if not tfree[i]:
            sidx.append(0)
            continue
        key = (p.dt, tuple(c[i]))
        if key not in seen:
            a2 = c[i, 1]
            d = rho / p.dt + a2 * b.lam
            A = np.diag(rho * b.mT / p.dt) + a2 * b.KTT - a2 * a2 * (b.BTt / d) @ b.BTt.T
            seen[key] = len(S)
            S.append(np.linalg.inv(A))
        sidx.append(seen[key])
    omega = scene.effects.omega if scene.effects.constraints == "lagrange" else 0.0
    return (np.array([p.n_steps for p in plist], np.int64), np.array([p.dt for p in plist]),
            np.array([p.rec for p in plist], np.int64), np.array([p.rec_off for p in plist], np.int64),
            np.array([p.cont for p in plist], np.bool_), c, tfree, np.stack(S), np.array(sidx, np.int64),
            np.stack([p.vc[b.T] for p in plist]), np.stack([p.gc0[b.T] for p in plist]),
            np.full(len(plist), omega))


def run(scene: Scene, base: list[Phase], plist: list[Phase], coef: np.ndarray, inertia: bool, extrapolate: bool,
        a) -> None:
    """Fill the run arrays `a` (state.RunArrays: t_out, f_out, u and, if it has rows, u_out)."""
    b = basis(scene, base[0].free, top_y_dofs(scene), a.bdofs)
    rho = float(scene.material.rho[0]) if inertia else 0.0
    args = phase_arrays(scene, plist, scalar_coefficients(scene, coef), b, rho)
    nI, nT = len(b.I), len(b.T)
    nt = a.t_out.shape[0]
    store_u = a.u_out.shape[0] > 0
    q, p, om = np.zeros(nI), np.zeros(nI), np.zeros(nI)
    uT, vT, wT = np.zeros(nT), np.zeros(nT), np.zeros(nT)
    sig = np.empty((nt, nI))
    sigT = np.empty((nt, nT))
    q_out = np.empty((nt if store_u else 0, nI))
    uT_out = np.empty((nt if store_u else 0, nT))
    modal_kernels._run_modal(b.lam, b.BTt, b.KTT, b.mT, rho, scene.effects.plastic_flow, *args,
                             extrapolate, q, p, om, uT, vT, wT, a.t_out, sig, sigT, q_out, uT_out)
    with one_blas_thread():
        b.nodal(q[None], a.u[None])
        a.u[b.T] = uT
        if store_u:
            b.nodal(q_out, a.u_out)
            a.u_out[:, b.T] = uT_out
        a.f_out[:] = b.forces(sig, sigT)
