"""The modal time loop (kernels.modal._run_modal) with the tangents of p parameters.

Each mode's step is linear in its state (q, p, om_b) and in the plate's (u_T, w_T,b), with
scalar coefficients c (per branch: a1, a2, omx, cr, kap, eta) and the operator of the fixed
basis (lam, BTt).  A modulus or viscosity moves c only (dc = dc/dp_k, kind 0); the Poisson
ratio moves the operator only (kind 1): in the basis of the unperturbed body Khat' =
dKhat/dnu is D = Phi^T Khat'_II Phi (dense) and DT = Khat'_TI Phi.  With p+ the primal step's
velocity and z = sum_b a1_b (q - om_b), z_T = sum_b a1_b (u_T - w_T,b) + a2 v_T+:
    dp+ = (rho/dt dp - lam dz - BTt^T dz_T - lam da2 p+ - [kind 1] (D (z + a2 p+) + DT^T z_T))
          / (rho/dt + a2 lam)
    dz = sum_b da1_b (q - om_b) + a1_b (dq - dom_b),  dz_T = sum_b da1_b (u_T - w_T,b) - a1_b dw_T,b
         + da2 v_T+  (the prescribed plate's u_T, v_T do not depend on the material)
    dom_b += domx_b (q - om_b) + omx_b (dq - dom_b) + dcr_b p+ + cr_b dp+, dq += dt dp+
    dsig = sum_b dkap_b (q - om_b) + kap_b (dq - dom_b) + deta_b r + eta_b dr
(the primal state at the start of the step on the right).  The forces' derivative adds, for
kind 1, Khat'_b Phi sig after the loop (solvers.modal_tangent).

The primal step is the one of kernels.modal, written out again here next to its tangents
(its values are needed between the tangents' updates, and a call per step costs more than the
step); tests check that this loop's primal records equal _run_modal's bit for bit.
"""
from __future__ import annotations

from collections import namedtuple

import numpy as np

from .._jit import njit
from ..models.exact import A1, A2, CR, ETA, KAP, OMX
from .modal import (
    _a1_terms,
    _advance_branches,
    _plate_load,
    _plate_velocity,
    _record_modes,
    _record_plate,
    _segment_diagonal,
    _to_modes,
)
from .passes import _copy, _is_record

# dc (p, n_seg, n_branch, 6); kind (p,) 0: coefficients, 1: the operator (D, DT); tangent state
# dq, dp (p, n), dom (p, n_slot, n), dwT (p, n_slot, nT); records dsig (p, nt, n), dsigT
# (p, nt, nT), dq_out (p, nt, n)
ModalTangent = namedtuple("ModalTangent", ["dc", "kind", "D", "DT", "dq", "dp", "dom", "dwT", "dsig", "dsigT",
                                           "dq_out"])


