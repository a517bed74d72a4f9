"""Numba time loop of the semi-implicit / quasi-static scheme in the modal basis of a uniform body.

For a body whose branches share one Poisson ratio, every element's mode coefficients are one
scalar coefficient per branch times that element's Lame pair, and each branch's dashpot
strains stay the strains of one nodal field w_b (e_D,b = B w_b: the update is linear and
node-local).  The scheme of kernels.implicit then acts on nodal fields through a single
stiffness Khat = K(E = 1), and in the basis Phi of the pencil (Khat_II, M1_II) over the
interior free DOFs I (Phi^T M1 Phi = 1, Phi^T Khat Phi = diag(lam)) every step's system
matrix is diagonal.

DOF sets: the modal DOFs (in the modal basis) and T (prescribed DOFs that move, kept nodal:
the plate's push-axis DOFs while the plate is prescribed) and the rest (fixed at zero, never
stored).  Coupling: BTt = Khat_TI Phi, (nT, nI).  A run whose plate is released steps the
release in the basis of the release's free DOFs, where T is part of the modal set and nT = 0
(solvers.modal: every segment's system is then diagonal).

Structures:
  ModalBasis  lam (nI,), BTt (nT, nI), KTT (nT, nT), mT (nT,) unit-density masses of T
  ModalSteps  per segment: n_steps, dt, rec, rec_off, cont, omega;
              c (n_seg, n_branch, 6): a1, a2, omx, cr, kap, eta per branch for a unit Lame
              pair; vcT, gcT (n_seg, nT) prescribed velocity and start position of T
  ModalState  q, p (nI,), om (n_slot, nI); uT, vT (nT,), wT (n_slot, nT)
  ModalRecord t_out (nt,), sig (nt, nI), sigT (nt, nT), q_out, uT_out (nt or 0, ...)
"""
from __future__ import annotations

import numpy as np

from .._jit import njit, njit_inline
from ..models.exact import A1, A2, CR, ETA, KAP, OMX
from .passes import _copy, _is_record
from .types import ModalBasis, ModalRecord, ModalState, ModalSteps  # noqa: F401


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


@njit_inline
def _all_equal(x):
    for i in range(1, x.shape[0]):
        if x[i] != x[0]:
            return False
    return True


@njit_inline
def _a1_terms(c, slot, lam, q, om, j):
    """sum_b a1_b lam (q - om_b) and sum_b a1_b (q - om_b) at mode j."""
    s = 0.0
    for b in range(slot.shape[0]):
        k = slot[b]
        s += c[b, A1] * (q[j] - om[k, j] if k >= 0 else q[j])
    return s


# One step's pieces that the modal loop and its tangent loop (kernels.modal_tangent) share,
# inlined at the numba-IR level: the same operations in the same order in both loops.
@njit_inline
def _segment_diagonal(c, lam, rho, dt, dinv):
    """A segment's diagonal system: dinv = 1 / (rho/dt + a2 lam); returns (a2, rho/dt)."""
    a2 = 0.0
    for b in range(c.shape[0]):
        a2 += c[b, A2]
    mdt = rho / dt
    for j in range(lam.shape[0]):
        dinv[j] = 1.0 / (mdt + a2 * lam[j])
    return a2, mdt


@njit_inline
def _plate_load(c, slot, uT, wT, zT):
    """zT = sum_b a1_b (u_T - w_T,b): the springs' part of the plate's load."""
    for i in range(uT.shape[0]):
        s = 0.0
        for b in range(slot.shape[0]):
            k = slot[b]
            s += c[b, A1] * (uT[i] - wT[k, i] if k >= 0 else uT[i])
        zT[i] = s


@njit_inline
def _plate_velocity(vT, uT, vc, gc, omega, dt, tau, vTn):
    """The prescribed plate's new velocity: exact (omega = 0), or the paper's Eq. 2 taken
    implicitly in v."""
    if omega == 0.0:
        for i in range(vT.shape[0]):
            vTn[i] = vc[i]
    else:
        den = 1.0 + 2.0 * omega * dt + omega * omega * dt * dt
        for i in range(vT.shape[0]):
            g = gc[i] + vc[i] * tau
            vTn[i] = (vT[i] + dt * (2.0 * omega * vc[i] + omega * omega * (g - uT[i]))) / den


