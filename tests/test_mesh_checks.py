"""Mesh checks a user needs (issue 22 §4): messages name the file's node ids, a 2D file in a
scene meant for 3D is said to be 2D, and non-manifold joints are named."""
import numpy as np
import pytest

meshio = pytest.importorskip("meshio")

from rheobatch.errors import InputError  # noqa: E402
from rheobatch.identify.checks import check_force_nodes  # noqa: E402
from rheobatch.mesh import box3d, rect2d  # noqa: E402
from rheobatch.mesh.base import Mesh  # noqa: E402
from rheobatch.mesh.read import read_mesh  # noqa: E402

BOX = box3d(3, 3, 3, 0.01, 0.01, 0.01)
RECT = rect2d(4, 3, 0.01, 0.01)


def write_gmsh(path, coords, cells, tags=None):
    """A gmsh 2.2 file whose node tags are `tags` (default 1..n) as gmsh numbers them."""
    pts = np.column_stack([coords, np.zeros(len(coords))]) if coords.shape[1] == 2 else coords
    meshio.write(path, meshio.Mesh(pts, cells), file_format="gmsh22", binary=False)
    if tags is not None:
        lines = path.read_text().splitlines()
        k = lines.index("$Nodes") + 2
        for i, t in enumerate(tags):
            rest = lines[k + i].split(" ", 1)[1]
            lines[k + i] = f"{t} {rest}"
        text = "\n".join(lines) + "\n"
        for block in ("$Elements",):  # renumber the connectivity to the new tags
            head, tail = text.split(block + "\n", 1)
            n, body = tail.split("\n", 1)
            rows = body.split("\n")
            out = []
            for row in rows[:int(n)]:
                f = row.split()
                ntags = int(f[2])
                f[3 + ntags:] = [str(tags[int(x) - 1]) for x in f[3 + ntags:]]
                out.append(" ".join(f))
            text = head + block + "\n" + n + "\n" + "\n".join(out + rows[int(n):])
        path.write_text(text)
    return path


def msg(excinfo):
    return str(excinfo.value)


def test_non_finite_coordinate_names_the_gmsh_tag(tmp_path):
    c = BOX.coords.copy()
    c[7, 1] = np.nan
    p = write_gmsh(tmp_path / "nan.msh", c, [("tetra", BOX.conn)], tags=np.arange(27) * 10 + 500)
    with pytest.raises(InputError) as e:
        read_mesh(p)
    assert msg(e) == "mesh.file: nan.msh: node 570 has a non-finite coordinate"


def test_a_2d_file_read_without_dim_warns_and_dim_3_says_why(tmp_path):
    p = write_gmsh(tmp_path / "flat.msh", RECT.coords, [("triangle", RECT.conn)])
    r = read_mesh(p, thickness=0.01)
    assert r.mesh.dim == 2 and r.mesh.thickness == 0.01
    assert r.warnings == ["flat.msh is a 2D mesh (triangles, no tetrahedra): it is read as a plane-strain slab 0.01 m "
                          "thick (mesh.thickness); set mesh.dim = 2 to say so, or mesh the volume for a 3D body"]
    assert read_mesh(p, dim=2).warnings == []
    with pytest.raises(InputError) as e:
        read_mesh(p, dim=3)
    assert msg(e) == ("mesh.file: flat.msh is a 2D mesh (triangle x 12 in a plane, no tetrahedra), but mesh.dim = 3 "
                      "asks for a 3D body of tetrahedra; set mesh.dim = 2 to read it as a plane-strain slab "
                      "mesh.thickness thick, or mesh the volume")


def test_a_non_manifold_file_warns_naming_the_tags(tmp_path):
    """Two cubes of the file touching along one edge: the three edge nodes, by gmsh tag."""
    coords = np.vstack([BOX.coords, BOX.coords[BOX.coords[:, 0] + BOX.coords[:, 1] > 0] + [0.02, 0.02, 0.0]])
    second = BOX.coords + [0.02, 0.02, 0.0]
    index = {tuple(np.round(x, 12)): i for i, x in enumerate(coords)}
    conn2 = np.array([[index[tuple(np.round(second[v], 12))] for v in t] for t in BOX.conn])
    tags = 1000 + 3 * np.arange(len(coords))
    p = write_gmsh(tmp_path / "edge.msh", coords, [("tetra", np.vstack([BOX.conn, conn2]))], tags=tags)
    r = read_mesh(p)
    edge = np.flatnonzero(np.all(np.isclose(r.mesh.coords[:, :2], 0.02), axis=1))
    ids = sorted(int(i) for i in r.mesh.node_ids[edge])
    assert len(ids) == 3 and r.stats["n_parts"] == 1
    assert r.warnings == [f"the mesh is not a manifold at 3 node(s) ({', '.join(map(str, ids))}): parts of the body "
                          "touch there only at an edge or a vertex, so load passes through a line or a point and the "
                          "stresses there depend on the mesh; join the parts by shared faces, or separate them"]


def test_force_node_messages_name_node_ids_not_indices():
    m = Mesh(BOX.coords, BOX.conn, node_sets=dict(BOX.node_sets), node_ids=np.arange(27) + 1)
    support = m.node_sets["bottom"]  # indices 0, 1, 2, 9, 10, 11, 18, 19, 20: ids one higher
    with pytest.raises(InputError) as e:
        check_force_nodes(support[1:], m, support)
    assert msg(e) == "forces:node: support node(s) 1 missing; the forces file needs all 9 support nodes of the mesh"
    with pytest.raises(InputError) as e:
        check_force_nodes(np.r_[support, 4], m, support)
    assert msg(e) == ("forces:node: node(s) 5 are not support nodes of the mesh (the forces file holds the reactions "
                      "of the 9 support nodes: 1, 2, 3, 10, 11, 12, 19, 20, ... (9 in all))")


def test_identify_names_the_missing_support_node_by_its_gmsh_tag(tmp_path, capsys):
    """End to end: a gmsh box (tags from 500 in steps of 10), simulated, one support node's
    forces dropped: the message names that node's tag, as forces.parquet does."""
    import pandas as pd

    from .cli_helpers import run_cli
    faces = [t for t in (np.delete(tet, k) for tet in BOX.conn for k in range(4)) if np.all(BOX.coords[t, 1] == 0)]
    tags = np.arange(27) * 10 + 500
    write_gmsh(tmp_path / "box.msh", BOX.coords, [("tetra", BOX.conn), ("triangle", np.array(faces))], tags=tags)
    (tmp_path / "s.toml").write_text("[mesh]\nfile = 'box.msh'\n[boundary]\nsupport = { axis = 'y', side = 'min' }\n"
                                     "plate = { axis = 'y', side = 'max' }\n[material]\nE = 300.0\nc1 = 200.0\n"
                                     "c2 = 500.0\n[protocol]\ndepth = 0.002\nt_push = 8.0\nt_keep = 6.0\n"
                                     "[effects]\ninertia = false\n")
    out = tmp_path / "run"
    assert run_cli(capsys, "simulate", tmp_path / "s.toml", "--out", out, "--quiet")[0] == 0
    f = pd.read_parquet(out / "forces.parquet")
    assert sorted(set(f.node)) == [500, 510, 520, 590, 600, 610, 680, 690, 700]
    f[f.node != 510].to_parquet(out / "forces.parquet")
    code, _, err = run_cli(capsys, "identify", out, "--out", tmp_path / "est.parquet")
    assert (code, err) == (2, "Error: forces:node: support node(s) 510 missing; the forces file needs all 9 support "
                              "nodes of the mesh\n")
