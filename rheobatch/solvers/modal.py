"""The semi-implicit / quasi-static scheme for uniform bodies, stepped in a modal basis.

Same discrete equations as the sparse element path (solvers.sparse with kernels.implicit):
implicit velocities, the exact internal-variable update, the same segments and graded
starts.  For a uniform body whose branches share one Poisson ratio they reduce to one
stiffness pattern Khat = K(E = 1 Pa) and one lumped mass pattern M1 (rho = 1), so the
generalised eigenvectors of (Khat_II, M1_II) over the interior free DOFs diagonalise the
system matrix of every step size at once: one eigendecomposition replaces one
factorisation per step size, and a step costs O(n) instead of O(nnz(L)).  The basis depends
only on the mesh, the boundary conditions and the Poisson ratio, so it is cached with the
mesh (sweeps over E, c1, c2 and density reuse it).  Its cost is cubic in the interior DOFs,
so `auto` takes it only for small meshes (config.MAX_MODAL_FREE, a measured crossover).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import config
from .._cache import one_blas_thread
from ..errors import SimulationError
from ..kernels.types import ModalBasis, ModalRecord, ModalState, ModalSteps
from ..models import Material, lame
from ..models.exact import A1, A2, ETA, KAP, N_COEF
from ..steps import record_arrays
from . import common, modal_numpy
from .base import SetOutput, SetStats

NAME = "modal"
SCALED = np.zeros(N_COEF)  # the rows that carry the Lame factor (omx and cr do not)
SCALED[[A1, A2, KAP, ETA]] = 1.0


@dataclass(frozen=True, eq=False)
class Basis:
    """Everything a modal run needs that depends only on mesh, BCs and Poisson ratio."""

    I: np.ndarray  # interior free DOFs (free in every phase)
    T: np.ndarray  # plate push-axis DOFs
    lam: np.ndarray  # (nI,) eigenvalues of (Khat_II, M1_II) (unit E and density)
    Phi: np.ndarray  # (nI, nI) M1-orthonormal eigenvectors
    BTt: np.ndarray  # (nT, nI) Khat_TI Phi
    KTT: np.ndarray  # (nT, nT)
    mT: np.ndarray  # (nT,) unit-density lumped masses of T
    R_I: np.ndarray  # (nb, nI) Khat_bI Phi: support forces of modal stresses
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
        """(rows, nb) support forces of modal and plate-DOF stresses."""
        return sig @ self.R_I.T + sigT @ self.R_T.T


def unit_mass(mesh) -> np.ndarray:
    """(ndof,) lumped nodal masses for density 1 kg/m^3."""
    return np.repeat(mesh.lumped_volume, mesh.dim)


def applies(plan, materials) -> str | None:
    """None if the modal path can run the plan for these materials, else the reason it cannot."""
    from ..protocols import unsupported
    why = unsupported(plan, NAME)
    if why:
        return why
    if plan.effects.large_strain:
        return "is small-strain (effects.large_strain = true)"
    for mat in materials:
        if not mat.uniform:
            return "needs a uniform body (non-uniform material)"
        if mat.poisson() is None:
            return "needs a uniform body (branches with different Poisson ratios)"
    I = plan.free_sets[0]
    if len(I) > config.MAX_MODAL_FREE:
        return f"needs a uniform body ({len(I)} free DOFs > {config.MAX_MODAL_FREE})"
    if not np.array_equal(np.union1d(I, plan.plate_dofs), plan.free_sets[1]):  # pragma: no cover
        return "needs a uniform body (release frees more than the plate's push-axis DOFs)"
    return None


def basis(plan, nu: float) -> Basis:
    mesh = plan.mesh
    key = ("modal-basis", plan.bc_key(), float(nu))
    with one_blas_thread():
        return mesh.cached(key, lambda: _basis(plan, nu))


def _basis(plan, nu: float) -> Basis:
    m = plan.mesh
    I, T, bdofs = plan.free_sets[0], plan.plate_dofs, plan.record_dofs
    lf, mf = lame(1.0, nu)
    K = m.assemble_dense(float(lf), float(mf))  # a few hundred DOFs: dense slicing is cheapest
    m1 = unit_mass(m)
    s = 1.0 / np.sqrt(m1[I])
    perm = m.cached(("mirror", plan.bc_key()), lambda: _mirror(m, m1, I, T, plan.scene.boundary.axis))
    lam, psi, halves = _eigh_with_mirror(s[:, None] * K[np.ix_(I, I)] * s[None, :], perm)
    if lam.min() <= 0:
        raise SimulationError("the interior stiffness is not positive definite (degenerate mesh or material)")
    Phi = s[:, None] * psi
    Kb = K[bdofs]
    return Basis(I=I, T=T, lam=lam, Phi=Phi, BTt=np.ascontiguousarray(K[np.ix_(T, I)] @ Phi), KTT=K[np.ix_(T, T)],
                 mT=m1[T], R_I=np.ascontiguousarray(Kb[:, I] @ Phi), R_T=np.ascontiguousarray(Kb[:, T]),
                 mirror=None if halves is None else (*halves[:3], s, *halves[3:]))


def _mirror(mesh, m1: np.ndarray, I: np.ndarray, T: np.ndarray, axis: int) -> np.ndarray | None:
    """The reflection that swaps the two lateral axes, as a permutation of the interior DOFs
    (positions within I), if it maps the mesh, both stiffness operators, the masses and the
    DOF sets onto themselves (3D boxes with a square cross-section: the main-diagonal
    tetrahedra are symmetric under x <-> z).  It holds for every Poisson ratio when it holds
    for J_lambda and J_mu."""
    if mesh.dim != 3 or axis != 1:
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


def scalar_coefficients(coef: np.ndarray, nu: float) -> np.ndarray:
    """(n_seg, n_branch, 6) coefficients for a unit Lame pair from the region coefficient table
    (n_seg, n_region, n_branch, 2, 6) of a uniform body, after checking they have that
    structure (every region equal, both modes proportional to the Lame pair)."""
    lf, mf = (float(x) for x in lame(1.0, nu))
    c = coef[:, 0, :, 1, :] / np.where(SCALED > 0, mf, 1.0)
    # a structural check, not a rounding one: cancellation in the coefficients of extreme
    # material ratios differs between the modes at the 1e-12 level
    scale = np.abs(coef).max(axis=(0, 1), keepdims=True) + 1e-300
    ok = np.all(np.abs(coef - coef[:, :1]) <= 1e-9 * scale)
    if lf != 0:
        ok &= np.all(np.abs(coef[:, 0, :, 0, :] - c * np.where(SCALED > 0, lf, 1.0)) <= 1e-9 * scale[:, 0, :, 0, :])
    if not ok:
        raise RuntimeError("internal: coefficients of a uniform body are not proportional")
    return np.ascontiguousarray(c)


def steps_arrays(plan, segs, c: np.ndarray, b: Basis, slot: np.ndarray, rho: float) -> ModalSteps:
    """The kernel's per-segment arrays, with the Schur complements of the release segments."""
    nT = len(b.T)
    tfree = np.array([s.free_id == 1 for s in segs], np.bool_)
    S, sidx, seen = [np.zeros((nT, nT))], [], {}
    for i, s in enumerate(segs):
        if not tfree[i]:
            sidx.append(0)
            continue
        key = (s.dt, tuple(c[i].ravel()))
        if key not in seen:
            a2 = c[i, :, A2].sum()
            d = rho / s.dt + a2 * b.lam
            A = np.diag(rho * b.mT / s.dt) + a2 * b.KTT - a2 * a2 * (b.BTt / d) @ b.BTt.T
            seen[key] = len(S)
            S.append(np.linalg.inv(A))
        sidx.append(seen[key])
    eff = plan.effects
    omega = eff.omega if eff.constraints == "lagrange" else 0.0
    rec, rec_off = record_arrays(segs)
    return ModalSteps(n_steps=np.array([s.n_steps for s in segs], np.int64), dt=np.array([s.dt for s in segs]),
                      rec=rec, rec_off=rec_off,
                      cont=np.array([s.cont for s in segs], np.bool_), tfree=tfree,
                      Sidx=np.array(sidx, np.int64), omega=np.full(len(segs), omega), c=c, Sinv=np.stack(S),
                      vcT=np.stack([s.vc[b.T] for s in segs]), gcT=np.stack([s.gc0[b.T] for s in segs]))


