"""Outputs: --overwrite replaces only what rheobatch wrote, a failing run leaves the previous
output intact, nothing stray is left beside it, and files get the user's umask."""
import json
import os
import stat
from pathlib import Path

import pandas as pd
import pyarrow.parquet as pq
import pytest

from rheobatch import io, sweep
from rheobatch.errors import InputError, Interrupted
from rheobatch.sweep import read_results, run_sweep, spec_from_dict

from .cli_helpers import run_cli
from .scenes import small

SCENE = small(protocol={"depth": 0.01, "t_push": 8.0, "t_keep": 6.0}, effects={"inertia": False}, output={"dt": 0.5})
SPEC = {"study": {"name": "io", "seed": 2, "chunk": 1},
        "base": {"mesh": {"nodes": [3, 3, 3], "spacing": [0.02, 0.02, 0.02]},
                 "protocol": {"depth": 0.01, "t_push": 8.0, "t_keep": 6.0},
                 "effects": {"inertia": False}, "output": {"dt": 0.5, "displacements": False}},
        "grid": {"axes": {"E": [200.0, 300.0, 400.0, 500.0]}}}


def snapshot(folder: Path) -> dict:
    return {str(p.relative_to(folder)): (p.read_bytes() if p.is_file() else None) for p in folder.rglob("*")}


def hidden(folder: Path) -> list:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


