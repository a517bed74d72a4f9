"""Tangent sensitivities on the modal path (kernels.modal_tangent): a run of a uniform body and
its derivatives with respect to its moduli, viscosities and Poisson ratio, in the bases of
solvers.modal (the push basis, then the release basis), the odd modes dropped where the run is
symmetric as in the primal run.

Moduli and viscosities move the scalar step coefficients (their derivatives: solvers.tangent
.derivative of modal.scalar_coefficients); the Poisson ratio moves the unit-modulus stiffness
Khat = lf(nu) J_lambda + mf(nu) J_mu only, by Khat' = lf'(nu) J_lambda + mf'(nu) J_mu, which
the loop applies in the unperturbed basis (D = Phi^T Khat' Phi) and the force map adds after
it (Khat'_b Phi sig): the basis is never differentiated.
"""
from __future__ import annotations

import numpy as np

from ..kernels.modal_tangent import ModalTangent
from ..kernels.types import ModalBasis, ModalRecord, ModalState
from . import common, modal
from ..models import lame
from .tangent import Sensitivity, fixed_steps, table_derivative


def lame_derivative(nu: float) -> tuple[float, float]:
    """(d lambda / d nu, d mu / d nu) of the unit-modulus Lame pair of Eq. 1."""
    return (1 + 2 * nu * nu) / ((1 + nu) ** 2 * (1 - 2 * nu) ** 2), -0.5 / (1 + nu) ** 2


def operator_derivative(plan, b: modal.Basis, nu: float, even: bool):
    """(D, DT, R_I', R_T'): Khat' in the basis b (modes, plate coupling, support forces)."""
    def make():
        dl, dm = lame_derivative(nu)
        K = plan.mesh.assemble_dense(dl, dm)
        n = b.n_even if even else len(b.lam)
        Phi = b.Phi[:, :n]
        KI = K[np.ix_(b.I, b.I)]
        Kb = K[plan.record_dofs]
        return (np.ascontiguousarray(Phi.T @ KI @ Phi), np.ascontiguousarray(K[np.ix_(b.T, b.I)] @ Phi),
                Kb[:, b.I] @ Phi, Kb[:, b.T])
    key = ("modal-dK", common.bc_key(plan), float(nu), len(b.I), even)
    return plan.mesh.cached(key, lambda: modal._pinned(make))


