import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from .cli_helpers import run_cli


@pytest.fixture
def sim_dir(case2_dir):
    return case2_dir


def copy(src, dst):
    shutil.copytree(src, dst)
    return dst


@pytest.mark.e2e
def test_identify_table_json_and_parquet(sim_dir, tmp_path, capsys):
    code, out, err = run_cli(capsys, "identify", sim_dir)
    assert code == 0, err
    lines = out.splitlines()
    assert lines[0].split() == ["parameter", "estimate", "std", "err", "unit", "truth", "error", "%", "meaning"]
    assert lines[1].split()[0] == "E" and float(lines[1].split()[1]) == pytest.approx(300.0, rel=1e-8)
    code, out, err = run_cli(capsys, "identify", sim_dir, "--json")
    d = json.loads(out)
    assert {"E", "c1", "c2", "gamma", "stderr", "diagnostics", "truth", "error"} <= set(d)
    assert abs(d["error"]["c1"]) < 1e-8
    assert d["units"]["E"] == "Pa" and d["units"]["c2"] == "Pa*s" and d["units"]["alpha"] == "1/s"
    assert d["error_unit"].startswith("fraction")
    pq = tmp_path / "est.parquet"
    assert run_cli(capsys, "identify", sim_dir, "--out", pq)[0] == 0
    row = pd.read_parquet(pq)
    assert len(row) == 1 and row["E_hat"].iloc[0] == pytest.approx(300.0, rel=1e-8)
    # the sweep tables' conventions: errors as fractions, diagnostics under the same names
    assert row["err_c1"].iloc[0] == pytest.approx(d["error"]["c1"], abs=1e-15) and abs(row["err_c1"].iloc[0]) < 1e-8
    assert row["cond_split"].iloc[0] == d["diagnostics"]["cond_split"]
    assert not any(c.endswith("_pct") or c.startswith("diag_") for c in row.columns)
    import pyarrow.parquet
    units = json.loads(pyarrow.parquet.read_schema(pq).metadata[b"units"])  # SI units, by column
    assert (units["E_hat"], units["c2_se"], units["alpha_hat"], units["gamma"], units["err_c1"]) == \
        ("Pa", "Pa*s", "1/s", "-", "-")
    code, _, err = run_cli(capsys, "identify", sim_dir, "--out", pq)
    assert code == 2 and err == f"Error: --out: {pq} exists; choose a new file or pass --overwrite\n"


def test_identify_measured_csv_example(capsys):
    code, out, err = run_cli(capsys, "identify", "examples/measured", "--json")
    assert code == 0, err
    d = json.loads(out)
    # 0.5 % force noise and 2 um position noise: within 1 % of the paper's case 2
    for k, v in dict(E=300.0, c1=200.0, c2=500.0, gamma=0.35).items():
        assert abs(d[k] / v - 1) < 0.01
    assert "truth" not in d


def _edit_forces(folder, fn):
    p = folder / "forces.parquet"
    df = fn(pd.read_parquet(p))
    df.to_parquet(p, index=False)


CASES = [
    ("missing column", lambda df: df.drop(columns=["fy"]), (),
     "Error: forces: missing column(s) fy (need t, node, fy; found: t, node, fx, fz)"),
    ("nan", lambda df: df.assign(fy=df.fy.where(df.index != 7, np.nan)), (),
     "Error: forces:fy: contains 1 NaN value(s); remove or fill them"),
    ("duplicated", lambda df: pd.concat([df, df[df.t == 10.0]]), (),
     "Error: forces:t: has duplicated times for a node (node 0 at t = 10 s, 25 duplicate row(s))"),
    ("few samples", lambda df: df, ("--keep-end", "81"),
     "Error: keep window: needs >= 4 samples in [80.5, 81] s (got 2)"),
    ("never relaxes", lambda df: df.assign(fy=np.where(df.t > 80, 1e-3, df.fy)), (),
     "Error: forces: do not relax during keep (fitted alpha = "),
    ("tp outside", lambda df: df[df.t < 70], (),
     "Error: protocol.t_push: t_p = 80 s lies outside the data [0, 69.5] s"),
]