def prepare_set(plan, material: Material, segs, coef: np.ndarray):
    """(basis, steps, slot, rho) of one material."""
    nu = material.poisson()
    b = basis(plan, nu)
    slot = material.slots(plan.effects)[0][0]
    rho = float(material.regions[0].density) if plan.inertia else 0.0
    return b, steps_arrays(plan, segs, scalar_coefficients(coef, nu), b, slot, rho), slot, rho


def run_set(plan, material: Material, out: SetOutput) -> SetStats:
    """One material on the step plan of rheobatch.steps (see solvers.base)."""
    return common.run_stepped(plan, material, out, lambda segs, coef, f_out, u_out: _run_segments(
        plan, material, segs, coef, out, f_out, u_out))


def _run_segments(plan, material: Material, segs, coef: np.ndarray, out: SetOutput, f_out: np.ndarray,
                  u_out: np.ndarray) -> tuple[np.ndarray, dict]:
    """Steps the segments: fills f_out (nt, n_rec) and u_out (rows, ndof) for the records with
    out.rows >= 0; returns (record times, {"time_loop": the loop that ran}).  out.loop:
    "numba", "numpy" or "auto" (modal_numpy.choose: numpy for a small run, which ends before
    numba would have started)."""
    b, steps, slot, rho = prepare_set(plan, material, segs, coef)
    rec_rows = out.rows
    nI, nT = len(b.I), len(b.T)
    n_slot = max(0, int(slot.max()) + 1) if len(slot) else 0
    nt = len(plan.times)
    keep = np.flatnonzero(rec_rows >= 0)
    st = ModalState(np.zeros(nI), np.zeros(nI), np.zeros((n_slot, nI)), np.zeros(nT), np.zeros(nT),
                    np.zeros((n_slot, nT)))
    rec = ModalRecord(np.zeros(nt), np.empty((nt, nI)), np.empty((nt, nT)), np.empty((nt, nI)),
                      np.empty((nt, nT)))
    loop = out.loop
    if loop == "auto":
        loop = modal_numpy.choose(int(steps.n_steps.sum()), nI)
    if loop == "numpy":
        step = modal_numpy.run_modal
    else:
        from ..kernels import modal as mk
        step = mk._run_modal
    step(ModalBasis(b.lam, b.BTt, b.KTT, b.mT), steps, slot, rho, out.extrapolate, st, rec)
    rows = rec_rows[keep]
    with one_blas_thread():
        if len(keep) == nt and np.array_equal(rows, np.arange(nt)):
            b.nodal(rec.q_out, u_out)  # straight into the output: no second copy of the history
            u_out[:, b.T] = rec.uT_out
        else:
            tmp = np.zeros((len(keep), u_out.shape[1]))
            b.nodal(rec.q_out[keep], tmp)
            tmp[:, b.T] = rec.uT_out[keep]
            u_out[rows] = tmp
        f_out[:] = b.forces(rec.sig, rec.sigT)
    return rec.t_out, {"time_loop": loop}
