"""Total Lagrangian kernels of the large-strain model (docs/models.md section 7) on linear
simplices: per Newton iteration the residual and the tangent of a step, assembled straight into
the free-DOF CSR block, then the internal-variable update and the recorded force.

Per element (F = I + H constant, H = grad_X u, G_a the reference shape-function gradients):
  measures   e_lambda = ln J,  e_mu = (I - C^-1) / 2 = C^-1 E  (Voigt, tensor shear)
  mode stress s = sum_b a1_b z_b + a2_b r,  r = (e(C_n+1) - e_n) / dt,  z_b = e_n - e_D,b
             (a1, a2 from models.exact: the same table as the linear kernels)
  force      f_a = V (s_lambda b_a + 2 Fp s_mu G_a),  b_a = Fp^-T G_a
  tangent    K_(ai)(bk) = V [2h d_ik G_a.s_mu G_b - h s_lambda b_ak b_bi + k_lambda b_ai b_bk
                            + k_mu (d_ik b_a.b_b + b_ak b_bi)],   k = sum_b a2_b / dt
with Fp = F_n+1, h = 1 for the end-of-step balance (the exact tangent of an incremental
potential) and Fp = (F_n + F_n+1) / 2, h = 1/2 for the mean (impulse) balance, whose tangent
takes Fp for F_n+1 in its two k terms (an O(|F_n+1 - F_n|) approximation that keeps it
symmetric).  J - 1 and I - C^-1 are formed without cancellation (invariants of H and C^-1 2E),
so a strain of 1e-8 keeps its digits.

Layout as kernels.element: conn (ne, nen), grads (ne, nen, dim), vol (ne,), DOF = node*dim + axis.
"""
from __future__ import annotations

import numpy as np

from .._jit import njit
from ..models.exact import N_COEF

A1, A2, OMX, CR, KAP, ETA = range(N_COEF)


@njit
def _grad(x, conn, grads, e, H):
    """H = grad_X x on element e (H[i, j] = d x_i / d X_j)."""
    nen, d = grads.shape[1], grads.shape[2]
    for i in range(d):
        for j in range(d):
            H[i, j] = 0.0
    for a in range(nen):
        b = conn[e, a] * d
        for i in range(d):
            xi = x[b + i]
            for j in range(d):
                H[i, j] += xi * grads[e, a, j]


@njit
def _det_minus_one(H):
    """det(I + H) - 1 from the invariants of H (no cancellation at small H)."""
    if H.shape[0] == 3:
        tr = H[0, 0] + H[1, 1] + H[2, 2]
        i2 = (H[0, 0] * H[1, 1] - H[0, 1] * H[1, 0] + H[1, 1] * H[2, 2] - H[1, 2] * H[2, 1]
              + H[0, 0] * H[2, 2] - H[0, 2] * H[2, 0])
        i3 = (H[0, 0] * (H[1, 1] * H[2, 2] - H[1, 2] * H[2, 1]) - H[0, 1] * (H[1, 0] * H[2, 2] - H[1, 2] * H[2, 0])
              + H[0, 2] * (H[1, 0] * H[2, 1] - H[1, 1] * H[2, 0]))
        return tr + i2 + i3
    return H[0, 0] + H[1, 1] + H[0, 0] * H[1, 1] - H[0, 1] * H[1, 0]


@njit
def _inverse(H, J, Finv):
    """Finv = (I + H)^-1 given J = det(I + H)."""
    if H.shape[0] == 3:
        a, b, c = 1.0 + H[0, 0], H[0, 1], H[0, 2]
        d, e, f = H[1, 0], 1.0 + H[1, 1], H[1, 2]
        g, h, k = H[2, 0], H[2, 1], 1.0 + H[2, 2]
        Finv[0, 0] = (e * k - f * h) / J
        Finv[0, 1] = (c * h - b * k) / J
        Finv[0, 2] = (b * f - c * e) / J
        Finv[1, 0] = (f * g - d * k) / J
        Finv[1, 1] = (a * k - c * g) / J
        Finv[1, 2] = (c * d - a * f) / J
        Finv[2, 0] = (d * h - e * g) / J
        Finv[2, 1] = (b * g - a * h) / J
        Finv[2, 2] = (a * e - b * d) / J
    else:
        Finv[0, 0] = (1.0 + H[1, 1]) / J
        Finv[0, 1] = -H[0, 1] / J
        Finv[1, 0] = -H[1, 0] / J
        Finv[1, 1] = (1.0 + H[0, 0]) / J


@njit
def _mu_measure(H, Finv, sI, sJ, em):
    """em = (I - C^-1) / 2 = C^-1 E in Voigt order, E = (H + H^T + H^T H) / 2, symmetrised
    (C^-1 and E commute)."""
    d = H.shape[0]
    for c in range(sI.shape[0]):
        i, j = sI[c], sJ[c]
        s = 0.0
        for k in range(d):
            cik = 0.0
            cjk = 0.0
            for m in range(d):
                cik += Finv[i, m] * Finv[k, m]
                cjk += Finv[j, m] * Finv[k, m]
            ekj = H[k, j] + H[j, k]
            eki = H[k, i] + H[i, k]
            for m in range(d):
                ekj += H[m, k] * H[m, j]
                eki += H[m, k] * H[m, i]
            s += cik * ekj + cjk * eki
        em[c] = 0.25 * s


