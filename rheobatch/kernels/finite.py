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

Every element is worked in 3D scalars: a triangle (plane strain) is the same element with
H_i2 = H_2j = 0, so F_zz = 1, its e_mu,zz = 0 and its z forces drop.  Voigt components are the
3D ones (xx, yy, zz, xy, yz, xz); a 2D state stores (xx, yy, xy), components VOIGT2 of them.
Scalars, not small arrays: numba allocates arrays on the heap, and the element math through
them ran 4-6x slower (measured).

Layout as kernels.element: conn (ne, nen), grads (ne, nen, dim), vol (ne,), DOF = node*dim + axis.
"""
from __future__ import annotations

import numpy as np

from .._jit import njit, njit_inline
from ..models.exact import A1, A2, ETA, KAP  # the coefficient rows, defined once
from .passes import _dashpot_update

# what one pass over the elements does
FORCE, TANGENT, MATERIAL, ADVANCE, RECORD, MEASURE = range(6)


@njit_inline
def _hgrad(x, conn, grads, e):
    """H = grad_X x on element e as 9 scalars (row-major; zero outside the plane in 2D)."""
    nen, d = grads.shape[1], grads.shape[2]
    h00 = h01 = h02 = h10 = h11 = h12 = h20 = h21 = h22 = 0.0
    if d == 3:
        for a in range(nen):
            b = conn[e, a] * 3
            x0, x1, x2 = x[b], x[b + 1], x[b + 2]
            g0, g1, g2 = grads[e, a, 0], grads[e, a, 1], grads[e, a, 2]
            h00 += x0 * g0
            h01 += x0 * g1
            h02 += x0 * g2
            h10 += x1 * g0
            h11 += x1 * g1
            h12 += x1 * g2
            h20 += x2 * g0
            h21 += x2 * g1
            h22 += x2 * g2
    else:
        for a in range(nen):
            b = conn[e, a] * 2
            x0, x1 = x[b], x[b + 1]
            g0, g1 = grads[e, a, 0], grads[e, a, 1]
            h00 += x0 * g0
            h01 += x0 * g1
            h10 += x1 * g0
            h11 += x1 * g1
    return h00, h01, h02, h10, h11, h12, h20, h21, h22


@njit
def _det_inv(h00, h01, h02, h10, h11, h12, h20, h21, h22):
    """(det(I + H) - 1, then (I + H)^-1 row-major): the determinant from the invariants of H,
    without cancellation at small H."""
    tr = h00 + h11 + h22
    i2 = h00 * h11 - h01 * h10 + h11 * h22 - h12 * h21 + h00 * h22 - h02 * h20
    i3 = h00 * (h11 * h22 - h12 * h21) - h01 * (h10 * h22 - h12 * h20) + h02 * (h10 * h21 - h11 * h20)
    jm1 = tr + i2 + i3
    J = 1.0 + jm1
    a, b, c = 1.0 + h00, h01, h02
    d, e, f = h10, 1.0 + h11, h12
    g, h, k = h20, h21, 1.0 + h22
    return (jm1, (e * k - f * h) / J, (c * h - b * k) / J, (b * f - c * e) / J,
            (f * g - d * k) / J, (a * k - c * g) / J, (c * d - a * f) / J,
            (d * h - e * g) / J, (b * g - a * h) / J, (a * e - b * d) / J)


@njit
def _mu_measure(h00, h01, h02, h10, h11, h12, h20, h21, h22, i00, i01, i02, i10, i11, i12, i20, i21, i22):
    """e_mu = (I - C^-1) / 2 = C^-1 E (Voigt xx, yy, zz, xy, yz, xz), E = (H + H^T + H^T H) / 2
    formed without cancellation; C^-1 = F^-1 F^-T.  C^-1 and E commute: the product is
    symmetrised."""
    c00 = i00 * i00 + i01 * i01 + i02 * i02
    c11 = i10 * i10 + i11 * i11 + i12 * i12
    c22 = i20 * i20 + i21 * i21 + i22 * i22
    c01 = i00 * i10 + i01 * i11 + i02 * i12
    c12 = i10 * i20 + i11 * i21 + i12 * i22
    c02 = i00 * i20 + i01 * i21 + i02 * i22
    # 2E = H + H^T + H^T H
    g00 = 2.0 * h00 + h00 * h00 + h10 * h10 + h20 * h20
    g11 = 2.0 * h11 + h01 * h01 + h11 * h11 + h21 * h21
    g22 = 2.0 * h22 + h02 * h02 + h12 * h12 + h22 * h22
    g01 = h01 + h10 + h00 * h01 + h10 * h11 + h20 * h21
    g12 = h12 + h21 + h01 * h02 + h11 * h12 + h21 * h22
    g02 = h02 + h20 + h00 * h02 + h10 * h12 + h20 * h22
    # (C^-1 2E)_ij, symmetrised: ((C^-1 2E)_ij + (C^-1 2E)_ji) / 4 = (C^-1 E + E C^-1)_ij / 2
    p00 = c00 * g00 + c01 * g01 + c02 * g02
    p11 = c01 * g01 + c11 * g11 + c12 * g12
    p22 = c02 * g02 + c12 * g12 + c22 * g22
    p01 = c00 * g01 + c01 * g11 + c02 * g12
    p10 = c01 * g00 + c11 * g01 + c12 * g02
    p12 = c01 * g02 + c11 * g12 + c12 * g22
    p21 = c02 * g01 + c12 * g11 + c22 * g12
    p02 = c00 * g02 + c01 * g12 + c02 * g22
    p20 = c02 * g00 + c12 * g01 + c22 * g02
    return 0.5 * p00, 0.5 * p11, 0.5 * p22, 0.25 * (p01 + p10), 0.25 * (p12 + p21), 0.25 * (p02 + p20)


@njit_inline
def _kinematics(x, conn, grads, e):
    """(ok, ln J, H (9), F^-1 (9), e_mu (6, Voigt 3D)) of element e for the nodal field x; ok is
    False for an inverted element (det F <= 0)."""
    h = _hgrad(x, conn, grads, e)
    r = _det_inv(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8])
    jm1 = r[0]
    if not 1.0 + jm1 > 0.0:
        z = (0.0,) * 9
        return False, 0.0, h, z, (0.0,) * 6
    i = (r[1], r[2], r[3], r[4], r[5], r[6], r[7], r[8], r[9])
    em = _mu_measure(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8],
                     i[0], i[1], i[2], i[3], i[4], i[5], i[6], i[7], i[8])
    return True, np.log1p(jm1), h, i, em


@njit_inline
def _force(conn, grads, vol, e, f, sl, s, fp, fi, B):
    """f_a += V (s_lambda b_a + 2 Fp s_mu G_a), b_a = Fp^-T G_a (fp, fi: Fp and its inverse,
    row-major; s: s_mu, Voigt 3D); B (nen, 6) keeps b_a and s_mu G_a for the tangent."""
    nen, d = grads.shape[1], grads.shape[2]
    V = vol[e]
    for a in range(nen):
        g0 = grads[e, a, 0]
        g1 = grads[e, a, 1]
        g2 = grads[e, a, 2] if d == 3 else 0.0
        b0 = fi[0] * g0 + fi[3] * g1 + fi[6] * g2
        b1 = fi[1] * g0 + fi[4] * g1 + fi[7] * g2
        b2 = fi[2] * g0 + fi[5] * g1 + fi[8] * g2
        q0 = s[0] * g0 + s[3] * g1 + s[5] * g2
        q1 = s[3] * g0 + s[1] * g1 + s[4] * g2
        q2 = s[5] * g0 + s[4] * g1 + s[2] * g2
        B[a, 0], B[a, 1], B[a, 2], B[a, 3], B[a, 4], B[a, 5] = b0, b1, b2, q0, q1, q2
        base = conn[e, a] * d
        f[base] += V * (sl * b0 + 2.0 * (fp[0] * q0 + fp[1] * q1 + fp[2] * q2))
        f[base + 1] += V * (sl * b1 + 2.0 * (fp[3] * q0 + fp[4] * q1 + fp[5] * q2))
        if d == 3:
            f[base + 2] += V * (sl * b2 + 2.0 * (fp[6] * q0 + fp[7] * q1 + fp[8] * q2))


@njit_inline
def _tangent(grads, vol, e, sl, kl, km, h, geo, B, emap, data):
    """K_(ai)(bk) = V [geo (2h d_ik G_a.s_mu G_b - h s_lambda b_ak b_bi) + k_lambda b_ai b_bk
    + k_mu (d_ik b_a.b_b + b_ak b_bi)] added to data at emap (B from _force; a constrained entry
    points at the spare last slot of data); geo = 0 keeps the material part only (positive
    definite: the fallback where the stress terms make the tangent indefinite)."""
    nen, d = grads.shape[1], grads.shape[2]
    nloc = nen * d
    V = vol[e]
    off = e * nloc * nloc
    c_bb = V * (km - geo * h * sl)  # on b_ak b_bi
    c_ab = V * kl  # on b_ai b_bk
    c_g = V * geo * 2.0 * h
    c_d = V * km
    for a in range(nen):
        a0, a1, a2 = B[a, 0], B[a, 1], B[a, 2]
        ga0, ga1 = grads[e, a, 0], grads[e, a, 1]
        ga2 = grads[e, a, 2] if d == 3 else 0.0
        for b in range(nen):
            b0, b1, b2 = B[b, 0], B[b, 1], B[b, 2]
            diag = c_g * (ga0 * B[b, 3] + ga1 * B[b, 4] + ga2 * B[b, 5]) + c_d * (a0 * b0 + a1 * b1 + a2 * b2)
            r0 = off + a * d * nloc + b * d
            if d == 3:
                r1 = r0 + nloc
                r2 = r1 + nloc
                data[emap[r0]] += c_ab * a0 * b0 + c_bb * a0 * b0 + diag
                data[emap[r0 + 1]] += c_ab * a0 * b1 + c_bb * a1 * b0
                data[emap[r0 + 2]] += c_ab * a0 * b2 + c_bb * a2 * b0
                data[emap[r1]] += c_ab * a1 * b0 + c_bb * a0 * b1
                data[emap[r1 + 1]] += c_ab * a1 * b1 + c_bb * a1 * b1 + diag
                data[emap[r1 + 2]] += c_ab * a1 * b2 + c_bb * a2 * b1
                data[emap[r2]] += c_ab * a2 * b0 + c_bb * a0 * b2
                data[emap[r2 + 1]] += c_ab * a2 * b1 + c_bb * a1 * b2
                data[emap[r2 + 2]] += c_ab * a2 * b2 + c_bb * a2 * b2 + diag
            else:
                r1 = r0 + nloc
                data[emap[r0]] += c_ab * a0 * b0 + c_bb * a0 * b0 + diag
                data[emap[r0 + 1]] += c_ab * a0 * b1 + c_bb * a1 * b0
                data[emap[r1]] += c_ab * a1 * b0 + c_bb * a0 * b1
                data[emap[r1 + 1]] += c_ab * a1 * b1 + c_bb * a1 * b1 + diag


@njit_inline
def _push_forward(un, conn, grads, e, h, i, mean):
    """(ok, Fp, Fp^-1), row-major: F_n+1 (end balance) or the midpoint F_m = I + (H_n + H_n+1) / 2
    (mean balance; ok False where it is inverted)."""
    if not mean:
        return True, (1.0 + h[0], h[1], h[2], h[3], 1.0 + h[4], h[5], h[6], h[7], 1.0 + h[8]), i
    n = _hgrad(un, conn, grads, e)
    m = (0.5 * (n[0] + h[0]), 0.5 * (n[1] + h[1]), 0.5 * (n[2] + h[2]), 0.5 * (n[3] + h[3]),
         0.5 * (n[4] + h[4]), 0.5 * (n[5] + h[5]), 0.5 * (n[6] + h[6]), 0.5 * (n[7] + h[7]), 0.5 * (n[8] + h[8]))
    r = _det_inv(m[0], m[1], m[2], m[3], m[4], m[5], m[6], m[7], m[8])
    fp = (1.0 + m[0], m[1], m[2], m[3], 1.0 + m[4], m[5], m[6], m[7], 1.0 + m[8])
    return 1.0 + r[0] > 0.0, fp, (r[1], r[2], r[3], r[4], r[5], r[6], r[7], r[8], r[9])


@njit
def _pass(what, conn, grads, vol, coef, region, slot, un, u1, th, ep, thD, epD, rth, rep, rth_p, rep_p, th1, ep1,
          dt, w, mean, emap, data, f):
    """One pass over the elements; returns the first inverted element (det F <= 0) or -1.

    FORCE, TANGENT, MATERIAL: the step's element forces at u1 into f (all DOFs, overwritten)
      and (TANGENT: the tangent; MATERIAL: its material part) added to data at emap, the CSR
      position of each element-matrix entry in the free block (len(data) - 1, a spare slot, for
      a constrained row or column); the measures of u1 into th1, ep1.  The mean balance (mean)
      pushes forward by the step's midpoint.
    ADVANCE: the end of a converged step, from the measures th1, ep1 its last FORCE pass left:
      rates r = (e(C(u1)) - e_n) / dt into rth, rep, the exact update e_D,b += omx_b (e_n -
      e_D,b) + cr_b r, then e_n <- e(C(u1)) in th, ep (no kinematics: a fraction of a pass).
    RECORD: f = the force of the instantaneous stress kap (e - e_D) + eta r_hat at u1 (e = th,
      ep), r_hat = r + w (r - r_prev) (w extrapolates the step's mean rate to its end, as the
      linear kernels do), pushed forward by F(u1).
    MEASURE: th = ln J, ep = (I - C^-1) / 2 of u1.
    """
    ne, nen, d = grads.shape
    ns = ep.shape[1]
    nb = slot.shape[1]
    B = np.empty((nen, 6))
    s = np.empty(6)
    cmap = np.array([0, 1, 3]) if ns == 3 else np.arange(6)  # stored component -> 3D Voigt
    if what <= MATERIAL or what == RECORD:
        for k in range(f.shape[0]):
            f[k] = 0.0
    h = 0.5 if mean else 1.0
    geo = 1.0 if what == TANGENT else 0.0
    if what == ADVANCE:
        for e in range(ne):
            rl = (th1[e] - th[e]) / dt
            rth[e] = rl
            for c in range(ns):
                rep[e, c] = (ep1[e, c] - ep[e, c]) / dt
            _dashpot_update(coef, region, slot, e, th, ep, thD, epD, rl, rep)
            th[e] = th1[e]
            for c in range(ns):
                ep[e, c] = ep1[e, c]
        return -1
    for e in range(ne):
        ok, lnJ, H, Fi, em = _kinematics(u1, conn, grads, e)
        if not ok:
            return e
        r = region[e]
        if what == MEASURE:
            th[e] = lnJ
            for c in range(ns):
                ep[e, c] = em[cmap[c]]
            continue
        # the mode stresses: instantaneous (RECORD) or of the step
        sl = 0.0
        kl = 0.0
        km = 0.0
        for c in range(6):
            s[c] = 0.0
        if what == RECORD:
            rl = rth[e] + w * (rth[e] - rth_p[e])
        else:
            rl = (lnJ - th[e]) / dt
            th1[e] = lnJ
            for c in range(ns):
                ep1[e, c] = em[cmap[c]]
        for b in range(nb):
            sb = slot[r, b]
            cl = coef[r, b, 0]
            cm = coef[r, b, 1]
            zl = th[e] - thD[e, sb] if sb >= 0 else th[e]
            if what == RECORD:
                sl += cl[KAP] * zl + cl[ETA] * rl
                for c in range(ns):
                    z = ep[e, c] - epD[e, sb, c] if sb >= 0 else ep[e, c]
                    s[cmap[c]] += cm[KAP] * z + cm[ETA] * (rep[e, c] + w * (rep[e, c] - rep_p[e, c]))
            else:
                sl += cl[A1] * zl + cl[A2] * rl
                kl += cl[A2]
                km += cm[A2]
                for c in range(ns):
                    z = ep[e, c] - epD[e, sb, c] if sb >= 0 else ep[e, c]
                    s[cmap[c]] += cm[A1] * z + cm[A2] * (em[cmap[c]] - ep[e, c]) / dt
        ok, fp, fi = _push_forward(un, conn, grads, e, H, Fi, mean and what != RECORD)
        if not ok:
            return e
        _force(conn, grads, vol, e, f, sl, s, fp, fi, B)
        if what == TANGENT or what == MATERIAL:
            _tangent(grads, vol, e, sl, kl / dt, km / dt, h, geo, B, emap, data)
    return -1
