"""The serial fused element pass (kernels.fused) written out per element type, tetrahedra
(_tets) and triangles (_tris): the same operations in the same order as fused._range, so the
same bits, with an element's rates, strains and stresses in scalars rather than scratch arrays
(they stay in registers: the pass takes 0.53 instead of 0.83 ms a step on the 13^3 cube), and
without the trial-velocity terms on elements away from the constrained DOFs (their trial rate
is exactly zero, and a2 * 0 added to a sum that starts at +0 changes nothing).  The support's
elements' record is written out too: a call per element to a shared helper with this many
arrays cost 0.2-0.3 ms a step on 13^3 (reference counts).  The serial pass compiles only
these; fused._range stays the parallel pass's.
"""
from __future__ import annotations

from .._jit import njit
from ..models.exact import A1, A2, CR, ETA, KAP, OMX


@njit
def _tets(e0, e1, conn, grads, vol, coef, region, slot, th, ep, thD, epD, vnew, vt, dt, rec, wx, nxt, touch, sup_of,
            rth, rep, rth_p, rep_p, F, Fr):
    """fused._range for tetrahedra, serially (scatter)."""
    nb = slot.shape[1]
    for e in range(e0, e1):
        h00 = h01 = h02 = h10 = h11 = h12 = h20 = h21 = h22 = 0.0
        for a in range(4):
            b = conn[e, a] * 3
            x0 = vnew[b]
            x1 = vnew[b + 1]
            x2 = vnew[b + 2]
            g0 = grads[e, a, 0]
            g1 = grads[e, a, 1]
            g2 = grads[e, a, 2]
            h00 += x0 * g0
            h01 += x0 * g1
            h02 += x0 * g2
            h10 += x1 * g0
            h11 += x1 * g1
            h12 += x1 * g2
            h20 += x2 * g0
            h21 += x2 * g1
            h22 += x2 * g2
        rt = h00 + h11 + h22
        q0 = h00
        q1 = h11
        q2 = h22
        q3 = 0.5 * (h01 + h10)
        q4 = 0.5 * (h12 + h21)
        q5 = 0.5 * (h02 + h20)
        r = region[e]
        k = sup_of[e]
        if k >= 0:
            rth_p[k] = rth[k]
            rth[k] = rt
            for c in range(6):
                rep_p[k, c] = rep[k, c]
            rep[k, 0] = q0
            rep[k, 1] = q1
            rep[k, 2] = q2
            rep[k, 3] = q3
            rep[k, 4] = q4
            rep[k, 5] = q5
        te = th[e]
        x0 = ep[e, 0]
        x1 = ep[e, 1]
        x2 = ep[e, 2]
        x3 = ep[e, 3]
        x4 = ep[e, 4]
        x5 = ep[e, 5]
        for b in range(nb):
            s = slot[r, b]
            if s < 0:
                continue
            thD[e, s] += coef[r, b, 0, OMX] * (te - thD[e, s]) + coef[r, b, 0, CR] * rt
            om = coef[r, b, 1, OMX]
            crt = coef[r, b, 1, CR]
            epD[e, s, 0] += om * (x0 - epD[e, s, 0]) + crt * q0
            epD[e, s, 1] += om * (x1 - epD[e, s, 1]) + crt * q1
            epD[e, s, 2] += om * (x2 - epD[e, s, 2]) + crt * q2
            epD[e, s, 3] += om * (x3 - epD[e, s, 3]) + crt * q3
            epD[e, s, 4] += om * (x4 - epD[e, s, 4]) + crt * q4
            epD[e, s, 5] += om * (x5 - epD[e, s, 5]) + crt * q5
        te += dt * rt
        x0 += dt * q0
        x1 += dt * q1
        x2 += dt * q2
        x3 += dt * q3
        x4 += dt * q4
        x5 += dt * q5
        th[e] = te
        ep[e, 0] = x0
        ep[e, 1] = x1
        ep[e, 2] = x2
        ep[e, 3] = x3
        ep[e, 4] = x4
        ep[e, 5] = x5
        if rec and k >= 0:  # the recorded force: stress kap (e - e_D) + eta r_hat, r_hat extrapolated
            rr = rt + wx * (rt - rth_p[k])
            w0 = q0 + wx * (q0 - rep_p[k, 0])
            w1 = q1 + wx * (q1 - rep_p[k, 1])
            w2 = q2 + wx * (q2 - rep_p[k, 2])
            w3 = q3 + wx * (q3 - rep_p[k, 3])
            w4 = q4 + wx * (q4 - rep_p[k, 4])
            w5 = q5 + wx * (q5 - rep_p[k, 5])
            sl = m0 = m1 = m2 = m3 = m4 = m5 = 0.0
            for b in range(nb):
                s = slot[r, b]
                if s >= 0:
                    z = te - thD[e, s]
                    z0 = x0 - epD[e, s, 0]
                    z1 = x1 - epD[e, s, 1]
                    z2 = x2 - epD[e, s, 2]
                    z3 = x3 - epD[e, s, 3]
                    z4 = x4 - epD[e, s, 4]
                    z5 = x5 - epD[e, s, 5]
                else:
                    z = te
                    z0 = x0
                    z1 = x1
                    z2 = x2
                    z3 = x3
                    z4 = x4
                    z5 = x5
                sl += coef[r, b, 0, KAP] * z + coef[r, b, 0, ETA] * rr
                kap = coef[r, b, 1, KAP]
                eta = coef[r, b, 1, ETA]
                m0 += kap * z0 + eta * w0
                m1 += kap * z1 + eta * w1
                m2 += kap * z2 + eta * w2
                m3 += kap * z3 + eta * w3
                m4 += kap * z4 + eta * w4
                m5 += kap * z5 + eta * w5
            V = vol[e]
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
                Fr[bb] += s00 * g0 + s01 * g1 + s02 * g2
                Fr[bb + 1] += s01 * g0 + s11 * g1 + s12 * g2
                Fr[bb + 2] += s02 * g0 + s12 * g1 + s22 * g2
        if nxt:
            tch = touch[e]
            p0 = p1 = p2 = p3 = p4 = p5 = pt = 0.0
            if tch:
                h00 = h01 = h02 = h10 = h11 = h12 = h20 = h21 = h22 = 0.0
                for a in range(4):
                    b = conn[e, a] * 3
                    y0 = vt[b]
                    y1 = vt[b + 1]
                    y2 = vt[b + 2]
                    g0 = grads[e, a, 0]
                    g1 = grads[e, a, 1]
                    g2 = grads[e, a, 2]
                    h00 += y0 * g0
                    h01 += y0 * g1
                    h02 += y0 * g2
                    h10 += y1 * g0
                    h11 += y1 * g1
                    h12 += y1 * g2
                    h20 += y2 * g0
                    h21 += y2 * g1
                    h22 += y2 * g2
                pt = h00 + h11 + h22
                p0 = h00
                p1 = h11
                p2 = h22
                p3 = 0.5 * (h01 + h10)
                p4 = 0.5 * (h12 + h21)
                p5 = 0.5 * (h02 + h20)
            sl = m0 = m1 = m2 = m3 = m4 = m5 = 0.0
            for b in range(nb):
                s = slot[r, b]
                if s >= 0:
                    z = te - thD[e, s]
                    z0 = x0 - epD[e, s, 0]
                    z1 = x1 - epD[e, s, 1]
                    z2 = x2 - epD[e, s, 2]
                    z3 = x3 - epD[e, s, 3]
                    z4 = x4 - epD[e, s, 4]
                    z5 = x5 - epD[e, s, 5]
                else:
                    z = te
                    z0 = x0
                    z1 = x1
                    z2 = x2
                    z3 = x3
                    z4 = x4
                    z5 = x5
                a1 = coef[r, b, 1, A1]
                if tch:
                    sl += coef[r, b, 0, A1] * z + coef[r, b, 0, A2] * pt
                    a2 = coef[r, b, 1, A2]
                    m0 += a1 * z0 + a2 * p0
                    m1 += a1 * z1 + a2 * p1
                    m2 += a1 * z2 + a2 * p2
                    m3 += a1 * z3 + a2 * p3
                    m4 += a1 * z4 + a2 * p4
                    m5 += a1 * z5 + a2 * p5
                else:  # a2 * 0 added to a finite sum changes at most the sign of a zero
                    sl += coef[r, b, 0, A1] * z
                    m0 += a1 * z0
                    m1 += a1 * z1
                    m2 += a1 * z2
                    m3 += a1 * z3
                    m4 += a1 * z4
                    m5 += a1 * z5
            V = vol[e]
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
                F[bb] += s00 * g0 + s01 * g1 + s02 * g2
                F[bb + 1] += s01 * g0 + s11 * g1 + s12 * g2
                F[bb + 2] += s02 * g0 + s12 * g1 + s22 * g2


