"""io.outputs, io.records, io.locks, io.durable: one run per output place, --overwrite deletes
exactly the files rheobatch recorded writing, links are never followed, killed runs' leftovers
and half-done swaps are repaired by the next run, and writes are on the disk before their
rename (issue 20 §1, §4, §5)."""
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from rheobatch import io
from rheobatch.errors import InputError

from .cli_helpers import run_cli
from .scenes import BODY_MESH, toml

SCENE = toml(mesh=BODY_MESH, protocol={"depth": 0.01, "t_push": 8.0, "t_keep": 6.0}, effects={"inertia": False},
        output={"dt": 1.0})


def dead_pid() -> int:
    p = subprocess.Popen(["true"])
    p.wait()
    return p.pid


def hidden(folder: Path) -> list:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


@pytest.fixture
def run(tmp_path, capsys):
    """A simulate folder with a report/ and a vtu/ as rheobatch writes them (their markers
    written last, recording their files)."""
    (tmp_path / "s.toml").write_text(SCENE)
    out = tmp_path / "o"
    assert run_cli(capsys, "simulate", tmp_path / "s.toml", "--out", out, "--quiet")[0] == 0
    for name, kind, files in (("report", "report", ("report.md", "fig6_bottom_forces.png")),
                              ("vtu", "vtu", ("run.pvd", "step_00000.vtu"))):
        (out / name).mkdir()
        for f in files:
            (out / name / f).write_text(f"{f} as rheobatch wrote it\n")
        io.write_marker(out / name, kind)
    return out


def _simulate_over(tmp_path, capsys, out):
    return run_cli(capsys, "simulate", tmp_path / "s.toml", "--out", out, "--overwrite", "--quiet")


# ------------------------------------------------------------------ §1 one run per output place
_HOLD = ("import sys\nfrom rheobatch import io\nhold = io.locked(sys.argv[1])\nhold.__enter__()\n"
         "print('held', flush=True)\nsys.stdin.read()\n")


