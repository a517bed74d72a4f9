"""The built-in cylinder in a scene (mesh.shape = "cylinder"): the keys resolve and validate,
a uniaxial body reproduces the paper's closed form exactly, the quarter model is a quarter
of the full one, and the next finer mesh is one call."""
import math

import numpy as np
import pytest

import rheobatch as rb
from rheobatch.errors import InputError
from rheobatch.mesh import specimens
from rheobatch.simulate import simulate

from .cli_helpers import run_cli
from .conftest import rel_err

E, C1, C2 = 300.0, 200.0, 500.0
D = H = 0.02
DEPTH, TP, TK = 0.002, 8.0, 6.0


def scene(poisson=0.35, lateral="free", **mesh):
    return rb.from_dict({"mesh": {"shape": "cylinder", "diameter": D, "height": H, "resolution": 1, **mesh},
                         "boundary": {"plate_lateral": lateral},
                         "material": {"E": E, "c1": C1, "c2": C2, "poisson": poisson},
                         "protocol": {"depth": DEPTH, "t_push": TP, "t_keep": TK},
                         "effects": {"inertia": False}, "integrator": {"dt": 0.5}, "output": {"dt": 0.5}})


def paper_force(t, area):
    """Model notes section 5 for a uniaxial body (K phi = E A / H per unit plate displacement):
    F(t) = (c2 / E) ds/dt E A / H, with s the dashpot displacement of the push and keep."""
    V, alpha = DEPTH / TP, E / (C1 + C2)
    push = V + (alpha * C1 * V / E - V) * np.exp(-alpha * np.minimum(t, TP))
    s_tp = V * TP - (V / alpha) * (1 - alpha * C1 / E) * (1 - math.exp(-alpha * TP))
    keep = alpha * (DEPTH - s_tp) * np.exp(-alpha * (t - TP))
    f = C2 * area / H * np.where(t <= TP, push, keep)
    f[t == 0] = 0.0
    return f


def test_the_scene_resolves_with_its_sets():
    sc = scene(resolution=2, symmetry="quarter")
    ms = sc.raw["mesh"]
    assert (ms["shape"], ms["resolution"], ms["symmetry"], ms["nodes"], ms["file"]) == ("cylinder", 2, "quarter",
                                                                                        None, None)
    assert sc.mesh.n_elem == 432 and sc.height == pytest.approx(H) and sc.boundary.axis == 1
    np.testing.assert_array_equal(sc.boundary.support, sc.mesh.node_sets["bottom"])
    assert [a for _, a in sc.boundary.held] == [0, 2] and not sc.warnings
    again = rb.from_dict(sc.to_dict())
    assert again.mesh is sc.mesh  # built once per mesh section
    assert scene(size=0.0025, resolution=None).mesh.n_elem == 216 * 8  # size 2.5 mm -> resolution 2


@pytest.mark.parametrize("mesh,message", [
    ({"shape": "disc"}, "mesh.shape: must be one of cylinder (got 'disc'); a disc is a cylinder with a small height"),
    ({"height": None}, "mesh.height: is required with mesh.shape = 'cylinder' (the specimen's height, m)"),
    ({"diameter": 0.0}, "mesh.diameter: must be > 0 (got 0.0)"),
    ({"resolution": 0}, "mesh.resolution: must be >= 1 (got 0)"),
    ({"resolution": 1.5}, "mesh.resolution: must be an integer (got float 1.5)"),
    ({"resolution": 2, "size": 0.001}, "mesh.size: give mesh.resolution or mesh.size, not both"),
    ({"symmetry": "half"}, "mesh.symmetry: must be 'full' or 'quarter' (got 'half')"),
    ({"nodes": [3, 3, 3]}, "mesh.nodes: describes the built-in box; it cannot be combined with mesh.shape"),
    ({"file": "c.msh"}, "mesh.shape: a built-in specimen cannot be combined with mesh.file"),
    ({"dim": 2}, "mesh.dim: a cylinder is 3D (got dim = 2)"),
    ({"shape": None}, "mesh.diameter: describes a built-in specimen; set mesh.shape = 'cylinder'"),
])
def test_bad_cylinder_keys(mesh, message):
    with pytest.raises(InputError) as e:
        scene(**mesh)
    assert str(e.value) == message