@njit
def _tris(e0, e1, conn, grads, vol, coef, region, slot, th, ep, thD, epD, vnew, vt, dt, rec, wx, nxt, touch, sup_of,
          rth, rep, rth_p, rep_p, F, Fr):
    """fused._range for triangles (plane strain), serially (scatter)."""
    nb = slot.shape[1]
    for e in range(e0, e1):
        h00 = h01 = h10 = h11 = 0.0
        for a in range(3):
            b = conn[e, a] * 2
            x0 = vnew[b]
            x1 = vnew[b + 1]
            g0 = grads[e, a, 0]
            g1 = grads[e, a, 1]
            h00 += x0 * g0
            h01 += x0 * g1
            h10 += x1 * g0
            h11 += x1 * g1
        rt = h00 + h11
        q0 = h00
        q1 = h11
        q2 = 0.5 * (h01 + h10)
        r = region[e]
        k = sup_of[e]
        if k >= 0:
            rth_p[k] = rth[k]
            rth[k] = rt
            for c in range(3):
                rep_p[k, c] = rep[k, c]
            rep[k, 0] = q0
            rep[k, 1] = q1
            rep[k, 2] = q2
        te = th[e]
        x0 = ep[e, 0]
        x1 = ep[e, 1]
        x2 = ep[e, 2]
        for b in range(nb):
            s = slot[r, b]
            if s < 0:
                continue
            thD[e, s] += coef[r, b, 0, OMX] * (te - thD[e, s]) + coef[r, b, 0, CR] * rt
            om = coef[r, b, 1, OMX]
            crt = coef[r, b, 1, CR]
            epD[e, s, 0] += om * (x0 - epD[e, s, 0]) + crt * q0
            epD[e, s, 1] += om * (x1 - epD[e, s, 1]) + crt * q1
            epD[e, s, 2] += om * (x2 - epD[e, s, 2]) + crt * q2
        te += dt * rt
        x0 += dt * q0
        x1 += dt * q1
        x2 += dt * q2
        th[e] = te
        ep[e, 0] = x0
        ep[e, 1] = x1
        ep[e, 2] = x2
        if rec and k >= 0:  # the recorded force: stress kap (e - e_D) + eta r_hat, r_hat extrapolated
            rr = rt + wx * (rt - rth_p[k])
            w0 = q0 + wx * (q0 - rep_p[k, 0])
            w1 = q1 + wx * (q1 - rep_p[k, 1])
            w2 = q2 + wx * (q2 - rep_p[k, 2])
            sl = m0 = m1 = m2 = 0.0
            for b in range(nb):
                s = slot[r, b]
                if s >= 0:
                    z = te - thD[e, s]
                    z0 = x0 - epD[e, s, 0]
                    z1 = x1 - epD[e, s, 1]
                    z2 = x2 - epD[e, s, 2]
                else:
                    z = te
                    z0 = x0
                    z1 = x1
                    z2 = x2
                sl += coef[r, b, 0, KAP] * z + coef[r, b, 0, ETA] * rr
                kap = coef[r, b, 1, KAP]
                eta = coef[r, b, 1, ETA]
                m0 += kap * z0 + eta * w0
                m1 += kap * z1 + eta * w1
                m2 += kap * z2 + eta * w2
            V = vol[e]
            s00 = V * (sl + 2.0 * m0)
            s11 = V * (sl + 2.0 * m1)
            s01 = V * 2.0 * m2
            for a in range(3):
                bb = conn[e, a] * 2
                g0 = grads[e, a, 0]
                g1 = grads[e, a, 1]
                Fr[bb] += s00 * g0 + s01 * g1
                Fr[bb + 1] += s01 * g0 + s11 * g1
        if nxt:
            tch = touch[e]
            p0 = p1 = p2 = pt = 0.0
            if tch:
                h00 = h01 = h10 = h11 = 0.0
                for a in range(3):
                    b = conn[e, a] * 2
                    y0 = vt[b]
                    y1 = vt[b + 1]
                    g0 = grads[e, a, 0]
                    g1 = grads[e, a, 1]
                    h00 += y0 * g0
                    h01 += y0 * g1
                    h10 += y1 * g0
                    h11 += y1 * g1
                pt = h00 + h11
                p0 = h00
                p1 = h11
                p2 = 0.5 * (h01 + h10)
            sl = m0 = m1 = m2 = 0.0
            for b in range(nb):
                s = slot[r, b]
                if s >= 0:
                    z = te - thD[e, s]
                    z0 = x0 - epD[e, s, 0]
                    z1 = x1 - epD[e, s, 1]
                    z2 = x2 - epD[e, s, 2]
                else:
                    z = te
                    z0 = x0
                    z1 = x1
                    z2 = x2
                a1 = coef[r, b, 1, A1]
                if tch:
                    sl += coef[r, b, 0, A1] * z + coef[r, b, 0, A2] * pt
                    a2 = coef[r, b, 1, A2]
                    m0 += a1 * z0 + a2 * p0
                    m1 += a1 * z1 + a2 * p1
                    m2 += a1 * z2 + a2 * p2
                else:
                    sl += coef[r, b, 0, A1] * z
                    m0 += a1 * z0
                    m1 += a1 * z1
                    m2 += a1 * z2
            V = vol[e]
            s00 = V * (sl + 2.0 * m0)
            s11 = V * (sl + 2.0 * m1)
            s01 = V * 2.0 * m2
            for a in range(3):
                bb = conn[e, a] * 2
                g0 = grads[e, a, 0]
                g1 = grads[e, a, 1]
                F[bb] += s00 * g0 + s01 * g1
                F[bb + 1] += s01 * g0 + s11 * g1
