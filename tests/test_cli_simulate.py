import json

import numpy as np
import pandas as pd
import pytest

from .cli_helpers import run_cli
from .scenes import small

SMALL = small("\n", material={"poisson": 0.35}, protocol={"depth": 0.01, "t_push": 8.0, "t_keep": 6.0},
        effects={"inertia": False}, output={"dt": 1.0})


@pytest.mark.e2e
def test_simulate_preset_writes_tables(tmp_path, capsys):
    out = tmp_path / "case2"
    code, stdout, err = run_cli(capsys, "simulate", "--preset", "paper-case-2", "--out", out)
    assert code == 0, err
    assert "peak total support force" in stdout and "N (normal, along y)" in stdout and "wall time" in stdout
    loop = json.loads((out / "run.json").read_text())["time_loop"]  # numpy: the command line asks for loop="auto"
    assert stdout.startswith(f"semi-implicit (modal, {loop} loop): 401 samples, 1406 steps, "
                             "dt auto for tolerance 0.0001: steps of "
                              "0.25 s, 0.00391 s after each phase start (checked by 1 step doubling, 2109 steps in "
                              "all; error estimate 3.7e-07);")
    f = pd.read_parquet(out / "forces.parquet")
    assert list(f.columns) == ["t", "node", "fx", "fy", "fz"]
    n = pd.read_parquet(out / "nodes.parquet")
    assert list(n.columns) == ["node", "x", "y", "z", "ux", "uy", "uz"] and len(n) == 125
    d = pd.read_parquet(out / "displacements.parquet")
    assert list(d.columns) == ["t", "node", "ux", "uy", "uz"]
    run = json.loads((out / "run.json").read_text())
    assert run["method"] == "semi-implicit" and run["effects"]["inertia"] is True and run["solver"] == "modal"
    assert run["scene"]["material"]["E"] == 300.0 and "numba" in run["versions"]
    # the body presses down on the support: positive normal force during push
    tot = f.groupby("t")["fy"].sum()
    assert tot.loc[40.0] > 0
    # the top was pushed down by d and, fully relaxed, stays there
    top = n[np.isclose(n.y, 0.04)]
    np.testing.assert_allclose(top.uy, -0.01, rtol=1e-9)


def test_simulate_2d_scene_file_writes_zero_z(tmp_path, capsys):
    scene = tmp_path / "s.toml"
    scene.write_text(SMALL.replace("nodes = [3, 3, 3]", "dim = 2\nnodes = [3, 3]").replace(
        "spacing = [0.02, 0.02, 0.02]", "spacing = [0.02, 0.02]"))
    code, _, err = run_cli(capsys, "simulate", scene, "--out", tmp_path / "o")
    assert code == 0, err
    n = pd.read_parquet(tmp_path / "o" / "nodes.parquet")
    assert (n.z == 0).all() and (n.uz == 0).all()
    assert json.loads((tmp_path / "o" / "run.json").read_text())["method"] == "closed-form"


@pytest.mark.e2e
def test_overwrite(tmp_path, capsys):
    scene = tmp_path / "s.toml"
    scene.write_text(SMALL)
    out = tmp_path / "o"
    assert run_cli(capsys, "simulate", scene, "--out", out)[0] == 0
    code, _, err = run_cli(capsys, "simulate", scene, "--out", out)
    assert code == 2
    assert err == f"Error: --out: {out} exists; choose a new folder or pass --overwrite\n"
    assert run_cli(capsys, "simulate", scene, "--out", out, "--overwrite", "--integrator", "quasi-static")[0] == 0
    assert json.loads((out / "run.json").read_text())["method"] == "quasi-static"
    # a VTU export of the old run goes with it, and simulate says so
    assert run_cli(capsys, "export-vtu", out)[0] == 0
    code, printed, err = run_cli(capsys, "simulate", scene, "--out", out, "--overwrite", "--quiet")
    assert code == 0 and not (out / "vtu").exists() and printed == ""  # --quiet: only notes and warnings, on stderr
    # (the small scene's 30 % peak strain adds the small-strain warning after it)
    first = err.splitlines()[0]
    assert first == f"Note: --overwrite also replaced vtu/ of the previous run in {out}"