@njit
def _measures(x, conn, grads, sI, sJ, e, H, Finv, em):
    """(J, ln J) of element e for the nodal field x, with H, Finv and em filled; J <= 0: an
    inverted element (ln J = nan, em untouched)."""
    _grad(x, conn, grads, e, H)
    jm1 = _det_minus_one(H)
    J = 1.0 + jm1
    if not J > 0.0:
        return J, np.nan
    _inverse(H, J, Finv)
    _mu_measure(H, Finv, sI, sJ, em)
    return J, np.log1p(jm1)


@njit
def _force_tangent(conn, grads, vol, e, sl, sm, kl, km, h, Fp, Fpinv, sI, sJ, B, S, fe, Ke, want_k):
    """fe (nloc,) and, with want_k, Ke (nloc, nloc) of element e for mode stresses sl (scalar), sm
    (Voigt), stiffnesses kl, km and the push-forward Fp (inverse Fpinv)."""
    nen, d = grads.shape[1], grads.shape[2]
    V = vol[e]
    for c in range(sI.shape[0]):
        S[sI[c], sJ[c]] = sm[c]
        S[sJ[c], sI[c]] = sm[c]
    for a in range(nen):
        for i in range(d):
            s = 0.0
            for j in range(d):
                s += Fpinv[j, i] * grads[e, a, j]
            B[a, i] = s
    for a in range(nen):
        for i in range(d):
            s = 0.0
            for j in range(d):
                sg = 0.0
                for k in range(d):
                    sg += S[j, k] * grads[e, a, k]
                s += Fp[i, j] * sg
            fe[a * d + i] = V * (sl * B[a, i] + 2.0 * s)
    if not want_k:
        return
    for a in range(nen):
        for b in range(nen):
            g = 0.0
            bb = 0.0
            for j in range(d):
                sg = 0.0
                for k in range(d):
                    sg += S[j, k] * grads[e, b, k]
                g += grads[e, a, j] * sg
                bb += B[a, j] * B[b, j]
            for i in range(d):
                for k in range(d):
                    v = kl * B[a, i] * B[b, k] + km * B[a, k] * B[b, i] - h * sl * B[a, k] * B[b, i]
                    if i == k:
                        v += 2.0 * h * g + km * bb
                    Ke[a * d + i, b * d + k] = V * v


@njit
def _step_system(conn, grads, vol, sI, sJ, coef, region, slot, un, u1, th, ep, thD, epD, dt, mean, want_k,
                 emap, data, f):
    """The step's element forces f (all DOFs, overwritten) and, with want_k, its tangent added to
    data at emap (the CSR position of each element-matrix entry in the free block, -1 for a
    constrained row or column).  Returns the first inverted element (det F <= 0 at the step end
    or, with the mean balance, at its midpoint), or -1."""
    ne, nen, d = grads.shape
    ns = sI.shape[0]
    nloc = nen * d
    nb = slot.shape[1]
    H = np.empty((d, d))
    Finv = np.empty((d, d))
    Hm = np.empty((d, d))
    Fp = np.empty((d, d))
    Fpinv = np.empty((d, d))
    S = np.empty((d, d))
    B = np.empty((nen, d))
    em = np.empty(ns)
    sm = np.empty(ns)
    fe = np.empty(nloc)
    Ke = np.empty((nloc, nloc))
    h = 0.5 if mean else 1.0
    for k in range(f.shape[0]):
        f[k] = 0.0
    for e in range(ne):
        J, lnJ = _measures(u1, conn, grads, sI, sJ, e, H, Finv, em)
        if not J > 0.0:
            return e
        r = region[e]
        rl = (lnJ - th[e]) / dt
        sl = 0.0
        kl = 0.0
        km = 0.0
        for c in range(ns):
            sm[c] = 0.0
        for b in range(nb):
            s = slot[r, b]
            cl = coef[r, b, 0]
            cm = coef[r, b, 1]
            zl = th[e] - thD[e, s] if s >= 0 else th[e]
            sl += cl[A1] * zl + cl[A2] * rl
            kl += cl[A2]
            km += cm[A2]
            for c in range(ns):
                zm = ep[e, c] - epD[e, s, c] if s >= 0 else ep[e, c]
                sm[c] += cm[A1] * zm + cm[A2] * (em[c] - ep[e, c]) / dt
        kl /= dt
        km /= dt
        if mean:
            _grad(un, conn, grads, e, Hm)
            for i in range(d):
                for j in range(d):
                    Hm[i, j] = 0.5 * (Hm[i, j] + H[i, j])
            Jm = 1.0 + _det_minus_one(Hm)
            if not Jm > 0.0:
                return e
            _inverse(Hm, Jm, Fpinv)
            for i in range(d):
                for j in range(d):
                    Fp[i, j] = Hm[i, j] + (1.0 if i == j else 0.0)
        else:
            for i in range(d):
                for j in range(d):
                    Fp[i, j] = H[i, j] + (1.0 if i == j else 0.0)
                    Fpinv[i, j] = Finv[i, j]
        _force_tangent(conn, grads, vol, e, sl, sm, kl, km, h, Fp, Fpinv, sI, sJ, B, S, fe, Ke, want_k)
        for a in range(nen):
            base = conn[e, a] * d
            for i in range(d):
                f[base + i] += fe[a * d + i]
        if want_k:
            off = e * nloc * nloc
            for p in range(nloc):
                for q in range(nloc):
                    pos = emap[off + p * nloc + q]
                    if pos >= 0:
                        data[pos] += Ke[p, q]
    return -1


