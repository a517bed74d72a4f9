"""Input-error corpus: every bad input gives exit code 2, one line naming the field and what
is allowed, no traceback, and no new files."""
import shutil

import numpy as np
import pandas as pd
import pytest

from .cli_helpers import run_cli

SCENE = """[mesh]
nodes = [3, 3, 3]
spacing = [0.02, 0.02, 0.02]
[material]
E = 300.0
c1 = 200.0
c2 = 500.0
[protocol]
depth = 0.01
t_push = 8.0
t_keep = 6.0
[effects]
inertia = false
"""


def scene_with(section, line):
    """SCENE with `line` added to (or replacing the key in) `section`."""
    out, cur = [], None
    key = line.split("=")[0].strip()
    done = False
    for ln in SCENE.splitlines():
        if ln.startswith("["):
            if cur == section and not done:
                out.append(line)
                done = True
            cur = ln.strip("[]")
            out.append(ln)
            continue
        if cur == section and ln.split("=")[0].strip() == key:
            out.append(line)
            done = True
            continue
        out.append(ln)
    if not done:
        if cur != section:
            out.append(f"[{section}]")
        out.append(line)
    return "\n".join(out) + "\n"


SIM = [
    ("malformed", "[mesh\nnodes = 3", None, "malformed TOML"),
    ("unknown key", scene_with("mesh", "nodez = 3"), "mesh.nodez: unknown key", None),
    ("unknown section", SCENE + "[solver]\n", "solver: unknown section", None),
    ("E string", scene_with("material", "E = 'soft'"), "material.E: must be an integer or a number (got str 'soft')", None),
    ("E bool", scene_with("material", "E = true"), "material.E: must be an integer or a number (got True)", None),
    ("nodes scalar", scene_with("mesh", "nodes = 3"), "mesh.nodes: must be a list (got int 3)", None),
    ("nodes length", scene_with("mesh", "nodes = [3, 3]"), "mesh.nodes: must have 3 entries for dim = 3 (got 2)", None),
    ("nodes < 2", scene_with("mesh", "nodes = [3, 1, 3]"), "mesh.nodes: every axis needs >= 2 nodes (got [3, 1, 3])", None),
    ("E zero", scene_with("material", "E = 0.0"), "material.E: must be > 0 (got 0.0)", None),
    ("E negative", scene_with("material", "E = -5.0"), "material.E: must be > 0 (got -5.0)", None),
    ("c1 zero", scene_with("material", "c1 = 0.0"), "material.c1: must be > 0 (got 0.0)", None),
    ("c2 negative", scene_with("material", "c2 = -1.0"), "material.c2: must be > 0 (got -1.0)", None),
    ("poisson 0.5", scene_with("material", "poisson = 0.5"), "material.poisson: must be in (-1, 0.5) (got 0.5)", None),
    ("poisson -1", scene_with("material", "poisson = -1.0"), "material.poisson: must be in (-1, 0.5) (got -1.0)", None),
    ("poisson 0.7", scene_with("material", "poisson = 0.7"), "material.poisson: must be in (-1, 0.5) (got 0.7)", None),
    ("density 0", scene_with("effects", "inertia = true") .replace("E = 300.0", "E = 300.0\ndensity = 0.0"),
     "material.density: must be > 0 (got 0.0)", None),
    ("depth = height", scene_with("protocol", "depth = 0.04"), "protocol.depth: must be < body height 0.04 m (got 0.04)", None),
    ("depth 0", scene_with("protocol", "depth = 0.0"), "protocol.depth: must be > 0 (got 0.0)", None),
    ("t_push 0", scene_with("protocol", "t_push = 0.0"), "protocol.t_push: must be > 0 (got 0.0)", None),
    ("t_push negative", scene_with("protocol", "t_push = -3.0"), "protocol.t_push: must be > 0 (got -3.0)", None),
    ("t_keep negative", scene_with("protocol", "t_keep = -1.0"), "protocol.t_keep: must be >= 0 (got -1.0)", None),
    ("dt 0", scene_with("integrator", "dt = 0.0"), "integrator.dt: must be > 0 (got 0.0)", None),
    ("dt negative", scene_with("integrator", "dt = -0.1"), "integrator.dt: must be > 0 (got -0.1)", None),
    ("output dt 0", scene_with("output", "dt = 0.0"), "output.dt: must be > 0 (got 0.0)", None),
    ("method", scene_with("integrator", "method = 'rk4'"), "integrator.method: must be one of", None),
    ("solver", scene_with("integrator", "solver = 'lu'"),
     "integrator.solver: must be one of auto, modal, dense (got 'lu')", None),
    ("modal on layers", scene_with("integrator", "solver = 'modal'") + "[[material.layers]]\ny_top = 0.02\nE = 100.0\n"
     "[[material.layers]]\ny_top = 0.04\n",
     "integrator.solver: 'modal' needs a uniform body (non-uniform material); use 'dense' or 'auto'", None),
    ("lagrange quasi-static", scene_with("effects", "constraints = 'lagrange'"),
     "effects.constraints: 'lagrange' (Eq. 2) needs effects.inertia = true", None),
    ("layer key", SCENE + "[[material.layers]]\ny_top = 0.04\nstiffness = 3.0\n",
     "material.layers[0].stiffness: unknown key", None),
    ("layer y_top", SCENE + "[[material.layers]]\nE = 3.0\n", "material.layers[0].y_top: is required", None),
    ("layer short", SCENE + "[[material.layers]]\ny_top = 0.02\n",
     "material.layers[0].y_top: the last layer must reach the top of the body (0.04 m, got 0.02)", None),
]


