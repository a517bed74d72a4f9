"""Topology of a simplex mesh: its connected parts, and the nodes where it is not a manifold.

Both use one union-find in numpy (no scipy.sparse.csgraph, which would import
scipy.sparse.linalg and scipy.linalg: a generated box checks its parts without them).

- `parts(mesh)`: elements are connected when they share a node.  Several parts between the
  same plates are a legitimate body as long as each touches the support (the scene checks).
- `non_manifold(mesh)`: parts that share only an edge or a vertex are one part by nodes but
  not by faces.  At such a node the elements around it fall into two or more groups that
  are not joined through faces containing the node (two fans); a load passes the joint
  through a line or a point, where the stresses depend on the mesh.  Faces held by three or
  more elements (overlapping elements) are counted too.
"""
from __future__ import annotations

import numpy as np


def components(n: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(n,) the root of each of n items joined by the pairs (a[k], b[k]): the smallest item of
    its component."""
    a = np.asarray(a, np.int64).ravel()
    b = np.asarray(b, np.int64).ravel()
    root = np.arange(n)
    while True:
        ra, rb = root[a], root[b]
        apart = ra != rb
        if not apart.any():
            return root
        # hook each root onto the smallest root it links to (pointers only decrease: no cycles)
        np.minimum.at(root, np.maximum(ra, rb)[apart], np.minimum(ra, rb)[apart])
        while True:  # pointer jumping: every item to its tree's root
            up = root[root]
            if np.array_equal(up, root):
                break
            root = up


def parts_of(n_nodes: int, conn: np.ndarray) -> tuple[int, np.ndarray]:
    """(number of connected parts, (n_elem,) part index of each element): parts in the order
    of their lowest node; a node no element uses is a part of its own."""
    conn = np.asarray(conn, np.int64)
    a = np.repeat(conn[:, :1], conn.shape[1] - 1, axis=1)  # elements link their first node to the others
    root = components(n_nodes, a, conn[:, 1:])
    roots, node_label = np.unique(root, return_inverse=True)
    return len(roots), node_label.ravel()[conn[:, 0]]


def parts(mesh) -> tuple[int, np.ndarray]:
    """parts_of(mesh.n_nodes, mesh.conn)."""
    return parts_of(mesh.n_nodes, mesh.conn)


def non_manifold(conn: np.ndarray) -> tuple[np.ndarray, int]:
    """(sorted indices of the nodes where the mesh is not a manifold, number of faces held by
    more than two elements).

    Each (element, vertex) incidence is joined to the incidences of the same node in the
    elements across each face through that node; a node is manifold when all its incidences
    are then one group (its elements form one fan, a ball or a half-ball)."""
    conn = np.asarray(conn, np.int64)
    ne, nen = conn.shape
    loc = np.array([[j for j in range(nen) if j != k] for k in range(nen)])  # local vertices of face k
    fn = conn[:, loc].reshape(-1, nen - 1)  # (ne * nen, nen - 1) face nodes
    fl = np.broadcast_to(loc, (ne, nen, nen - 1)).reshape(-1, nen - 1)
    order = np.argsort(fn, axis=1)
    fn = np.take_along_axis(fn, order, axis=1)
    fl = np.take_along_axis(fl, order, axis=1)  # the local index of each sorted face node
    elem = np.repeat(np.arange(ne), nen)
    srt = np.argsort(_row_keys(fn), kind="stable")
    fn, fl, elem = fn[srt], fl[srt], elem[srt]
    same = np.all(fn[1:] == fn[:-1], axis=1)  # face k + 1 is face k in another element
    k = np.flatnonzero(same)
    starts = np.flatnonzero(np.r_[True, ~same])
    n_over = int(np.count_nonzero(np.diff(np.r_[starts, len(fn)]) > 2))
    inc_a = elem[k, None] * nen + fl[k]
    inc_b = elem[k + 1, None] * nen + fl[k + 1]
    root = components(ne * nen, inc_a, inc_b)
    # fans of a node: the distinct roots among its incidences
    key = np.unique(conn.ravel() * (ne * nen) + root)
    fans = np.bincount(key // (ne * nen))
    return np.flatnonzero(fans > 1), n_over


def _row_keys(rows: np.ndarray) -> np.ndarray:
    """One sortable key per row of non-negative integers: rows are equal iff their keys are."""
    span = int(rows.max()) + 1 if rows.size else 1
    if span ** rows.shape[1] < 2**63:
        key = np.zeros(len(rows), np.int64)
        for c in range(rows.shape[1]):
            key = key * span + rows[:, c]
        return key
    _, inv = np.unique(rows, axis=0, return_inverse=True)
    return inv.ravel()


def non_manifold_warning(mesh, limit: int = 8) -> str | None:
    """One line naming the non-manifold nodes by the mesh's node ids, or None."""
    nodes, n_over = non_manifold(mesh.conn)
    out = []
    if len(nodes):
        ids = ", ".join(str(int(i)) for i in np.sort(mesh.node_ids[nodes])[:limit])
        more = f", ... ({len(nodes)} in all)" if len(nodes) > limit else ""
        out.append(f"the mesh is not a manifold at {len(nodes)} node(s) ({ids}{more}): parts of the body touch there "
                   "only at an edge or a vertex, so load passes through a line or a point and the stresses there "
                   "depend on the mesh; join the parts by shared faces, or separate them")
    if n_over:
        out.append(f"{n_over} face(s) are held by more than two elements (overlapping elements)")
    return "; ".join(out) or None
