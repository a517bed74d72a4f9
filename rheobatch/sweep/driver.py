"""A sweep's run: its output folder prepared (new, resumed, or a staging folder that replaces an
earlier output when complete), its chunks run by an executor and written as they finish."""
from __future__ import annotations

import contextlib
import json
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

from .. import io
from ..errors import InputError, Interrupted
from . import executors, rows
from .chunks import chunk_path, write_chunk
from .spec import Spec


@dataclass
class Target:
    """Where a sweep writes: `work` receives the chunks; for an --overwrite of an earlier
    output it is a staging folder beside `final`, swapped in when every chunk is done."""

    final: Path
    work: Path
    staged: bool
    created: list  # folders this call made (removed again if it fails before any chunk)
    todo: list


def _manifest(spec: Spec) -> dict:
    out = {io.SIGNATURE: io.signature("sweep"), "name": spec.name, "digest": spec.digest,
           "n_points": len(spec.points), "chunk": spec.chunk, "spec": spec.raw, "versions": io.versions()}
    if spec.mesh_sha256 is not None:  # the mesh as run: the path in "spec" is where it was then
        out["mesh_file_sha256"] = spec.mesh_sha256
    return out


def _digest_of(folder: Path) -> str | None:
    try:
        return json.loads((Path(folder) / "spec.json").read_text()).get("digest")
    except (OSError, ValueError, AttributeError):
        return None


def _new_sweep_dir(folder: Path, spec: Spec) -> None:
    io.make_dir(folder)
    io.make_dir(folder / "results")
    io.write_json_atomic(_manifest(spec), folder / "spec.json")


def prepare_out(spec: Spec, out: Path, overwrite: bool) -> Target:
    """Check DIR and decide where the chunks go; a rerun resumes (finished chunks are skipped).

    - DIR missing: it is made, and the chunks go there.
    - DIR a sweep of the same spec, no --overwrite: resume it.
    - DIR an earlier rheobatch output (or empty) with --overwrite: the new sweep runs in the
      staging folder .DIR.overwrite-<digest> beside it, which replaces DIR only when complete,
      so a failing run leaves DIR as it was.  An interrupted one leaves the staging folder,
      and the same command resumes it.
    Anything else is refused before a file is written."""
    res, shown = io.resolve_out(out)
    if res.exists() and not overwrite:
        if io.is_cwd_or_parent(res) and not spec.matches(_digest_of(res)):
            io.check_out_dir(out, overwrite=True)  # names the working folder
        if not res.is_dir() or not (res / "spec.json").exists():
            raise InputError("--out", f"{shown} exists and is not a sweep folder; choose a new folder or --overwrite")
        if not spec.matches(_digest_of(res)):
            raise InputError("--out", f"{shown} holds a sweep of a different spec; choose a new folder or --overwrite")
        work, staged, created = res, False, []
        if not os.access(res / "results", os.W_OK | os.X_OK):
            raise InputError("--out", f"{shown}/results is not writable, so the sweep cannot resume there")
    elif res.exists():
        io.check_out_dir(out, overwrite=True)
        work, staged, created = res.parent / f".{res.name}.overwrite-{spec.digest}", True, []
        if work.exists() and (io.folder_kind(work) != "sweep" or not spec.matches(_digest_of(work))):
            shutil.rmtree(work)  # a staging folder of ours from another spec
        if not work.exists():
            _new_sweep_dir(work, spec)
            created = [work]
    else:
        io.check_out_dir(out, overwrite=False)
        created = []
        p = res.parent
        while not p.exists():
            created.append(p)
            p = p.parent
        res.parent.mkdir(parents=True, exist_ok=True)
        try:
            _new_sweep_dir(res, spec)
        except BaseException:
            shutil.rmtree(res, ignore_errors=True)
            io.remove_empty(created)
            raise
        work, staged = res, False
        created = [res, *created]
    for stale in (work / "results").glob(".chunk-*.tmp"):  # left by a killed run
        stale.unlink()
    todo = [k for k in range(spec.n_chunks) if not chunk_path(work, k).exists()]
    return Target(final=res, work=work, staged=staged, created=created, todo=todo)


def run_sweep(spec: Spec, out: Path, workers: int = 1, executor: str = "local", scheduler: str | None = None,
              overwrite: bool = False, progress=None) -> dict:
    """Simulate and identify every grid point of `spec` into the folder `out`, one Parquet
    chunk at a time (out/results/chunk-NNNNN.parquet; read them with read_results).

    workers: processes (the calling one included); executor "local" or "dask" (scheduler: a
    dask scheduler address); overwrite: replace an earlier rheobatch output in `out` once the
    new one is complete; progress: a tqdm-like object (total, update(n)) or None.  Returns
    {chunks_total, chunks_skipped, chunks_run, points, wall_time_s [s]}.

    An existing `out` of the same spec resumes: finished chunks are skipped.  A failure leaves
    no trace of this call (a fresh folder is removed, a staging folder for overwrite too, and an
    earlier output is untouched); Ctrl-C raises Interrupted and keeps what is finished, and so
    does a worker process that dies (executors.WorkerDied)."""
    tg = prepare_out(spec, out, overwrite)
    todo = tg.todo
    done = spec.n_chunks - len(todo)
    stats = dict(chunks_total=spec.n_chunks, chunks_skipped=done, chunks_run=0, points=len(spec.points))
    t0 = time.perf_counter()
    if progress is not None:  # a fresh tqdm(total=0) is falsy: test for None
        progress.total = spec.n_chunks
        progress.update(done)

    def counted(k):
        stats["chunks_run"] += 1
        if progress is not None:
            progress.update(1)

    def finished(k, df):
        write_chunk(tg.work, k, df)
        counted(k)

    try:
        if executor == "dask":
            executors.run_dask(spec, todo, scheduler, workers, finished)
        elif workers <= 1 or len(todo) <= 1:
            for k in todo:
                finished(k, rows.run_chunk(spec, k))
        else:
            executors.run_local(spec, todo, workers, tg.work, finished, counted)
        if tg.staged:
            io.swap_in(tg.work, tg.final, overwrite=True)
    except KeyboardInterrupt:
        for stale in (tg.work / "results").glob(".chunk-*.tmp"):  # the killed workers' unfinished writes
            with contextlib.suppress(OSError):
                stale.unlink()
        n = len(list((tg.work / "results").glob("chunk-*.parquet")))
        where = (f"{n} of {spec.n_chunks} chunks are in the staging folder {tg.work}, and {tg.final} is untouched: "
                 "rerun the same command (with --overwrite) to resume" if tg.staged else
                 f"{n} of {spec.n_chunks} chunks are in {tg.final}/results: rerun the same command to resume")
        raise Interrupted(f"sweep stopped; {where}") from None
    except executors.WorkerDied:
        raise
    except BaseException:
        if tg.staged:
            shutil.rmtree(tg.work, ignore_errors=True)
        elif tg.created and stats["chunks_run"] == 0 and done == 0:
            shutil.rmtree(tg.created[0], ignore_errors=True)
            io.remove_empty(tg.created[1:])
        raise
    stats["wall_time_s"] = time.perf_counter() - t0
    return stats
