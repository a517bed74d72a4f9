import json
import shutil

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


def test_identify_table_json_and_parquet(sim_dir, tmp_path, capsys):
    code, out, err = run_cli(capsys, "identify", sim_dir)
    assert code == 0, err
    lines = out.splitlines()
    assert lines[0].split() == ["parameter", "estimate", "std", "err", "unit", "truth", "error", "%", "meaning"]
    assert lines[1].split()[0] == "E" and float(lines[1].split()[1]) == pytest.approx(300.0, rel=1e-8)
    code, out, err = run_cli(capsys, "identify", sim_dir, "--json")
    d = json.loads(out)
    assert {"E", "c1", "c2", "gamma", "stderr", "diagnostics", "truth", "error_pct"} <= set(d)
    assert abs(d["error_pct"]["c1"]) < 1e-6
    pq = tmp_path / "est.parquet"
    assert run_cli(capsys, "identify", sim_dir, "--out", pq)[0] == 0
    row = pd.read_parquet(pq)
    assert len(row) == 1 and row["E_hat"].iloc[0] == pytest.approx(300.0, rel=1e-8)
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
     "Error: forces: missing column(s) fy (need t, node, fy)"),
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