def force_maps(b: modal.Basis, even: bool, W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(A, B): the support forces b.forces(sig, sigT) @ W as sig @ A + sigT @ B (the force map
    is linear; W (n_rec, m) combines the recorded DOFs, as a fit's observables do)."""
    n = b.n_even if even else len(b.lam)
    nT = len(b.T)
    A = b.forces(np.eye(n), np.zeros((n, nT)))
    B = b.forces(np.zeros((nT, n)), np.eye(nT)) if nT else np.zeros((0, A.shape[1]))
    return np.ascontiguousarray(A @ W), np.ascontiguousarray(B @ W)


def sensitivities(plan, material, params, store_u: bool = False, force_map: np.ndarray | None = None) -> Sensitivity:
    """solvers.tangent.sensitivities on the modal path; force_map W (n_rec, m): the forces'
    derivatives are returned combined, dforces @ W (m columns), the map applied to the modal
    stresses' derivatives once (a load cell's sum costs a column, not every recorded DOF); the
    forces stay those of every recorded DOF (the runner's, bit for bit)."""
    from ..kernels.modal_tangent import _run_modal_tangent
    plan, segs = fixed_steps(plan, material)
    nu = material.poisson()
    slot = material.slots(plan.effects)[0][0]
    rho = float(material.regions[0].density) if plan.inertia else 0.0
    bal = common.balance(plan, material)
    c = modal.scalar_coefficients(common.coefficient_table(plan, material, segs, bal), nu)
    npar = len(params)
    kind = np.array([1 if prm.key == "poisson" else 0 for prm in params], np.int64)
    # per unit Lame factor the coefficients do not depend on the Poisson ratio (omx and cr
    # follow E / (c1 + c2); a1, a2, kap, eta carry the Lame factor): its dc is zero
    dc = np.zeros((npar,) + c.shape)
    coefs = [k for k in range(npar) if kind[k] == 0]
    if coefs:
        dt = table_derivative(plan, material, [params[k] for k in coefs], segs, bal)
        dc[coefs] = dt[:, :, 0, :, 1, :] / np.where(modal.SCALED > 0, float(lame(1.0, nu)[1]), 1.0)
    stretches = modal.parts(plan, material, segs)
    even = modal.symmetric(plan, [b for b, _, _ in stretches])
    n_slot = max(0, int(slot.max()) + 1) if len(slot) else 0
    nt = len(plan.times)
    n_rec = len(plan.record_dofs)
    n_map = n_rec if force_map is None else force_map.shape[1]
    rows = common.u_rows(plan, store_u)
    ndof = plan.mesh.n_dof
    forces, dforces = np.zeros((nt, n_rec)), np.zeros((npar, nt, n_map))
    u, du = np.zeros((int(rows.max()) + 1, ndof)), np.zeros((npar, int(rows.max()) + 1, ndof))
    st = tg = None
    t, g = 0.0, 0
    for k_part, (b, i0, i1) in enumerate(stretches):
        lam, BTt = (b.even[0], b.even[1]) if even else (b.lam, b.BTt)
        n, nT = len(lam), len(b.T)
        sub = segs[i0:i1]
        n_r = 1 + sum(s.n_out for s in sub)
        rec = ModalRecord(np.empty(n_r), np.empty((n_r, n)), np.empty((n_r, nT)), np.empty((n_r, n)),
                          np.empty((n_r, nT)))
        D, DT, dR_I, dR_T = operator_derivative(plan, b, nu, even)
        if st is None:
            st = ModalState(np.zeros(n), np.zeros(n), np.zeros((n_slot, n)), np.zeros(nT), np.zeros(nT),
                            np.zeros((n_slot, nT)))
            dq, dp, dom = np.zeros((npar, n)), np.zeros((npar, n)), np.zeros((npar, n_slot, n))
        else:
            G, C = modal.transfer(plan, nu, even)
            dq, dp = tg.dq @ G.T, tg.dp @ G.T
            dom = tg.dom @ G.T + tg.dwT @ C.T
            st = modal.carried(plan, nu, st, even)
        tg = ModalTangent(dc=np.ascontiguousarray(dc[:, i0:i1]), kind=kind, D=D, DT=DT, dq=np.ascontiguousarray(dq),
                          dp=np.ascontiguousarray(dp), dom=np.ascontiguousarray(dom), dwT=np.zeros((npar, n_slot, nT)),
                          dsig=np.zeros((npar, n_r, n)), dsigT=np.zeros((npar, n_r, nT)),
                          dq_out=np.zeros((npar, n_r, n)))
        _run_modal_tangent(ModalBasis(lam, BTt), modal.steps_arrays(plan, sub, c[i0:i1], b.T), slot, rho, True, st,
                           rec, t, tg)
        t += sum(s.n_steps * s.dt for s in sub)
        first = 0 if k_part == 0 else 1
        m = n_r - first
        forces[g:g + m] = b.forces(rec.sig[first:], rec.sigT[first:])
        if force_map is None:
            dforces[:, g:g + m] = b.forces(tg.dsig[:, first:].reshape(npar * m, n),
                                           tg.dsigT[:, first:].reshape(npar * m, nT)).reshape(npar, m, -1)
        else:
            A, B = force_maps(b, even, force_map)
            dforces[:, g:g + m] = (tg.dsig[:, first:].reshape(npar * m, n) @ A +
                                   tg.dsigT[:, first:].reshape(npar * m, nT) @ B).reshape(npar, m, -1)
        for k in range(npar):
            if kind[k] == 1:
                dR = rec.sig[first:] @ dR_I.T + rec.sigT[first:] @ dR_T.T
                dforces[k, g:g + m] += dR if force_map is None else dR @ force_map
        idx = np.arange(g, g + m)
        keep = idx[rows[idx] >= 0]
        if len(keep):
            local = keep - g + first
            tmp = np.zeros((len(keep), ndof))
            b.nodal(rec.q_out[local], tmp)
            tmp[:, b.T] = rec.uT_out[local]
            u[rows[keep]] = tmp
            for k in range(npar):
                tmp = np.zeros((len(keep), ndof))
                b.nodal(tg.dq_out[k, local], tmp)
                du[k, rows[keep]] = tmp
        g += m
    return Sensitivity(forces=forces, u=u, rows=rows, dforces=dforces, du=du, solver="modal")
