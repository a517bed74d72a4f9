"""A sweep's run: its output folder held (one run per folder) and prepared (new, resumed after
its chunks are checked, or a staging folder that replaces an earlier output when complete),
its chunks run by an executor and recorded in the manifest as they finish."""
from __future__ import annotations

import contextlib
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

from .. import io
from ..errors import InputError, Interrupted
from . import executors, rows
from .chunks import (
    CHUNK_NAME,
    append_record,
    check_chunk,
    close_cut_line,
    reject,
    trusted_chunks,
    write_chunk,
)
from .spec import RESULTS_FORMAT, Spec


@dataclass
class Target:
    """Where a sweep writes: `work` receives the chunks; for an --overwrite of an earlier
    output it is a staging folder beside `final`, swapped in when every chunk is done."""

    final: Path
    work: Path
    staged: bool
    created: bool  # this call made `work` (removed again if it fails before writing a chunk)
    todo: list
    notes: list = field(default_factory=list)


def _manifest(spec: Spec) -> dict:
    out = {io.SIGNATURE: io.signature("sweep"), "name": spec.name, "digest": spec.digest,
           "n_points": len(spec.points), "chunk": spec.chunk, "spec": spec.raw, "resolved": spec.record,
           "results_format": RESULTS_FORMAT, "versions": io.versions(), io.RECORD_KEY: {}}
    if spec.mesh_sha256 is not None:  # the mesh as run: the path in "spec" is where it was then
        out["mesh_file_sha256"] = spec.mesh_sha256
    return out


def _meta_of(folder: Path) -> dict:
    try:
        meta = json.loads((Path(folder) / "spec.json").read_text())
    except (OSError, ValueError):
        return {}
    return meta if isinstance(meta, dict) else {}


def _new_sweep_dir(folder: Path, spec: Spec, shown) -> None:
    """Make the sweep folder whole in one step: built (spec.json, an empty manifest,
    results/, its lock) as a staging folder beside, then renamed into place, so a kill leaves
    either no folder or one that resumes."""
    tmp = io.make_staging(folder.parent, folder.name, shown)
    try:
        io.make_dir(tmp / "results")
        io.write_json_atomic(_manifest(spec), tmp / "spec.json")
        (tmp / io.MANIFEST).touch()
        io.locks.lock_into(tmp, folder)
        io.fsync_tree(tmp)
        try:
            os.rename(tmp, folder)
        except OSError:  # made by someone else meanwhile: theirs, not ours to touch
            raise InputError("--out", f"{shown} appeared while this sweep was preparing it; choose a new folder") \
                from None
        io.fsync_dir(folder.parent)
        (folder / io.STAGING_MARKER).unlink()
    except BaseException:
        io.remove_recorded(tmp)
        raise


def _different(shown, diff: list | None) -> InputError:
    if not diff:
        return InputError("--out", f"{shown} holds a sweep of a different spec; choose a new folder or --overwrite")
    more = f" and {len(diff) - 4} more" if len(diff) > 4 else ""
    return InputError("--out", f"{shown} holds a sweep of a different spec (it differs in {', '.join(diff[:4])}"
                      f"{more}); choose a new folder or --overwrite")