@pytest.mark.kernels
def test_uniaxial_cylinder_reproduces_the_paper_closed_form():
    """At Poisson ratio 0 the body deforms uniaxially whatever the faces hold, and linear
    tetrahedra carry that field exactly: the support force is the paper's closed form with
    the section's polygon area (to round-off), which is pi r^2 to the area's discretisation
    (10 % below at resolution 1; test_cylinder_mesh states its 1/n^2 convergence)."""
    for lateral in ("free", "bonded"):
        sc = scene(poisson=0.0, lateral=lateral)
        k = 8  # rim nodes at resolution 1
        area = 0.5 * k * (D / 2) ** 2 * math.sin(2 * math.pi / k)
        want = paper_force(np.arange(0, TP + TK + 1e-9, 0.5), area)
        for method in ("closed-form", "quasi-static"):
            res = simulate(sc, method)
            keep = res.times <= TP + TK
            assert rel_err(res.total_fy[keep], want) < 1e-12, (lateral, method)
    assert area / (math.pi * (D / 2) ** 2) == pytest.approx(1 - 0.0997, abs=1e-4)


@pytest.mark.kernels
def test_closed_form_equals_quasi_static_on_the_cylinder():
    """Poisson 0.35, frictionless plate (bonded support): the closed form (one elastic solve)
    against the time-stepped solve; exact while the strain is linear in time."""
    sc = scene(poisson=0.35, resolution=2, symmetry="quarter")
    cf, qs = simulate(sc, "closed-form"), simulate(sc, "quasi-static")
    pk = qs.times <= TP + TK
    assert rel_err(qs.forces[pk], cf.forces[pk]) < 1e-8


@pytest.mark.kernels
@pytest.mark.parametrize("lateral", ["free", "bonded"])
def test_quarter_is_a_quarter_of_the_full_model(lateral):
    """The full mesh is the quarter mirrored, so the quarter with its planes held normally is
    the same discrete problem: 4 x its total force is the full model's to round-off; a support
    node on the axis carries a quarter of its full-model force, one on a plane a half."""
    full, quarter = scene(lateral=lateral), scene(lateral=lateral, symmetry="quarter")
    a, b = simulate(full, "quasi-static"), simulate(quarter, "quasi-static")
    assert specimens.whole_specimen_factor(quarter.raw["mesh"]) == 4.0
    assert rel_err(4 * b.total_fy, a.total_fy) < 1e-12
    fc, qc = full.mesh.coords, quarter.mesh.coords
    index = {tuple(np.round(x / D * 2**30)): i for i, x in enumerate(fc)}
    for j, node in enumerate(quarter.boundary.support):
        i = list(full.boundary.support).index(index[tuple(np.round(qc[node] / D * 2**30))])
        share = 0.5 ** int(np.sum(qc[node, [0, 2]] == 0.0))
        assert rel_err(b.forces[:, j, 1], share * a.forces[:, i, 1]) < 1e-11


def test_finer_mesh_of_a_built_in_specimen():
    sc = scene(resolution=2, symmetry="quarter")
    fine = specimens.finer(sc)
    assert fine.raw["mesh"]["resolution"] == 4 and fine.mesh.n_elem == 54 * 4**3
    assert fine.raw["material"] == sc.raw["material"] and fine.raw["protocol"] == sc.raw["protocol"]
    box = rb.from_dict({"mesh": {"nodes": [3, 3, 3], "spacing": [0.02] * 3}})
    assert specimens.finer(box).raw["mesh"]["nodes"] == [5, 5, 5] and specimens.finer(box).mesh.extent(0) == 0.04


