"""What rheobatch wrote: signatures, the markers of its folders and the files each marker
records, the check that a folder holds nothing else (so --overwrite deletes only those
files), and the leftovers of killed runs.

A marker (run.json, spec.json or rheobatch.json) carries {"rheobatch": {"kind", "version"}} and
"files": {path below the folder: {"bytes": size, "sha256": hash (files up to 64 MiB)}}.  A
sweep's chunks are recorded in its manifest.jsonl instead (one line per chunk, appended as
each is written).  A folder inside an output that carries its own marker (report/, vtu/) is
checked by its own record.  Markers without "files" (rheobatch 0.2) are checked by the names
that version wrote."""
from __future__ import annotations

import contextlib
import fnmatch
import hashlib
import json
import os
import platform
import re
import sys
from pathlib import Path

import numpy as np

from . import durable
from .locks import LOCK_NAME, is_stale_lock

SIGNATURE = "rheobatch"
RECORD_KEY = "files"
MANIFEST = "manifest.jsonl"
REJECTED = "rejected"  # results/rejected/: chunks a resume set aside (sweep.chunks.reject)
STAGING_MARKER = ".rheobatch-staging"  # {"pid", "target"}: in a folder rheobatch is building
HASH_MAX_BYTES = 64 << 20
# marker file of each kind of folder, and the entries rheobatch 0.2 wrote at its top level
FOLDER_KINDS = {
    "simulation": ("run.json", ("forces.parquet", "nodes.parquet", "displacements.parquet", "run.json",
                                "report", "vtu")),
    "sweep": ("spec.json", ("spec.json", "results", "report", MANIFEST)),
    "accuracy": ("spec.json", ("spec.json", "results", "pareto.parquet", "report")),
    "report": ("rheobatch.json", ("rheobatch.json", "report.md", "*.png")),
    "vtu": ("rheobatch.json", ("rheobatch.json", "run.pvd", "step_*.vtu")),
}
MARKER_FILES = ("run.json", "spec.json", "rheobatch.json")
# what the subfolders of a rheobatch 0.2 folder could hold
NESTED = {"report": "report", "vtu": "vtu", "results": ("chunk-*.parquet", ".chunk-*.tmp", "accuracy.parquet")}
# temp names: staging folders .X.tmp-PID-HEX, swapped-out folders .X.old-PID-HEX, files .X.PID-HEX.tmp
_TEMP_DIR = re.compile(rf"\.(?P<target>.+)\.(?:tmp|old)-{durable.TOKEN}")
_TEMP_FILE = re.compile(rf"\.(?P<target>.+)\.{durable.TOKEN}\.tmp")
_LOCK_FILE = re.compile(r"\.(?P<target>.+)\.lock")


def _version(name: str) -> str | None:
    """A package's version without importing it: the imported module's own __version__ when
    the run has imported it anyway, else the installed distribution's metadata."""
    v = getattr(sys.modules.get(name), "__version__", None)
    if v is not None:
        return str(v)
    from importlib import metadata
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def versions() -> dict:
    from .. import __version__
    return dict(rheobatch=__version__, python=platform.python_version(), numpy=np.__version__,
                **{k: _version(k) for k in ("scipy", "numba", "pandas", "pyarrow")})


def signature(kind: str) -> dict:
    from .. import __version__
    return {"kind": kind, "version": __version__}


def read_marker(folder: Path) -> tuple[str, dict] | None:
    """(marker file name, its contents) of a folder with a rheobatch signature, or None."""
    for name in MARKER_FILES:
        p = Path(folder) / name
        if p.is_file() and not p.is_symlink():
            try:
                meta = json.loads(p.read_text())
            except (OSError, ValueError):
                continue
            sig = meta.get(SIGNATURE) if isinstance(meta, dict) else None
            if isinstance(sig, dict) and sig.get("kind") in FOLDER_KINDS:
                return name, meta
    return None


def folder_kind(folder: Path) -> str | None:
    """The kind named by the folder's rheobatch signature, or None."""
    found = read_marker(folder)
    return found[1][SIGNATURE]["kind"] if found else None


# ------------------------------------------------------------------ records
def file_record(path) -> dict:
    size = os.path.getsize(path)
    rec = {"bytes": size}
    if size <= HASH_MAX_BYTES:
        rec["sha256"] = sha256_of(path)
    return rec


