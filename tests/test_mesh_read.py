"""Mesh import (rheobatch.mesh.read): round trips of the generated boxes through every
tested format with shuffled numbering, and the exact text of every defect's error or warning."""
import numpy as np
import pytest

meshio = pytest.importorskip("meshio")

from rheobatch.errors import InputError  # noqa: E402
from rheobatch.mesh import box3d  # noqa: E402
from rheobatch.mesh.read import read_mesh  # noqa: E402
from rheobatch.mesh.topology import parts  # noqa: E402

from .mesh_files import (BOX, RECT, WRITERS, check_same_body, facets_on, file_facets, msg, shuffled,  # noqa: E402
                         write_case, write_vtu)


# ---------------------------------------------------------------------- round trips
@pytest.mark.parametrize("kind", list(WRITERS))
@pytest.mark.parametrize("body", ["3d", "2d"])
def test_round_trip_shuffled(tmp_path, kind, body):
    ref = BOX if body == "3d" else RECT
    perm, coords, conn = shuffled(ref, seed=len(kind))
    path = write_case(tmp_path / "body", kind, coords, conn, file_facets(ref, perm), ref.dim)
    r = read_mesh(path, dim=2 if body == "2d" else None)
    assert r.warnings == []
    base = WRITERS[kind][3]
    bottom, top, body_name = WRITERS[kind][4]
    # node_ids name the file's nodes, so they map back to the generator's numbering
    orig = perm[r.mesh.node_ids - base]
    match = check_same_body(r, ref, orig)
    for name, ref_name in ((bottom, "bottom"), (top, "top")):
        np.testing.assert_array_equal(np.sort(orig[r.mesh.node_sets[name]]), ref.node_sets[ref_name])
    assert set(r.mesh.node_sets) == {bottom, top}
    np.testing.assert_array_equal(r.mesh.cell_sets[body_name], np.arange(ref.n_elem))
    assert len(set(match[r.mesh.cell_sets[body_name]])) == ref.n_elem
    assert r.stats["n_parts"] == 1 and r.stats["node_ids"] == ("file" if kind in ("abaqus",) or "gmsh" in kind
                                                               else "position")

def test_scale_mm_to_m(tmp_path):
    perm, coords, conn = shuffled(BOX)
    path = write_case(tmp_path / "mm", "gmsh41-binary", coords * 1000.0, conn, file_facets(BOX, perm), 3)
    r = read_mesh(path, scale=0.001)
    orig = perm[r.mesh.node_ids - 1]
    np.testing.assert_allclose(r.mesh.coords, BOX.coords[orig], rtol=1e-15, atol=1e-18)
    np.testing.assert_allclose(r.mesh.vol.sum(), 0.04 ** 3, rtol=1e-12)
    assert r.mesh.height == pytest.approx(0.04, rel=1e-14)

def test_2d_z_dropped_and_thickness(tmp_path):
    perm, coords, conn = shuffled(RECT)
    path = write_case(tmp_path / "r", "vtu", coords, conn, file_facets(RECT, perm), 2)
    r = read_mesh(path, dim=2, thickness=0.2)
    assert r.mesh.dim == 2 and r.mesh.thickness == 0.2
    np.testing.assert_allclose(r.mesh.vol.sum(), 0.04 * 0.045 * 0.2, rtol=1e-13)

def test_medit_and_abaqus_element_sets(tmp_path):
    """*ELEMENT, ELSET= on the second block only: meshio alone attaches it to the first."""
    rows = "\n".join(f"{k + 1}, " + ", ".join(f"{c:.17g}" for c in x) for k, x in enumerate(BOX.coords))
    tets = "\n".join(f"{e + 1}, " + ", ".join(str(i + 1) for i in row) for e, row in enumerate(BOX.conn))
    fb = facets_on(BOX, BOX.node_sets["top"])
    tris = "\n".join(f"{1000 + e}, " + ", ".join(str(i + 1) for i in row) for e, row in enumerate(fb))
    p = tmp_path / "a.inp"
    p.write_text(f"*NODE\n{rows}\n*ELEMENT, TYPE=C3D4\n{tets}\n*ELEMENT, TYPE=S3, ELSET=topface\n{tris}\n")
    r = read_mesh(p)
    np.testing.assert_array_equal(r.mesh.node_sets["topface"], BOX.node_sets["top"])
    assert "topface" not in r.mesh.cell_sets