@pytest.mark.e2e
def test_overwrite_keeps_a_users_file_inside_the_runs_vtu_and_report_folders(tmp_path, capsys):
    """Replacing a run replaces its report/ and vtu/ too: a file the user put inside them must
    stop it, as it stops `report --overwrite` and `export-vtu --overwrite` (it was deleted)."""
    scene = tmp_path / "s.toml"
    scene.write_text(SMALL)
    out = tmp_path / "o"
    assert run_cli(capsys, "simulate", scene, "--out", out, "--quiet")[0] == 0
    assert run_cli(capsys, "export-vtu", out, "--quiet")[0] == 0
    (out / "vtu" / "my_state.pvsm").write_text("keep")
    code, _, err = run_cli(capsys, "simulate", scene, "--out", out, "--overwrite", "--quiet")
    assert code == 2 and err == (f"Error: --out: {out} holds vtu/my_state.pvsm, which rheobatch did not write; "
                                 "refusing to replace it: move that file or choose another folder\n")
    assert (out / "vtu" / "my_state.pvsm").read_text() == "keep" and (out / "vtu" / "run.pvd").exists()
    (out / "vtu" / "my_state.pvsm").unlink()
    (out / "vtu" / "rheobatch.json").unlink()  # a vtu/ that is not rheobatch's own is not replaced either
    code, _, err = run_cli(capsys, "simulate", scene, "--out", out, "--overwrite", "--quiet")
    assert code == 2 and err.startswith(f"Error: --out: {out} holds vtu/ (no rheobatch marker), which rheobatch")


BAD = [
    ("[mesh]\nnodez = 3\n", "Error: mesh.nodez: unknown key (allowed: file, scale, dim, nodes, spacing, diagonal, "
     "thickness, hold_z, shape, diameter, height, resolution, size, symmetry)"),
    ("[meshes]\n", "Error: meshes: unknown section (allowed: mesh, boundary, material, protocol, effects, integrator, "
                    "record, output)"),
    ("[material]\nE = 'soft'\n", "Error: material.E: must be an integer or a number (got str 'soft')"),
    ("[material]\nE = 0.0\n", "Error: material.E: must be > 0 (got 0.0)"),
    ("[material]\nc1 = -1.0\n", "Error: material.c1: must be > 0 (got -1.0)"),
    ("[material]\nc2 = 0.0\n", "Error: material.c2: must be > 0 (got 0.0)"),
    ("[material]\npoisson = 0.5\n", "Error: material.poisson: must be in (-1, 0.5) (got 0.5)"),
    ("[material]\npoisson = -1.0\n", "Error: material.poisson: must be in (-1, 0.5) (got -1.0)"),
    ("[protocol]\ndepth = 0.04\n", "Error: protocol.depth: must be < body height 0.04 m (got 0.04); "
                                   "a deeper push inverts elements"),
    ("[protocol]\nt_push = 0.0\n", "Error: protocol.t_push: must be > 0 (got 0.0)"),
    ("[integrator]\ndt = -0.1\n", "Error: integrator.dt: must be > 0 (got -0.1)"),
    ("[mesh]\nnodes = [1, 5, 5]\n", "Error: mesh.nodes: every axis needs >= 2 nodes (got [1, 5, 5])"),
    ("[effects]\ninertia = 1\n", "Error: effects.inertia: must be a boolean (got int 1)"),
    ("[integrator]\nmethod = 'rk4'\n", "Error: integrator.method: must be one of auto, closed-form, semi-implicit, "
                                       "quasi-static, explicit, reference (got 'rk4')"),
    ("[mesh\n", None),
]