@njit_inline
def _to_modes(zT, bsum, BTt, y):
    """y = BTt^T zT; a plate whose DOFs all carry one value takes the column sum bsum."""
    if _all_equal(zT):
        z0 = zT[0] if zT.shape[0] > 0 else 0.0
        for j in range(y.shape[0]):
            y[j] = z0 * bsum[j]
    else:
        _matvec_t(BTt, zT, y)


@njit_inline
def _advance_branches(c, slot, q, p, om, uT, wT, vTn, dt):
    """Each dashpot's exact update on the modes and on T, then q += dt p+."""
    for b in range(slot.shape[0]):
        k = slot[b]
        if k < 0:
            continue
        omx = c[b, OMX]
        cr = c[b, CR]
        for j in range(q.shape[0]):
            om[k, j] += omx * (q[j] - om[k, j]) + cr * p[j]
        for i in range(uT.shape[0]):
            wT[k, i] += omx * (uT[i] - wT[k, i]) + cr * vTn[i]
    for j in range(q.shape[0]):
        q[j] += dt * p[j]


@njit_inline
def _record_modes(io, q, p, pp, om, c, slot, w, rec):
    """Record io of the modal stresses, the rate extrapolated by w."""
    for j in range(q.shape[0]):
        s = 0.0
        r = p[j] + w * (p[j] - pp[j])
        for b in range(slot.shape[0]):
            k = slot[b]
            s += c[b, KAP] * (q[j] - om[k, j] if k >= 0 else q[j]) + c[b, ETA] * r
        rec.sig[io, j] = s


@njit_inline
def _record_plate(io, uT, vT, vTp, wT, c, slot, w, rec):
    """Record io of the T-DOF stresses, the rate extrapolated by w."""
    for i in range(uT.shape[0]):
        s = 0.0
        r = vT[i] + w * (vT[i] - vTp[i])
        for b in range(slot.shape[0]):
            k = slot[b]
            s += c[b, KAP] * (uT[i] - wT[k, i] if k >= 0 else uT[i]) + c[b, ETA] * r
        rec.sigT[io, i] = s


