"""Mesh formats (rheobatch.mesh.formats): which reader a file gets, the file's own node
numbers (gmsh tags, Abaqus numbers) recovered behind meshio, and unreadable files."""
import numpy as np
import pytest

meshio = pytest.importorskip("meshio")

from rheobatch.errors import InputError  # noqa: E402
from rheobatch.mesh.read import read_mesh  # noqa: E402

from .mesh_files import BOX, check_same_body, file_facets, msg, shuffled, write_case  # noqa: E402


def test_file_not_found(tmp_path):
    with pytest.raises(InputError) as e:
        read_mesh(tmp_path / "nope.msh")
    assert msg(e) == f"mesh.file: file not found: {tmp_path / 'nope.msh'}"
    assert e.value.field == "mesh.file"

def test_unknown_format(tmp_path):
    p = tmp_path / "body.xyz"
    p.write_text("1 2 3\n")
    with pytest.raises(InputError) as e:
        read_mesh(p)
    assert msg(e).startswith("mesh.file: unknown mesh format '.xyz' of body.xyz (supported: .msh (gmsh 2.2, 4.1), "
                             ".vtu, .vtk, .inp (Abaqus), .mesh/.meshb (Medit); also read through meshio: .avs, ")
    assert "\n" not in msg(e)

def test_corrupt_file(tmp_path):
    p = tmp_path / "bad.msh"
    p.write_bytes(b"$MeshFormat\n4.1 0 8\n$EndMeshFormat\n$Nodes\n1 2 1 2\n3 1 0 2\n1\n")
    with pytest.raises(InputError) as e:
        read_mesh(p)
    assert msg(e).startswith("mesh.file: cannot read bad.msh as gmsh (gmsh: ")
    assert "\n" not in msg(e)

def test_gmsh41_node_order_differs_from_tags(tmp_path):
    """meshio's 4.1 writer groups nodes by entity, so the file order is not the tag order:
    node_ids must come from the tags, not the positions."""
    perm, coords, conn = shuffled(BOX, seed=3)
    path = write_case(tmp_path / "b", "gmsh41-ascii", coords, conn, file_facets(BOX, perm), 3)
    r = read_mesh(path)
    assert not np.array_equal(r.mesh.node_ids, np.arange(1, BOX.n_nodes + 1))
    np.testing.assert_array_equal(np.sort(r.mesh.node_ids), np.arange(1, BOX.n_nodes + 1))

def write_msh_sparse(path, version, coords, tags, conn, groups, extra_nodes=()):
    """Hand-written ASCII gmsh file with arbitrary node tags.  groups: name -> (dim, tag,
    cell type, connectivity in tags)."""
    gtype = {"tetra": 4, "triangle": 2, "line": 1, "vertex": 15}
    dim = {"tetra": 3, "triangle": 2, "line": 1, "vertex": 0}
    nodes = [(int(t), x) for t, x in zip(tags, coords)] + list(extra_nodes)
    lines = ["$MeshFormat", f"{version} 0 8", "$EndMeshFormat", "$PhysicalNames", str(len(groups))]
    lines += [f'{d} {t} "{n}"' for n, (d, t, _, _) in groups.items()]
    lines += ["$EndPhysicalNames"]
    blocks = [(d, t, ct, c) for d, t, ct, c in groups.values()]
    if version == "2.2":
        lines += ["$Nodes", str(len(nodes))]
        lines += [f"{t} {float(x[0])!r} {float(x[1])!r} {float(x[2])!r}" for t, x in nodes] + ["$EndNodes"]
        rows, k = [], 1
        for d, t, ct, c in blocks:
            for row in c:
                rows.append(f"{k} {gtype[ct]} 2 {t} {t} " + " ".join(map(str, row)))
                k += 1
        lines += ["$Elements", str(len(rows))] + rows + ["$EndElements"]
    else:
        ents = {0: [], 1: [], 2: [], 3: []}
        for d, t, ct, c in blocks:
            ents[dim[ct]].append(t)
        lines += ["$Entities", " ".join(str(len(ents[d])) for d in range(4))]
        for d in range(4):
            for t in ents[d]:
                box = "0 0 0" if d == 0 else "0 0 0 1 1 1"
                lines.append(f"{t} {box} 1 {t}" + ("" if d == 0 else " 0"))
        lines += ["$EndEntities"]
        # all nodes in one volume entity, deliberately not in tag order
        lines += ["$Nodes", f"1 {len(nodes)} {min(t for t, _ in nodes)} {max(t for t, _ in nodes)}",
                  f"3 {ents[3][0]} 0 {len(nodes)}"]
        lines += [str(t) for t, _ in nodes]
        lines += [f"{float(x[0])!r} {float(x[1])!r} {float(x[2])!r}" for _, x in nodes] + ["$EndNodes"]
        n_el = sum(len(c) for *_, c in blocks)
        lines += ["$Elements", f"{len(blocks)} {n_el} 1 {n_el}"]
        k = 1
        for d, t, ct, c in blocks:
            lines.append(f"{dim[ct]} {t} {gtype[ct]} {len(c)}")
            for row in c:
                lines.append(f"{k} " + " ".join(map(str, row)))
                k += 1
        lines += ["$EndElements"]
    path.write_text("\n".join(lines) + "\n")
    return path