# ---------------------------------------------------------------------- defects: errors
def test_bad_scale_and_dim(tmp_path):
    with pytest.raises(InputError) as e:
        read_mesh(tmp_path / "x.msh", scale=0)
    assert msg(e) == "mesh.scale: must be a number > 0 (file length unit -> m; got 0)"
    with pytest.raises(InputError) as e:
        read_mesh(tmp_path / "x.msh", dim=1)
    assert msg(e) == "mesh.dim: must be 2, 3 or absent (got 1)"

def test_unsupported_cell_types(tmp_path):
    pts = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], float)
    p = write_vtu(tmp_path / "hex.vtu", pts, [("hexahedron", np.arange(8)[None])])
    with pytest.raises(InputError) as e:
        read_mesh(p)
    assert msg(e) == ("mesh.file: hex.vtu: unsupported cell type(s) hexahedron x 1; rheobatch reads linear "
                      "tetrahedra (3D) or triangles (2D), with triangle, line and vertex cells for sets only")
    pts10 = np.vstack([pts[:4], np.random.default_rng(0).random((6, 3))])
    p = write_vtu(tmp_path / "t10.vtu", pts10, [("tetra10", np.arange(10)[None]), ("tetra", np.array([[0, 1, 3, 4]]))])
    with pytest.raises(InputError, match=r"unsupported cell type\(s\) tetra10 x 1;"):
        read_mesh(p)

def test_no_volume_cells(tmp_path):
    p = write_vtu(tmp_path / "lines.vtu", [[0, 0], [1, 0]], [("line", np.array([[0, 1]]))])
    with pytest.raises(InputError) as e:
        read_mesh(p)
    assert msg(e) == "mesh.file: lines.vtu has no tetrahedra or triangles (it has: line x 1)"
    # a gmsh surface mesh whose volume group was forgotten
    fb = facets_on(BOX, np.arange(BOX.n_nodes))
    boundary = fb[np.isin(fb, BOX.node_sets["bottom"]).all(1) | np.isin(fb, BOX.node_sets["top"]).all(1)]
    p = tmp_path / "surf.msh"
    meshio.write(p, meshio.Mesh(BOX.coords, [("triangle", boundary)]), file_format="gmsh22", binary=False)
    with pytest.raises(InputError) as e:
        read_mesh(p)
    assert msg(e) == ("mesh.file: surf.msh has no tetrahedra (it has: triangle x 64), and its triangles do not lie "
                      "in a plane z = constant, so it is no 2D mesh either; gmsh saves only the elements of physical "
                      "groups when there are any: add a physical volume (or surface in 2D), or set Mesh.SaveAll = 1")
    with pytest.raises(InputError) as e:
        read_mesh(p, dim=3)
    assert msg(e).startswith("mesh.file: surf.msh has no tetrahedra (dim = 3) (it has: triangle x 64); gmsh saves")
    p = write_vtu(tmp_path / "tet.vtu", BOX.coords, [("tetra", BOX.conn)])
    with pytest.raises(InputError) as e:
        read_mesh(p, dim=2)
    assert msg(e) == "mesh.file: tet.vtu has tetrahedra but dim = 2 was asked for (triangles)"

def test_2d_not_planar(tmp_path):
    pts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.5]])
    p = write_vtu(tmp_path / "tilt.vtu", pts, [("triangle", np.array([[0, 1, 2]]))])
    with pytest.raises(InputError) as e:
        read_mesh(p, dim=2)
    assert msg(e) == "mesh.file: tilt.vtu: a 2D mesh must lie in a plane z = constant (z ranges from 0 to 0.5)"

def test_non_finite_coordinate(tmp_path):
    pts = BOX.coords.copy()
    pts[7, 1] = np.nan
    p = write_vtu(tmp_path / "nan.vtu", pts, [("tetra", BOX.conn)])
    with pytest.raises(InputError) as e:
        read_mesh(p)
    assert msg(e) == "mesh.file: nan.vtu: node 7 (0-based, in file order) has a non-finite coordinate"

def test_zero_volume_element(tmp_path):
    b = BOX.node_sets["bottom"]
    flat = np.array([[b[0], b[1], b[5], b[6]]])  # four nodes of the plane y = 0
    p = write_vtu(tmp_path / "zero.vtu", BOX.coords, [("tetra", np.vstack([BOX.conn, flat]))])
    with pytest.raises(InputError) as e:
        read_mesh(p)
    assert msg(e) == ("mesh.file: zero.vtu: element 384 (counted from 0 among the file's tetra cells; nodes 0 1 25 26) "
                      "has zero volume (0.0e+00 x the mean element volume); 1 such element(s)")