@pytest.mark.parametrize("name,edit,extra,message", CASES, ids=[c[0] for c in CASES])
def test_identify_bad_data(sim_dir, tmp_path, capsys, name, edit, extra, message):
    d = copy(sim_dir, tmp_path / "d")
    _edit_forces(d, edit)
    before = sorted(p.name for p in tmp_path.rglob("*"))
    code, out, err = run_cli(capsys, "identify", d, *extra, "--out", tmp_path / "est.parquet")
    assert code == 2
    assert err.startswith(message) and err.count("\n") == 1
    assert sorted(p.name for p in tmp_path.rglob("*")) == before


def test_identify_truncated_parquet(sim_dir, tmp_path, capsys):
    d = copy(sim_dir, tmp_path / "d")
    p = d / "forces.parquet"
    p.write_bytes(p.read_bytes()[:200])
    code, _, err = run_cli(capsys, "identify", d)
    assert code == 2 and err.startswith("Error: forces: cannot read forces.parquet (")
    assert err.count("\n") == 1


def test_identify_needs_a_scene(sim_dir, tmp_path, capsys):
    d = copy(sim_dir, tmp_path / "d")
    (d / "run.json").unlink()
    code, _, err = run_cli(capsys, "identify", d)
    assert code == 2
    assert err == f"Error: --scene: no run.json or scene.toml in {d}; give the mesh and protocol with --scene\n"


@pytest.mark.e2e
def test_table_explains_every_row_and_what_the_errors_include(sim_dir, capsys):
    code, out, err = run_cli(capsys, "identify", sim_dir)
    assert code == 0, err
    rows = {line.split()[0]: line for line in out.splitlines()[1:9]}
    assert rows["alpha"].endswith("keep-phase relaxation rate E/(c1+c2) (Eq. 9)")
    assert rows["lambda2"].endswith("series dashpot, Lame lambda mode (Eq. 8)")
    assert rows["mu2"].endswith("series dashpot, Lame mu mode (Eq. 8)")
    assert rows["r"].endswith("force ratio F_p/F_k at t_p = (c1+c2)/c2 (Eq. 14)")
    assert "std errors include force noise (sd " in out and "no position noise" in out
    # the paper case's 25 % push draws the small-strain model's warning, and nothing else
    assert "defaults start 8 c1/E = " in out
    assert [w[:24] for w in out.splitlines() if "warning" in w] == ["warning: large strain: t"]
    d = json.loads(run_cli(capsys, "identify", sim_dir, "--json", "--sigma-disp", "2e-6")[1])
    assert [w[:14] for w in d["warnings"]] == ["large strain: "]
    assert "position noise sigma_disp = 2e-06 m (given)" in d["stderr_includes"]
    assert d["diagnostics"]["lag_s"] > 0 and d["diagnostics"]["max_cond"] == 1000


@pytest.mark.kernels
def test_bias_and_layer_warnings_in_table_and_json(tmp_path, capsys):
    scene = tmp_path / "s.toml"
    scene.write_text("[mesh]\nnodes = [3, 3, 3]\nspacing = [0.02, 0.02, 0.02]\n[material]\nE = 300.0\nc1 = 200.0\n"
                     "c2 = 500.0\n[[material.layers]]\ny_top = 0.02\nE = 330.0\n[[material.layers]]\ny_top = 0.04\n"
                     "[protocol]\ndepth = 0.01\nt_push = 10.0\nt_keep = 30.0\n[effects]\ninertia = false\n"
                     "[output]\ndt = 0.5\n")
    assert run_cli(capsys, "simulate", scene, "--out", tmp_path / "o", "--quiet")[0] == 0
    code, out, err = run_cli(capsys, "identify", tmp_path / "o")
    assert code == 0, err
    warnings = [line for line in out.splitlines() if line.startswith("warning: ")]
    assert warnings[0].startswith("warning: bias regime: alpha t_p = 4.")
    assert warnings[1] == ("warning: the scene is layered but the estimator assumes a uniform body: the estimates "
                           "are effective values of the whole body, not those of any layer")
    d = json.loads(run_cli(capsys, "identify", tmp_path / "o", "--json")[1])
    assert [f"warning: {w}" for w in d["warnings"]] == warnings