def prepare_out(spec: Spec, out: Path, overwrite: bool) -> Target:
    """Check DIR and decide where the chunks go; a rerun resumes (finished chunks are skipped).
    The caller holds DIR (io.holding).

    - DIR missing: it is made, and the chunks go there.
    - DIR a sweep of the same spec, no --overwrite: resume it; its chunks are checked first.
    - DIR an earlier rheobatch output (or empty) with --overwrite: the new sweep runs in the
      staging folder .DIR.overwrite-<digest> beside it, which replaces DIR only when complete,
      so a failing run leaves DIR as it was.  An interrupted one leaves the staging folder,
      and the same command resumes it.
    Anything else is refused before a file is written."""
    res, shown = io.resolve_out(out)
    if res.exists() and not overwrite:
        meta = _meta_of(res)
        if io.is_cwd_or_parent(res) and spec.differences(meta) != []:
            io.check_out_dir(out, overwrite=True)  # names the working folder
        if not res.is_dir() or not (res / "spec.json").exists():
            raise InputError("--out", f"{shown} exists and is not a sweep folder; choose a new folder or --overwrite")
        diff = spec.differences(meta)
        if diff != []:
            raise _different(shown, diff)
        if (res / "results").is_symlink():
            raise InputError("--out", f"{shown}/results is a symbolic link, which rheobatch never follows; make it "
                             "a folder to resume there")
        if not os.access(res / "results", os.W_OK | os.X_OK):
            raise InputError("--out", f"{shown}/results is not writable, so the sweep cannot resume there")
        tg = Target(final=res, work=res, staged=False, created=False, todo=[])
    elif res.exists():
        io.check_out_dir(out, overwrite=True)
        work = res.parent / f".{res.name}.overwrite-{spec.digest}"
        created = False
        if work.is_symlink() or (work.exists() and (io.folder_kind(work) != "sweep" or io.foreign_entry(work))):
            raise InputError("--out", f"{work} is in the way of this sweep's staging folder and is not a sweep "
                             "rheobatch wrote; move it")
        if work.exists() and spec.differences(_meta_of(work)) != []:
            io.remove_recorded(work)  # a staging folder of ours from another spec
        if not work.exists():
            _new_sweep_dir(work, spec, work)
            created = True
        tg = Target(final=res, work=work, staged=True, created=created, todo=[])
    else:
        io.check_out_dir(out, overwrite=False)
        _new_sweep_dir(res, spec, shown)
        tg = Target(final=res, work=res, staged=False, created=True, todo=[])
    tg.todo, tg.notes = _verified_todo(spec, tg.work)
    return tg


def _verified_todo(spec: Spec, work: Path) -> tuple[list[int], list[str]]:
    """The chunks still to run: those without a file the manifest vouches for.  A chunk file
    that fails its check (damaged, copied over another, of another spec, not listed) is moved
    to results/rejected/ and run again; temp files of killed runs are removed."""
    results = work / "results"
    notes = []
    for p in results.iterdir():
        if io.records.leftover_pid(p) is not None:
            p.unlink()
    close_cut_line(work)
    manifest = io.read_manifest(work)
    if not (work / io.MANIFEST).exists():  # rheobatch 0.2 kept no manifest: its chunks are adopted
        manifest = _adopt(work, spec)
    ok = set()
    for p in sorted(results.iterdir()):
        m = CHUNK_NAME.fullmatch(p.name)
        if m is None:
            continue  # not a chunk's name: not ours to move, and never read
        k = int(m.group(1))
        why = check_chunk(p, k, manifest.get(k), spec.digest) if k < spec.n_chunks else "the spec has no such chunk"
        if why is None:
            ok.add(k)
            continue
        dest = reject(p)
        notes.append(f"{p} failed its check ({why}); moved to {dest.relative_to(work)}" +
                     ("" if k >= spec.n_chunks else " and run again"))
    return [k for k in range(spec.n_chunks) if k not in ok], notes


def _adopt(work: Path, spec: Spec) -> dict:
    """Manifest records for the chunks of a sweep folder rheobatch 0.2 wrote (no manifest, no
    chunk metadata): each chunk whose file reads as Parquet with the sweep-chunk signature."""
    import pyarrow.parquet as pq
    (work / io.MANIFEST).touch()
    out = {}
    for p in sorted((work / "results").iterdir()):
        m = CHUNK_NAME.fullmatch(p.name)
        if m is None or p.is_symlink() or io.parquet_signature(p) is None:
            continue
        try:
            rows_ = pq.read_metadata(p).num_rows
        except Exception:  # damaged: it is rejected by the check
            continue
        k = int(m.group(1))
        rec = {"chunk": k, "file": p.name, **io.file_record(p), "rows": rows_, "adopted": True}
        append_record(work, rec)
        out[k] = rec
    return out


