"""Cell sets and node sets of imported meshes name the right elements and nodes (issue 20 §0).

The reader merges duplicate elements through np.unique, whose inverse is each element's rank
in sorted order, not its file position.  Sets that cover the whole body cannot see such a
permutation, so here every set is a strict part of a body whose elements are shuffled, and
each set is compared with what meshio itself reports for that group, element by element
(by the coordinates of its vertices), in every format that carries groups."""
import numpy as np
import pytest

meshio = pytest.importorskip("meshio")

import rheobatch as rb  # noqa: E402
from rheobatch.mesh import box3d  # noqa: E402
from rheobatch.mesh.read import read_mesh  # noqa: E402
from rheobatch.simulate import simulate  # noqa: E402

from .conftest import rel_err  # noqa: E402

BOX = box3d(5, 5, 5, 0.01, 0.01, 0.01)
CUT = 0.02  # m: soft below, hard above
FORMATS = {"gmsh22": (".msh", "gmsh22", {"binary": False}), "gmsh22-binary": (".msh", "gmsh22", {"binary": True}),
           "gmsh41": (".msh", "gmsh", {"binary": False}), "gmsh41-binary": (".msh", "gmsh", {"binary": True}),
           "vtu": (".vtu", "vtu", {}), "abaqus": (".inp", "abaqus", {})}


def shuffled_box(seed=7):
    """(coords, conn) of BOX with nodes and elements in random order."""
    rng = np.random.default_rng(seed)
    perm = rng.permutation(BOX.n_nodes)
    inv = np.empty_like(perm)
    inv[perm] = np.arange(len(perm))
    return BOX.coords[perm], inv[BOX.conn][rng.permutation(BOX.n_elem)]


def bottom_faces(coords, conn):
    out = []
    for tet in conn:
        for skip in range(4):
            f = np.delete(tet, skip)
            if np.all(coords[f, 1] == 0.0):
                out.append(f)
    return np.array(out)


def write_two_volumes(path, kind, probe=False):
    """The shuffled box as two physical volumes, soft (tag 1, centres below CUT) and hard
    (tag 2), and a surface group bottom (tag 3).  probe: also a volume group 'probe' (tag 4)
    of every fifth element, overlapping both (gmsh 2.2 then writes those elements twice)."""
    ext, fmt, kw = FORMATS[kind]
    coords, conn = shuffled_box()
    soft = coords[conn][:, :, 1].mean(axis=1) < CUT
    tri = bottom_faces(coords, conn)
    blocks = [("tetra", conn[soft], 1), ("tetra", conn[~soft], 2), ("triangle", tri, 3)]
    every5 = np.arange(len(conn)) % 5 == 0
    if probe and fmt != "abaqus":
        blocks.append(("tetra", conn[every5], 4))
    cells = [(t, c) for t, c, _ in blocks]
    names = {"soft": [1, 3], "hard": [2, 3], "bottom": [3, 2], **({"probe": [4, 3]} if probe else {})}
    if fmt == "abaqus":
        none = np.zeros(0, int)
        sets = {"soft": [np.arange(soft.sum()), none, none], "hard": [none, np.arange((~soft).sum()), none]}
        if probe:
            sets["probe"] = [np.flatnonzero(every5[soft]), np.flatnonzero(every5[~soft]), none]
        m = meshio.Mesh(coords, cells, point_sets={"bottom": np.unique(tri)}, cell_sets=sets)
    else:
        phys = [np.full(len(c), t) for _, c, t in blocks]
        cd = {"gmsh:physical": phys, "gmsh:geometrical": phys}
        pd = {}
        if fmt == "gmsh":  # meshio's 4.1 writer needs each node's entity (dim, tag)
            dt = np.tile([3, 2], (len(coords), 1))
            dt[np.unique(conn[soft])] = [3, 1]
            dt[np.unique(tri)] = [2, 3]
            pd = {"gmsh:dim_tags": dt}
        m = meshio.Mesh(coords, cells, point_data=pd, cell_data=cd,
                        field_data={k: np.array(v) for k, v in names.items()} if "gmsh" in fmt else None)
    path = path.with_suffix(ext)
    meshio.write(path, m, file_format=fmt, **kw)
    return path


def key(xyz):
    """An element or node named by its coordinates, independent of numbering and vertex order."""
    return tuple(sorted(map(tuple, np.atleast_2d(xyz))))


