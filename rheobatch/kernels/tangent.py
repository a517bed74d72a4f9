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
right-hand sides per step, solved together (kernels.implicit._tangent_solve: the factor is
read once per step).  dc = dc/dp_k comes from the coefficient tables (solvers.tangent).

Tan holds dcoef (n_seg, n_region, n_branch, 2, N_COEF, p); the tangent state du (p, ndof),
dvn (p, ndof: this step's velocity tangent, the last step's until the solve), dth (ne, p),
dep (ne, ns, p), dthD (ne, n_slot, p), depD (ne, n_slot, ns, p); the support elements'
tangent rates (drth (n_sup, p), drep (n_sup, ns, p), and the previous step's drth_p,
drep_p); scratch dF, dFr (ndof, p), rhs, sol (p * nmax: right-hand sides packed for a
multi-RHS solve), y (p * nmax: its scratch), H (7), g (1 + ns), dH (7, p), sl (p), smu
(6, p); and the records f_out (p, nt, n_rec), u_out (p, n_u, ndof).  The parameter index is the innermost
one of every per-element array, so an element's p tangents sit together and each pass
below reads the element's geometry, gradients and primal state once for all p.
"""
from __future__ import annotations

from collections import namedtuple

import numpy as np

from .._jit import njit, njit_inline
from ..models.exact import A1, A2, CR, ETA, KAP, OMX
from .element import _grad_local

Tan = namedtuple("Tan", ["dcoef", "du", "dvn", "dth", "dep", "dthD", "depD", "drth", "drep", "drth_p", "drep_p", "dF",
                         "dFr", "rhs", "sol", "y", "H", "g", "dH", "sl", "smu", "f_out", "u_out"])
# no tangents (a primal run): kernels.implicit._run compiles no tangent code for it
NoTangent = namedtuple("NoTangent", ["p"])


def tan(dcoef: np.ndarray, ne: int, ndof: int, ns: int, n_slot: int, n_sup: int, nmax: int, nt: int, n_rec: int,
        n_u: int) -> Tan:
    """dcoef: (p, n_seg, n_region, n_branch, 2, N_COEF), d table / d p_k (solvers.tangent)."""
    p = dcoef.shape[0]
    z = np.zeros
    sl = max(n_slot, 1)
    return Tan(dcoef=np.ascontiguousarray(np.moveaxis(dcoef, 0, -1)), du=z((p, ndof)), dvn=z((p, ndof)),
               dth=z((ne, p)), dep=z((ne, ns, p)), dthD=z((ne, sl, p)), depD=z((ne, sl, ns, p)), drth=z((n_sup, p)),
               drep=z((n_sup, ns, p)), drth_p=z((n_sup, p)), drep_p=z((n_sup, ns, p)), dF=z((ndof, p)),
               dFr=z((ndof, p)), rhs=z(p * nmax), sol=z(p * nmax), y=z(p * nmax), H=z(7), g=z(1 + ns),
               dH=z((7, p)), sl=z(p), smu=z((6, p)), f_out=z((p, nt, n_rec)), u_out=z((p, n_u, ndof)))


@njit_inline
def _scatter_p(grads, vol, conn, e, sl, smu, F):
    """F[dof, k] += (V sigma_k g_a)_i over element e's nodes, sigma_k = sl[k] I + 2 smu[:, k]
    (fused._contrib's terms, for the p columns; smu is overwritten with V sigma)."""
    p = sl.shape[0]
    V = vol[e]
    if grads.shape[2] == 3:
        for k in range(p):
            lk = sl[k]
            smu[0, k] = V * (lk + 2.0 * smu[0, k])
            smu[1, k] = V * (lk + 2.0 * smu[1, k])
            smu[2, k] = V * (lk + 2.0 * smu[2, k])
            smu[3, k] = V * 2.0 * smu[3, k]
            smu[4, k] = V * 2.0 * smu[4, k]
            smu[5, k] = V * 2.0 * smu[5, k]
        for a in range(4):
            b = conn[e, a] * 3
            g0 = grads[e, a, 0]
            g1 = grads[e, a, 1]
            g2 = grads[e, a, 2]
            for k in range(p):
                F[b, k] += smu[0, k] * g0 + smu[3, k] * g1 + smu[5, k] * g2
                F[b + 1, k] += smu[3, k] * g0 + smu[1, k] * g1 + smu[4, k] * g2
                F[b + 2, k] += smu[5, k] * g0 + smu[4, k] * g1 + smu[2, k] * g2
    else:
        for k in range(p):
            lk = sl[k]
            smu[0, k] = V * (lk + 2.0 * smu[0, k])
            smu[1, k] = V * (lk + 2.0 * smu[1, k])
            smu[2, k] = V * 2.0 * smu[2, k]
        for a in range(3):
            b = conn[e, a] * 2
            g0 = grads[e, a, 0]
            g1 = grads[e, a, 1]
            for k in range(p):
                F[b, k] += smu[0, k] * g0 + smu[2, k] * g1
                F[b + 1, k] += smu[2, k] * g0 + smu[1, k] * g1


@njit_inline
def _zero_p(sl, smu, ns):
    for k in range(sl.shape[0]):
        sl[k] = 0.0
        for q in range(ns):
            smu[q, k] = 0.0


@njit
def _tangent_rhs(geo, coef, dc, region, slot, th, ep, thD, epD, vplus, t):
    """t.dF[:, k] = F(c; dx_k, 0) + F(dc_k; x, v+) assembled (x: the start-of-step state; dc:
    this segment's (n_region, n_branch, 2, N_COEF, p))."""
    t.dF[:] = 0.0
    if geo.grads.shape[2] == 3:
        _rhs_tets(geo, coef, dc, region, slot, th, ep, thD, epD, vplus, t)
    else:
        _rhs_any(geo, coef, dc, region, slot, th, ep, thD, epD, vplus, t)


@njit
def _rhs_any(geo, coef, dc, region, slot, th, ep, thD, epD, vplus, t):
    """_tangent_rhs on any element (the parameter loops innermost, over scratch arrays)."""
    conn, grads, vol = geo.conn, geo.grads, geo.vol
    p = dc.shape[4]
    ns = ep.shape[1]
    nb = slot.shape[1]
    H, sl, smu, F = t.H, t.sl, t.smu, t.dF
    dth, dep, dthD, depD = t.dth, t.dep, t.dthD, t.depD
    for e in range(conn.shape[0]):
        _grad_local(vplus, conn, grads, e, H)
        r = region[e]
        _zero_p(sl, smu, ns)
        for b in range(nb):
            s = slot[r, b]
            a1 = coef[r, b, 0, A1]
            h = H[0]
            if s >= 0:
                z = th[e] - thD[e, s]
                for k in range(p):
                    sl[k] += a1 * (dth[e, k] - dthD[e, s, k]) + dc[r, b, 0, A1, k] * z + dc[r, b, 0, A2, k] * h
            else:
                z = th[e]
                for k in range(p):
                    sl[k] += a1 * dth[e, k] + dc[r, b, 0, A1, k] * z + dc[r, b, 0, A2, k] * h
            a1 = coef[r, b, 1, A1]
            for q in range(ns):
                h = H[1 + q]
                if s >= 0:
                    z = ep[e, q] - epD[e, s, q]
                    for k in range(p):
                        smu[q, k] += (a1 * (dep[e, q, k] - depD[e, s, q, k]) + dc[r, b, 1, A1, k] * z
                                      + dc[r, b, 1, A2, k] * h)
                else:
                    z = ep[e, q]
                    for k in range(p):
                        smu[q, k] += a1 * dep[e, q, k] + dc[r, b, 1, A1, k] * z + dc[r, b, 1, A2, k] * h
        _scatter_p(grads, vol, conn, e, sl, smu, F)


@njit
def _tangent_update(geo, coef, dc, region, slot, th, ep, thD, epD, vplus, dt, sup_of, t):
    """dx_k+ = U(c; dx_k, dv_k+) + U(dc_k; x, v+) minus x's own advance (x: the start-of-step
    state, read before the primal update; dv_k+ in t.dvn), and the support elements' tangent
    rates."""
    conn, grads = geo.conn, geo.grads
    p = dc.shape[4]
    ns = ep.shape[1]
    nb = slot.shape[1]
    H, dH, g = t.H, t.dH, t.g
    dth, dep, dthD, depD = t.dth, t.dep, t.dthD, t.depD
    for e in range(conn.shape[0]):
        _grad_local(vplus, conn, grads, e, H)
        for k in range(p):
            _grad_local(t.dvn[k], conn, grads, e, g)
            for j in range(g.shape[0]):
                dH[j, k] = g[j]
        r = region[e]
        kk = sup_of[e]
        if kk >= 0:
            for k in range(p):
                t.drth_p[kk, k] = t.drth[kk, k]
                t.drth[kk, k] = dH[0, k]
            for q in range(ns):
                for k in range(p):
                    t.drep_p[kk, q, k] = t.drep[kk, q, k]
                    t.drep[kk, q, k] = dH[1 + q, k]
        for b in range(nb):
            s = slot[r, b]
            if s < 0:
                continue
            om, cr = coef[r, b, 0, OMX], coef[r, b, 0, CR]
            z = th[e] - thD[e, s]
            h = H[0]
            for k in range(p):
                dthD[e, s, k] += (dc[r, b, 0, OMX, k] * z + dc[r, b, 0, CR, k] * h
                                  + om * (dth[e, k] - dthD[e, s, k]) + cr * dH[0, k])
            om, cr = coef[r, b, 1, OMX], coef[r, b, 1, CR]
            for q in range(ns):
                z = ep[e, q] - epD[e, s, q]
                h = H[1 + q]
                for k in range(p):
                    depD[e, s, q, k] += (dc[r, b, 1, OMX, k] * z + dc[r, b, 1, CR, k] * h
                                         + om * (dep[e, q, k] - depD[e, s, q, k]) + cr * dH[1 + q, k])
        for k in range(p):
            dth[e, k] += dt * dH[0, k]
        for q in range(ns):
            for k in range(p):
                dep[e, q, k] += dt * dH[1 + q, k]


@njit
def _tangent_record(geo, coef, dc, region, slot, th, ep, thD, epD, wx, ax, t, rec, io):
    """The tangent records of record io: t.f_out[k, io] = (I(c; dx_k+, dr_k) + I(dc_k; x+, r))
    at the recorded DOFs (over the support's elements; x+ the updated state, r and r_prev the
    primal rates of the support elements in ax) and t.u_out[k, row] = du_k."""
    conn, grads, vol = geo.conn, geo.grads, geo.vol
    p = dc.shape[4]
    ns = ep.shape[1]
    nb = slot.shape[1]
    sl, smu, F = t.sl, t.smu, t.dFr
    dth, dep, dthD, depD = t.dth, t.dep, t.dthD, t.depD
    for i in range(ax.sup_dofs.shape[0]):
        for k in range(p):
            F[ax.sup_dofs[i], k] = 0.0
    for kk in range(ax.sup_e.shape[0]):
        e = ax.sup_e[kk]
        r = region[e]
        rt = ax.rth[kk] + wx * (ax.rth[kk] - ax.rth_p[kk])
        _zero_p(sl, smu, ns)
        for b in range(nb):
            s = slot[r, b]
            kap, eta = coef[r, b, 0, KAP], coef[r, b, 0, ETA]
            z = th[e] - thD[e, s] if s >= 0 else th[e]
            for k in range(p):
                drt = t.drth[kk, k] + wx * (t.drth[kk, k] - t.drth_p[kk, k])
                dz = dth[e, k] - dthD[e, s, k] if s >= 0 else dth[e, k]
                sl[k] += kap * dz + eta * drt + dc[r, b, 0, KAP, k] * z + dc[r, b, 0, ETA, k] * rt
            kap, eta = coef[r, b, 1, KAP], coef[r, b, 1, ETA]
            for q in range(ns):
                rc = ax.rep[kk, q] + wx * (ax.rep[kk, q] - ax.rep_p[kk, q])
                z = ep[e, q] - epD[e, s, q] if s >= 0 else ep[e, q]
                for k in range(p):
                    drc = t.drep[kk, q, k] + wx * (t.drep[kk, q, k] - t.drep_p[kk, q, k])
                    dz = dep[e, q, k] - depD[e, s, q, k] if s >= 0 else dep[e, q, k]
                    smu[q, k] += kap * dz + eta * drc + dc[r, b, 1, KAP, k] * z + dc[r, b, 1, ETA, k] * rc
        _scatter_p(grads, vol, conn, e, sl, smu, F)
    for k in range(p):
        for i in range(rec.dofs.shape[0]):
            t.f_out[k, io, i] = F[rec.dofs[i], k]
    row = rec.u_row[io]
    if row >= 0:
        for k in range(p):
            for i in range(t.du.shape[1]):
                t.u_out[k, row, i] = t.du[k, i]


@njit
def _rhs_tets(geo, coef, dc, region, slot, th, ep, thD, epD, vplus, t):
    """_tangent_rhs written out for tetrahedra: one parameter at a time per element, its
    stress in scalars and scattered from them (at p = 4 on 13^3 the pass took 1.3-1.4 ms; with
    scratch arrays, as _rhs_any, 1.8 ms; through fused._contrib's scratch row 1.8-1.9 ms)."""
    conn, grads, vol = geo.conn, geo.grads, geo.vol
    p = dc.shape[4]
    nb = slot.shape[1]
    H, F = t.H, t.dF
    dth, dep, dthD, depD = t.dth, t.dep, t.dthD, t.depD
    for e in range(conn.shape[0]):
        _grad_local(vplus, conn, grads, e, H)
        h0, h1, h2, h3, h4, h5, h6 = H[0], H[1], H[2], H[3], H[4], H[5], H[6]
        r = region[e]
        V = vol[e]
        for k in range(p):
            sl = m0 = m1 = m2 = m3 = m4 = m5 = 0.0
            for b in range(nb):
                s = slot[r, b]
                a1 = coef[r, b, 1, A1]
                d1 = dc[r, b, 1, A1, k]
                d2 = dc[r, b, 1, A2, k]
                if s >= 0:
                    sl += (coef[r, b, 0, A1] * (dth[e, k] - dthD[e, s, k]) + dc[r, b, 0, A1, k] * (th[e] - thD[e, s])
                           + dc[r, b, 0, A2, k] * h0)
                    m0 += a1 * (dep[e, 0, k] - depD[e, s, 0, k]) + d1 * (ep[e, 0] - epD[e, s, 0]) + d2 * h1
                    m1 += a1 * (dep[e, 1, k] - depD[e, s, 1, k]) + d1 * (ep[e, 1] - epD[e, s, 1]) + d2 * h2
                    m2 += a1 * (dep[e, 2, k] - depD[e, s, 2, k]) + d1 * (ep[e, 2] - epD[e, s, 2]) + d2 * h3
                    m3 += a1 * (dep[e, 3, k] - depD[e, s, 3, k]) + d1 * (ep[e, 3] - epD[e, s, 3]) + d2 * h4
                    m4 += a1 * (dep[e, 4, k] - depD[e, s, 4, k]) + d1 * (ep[e, 4] - epD[e, s, 4]) + d2 * h5
                    m5 += a1 * (dep[e, 5, k] - depD[e, s, 5, k]) + d1 * (ep[e, 5] - epD[e, s, 5]) + d2 * h6
                else:
                    sl += coef[r, b, 0, A1] * dth[e, k] + dc[r, b, 0, A1, k] * th[e] + dc[r, b, 0, A2, k] * h0
                    m0 += a1 * dep[e, 0, k] + d1 * ep[e, 0] + d2 * h1
                    m1 += a1 * dep[e, 1, k] + d1 * ep[e, 1] + d2 * h2
                    m2 += a1 * dep[e, 2, k] + d1 * ep[e, 2] + d2 * h3
                    m3 += a1 * dep[e, 3, k] + d1 * ep[e, 3] + d2 * h4
                    m4 += a1 * dep[e, 4, k] + d1 * ep[e, 4] + d2 * h5
                    m5 += a1 * dep[e, 5, k] + d1 * ep[e, 5] + d2 * h6
            s00 = V * (sl + 2.0 * m0)
            s11 = V * (sl + 2.0 * m1)
            s22 = V * (sl + 2.0 * m2)
            s01 = V * 2.0 * m3
            s12 = V * 2.0 * m4
            s02 = V * 2.0 * m5
            for a in range(4):
                bb = conn[e, a] * 3
                g0 = grads[e, a, 0]
                g1 = grads[e, a, 1]
                g2 = grads[e, a, 2]
                F[bb, k] += s00 * g0 + s01 * g1 + s02 * g2
                F[bb + 1, k] += s01 * g0 + s11 * g1 + s12 * g2
                F[bb + 2, k] += s02 * g0 + s12 * g1 + s22 * g2