def _assert_clean_failure(code, err, prefix, contains, before, tmp_path):
    assert code == 2, err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith("Error: ")
    if prefix:
        assert err[len("Error: "):].startswith(prefix), err
    if contains:
        assert contains in err, err
    assert sorted(str(p) for p in tmp_path.rglob("*")) == before


@pytest.mark.parametrize("name,text,prefix,contains", SIM, ids=[c[0] for c in SIM])
def test_simulate_corpus(tmp_path, capsys, name, text, prefix, contains):
    scene = tmp_path / "s.toml"
    scene.write_text(text)
    before = sorted(str(p) for p in tmp_path.rglob("*"))
    code, _, err = run_cli(capsys, "simulate", scene, "--out", tmp_path / "out")
    _assert_clean_failure(code, err, prefix, contains, before, tmp_path)


def test_simulate_out_exists_and_parent_missing(tmp_path, capsys):
    scene = tmp_path / "s.toml"
    scene.write_text(SCENE)
    (tmp_path / "out").mkdir()
    before = sorted(str(p) for p in tmp_path.rglob("*"))
    code, _, err = run_cli(capsys, "simulate", scene, "--out", tmp_path / "out")
    _assert_clean_failure(code, err, "--out: ", "exists; choose a new folder or pass --overwrite", before, tmp_path)
    code, _, err = run_cli(capsys, "simulate", scene, "--out", tmp_path / "s.toml" / "out")
    _assert_clean_failure(code, err, f"--out: {scene} is a file, not a folder", None, before, tmp_path)


def test_simulate_makes_missing_parents(tmp_path, capsys):
    scene = tmp_path / "s.toml"
    scene.write_text(SCENE)
    code, _, err = run_cli(capsys, "simulate", scene, "--out", tmp_path / "a" / "b" / "out")
    assert code == 0, err
    assert (tmp_path / "a" / "b" / "out" / "forces.parquet").exists()
    # a run that fails leaves no parent folders behind
    scene.write_text(SCENE + "[integrator]\nmethod = 'explicit'\nmax_steps = 5\n")
    scene.write_text(scene.read_text().replace("inertia = false", "inertia = true"))
    code, _, err = run_cli(capsys, "simulate", scene, "--out", tmp_path / "x" / "y" / "out")
    assert code == 1 and not (tmp_path / "x").exists()


@pytest.fixture(scope="module")
def sim_dir(tmp_path_factory):
    from rheobatch.cli import main
    out = tmp_path_factory.mktemp("sim") / "run"
    p = out.parent / "s.toml"
    p.write_text(SCENE.replace("[output]", "") + "[output]\ndt = 0.25\n")
    assert main(["simulate", str(p), "--out", str(out)]) == 0
    return out


def _forces(edit):
    def f(d):
        p = d / "forces.parquet"
        edit(pd.read_parquet(p)).to_parquet(p, index=False)
    return f


def _nodes(edit):
    def f(d):
        p = d / "nodes.parquet"
        edit(pd.read_parquet(p)).to_parquet(p, index=False)
    return f


def _truncate(d):
    p = d / "forces.parquet"
    p.write_bytes(p.read_bytes()[:300])