@pytest.mark.e2e
def test_rows_in_any_order_are_sorted(sim_dir, tmp_path, capsys):
    d = copy(sim_dir, tmp_path / "d")
    _edit_forces(d, lambda df: df.sample(frac=1.0, random_state=3))
    a = json.loads(run_cli(capsys, "identify", sim_dir, "--json")[1])
    b = json.loads(run_cli(capsys, "identify", d, "--json")[1])
    assert a == b


def test_measured_csv_checks_positions(tmp_path, capsys):
    """examples/measured has x, y, z: renumbering its nodes is caught, not fitted."""
    d = copy("examples/measured", tmp_path / "m")
    n = pd.read_csv(d / "nodes.csv")
    n["node"] = n["node"].to_numpy()[::-1]
    n.to_csv(d / "nodes.csv", index=False)
    code, out, err = run_cli(capsys, "identify", d)
    assert code == 2 and out == ""
    assert err.startswith("Error: nodes:x: node 0 is at (0.04, 0.04, 0.04) m but mesh node 0 is at (0, 0, 0) m")


def _cylinder_measured(tmp_path, fmt):
    """Measured-data folder of the shipped gmsh cylinder (closed-form data), its nodes file
    with the file's node ids and positions printed with `fmt`, as a lab script writes them."""
    import rheobatch as rb
    sc = rb.load("examples/cylinder/scene.toml")
    r = rb.simulate(sc.replace(effects={"inertia": False}), "closed-form")
    d = tmp_path / "cyl"
    d.mkdir()
    ids = sc.mesh.node_ids
    T, N = len(r.times), len(r.support_nodes)
    pd.DataFrame({"t": np.repeat(r.times, N), "node": np.tile(ids[r.support_nodes], T),
                  "fy": r.normal.ravel()}).to_csv(d / "forces.csv", index=False)
    xyz = sc.mesh.coords
    pd.DataFrame({"node": ids, "x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2], "ux": r.u_final[:, 0],
                  "uy": r.u_final[:, 1], "uz": r.u_final[:, 2]}).to_csv(d / "nodes.csv", index=False,
                                                                         float_format=fmt)
    text = Path("examples/cylinder/scene.toml").read_text().replace('"cylinder.msh"', repr(str(
        Path("examples/cylinder/cylinder.msh").resolve())).replace("'", '"'))
    (d / "scene.toml").write_text(text + "\n[effects]\ninertia = false\n")
    return d


@pytest.mark.kernels
def test_file_mesh_positions_at_printed_precision_are_accepted(tmp_path, capsys, fmt="%.6f"):
    """On an unstructured mesh the position tolerance is 1 % of the shortest edge, not the
    gap between coordinate values (rounding noise), and node ids are the file's."""
    d = _cylinder_measured(tmp_path, fmt)
    code, out, err = run_cli(capsys, "identify", d, "--json")
    assert code == 0, err
    est = json.loads(out)
    assert abs(est["E"] / 300.0 - 1) < 1e-4 and abs(est["gamma"] / 0.35 - 1) < 1e-4
    n = pd.read_csv(d / "nodes.csv")
    n["node"] = np.roll(n["node"].to_numpy(), 1)
    n.to_csv(d / "nodes.csv", index=False)
    code, out, err = run_cli(capsys, "identify", d)
    first = int(n["node"].min())
    assert code == 2 and err.startswith(f"Error: nodes:x: node {first} is at (")
    assert err.rstrip().endswith("the nodes file must use the mesh file's node ids, and positions in metres "
                                 "(the mesh file's units times mesh.scale)")


def test_a_standard_error_over_half_the_value_exits_3_after_the_table():
    """Issue 22 §3: identify never returns such a number with exit 0."""
    from rheobatch.cli.identify import _verdict
    from rheobatch.errors import NotIdentifiable
    from rheobatch.identify import Estimate
    est = Estimate(values=dict(E=300.0, c1=147233.0, c2=500.0, gamma=0.35), stderr=dict(E=3.0, c1=4.79e6, c2=2.0,
                                                                                      gamma=0.01))
    with pytest.raises(NotIdentifiable) as e:
        _verdict(est)
    assert e.value.exit_code == 3 and str(e.value) == f"c1: {est.imprecise_text('c1')}"
    _verdict(Estimate(values=est.values, stderr={**est.stderr, "c1": 20.0}))  # a precise estimate passes