@njit
def _advance(conn, grads, sI, sJ, coef, region, slot, u1, th, ep, thD, epD, rth, rep, dt):
    """End of a converged step: rates r = (e(C_n+1) - e_n) / dt into rth, rep, the exact update
    e_D,b += omx_b (e_n - e_D,b) + cr_b r, then e_n <- e(C_n+1).  Returns the first inverted
    element or -1."""
    ne, nen, d = grads.shape
    ns = sI.shape[0]
    nb = slot.shape[1]
    H = np.empty((d, d))
    Finv = np.empty((d, d))
    em = np.empty(ns)
    for e in range(ne):
        J, lnJ = _measures(u1, conn, grads, sI, sJ, e, H, Finv, em)
        if not J > 0.0:
            return e
        r = region[e]
        rl = (lnJ - th[e]) / dt
        rth[e] = rl
        for c in range(ns):
            rep[e, c] = (em[c] - ep[e, c]) / dt
        for b in range(nb):
            s = slot[r, b]
            if s < 0:
                continue
            cl = coef[r, b, 0]
            cm = coef[r, b, 1]
            thD[e, s] += cl[OMX] * (th[e] - thD[e, s]) + cl[CR] * rl
            for c in range(ns):
                epD[e, s, c] += cm[OMX] * (ep[e, c] - epD[e, s, c]) + cm[CR] * rep[e, c]
        th[e] = lnJ
        for c in range(ns):
            ep[e, c] = em[c]
    return -1


@njit
def _inst_force(conn, grads, vol, sI, sJ, coef, region, slot, u, th, ep, thD, epD, rth, rep, rth_p, rep_p, w, f):
    """f = the force of the instantaneous stress kap (e - e_D) + eta r_hat at the state u (e = th,
    ep), r_hat = r + w (r - r_prev) (w extrapolates the step's mean rate to its end, as the
    linear kernels do), pushed forward by F(u).  Returns the first inverted element or -1."""
    ne, nen, d = grads.shape
    ns = sI.shape[0]
    nloc = nen * d
    nb = slot.shape[1]
    H = np.empty((d, d))
    Finv = np.empty((d, d))
    Fp = np.empty((d, d))
    S = np.empty((d, d))
    B = np.empty((nen, d))
    em = np.empty(ns)
    sm = np.empty(ns)
    fe = np.empty(nloc)
    Ke = np.empty((1, 1))
    for k in range(f.shape[0]):
        f[k] = 0.0
    for e in range(ne):
        J, lnJ = _measures(u, conn, grads, sI, sJ, e, H, Finv, em)
        if not J > 0.0:
            return e
        r = region[e]
        rl = rth[e] + w * (rth[e] - rth_p[e])
        sl = 0.0
        for c in range(ns):
            sm[c] = 0.0
        for b in range(nb):
            s = slot[r, b]
            cl = coef[r, b, 0]
            cm = coef[r, b, 1]
            zl = th[e] - thD[e, s] if s >= 0 else th[e]
            sl += cl[KAP] * zl + cl[ETA] * rl
            for c in range(ns):
                zm = ep[e, c] - epD[e, s, c] if s >= 0 else ep[e, c]
                sm[c] += cm[KAP] * zm + cm[ETA] * (rep[e, c] + w * (rep[e, c] - rep_p[e, c]))
        for i in range(d):
            for j in range(d):
                Fp[i, j] = H[i, j] + (1.0 if i == j else 0.0)
        _force_tangent(conn, grads, vol, e, sl, sm, 0.0, 0.0, 1.0, Fp, Finv, sI, sJ, B, S, fe, Ke, False)
        for a in range(nen):
            base = conn[e, a] * d
            for i in range(d):
                f[base + i] += fe[a * d + i]
    return -1


@njit
def _measures_all(conn, grads, sI, sJ, u, th, ep):
    """th = ln J, ep = (I - C^-1) / 2 per element for the field u; returns the first inverted
    element or -1."""
    ne, nen, d = grads.shape
    H = np.empty((d, d))
    Finv = np.empty((d, d))
    em = np.empty(sI.shape[0])
    for e in range(ne):
        J, lnJ = _measures(u, conn, grads, sI, sJ, e, H, Finv, em)
        if not J > 0.0:
            return e
        th[e] = lnJ
        for c in range(sI.shape[0]):
            ep[e, c] = em[c]
    return -1