def run_sweep(spec: Spec, out: Path, workers: int = 1, executor: str = "local", scheduler: str | None = None,
              overwrite: bool = False, progress=None, dask_wait: float = 60.0) -> dict:
    """Simulate and identify every grid point of `spec` into the folder `out`, one Parquet
    chunk at a time (out/results/chunk-NNNNN.parquet; read them with read_results).

    workers: processes (the calling one included); executor "local" or "dask" (scheduler: a
    dask scheduler address; dask_wait [s]: how long to wait for it, or for a worker);
    overwrite: replace an earlier rheobatch output in `out` once the new one is complete;
    progress: a tqdm-like object (total, update(n)) or None.  Returns {chunks_total,
    chunks_skipped, chunks_run, points, wall_time_s [s], notes (what was repaired, removed or
    moved aside, one line each)}.

    `out` is held for the whole run: a second run on it is refused.  An existing `out` of the
    same spec resumes: finished chunks are checked and skipped.  A failure leaves no trace of
    this call (a folder it made is removed while it holds no chunk, a staging folder for
    overwrite too, and an earlier output is untouched); Ctrl-C raises Interrupted and keeps
    what is finished, and so does a worker process that dies (executors.WorkerDied)."""
    with io.holding(out) as notes:
        tg = prepare_out(spec, out, overwrite)
        stats = _run(spec, tg, workers, executor, scheduler, progress, dask_wait)
        stats["notes"] = [*notes, *tg.notes]
    return stats


def _run(spec: Spec, tg: Target, workers, executor, scheduler, progress, dask_wait) -> dict:
    todo = tg.todo
    done = spec.n_chunks - len(todo)
    stats = dict(chunks_total=spec.n_chunks, chunks_skipped=done, chunks_run=0, points=len(spec.points))
    t0 = time.perf_counter()
    if progress is not None:  # a fresh tqdm(total=0) is falsy: test for None
        progress.total = spec.n_chunks
        progress.update(done)

    def recorded(k, rec):  # the chunk and its manifest record are written
        stats["chunks_run"] += 1
        if progress is not None:
            progress.update(1)

    def finished(k, df):
        recorded(k, write_chunk(tg.work, k, df, spec))

    try:
        if executor == "dask":
            executors.run_dask(spec, todo, scheduler, workers, finished, dask_wait)
        elif workers <= 1 or len(todo) <= 1:
            for k in todo:
                finished(k, rows.run_chunk(spec, k))
        else:
            executors.run_local(spec, todo, workers, tg.work, finished, recorded)
        if tg.staged:
            io.swap_in(tg.work, tg.final, overwrite=True)
    except KeyboardInterrupt:
        _drop_unfinished(tg.work)
        n = len(trusted_chunks(tg.work, spec.n_chunks, read=False)[0])
        where = (f"{n} of {spec.n_chunks} chunks are in the staging folder {tg.work}, and {tg.final} is untouched: "
                 "rerun the same command (with --overwrite) to resume" if tg.staged else
                 f"{n} of {spec.n_chunks} chunks are in {tg.final}/results: rerun the same command to resume")
        raise Interrupted(f"sweep stopped; {where}") from None
    except executors.WorkerDied:
        _drop_unfinished(tg.work)
        raise
    except BaseException:
        if tg.staged or (tg.created and _holds_no_chunk(tg.work)):
            io.remove_recorded(tg.work)
        raise
    stats["wall_time_s"] = time.perf_counter() - t0
    return stats


def _holds_no_chunk(work: Path) -> bool:
    """Nothing in `work` but what making it wrote: a folder another process filled is kept."""
    return not io.read_manifest(work) and not any(
        p.name != io.STAGING_MARKER and io.records.leftover_pid(p) is None for p in (work / "results").iterdir())


def _drop_unfinished(work: Path) -> None:
    """The unfinished chunk writes of this process and its killed workers (temp files of
    processes that are gone); another live run's temp file is not touched."""
    for p in (work / "results").iterdir():
        pid = io.durable.pid_of(p.name) if p.name.startswith(".chunk-") else None
        if pid is not None and (pid == os.getpid() or not io.alive(pid)):
            with contextlib.suppress(OSError):
                p.unlink()
