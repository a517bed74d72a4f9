"""The semi-implicit / quasi-static scheme for uniform bodies, stepped in a modal basis.

Same discrete equations as the sparse element path (solvers.sparse with kernels.implicit):
implicit velocities, the exact internal-variable update, the same segments and graded
starts.  For a uniform body whose branches share one Poisson ratio they reduce to one
stiffness pattern Khat = K(E = 1 Pa) and one lumped mass pattern M1 (rho = 1), so the
generalised eigenvectors of (Khat_II, M1_II) over the interior free DOFs diagonalise the
system matrix of every step size at once: one eigendecomposition replaces one
factorisation per step size, and a step costs O(n) instead of O(nnz(L)).  While the plate is
prescribed it drives the modes through the coupling Khat_TI; the release steps in a second
basis, that of the release's free DOFs (interior and plate, Khat_FF and M1_FF), where the
plate's DOFs are modal too and nothing couples: the state is carried across by one
M1-projection at the release start (exact: both bases are complete on their DOF sets).  The
bases depend only on the mesh, the boundary conditions and the Poisson ratio, so they are
cached with the mesh (sweeps over E, c1, c2 and density reuse them).  Their cost is cubic in
the free DOFs, so `auto` takes this path only for small meshes (config.MAX_MODAL_FREE, a
measured crossover).

A mirror symmetry of the mesh, the boundary conditions and the load (Basis.mirror, symmetric)
splits each basis into even and odd modes; the load drives the even ones only, so a
symmetric run steps those alone.
"""
from __future__ import annotations

import weakref
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .. import config
from .._cache import one_blas_thread
from ..errors import SimulationError
from ..kernels.types import ModalBasis, ModalState, ModalSteps
from ..models import Material, lame
from ..models.exact import A1, A2, ETA, KAP, N_COEF
from ..steps import record_arrays
from . import common, modal_numpy
from .base import SetOutput, SetStats
from .modal_records import _Records, _record_buffers, _scratch, nodal

NAME = "modal"
DEFERS_HISTORY = True  # a kept history stays modal records until it is read (solvers.base)
SCALED = np.zeros(N_COEF)  # the rows that carry the Lame factor (omx and cr do not)
SCALED[[A1, A2, KAP, ETA]] = 1.0


