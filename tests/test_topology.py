"""Mesh topology (rheobatch.mesh.topology): connected parts against scipy's graph components,
and non-manifold joints (parts that touch only at an edge or a vertex) named by node ids."""
from types import SimpleNamespace

import numpy as np
import pytest

from rheobatch.mesh import box3d, rect2d
from rheobatch.mesh import cylinder as cyl
from rheobatch.mesh.base import Mesh, oriented
from rheobatch.mesh.topology import non_manifold, non_manifold_warning, parts


def scipy_parts(n_nodes, conn):
    """The reference: connected components of the node graph (scipy), per element."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components
    rows = np.repeat(conn[:, :1], conn.shape[1] - 1, axis=1).ravel()
    g = sp.coo_matrix((np.ones(len(rows)), (rows, conn[:, 1:].ravel())), shape=(n_nodes, n_nodes))
    n, label = connected_components(g, directed=False)
    return n, label[conn[:, 0]]


@pytest.mark.parametrize("seed", range(5))
def test_parts_match_scipy_components(seed):
    rng = np.random.default_rng(seed)
    for _ in range(200):
        n = int(rng.integers(1, 50))
        conn = rng.integers(0, n, size=(int(rng.integers(1, 30)), int(rng.integers(2, 5))))
        mesh = SimpleNamespace(conn=conn, n_nodes=n)  # nodes no element uses are parts of their own, as in scipy
        got, want = parts(mesh), scipy_parts(n, conn)
        assert got[0] == want[0] and np.array_equal(got[1], want[1])


def test_parts_of_boxes():
    b = box3d(4, 3, 3, 0.01, 0.01, 0.01)
    assert parts(b)[0] == 1
    two = SimpleNamespace(conn=np.vstack([b.conn + b.n_nodes, b.conn]), n_nodes=2 * b.n_nodes)  # numbered backwards
    n, label = parts(two)
    assert n == 2 and label.tolist() == [1] * b.n_elem + [0] * b.n_elem


def joined(mesh, shift, ids_from=1):
    """mesh and a copy moved by `shift`, coincident nodes merged; node ids ids_from.. (as a
    gmsh file's tags)."""
    coords = np.vstack([mesh.coords, mesh.coords + shift])
    uniq, inv = np.unique(np.round(coords, 12), axis=0, return_inverse=True)
    conn = inv.ravel()[np.vstack([mesh.conn, mesh.conn + mesh.n_nodes])]
    conn, _ = oriented(uniq, conn)
    return Mesh(uniq, conn, node_ids=np.arange(ids_from, ids_from + len(uniq)))


@pytest.mark.parametrize("shift,where", [((0.01, 0.01, 0.0), "edge"), ((0.01, 0.01, 0.01), "vertex")])
def test_boxes_touching_at_an_edge_or_a_vertex(shift, where):
    cube = box3d(3, 3, 3, 0.005, 0.005, 0.005)
    m = joined(cube, shift, ids_from=101)
    nodes, n_over = non_manifold(m.conn)
    assert parts(m)[0] == 1 and n_over == 0
    on = np.all(np.isclose(m.coords[:, :2], 0.01), axis=1)
    if where == "vertex":
        on &= np.isclose(m.coords[:, 2], 0.01)
    np.testing.assert_array_equal(nodes, np.flatnonzero(on))
    ids = ", ".join(str(i) for i in m.node_ids[nodes])
    assert non_manifold_warning(m) == (
        f"the mesh is not a manifold at {len(nodes)} node(s) ({ids}): parts of the body touch there only at an edge "
        "or a vertex, so load passes through a line or a point and the stresses there depend on the mesh; join the "
        "parts by shared faces, or separate them")
    assert len(nodes) == (3 if where == "edge" else 1)


def test_triangles_touching_at_a_vertex():
    sq = rect2d(3, 3, 0.01, 0.01)
    m = joined(sq, (0.02, 0.02))
    nodes, _ = non_manifold(m.conn)
    assert m.coords[nodes].tolist() == [[0.02, 0.02]]
    assert non_manifold(joined(sq, (0.02, 0.0)).conn)[0].size == 0  # sharing an edge is manifold in 2D


def test_manifold_meshes_and_overlapping_elements():
    for m in (box3d(4, 4, 4, 1, 1, 1), rect2d(4, 5, 1, 1), cyl.cylinder(0.02, 0.02, 2), cyl.cylinder(0.02, 0.01, 1,
                                                                                                     "quarter")):
        assert non_manifold(m.conn) == (pytest.approx([]), 0) and non_manifold_warning(m) is None
    b = box3d(3, 3, 3, 1, 1, 1)
    faces = np.sort(np.concatenate([np.delete(b.conn, k, axis=1) for k in range(4)]), axis=1)
    uniq, count = np.unique(faces, axis=0, return_counts=True)
    inner = uniq[count == 2][0]
    coords = np.vstack([b.coords, b.coords[inner].mean(axis=0) + 0.1])  # a third element on an inner face
    m = Mesh(coords, oriented(coords, np.vstack([b.conn, np.r_[inner, len(b.coords)]]))[0])
    assert non_manifold(m.conn)[1] == 1
    assert non_manifold_warning(m).endswith("1 face(s) are held by more than two elements (overlapping elements)")