@pytest.mark.procs
@pytest.mark.parametrize("exists", [False, True], ids=["new folder", "existing folder"])
def test_a_second_run_on_a_held_place_is_refused_at_once(tmp_path, capsys, run, exists):
    """A real process holds the place (the lock beside a new folder, inside an existing one)."""
    out = run if exists else tmp_path / "new"
    child = subprocess.Popen([sys.executable, "-c", _HOLD, str(out)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                             env={**os.environ, "PYTHONPATH": str(Path(__file__).parents[1])})
    try:
        assert child.stdout.readline() == b"held\n"
        want = f"{out} is in use by another rheobatch run (pid {child.pid})"
        with pytest.raises(InputError, match=f"^--out: {re.escape(want)}$"), io.locked(out):
            pass
        code, _, err = _simulate_over(tmp_path, capsys, out)
        assert (code, err) == (2, f"Error: --out: {want}\n")
    finally:
        child.stdin.close()
        child.wait()
    assert _simulate_over(tmp_path, capsys, out)[0] == 0  # its lock died with it
    assert hidden(tmp_path) == [] and ".rheobatch.lock" not in os.listdir(out)


@pytest.mark.procs
@pytest.mark.parametrize("cmd", ["report", "export-vtu"])
def test_report_and_export_vtu_on_a_held_place_are_refused_at_once(tmp_path, capsys, run, cmd):
    """The lock covers every command that writes an output folder, not only simulate and sweep."""
    out = tmp_path / "new"
    child = subprocess.Popen([sys.executable, "-c", _HOLD, str(out)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                             env={**os.environ, "PYTHONPATH": str(Path(__file__).parents[1])})
    try:
        assert child.stdout.readline() == b"held\n"
        code, _, err = run_cli(capsys, cmd, run, "--out", out)
        assert (code, err) == (2, f"Error: --out: {out} is in use by another rheobatch run (pid {child.pid})\n")
        assert not out.exists()
    finally:
        child.stdin.close()
        child.wait()


def test_an_output_made_from_an_input_that_was_replaced_meanwhile_is_not_written(tmp_path):
    """report and export-vtu hold their output, not their input: a `simulate --overwrite` of
    the input while they read it swapped a new run in, and the output mixed the two runs."""
    import shutil
    inp, out = tmp_path / "run", tmp_path / "run-report"
    inp.mkdir()
    (inp / "run.json").write_text("{}")
    with pytest.raises(InputError, match=f"^input: {re.escape(str(inp))} was replaced by another run while this "
                                         "command read it; nothing was written: run the command again$"):
        with io.atomic_dir(out, inputs=[inp]) as d:
            (d / "report.md").write_text("half of one run")
            os.rename(inp, tmp_path / "old")  # what a swap does to the path
            shutil.copytree(tmp_path / "old", inp)
    assert not out.exists() and hidden(tmp_path) == []
    with io.atomic_dir(out, inputs=[inp]) as d:  # unchanged: written
        (d / "report.md").write_text("one run")
    assert (out / "report.md").read_text() == "one run"
    before = io.identities([inp])  # export-vtu reads its input before the block
    os.rename(inp, tmp_path / "older")
    shutil.copytree(tmp_path / "older", inp)
    with pytest.raises(InputError, match="was replaced by another run while this command read it"):
        with io.atomic_dir(tmp_path / "vtu", inputs=[inp], read_from=before) as d:
            (d / "step_00000.vtu").write_text("the other run")
    assert not (tmp_path / "vtu").exists()


def test_a_forked_child_does_not_keep_its_parents_lock(tmp_path):
    """A sweep's forked worker inherited the lock's descriptor, so the lock outlived the sweep
    that took it while the worker was dying (seen once in 18 killed sweeps)."""
    out = tmp_path / "o"
    r, w = os.pipe()
    with io.locked(out):
        pid = os.fork()
        if pid == 0:  # a worker that outlives the lock holder's run
            os.read(r, 1)
            os._exit(0)
    try:
        with io.locked(out):  # a new run while the child lives
            pass
    finally:
        os.write(w, b"x")
        os.waitpid(pid, 0)


def test_locks_nest_within_a_process(tmp_path):
    out = tmp_path / "o"
    with io.locked(out), io.locked(out), io.atomic_dir(out) as tmp:
        (tmp / "x").write_text("x")
    assert hidden(tmp_path) == []


# ------------------------------------------------------------------ §4 --overwrite deletes what rheobatch recorded
USER_FILES = ["report/my_annotated.png", "report/zz_my_plot.png", "vtu/step_99999.vtu", "notes.txt",
              "report/sub/mine.txt"]


@pytest.mark.e2e
@pytest.mark.parametrize("user", USER_FILES)
def test_overwrite_refuses_a_file_rheobatch_did_not_record(tmp_path, capsys, run, user):
    """Names matched glob patterns (*.png, step_*.vtu) and were deleted with exit 0."""
    f = run / user
    f.parent.mkdir(exist_ok=True)
    f.write_text("mine")
    code, _, err = _simulate_over(tmp_path, capsys, run)
    shown = user if "/sub/" not in user else "report/sub/ (no rheobatch marker)"
    assert (code, err) == (2, f"Error: --out: {run} holds {shown}, which rheobatch did not write; refusing to "
                              "replace it: move that file or choose another folder\n")
    assert f.read_text() == "mine"


@pytest.mark.e2e
def test_overwrite_refuses_a_recorded_file_that_changed(tmp_path, capsys, run):
    (run / "report" / "report.md").write_text("my edits to the report, longer than before\n")
    code, _, err = _simulate_over(tmp_path, capsys, run)
    assert code == 2 and err.startswith(f"Error: --out: {run} holds report/report.md (changed since rheobatch "
                                        "wrote it: 43 bytes, not 32), which rheobatch did not write")


@pytest.mark.e2e
def test_overwrite_deletes_exactly_the_recorded_files(tmp_path, capsys, run):
    assert set(json.loads((run / "run.json").read_text())["files"]) == {
        "forces.parquet", "nodes.parquet", "displacements.parquet"}
    assert _simulate_over(tmp_path, capsys, run)[0] == 0
    assert sorted(os.listdir(run)) == ["displacements.parquet", "forces.parquet", "nodes.parquet", "run.json"]
    assert hidden(tmp_path) == []


@pytest.mark.e2e
@pytest.mark.parametrize("link", ["report", "vtu", "forces.parquet"])
def test_a_link_inside_an_output_is_refused_never_followed_or_removed(tmp_path, capsys, run, link):
    """User links named report, vtu or forces.parquet were removed."""
    theirs = tmp_path / "theirs"
    theirs.mkdir()
    (theirs / "keep.txt").write_text("keep")
    target = theirs if link != "forces.parquet" else theirs / "keep.txt"
    (run / link).unlink() if (run / link).is_file() else io.remove_recorded(run / link)
    (run / link).symlink_to(target)
    code, _, err = _simulate_over(tmp_path, capsys, run)
    assert (code, err) == (2, f"Error: --out: {run} holds {link} (a symbolic link: rheobatch never follows or "
                              "removes one), which rheobatch did not write; refusing to replace it: move that file "
                              "or choose another folder\n")
    assert (run / link).is_symlink() and (theirs / "keep.txt").read_text() == "keep"


# ------------------------------------------------------------------ §5 leftovers of killed runs
def _staging(parent: Path, name: str, pid: int, files=("forces.parquet",)) -> Path:
    d = parent / f".{name}.tmp-{pid}-abcd1234"
    d.mkdir()
    (d / io.STAGING_MARKER).write_text(json.dumps({"pid": pid}))
    for f in files:
        (d / f).write_bytes(b"half-written")
    return d


@pytest.mark.e2e
def test_the_next_run_removes_what_killed_runs_left_and_says_so(tmp_path, capsys, run):
    """18 of 28 killed simulates left hidden .X.tmp-*, .X.old-* and .X.parquet.*.tmp entries
    (up to 5.5 MB); a killed report left .report.tmp-* inside the run, which then blocked
    simulate --overwrite.  A live run's staging folder is not touched."""
    dead = dead_pid()
    left = [_staging(tmp_path, "o", dead), _staging(run, "report", dead, ("report.md",)),
            run / f".forces.parquet.{dead}-abcd1234.tmp"]
    left[-1].write_bytes(b"half")
    old = tmp_path / f".o.old-{dead}-abcd1234"
    import shutil
    shutil.copytree(run / "vtu", old)  # a swapped-out output: its marker says it is rheobatch's
    left.append(old)
    live = _staging(tmp_path, "o", os.getppid())  # pytest's parent is alive
    code, _, err = run_cli(capsys, "simulate", tmp_path / "s.toml", "--out", run, "--overwrite")
    assert code == 0, err
    for p in left:
        assert not p.exists(), p
        assert f"Note: removed {p}, left by a killed rheobatch run (pid {dead})\n" in err
    assert live.exists() and str(live) not in err
    io.remove_recorded(live)


def _cut_swap(tmp_path, capsys, run, complete: bool):
    """The state a kill between the two renames of a swap leaves: the old output at
    .o.old-PID-*, the new one at .o.tmp-PID-* (whole, or still being written), no o."""
    pid = dead_pid()
    new = _staging(tmp_path, "o", pid, ("forces.parquet",))
    if complete:
        (new / "run.json").write_text(json.dumps({"rheobatch": io.signature("simulation"), "files": {
            "forces.parquet": io.file_record(new / "forces.parquet")}}))
    os.replace(run, tmp_path / f".o.old-{pid}-abcd1234")
    return pid


@pytest.mark.e2e
@pytest.mark.parametrize("complete", [True, False], ids=["new output whole", "new output half-written"])
def test_a_swap_cut_by_a_kill_is_completed_or_rolled_back(tmp_path, capsys, run, complete):
    """A kill between the two renames of simulate --overwrite left `out` absent."""
    before = sorted(os.listdir(run))
    pid = _cut_swap(tmp_path, capsys, run, complete)
    with io.holding(run) as notes:
        pass
    assert run.is_dir() and hidden(tmp_path) == []
    if complete:
        assert sorted(os.listdir(run)) == ["forces.parquet", "run.json"]
        assert notes[0] == f"completed the replacement of {run} that a killed rheobatch run (pid {pid}) left half done"
    else:
        assert sorted(os.listdir(run)) == before
        assert notes[0] == (f"rolled back the replacement of {run} that a killed rheobatch run (pid {pid}) left "
                            "half done")


@pytest.mark.e2e
@pytest.mark.parametrize("exchange", [True, False], ids=["renameat2 exchange", "two renames"])
def test_a_swap_leaves_the_new_output_and_nothing_else(tmp_path, capsys, run, monkeypatch, exchange):
    calls = []
    real = io.durable.exchange

    def spy(a, b):
        calls.append((Path(a).name, Path(b).name))
        return real(a, b) if exchange else False
    monkeypatch.setattr(io.durable, "exchange", spy)
    assert _simulate_over(tmp_path, capsys, run)[0] == 0
    assert len(calls) == 1 and calls[0][0].startswith(".o.tmp-") and calls[0][1] == "o"
    assert sorted(os.listdir(run)) == ["displacements.parquet", "forces.parquet", "nodes.parquet", "run.json"]
    assert hidden(tmp_path) == []


def test_renameat2_exchanges_two_folders(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    (a / "x").write_text("a")
    (b / "x").write_text("b")
    if not io.exchange(a, b):
        pytest.skip("no renameat2(RENAME_EXCHANGE) here")
    assert (a / "x").read_text() == "b" and (b / "x").read_text() == "a"


def test_writes_are_on_the_disk_before_their_rename(tmp_path, monkeypatch):
    """A power loss must not leave a renamed but empty file: the file is fsynced before its
    rename, and its folder after."""
    events = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd):
        events.append(("fsync", os.readlink(f"/proc/self/fd/{fd}")))
        return real_fsync(fd)

    def replace(a, b):
        events.append(("replace", str(a), str(b)))
        return real_replace(a, b)
    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(io.outputs.os, "replace", replace)
    monkeypatch.setenv("RHEOBATCH_FSYNC", "1")
    io.write_json_atomic({"a": 1}, tmp_path / "x.json")
    tmp = events[1][1]
    assert events == [("fsync", tmp), ("replace", tmp, str(tmp_path / "x.json")), ("fsync", str(tmp_path))]
    events.clear()
    with io.atomic_dir(tmp_path / "out") as d:
        (d / "t.txt").write_text("t")
    fsynced = [e[1] for e in events if e[0] == "fsync"]
    assert str(d / "t.txt") in fsynced and str(d) in fsynced and str(tmp_path) == fsynced[-1]
    monkeypatch.setenv("RHEOBATCH_FSYNC", "0")
    events.clear()
    io.write_json_atomic({"a": 1}, tmp_path / "y.json")
    assert [e[0] for e in events] == ["replace"]