def sha256_of(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def record_files(folder: Path) -> dict:
    """{path below folder: record} of the files rheobatch wrote in `folder`: every regular
    file but markers, locks and staging markers, not descending into a subfolder that is an
    output of its own (it has a marker) or a sweep's results (its manifest records them)."""
    folder = Path(folder)
    out = {}
    for root, dirs, files in os.walk(folder):
        here = Path(root)
        dirs[:] = sorted(d for d in dirs if not (here / d).is_symlink() and read_marker(here / d) is None)
        for f in sorted(files):
            p = here / f
            rel = p.relative_to(folder).as_posix()
            if f in (LOCK_NAME, STAGING_MARKER) or (here == folder and f in MARKER_FILES) or p.is_symlink():
                continue
            out[rel] = file_record(p)
    return out


# ------------------------------------------------------------------ leftovers of killed runs
def leftover_pid(path: Path) -> int | None:
    """The pid of the killed rheobatch run that left `path` (a staging or swapped-out folder
    with a marker, a temp file, a lock nobody holds), or None when it is not such a leftover."""
    name = path.name
    if path.is_symlink():
        return None
    if name == LOCK_NAME or _LOCK_FILE.fullmatch(name):
        return 0 if path.is_file() and is_stale_lock(path) else None
    m = _TEMP_DIR.fullmatch(name) if path.is_dir() else _TEMP_FILE.fullmatch(name)
    if m is None:
        return None
    pid = int(m.group("pid"))
    if durable.alive(pid):
        return None
    if path.is_dir() and read_marker(path) is None and not (path / STAGING_MARKER).is_file():
        return None  # not demonstrably rheobatch's
    return pid


# ------------------------------------------------------------------ what a folder holds
def foreign_entry(folder: Path, prefix: str = "") -> str | None:
    """The first entry below a rheobatch folder that its marker does not record, as a path
    below folder (with why, for a link or a changed file), or None when it holds only what
    rheobatch wrote there (and leftovers of its killed runs)."""
    found = read_marker(folder)
    if found is None:
        return None
    name, meta = found
    files = meta.get(RECORD_KEY)
    kind = meta[SIGNATURE]["kind"]
    if not isinstance(files, dict):
        return _legacy_foreign_entry(Path(folder), kind, prefix)
    known = {name} | ({MANIFEST} if kind == "sweep" else set())
    dirs = {p for rel in files for p in _parents(rel)}
    return _walk(Path(folder), Path(folder), files, dirs, known, kind, prefix)


def _parents(rel: str):
    parts = rel.split("/")[:-1]
    return ["/".join(parts[: i + 1]) for i in range(len(parts))]


def _walk(folder: Path, base: Path, files: dict, dirs: set, known: set, kind: str, prefix: str) -> str | None:
    for entry in sorted(os.listdir(folder)):
        path = folder / entry
        rel = path.relative_to(base).as_posix()
        shown = prefix + rel
        if path.is_symlink():
            return f"{shown} (a symbolic link: rheobatch never follows or removes one)"
        if (folder == base and entry in known) or entry in (LOCK_NAME, STAGING_MARKER) or \
                leftover_pid(path) is not None:
            continue
        if path.is_dir():
            if rel in dirs:
                inner = _walk(path, base, files, dirs, known, kind, prefix)
            elif kind == "sweep" and rel == "results":
                inner = _results_entry(path, base, prefix)
            elif read_marker(path) is not None:
                inner = foreign_entry(path, shown + "/")
            elif not os.listdir(path):
                continue  # an empty folder holds nothing to lose
            else:
                return f"{shown}/ (no rheobatch marker)"
            if inner is not None:
                return inner
            continue
        rec = files.get(rel)
        if rec is None:
            return shown
        if os.path.getsize(path) != rec.get("bytes"):
            return f"{shown} (changed since rheobatch wrote it: {os.path.getsize(path):,} bytes, not {rec['bytes']:,})"
    return None


def _results_entry(results: Path, base: Path, prefix: str) -> str | None:
    """A sweep's results/: only chunks its manifest lists, at their recorded size."""
    listed = {rec["file"]: rec for rec in read_manifest(base).values()}
    for entry in sorted(os.listdir(results)):
        path = results / entry
        shown = f"{prefix}results/{entry}"
        if path.is_symlink():
            return f"{shown} (a symbolic link: rheobatch never follows or removes one)"
        if leftover_pid(path) is not None:
            continue
        if entry == REJECTED and path.is_dir():
            held = sorted(os.listdir(path))
            if not held:
                continue  # an empty folder holds nothing to lose
            return (f"{shown}/ ({len(held)} chunk file{'s' * (len(held) > 1)} a resume set aside because "
                    f"{'they' if len(held) > 1 else 'it'} failed the check; rheobatch never deletes them)")
        rec = listed.get(entry)
        if rec is None or path.is_dir():
            return shown + ("/" if path.is_dir() else "")
        if os.path.getsize(path) != rec["bytes"]:
            return f"{shown} (changed since rheobatch wrote it: {os.path.getsize(path):,} bytes, not {rec['bytes']:,})"
    return None


def read_manifest(folder: Path) -> dict[int, dict]:
    """{chunk index: its record} from a sweep folder's manifest.jsonl (the last line for each
    chunk wins; a line a crash cut short is ignored)."""
    out = {}
    try:
        text = (Path(folder) / MANIFEST).read_text()
    except OSError:
        return out
    for line in text.splitlines():
        try:
            rec = json.loads(line)
            out[int(rec["chunk"])] = rec
        except (ValueError, KeyError, TypeError):
            continue
    return out


def _legacy_foreign_entry(folder: Path, kind: str, prefix: str = "") -> str | None:
    """The first entry that a folder of this kind, as rheobatch 0.2 wrote it, would not hold."""
    allowed = FOLDER_KINDS[kind][1]
    for entry in sorted(os.listdir(folder)):
        name = prefix + entry
        path = os.path.join(folder, entry)
        if os.path.islink(path):
            return f"{name} (a symbolic link: rheobatch never follows or removes one)"
        if entry in (LOCK_NAME, STAGING_MARKER) or leftover_pid(Path(path)) is not None:
            continue
        if not any(fnmatch.fnmatchcase(entry, pat) for pat in allowed):
            return name
        if not os.path.isdir(path):
            continue
        rule = NESTED.get(entry)
        if isinstance(rule, str):  # a report or VTU folder: ours only with its marker
            if os.listdir(path) and folder_kind(Path(path)) != rule:
                return name + "/ (no rheobatch marker)"
            inner = foreign_entry(Path(path), name + "/") if os.listdir(path) else None
            if inner is not None:
                return inner
        elif isinstance(rule, tuple):
            for sub in sorted(os.listdir(path)):
                if not any(fnmatch.fnmatchcase(sub, pat) for pat in rule) or os.path.isdir(os.path.join(path, sub)):
                    return f"{name}/{sub}"
        else:  # a name rheobatch writes as a file
            return name
    return None


def holds_nothing(folder: Path) -> bool:
    """A folder that holds nothing of anyone's: only locks, staging markers and leftovers."""
    return all(p.name in (LOCK_NAME, STAGING_MARKER) or leftover_pid(p) is not None for p in Path(folder).iterdir()
               if not p.is_symlink()) and not any(p.is_symlink() for p in Path(folder).iterdir())


def remove_recorded(folder: Path) -> bool:
    """Delete what rheobatch wrote in `folder` (an output swapped out of its place, or the
    staging folder of a killed run): everything, when the folder holds only what its marker
    records (or it is a staging folder, all of it rheobatch's), never a symbolic link; the
    folder itself when it is then empty.  True when the folder is gone."""
    folder = Path(folder)
    if folder.is_symlink() or not folder.is_dir():
        return False
    staging = (folder / STAGING_MARKER).is_file()
    if staging or holds_nothing(folder) or (read_marker(folder) is not None and foreign_entry(folder) is None):
        for root, dirs, files in os.walk(folder, topdown=False):
            for f in files:
                p = Path(root) / f
                if not p.is_symlink():
                    with contextlib.suppress(OSError):
                        p.unlink()
            for d in dirs:
                if not (Path(root) / d).is_symlink():
                    with contextlib.suppress(OSError):
                        (Path(root) / d).rmdir()
    with contextlib.suppress(OSError):
        folder.rmdir()
    return not folder.exists()
