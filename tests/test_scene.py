"""Scenes: the new keys (mesh.file, boundary, material.regions) resolve, validate and
reproduce the built-in box; bad values are one-line errors naming the key."""
import shutil
from pathlib import Path

import numpy as np
import pytest

import rheobatch as rb
from rheobatch.errors import InputError
from rheobatch.simulate import simulate

from .conftest import rel_err, small_scene

CYL = Path(__file__).resolve().parents[1] / "examples" / "cylinder"


def _write_box(tmp_path, name="box.msh", shuffle=True):
    """The 3 x 3 x 3 box of small_scene written by meshio with shuffled node numbers and
    physical groups bottom/top as triangles."""
    meshio = pytest.importorskip("meshio")
    m = small_scene().mesh
    rng = np.random.default_rng(3)
    perm = rng.permutation(m.n_nodes) if shuffle else np.arange(m.n_nodes)
    new = np.empty_like(perm)
    new[perm] = np.arange(m.n_nodes)  # old node i is written at position new[i]
    pts = m.coords[perm]
    tets = new[m.conn][rng.permutation(m.n_elem)]
    faces = {}
    for name_, nodes in (("bottom", m.bottom_nodes), ("top", m.top_nodes)):
        tri = [new[t] for t in _faces_on(m, nodes)]
        faces[name_] = np.array(tri)
    cells = [("tetra", tets), ("triangle", faces["bottom"]), ("triangle", faces["top"])]
    phys = [np.full(len(tets), 3), np.full(len(faces["bottom"]), 1), np.full(len(faces["top"]), 2)]
    mesh = meshio.Mesh(pts, cells, cell_data={"gmsh:physical": phys, "gmsh:geometrical": phys},
                       field_data={"bottom": np.array([1, 2]), "top": np.array([2, 2]), "body": np.array([3, 3])})
    path = tmp_path / name
    meshio.write(path, mesh, file_format="gmsh22", binary=False)
    return path, perm


def _faces_on(m, nodes):
    on = np.zeros(m.n_nodes, bool)
    on[nodes] = True
    out = []
    for tet in m.conn:
        for skip in range(4):
            f = np.delete(tet, skip)
            if on[f].all():
                out.append(f)
    return out


@pytest.mark.kernels
@pytest.mark.parametrize("case", ["paper-case-1", "paper-case-2"])
def test_mesh_file_with_shuffled_nodes_reproduces_the_box(tmp_path, case):
    path, perm = _write_box(tmp_path)
    base = rb.scene.preset_dict(case)
    base["mesh"] = {"nodes": [3, 3, 3], "spacing": [0.02] * 3}
    base["integrator"] = {"dt": 0.5}
    box = rb.from_dict(base)
    base["mesh"] = {"file": path.name}
    filed = rb.from_dict(base, base_dir=tmp_path)
    assert filed.raw["mesh"]["file"] == str(path.resolve())
    a, b = simulate(box), simulate(filed)
    # node i of the box is file node position new[i]; match support nodes by coordinates
    order_a = np.lexsort(box.mesh.coords[box.boundary.support].T)
    order_b = np.lexsort(filed.mesh.coords[filed.boundary.support].T)
    fa = a.forces[:, order_a]
    fb = b.forces[:, order_b]
    assert np.abs(fa - fb).max() <= 1e-12 * np.abs(fa).max()
    ua = a.u_final[np.lexsort(box.mesh.coords.T)]
    ub = b.u_final[np.lexsort(filed.mesh.coords.T)]
    assert np.abs(ua - ub).max() <= 1e-12 * np.abs(ua).max()


def test_relative_mesh_file_resolves_against_the_scene_folder(tmp_path):
    d = tmp_path / "specimen"
    d.mkdir()
    shutil.copy(CYL / "cylinder.msh", d / "c.msh")
    (d / "scene.toml").write_text('[mesh]\nfile = "c.msh"\nscale = 0.001\n[protocol]\ndepth = 0.002\n'
                                  "t_push = 8.0\nt_keep = 6.0\n")
    sc = rb.load(d / "scene.toml")
    assert sc.mesh.n_elem == 3979 and sc.height == pytest.approx(0.02)
    assert set(sc.mesh.node_sets) >= {"bottom", "top", "side"} and "gel" in sc.mesh.cell_sets
    # the resolved scene names the file absolutely, so run.json rebuilds it from anywhere
    again = rb.from_dict(sc.to_dict())
    assert again.mesh is sc.mesh  # read once per process