def meshio_groups(path):
    """name -> (element keys, node keys) of each group, from meshio alone: cell sets (gmsh 4.1,
    Abaqus), the gmsh:physical cell data named by field data (gmsh 2.2, VTU: by tag) and
    point sets (Abaqus)."""
    m = meshio.read(path)
    out = {}

    def add(name, b, idx):
        elems, nodes = out.setdefault(name, (set(), set()))
        block = m.cells[b]
        for row in np.asarray(block.data)[idx]:
            if block.type == "tetra":
                elems.add(key(m.points[row]))
            else:
                nodes.update(key(m.points[i]) for i in row)

    for name, per_block in (m.cell_sets or {}).items():
        if name.startswith("gmsh:"):  # meshio's own bookkeeping, no group
            continue
        for b, idx in enumerate(per_block):
            if idx is not None and len(idx):
                add(name, b, np.asarray(idx))
    if not m.cell_sets:
        tag_name = {(int(v[0]), int(v[1])): k for k, v in (m.field_data or {}).items()}
        for b, tags in enumerate(m.cell_data.get("gmsh:physical", [])):
            cdim = {"tetra": 3, "triangle": 2}[m.cells[b].type]
            for t in np.unique(tags):
                add(tag_name.get((int(t), cdim), str(int(t))), b, np.flatnonzero(tags == t))
    for name, idx in (m.point_sets or {}).items():
        out.setdefault(name, (set(), set()))[1].update(key(m.points[i]) for i in idx)
    return out


def check_against_meshio(path, n_sets):
    r = read_mesh(path)
    mesh = r.mesh
    ref = meshio_groups(path)
    assert set(mesh.cell_sets) | set(mesh.node_sets) == set(ref) and len(ref) == n_sets
    for name, (elems, nodes) in ref.items():
        got = {key(mesh.coords[mesh.conn[e]]) for e in mesh.cell_sets.get(name, [])}
        assert got == elems, name
        got = {key(mesh.coords[i]) for i in mesh.node_sets.get(name, [])}
        assert got == nodes, name
    assert 0 < len(mesh.cell_sets[next(n for n in mesh.cell_sets)]) < mesh.n_elem
    return r


@pytest.mark.parametrize("kind", list(FORMATS))
def test_every_set_is_what_meshio_reports(tmp_path, kind):
    path = write_two_volumes(tmp_path / "two", kind)
    r = check_against_meshio(path, 3)
    assert r.warnings == [] and r.mesh.n_elem == BOX.n_elem
    soft = r.mesh.coords[r.mesh.conn][:, :, 1].mean(axis=1) < CUT
    soft_name = "soft" if "soft" in r.mesh.cell_sets else "1"
    np.testing.assert_array_equal(r.mesh.cell_sets[soft_name], np.flatnonzero(soft))


@pytest.mark.parametrize("kind", ["gmsh22", "gmsh22-binary", "abaqus"])
def test_overlapping_groups_and_duplicate_elements(tmp_path, kind):
    """An element in two groups: gmsh 2.2 writes it twice (merged on reading), Abaqus puts
    it in two element sets; each set still holds exactly its elements."""
    path = write_two_volumes(tmp_path / "probe", kind, probe=True)
    r = check_against_meshio(path, 4)
    assert r.mesh.n_elem == BOX.n_elem
    assert r.stats["n_duplicate_elements"] == (77 if "gmsh" in kind else 0)


def test_node_ids_of_set_nodes_name_the_file_nodes(tmp_path):
    """Node ids join back to the file: the 'bottom' nodes' ids are the gmsh tags of the
    nodes at y = 0 (tags = file position + 1 as meshio writes them)."""
    path = write_two_volumes(tmp_path / "ids", "gmsh22")
    coords, _ = shuffled_box()
    m = read_mesh(path).mesh
    np.testing.assert_array_equal(np.sort(m.node_ids[m.node_sets["bottom"]]),
                                  np.flatnonzero(coords[:, 1] == 0.0) + 1)
    np.testing.assert_array_equal(m.coords, coords[m.node_ids - 1])


def _regions_and_layers(path, cut, names=("soft", "hard"), **read):
    """The same two-material body as regions named by the file's volume groups and as
    layers cut at `cut` [m]."""
    base = {"mesh": {"file": str(path), **read}, "integrator": {"dt": 0.5},
            "boundary": {"support": {"axis": "y", "side": "min"}, "plate": {"axis": "y", "side": "max"}},
            "material": {"E": 300.0, "c1": 200.0, "c2": 500.0, "poisson": 0.35},
            "protocol": {"depth": 0.002, "t_push": 4.0, "t_keep": 2.0, "t_release": 2.0},
            "output": {"dt": 1.0}, "effects": {"inertia": False}}
    soft, hard = {"E": 150.0}, {"c2": 900.0, "poisson": 0.3}
    reg = rb.from_dict({**base, "material": {**base["material"], "regions": [
        {"name": names[0], **soft}, {"name": names[1], **hard}]}})
    lay = rb.from_dict({**base, "material": {**base["material"], "layers": [
        {"y_top": cut, **soft}, {"y_top": reg.mesh.extent(1), **hard}]}})
    return reg, lay


