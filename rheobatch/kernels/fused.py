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
from .fused_serial import _tets, _tris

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
    """The fused pass over elements e0 <= e < e1 (see the module docstring; the serial pass
    runs kernels.fused_serial's, written out per element type): contributions into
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
    # written out per element type (kernels.fused_serial): the same bits as _range, which only
    # the parallel pass compiles
    if geo.grads.shape[2] == 3:
        _tets(0, geo.conn.shape[0], geo.conn, geo.grads, geo.vol, coef, region, slot, th, ep, thD, epD, vnew, vt, dt,
              rec, wx, nxt, touch, ax.sup_of, ax.rth, ax.rep, ax.rth_p, ax.rep_p, F, Fr)
    else:
        _tris(0, geo.conn.shape[0], geo.conn, geo.grads, geo.vol, coef, region, slot, th, ep, thD, epD, vnew, vt, dt,
              rec, wx, nxt, touch, ax.sup_of, ax.rth, ax.rep, ax.rth_p, ax.rep_p, F, Fr)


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
