"""Fault-injection trials of issue 20: real processes killed at random moments, run twice at
once, chunks damaged; each trial holds when no data is lost or mixed.

Run:  python benchmarks/fault_trials.py [--trials 10] [--kinds all] [--seed 1]

Kinds (each trial in a fresh temp folder):
  kill-simulate  `simulate --overwrite` SIGKILLed at a random moment; the next run on the
                 folder exits 0, the folder is a whole rheobatch output and nothing hidden is left
  kill-report    `report` of a run SIGKILLed at a random moment; `simulate --overwrite` of the run
                 then exits 0 and leaves nothing hidden
  kill-sweep     a sweep SIGKILLed at a random moment; the resume gives the reference table
  kill-worker    a sweep's worker process SIGKILLed; the sweep exits 1 with one line and the
                 resume gives the reference table
  two-sweeps     two sweeps started at once on one new folder; one is refused (exit 2, "in
                 use"), the other completes, and the table is the reference
  damage         one chunk truncated, bit-flipped, copied over another or a stray added; the
                 resume moves it to results/rejected/ and gives the reference table
Prints one JSON line per kind: trials, how many hit a run in progress (the others found it
finished), held, and what failed.
"""
from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}
SCENE = """[mesh]
nodes = [4, 4, 4]
spacing = [0.02, 0.02, 0.02]
[protocol]
depth = 0.01
t_push = 30.0
t_keep = 20.0
[effects]
inertia = false
[output]
dt = 0.05
"""
SPEC = """[study]
name = "trials"
seed = 1
chunk = 1
[base.mesh]
nodes = [3, 3, 3]
spacing = [0.02, 0.02, 0.02]
[base.protocol]
depth = 0.01
t_push = 30.0
t_keep = 20.0
t_release = 5.0
[base.effects]
inertia = false
[base.output]
dt = 0.5
displacements = false
[grid.axes]
E = {linspace = [150.0, 450.0, 16]}
[noise]
replicates = 2
force_rel = [0.0, 0.01]
"""


def cli(*args, wait=True, **kw):
    cmd = [sys.executable, "-m", "rheobatch.cli", *map(str, args)]
    if not wait:
        return subprocess.Popen(cmd, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, **kw)
    return subprocess.run(cmd, env=ENV, capture_output=True, text=True)


def hidden(folder: Path) -> list:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


def table(out: Path) -> pd.DataFrame:
    from rheobatch.sweep import read_results
    return read_results(out).drop(columns="wall_time_s").sort_values(["point", "noise_force_rel", "replicate"]) \
        .reset_index(drop=True)