def check_regions_equal_layers(reg, lay):
    # layer k is region k by construction (soft below the cut): the same element layout
    assert reg.regions == ("soft", "hard") or reg.regions == ("1", "2")
    np.testing.assert_array_equal(reg.elem_region, lay.elem_region)
    a, b = simulate(reg, "quasi-static"), simulate(lay, "quasi-static")
    assert rel_err(a.forces, b.forces) <= 1e-12
    assert rel_err(a.u_final, b.u_final) <= 1e-12


@pytest.mark.kernels
@pytest.mark.parametrize("kind", ["gmsh41", "vtu"])
def test_regions_by_physical_volume_equal_layers_at_the_cut(tmp_path, kind):
    """The issue's check on files without duplicate elements (where the sets were permuted);
    VTU stores no names, so its regions are named by tag."""
    path = write_two_volumes(tmp_path / "reg", kind)
    check_regions_equal_layers(*_regions_and_layers(path, CUT, ("soft", "hard") if kind != "vtu" else ("1", "2")))


# ---------------------------------------------------------------------- gmsh itself
def gmsh_two_layer_cylinder(path, version, size=5.0):
    """A gel cylinder (20 mm x 20 mm, axis y) cut at mid-height into the physical volumes
    soft and hard by gmsh's OCC kernel (fragments share the interface); 'all' overlaps both,
    so gmsh 2.2 writes each element twice."""
    gmsh = pytest.importorskip("gmsh")
    gmsh.initialize(["-noenv"])
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("two")
        a = gmsh.model.occ.addCylinder(0, 0, 0, 0, 10, 0, 10)
        b = gmsh.model.occ.addCylinder(0, 10, 0, 0, 10, 0, 10)
        out, _ = gmsh.model.occ.fragment([(3, a)], [(3, b)])
        gmsh.model.occ.synchronize()
        vols = sorted((gmsh.model.occ.getCenterOfMass(3, t)[1], t) for d, t in out if d == 3)
        gmsh.model.addPhysicalGroup(3, [vols[0][1]], name="soft")
        gmsh.model.addPhysicalGroup(3, [vols[1][1]], name="hard")
        gmsh.model.addPhysicalGroup(3, [t for _, t in vols], name="all")
        for name, y in (("bottom", 0.0), ("top", 20.0)):
            faces = [t for d, t in gmsh.model.getBoundary([(3, v) for _, v in vols], oriented=False)
                     if abs(gmsh.model.occ.getCenterOfMass(2, abs(t))[1] - y) < 1e-9]
            gmsh.model.addPhysicalGroup(2, [abs(t) for t in faces], name=name)
        gmsh.option.setNumber("Mesh.MeshSizeMin", size)
        gmsh.option.setNumber("Mesh.MeshSizeMax", size)
        gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", 0)
        gmsh.option.setNumber("Mesh.RandomSeed", 1)
        gmsh.model.mesh.generate(3)
        gmsh.option.setNumber("Mesh.MshFileVersion", version)
        gmsh.option.setNumber("Mesh.Binary", 0)
        gmsh.write(str(path))
    finally:
        gmsh.finalize()
    return path


@pytest.mark.kernels
@pytest.mark.parametrize("version", [2.2, 4.1])
def test_gmsh_cylinder_in_two_physical_volumes(tmp_path, version):
    path = gmsh_two_layer_cylinder(tmp_path / f"cyl{version}.msh", version)
    r = check_against_meshio(path, 5)
    m = r.mesh
    assert len(m.cell_sets["soft"]) + len(m.cell_sets["hard"]) == m.n_elem == len(m.cell_sets["all"])
    assert r.stats["n_duplicate_elements"] == (m.n_elem if version == 2.2 else 0)
    yc = m.coords[m.conn][:, :, 1].mean(axis=1)
    np.testing.assert_array_equal(m.cell_sets["soft"], np.flatnonzero(yc < 10.0))
    if version == 4.1:
        check_regions_equal_layers(*_regions_and_layers(path, 0.01, scale=0.001))