@njit
def _run_modal(basis, steps, slot, rho, extrap, st, rec, t0):
    """One run over all segments; rho > 0 with inertia, rho = 0 quasi-static.

    Step (same equations as kernels.implicit, diagonal here), a2 = sum_b a2_b:
      (rho/dt + a2 lam) p+ = rho p/dt - lam sum_b a1_b (q - om_b) - BTt^T z_T,
      z_T = sum_b a1_b (u_T - w_T,b) + a2 v_T+ with v_T+ prescribed;
      then om_b += omx_b (q - om_b) + cr_b p+, q += dt p+ (and the same on T).
    A prescribed plate moves every T DOF alike (one velocity per segment), so z_T is then one
    value z at every DOF and BTt^T z_T = z BTt^T 1 (a column sum formed once), which costs nI
    where the product costs nT nI (it agrees to rounding).
    Records the modal and T-DOF instantaneous stresses sig = sum_b kap_b (u - w_b) + eta_b
    r_hat (the support forces are a fixed linear map of them, applied after the loop as one
    matrix product) and, when q_out has rows, the modal and T displacements.  t0: the time of
    the state st [s] (records are at t0 + the time stepped)."""
    lam, BTt = basis.lam, basis.BTt
    q, p, om, uT, vT, wT = st.q, st.p, st.om, st.uT, st.vT, st.wT
    nI = lam.shape[0]
    nT = uT.shape[0]
    nb = slot.shape[0]
    y = np.empty(nI)
    dinv = np.empty(nI)
    pp = np.zeros(nI)
    vTp = np.zeros(nT)
    zT = np.empty(nT)
    vTn = np.empty(nT)
    store_u = rec.q_out.shape[0] > 0
    bsum = np.zeros(nI)  # BTt^T 1: the coupling of a plate whose DOFs all carry one value
    for i in range(nT):
        for j in range(nI):
            bsum[j] += BTt[i, j]

    ko = slot[0] if nb == 1 else -1  # the one branch's dashpot slot, or -1: the general loops
    c = steps.c[0]
    rec.t_out[0] = t0
    for j in range(nI):
        s = 0.0
        for b in range(nb):
            k = slot[b]
            s += c[b, KAP] * (q[j] - om[k, j] if k >= 0 else q[j]) + c[b, ETA] * p[j]
        rec.sig[0, j] = s
    for i in range(nT):
        s = 0.0
        for b in range(nb):
            k = slot[b]
            s += c[b, KAP] * (uT[i] - wT[k, i] if k >= 0 else uT[i]) + c[b, ETA] * vT[i]
        rec.sigT[0, i] = s
    if store_u:
        _copy(q, rec.q_out[0])
        _copy(uT, rec.uT_out[0])
    t = t0
    dt_prev = 1.0
    io = 1
    for ph in range(steps.n_steps.shape[0]):
        dt = steps.dt[ph]
        c = steps.c[ph]
        a2, mdt = _segment_diagonal(c, lam, rho, dt, dinv)
        omega = steps.omega[ph]
        vc = steps.vcT[ph]
        gc = steps.gcT[ph]
        for n in range(steps.n_steps[ph]):
            tau = (n + 1) * dt
            if extrap:
                _copy(p, pp)
                _copy(vT, vTp)
            _plate_load(c, slot, uT, wT, zT)
            _plate_velocity(vT, uT, vc, gc, omega, dt, tau, vTn)
            for i in range(nT):
                zT[i] += a2 * vTn[i]
            _to_modes(zT, bsum, BTt, y)
            record = _is_record(n, steps.rec[ph], steps.rec_off[ph])
            w = dt / (dt + dt_prev) if (extrap and (n > 0 or steps.cont[ph])) else 0.0
            if ko >= 0:
                # one branch with a dashpot (the three-element model): each mode's update and
                # record in one pass, the same operations in the same order as below
                a1 = c[0, A1]
                omx = c[0, OMX]
                cr = c[0, CR]
                kap = c[0, KAP]
                eta = c[0, ETA]
                omk = om[ko]
                if record:
                    sig = rec.sig[io]
                    for j in range(nI):
                        qj = q[j]
                        oj = omk[j]
                        pj = (mdt * p[j] - lam[j] * (a1 * (qj - oj)) - y[j]) * dinv[j]
                        oj += omx * (qj - oj) + cr * pj
                        qj += dt * pj
                        p[j] = pj
                        omk[j] = oj
                        q[j] = qj
                        sig[j] = kap * (qj - oj) + eta * (pj + w * (pj - pp[j]))
                else:
                    for j in range(nI):
                        qj = q[j]
                        oj = omk[j]
                        pj = (mdt * p[j] - lam[j] * (a1 * (qj - oj)) - y[j]) * dinv[j]
                        p[j] = pj
                        omk[j] = oj + (omx * (qj - oj) + cr * pj)
                        q[j] = qj + dt * pj
                for i in range(nT):
                    wT[ko, i] += omx * (uT[i] - wT[ko, i]) + cr * vTn[i]
            else:
                for j in range(nI):
                    z = _a1_terms(c, slot, lam, q, om, j)
                    p[j] = (mdt * p[j] - lam[j] * z - y[j]) * dinv[j]
                _advance_branches(c, slot, q, p, om, uT, wT, vTn, dt)
            for i in range(nT):
                uT[i] += dt * vTn[i]
                vT[i] = vTn[i]
            dt_prev_next = dt
            if record:
                rec.t_out[io] = t + tau
                if ko < 0:  # the fused loop above recorded the modes
                    _record_modes(io, q, p, pp, om, c, slot, w, rec)
                _record_plate(io, uT, vT, vTp, wT, c, slot, w, rec)
                if store_u:
                    _copy(q, rec.q_out[io])
                    _copy(uT, rec.uT_out[io])
                io += 1
            dt_prev = dt_prev_next
        t += steps.n_steps[ph] * dt
    return io


@njit
def _even_nodal(Ue, nf, cols_f, s_f, cols_p, s_p, cols_i, s_i, out):
    """Nodal values of a symmetric state from its even-block coordinates Ue (rows, ne): the
    fixed points out[:, cols_f] = Ue[:, :nf] s_f, each pair out[:, cols_p] = Ue[:, nf:] s_p and
    its image out[:, cols_i] = Ue[:, nf:] s_i (numpy's fancy column writes cost as much as
    the product that makes Ue)."""
    for t in range(Ue.shape[0]):
        u = Ue[t]
        row = out[t]
        for k in range(nf):
            row[cols_f[k]] = u[k] * s_f[k]
        for k in range(cols_p.shape[0]):
            e = u[nf + k]
            row[cols_p[k]] = e * s_p[k]
            row[cols_i[k]] = e * s_i[k]
