"""ParaView export: undeformed points plus displacement, cell fields that agree with the run's
own support reactions and with the closed form of the dashpot strains, and a re-export that
leaves no file of the earlier one."""
import json
import shutil
import xml.etree.ElementTree as ET

import numpy as np
import pandas as pd
import pytest

import rheobatch as rb
from rheobatch import io

from .cli_helpers import run_cli

# two layers, plane strain, quasi-static with the solver's steps equal to the output interval:
# the recomputed internal variables then repeat the solver's own update
LAYERS_2D = {
    "mesh": {"dim": 2, "nodes": [4, 5], "spacing": [0.01, 0.01]},
    "material": {"E": 300.0, "c1": 200.0, "c2": 500.0, "poisson": 0.35,
                 "layers": [{"y_top": 0.02, "E": 150.0, "c2": 300.0, "poisson": 0.3}, {"y_top": 0.04}]},
    "protocol": {"depth": 0.004, "t_push": 4.0, "t_keep": 3.0, "t_release": 3.0},
    "effects": {"inertia": False}, "integrator": {"dt": 0.5}, "output": {"dt": 0.5},
}


def _frames(vtu_dir):
    """[(t, meshio.Mesh)] in the order run.pvd lists them."""
    import meshio
    sets = ET.parse(vtu_dir / "run.pvd").getroot().findall("./Collection/DataSet")
    return [(float(s.get("timestep")), meshio.read(vtu_dir / s.get("file"))) for s in sets]


def _field(m, name):
    return m.cell_data[name][0]


def _tensor(a, dim):
    return a.reshape(-1, 3, 3)[:, :dim, :dim]


def _support_force(sc, stress9):
    """The assembled internal force sum_e V sigma g_a at every node (n_nodes, dim)."""
    m = sc.mesh
    s = _tensor(stress9, m.dim)
    f = np.zeros((m.n_nodes, m.dim))
    np.add.at(f, m.conn, m.vol[:, None, None] * np.einsum("eij,eaj->eai", s, m.grads))
    return f


@pytest.fixture(scope="module")
def exported(case2_dir, tmp_path_factory):
    d = tmp_path_factory.mktemp("v") / "case2"
    shutil.copytree(case2_dir, d)
    from rheobatch.cli import main
    assert main(["export-vtu", str(d), "--every", "20"]) == 0
    return d


def test_points_plus_displacement_are_the_deformed_positions(exported):
    nodes = pd.read_parquet(exported / "nodes.parquet").sort_values("node")
    disp = pd.read_parquet(exported / "displacements.parquet")
    x0 = nodes[["x", "y", "z"]].to_numpy()
    frames = _frames(exported / "vtu")
    times = np.unique(disp.t)
    assert [t for t, _ in frames] == pytest.approx(list(times[::20]))  # 401 output times: every 20th
    for t, m in frames:
        assert m.points.shape == (125, 3) and m.cells[0].type == "tetra" and m.cells[0].data.shape == (384, 4)
        np.testing.assert_array_equal(m.points, x0)  # undeformed: Warp By Vector adds the motion once
        np.testing.assert_array_equal(m.point_data["node_id"], nodes["node"].to_numpy())  # joins to nodes.parquet
        u = disp[disp.t == t].sort_values("node")[["ux", "uy", "uz"]].to_numpy()
        np.testing.assert_allclose(m.points + m.point_data["displacement"], x0 + u, rtol=0, atol=1e-15)
    final = frames[-1][1]
    np.testing.assert_allclose(final.points + final.point_data["displacement"],
                               x0 + nodes[["ux", "uy", "uz"]].to_numpy(), atol=1e-15)
    assert final.point_data["displacement"][:, 1].min() == pytest.approx(-0.01)