@dataclass(frozen=True, eq=False)
class Basis:
    """Everything a modal run needs that depends only on mesh, BCs and Poisson ratio: the modes
    of one set of modal DOFs I, and their coupling to the prescribed DOFs T that move."""

    I: np.ndarray  # modal DOFs: the interior free DOFs, or the release's free DOFs
    T: np.ndarray  # plate push-axis DOFs while prescribed (none for the release basis)
    lam: np.ndarray  # (nI,) eigenvalues of (Khat_II, M1_II) (unit E and density)
    Phi: np.ndarray  # (nI, nI) M1-orthonormal eigenvectors
    BTt: np.ndarray  # (nT, nI) Khat_TI Phi
    R_I: np.ndarray  # (nb, nI) Khat_bI Phi: support forces of modal stresses
    R_T: np.ndarray  # (nb, nT) Khat_bT
    mirror: tuple | None = None  # (fixed, pair, image, s, ve, vo): Phi in its even/odd blocks
    rec_images: np.ndarray | None = None  # the mirror image of each recorded DOF (positions)

    def nodal(self, Q: np.ndarray, out: np.ndarray | None = None, compiled: bool = False) -> np.ndarray:
        """Interior nodal values Q Phi^T (rows, nI) of modal coordinates Q (rows, nI), written
        into out[:, I] when out (rows, ndof) is given (nodal())."""
        return nodal(self.projection(False), Q, out, compiled)

    def projection(self, even: bool) -> tuple:
        """(I, T, Phi or None, mirror or None): what nodal() needs, of the even modes alone
        with `even` (no odd block: a forked worker sends a tenth of the basis's arrays), the
        same tuple for every run, so a worker sends it once for all its sets of this basis."""
        held = self._projections
        if even not in held:
            mir = self.mirror
            held[even] = (self.I, self.T, self.Phi if mir is None else None,
                          None if mir is None else (*mir[:5], None) if even else mir)
        return held[even]

    @cached_property
    def _projections(self) -> dict:
        return {}

    @property
    def n_even(self) -> int | None:
        """The number of even modes (the first columns of Phi) under the mirror symmetry, or None."""
        return None if self.mirror is None else self.mirror[4].shape[1]

    @cached_property
    def even(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(lam, BTt, R_I) of the even modes alone, contiguous (a symmetric run's basis)."""
        n = self.n_even
        return (np.ascontiguousarray(self.lam[:n]), np.ascontiguousarray(self.BTt[:, :n]),
                np.ascontiguousarray(self.R_I[:, :n]))

    def forces(self, sig: np.ndarray, sigT: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """(rows, nb) support forces of modal and plate-DOF stresses (sig of all modes, or of
        the even ones alone: a symmetric state, whose force at a recorded DOF equals that at
        its mirror image, so only one of each pair is formed), written into out (rows, nb,
        C-contiguous) when given."""
        if sig.shape[1] == len(self.lam):
            f = sig @ self.R_I.T + sigT @ self.R_T.T
        elif self.rec_images is None:
            f = sig @ self.even[2].T + sigT @ self.R_T.T
        else:
            own, rest, R_own, RT_own, source = self.even_records
            if RT_own is None:  # the support does not touch the plate's DOFs: their map is zero
                f = np.matmul(sig, R_own.T, out=_scratch("forces", (sig.shape[0], len(own))))
            else:
                f = sig @ R_own.T + sigT @ RT_own.T
            # each recorded DOF's column: its own, or its mirror image's (one gather, no scatter)
            return np.take(f, source, axis=1, out=out)
        if out is None:
            return f
        out[...] = f
        return out

    @cached_property
    def even_records(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(own, rest, R_I, R_T, source): the recorded DOFs that are their own image or the first
        of a pair, the others (second of a pair), the rows of the even modes' and the plate's
        force maps for the first (R_T None where it is zero: a support away from the plate;
        the product it skips adds exact zeros), and for every recorded DOF the position
        within `own` of its force (its own, or its image's)."""
        i = np.arange(len(self.rec_images))
        own, rest = np.flatnonzero(self.rec_images >= i), np.flatnonzero(self.rec_images < i)
        RT = np.ascontiguousarray(self.R_T[own])
        at = np.full(len(i), -1, np.int64)
        at[own] = np.arange(len(own))
        source = np.where(self.rec_images >= i, at, at[self.rec_images])
        return (own, rest, np.ascontiguousarray(self.even[2][own]), (RT if np.any(RT != 0) else None), source)


def unit_mass(mesh) -> np.ndarray:
    """(ndof,) lumped nodal masses for density 1 kg/m^3."""
    return np.repeat(mesh.lumped_volume, mesh.dim)


def applies(plan, materials) -> str | None:
    """None if the modal path can run the plan for these materials, else the reason it cannot."""
    held = _APPLIES.get(plan)
    if held is None:
        held = _APPLIES[plan] = _applies_to_plan(plan)
    first, released = held
    if first:  # the plan's reasons come before the materials'
        return first
    for mat in materials:
        if not mat.uniform:
            return "needs a uniform body (non-uniform material)"
        if mat.poisson() is None:
            return "needs a uniform body (branches with different Poisson ratios)"
    I = plan.free_sets[0]
    if len(I) > config.MAX_MODAL_FREE:  # read at every call: config's crossovers can change
        return f"needs a uniform body ({len(I)} free DOFs > {config.MAX_MODAL_FREE})"
    return released


def _applies_to_plan(plan) -> tuple[str | None, str | None]:
    """(why the modal path cannot run the plan at all, why it cannot step its release) for any
    material (applies(): formed once per plan)."""
    from ..protocols import unsupported
    why = unsupported(plan, NAME)
    if why:
        return why, None
    if plan.effects.large_strain:
        return "is small-strain (effects.large_strain = true)", None
    if not np.array_equal(np.union1d(plan.free_sets[0], plan.plate_dofs), plan.free_sets[1]):  # pragma: no cover
        return None, "needs a uniform body (release frees more than the plate's push-axis DOFs)"
    return None, None


_APPLIES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # plan -> _applies_to_plan(plan)


def basis(plan, nu: float) -> Basis:
    """The basis of the interior free DOFs (push and keep), coupled to the plate."""
    return plan.mesh.cached(("modal-basis", common.bc_key(plan), float(nu)),
                            lambda: _pinned(_basis, plan, nu, plan.free_sets[0], plan.plate_dofs))


def release_basis(plan, nu: float) -> Basis:
    """The basis of the release's free DOFs (interior and plate), coupled to nothing."""
    return plan.mesh.cached(("modal-release-basis", common.bc_key(plan), float(nu)),
                            lambda: _pinned(_basis, plan, nu, plan.free_sets[1], np.zeros(0, np.int64)))


def transfer(plan, nu: float, even: bool) -> tuple[np.ndarray, np.ndarray]:
    """(G, C): a state of the push basis b (modal q, nodal plate uT) in the release basis f,
    q_f = G q + C uT: the M1-projection of the nodal field, G = Phi_f^T M1 Phi_b on the
    interior rows, C = Phi_f^T M1 on the plate rows; with `even`, between the even modes
    alone (both bases order them first, and they map to each other)."""
    def make():
        b, f = basis(plan, nu), release_basis(plan, nu)
        m1 = unit_mass(plan.mesh)
        pos = np.searchsorted(f.I, b.I)
        pos_T = np.searchsorted(f.I, b.T)
        G = (f.Phi[pos] * m1[b.I, None]).T @ b.Phi
        C = (f.Phi[pos_T] * m1[b.T, None]).T
        if even:
            G, C = G[:f.n_even, :b.n_even], C[:f.n_even]
        return np.ascontiguousarray(G), np.ascontiguousarray(C)
    return plan.mesh.cached(("modal-transfer", common.bc_key(plan), float(nu), even), lambda: _pinned(make))


def _pinned(fn, *args):
    """fn(*args) with BLAS on one thread (a basis's bits must not depend on the caller)."""
    with one_blas_thread():
        return fn(*args)


def _basis(plan, nu: float, I: np.ndarray, T: np.ndarray) -> Basis:
    m = plan.mesh
    bdofs = plan.record_dofs
    lf, mf = lame(1.0, nu)
    K = m.assemble_dense(float(lf), float(mf))  # a few hundred DOFs: dense slicing is cheapest
    m1 = unit_mass(m)
    s = 1.0 / np.sqrt(m1[I])
    sym = m.cached(("mirror", plan.bc_key(), len(I)),
                   lambda: _mirror(m, m1, I, T, plan.scene.boundary.axis, bdofs))
    perm, images = sym if sym is not None else (None, None)
    lam, psi, halves = _eigh_with_mirror(s[:, None] * K[np.ix_(I, I)] * s[None, :], perm)
    if lam.min() <= 0:
        raise SimulationError("the interior stiffness is not positive definite (degenerate mesh or material)")
    Phi = s[:, None] * psi
    Kb = K[bdofs]
    return Basis(I=I, T=T, lam=lam, Phi=Phi, BTt=np.ascontiguousarray(K[np.ix_(T, I)] @ Phi),
                 R_I=np.ascontiguousarray(Kb[:, I] @ Phi), R_T=np.ascontiguousarray(Kb[:, T]),
                 mirror=None if halves is None else (*halves[:3], s, *halves[3:]), rec_images=images)


def _mirror(mesh, m1: np.ndarray, I: np.ndarray, T: np.ndarray, axis: int, rec: np.ndarray):
    """The reflection that swaps the two lateral axes, as (a permutation of the modal DOFs
    (positions within I), the image of each recorded DOF (positions within rec, or None when
    the support is not symmetric)), if it maps the mesh, both stiffness operators, the masses
    and the DOF sets onto themselves (3D boxes with a square cross-section: the main-diagonal
    tetrahedra are symmetric under x <-> z); else None.  It holds for every Poisson ratio when
    it holds for J_lambda and J_mu."""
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
    at = np.full(len(dof), -1)
    at[rec] = np.arange(len(rec))
    images = at[dof[rec]]
    return pos[dof[I]], (images if np.all(images >= 0) else None)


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


def steps_arrays(plan, segs, c: np.ndarray, T: np.ndarray) -> ModalSteps:
    """The kernel's per-segment arrays (c: the segments' scalar coefficients; T: the prescribed
    DOFs that move)."""
    eff = plan.effects
    omega = eff.omega if eff.constraints == "lagrange" else 0.0
    rec, rec_off = record_arrays(segs)
    n = len(segs)
    return ModalSteps(n_steps=np.array([s.n_steps for s in segs], np.int64), dt=np.array([s.dt for s in segs]),
                      rec=rec, rec_off=rec_off, cont=np.array([s.cont for s in segs], np.bool_),
                      omega=np.full(n, omega), c=c, vcT=np.stack([s.vc[T] for s in segs]).reshape(n, len(T)),
                      gcT=np.stack([s.gc0[T] for s in segs]).reshape(n, len(T)))


def parts(plan, material: Material, segs) -> list:
    """[(basis, first segment, end segment)]: the push basis while the plate is prescribed,
    the release basis from the release on."""
    nu = material.poisson()
    n_held = next((i for i, s in enumerate(segs) if s.free_id != 0), len(segs))
    if any(s.free_id == 0 for s in segs[n_held:]):  # pragma: no cover
        raise RuntimeError("internal: the modal path steps a prescribed plate after a release")
    out = [(basis(plan, nu), 0, n_held)] if n_held else []
    if n_held < len(segs):
        out.append((release_basis(plan, nu), n_held, len(segs)))
    return out


def symmetric(plan, bases) -> bool:
    """Whether the run stays in the even modes: a mirror symmetry maps the mesh, the operators
    and the DOF sets onto themselves (Basis.mirror), and the load is invariant under it (every
    plate DOF is prescribed alike in every phase, as the plan does: one velocity and position
    per phase, from which the segments' follow).  The state starts at rest, so the odd modes
    are never driven (their forcing BTt^T z_T vanishes for a symmetric z_T, and the even modes
    of the push basis carry over to even modes of the release basis); stepping them would only
    carry round-off, about 1e-16 of the response."""
    if any(b.mirror is None for b in bases):
        return False
    alike = _PLATE_ALIKE.get(plan)
    if alike is None:
        T = plan.plate_dofs
        alike = _PLATE_ALIKE[plan] = all(np.all(p.vc[T] == p.vc[T[0]]) and np.all(p.gc0[T] == p.gc0[T[0]])
                                         for p in plan.phases)
    return alike


_PLATE_ALIKE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # plan -> every plate DOF prescribed alike


def carried(plan, nu: float, st: ModalState, even: bool) -> ModalState:
    """The push basis's state (modal q, p, om; nodal plate uT, vT, wT) in the release basis."""
    G, C = transfer(plan, nu, even)
    return ModalState(G @ st.q + C @ st.uT, G @ st.p + C @ st.vT, st.om @ G.T + st.wT @ C.T, np.zeros(0), np.zeros(0),
                      np.zeros((st.om.shape[0], 0)))


def run_set(plan, material: Material, out: SetOutput) -> SetStats:
    """One material on the step plan of rheobatch.steps (see solvers.base); with
    out.defer_history, its history as the kept run's modal records (modal_records.ModalHistory)."""
    last = []

    def segments(segs, coef):
        t_out, stats, done = _run_segments(plan, material, segs, coef, out)
        last[:] = [done]  # the last run is the one kept (steps.run_checked)
        return t_out, stats, done
    st = common.run_stepped_records(plan, material, out, segments)
    st.history = last[0].deferred
    return st


def _run_segments(plan, material: Material, segs, coef: np.ndarray, out: SetOutput):
    """Steps the segments; returns (record times, {"time_loop": the loop that ran, "modes":
    which}, the run's _Records).  out.loop: "numba", "numpy" or "auto" (modal_numpy.choose:
    numpy for a small run, which ends before numba would have started).  Called with BLAS on
    one thread (runner.run)."""
    nu = material.poisson()
    slot = material.slots(plan.effects)[0][0]
    rho = float(material.regions[0].density) if plan.inertia else 0.0
    c = scalar_coefficients(coef, nu)
    stretches = parts(plan, material, segs)
    even = symmetric(plan, [b for b, _, _ in stretches])
    n_slot = max(0, int(slot.max()) + 1) if len(slot) else 0
    loop = out.loop
    if loop == "auto":
        loop = modal_numpy.choose(int(sum(s.n_steps for s in segs)), len(stretches[0][0].lam))
    if loop == "numpy":
        step = modal_numpy.run_modal
    else:
        from ..kernels import modal as mk
        step = mk._run_modal
    t_out = np.empty(len(plan.times))
    done = _Records(plan, out.rows, loop == "numba", out.defer_history)
    st, t, g = None, 0.0, 0
    for k, (b, i0, i1) in enumerate(stretches):
        lam, BTt = (b.even[0], b.even[1]) if even else (b.lam, b.BTt)
        n, nT = len(lam), len(b.T)
        sub = segs[i0:i1]
        n_rec = 1 + sum(s.n_out for s in sub)  # row 0: the state at the start
        rec = _record_buffers(k, n_rec, n, nT)
        if st is None:
            st = ModalState(np.zeros(n), np.zeros(n), np.zeros((n_slot, n)), np.zeros(nT), np.zeros(nT),
                            np.zeros((n_slot, nT)))
        else:
            st = carried(plan, nu, st, even)
        step(ModalBasis(lam, BTt), steps_arrays(plan, sub, c[i0:i1], b.T), slot, rho, out.extrapolate, st, rec, t)
        t += sum(s.n_steps * s.dt for s in sub)
        first = 0 if k == 0 else 1  # a later stretch's start is the previous stretch's last record
        t_out[g:g + n_rec - first] = rec.t_out[first:]
        done.parts.append((b, rec, first, g))
        g += n_rec - first
    return t_out, {"time_loop": loop, "modes": "even (mirror symmetry)" if even else "all"}, done