@pytest.mark.parametrize("version", ["2.2", "4.1"])
def test_sparse_gmsh_tags_and_unreferenced_nodes(tmp_path, version):
    perm, coords, conn = shuffled(BOX, seed=5)
    rng = np.random.default_rng(1)
    tags = 1000 + 7 * rng.permutation(BOX.n_nodes)  # sparse and unordered
    fb, ft = file_facets(BOX, perm)
    groups = {"bottom": (2, 1, "triangle", tags[fb]), "top": (2, 2, "triangle", tags[ft]),
              "gel": (3, 5, "tetra", tags[conn])}
    stray = [(5, (9.0, 9.0, 9.0)), (6, (8.0, 8.0, 8.0))]
    path = write_msh_sparse(tmp_path / f"sparse{version}.msh", version, coords, tags, conn, groups, stray)
    r = read_mesh(path)
    assert r.warnings == ["2 node(s) not used by any tetrahedron were dropped; node_ids keep the file's numbering"]
    assert r.stats["node_ids"] == "file" and r.stats["n_dropped_nodes"] == 2
    tag_to_orig = dict(zip(tags.tolist(), perm.tolist()))
    orig = np.array([tag_to_orig[t] for t in r.mesh.node_ids])
    check_same_body(r, BOX, orig)
    np.testing.assert_array_equal(np.sort(orig[r.mesh.node_sets["bottom"]]), BOX.node_sets["bottom"])
    np.testing.assert_array_equal(np.sort(orig[r.mesh.node_sets["top"]]), BOX.node_sets["top"])
    np.testing.assert_array_equal(r.mesh.cell_sets["gel"], np.arange(BOX.n_elem))

def test_node_ids_not_recovered_gmsh40(tmp_path):
    p = tmp_path / "v40.msh"
    meshio.gmsh.write(p, meshio.Mesh(BOX.coords, [("tetra", BOX.conn)]), fmt_version="4.0", binary=False)
    r = read_mesh(p)
    assert r.warnings == ["could not recover the node numbers of v40.msh; node_ids are the file positions 1..125"]
    np.testing.assert_array_equal(r.mesh.node_ids, np.arange(1, 126))

def test_gmsh_binary_sparse_tags(tmp_path):
    """gmsh's own binary 4.1 output with renumbered (sparse) node tags: node_ids are gmsh's tags."""
    gmsh = pytest.importorskip("gmsh")
    gmsh.initialize(["-noenv"])
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        v = gmsh.model.occ.addCylinder(0, 0, 0, 0, 20, 0, 10)
        gmsh.model.occ.synchronize()
        gmsh.model.addPhysicalGroup(3, [v], name="gel")
        gmsh.option.setNumber("Mesh.MeshSizeMax", 8.0)
        gmsh.model.mesh.generate(3)
        old, _, _ = gmsh.model.mesh.getNodes()
        gmsh.model.mesh.renumberNodes(old, 3 * old + 100)
        tags, xyz, _ = gmsh.model.mesh.getNodes()
        gmsh.option.setNumber("Mesh.Binary", 1)
        p = str(tmp_path / "c.msh")
        gmsh.write(p)
    finally:
        gmsh.finalize()
    r = read_mesh(p, scale=0.001)
    assert r.format == "gmsh 4.1 binary" and r.stats["node_ids"] == "file"
    by_tag = dict(zip(tags.tolist(), xyz.reshape(-1, 3)))
    np.testing.assert_array_equal(r.mesh.coords, 0.001 * np.array([by_tag[t] for t in r.mesh.node_ids]))
    assert np.all((r.mesh.node_ids - 100) % 3 == 0)

def test_meshio_warnings_become_ours(tmp_path):
    """meshio prints some findings on stderr; they come back as one-line warnings."""
    path = write_case(tmp_path / "t", "gmsh22-ascii", BOX.coords, BOX.conn, file_facets(BOX, np.arange(125)), 3)
    lines = path.read_text().split("\n")
    a, b = lines.index("$Elements") + 2, lines.index("$EndElements")
    for k in range(a, b):  # a third tag (a partition count) per element
        p = lines[k].split()
        lines[k] = " ".join(p[:2] + ["3"] + p[3:5] + ["7"] + p[5:])
    path.write_text("\n".join(lines))
    r = read_mesh(path)
    assert r.warnings == ["meshio: The file contains tag data that couldn't be processed."]
    assert r.mesh.n_elem == 384 and len(r.mesh.node_sets["top"]) == 25

def test_an_ansys_msh_as_meshio_writes_by_default_is_read(tmp_path):
    """meshio.write("x.msh", ...) writes ANSYS, not gmsh: such a file reads as the same mesh."""
    from rheobatch.mesh.box import box3d
    m = box3d(3, 3, 3, 0.01, 0.01, 0.01)
    meshio.write(tmp_path / "a.msh", meshio.Mesh(m.coords, [("tetra", m.conn)]))
    assert not (tmp_path / "a.msh").read_bytes().lstrip().startswith(b"$MeshFormat")  # not gmsh
    r = read_mesh(tmp_path / "a.msh")
    np.testing.assert_array_equal(r.mesh.coords, m.coords)
    assert r.mesh.n_elem == m.n_elem