@pytest.fixture
def scene(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(SCENE)
    return p


def test_issue_repro_sweep_overwrite_keeps_a_users_file(tmp_path, capsys, monkeypatch):
    """mkdir p; echo x > p/t.txt; rheobatch sweep studies/paper-cases.toml --out p --overwrite"""
    monkeypatch.chdir(Path(__file__).parents[1])
    p = tmp_path / "p"
    p.mkdir()
    (p / "t.txt").write_text("x\n")
    code, _, err = run_cli(capsys, "sweep", "studies/paper-cases.toml", "--out", p, "--overwrite")
    assert code == 2 and err.startswith(f"Error: --out: {p} was not written by rheobatch")
    assert snapshot(p) == {"t.txt": b"x\n"}
    code, _, err = run_cli(capsys, "simulate", "--preset", "paper-case-2", "--out", p, "--overwrite")
    assert code == 2 and snapshot(p) == {"t.txt": b"x\n"}


@pytest.mark.e2e
def test_simulate_overwrite_replaces_its_own_output_only_when_the_new_run_succeeds(tmp_path, scene, capsys):
    out = tmp_path / "o"
    assert run_cli(capsys, "simulate", scene, "--out", out)[0] == 0
    assert json.loads((out / "run.json").read_text())["rheobatch"]["kind"] == "simulation"
    first = snapshot(out)
    # a run that fails (the explicit integrator refuses) leaves the previous output as it was
    bad = tmp_path / "bad.toml"
    bad.write_text(SCENE.replace("inertia = false", "inertia = true") + "[integrator]\nmethod = 'explicit'\n"
                   "max_steps = 5\n")
    code, _, err = run_cli(capsys, "simulate", bad, "--out", out, "--overwrite")
    assert code == 1 and err.startswith("Error: explicit: ")
    assert snapshot(out) == first
    assert hidden(tmp_path) == []  # no .o.tmp-* or .o.old-* left
    # a run that succeeds replaces it
    assert run_cli(capsys, "simulate", scene, "--out", out, "--overwrite", "--integrator", "quasi-static")[0] == 0
    assert json.loads((out / "run.json").read_text())["method"] == "quasi-static"
    assert hidden(tmp_path) == []


@pytest.mark.e2e
def test_empty_folder_may_be_overwritten(tmp_path, scene, capsys):
    (tmp_path / "o").mkdir()
    assert run_cli(capsys, "simulate", scene, "--out", tmp_path / "o", "--overwrite")[0] == 0
    assert (tmp_path / "o" / "forces.parquet").exists()


def test_atomic_dir_leaves_nothing_when_the_block_fails(tmp_path):
    out = tmp_path / "a" / "b" / "out"
    with pytest.raises(RuntimeError), io.atomic_dir(out) as tmp:
        (tmp / "x").write_text("half")
        raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []  # neither the temporary folder nor the parents it made


def _runs_then_fails(monkeypatch, exc, after=1):
    real = sweep.rows.run_chunk
    calls = []

    def flaky(spec, k):
        calls.append(k)
        if len(calls) > after:
            raise exc
        return real(spec, k)
    monkeypatch.setattr(sweep.rows, "run_chunk", flaky)


@pytest.mark.e2e
def test_sweep_overwrite_swaps_only_when_complete(tmp_path, monkeypatch):
    out = tmp_path / "s"
    run_sweep(spec_from_dict(SPEC), out)
    first = snapshot(out)
    assert json.loads((out / "spec.json").read_text())["rheobatch"]["kind"] == "sweep"
    other = spec_from_dict({**SPEC, "study": {**SPEC["study"], "seed": 9}})
    # a failure part-way: the previous sweep is untouched and the staging folder is gone
    _runs_then_fails(monkeypatch, RuntimeError("defect"))
    with pytest.raises(RuntimeError, match="defect"):
        run_sweep(other, out, overwrite=True)
    assert snapshot(out) == first and hidden(tmp_path) == []
    # Ctrl-C part-way: the previous sweep is untouched, the staging folder stays to resume
    monkeypatch.undo()
    _runs_then_fails(monkeypatch, KeyboardInterrupt(), after=2)
    with pytest.raises(Interrupted, match=r"sweep stopped; 2 of 4 chunks are in the staging folder .*, and .* is "
                                          r"untouched: rerun the same command \(with --overwrite\) to resume"):
        run_sweep(other, out, overwrite=True)
    assert snapshot(out) == first and len(hidden(tmp_path)) == 1
    monkeypatch.undo()
    stats = run_sweep(other, out, overwrite=True)
    assert (stats["chunks_skipped"], stats["chunks_run"]) == (2, 2)
    assert hidden(tmp_path) == []
    fresh = tmp_path / "fresh"
    run_sweep(other, fresh)
    key = ["point"]
    pd.testing.assert_frame_equal(read_results(out).drop(columns="wall_time_s").sort_values(key).reset_index(drop=True),
                                  read_results(fresh).drop(columns="wall_time_s").sort_values(key)
                                  .reset_index(drop=True))


@pytest.mark.e2e
def test_failed_fresh_sweep_leaves_no_folder(tmp_path, monkeypatch):
    _runs_then_fails(monkeypatch, RuntimeError("defect"), after=0)
    with pytest.raises(RuntimeError):
        run_sweep(spec_from_dict(SPEC), tmp_path / "x" / "s")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.e2e
def test_identify_out_signature_and_overwrite(tmp_path, case2_dir, capsys):
    est = tmp_path / "est.parquet"
    assert run_cli(capsys, "identify", case2_dir, "--out", est)[0] == 0
    sig = json.loads(pq.read_schema(est).metadata[b"rheobatch"])
    assert sig["kind"] == "estimate" and "version" in sig
    assert run_cli(capsys, "identify", case2_dir, "--out", est, "--overwrite")[0] == 0
    empty = tmp_path / "empty.parquet"
    empty.write_bytes(b"")
    assert run_cli(capsys, "identify", case2_dir, "--out", empty, "--overwrite")[0] == 0
    assert len(pd.read_parquet(empty)) == 1


def test_implausible_estimate_writes_no_out(tmp_path, case2_dir, capsys):
    import shutil
    d = tmp_path / "d"
    shutil.copytree(case2_dir, d)
    n = pd.read_parquet(d / "nodes.parquet")
    n[["ux", "uy", "uz"]] *= -1
    n.to_parquet(d / "nodes.parquet")
    code, out, err = run_cli(capsys, "identify", d, "--out", tmp_path / "e.parquet", "--json")
    assert code == 4 and out == "" and "likely cause: the displacement sign" in err
    assert not (tmp_path / "e.parquet").exists()


@pytest.mark.e2e
@pytest.mark.parametrize("mask", [pytest.param(0o022, marks=pytest.mark.slow), 0o027])
def test_outputs_follow_the_umask(tmp_path, scene, capsys, mask, case2_dir):
    old = os.umask(mask)
    try:
        assert run_cli(capsys, "simulate", scene, "--out", tmp_path / "sim")[0] == 0
        assert run_cli(capsys, "identify", case2_dir, "--out", tmp_path / "e.parquet")[0] == 0
        run_sweep(spec_from_dict(SPEC), tmp_path / "sw")
        assert run_cli(capsys, "report", tmp_path / "sim", "--out", tmp_path / "rep")[0] == 0
    finally:
        os.umask(old)
    paths = [p for p in tmp_path.rglob("*") if p.name != "s.toml"]
    assert len(paths) > 10
    for p in paths:
        want = (0o777 if p.is_dir() else 0o666) & ~mask
        assert stat.S_IMODE(p.stat().st_mode) == want, (p, oct(p.stat().st_mode))


@pytest.mark.slow  # the slow tier (budget: the default suite stays under a minute)
def test_report_of_a_readonly_run_goes_to_out(tmp_path, case2_dir, capsys):
    from .cli_helpers import copy_into, readonly_place
    with readonly_place(tmp_path / "ro", copy_into(case2_dir, "run")) as ro:
        code, _, err = run_cli(capsys, "report", ro / "run")
        assert code == 2 and err == f"Error: --out: folder {ro}/run is not writable; choose another --out\n"
        code, out, err = run_cli(capsys, "report", ro / "run", "--out", tmp_path / "rep")
        assert code == 0, err
        assert (tmp_path / "rep" / "fig6_bottom_forces.png").exists()
        assert io.folder_kind(tmp_path / "rep") == "report"
        # a second report replaces the first only with --overwrite
        assert run_cli(capsys, "report", ro / "run", "--out", tmp_path / "rep")[0] == 2
        assert run_cli(capsys, "report", ro / "run", "--out", tmp_path / "rep", "--overwrite")[0] == 0


def test_check_out_dir_names_foreign_entries(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "run.json").write_text(json.dumps({"rheobatch": io.signature("simulation")}))
    io.check_out_dir(run, overwrite=True)  # ours
    (run / "results.xlsx").write_text("")
    with pytest.raises(InputError, match="holds results.xlsx, which rheobatch did not write"):
        io.check_out_dir(run, overwrite=True)