def test_cli_simulate_states_the_mesh_and_the_quarter(tmp_path, capsys):
    p = tmp_path / "q.toml"
    p.write_text("[mesh]\nshape = 'cylinder'\ndiameter = 0.02\nheight = 0.02\nresolution = 1\nsymmetry = 'quarter'\n"
                 "[material]\nE = 300.0\nc1 = 200.0\nc2 = 500.0\n[protocol]\ndepth = 0.0005\nt_push = 8.0\n"
                 "t_keep = 6.0\n[effects]\ninertia = false\n")
    code, out, err = run_cli(capsys, "simulate", p, "--out", tmp_path / "run", "--integrator", "closed-form")
    assert (code, err) == (0, "")
    assert out.splitlines()[1] == ("mesh: 3D, 54 tetrahedra, 28 nodes (cylinder d=0.02 m h=0.02 m resolution 1, "
                                   "quarter); a quarter model: its forces are the quarter's (x 4 for the whole "
                                   "specimen)")


def test_2d_mesh_file_in_a_scene(tmp_path):
    """A 2D file warns without mesh.dim = 2, is quiet with it, and dim = 3 says it is 2D."""
    meshio = pytest.importorskip("meshio")
    m = rb.mesh.rect2d(4, 3, 0.01, 0.01)
    meshio.write(tmp_path / "flat.msh", meshio.Mesh(np.column_stack([m.coords, np.zeros(m.n_nodes)]),
                                                     [("triangle", m.conn)]), file_format="gmsh22", binary=False)
    base = {"mesh": {"file": str(tmp_path / "flat.msh")}, "boundary": {"support": {"axis": "y", "side": "min"},
                                                                       "plate": {"axis": "y", "side": "max"}},
            "protocol": {"depth": 0.002}}
    assert rb.from_dict(base).warnings == (
        "flat.msh is a 2D mesh (triangles, no tetrahedra): it is read as a plane-strain slab 1 m thick "
        "(mesh.thickness); set mesh.dim = 2 to say so, or mesh the volume for a 3D body",)
    assert rb.from_dict({**base, "mesh": {**base["mesh"], "dim": 2}}).warnings == ()
    with pytest.raises(InputError, match=r"^mesh.file: flat.msh is a 2D mesh \(triangle x 12 in a plane, no "
                       r"tetrahedra\), but mesh.dim = 3 asks for a 3D body of tetrahedra"):
        rb.from_dict({**base, "mesh": {**base["mesh"], "dim": 3}})


@pytest.mark.slow
@pytest.mark.parametrize("lateral,order", [("bonded", 1.37), ("free", 1.25)])
def test_refinement_of_the_support_force(lateral, order):
    """Quarter models at resolutions 2, 4, 8 (432 to 27,648 tets), Poisson 0.35, closed form.
    The force per polygon area (the section's area deficit, O(1/n^2), taken out) falls
    monotonically; its observed order is 1.37 bonded and 1.25 with a frictionless plate, not
    2: the stress is singular where the bonded support meets the free side.  The gmsh
    cylinder of examples/cylinder (3,979 tets, 2 mm elements) agrees with resolution 4
    (1.25 mm along a radius) to 0.02 %, far inside the 0.5 % that resolution 8 moves."""
    f = []
    for n in (2, 4, 8):
        sc = scene(lateral=lateral, resolution=n, symmetry="quarter")
        k = 8 * n
        area = 0.5 * k * (D / 2) ** 2 * math.sin(2 * math.pi / k)
        f.append(4 * float(np.abs(simulate(sc, "closed-form").total_fy).max()) / area)
    steps = -np.diff(f)
    assert np.all(steps > 0)
    assert math.log2(steps[0] / steps[1]) == pytest.approx(order, abs=0.02)
    if lateral == "bonded":
        from pathlib import Path
        cyl = rb.load(Path(__file__).resolve().parents[1] / "examples" / "cylinder" / "scene.toml").replace(
            protocol={"depth": DEPTH, "t_push": TP, "t_keep": TK}, effects={"inertia": False}, output={"dt": 0.5})
        gmsh_force = float(np.abs(simulate(cyl, "closed-form").total_fy).max())
        fine4 = f[1] * 0.5 * 32 * (D / 2) ** 2 * math.sin(2 * math.pi / 32)
        assert abs(gmsh_force / fine4 - 1) < 3e-4
