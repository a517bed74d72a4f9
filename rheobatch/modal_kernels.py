"""Numba time loop of the semi-implicit / quasi-static scheme in the modal basis of a uniform body.

For a body with one set of Eq. 1 parameters every element's mode coefficients
are one scalar coefficient times that element's Lame pair, and the dashpot
strains stay the strains of one nodal field w (e_D = B w: the update is linear
and node-local).  The scheme of kernels._run_implicit then acts on nodal
fields through a single stiffness Khat = K(E = 1), and in the basis Phi of the
pencil (Khat_II, M1_II) over the interior free DOFs I (Phi^T M1 Phi = 1,
Phi^T Khat Phi = diag(lam)) every step's system matrix is diagonal.

DOF sets: I (free in every phase, in the modal basis), T (the top-face y DOFs:
prescribed during push and keep, free during release, kept nodal) and the rest
(fixed at zero in every phase, never stored).  Coupling: BTt = Khat_TI Phi, (nT, nI).

Layout of the per-phase scalar coefficients ph_c (n_phase, 6): a1, a2, omx, cr,
kap, eta (material.COEF_NAMES) for a unit Lame pair.
"""
from __future__ import annotations

import numpy as np

from ._jit import njit, njit_parallel, njit_reduce, prange

A1, A2, OMX, CR, KAP, ETA = range(6)


@njit_reduce
def _matvec(A, x, y):
    """y = A x (reassociated: vectorised dot products)."""
    for i in range(A.shape[0]):
        s = 0.0
        for k in range(A.shape[1]):
            s += A[i, k] * x[k]
        y[i] = s


@njit
def _matvec_t(A, x, y):
    """y = A^T x as a sum of rows of A, four at a time (contiguous, vectorised, and y
    travels through memory a quarter as often)."""
    n = A.shape[1]
    nk = A.shape[0]
    for i in range(n):
        y[i] = 0.0
    k = 0
    while k + 4 <= nk:
        x0 = x[k]
        x1 = x[k + 1]
        x2 = x[k + 2]
        x3 = x[k + 3]
        for i in range(n):
            y[i] += A[k, i] * x0 + A[k + 1, i] * x1 + A[k + 2, i] * x2 + A[k + 3, i] * x3
        k += 4
    while k < nk:
        xk = x[k]
        for i in range(n):
            y[i] += A[k, i] * xk
        k += 1