@pytest.mark.parametrize("text,message", BAD)
def test_bad_scene_exact_message(tmp_path, capsys, text, message):
    scene = tmp_path / "bad.toml"
    scene.write_text(text)
    out = tmp_path / "o"
    code, stdout, err = run_cli(capsys, "simulate", scene, "--out", out)
    assert code == 2
    assert err.count("\n") == 1 and "Traceback" not in err
    if message is None:
        assert err.startswith(f"Error: {scene}: malformed TOML")
    else:
        assert err == message + "\n"
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml"]


def test_effect_off_allows_zero_viscosity(tmp_path, capsys):
    scene = tmp_path / "s.toml"
    scene.write_text(SMALL.replace("c2 = 500.0", "c2 = 0.0").replace("inertia = false",
                                                                    "inertia = false\nplastic_flow = false"))
    code, _, err = run_cli(capsys, "simulate", scene, "--out", tmp_path / "o")
    assert code == 0, err
    run = json.loads((tmp_path / "o" / "run.json").read_text())
    assert run["effects"]["plastic_flow"] is False


def test_explicit_refusal_is_one_line(tmp_path, capsys):
    scene = tmp_path / "s.toml"
    scene.write_text(SMALL.replace("inertia = false", "inertia = true") + "[integrator]\nmax_steps = 10\n")
    code, _, err = run_cli(capsys, "simulate", scene, "--out", tmp_path / "o", "--integrator", "explicit")
    assert code == 1
    assert err.startswith("Error: explicit: critical step ") and err.count("\n") == 1
    assert not (tmp_path / "o").exists()


@pytest.mark.kernels
@pytest.mark.parametrize("method", ["auto", "closed-form", "semi-implicit", "quasi-static", "explicit", "reference"])
def test_every_integrator_runs_through_the_command_line(tmp_path, capsys, method):
    """Issue 20: `--integrator explicit` used to fail after the run (run.json's record took
    dt_crit twice); every integrator writes its folder and says what ran."""
    inertia = method != "reference"  # Radau with inertia takes seconds even here; quasi-static, DOP853 is quick
    scene = tmp_path / "s.toml"
    scene.write_text(SMALL.replace("inertia = false", f"inertia = {str(inertia).lower()}")
                     .replace("t_push = 8.0", "t_push = 2.0").replace("t_keep = 6.0", "t_keep = 1.0")
                     .replace("dt = 1.0", "dt = 0.5"))
    code, out, err = run_cli(capsys, "simulate", scene, "--out", tmp_path / "o", "--integrator", method)
    assert code == 0, err
    run = json.loads((tmp_path / "o" / "run.json").read_text())
    ran = "semi-implicit" if method == "auto" else method
    assert run["method"] == ran and out.startswith(f"{ran} ({run['solver']}")
    assert run["effects"]["inertia"] is (inertia and ran not in ("quasi-static", "closed-form"))
    assert (run["dt_crit"] > 0) if ran == "explicit" else run["dt_crit"] is None
    f = pd.read_parquet(tmp_path / "o" / "forces.parquet")
    assert f.groupby("t")["fy"].sum().max() > 0


def test_material_values_that_overflow_are_one_line(tmp_path, capsys):
    """Issue 20: E = c1 = 1e308 was a RuntimeError traceback from the modal solver."""
    scene = tmp_path / "s.toml"
    scene.write_text(SMALL.replace("E = 300.0", "E = 1e308").replace("c1 = 200.0", "c1 = 1e308"))
    code, _, err = run_cli(capsys, "simulate", scene, "--out", tmp_path / "o", "--integrator", "semi-implicit")
    assert code == 1
    assert err == ("Error: material values out of range: three-element E = 1e+308, c1 = 1e+308, c2 = 500, density = "
                   "1000; moduli, viscosities and densities must be at most 1e+150 (products of two would overflow "
                   "double precision)\n")
    assert not (tmp_path / "o").exists()
