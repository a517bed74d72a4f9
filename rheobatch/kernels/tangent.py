"""Tangent sensitivities of the semi-implicit / quasi-static step (kernels.implicit), for p
parameters at once.

The step is linear in the state x = (u, v, theta, eps, theta_D, eps_D) and bilinear in the
state and the step coefficients c(p):
    S(c) v_f+ = M v_f / dt - F(c; x, v_c)        (F: the mean force, a2 acting on the rate)
    x+ = U(c; x, v+)                               (the exact update, then the advance)
    f = I(c; x+, r, r_prev)                        (the recorded instantaneous force)
so with d = d/dp_k (v_c does not depend on the material: prescribed, or paper Eq. 2 on the
constrained DOFs alone)
    S dv_f+ = M dv_f / dt - [F(c; dx, 0) + F(dc; x, v+)]_f
    dx+ = U(c; dx, dv+) + U(dc; x, v+) - (the advance of x, which dc does not touch)
    df = I(c; dx+, dr, dr_prev) + I(dc; x+, r, r_prev)
(F(dc; x, v+) carries dS v_f+: the a2 term acts on the whole new velocity).  The tangents
solve with the step's own factor, so p parameters cost one factorization per step size and p
right-hand sides per step.  dc = dc/dp_k comes from the coefficient tables
(solvers.tangent).  Each pass below handles all p tangents per element: the element's
geometry and the primal state are read once.

Tan holds dcoef (p, n_seg, n_region, n_branch, 2, N_COEF); the tangent state du, dv (p, ndof),
dth (p, ne), dep (p, ne, ns), dthD (p, ne, n_slot), depD (p, ne, n_slot, ns); the support
elements' tangent rates (drth, drep, and the previous step's drth_p, drep_p); scratch dF,
dFr, dvn (p, ndof), rhs, sol (p * nmax: right-hand sides packed for a multi-RHS solve), y
(nmax), c12 (1, 12), H, dH, smu; and the records f_out (p, nt, n_rec), u_out (p, n_u, ndof).
"""
from __future__ import annotations

from collections import namedtuple

import numpy as np

from .._jit import njit
from ..models.exact import A1, A2, CR, ETA, KAP, OMX
from .element import _grad_local
from .fused import _contrib

Tan = namedtuple("Tan", ["dcoef", "du", "dv", "dth", "dep", "dthD", "depD", "drth", "drep", "drth_p", "drep_p", "dF",
                         "dFr", "dvn", "rhs", "sol", "y", "c12", "H", "dH", "smu", "f_out", "u_out"])
# no tangents (a primal run): kernels.implicit._run compiles no tangent code for it
NoTangent = namedtuple("NoTangent", ["p"])


def tan(dcoef: np.ndarray, ne: int, ndof: int, ns: int, n_slot: int, n_sup: int, nmax: int, nt: int, n_rec: int,
        n_u: int) -> Tan:
    p = dcoef.shape[0]
    z = np.zeros
    return Tan(dcoef=dcoef, du=z((p, ndof)), dv=z((p, ndof)), dth=z((p, ne)), dep=z((p, ne, ns)),
               dthD=z((p, ne, max(n_slot, 1))), depD=z((p, ne, max(n_slot, 1), ns)), drth=z((p, n_sup)),
               drep=z((p, n_sup, ns)), drth_p=z((p, n_sup)), drep_p=z((p, n_sup, ns)), dF=z((p, ndof)),
               dFr=z((p, ndof)), dvn=z((p, ndof)), rhs=z(p * nmax), sol=z(p * nmax), y=z(nmax), c12=z((1, 12)),
               H=z(7), dH=z(7), smu=z(6), f_out=z((p, nt, n_rec)), u_out=z((p, n_u, ndof)))


@njit
def _tangent_rhs(geo, coef, dcoef, region, slot, th, ep, thD, epD, vplus, t):
    """t.dF[k] = F(c; dx_k, 0) + F(dc_k; x, v+) assembled (x: the start-of-step state)."""
    conn, grads, vol = geo.conn, geo.grads, geo.vol
    p = dcoef.shape[0]
    ns = ep.shape[1]
    nb = slot.shape[1]
    nen = conn.shape[1]
    dim = grads.shape[2]
    H, smu, c = t.H, t.smu, t.c12
    t.dF[:] = 0.0
    for e in range(conn.shape[0]):
        _grad_local(vplus, conn, grads, e, H)
        r = region[e]
        for k in range(p):
            dc = dcoef[k]
            sl = 0.0
            for q in range(ns):
                smu[q] = 0.0
            for b in range(nb):
                s = slot[r, b]
                z = th[e] - thD[e, s] if s >= 0 else th[e]
                dz = t.dth[k, e] - t.dthD[k, e, s] if s >= 0 else t.dth[k, e]
                sl += coef[r, b, 0, A1] * dz + dc[r, b, 0, A1] * z + dc[r, b, 0, A2] * H[0]
                a1 = coef[r, b, 1, A1]
                da1 = dc[r, b, 1, A1]
                da2 = dc[r, b, 1, A2]
                for q in range(ns):
                    z = ep[e, q] - epD[e, s, q] if s >= 0 else ep[e, q]
                    dz = t.dep[k, e, q] - t.depD[k, e, s, q] if s >= 0 else t.dep[k, e, q]
                    smu[q] += a1 * dz + da1 * z + da2 * H[1 + q]
            _contrib(grads, vol, e, sl, smu, c, 0)
            F = t.dF[k]
            for a in range(nen):
                bb = conn[e, a] * dim
                for i in range(dim):
                    F[bb + i] += c[0, a * dim + i]