@njit
def _run_modal(lam, BTt, KTT, mT, rho, flow,
               ph_nsteps, ph_dt, ph_rec, ph_recoff, ph_cont, ph_c, ph_tfree, ph_Sinv, ph_Sidx,
               ph_vcT, ph_gcT, ph_omega, extrap,
               q, p, om, uT, vT, wT, t_out, sig_out, sigT_out, q_out, uT_out):
    """One run over all phases; rho > 0 with inertia, rho = 0 quasi-static.

    Step (same equations as kernels._run_implicit, diagonal here):
      (rho/dt + a2 lam) p+ = rho p/dt - a1 lam (q - om) - BTt^T z_T,
      z_T = a1 (u_T - w_T) + a2 v_T+ with v_T+ prescribed (push, keep), or
      v_T+ from the 25-DOF Schur complement ph_Sinv when T is free (release);
      then om += omx (q - om) + cr p+, q += dt p+ (and the same on T).
    Records the modal and T-DOF instantaneous stresses sig = kap (u - w) + eta r_hat (the
    bottom forces are a fixed linear map of them, applied after the loop as one matrix
    product: per record in here it costs twice as much) and, when q_out has rows, the modal
    and T displacements."""
    nI = lam.shape[0]
    nT = uT.shape[0]
    y = np.empty(nI)
    rq = np.empty(nI)
    dinv = np.empty(nI)
    pp = np.zeros(nI)
    vTp = np.zeros(nT)
    zT = np.empty(nT)
    rT = np.empty(nT)
    gT = np.empty(nT)
    vTn = np.empty(nT)
    store_u = q_out.shape[0] > 0

    c = ph_c[0]
    t_out[0] = 0.0
    for j in range(nI):
        sig_out[0, j] = c[KAP] * (q[j] - om[j]) + c[ETA] * p[j]
    for k in range(nT):
        sigT_out[0, k] = c[KAP] * (uT[k] - wT[k]) + c[ETA] * vT[k]
    if store_u:
        q_out[0, :] = q
        uT_out[0, :] = uT
    t = 0.0
    dt_prev = 1.0
    io = 1
    for ph in range(ph_nsteps.shape[0]):
        dt = ph_dt[ph]
        c = ph_c[ph]
        a1 = c[A1]
        a2 = c[A2]
        omx = c[OMX]
        cr = c[CR]
        mdt = rho / dt
        tfree = ph_tfree[ph]
        Sinv = ph_Sinv[ph_Sidx[ph]]
        omega = ph_omega[ph]
        vc = ph_vcT[ph]
        gc = ph_gcT[ph]
        for j in range(nI):
            dinv[j] = 1.0 / (mdt + a2 * lam[j])
        for n in range(ph_nsteps[ph]):
            tau = (n + 1) * dt
            if extrap:
                pp[:] = p
                vTp[:] = vT
            for k in range(nT):
                zT[k] = a1 * (uT[k] - wT[k]) if flow else a1 * uT[k]
            if not tfree:
                # prescribed top: exact, or paper Eq. 2 taken implicitly in v
                if omega == 0.0:
                    for k in range(nT):
                        vTn[k] = vc[k]
                else:
                    den = 1.0 + 2.0 * omega * dt + omega * omega * dt * dt
                    for k in range(nT):
                        g = gc[k] + vc[k] * tau
                        vTn[k] = (vT[k] + dt * (2.0 * omega * vc[k] + omega * omega * (g - uT[k]))) / den
                for k in range(nT):
                    zT[k] += a2 * vTn[k]
                _matvec_t(BTt, zT, y)
                for j in range(nI):
                    z = q[j] - om[j] if flow else q[j]
                    p[j] = (mdt * p[j] - a1 * lam[j] * z - y[j]) * dinv[j]
            else:
                _matvec_t(BTt, zT, y)
                for j in range(nI):
                    z = q[j] - om[j] if flow else q[j]
                    rq[j] = (mdt * p[j] - a1 * lam[j] * z - y[j]) * dinv[j]  # p+ without the T coupling
                    y[j] = a1 * z + a2 * rq[j]
                _matvec(BTt, y, gT)
                _matvec(KTT, zT, rT)
                for k in range(nT):
                    rT[k] = rho * mT[k] * vT[k] / dt - rT[k] - gT[k]
                _matvec(Sinv, rT, vTn)
                _matvec_t(BTt, vTn, y)
                for j in range(nI):
                    p[j] = rq[j] - a2 * y[j] * dinv[j]
            for j in range(nI):
                if flow:
                    om[j] += omx * (q[j] - om[j]) + cr * p[j]
                q[j] += dt * p[j]
            for k in range(nT):
                if flow:
                    wT[k] += omx * (uT[k] - wT[k]) + cr * vTn[k]
                uT[k] += dt * vTn[k]
                vT[k] = vTn[k]
            dt_prev_next = dt
            if (n + 1 + ph_recoff[ph]) % ph_rec[ph] == 0:
                w = dt / (dt + dt_prev) if (extrap and (n > 0 or ph_cont[ph])) else 0.0
                t_out[io] = t + tau
                for j in range(nI):
                    z = q[j] - om[j] if flow else q[j]
                    sig_out[io, j] = c[KAP] * z + c[ETA] * (p[j] + w * (p[j] - pp[j]))
                for k in range(nT):
                    z = uT[k] - wT[k] if flow else uT[k]
                    sigT_out[io, k] = c[KAP] * z + c[ETA] * (vT[k] + w * (vT[k] - vTp[k]))
                if store_u:
                    q_out[io, :] = q
                    uT_out[io, :] = uT
                io += 1
            dt_prev = dt_prev_next
        t += ph_nsteps[ph] * dt
    return io


@njit_parallel
def _run_modal_batch(lam, BTt, KTT, mT, rho, flow,
                     ph_nsteps, ph_dt, ph_rec, ph_recoff, ph_cont, ph_c, ph_tfree, ph_Sinv, ph_Sidx,
                     ph_vcT, ph_gcT, ph_omega, extrap,
                     q, p, om, uT, vT, wT, t_out, sig_out, sigT_out, q_out, uT_out):
    """Batched _run_modal: axis 0 of every argument but flow and extrap is the parameter set
    (phase arrays padded with zero-step phases).  Each set runs on one thread from start
    to end, so results do not depend on the thread count."""
    for b in prange(q.shape[0]):
        _run_modal(lam[b], BTt[b], KTT[b], mT, rho[b], flow,
                   ph_nsteps[b], ph_dt[b], ph_rec[b], ph_recoff[b], ph_cont[b], ph_c[b], ph_tfree[b],
                   ph_Sinv[b], ph_Sidx[b], ph_vcT[b], ph_gcT[b], ph_omega[b], extrap,
                   q[b], p[b], om[b], uT[b], vT[b], wT[b], t_out[b], sig_out[b], sigT_out[b], q_out[b], uT_out[b])