def test_cell_fields_agree_with_the_reactions_and_the_closed_form(exported):
    run = json.loads((exported / "run.json").read_text())
    sc = rb.from_dict(run["scene"])
    m = sc.mesh
    forces = pd.read_parquet(exported / "forces.parquet")
    support = io.to_index(np.unique(forces.node), m, "node")
    Bt, Be = m.strain_operators()
    E, c1, c2 = 300.0, 200.0, 500.0
    alpha, beta = E / (c1 + c2), c1 / (c1 + c2)
    peak = forces.groupby("t").fy.sum().abs().max()
    meta = json.loads((exported / "vtu" / "rheobatch.json").read_text())
    assert meta["regions"] == ["body"] and "strain" in meta["fields"] and "recomputed" in meta["internal_variables"]
    checked = 0
    for t, f in _frames(exported / "vtu"):
        u = f.point_data["displacement"][:, :3].ravel()
        theta, eps = _field(f, "volumetric_strain"), _tensor(_field(f, "strain"), 3)
        np.testing.assert_allclose(theta, Bt @ u, atol=1e-15)  # sparse operators: a second method
        voigt = (Be @ u).reshape(-1, 6)
        for c, (i, j) in enumerate(((0, 0), (1, 1), (2, 2), (0, 1), (1, 2), (0, 2))):
            np.testing.assert_allclose(eps[:, i, j], voigt[:, c], atol=1e-15)
        np.testing.assert_array_equal(_field(f, "region_id"), 0)
        s = _tensor(_field(f, "stress"), 3)
        np.testing.assert_allclose(s, _field(f, "stress_lambda")[:, None, None] * np.eye(3) +
                                   _tensor(_field(f, "stress_mu"), 3), atol=1e-15)
        # support reactions: forces.parquet on the support nodes, nothing elsewhere; and the
        # stress field carries exactly them (the closed form is quasi-static)
        ft = forces[np.isclose(forces.t, t)]
        reac = f.point_data["support_reaction"]
        np.testing.assert_array_equal(reac[io.to_index(ft.node.to_numpy(), m, "n")], ft[["fx", "fy", "fz"]])
        assert not np.delete(reac, support, axis=0).any()
        np.testing.assert_allclose(_support_force(sc, _field(f, "stress"))[support], reac[support, :3],
                                   rtol=0, atol=1e-10 * peak)
        if 0 < t <= 80.0:
            # push at a constant rate: e(t) = R t, and the series dashpot of the three-element
            # body (the same alpha, beta in both Lame channels) follows
            # e_D = e - R (1 - beta) (1 - exp(-alpha t)) / alpha
            k = 1 - (1 - beta) * (1 - np.exp(-alpha * t)) / (alpha * t)
            np.testing.assert_allclose(_field(f, "dashpot_volumetric_strain"), k * theta, rtol=1e-10, atol=1e-16)
            np.testing.assert_allclose(_tensor(_field(f, "dashpot_strain"), 3), k * eps, rtol=1e-10, atol=1e-16)
            checked += 1
    assert checked == 8  # t = 10, 20, ..., 80 s


@pytest.mark.kernels
def test_two_layer_plane_strain_fields(tmp_path):
    from rheobatch.vtu import export_vtu
    sc = rb.from_dict(LAYERS_2D)
    res = rb.simulate(sc)
    d = tmp_path / "run"
    d.mkdir()
    io.write_simulation(d, sc, res)
    export_vtu(d, every=4)
    reac_peak = np.abs(res.forces).max()
    for t, f in _frames(d / "vtu"):
        assert f.cells[0].type == "triangle"
        np.testing.assert_array_equal(_field(f, "region_id"), sc.elem_region)
        assert set(np.unique(_field(f, "region_id"))) == {0, 1}
        strain, stress = _field(f, "strain").reshape(-1, 3, 3), _field(f, "stress").reshape(-1, 3, 3)
        assert not strain[:, 2, :].any() and not strain[:, :, 2].any()  # plane strain
        np.testing.assert_array_equal(stress[:, 2, 2], _field(f, "stress_lambda"))  # sigma_zz = s_lambda
        reac = f.point_data["support_reaction"][:, :2]
        np.testing.assert_allclose(_support_force(sc, _field(f, "stress"))[sc.boundary.support],
                                   reac[sc.boundary.support], rtol=0, atol=1e-9 * reac_peak)
        if t > 0:
            assert np.abs(_field(f, "dashpot_strain")).max() > 0