@njit
def _tangent_update(geo, coef, dcoef, region, slot, th, ep, thD, epD, vplus, dt, sup_of, t):
    """dx_k+ = U(c; dx_k, dv_k+) + U(dc_k; x, v+) minus x's own advance (x: the start-of-step
    state, read before the primal update), and the support elements' tangent rates."""
    conn, grads = geo.conn, geo.grads
    p = dcoef.shape[0]
    ns = ep.shape[1]
    nb = slot.shape[1]
    H, dr = t.H, t.dH
    for e in range(conn.shape[0]):
        _grad_local(vplus, conn, grads, e, H)
        r = region[e]
        kk = sup_of[e]
        for k in range(p):
            dc = dcoef[k]
            _grad_local(t.dvn[k], conn, grads, e, dr)
            d0 = dr[0]
            if kk >= 0:
                t.drth_p[k, kk] = t.drth[k, kk]
                t.drth[k, kk] = d0
                for q in range(ns):
                    t.drep_p[k, kk, q] = t.drep[k, kk, q]
                    t.drep[k, kk, q] = dr[1 + q]
            for b in range(nb):
                s = slot[r, b]
                if s < 0:
                    continue
                t.dthD[k, e, s] += (dc[r, b, 0, OMX] * (th[e] - thD[e, s]) + dc[r, b, 0, CR] * H[0]
                                    + coef[r, b, 0, OMX] * (t.dth[k, e] - t.dthD[k, e, s]) + coef[r, b, 0, CR] * d0)
                om, cr = coef[r, b, 1, OMX], coef[r, b, 1, CR]
                dom, dcr = dc[r, b, 1, OMX], dc[r, b, 1, CR]
                for q in range(ns):
                    t.depD[k, e, s, q] += (dom * (ep[e, q] - epD[e, s, q]) + dcr * H[1 + q]
                                           + om * (t.dep[k, e, q] - t.depD[k, e, s, q]) + cr * dr[1 + q])
            t.dth[k, e] += dt * d0
            for q in range(ns):
                t.dep[k, e, q] += dt * dr[1 + q]


@njit
def _tangent_record(geo, coef, dcoef, region, slot, th, ep, thD, epD, wx, ax, t, rec, io):
    """The tangent records of record io: t.f_out[k, io] = (I(c; dx_k+, dr_k) + I(dc_k; x+, r))
    at the recorded DOFs (over the support's elements; x+ the updated state, r and r_prev the
    primal rates of the support elements in ax) and t.u_out[k, row] = du_k."""
    conn, grads, vol = geo.conn, geo.grads, geo.vol
    p = dcoef.shape[0]
    ns = ep.shape[1]
    nb = slot.shape[1]
    nen = conn.shape[1]
    dim = grads.shape[2]
    smu, c = t.smu, t.c12
    for k in range(p):
        F = t.dFr[k]
        for i in range(ax.sup_dofs.shape[0]):
            F[ax.sup_dofs[i]] = 0.0
        dc = dcoef[k]
        for kk in range(ax.sup_e.shape[0]):
            e = ax.sup_e[kk]
            r = region[e]
            rt = ax.rth[kk] + wx * (ax.rth[kk] - ax.rth_p[kk])
            drt = t.drth[k, kk] + wx * (t.drth[k, kk] - t.drth_p[k, kk])
            sl = 0.0
            for q in range(ns):
                smu[q] = 0.0
            for b in range(nb):
                s = slot[r, b]
                z = th[e] - thD[e, s] if s >= 0 else th[e]
                dz = t.dth[k, e] - t.dthD[k, e, s] if s >= 0 else t.dth[k, e]
                sl += coef[r, b, 0, KAP] * dz + coef[r, b, 0, ETA] * drt + dc[r, b, 0, KAP] * z + dc[r, b, 0, ETA] * rt
                kap, eta = coef[r, b, 1, KAP], coef[r, b, 1, ETA]
                dkap, deta = dc[r, b, 1, KAP], dc[r, b, 1, ETA]
                for q in range(ns):
                    rc = ax.rep[kk, q] + wx * (ax.rep[kk, q] - ax.rep_p[kk, q])
                    drc = t.drep[k, kk, q] + wx * (t.drep[k, kk, q] - t.drep_p[k, kk, q])
                    z = ep[e, q] - epD[e, s, q] if s >= 0 else ep[e, q]
                    dz = t.dep[k, e, q] - t.depD[k, e, s, q] if s >= 0 else t.dep[k, e, q]
                    smu[q] += kap * dz + eta * drc + dkap * z + deta * rc
            _contrib(grads, vol, e, sl, smu, c, 0)
            for a in range(nen):
                bb = conn[e, a] * dim
                for i in range(dim):
                    F[bb + i] += c[0, a * dim + i]
        for i in range(rec.dofs.shape[0]):
            t.f_out[k, io, i] = F[rec.dofs[i]]
        row = rec.u_row[io]
        if row >= 0:
            for i in range(t.du.shape[1]):
                t.u_out[k, row, i] = t.du[k, i]
