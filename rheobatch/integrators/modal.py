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

import json
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from .. import modal_kernels
from ..errors import SimulationError
from ..material import lame
from ..scene import Scene
from .plan import Phase, top_y_dofs

# eigh costs about 10x a Cholesky factorisation; past this size a run with a
# few step sizes is cheaper on the element path's dense inverses
MAX_MODAL_FREE = 1500
CACHE_SIZE = 16
_BASIS_CACHE: OrderedDict = OrderedDict()


@dataclass(frozen=True, eq=False)
class Basis:
    """Everything a modal run needs that depends only on mesh, Poisson ratio and constraints."""

    I: np.ndarray  # interior free DOFs (free in every phase)
    T: np.ndarray  # top-face y DOFs
    lam: np.ndarray  # (nI,) eigenvalues of (Khat_II, M1_II) [1/(kg m) ... per unit E, rho]
    Phi: np.ndarray  # (nI, nI) M1-orthonormal eigenvectors
    BTt: np.ndarray  # (nT, nI) Khat_TI Phi
    KTT: np.ndarray  # (nT, nT)
    mT: np.ndarray  # (nT,) unit-density lumped masses of T
    R_I: np.ndarray  # (nb, nI) Khat_bI Phi: bottom forces of modal stresses
    R_T: np.ndarray  # (nb, nT) Khat_bT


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
    key = (json.dumps(scene.raw["mesh"], sort_keys=True), float(scene.material.nu[0]), I.tobytes(), T.tobytes(),
           bdofs.tobytes())
    if key in _BASIS_CACHE:
        _BASIS_CACHE.move_to_end(key)
        return _BASIS_CACHE[key]
    m = scene.mesh
    lf, mf = lame(1.0, scene.material.nu[0])
    K = m.assemble(float(lf), float(mf)).tocsr()
    m1 = unit_mass(scene)
    s = 1.0 / np.sqrt(m1[I])
    KII = K[I][:, I].toarray()
    lam, psi = np.linalg.eigh(s[:, None] * KII * s[None, :])
    if lam[0] <= 0:
        raise SimulationError("the interior stiffness is not positive definite (degenerate mesh or material)")
    Phi = s[:, None] * psi
    KIT = K[I][:, T].toarray()
    Kb = K[bdofs]
    b = Basis(I=I, T=T, lam=lam, Phi=Phi, BTt=np.ascontiguousarray(KIT.T @ Phi), KTT=K[T][:, T].toarray(),
              mT=m1[T], R_I=np.ascontiguousarray(Kb[:, I] @ Phi), R_T=Kb[:, T].toarray())
    _BASIS_CACHE[key] = b
    if len(_BASIS_CACHE) > CACHE_SIZE:
        _BASIS_CACHE.popitem(last=False)
    return b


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
        bdofs: np.ndarray):
    """(t_out, f_out (nt, nb), u_final (ndof,), u_out (nt, ndof) or None)."""
    m = scene.mesh
    b = basis(scene, base[0].free, top_y_dofs(scene), bdofs)
    rho = float(scene.material.rho[0]) if inertia else 0.0
    args = phase_arrays(scene, plist, scalar_coefficients(scene, coef), b, rho)
    nI, nT = len(b.I), len(b.T)
    nt = 1 + sum(p.n_out for p in plist)
    store_u = scene.output.displacements
    q, p, om = np.zeros(nI), np.zeros(nI), np.zeros(nI)
    uT, vT, wT = np.zeros(nT), np.zeros(nT), np.zeros(nT)
    t_out = np.zeros(nt)
    f_out = np.zeros((nt, len(bdofs)))
    q_out = np.zeros((nt if store_u else 0, nI))
    uT_out = np.zeros((nt if store_u else 0, nT))
    modal_kernels._run_modal(b.lam, b.BTt, b.KTT, b.mT, b.R_I, b.R_T, rho, scene.effects.plastic_flow, *args,
                             extrapolate, q, p, om, uT, vT, wT, t_out, f_out, q_out, uT_out)
    u_final = np.zeros(m.n_dof)
    u_final[b.I] = b.Phi @ q
    u_final[b.T] = uT
    u_out = None
    if store_u:
        u_out = np.zeros((nt, m.n_dof))
        u_out[:, b.I] = q_out @ b.Phi.T
        u_out[:, b.T] = uT_out
    return t_out, f_out, u_final, u_out