def test_box_keys_cannot_be_combined_with_a_file():
    with pytest.raises(InputError, match=r"^mesh.nodes: describes the built-in box; it cannot be combined"):
        rb.from_dict({"mesh": {"file": "x.msh", "nodes": [3, 3, 3]}})


@pytest.mark.kernels
def test_regions_by_cell_set_equal_layers(tmp_path):
    """Two regions named by cell sets give the same body as two layers."""
    sc = small_scene(effects={"inertia": False})
    m = sc.mesh
    yc = m.coords[m.conn][:, :, 1].mean(axis=1)
    lower = np.flatnonzero(yc <= 0.02)
    upper = np.flatnonzero(yc > 0.02)
    import dataclasses
    mesh2 = m.with_sets(cell_sets={"soft": lower, "hard": upper})
    lay = sc.replace(material={"layers": [{"y_top": 0.02, "E": 150.0}, {"y_top": 0.04, "c2": 900.0}]})
    d = sc.to_dict()
    d["material"]["regions"] = [{"name": "soft", "E": 150.0}, {"name": "hard", "c2": 900.0}]
    from rheobatch import scene as scn
    names, elem_region, material = scn._regions(mesh2, scn.resolve(d)["material"], sc.effects, sc.boundary)
    reg = dataclasses.replace(sc, mesh=mesh2, regions=names, elem_region=elem_region, material=material)
    a = simulate(lay, "quasi-static")
    b = simulate(reg, "quasi-static")
    assert rel_err(a.forces, b.forces) < 1e-13
    with pytest.raises(InputError, match=r"^material.regions\[0\].name: the mesh has no cell set 'gel'"):
        small_scene(material={"regions": [{"name": "gel", "E": 3.0}]})


@pytest.mark.parametrize("bad,msg", [
    ({"boundary": {"plate_lateral": "glued"}}, "boundary.plate_lateral: must be 'bonded' or 'free' (got 'glued')"),
    ({"boundary": {"support": 3}}, "boundary.support: must be a string or a table (got int 3)"),
    ({"boundary": {"support": {"axis": "w", "side": "min"}}}, "boundary.support.axis: must be one of x, y, z"),
    ({"boundary": {"support": {"axis": "y", "side": "low"}}}, "boundary.support.side: must be 'min' or 'max'"),
    ({"boundary": {"support": {"axis": "y", "side": "min", "gap": 1}}}, "boundary.support.gap: unknown key"),
    ({"boundary": {"support": "top"}}, "boundary.plate: shares 9 node(s) with boundary.support"),
    ({"boundary": {"plate": {"axis": "y", "side": "min"}, "support": {"axis": "y", "side": "max"}}}, None),
    ({"material": {"density": -5.0}, "effects": {"inertia": False}}, "material.density: must be >= 0 (got -5.0)"),
    ({"mesh": {"nodes": [200, 200, 200]}},
     "mesh.nodes: 47,283,594 elements and 8,000,000 nodes need about 1,236 GiB, over the limit of"),
])
def test_scene_errors(bad, msg):
    if msg is None:  # a plate at the bottom pushing up onto a top support is fine
        sc = small_scene(**bad)
        assert sc.boundary.direction == 1
        assert simulate(sc, "closed-form").normal.max() > 0
        return
    with pytest.raises(InputError) as e:
        small_scene(**bad)
    assert str(e.value).startswith(msg), str(e.value)