def two_tets(h):
    """A regular tetrahedron and, on its face (0, 1, 2), a second one of height h: volume
    sqrt(3) h / 12, rms edge sqrt(2/3) (to O(h^2)), so quality 6 sqrt(2) V / l^3 = 2.25 h."""
    s = np.sqrt(3.0)
    pts = np.array([[0, 0, 0], [1, 0, 0], [0.5, s / 2, 0], [0.5, s / 6, np.sqrt(2 / 3)],
                    [0.5, s / 6, -h]])
    return pts, np.array([[0, 1, 2, 3], [0, 2, 1, 4]])

def test_flat_element_is_an_error(tmp_path):
    pts, conn = two_tets(1e-8)
    p = write_vtu(tmp_path / "flat.vtu", pts, [("tetra", conn)])
    with pytest.raises(InputError) as e:
        read_mesh(p)
    assert msg(e) == ("mesh.file: flat.vtu: element 1 (counted from 0 among the file's tetra cells; nodes 0 2 1 4) "
                      "is flat: quality 2.2e-08 < 1e-06 (1 = regular, 0 = flat); remesh")


# ---------------------------------------------------------------------- defects: warnings
def test_sliver_warning(tmp_path):
    pts, conn = two_tets(0.01)
    r = read_mesh(write_vtu(tmp_path / "sliver.vtu", pts, [("tetra", conn)]))
    assert r.warnings == ["1 element(s) have quality < 0.05 (1 = regular, 0 = flat); worst: element 1 "
                          "(counted from 0 among the file's tetra cells; nodes 0 2 1 4) at 0.0225"]
    assert r.stats["quality_min"] == pytest.approx(2.25 * 0.01, rel=1e-3)

def test_inverted_elements_reoriented(tmp_path):
    conn = BOX.conn.copy()
    conn[::3, [1, 2]] = conn[::3, [2, 1]]
    r = read_mesh(write_vtu(tmp_path / "inv.vtu", BOX.coords, [("tetra", conn)]))
    assert r.warnings == ["128 of 384 elements were inverted (negative volume) and have been reoriented "
                          "(two vertices swapped)"]
    assert r.stats["n_flipped"] == 128
    np.testing.assert_allclose(r.mesh.vol, BOX.vol, rtol=1e-12)
    np.testing.assert_allclose(r.mesh.J_mu.toarray(), BOX.J_mu.toarray(), rtol=0, atol=1e-12 * abs(BOX.J_mu).max())

def test_disconnected_parts_warning(tmp_path):
    small = box3d(2, 3, 2, 0.01, 0.01, 0.01)
    coords = np.vstack([BOX.coords, small.coords + [0.1, 0, 0]])
    conn = np.vstack([BOX.conn, small.conn + BOX.n_nodes])
    r = read_mesh(write_vtu(tmp_path / "two.vtu", coords, [("tetra", conn)]))
    assert r.warnings == ["the body has 2 disconnected parts (384, 12 elements); each part needs its own support"]
    n, labels = parts(r.mesh)
    assert n == 2 and np.bincount(labels).tolist() == [384, 12]

def test_duplicate_nodes_warning(tmp_path):
    """The box cut at x = 0.02 with the cut's nodes doubled: two halves, a seam."""
    x = BOX.coords[:, 0]
    cut = np.flatnonzero(np.isclose(x, 0.02))
    twin = np.full(BOX.n_nodes, -1)
    twin[cut] = BOX.n_nodes + np.arange(len(cut))
    conn = BOX.conn.copy()
    right = x[conn].mean(axis=1) > 0.02
    sub = conn[right]
    sub[np.isin(sub, cut)] = twin[sub[np.isin(sub, cut)]]
    conn[right] = sub
    coords = np.vstack([BOX.coords, BOX.coords[cut]])
    r = read_mesh(write_vtu(tmp_path / "seam.vtu", coords, [("tetra", conn)]))
    assert r.warnings == [
        "the body has 2 disconnected parts (192, 192 elements); each part needs its own support",
        "25 pair(s) of distinct nodes share coordinates (within 1e-09 x the body's size), e.g. nodes 2 and 125 at "
        "(0.02, 0, 0) m: the mesh is not conforming there; merge duplicate nodes in the mesher"]