def children(pid: int) -> list[int]:
    out = []
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                if int((p / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                    out.append(int(p.name))
            except (OSError, ValueError):
                pass
    return out


def kill_after(proc, seconds: float) -> bool:
    """SIGKILL proc (and wait for its workers); whether it was still running."""
    time.sleep(seconds)
    with_children = children(proc.pid)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    for c in with_children:  # workers die with the sweep (PDEATHSIG); wait for them
        for _ in range(200):
            if not Path(f"/proc/{c}").exists() or "Z" in Path(f"/proc/{c}/stat").read_text().rsplit(")", 1)[1][:3]:
                break
            time.sleep(0.02)
    return proc.returncode == -signal.SIGKILL


HITS = []  # per trial: whether the fault hit the run in progress


def kill_simulate(d: Path, rng, ref) -> str | None:
    out = d / "o"
    assert cli("simulate", d / "s.toml", "--out", out, "--quiet").returncode == 0
    HITS.append(kill_after(cli("simulate", d / "s.toml", "--out", out, "--overwrite", "--quiet", wait=False),
                           rng.uniform(0, 3)))
    r = cli("simulate", d / "s.toml", "--out", out, "--overwrite", "--quiet")
    if r.returncode != 0:
        return f"next run exit {r.returncode}: {r.stderr.strip()}"
    if sorted(os.listdir(out)) != ["displacements.parquet", "forces.parquet", "nodes.parquet", "run.json"]:
        return f"folder holds {sorted(os.listdir(out))}"
    return f"left {hidden(d)}" if hidden(d) else None


def kill_report(d: Path, rng, ref) -> str | None:
    out = d / "o"
    assert cli("simulate", d / "s.toml", "--out", out, "--quiet").returncode == 0
    HITS.append(kill_after(cli("report", out, wait=False), rng.uniform(0, 4)))
    r = cli("simulate", d / "s.toml", "--out", out, "--overwrite", "--quiet")
    if r.returncode != 0:
        return f"simulate --overwrite exit {r.returncode}: {r.stderr.strip()}"
    return f"left {hidden(d) + hidden(out)}" if hidden(d) or hidden(out) else None


def kill_sweep(d: Path, rng, ref) -> str | None:
    out = d / "o"
    HITS.append(kill_after(cli("sweep", d / "spec.toml", "--out", out, "--workers", "2", "--quiet", wait=False),
                           rng.uniform(0.5, 4)))
    r = cli("sweep", d / "spec.toml", "--out", out, "--quiet")
    if r.returncode != 0:
        return f"resume exit {r.returncode}: {r.stderr.strip()}"
    return None if table(out).equals(ref) else "resumed table differs from the reference"


def kill_worker(d: Path, rng, ref) -> str | None:
    out = d / "o"
    proc = cli("sweep", d / "spec.toml", "--out", out, "--workers", "2", "--quiet", wait=False)
    deadline = time.time() + 60
    workers = []
    while time.time() < deadline and not workers:
        workers = children(proc.pid)
        time.sleep(0.02)
    time.sleep(rng.uniform(0, 1.5))
    if workers:
        os.kill(workers[0], signal.SIGKILL)
    _, err = proc.communicate(timeout=120)
    err = err.decode()
    HITS.append(proc.returncode == 1)
    if proc.returncode == 0:
        pass  # the sweep had finished before the kill
    elif proc.returncode != 1 or err != ("Error: a worker process died (signal 9); finished chunks are kept; rerun "
                                         "to resume\n"):
        return f"exit {proc.returncode}: {err.strip()[:200]}"
    r = cli("sweep", d / "spec.toml", "--out", out, "--quiet")
    if r.returncode != 0:
        return f"resume exit {r.returncode}: {r.stderr.strip()}"
    return None if table(out).equals(ref) else "resumed table differs from the reference"


def two_sweeps(d: Path, rng, ref) -> str | None:
    out = d / "o"
    a = cli("sweep", d / "spec.toml", "--out", out, "--quiet", wait=False)
    time.sleep(rng.uniform(0, 0.3))
    b = cli("sweep", d / "spec.toml", "--out", out, "--quiet", wait=False)
    ra, rb = (p.communicate(timeout=300) for p in (a, b))
    codes = sorted([a.returncode, b.returncode])
    HITS.append(True)
    errs = [e.decode() for _, e in (ra, rb)]
    if codes != [0, 2] or not any("is in use by another rheobatch run" in e for e in errs):
        return f"exits {codes}: {[e.strip()[:160] for e in errs]}"
    return None if table(out).equals(ref) else "table differs from the reference"


def damage(d: Path, rng, ref) -> str | None:
    out = d / "o"
    shutil.copytree(d.parent / "reference", out)
    k = rng.randrange(16)
    p = out / "results" / f"chunk-{k:05d}.parquet"
    how = rng.choice(["truncate", "flip", "copy", "stray"])
    if how == "truncate":
        p.write_bytes(p.read_bytes()[: rng.randrange(1, p.stat().st_size)])
    elif how == "flip":
        b = bytearray(p.read_bytes())
        i = rng.randrange(len(b))
        b[i] ^= 1 << rng.randrange(8)
        p.write_bytes(bytes(b))
    elif how == "copy":
        shutil.copy(out / "results" / f"chunk-{(k + 1) % 16:05d}.parquet", p)
    else:
        shutil.copy(p, out / "results" / "chunk-00099.parquet")
    HITS.append(True)
    r = cli("sweep", d / "spec.toml", "--out", out, "--quiet")
    if r.returncode != 0:
        return f"{how}: resume exit {r.returncode}: {r.stderr.strip()}"
    if not (out / "results" / "rejected").is_dir():
        return f"{how}: nothing moved to results/rejected/"
    return None if table(out).equals(ref) else f"{how}: table differs from the reference"


KINDS = {"kill-simulate": kill_simulate, "kill-report": kill_report, "kill-sweep": kill_sweep,
         "kill-worker": kill_worker, "two-sweeps": two_sweeps, "damage": damage}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--kinds", default="all")
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()
    rng = random.Random(a.seed)
    kinds = list(KINDS) if a.kinds == "all" else a.kinds.split(",")
    with tempfile.TemporaryDirectory() as base:
        base = Path(base)
        (base / "s.toml").write_text(SCENE)
        (base / "spec.toml").write_text(SPEC)
        assert cli("sweep", base / "spec.toml", "--out", base / "reference", "--quiet").returncode == 0
        ref = table(base / "reference")
        for kind in kinds:
            failed = []
            HITS.clear()
            t0 = time.perf_counter()
            for n in range(a.trials):
                d = base / f"{kind}-{n}"
                d.mkdir()
                for f in ("s.toml", "spec.toml"):
                    shutil.copy(base / f, d / f)
                why = KINDS[kind](d, rng, ref)
                if why:
                    failed.append(why)
                shutil.rmtree(d, ignore_errors=True)
            print(json.dumps({"kind": kind, "trials": a.trials, "hit_a_run_in_progress": sum(HITS),
                              "held": a.trials - len(failed), "failed": failed,
                              "wall_s": round(time.perf_counter() - t0, 1)}), flush=True)


if __name__ == "__main__":
    main()