@njit
def _run_modal_tangent(basis, steps, slot, rho, extrap, st, rec, t0, tg):
    """_run_modal's loop and its tangents tg (see the module docstring)."""
    lam, BTt = basis.lam, basis.BTt
    q, p, om, uT, vT, wT = st.q, st.p, st.om, st.uT, st.vT, st.wT
    nI = lam.shape[0]
    nT = uT.shape[0]
    nb = slot.shape[0]
    npar = tg.kind.shape[0]
    y = np.empty(nI)
    dinv = np.empty(nI)
    pp = np.zeros(nI)
    vTp = np.zeros(nT)
    zT = np.empty(nT)
    vTn = np.empty(nT)
    zz = np.empty(nI)
    dzT = np.empty(nT)
    dy = np.empty(nI)
    dzv = np.empty(nI)
    ex = np.empty(nI)
    dpp = np.zeros((npar, nI))
    bsum = np.zeros(nI)
    for i in range(nT):
        for j in range(nI):
            bsum[j] += BTt[i, j]
    c = steps.c[0]
    rec.t_out[0] = t0
    _record(0, q, p, p, om, uT, vT, vT, wT, c, slot, 0.0, rec)
    for k in range(npar):
        for j in range(nI):
            tg.dsig[k, 0, j] = 0.0
            tg.dq_out[k, 0, j] = tg.dq[k, j]
        for i in range(nT):
            tg.dsigT[k, 0, i] = 0.0
    t = t0
    dt_prev = 1.0
    io = 1
    for ph in range(steps.n_steps.shape[0]):
        dt = steps.dt[ph]
        c = steps.c[ph]
        dc = tg.dc[:, ph]
        a2, mdt = _segment_diagonal(c, lam, rho, dt, dinv)
        omega = steps.omega[ph]
        vc = steps.vcT[ph]
        gc = steps.gcT[ph]
        for n in range(steps.n_steps[ph]):
            tau = (n + 1) * dt
            if extrap:
                _copy(p, pp)
                _copy(vT, vTp)
                for k in range(npar):
                    _copy(tg.dp[k], dpp[k])
            _plate_load(c, slot, uT, wT, zT)
            _plate_velocity(vT, uT, vc, gc, omega, dt, tau, vTn)
            for i in range(nT):
                zT[i] += a2 * vTn[i]
            _to_modes(zT, bsum, BTt, y)
            for j in range(nI):
                z = _a1_terms(c, slot, lam, q, om, j)
                zz[j] = z
                p[j] = (mdt * p[j] - lam[j] * z - y[j]) * dinv[j]
            # the tangents, from the primal state at the step's start and its new velocity p
            for k in range(npar):
                da2 = 0.0
                for b in range(nb):
                    da2 += dc[k, b, A2]
                for i in range(nT):
                    s = da2 * vTn[i]
                    for b in range(nb):
                        kk = slot[b]
                        s += dc[k, b, A1] * (uT[i] - wT[kk, i] if kk >= 0 else uT[i])
                        if kk >= 0:
                            s -= c[b, A1] * tg.dwT[k, kk, i]
                    dzT[i] = s
                _to_modes(dzT, bsum, BTt, dy)  # a plate moved as one: as the primal's y
                if tg.kind[k] == 1:
                    for j in range(nI):
                        ex[j] = zz[j] + a2 * p[j]
                    for j in range(nI):
                        s = 0.0
                        for m in range(nI):
                            s += tg.D[j, m] * ex[m]
                        for i in range(nT):
                            s += tg.DT[i, j] * zT[i]
                        dy[j] += s
                # branch by branch over all modes (loops the compiler vectorises)
                dqk, dpk = tg.dq[k], tg.dp[k]
                for j in range(nI):
                    dzv[j] = da2 * p[j]
                for b in range(nb):
                    kk = slot[b]
                    a, da = c[b, A1], dc[k, b, A1]
                    if kk >= 0:
                        omk, domk = om[kk], tg.dom[k, kk]
                        for j in range(nI):
                            dzv[j] += da * (q[j] - omk[j]) + a * (dqk[j] - domk[j])
                    else:
                        for j in range(nI):
                            dzv[j] += da * q[j] + a * dqk[j]
                for j in range(nI):
                    dpk[j] = (mdt * dpk[j] - lam[j] * dzv[j] - dy[j]) * dinv[j]
                for b in range(nb):
                    kk = slot[b]
                    if kk < 0:
                        continue
                    omx, cr, domx, dcr = c[b, OMX], c[b, CR], dc[k, b, OMX], dc[k, b, CR]
                    omk, domk = om[kk], tg.dom[k, kk]
                    for j in range(nI):
                        domk[j] += domx * (q[j] - omk[j]) + omx * (dqk[j] - domk[j]) + dcr * p[j] + cr * dpk[j]
                    for i in range(nT):
                        tg.dwT[k, kk, i] += domx * (uT[i] - wT[kk, i]) - omx * tg.dwT[k, kk, i] + dcr * vTn[i]
                for j in range(nI):
                    dqk[j] += dt * dpk[j]
            _advance_branches(c, slot, q, p, om, uT, wT, vTn, dt)
            for i in range(nT):
                uT[i] += dt * vTn[i]
                vT[i] = vTn[i]
            dt_prev_next = dt
            if _is_record(n, steps.rec[ph], steps.rec_off[ph]):
                w = dt / (dt + dt_prev) if (extrap and (n > 0 or steps.cont[ph])) else 0.0
                rec.t_out[io] = t + tau
                _record(io, q, p, pp, om, uT, vT, vTp, wT, c, slot, w, rec)
                for k in range(npar):
                    dqk, dpk, dpp_k, out = tg.dq[k], tg.dp[k], dpp[k], tg.dsig[k, io]
                    deta = 0.0
                    eta = 0.0
                    for b in range(nb):
                        deta += dc[k, b, ETA]
                        eta += c[b, ETA]
                    for j in range(nI):
                        out[j] = deta * (p[j] + w * (p[j] - pp[j])) + eta * (dpk[j] + w * (dpk[j] - dpp_k[j]))
                    for b in range(nb):
                        kk = slot[b]
                        kap, dkap = c[b, KAP], dc[k, b, KAP]
                        if kk >= 0:
                            omk, domk = om[kk], tg.dom[k, kk]
                            for j in range(nI):
                                out[j] += dkap * (q[j] - omk[j]) + kap * (dqk[j] - domk[j])
                        else:
                            for j in range(nI):
                                out[j] += dkap * q[j] + kap * dqk[j]
                    _copy(dqk, tg.dq_out[k, io])
                    for i in range(nT):
                        s = 0.0
                        r = vT[i] + w * (vT[i] - vTp[i])
                        for b in range(nb):
                            kk = slot[b]
                            z = uT[i] - wT[kk, i] if kk >= 0 else uT[i]
                            s += dc[k, b, KAP] * z + dc[k, b, ETA] * r
                            if kk >= 0:
                                s -= c[b, KAP] * tg.dwT[k, kk, i]
                        tg.dsigT[k, io, i] = s
                io += 1
            dt_prev = dt_prev_next
        t += steps.n_steps[ph] * dt
    return io


@njit
def _record(io, q, p, pp, om, uT, vT, vTp, wT, c, slot, w, rec):
    """Record io of the primal state (kernels.modal._run_modal's records)."""
    _record_modes(io, q, p, pp, om, c, slot, w, rec)
    _record_plate(io, uT, vT, vTp, wT, c, slot, w, rec)
    if rec.q_out.shape[0] > 0:
        _copy(q, rec.q_out[io])
        _copy(uT, rec.uT_out[io])