IDENT = [
    ("missing fy", _forces(lambda df: df.drop(columns=["fy"])), (), "forces: missing column(s) fy"),
    ("missing t", _forces(lambda df: df.drop(columns=["t"])), (), "forces: missing column(s) t"),
    ("nan fy", _forces(lambda df: df.assign(fy=df.fy.where(df.index != 11, np.nan))), (), "forces:fy: contains 1 NaN"),
    ("inf fy", _forces(lambda df: df.assign(fy=df.fy.where(df.index != 11, np.inf))), (), "forces:fy: contains infinite"),
    ("text fy", _forces(lambda df: df.assign(fy="x")), (), "forces:fy: must be numeric"),
    ("duplicated", _forces(lambda df: pd.concat([df, df[df.t == 1.0]])), (), "forces:t: has duplicated times"),
    ("few samples", lambda d: None, ("--keep-end", "8.5"), "keep window: needs >= 4 samples in [8.25, 8.5] s (got 2)"),
    ("t1 outside", lambda d: None, ("--t1", "9"), "t1: must lie in the push phase [0, 8) s (got 9)"),
    ("never relaxes", _forces(lambda df: df.assign(fy=np.where(df.t > 8, 1e-3, df.fy))), (), "forces: do not relax"),
    ("tp outside", _forces(lambda df: df[df.t < 7]), (), "protocol.t_push: t_p = 8 s lies outside the data"),
    ("truncated", _truncate, (), "forces: cannot read forces.parquet ("),
    ("nodes column", _nodes(lambda df: df.drop(columns=["uy"])), (), "nodes: missing column(s) uy"),
    ("nodes nan", _nodes(lambda df: df.assign(ux=np.nan)), (), "nodes:ux: contains 27 NaN"),
    ("nodes rows", _nodes(lambda df: df.iloc[:-1]), (), "nodes:node: must list every mesh node 0..26 once (got 26 rows; node 26 is missing)"),
    ("weights", lambda d: None, ("--weights", "log"), "Invalid value for '--weights'"),
]


@pytest.mark.parametrize("name,edit,extra,prefix", IDENT, ids=[c[0] for c in IDENT])
def test_identify_corpus(sim_dir, tmp_path, capsys, name, edit, extra, prefix):
    d = tmp_path / "d"
    shutil.copytree(sim_dir, d)
    edit(d)
    before = sorted(str(p) for p in tmp_path.rglob("*"))
    code, _, err = run_cli(capsys, "identify", d, *extra, "--out", tmp_path / "est.parquet")
    _assert_clean_failure(code, err, None if name == "weights" else prefix,
                          prefix if name == "weights" else None, before, tmp_path)


SPEC_OK = "[study]\nname = 'x'\n[base]\npreset = 'paper-case-2'\n"
SWEEP = [
    ("malformed", "[study\n", (), None, "malformed TOML"),
    ("section", SPEC_OK + "[grids]\n", (), "grids: unknown section", None),
    ("study key", "[study]\nnam = 'x'\n", (), "study.nam: unknown key (allowed: name, seed, chunk, max_rows)", None),
    ("seed", "[study]\nseed = -1\n", (), "study.seed: must be an integer >= 0 (got -1)", None),
    ("axis", SPEC_OK + "[grid.axes]\nstiffness = [1.0]\n", (), "grid.axes.stiffness: unknown axis", None),
    ("axis form", SPEC_OK + "[grid.axes]\nE = {between = [1.0, 2.0]}\n", (), "grid.axes.E: must be a list", None),
    ("mode", SPEC_OK + "[grid]\nmode = 'random'\n", (), "grid.mode: must be product, zip or lhs (got 'random')", None),
    ("lhs n", SPEC_OK + "[grid]\nmode = 'lhs'\n", (), "grid.n: lhs needs an integer number of samples", None),
    ("noise key", SPEC_OK + "[noise]\nsigma = 0.1\n", (), "noise.sigma: unknown key", None),
    ("noise level", SPEC_OK + "[noise]\nforce_rel = [-0.1]\n", (), "noise.force_rel: must be numbers >= 0 (a number or a list)", None),
    ("identify key", SPEC_OK + "[identify]\nwindow = 3\n", (), "identify.window: unknown key", None),
    ("base key", SPEC_OK + "[base.material]\nEE = 3.0\n", (), "material.EE: unknown key", None),
    ("preset", "[base]\npreset = 'case-9'\n", (), "--preset: unknown preset 'case-9'", None),
    ("workers", SPEC_OK, ("--workers", "0"), "--workers: must be >= 1 (got 0)", None),
    ("chunk", SPEC_OK, ("--chunk", "0"), "--chunk: must be >= 1 (got 0)", None),
]


@pytest.mark.parametrize("name,text,extra,prefix,contains", SWEEP, ids=[c[0] for c in SWEEP])
def test_sweep_corpus(tmp_path, capsys, name, text, extra, prefix, contains):
    spec = tmp_path / "spec.toml"
    spec.write_text(text)
    before = sorted(str(p) for p in tmp_path.rglob("*"))
    code, _, err = run_cli(capsys, "sweep", spec, "--out", tmp_path / "out", *extra)
    _assert_clean_failure(code, err, prefix, contains, before, tmp_path)


def test_corpus_size():
    assert len(SIM) + 1 + len(IDENT) + len(SWEEP) >= 30
