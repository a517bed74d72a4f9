"""The element passes of one semi-implicit step fused into one loop over the elements, serial or
parallel (prange), with the same bits either way.

After step n's solve, one pass per element: the step's rates from its final velocity, the
exact internal-variable update and the strain advance (passes._update), the instantaneous
stress of the record (passes._inst_force) where the element touches a recorded DOF, and the
mean stress of step n + 1 (passes._mean_force) from the trial velocity of that step, which
is zero away from the constrained DOFs.  The three separate passes read every element's
state three times and assemble the recorded force over the whole mesh; here the state is
read once and the recorded force is assembled from the support's elements alone.

Assembly: each element's nodal contributions (V sigma g_a, per node and axis) are written to
its row of `cm` (the mean force) or, for a support element, of `cr` (the recorded force).
Serially they are added to the force right away, in element order; in parallel the mean
force is gathered per node over its elements, in element order (Aux.inc_*).  A DOF's force is
therefore the same sum in the same order either way, and the same as the scatter of
passes._scatter: serial and parallel runs, and the separate passes, agree bit for bit.

Aux holds the mesh's incidence (inc_ptr, inc_e, inc_a: the elements of each node, ascending,
and the node's position in each), the support elements (sup_of: position in the support
list or -1; sup_e: the list; sup_dofs: the DOFs they touch), the elements that touch a
constrained DOF per free set (touch, (n_free_sets, ne)), and the support elements' rates of
this and the previous step (rth, rep, rth_p, rep_p), cm (ne, nen * dim), cr (n_sup, nen *
dim) and scratch per chunk of elements Hs (CHUNKS, 7), Ms (CHUNKS, 6).
"""
from __future__ import annotations

from collections import namedtuple

import numba
import numpy as np

from .._jit import njit, njit_inline, njit_parallel
from ..models.exact import A1, A2, CR, ETA, KAP, OMX
from .element import _grad_local

Aux = namedtuple("Aux", ["inc_ptr", "inc_e", "inc_a", "sup_of", "sup_e", "sup_dofs", "touch", "rth", "rep", "rth_p",
                         "rep_p", "cm", "cr", "Hs", "Ms"])
CHUNKS = 64  # the parallel pass's chunks of elements (the bits do not depend on them)


