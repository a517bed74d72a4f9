"""A sweep folder's chunks and the manifest that vouches for them.

DIR/results/chunk-NNNNN.parquet is written atomically (its temp file starts with a dot and is
never read) and records what it is in its Parquet metadata ("rheobatch_chunk": index, spec
digest, point range, rows).  Its record (file, bytes, sha256, rows) is appended to
DIR/manifest.jsonl, one line on the disk, between the temp file reaching the disk and its
rename: every chunk file in place is vouched for, and a kill in between leaves a record
without its file (the chunk is run again; a later record of it wins).  The run that holds
the sweep's lock, and its worker processes, append; one write per line keeps lines whole, and
a line a crash cut short is ignored and closed before the next run appends.  Readers read
only the chunks the manifest vouches for."""
from __future__ import annotations

import json
import os
import re
from pathlib import Path

import pandas as pd

from .. import io

CHUNK_NAME = re.compile(r"chunk-(\d+)\.parquet")
CHUNK_META = "rheobatch_chunk"
REJECTED = io.records.REJECTED  # results/rejected/


def chunk_path(out: Path, k: int) -> Path:
    return Path(out) / "results" / f"chunk-{k:05d}.parquet"


def write_chunk(out: Path, k: int, df: pd.DataFrame, spec) -> dict:
    """Write chunk k atomically with its identity in its metadata, recorded in the manifest
    before its rename; its record."""
    lo, hi = k * spec.chunk, min(len(spec.points), (k + 1) * spec.chunk)
    info = {"index": k, "digest": spec.digest, "points": [lo, hi], "rows": len(df)}
    name = chunk_path(out, k).name
    recorded = {}

    def record(file_rec):
        recorded.update(chunk=k, file=name, **file_rec, rows=len(df))
        append_record(out, recorded)
    io.write_parquet_atomic(df, chunk_path(out, k), kind="sweep-chunk", meta={CHUNK_META: info},
                            before_rename=record)
    return recorded


def append_record(folder: Path, rec: dict) -> None:
    """One manifest line, appended in one write and on the disk."""
    fd = os.open(Path(folder) / io.MANIFEST, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o666)
    try:
        os.write(fd, (json.dumps(rec, sort_keys=True) + "\n").encode())
        if io.durable.fsync_on():
            os.fsync(fd)
    finally:
        os.close(fd)


def close_cut_line(folder: Path) -> None:
    """End a manifest line a crash cut short, so the next record starts a line of its own
    (before a run appends)."""
    path = Path(folder) / io.MANIFEST
    try:
        with open(path, "rb+") as f:
            if f.seek(0, 2) and (f.seek(-1, 2), f.read(1))[1] != b"\n":
                f.write(b"\n")
    except FileNotFoundError:
        pass


def check_chunk(path: Path, k: int, rec: dict | None, digest: str | None, data: bytes | None = None) -> str | None:
    """Why chunk file `path` cannot be trusted as chunk k of the spec `digest` (None: it can):
    it must be the file its manifest record describes (size, sha256) and say in its metadata
    that it is chunk k of that spec."""
    import hashlib

    import pyarrow as pa
    import pyarrow.parquet as pq
    if rec is None:
        return "the manifest does not list it"
    if path.is_symlink():
        return "it is a symbolic link"
    data = path.read_bytes() if data is None else data
    if len(data) != rec.get("bytes"):
        return f"it has {len(data):,} bytes, the manifest says {rec.get('bytes'):,}"
    if rec.get("sha256") and hashlib.sha256(data).hexdigest() != rec["sha256"]:
        return "its sha256 differs from the manifest's"
    try:
        meta = pq.read_schema(pa.BufferReader(data)).metadata or {}
        info = json.loads(meta[CHUNK_META.encode()])
    except Exception as e:  # pyarrow raises many types for a damaged file
        return f"it cannot be read as a chunk ({type(e).__name__})"
    if info.get("index") != k:
        return f"it holds chunk {info.get('index')}'s rows"
    if digest is not None and info.get("digest") != digest:
        return "it belongs to another spec"
    if info.get("rows") != rec.get("rows"):
        return "its row count differs from the manifest's"
    return None


def reject(path: Path) -> Path:
    """Move a chunk file that failed its check to results/rejected/ (never deleted)."""
    folder = path.parent / REJECTED
    if not folder.is_dir():
        io.make_dir(folder)
    dest = folder / path.name
    n = 1
    while dest.exists():
        n += 1
        dest = folder / f"{path.stem}.{n}{path.suffix}"
    os.replace(path, dest)
    return dest


def trusted_chunks(folder: Path, n_chunks: int, digest: str | None = None,
                   read: bool = True) -> tuple[list[tuple], int]:
    """([(k, path, the chunk's bytes)] of the chunks the manifest vouches for, in order; the number
    of other entries of results/, which are not read: a file the manifest does not list, or
    one that fails its check).  read=False checks only names and sizes (no bytes).  A
    folder of rheobatch 0.2 (no manifest) vouches for every chunk-NNNNN.parquet."""
    folder = Path(folder)
    results = folder / "results"
    if not results.is_dir() or results.is_symlink():
        return [], 0
    manifest = io.read_manifest(folder)
    legacy = not (folder / io.MANIFEST).exists()
    good, skipped = [], 0
    for p in sorted(results.iterdir()):
        if p.name.startswith(".") or (p.name == REJECTED and p.is_dir()):
            continue  # temp files of a chunk being written; chunks moved aside
        m = CHUNK_NAME.fullmatch(p.name)
        k = int(m.group(1)) if m else -1
        rec = manifest.get(k)
        if m is None or k >= n_chunks or p.is_symlink() or not p.is_file() or not (legacy or (
                rec is not None and rec.get("file") == p.name and p.stat().st_size == rec.get("bytes"))):
            skipped += 1
            continue
        if not read:
            good.append((k, p, None))
            continue
        data = p.read_bytes()
        if legacy or check_chunk(p, k, rec, digest, data) is None:
            good.append((k, p, data))
        else:
            skipped += 1
    return good, skipped


def _spec_counts(out: Path) -> tuple[int, str | None]:
    try:
        spec = json.loads((Path(out) / "spec.json").read_text())
        return -(-int(spec["n_points"]) // int(spec["chunk"])), spec.get("digest")
    except (OSError, ValueError, KeyError, TypeError, ZeroDivisionError):
        return 10**9, None


def read_results(out: Path) -> pd.DataFrame:
    """Every finished chunk of the sweep in `out` that its manifest vouches for, as one table
    (relative errors err_* as fractions); df.attrs["skipped"] counts the other entries of
    results/ (a stray or damaged file), which are not read."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    n_chunks, digest = _spec_counts(out)
    chunks, skipped = trusted_chunks(Path(out), n_chunks, digest)
    tables = [pq.read_table(pa.BufferReader(data)) for _, _, data in chunks]
    df = pa.concat_tables(tables, promote_options="default").to_pandas() if tables else pd.DataFrame()
    df.attrs["skipped"] = skipped
    return df
