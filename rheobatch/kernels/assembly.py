"""The CSR pattern of the assembled DOF graph and the scatter map of element matrices into it.

Built from the node adjacency (a node row lists the nodes that share an element with it), so
the work is O(elements x nodes per element^2) with no global sort: on the 25^3 cube (82,944
tets, 12 million element-matrix entries) a sort of the entry keys costs seconds, this well
under one.  The result equals the sorted-unique construction (tests/test_kernels_assembly.py).
"""
from __future__ import annotations

import numpy as np

from .._jit import njit


@njit
def _pattern(conn, n_nodes, dim):
    """(indptr, indices, emap) for elements conn (n_elem, nen) with dim DOFs per node.  Rows
    list their columns in increasing order; emap[e*nloc*nloc + p*nloc + q] is the CSR position
    of entry (p, q) of element e's matrix (local DOF p = local node * dim + component)."""
    ne, nen = conn.shape
    # node -> elements
    nptr = np.zeros(n_nodes + 1, np.int64)
    for e in range(ne):
        for a in range(nen):
            nptr[conn[e, a] + 1] += 1
    for i in range(n_nodes):
        nptr[i + 1] += nptr[i]
    elems = np.empty(nptr[n_nodes], np.int64)
    fill = nptr[:n_nodes].copy()
    for e in range(ne):
        for a in range(nen):
            i = conn[e, a]
            elems[fill[i]] = e
            fill[i] += 1
    # node adjacency (self included), each row sorted
    mark = np.full(n_nodes, -1, np.int64)
    aptr = np.zeros(n_nodes + 1, np.int64)
    for i in range(n_nodes):
        c = 0
        for k in range(nptr[i], nptr[i + 1]):
            for a in range(nen):
                j = conn[elems[k], a]
                if mark[j] != i:
                    mark[j] = i
                    c += 1
        aptr[i + 1] = aptr[i] + c
    adj = np.empty(aptr[n_nodes], np.int64)
    mark[:] = -1
    for i in range(n_nodes):
        c = aptr[i]
        for k in range(nptr[i], nptr[i + 1]):
            for a in range(nen):
                j = conn[elems[k], a]
                if mark[j] != i:
                    mark[j] = i
                    adj[c] = j
                    c += 1
        # insertion sort: a row holds a few dozen nodes, and numba's sort costs seconds to compile
        for a in range(aptr[i] + 1, aptr[i + 1]):
            v = adj[a]
            b = a - 1
            while b >= aptr[i] and adj[b] > v:
                adj[b + 1] = adj[b]
                b -= 1
            adj[b + 1] = v
    # DOF rows: node row i expanded to its dim components, columns j*dim + b
    n_dof = n_nodes * dim
    indptr = np.zeros(n_dof + 1, np.int64)
    for i in range(n_nodes):
        deg = aptr[i + 1] - aptr[i]
        for a in range(dim):
            indptr[i * dim + a + 1] = indptr[i * dim + a] + deg * dim
    indices = np.empty(indptr[n_dof], np.int64)
    for i in range(n_nodes):
        for a in range(dim):
            p = indptr[i * dim + a]
            for k in range(aptr[i], aptr[i + 1]):
                for b in range(dim):
                    indices[p] = adj[k] * dim + b
                    p += 1
    nloc = nen * dim
    emap = np.empty(ne * nloc * nloc, np.int64)
    for e in range(ne):
        base = e * nloc * nloc
        for A in range(nen):
            i = conn[e, A]
            lo = aptr[i]
            for B in range(nen):
                j = conn[e, B]
                rank = 0
                while adj[lo + rank] != j:  # j is in node i's row: it shares element e
                    rank += 1
                for a in range(dim):
                    row0 = indptr[i * dim + a] + rank * dim
                    for b in range(dim):
                        emap[base + (A * dim + a) * nloc + B * dim + b] = row0 + b
    return indptr, indices, emap


@njit
def _assemble(emap, jl, jm, wl, wm, nnz):
    """CSR data of sum_e (wl_e J_lambda^e + wm_e J_mu^e), jl and jm flattened element-major."""
    out = np.zeros(nnz)
    per = len(emap) // len(wl)
    for e in range(len(wl)):
        a, b = wl[e], wm[e]
        for k in range(e * per, (e + 1) * per):
            out[emap[k]] += a * jl[k] + b * jm[k]
    return out


@njit
def _local_operators(grads, vol):
    """(J_lambda^e, J_mu^e), each (n_elem, nloc, nloc): entry (a i, b k) is V b_a,i b_b,k and
    V (delta_ik b_a.b_b + b_a,k b_b,i), b_a the gradient of node a's shape function."""
    ne, nen, d = grads.shape
    nloc = nen * d
    jl = np.empty((ne, nloc, nloc))
    jm = np.empty((ne, nloc, nloc))
    for e in range(ne):
        v = vol[e]
        for a in range(nen):
            for b in range(nen):
                dot = 0.0
                for i in range(d):
                    dot += grads[e, a, i] * grads[e, b, i]
                for i in range(d):
                    for k in range(d):
                        jl[e, a * d + i, b * d + k] = v * grads[e, a, i] * grads[e, b, k]
                        # rounded as the numpy version: V (delta_ik dot + b_a,k b_b,i)
                        m = grads[e, a, k] * grads[e, b, i]
                        if i == k:
                            m = dot + m
                        jm[e, a * d + i, b * d + k] = v * m
    return jl, jm
