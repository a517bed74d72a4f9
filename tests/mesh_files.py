"""Mesh files written for the reader's tests: the generated boxes with shuffled numbering,
in every tested format, with named sets carried the way each format carries them."""
import numpy as np
import pytest

from rheobatch.mesh import box3d, rect2d

meshio = pytest.importorskip("meshio")

BOX = box3d(5, 5, 5, 0.01, 0.01, 0.01)
RECT = rect2d(5, 4, 0.01, 0.015)


def facets_on(mesh, nodes):
    """Boundary facets (triangles in 3D, edges in 2D) whose nodes all lie in `nodes`."""
    inside = np.zeros(mesh.n_nodes, bool)
    inside[nodes] = True
    nen = mesh.conn.shape[1]
    out = [np.delete(mesh.conn, k, axis=1) for k in range(nen)]
    f = np.concatenate(out)
    f = f[inside[f].all(axis=1)]
    return np.unique(np.sort(f, axis=1), axis=0)

def shuffled(mesh, seed=0):
    """(perm, coords, conn): file node k is mesh node perm[k]; elements in random order, each
    with its vertices evenly permuted (orientation kept)."""
    rng = np.random.default_rng(seed)
    perm = rng.permutation(mesh.n_nodes)
    inv = np.empty_like(perm)
    inv[perm] = np.arange(len(perm))
    conn = inv[mesh.conn][rng.permutation(mesh.n_elem)]
    even = [0, 1, 2, 3] if mesh.dim == 3 else [0, 1, 2]
    conn = conn[:, [1, 0, 3, 2] if mesh.dim == 3 else [1, 2, 0]] if seed % 2 else conn[:, even]
    return perm, mesh.coords[perm], conn

def pad3(coords):
    return np.column_stack([coords, np.zeros(len(coords))]) if coords.shape[1] == 2 else coords

WRITERS = {  # name -> (extension, meshio file_format, kwargs, base of node ids, set names)
    "gmsh22-ascii": (".msh", "gmsh22", {"binary": False}, 1, ("bottom", "top", "body")),
    "gmsh22-binary": (".msh", "gmsh22", {"binary": True}, 1, ("bottom", "top", "body")),
    "gmsh41-ascii": (".msh", "gmsh", {"binary": False}, 1, ("bottom", "top", "body")),
    "gmsh41-binary": (".msh", "gmsh", {"binary": True}, 1, ("bottom", "top", "body")),
    "vtu": (".vtu", "vtu", {}, 0, ("1", "2", "3")),
    "vtk": (".vtk", "vtk", {}, 0, ("1", "2", "3")),
    "abaqus": (".inp", "abaqus", {}, 1, ("bottom", "top", "body")),
    "medit": (".mesh", "medit", {}, 1, ("1", "2", "3")),
}

def write_case(path, kind, coords, conn, facets, dim):
    """Write a body with facet groups bottom (tag 1) and top (tag 2) and the volume group
    body (tag 3) the way each format carries named sets."""
    ext, fmt, kw, _, _ = WRITERS[kind]
    vol, fac = ("tetra", "triangle") if dim == 3 else ("triangle", "line")
    cells = [(vol, conn), (fac, facets[0]), (fac, facets[1])]
    pts = pad3(coords)
    if fmt in ("gmsh22", "gmsh", "vtu", "vtk"):
        cd = {"gmsh:physical": [np.full(len(c), t) for (_, c), t in zip(cells, (3, 1, 2))],
              "gmsh:geometrical": [np.full(len(c), t) for (_, c), t in zip(cells, (1, 1, 2))]}
        fd = {"bottom": np.array([1, dim - 1]), "top": np.array([2, dim - 1]), "body": np.array([3, dim])}
        pd = {}
        if fmt == "gmsh":  # meshio's 4.1 writer needs each node's entity (dim, tag)
            dt = np.tile([dim, 1], (len(pts), 1))
            dt[np.unique(facets[0])] = [dim - 1, 1]
            dt[np.unique(facets[1])] = [dim - 1, 2]
            pd = {"gmsh:dim_tags": dt}
        m = meshio.Mesh(pts, cells, point_data=pd, cell_data=cd, field_data=fd if "gmsh" in fmt else None)
    elif fmt == "abaqus":
        m = meshio.Mesh(pts, cells, point_sets={"bottom": np.unique(facets[0]), "top": np.unique(facets[1])},
                        cell_sets={"body": [np.arange(len(conn)), np.zeros(0, int), np.zeros(0, int)]})
    else:
        m = meshio.Mesh(pts, cells, cell_data={"medit:ref": [np.full(len(c), t)
                                                             for (_, c), t in zip(cells, (3, 1, 2))]})
    path = path.with_suffix(ext)
    meshio.write(path, m, file_format=fmt, **kw)
    return path

def file_facets(mesh, perm):
    inv = np.empty_like(perm)
    inv[perm] = np.arange(len(perm))
    return [inv[facets_on(mesh, mesh.node_sets[s])] for s in ("bottom", "top")]

def check_same_body(r, ref, orig):
    """r.mesh is ref with node i of r being node orig[i] of ref (elements in any order)."""
    m = r.mesh
    assert (m.n_nodes, m.n_elem, m.dim) == (ref.n_nodes, ref.n_elem, ref.dim)
    np.testing.assert_array_equal(m.coords, ref.coords[orig])
    key = {tuple(row): e for e, row in enumerate(np.sort(ref.conn, axis=1))}
    match = np.array([key[tuple(row)] for row in np.sort(orig[m.conn], axis=1)])
    assert sorted(match) == list(range(ref.n_elem))
    np.testing.assert_allclose(m.vol, ref.vol[match], rtol=1e-12, atol=0)
    dofs = (orig[:, None] * ref.dim + np.arange(ref.dim)).ravel()
    J = ref.J_lambda.toarray()[np.ix_(dofs, dofs)]
    assert np.max(np.abs(m.J_lambda.toarray() - J)) <= 1e-12 * np.max(np.abs(J))
    Jm = ref.J_mu.toarray()[np.ix_(dofs, dofs)]
    assert np.max(np.abs(m.J_mu.toarray() - Jm)) <= 1e-12 * np.max(np.abs(Jm))
    return match

def msg(excinfo):
    return str(excinfo.value)

def write_vtu(path, points, cells):
    meshio.write(path, meshio.Mesh(pad3(np.asarray(points, float)), cells))
    return path