@pytest.mark.kernels
def test_inertia_runs_get_close_internal_variables(tmp_path):
    """With inertia the strain is not linear between outputs, so the recomputed stresses are an
    approximation: measured on paper case 1, 0.7 % of the peak force in the first output
    interval of a phase, 1.5e-4 afterwards."""
    from rheobatch.vtu import displacement_history, element_history
    sc = rb.preset("paper-case-1")
    res = rb.simulate(sc)
    d = tmp_path / "run"
    d.mkdir()
    io.write_simulation(d, sc, res)
    run = json.loads((d / "run.json").read_text())
    times, U = displacement_history(pd.read_parquet(d / "displacements.parquet"), sc.mesh)
    from rheobatch.effects import Effects
    support = sc.boundary.support
    peak = np.abs(res.total_fy).max()
    worst_early = worst_late = 0.0
    t0s = np.array([p["t0"] for p in run["phases"]])
    for i, f in element_history(sc, Effects(**run["effects"]), times, U, run["phases"]):
        since = times[i] - t0s[t0s < times[i]].max() if i else 0.0
        fint = _support_force(sc, f["stress"].reshape(-1, 9))  # a 3D body: the stress is 3 x 3
        err = np.abs(fint[support, 1].sum() - res.total_fy[i]) / peak
        if since > 2.0:
            worst_late = max(worst_late, err)
        else:
            worst_early = max(worst_early, err)
    assert worst_early < 1e-2 and worst_late < 5e-4


def test_reexport_leaves_no_stale_file_and_only_replaces_ours(exported, capsys):
    vtu = exported / "vtu"
    assert len(list(vtu.glob("step_*.vtu"))) == 21
    code, _, err = run_cli(capsys, "export-vtu", exported, "--every", "150", "--overwrite")
    assert code == 0, err
    listed = {s.get("file") for s in ET.parse(vtu / "run.pvd").getroot().findall("./Collection/DataSet")}
    assert len(listed) == 4  # t = 0, 75, 150 s and the final state at 200 s
    assert {p.name for p in vtu.iterdir()} == listed | {"run.pvd", "rheobatch.json"}
    assert json.loads((vtu / "rheobatch.json").read_text())["times"][-1] == 200.0
    (vtu / "notes.txt").write_text("mine")
    before = {p.name: p.read_bytes() for p in vtu.iterdir()}
    code, _, err = run_cli(capsys, "export-vtu", exported, "--every", "20", "--overwrite")
    assert code == 2 and "holds notes.txt, which rheobatch did not write" in err
    assert {p.name: p.read_bytes() for p in vtu.iterdir()} == before
    (vtu / "notes.txt").unlink()


def test_stresses_out_of_balance_are_reported(exported, tmp_path, capsys):
    """A Kelvin-Voigt body creeps back in the release with c1/E = 0.67 s, close to the output
    interval: the recomputed stresses are visibly out of balance there, and the export says so."""
    meta = json.loads((exported / "vtu" / "rheobatch.json").read_text())
    assert meta["out_of_balance"]["max"] < 1e-12  # the closed form, where the recomputation is exact
    d = dict(LAYERS_2D, mesh={"nodes": [3, 3, 3], "spacing": [0.02, 0.02, 0.02]},
             material={"E": 300.0, "c1": 200.0, "c2": 500.0, "poisson": 0.35},
             effects={"inertia": False, "plastic_flow": False}, integrator={})
    sc = rb.from_dict(d)
    run = tmp_path / "kv"
    run.mkdir()
    io.write_simulation(run, sc, rb.simulate(sc))
    code, _, err = run_cli(capsys, "export-vtu", run)
    assert code == 0
    c = json.loads((run / "vtu" / "rheobatch.json").read_text())["out_of_balance"]
    assert c["max"] > 1e-2 and c["at_t"] > 7.0  # in the release (from t = 7 s)
    assert err.startswith("Note: the exported stresses are out of balance by up to ")