def aux(mesh, free_sets, record_dofs: np.ndarray) -> Aux:
    """The fused passes' arrays for a mesh, its free sets and its recorded DOFs."""
    conn = mesh.conn
    ne, nen = conn.shape
    dim = mesh.dim
    ns = 6 if dim == 3 else 3
    flat = conn.ravel()
    order = np.argsort(flat, kind="stable")  # by node, then element (flat is element-major)
    inc_ptr = np.zeros(mesh.n_nodes + 1, np.int64)
    np.cumsum(np.bincount(flat, minlength=mesh.n_nodes), out=inc_ptr[1:])
    rec_nodes = np.zeros(mesh.n_nodes, bool)
    rec_nodes[np.asarray(record_dofs) // dim] = True
    sup_e = np.flatnonzero(rec_nodes[conn].any(axis=1)).astype(np.int64)
    sup_of = np.full(ne, -1, np.int64)
    sup_of[sup_e] = np.arange(len(sup_e))
    sup_dofs = np.unique((conn[sup_e][:, :, None] * dim + np.arange(dim)).ravel()).astype(np.int64)
    touch = np.zeros((len(free_sets), ne), np.bool_)
    for i, free in enumerate(free_sets):
        fixed = np.ones(mesh.n_dof, bool)
        fixed[free] = False
        touch[i] = fixed.reshape(-1, dim)[conn].any(axis=(1, 2))
    n_sup = len(sup_e)
    return Aux(inc_ptr=inc_ptr, inc_e=(order // nen).astype(np.int64), inc_a=(order % nen).astype(np.int64),
               sup_of=sup_of, sup_e=sup_e, sup_dofs=sup_dofs, touch=touch, rth=np.zeros(n_sup),
               rep=np.zeros((n_sup, ns)), rth_p=np.zeros(n_sup), rep_p=np.zeros((n_sup, ns)),
               cm=np.empty((ne, nen * dim)), cr=np.empty((max(n_sup, 1), nen * dim)), Hs=np.empty((CHUNKS, 7)),
               Ms=np.empty((CHUNKS, 6)))


@njit_inline
def _contrib(grads, vol, e, sl, smu, out, row):
    """out[row, a * dim + i] = (V sigma g_a)_i with sigma = sl I + 2 smu: passes._scatter's terms."""
    V = vol[e]
    if grads.shape[2] == 3:
        s00 = V * (sl + 2.0 * smu[0])
        s11 = V * (sl + 2.0 * smu[1])
        s22 = V * (sl + 2.0 * smu[2])
        s01 = V * 2.0 * smu[3]
        s12 = V * 2.0 * smu[4]
        s02 = V * 2.0 * smu[5]
        for a in range(4):
            g0 = grads[e, a, 0]
            g1 = grads[e, a, 1]
            g2 = grads[e, a, 2]
            out[row, 3 * a] = s00 * g0 + s01 * g1 + s02 * g2
            out[row, 3 * a + 1] = s01 * g0 + s11 * g1 + s12 * g2
            out[row, 3 * a + 2] = s02 * g0 + s12 * g1 + s22 * g2
    else:
        s00 = V * (sl + 2.0 * smu[0])
        s11 = V * (sl + 2.0 * smu[1])
        s01 = V * 2.0 * smu[2]
        for a in range(3):
            g0 = grads[e, a, 0]
            g1 = grads[e, a, 1]
            out[row, 2 * a] = s00 * g0 + s01 * g1
            out[row, 2 * a + 1] = s01 * g0 + s11 * g1


@njit
def _range(e0, e1, scatter, conn, grads, vol, coef, region, slot, th, ep, thD, epD, vnew, vt, dt, rec, wx, nxt, touch,
           sup_of, rth, rep, rth_p, rep_p, cm, cr, H, smu, F, Fr):
    """The fused pass over elements e0 <= e < e1 (see the module docstring; tetrahedra take
    _range3 serially): contributions into
    cm (mean, when nxt) and cr (recorded, support elements, when rec), or, when `scatter`,
    into their first row and added to F and Fr right away.  One loop body written out (numba's
    IR inlining of a per-element function with this many arrays costs 3-6 x the work: reference
    counts per call)."""
    ns = ep.shape[1]
    nb = slot.shape[1]
    nen = conn.shape[1]
    dim = grads.shape[2]
    for e in range(e0, e1):
        _grad_local(vnew, conn, grads, e, H)
        r = region[e]
        rt = H[0]
        k = sup_of[e]
        if k >= 0:
            rth_p[k] = rth[k]
            rth[k] = rt
            for c in range(ns):
                rep_p[k, c] = rep[k, c]
                rep[k, c] = H[1 + c]
        for b in range(nb):
            s = slot[r, b]
            if s < 0:
                continue
            thD[e, s] += coef[r, b, 0, OMX] * (th[e] - thD[e, s]) + coef[r, b, 0, CR] * rt
            om = coef[r, b, 1, OMX]
            crt = coef[r, b, 1, CR]
            for c in range(ns):
                epD[e, s, c] += om * (ep[e, c] - epD[e, s, c]) + crt * H[1 + c]
        th[e] += dt * rt
        for c in range(ns):
            ep[e, c] += dt * H[1 + c]
        if rec and k >= 0:
            rr = rth[k] + wx * (rth[k] - rth_p[k])
            sl = 0.0
            for c in range(ns):
                smu[c] = 0.0
            for b in range(nb):
                s = slot[r, b]
                z = th[e] - thD[e, s] if s >= 0 else th[e]
                sl += coef[r, b, 0, KAP] * z + coef[r, b, 0, ETA] * rr
                kap = coef[r, b, 1, KAP]
                eta = coef[r, b, 1, ETA]
                for c in range(ns):
                    rc = rep[k, c] + wx * (rep[k, c] - rep_p[k, c])
                    z = ep[e, c] - epD[e, s, c] if s >= 0 else ep[e, c]
                    smu[c] += kap * z + eta * rc
            row = 0 if scatter else k
            _contrib(grads, vol, e, sl, smu, cr, row)
            if scatter:
                for a in range(nen):
                    bb = conn[e, a] * dim
                    for i in range(dim):
                        Fr[bb + i] += cr[0, a * dim + i]
        if nxt:
            if touch[e]:
                _grad_local(vt, conn, grads, e, H)
            else:  # no constrained DOF: the trial velocity's rate is exactly zero here
                for c in range(1 + ns):
                    H[c] = 0.0
            sl = 0.0
            for c in range(ns):
                smu[c] = 0.0
            for b in range(nb):
                s = slot[r, b]
                z = th[e] - thD[e, s] if s >= 0 else th[e]
                sl += coef[r, b, 0, A1] * z + coef[r, b, 0, A2] * H[0]
                a1 = coef[r, b, 1, A1]
                a2 = coef[r, b, 1, A2]
                for c in range(ns):
                    z = ep[e, c] - epD[e, s, c] if s >= 0 else ep[e, c]
                    smu[c] += a1 * z + a2 * H[1 + c]
            row = 0 if scatter else e
            _contrib(grads, vol, e, sl, smu, cm, row)
            if scatter:
                for a in range(nen):
                    bb = conn[e, a] * dim
                    for i in range(dim):
                        F[bb + i] += cm[0, a * dim + i]


@njit
def _range3(e0, e1, conn, grads, vol, coef, region, slot, th, ep, thD, epD, vnew, vt, dt, rec, wx, nxt, touch, sup_of,
            rth, rep, rth_p, rep_p, cr, smu, F, Fr):
    """_range for tetrahedra, serial (scatter): the same operations in the same order, with the
    element's rates, strains and stresses in scalars rather than scratch arrays (they stay in
    registers; ~2x faster), and no trial-velocity terms on elements away from the constrained
    DOFs (there the trial rate is exactly zero)."""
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
        if rec and k >= 0:  # the support's few elements: as _range
            rr = rth[k] + wx * (rth[k] - rth_p[k])
            sl = 0.0
            for c in range(6):
                smu[c] = 0.0
            for b in range(nb):
                s = slot[r, b]
                z = te - thD[e, s] if s >= 0 else te
                sl += coef[r, b, 0, KAP] * z + coef[r, b, 0, ETA] * rr
                kap = coef[r, b, 1, KAP]
                eta = coef[r, b, 1, ETA]
                for c in range(6):
                    rc = rep[k, c] + wx * (rep[k, c] - rep_p[k, c])
                    z = ep[e, c] - epD[e, s, c] if s >= 0 else ep[e, c]
                    smu[c] += kap * z + eta * rc
            _contrib(grads, vol, e, sl, smu, cr, 0)
            for a in range(4):
                bb = conn[e, a] * 3
                for i in range(3):
                    Fr[bb + i] += cr[0, a * 3 + i]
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


@njit_inline
def _clear_rec(ax, Fr):
    for i in range(ax.sup_dofs.shape[0]):
        Fr[ax.sup_dofs[i]] = 0.0


@njit
def _pass_serial(geo, coef, region, slot, th, ep, thD, epD, vnew, vt, dt, rec, wx, nxt, touch, ax, F, Fr):
    """The fused pass, element by element; F (the next step's mean force) and Fr (the recorded
    force, at the support's DOFs) are assembled as it goes."""
    if nxt:
        F[:] = 0.0
    if rec:
        _clear_rec(ax, Fr)
    if geo.grads.shape[2] == 3:
        _range3(0, geo.conn.shape[0], geo.conn, geo.grads, geo.vol, coef, region, slot, th, ep, thD, epD, vnew, vt, dt,
                rec, wx, nxt, touch, ax.sup_of, ax.rth, ax.rep, ax.rth_p, ax.rep_p, ax.cr, ax.Ms[0], F, Fr)
    else:
        _range(0, geo.conn.shape[0], True, geo.conn, geo.grads, geo.vol, coef, region, slot, th, ep, thD, epD, vnew, vt,
               dt, rec, wx, nxt, touch, ax.sup_of, ax.rth, ax.rep, ax.rth_p, ax.rep_p, ax.cm, ax.cr, ax.Hs[0], ax.Ms[0],
               F, Fr)


@njit_parallel
def _pass_parallel(geo, coef, region, slot, th, ep, thD, epD, vnew, vt, dt, rec, wx, nxt, touch, ax, F, Fr):
    """The fused pass over chunks of elements in parallel, then the mean force gathered per
    node (in element order) and the recorded force added over the support's elements (in
    order)."""
    ne = geo.conn.shape[0]
    n_chunks = ax.Hs.shape[0]  # chunks of elements, each with its scratch row
    for i in numba.prange(n_chunks):
        _range(i * ne // n_chunks, (i + 1) * ne // n_chunks, False, geo.conn, geo.grads, geo.vol, coef, region, slot,
               th, ep, thD, epD, vnew, vt, dt, rec, wx, nxt, touch, ax.sup_of, ax.rth, ax.rep, ax.rth_p, ax.rep_p,
               ax.cm, ax.cr, ax.Hs[i], ax.Ms[i], F, Fr)
    if nxt:
        dim = geo.grads.shape[2]
        nn = ax.inc_ptr.shape[0] - 1
        for node in numba.prange(nn):
            for i in range(dim):
                acc = 0.0
                for j in range(ax.inc_ptr[node], ax.inc_ptr[node + 1]):
                    acc += ax.cm[ax.inc_e[j], ax.inc_a[j] * dim + i]
                F[node * dim + i] = acc
    if rec:
        _clear_rec(ax, Fr)
        dim = geo.grads.shape[2]
        for k in range(ax.sup_e.shape[0]):
            e = ax.sup_e[k]
            for a in range(geo.conn.shape[1]):
                b = geo.conn[e, a] * dim
                for i in range(dim):
                    Fr[b + i] += ax.cr[k, a * dim + i]