def test_a_file_mesh_in_mm_read_as_metres_is_flagged():
    from pathlib import Path

    import rheobatch as rb
    msh = str(Path("examples/cylinder/cylinder.msh").resolve())
    base = {"mesh": {"file": msh}, "boundary": {"support": "bottom", "plate": "top"},
            "protocol": {"depth": 0.002}}
    sc = rb.from_dict(base)
    assert "the body is 20 m across after mesh.scale = 1: if the file's lengths are in mm, set mesh.scale = 0.001" \
        in sc.warnings
    sc = rb.from_dict({**base, "mesh": {"file": msh, "scale": 0.001}})
    assert not [w for w in sc.warnings if "across after mesh.scale" in w]


def test_a_rule_on_an_uneven_face_is_refused_not_a_point_support(tmp_path):
    """A CT face is not flat: with the default tolerance a rule would catch one node, and the
    support would be a point (forces off by orders of magnitude).  Refused, with a tol that works."""
    meshio = pytest.importorskip("meshio")
    from rheobatch.mesh.box import box3d
    m = box3d(5, 5, 5, 0.01, 0.005, 0.01)
    x = m.coords.copy()
    rng = np.random.default_rng(0)
    for face in (x[:, 1] == 0.0, x[:, 1] == x[:, 1].max()):
        x[face, 1] += rng.uniform(0.0, 5e-5, face.sum()) * (1 if x[face, 1].mean() == 0 else -1)
    meshio.write(tmp_path / "rough.vtu", meshio.Mesh(x, [("tetra", m.conn)]))
    base = {"mesh": {"file": str(tmp_path / "rough.vtu")},
            "boundary": {"support": {"axis": "y", "side": "min"}, "plate": {"axis": "y", "side": "max"}},
            "protocol": {"depth": 0.002}}
    with pytest.raises(InputError) as e:
        rb.from_dict(base)
    assert str(e.value).startswith("boundary.support.tol: the rule picks 1 node(s) within tol = ")
    assert str(e.value).endswith("lie within 0.0002 m (1 % of the body's extent): the face is uneven; give a "
                                 "tolerance, e.g. tol = 0.0002")
    ok = {**base, "boundary": {"support": {"axis": "y", "side": "min", "tol": 2e-4},
                               "plate": {"axis": "y", "side": "max", "tol": 2e-4}}}
    sc = rb.from_dict(ok)
    assert len(sc.boundary.support) == 25 and len(sc.boundary.plate) == 25


# ------------------------------------------------------------------ the schema holds the checks
BOX = {"mesh": {"nodes": [3, 3, 3], "spacing": [0.02, 0.02, 0.02]}, "protocol": {"depth": 0.01, "t_push": 8.0,
                                                                                  "t_keep": 6.0}}


def _outside(bound: str, ints: bool):
    """A value just outside a schema bound ("> 0", ">= 1", "(0, 1)", "[1e-5, 1e-2]")."""
    if bound.startswith(">="):
        v = float(bound[2:]) - 1
    elif bound.startswith(">"):
        v = float(bound[1:])
    else:
        v = float(bound[1:-1].split(",")[1]) * (1 if bound[-1] == ")" else 10)
    return int(v) if ints else v


def _with(sec, key, value, extra=None):
    import copy
    d = copy.deepcopy(BOX)
    d.setdefault(sec, {})[key] = value
    for s, vals in (extra or {}).items():
        d.setdefault(s, {}).update(vals)
    return d


def _cases():
    from rheobatch.scene import SCHEMA
    for sec, keys in SCHEMA.items():
        for k, key in keys.items():
            # the condition under which the bound applies, made true
            when = {}
            if key.when is not None:
                s, kk = key.when[0].split(".")
                when = {s: {kk: key.when[1]}}
                if key.when == ("effects.constraints", "lagrange"):
                    when["effects"]["inertia"] = True
            if key.bound:
                ints = key.types == (int,) or k == "nodes"
                bad = _outside(key.bound, ints)
                yield f"{sec}.{k} bound", sec, k, ([bad] * 3 if key.each else bad), when, key
            if key.choices:
                bad = 4 if key.types == (int,) else "nope"
                yield f"{sec}.{k} choice", sec, k, bad, when, key