def test_duplicate_elements_merged_with_both_groups(tmp_path):
    """gmsh 2.2 writes an element once per physical group: one element, two cell sets."""
    cells = [("tetra", BOX.conn), ("tetra", BOX.conn[:10])]
    cd = {"gmsh:physical": [np.full(384, 1), np.full(10, 2)], "gmsh:geometrical": [np.full(384, 1), np.full(10, 1)]}
    fd = {"gel": np.array([1, 3]), "core": np.array([2, 3])}
    p = tmp_path / "dup.msh"
    meshio.write(p, meshio.Mesh(BOX.coords, cells, cell_data=cd, field_data=fd), file_format="gmsh22", binary=False)
    r = read_mesh(p)
    assert r.warnings == ["10 duplicate element(s) (same nodes) merged into one each; gmsh 2.2 files repeat an "
                          "element for every physical group it belongs to"]
    assert r.mesh.n_elem == 384
    np.testing.assert_array_equal(r.mesh.conn, BOX.conn)
    np.testing.assert_array_equal(r.mesh.cell_sets["gel"], np.arange(384))
    np.testing.assert_array_equal(r.mesh.cell_sets["core"], np.arange(10))

def test_empty_set_and_set_off_the_body(tmp_path):
    """A named group without elements is kept empty (the scene check names it); a group
    whose nodes are not on the body loses them."""
    pts = np.vstack([BOX.coords, [[1.0, 1.0, 1.0]]])
    cells = [("tetra", BOX.conn), ("vertex", np.array([[125]]))]
    cd = {"gmsh:physical": [np.full(384, 1), np.array([4])], "gmsh:geometrical": [np.full(384, 1), np.array([1])]}
    fd = {"gel": np.array([1, 3]), "side": np.array([3, 2]), "tip": np.array([4, 0])}
    p = tmp_path / "empty.msh"
    meshio.write(p, meshio.Mesh(pts, cells, cell_data=cd, field_data=fd), file_format="gmsh22", binary=False)
    r = read_mesh(p)
    assert r.warnings == [
        "set 'side' has no cells or nodes in empty.msh (kept as an empty set)",
        "1 node(s) not used by any tetrahedron were dropped; node_ids keep the file's numbering",
        "set 'tip': 1 of its 1 nodes lie on no element (dropped from the set)"]
    assert len(r.mesh.node_sets["side"]) == 0 and len(r.mesh.node_sets["tip"]) == 0


# ---------------------------------------------------------------------- the cylinder example
CYLINDER = __import__("pathlib").Path(__file__).resolve().parents[1] / "examples" / "cylinder" / "cylinder.msh"

def test_shipped_cylinder_reads_clean():
    r = read_mesh(CYLINDER, scale=0.001)
    m = r.mesh
    assert r.warnings == [] and r.format == "gmsh 4.1 ascii"
    assert r.stats["n_flipped"] == 0 and r.stats["n_parts"] == 1 and r.stats["quality_min"] > 0.3
    assert set(m.node_sets) == {"bottom", "top", "side"} and set(m.cell_sets) == {"gel"}
    np.testing.assert_array_equal(m.cell_sets["gel"], np.arange(m.n_elem))
    assert m.extent(0) == pytest.approx(0.02) and m.height == pytest.approx(0.02)
    assert np.all(m.coords[m.node_sets["bottom"], 1] == 0.0)
    assert np.all(m.coords[m.node_sets["top"], 1] == pytest.approx(0.02, abs=1e-15))
    # the polygonal rim loses a little of pi r^2 h
    assert m.vol.sum() == pytest.approx(np.pi * 0.01 ** 2 * 0.02, rel=0.01)
    assert CYLINDER.stat().st_size < 1_000_000

def test_bad_thickness(tmp_path):
    with pytest.raises(InputError) as e:
        read_mesh(tmp_path / "x.msh", thickness=-1.0)
    assert msg(e) == "mesh.thickness: must be a number > 0 [m] (got -1.0)"

def test_quadratic_elements_are_refused_with_the_mesher_setting():
    import tempfile
    from pathlib import Path
    pts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    mids = np.array([(pts[a] + pts[b]) / 2 for a, b in [(0, 1), (1, 2), (0, 2), (0, 3), (1, 3), (2, 3)]])
    with tempfile.TemporaryDirectory() as d:
        p = write_vtu(Path(d) / "q.vtu", np.vstack([pts, mids]), [("tetra10", np.arange(10)[None])])
        with pytest.raises(InputError) as e:
            read_mesh(p)
    assert msg(e).endswith("vertex cells for sets only; mesh with linear elements (gmsh: Mesh.ElementOrder = 1)")
