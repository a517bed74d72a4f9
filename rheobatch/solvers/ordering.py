"""Fill-reducing orderings of the free DOFs for the sparse LDL^T factorization.

Geometric nested dissection (recursive coordinate bisection): split a node set at the median
of its bounding box's longest axis, take as separator the nodes of the lower half that share
an element with the upper half, recurse on both halves and number the separator last.  On
meshes of solids this gives METIS-like fill at a fraction of the cost and needs nothing but
the node coordinates.  The DOFs of a node stay together.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .. import config

if TYPE_CHECKING:  # for the annotations; imported where used: a modal run needs no sparse matrix
    import scipy.sparse as sp


def node_graph(conn: np.ndarray, n_nodes: int) -> sp.csr_matrix:
    """Node adjacency of the element connectivity (no self loops)."""
    import scipy.sparse as sp
    nen = conn.shape[1]
    rows = np.repeat(conn, nen, axis=1).ravel()
    cols = np.tile(conn, (1, nen)).ravel()
    keep = rows != cols
    G = sp.csr_matrix((np.ones(int(keep.sum()), np.int8), (rows[keep], cols[keep])), shape=(n_nodes, n_nodes))
    G.sum_duplicates()
    return G


def nested_dissection(coords: np.ndarray, G: sp.csr_matrix, nodes: np.ndarray | None = None) -> np.ndarray:
    """An ordering of `nodes` (default all) by geometric nested dissection on the graph G."""
    indptr, indices = G.indptr, G.indices
    n = G.shape[0]
    nodes = np.arange(n) if nodes is None else np.asarray(nodes)
    inset = np.zeros(n, bool)
    side = np.zeros(n, np.int8)
    out: list[np.ndarray] = []
    stack = [(nodes, 0)]
    leaf = config.ORDERING_LEAF
    # iterative post-order: a task is (nodes, 0) to split, or (separator, 1) to emit
    while stack:
        part, emit = stack.pop()
        if emit or len(part) <= leaf:
            out.append(part)
            continue
        x = coords[part]
        ext = x.max(0) - x.min(0)
        ax = int(np.argmax(ext))
        if ext[ax] <= 0:
            out.append(part)
            continue
        xa = x[:, ax]
        c = np.median(xa)
        left = xa <= c
        if left.all():
            below = xa < c
            if not below.any():
                out.append(part)
                continue
            left = xa <= xa[below].max()
        L, R = part[left], part[~left]
        side[R] = 1
        inset[part] = True
        # neighbours of every node of L, vectorised over the CSR rows
        starts, stops = indptr[L], indptr[L + 1]
        counts = stops - starts
        owner = np.repeat(np.arange(len(L)), counts)
        offs = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
        nb = indices[np.repeat(starts, counts) + offs]
        hit = (side[nb] == 1) & inset[nb]
        is_sep = np.zeros(len(L), bool)
        is_sep[owner[hit]] = True
        side[R] = 0
        inset[part] = False
        sep, Lr = L[is_sep], L[~is_sep]
        if len(Lr) == 0 or len(R) == 0:
            out.append(part)
            continue
        # post-order: Lr, then R, then the separator (stack pops last-in first)
        stack.append((sep, 1))
        stack.append((R, 0))
        stack.append((Lr, 0))
    perm = np.concatenate(out) if out else np.zeros(0, np.int64)
    if len(perm) != len(nodes):  # pragma: no cover
        raise RuntimeError("internal: nested dissection lost nodes")
    return perm


def dof_ordering(mesh, free: np.ndarray) -> np.ndarray:
    """A permutation of positions 0..len(free)-1 of the free DOFs (row k of the permuted
    matrix is free DOF position perm[k]), nested dissection over their nodes."""
    d = mesh.dim
    G = mesh.cached(("node-graph",), lambda: node_graph(mesh.conn, mesh.n_nodes))
    fnodes = np.unique(free // d)
    order = nested_dissection(mesh.coords[fnodes], G[fnodes][:, fnodes].tocsr())
    node_order = fnodes[order]
    pos = np.full(mesh.n_dof, -1, np.int64)
    pos[free] = np.arange(len(free))
    dofs = (node_order[:, None] * d + np.arange(d)[None, :]).ravel()
    p = pos[dofs]
    return p[p >= 0]