@pytest.mark.parametrize("name,sec,key,bad,when,entry", list(_cases()), ids=[c[0] for c in _cases()])
def test_from_dict_enforces_every_bound_and_choice_the_schema_states(name, sec, key, bad, when, entry):
    """SCHEMA holds each key's allowed values and bounds, and from_dict checks them from there:
    a value just outside is refused in the schema's own words."""
    from rheobatch.scene.schema import bound_text
    with pytest.raises(InputError) as e:
        rb.from_dict(_with(sec, key, bad, when))
    assert e.value.field == f"{sec}.{key}"
    if name.endswith("bound") and not isinstance(bad, str):
        want = entry.message.format(value=bad) if entry.message else \
            f"must be {bound_text(entry.bound)} (got {bad[0] if entry.each else bad!r})"
        assert e.value.message == want
    else:
        assert e.value.message.endswith(f"(got {bad!r})") and e.value.message.startswith("must be ")


def test_a_bound_that_depends_on_an_effect_follows_it():
    """c1 > 0 with the Voigt dashpot, >= 0 without it; t_release only with a release."""
    assert rb.from_dict(_with("material", "c1", 0.0, {"effects": {"voigt_viscosity": False}}))
    with pytest.raises(InputError, match=r"^material\.c1: must be >= 0 \(got -1\.0\)$"):
        rb.from_dict(_with("material", "c1", -1.0, {"effects": {"voigt_viscosity": False}}))
    assert rb.from_dict(_with("protocol", "t_release", 0.0, {"effects": {"release": False}}))
    with pytest.raises(InputError, match=r"^integrator\.dt: must be a step \[s\] > 0 or 'auto' \(got 'soon'\)$"):
        rb.from_dict(_with("integrator", "dt", "soon"))


def test_output_samples_are_counted_before_the_run(monkeypatch):
    """output.dt = 1e-6 allocated 9.2 GB before a memory error, and 1e-300 raised a ValueError:
    the sample count is estimated up front, as a mesh's size is."""
    monkeypatch.setenv("RHEOBATCH_MAX_MEMORY_GB", "8")
    with pytest.raises(InputError, match=r"^output\.dt: 1e-06 s gives 20,000,004 output samples over the 20 s run, "
                       r"which need about 43\.1 GiB, over the limit of 8 GiB; choose a larger output\.dt"):
        rb.from_dict(_with("output", "dt", 1e-6))
    with pytest.raises(InputError, match=r"^output\.dt: 1e-300 s gives 2e\+301 output samples"):
        rb.from_dict(_with("output", "dt", 1e-300))
    assert rb.from_dict(_with("output", "dt", 1e-3)).output.dt == 1e-3


def test_a_mesh_file_too_big_for_memory_is_refused_before_reading(tmp_path, monkeypatch):
    """A 2 GB file given as .msh was read (4.2 GB) before "cannot read": its size is checked
    against the memory limit first.  The file is sparse: it takes no disk space."""
    big = tmp_path / "big.msh"
    with open(big, "wb") as f:
        f.truncate(2 * 2**30)
    monkeypatch.setenv("RHEOBATCH_MAX_MEMORY_GB", "1")
    with pytest.raises(InputError, match=r"^mesh\.file: .*big\.msh is 2 GiB; reading it needs about 6 GiB, over the "
                       r"limit of 1 GiB \(set RHEOBATCH_MAX_MEMORY_GB to change it\)$"):
        rb.from_dict({"mesh": {"file": str(big)}})


def test_a_toml_nested_thousands_deep_is_one_error(tmp_path):
    """tomllib recursed into RecursionError on a file nested 5,000 deep; a file nested 40 deep
    parses but is no scene."""
    from rheobatch.scene import read_toml
    for depth in (5000, 40):
        p = tmp_path / f"deep{depth}.toml"
        p.write_text("a = " + "[" * depth + "]" * depth + "\n")
        with pytest.raises(InputError, match=r"malformed TOML \(tables and arrays nested more than 32 levels deep; "
                           r"a scene file needs a few\)$"):
            read_toml(p)
    ok = tmp_path / "ok.toml"
    ok.write_text("a = " + "[" * 10 + "]" * 10 + "\n")
    assert read_toml(ok)
