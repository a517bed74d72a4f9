"""Outputs that never lose or mix data: rheobatch's signatures and markers, the checks before
an output place is used or replaced, atomic writes and folder swaps.

What rheobatch wrote carries a signature {"rheobatch": {"kind": ..., "version": ...}}: in
run.json (a simulation), spec.json (a sweep or accuracy study), rheobatch.json (a report or
a VTU export) or the key-value metadata of a single Parquet file (identify --out).
--overwrite replaces only such a target, and only when it holds nothing rheobatch did not
write; an empty folder or file may be replaced too.  New outputs are written beside the
target and swapped in when complete, with the user's umask.
"""
from __future__ import annotations

import contextlib
import fnmatch
import json
import os
import platform
import shutil
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..errors import InputError

if TYPE_CHECKING:  # pandas is imported where a function needs it: it costs ~0.15 s of start-up,
    import pandas as pd  # and simulate writes its tables with pyarrow alone
    import pyarrow as pa

SIGNATURE = "rheobatch"
# marker file of each kind of folder, and the entries rheobatch writes at its top level
FOLDER_KINDS = {
    "simulation": ("run.json", ("forces.parquet", "nodes.parquet", "displacements.parquet", "run.json",
                                "report", "vtu")),
    "sweep": ("spec.json", ("spec.json", "results", "report")),
    "accuracy": ("spec.json", ("spec.json", "results", "pareto.parquet", "report")),
    "report": ("rheobatch.json", ("rheobatch.json", "report.md", "*.png")),
    "vtu": ("rheobatch.json", ("rheobatch.json", "run.pvd", "step_*.vtu")),
}
MARKER_FILES = ("run.json", "spec.json", "rheobatch.json")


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


# ------------------------------------------------------------------ what rheobatch wrote
def folder_kind(folder: Path) -> str | None:
    """The kind named by the folder's rheobatch signature, or None."""
    for name in MARKER_FILES:
        p = Path(folder) / name
        if p.is_file():
            try:
                sig = json.loads(p.read_text()).get(SIGNATURE)
            except (OSError, ValueError, AttributeError):
                continue
            if isinstance(sig, dict) and sig.get("kind") in FOLDER_KINDS:
                return sig["kind"]
    return None


# What the subfolders of rheobatch's folders may hold: a folder of its own kind (the report
# and VTU folders carry their own marker) or files of these names.  Replacing a run folder
# replaces its subfolders too, so a file a user added inside them must stop it as well.
NESTED = {"report": "report", "vtu": "vtu", "results": ("chunk-*.parquet", ".chunk-*.tmp", "accuracy.parquet")}


def _foreign_entry(folder: Path, kind: str, prefix: str = "") -> str | None:
    """The first entry (as a path below folder) that a folder of this kind would not hold."""
    allowed = FOLDER_KINDS[kind][1]
    for entry in sorted(os.listdir(folder)):
        name = prefix + entry
        if not any(fnmatch.fnmatchcase(entry, pat) for pat in allowed):
            return name
        path = os.path.join(folder, entry)
        if not os.path.isdir(path) or os.path.islink(path):
            continue
        rule = NESTED.get(entry)
        if isinstance(rule, str):  # a report or VTU folder: ours only with its marker
            if os.listdir(path) and folder_kind(Path(path)) != rule:
                return name + "/ (no rheobatch marker)"
            inner = _foreign_entry(Path(path), rule, name + "/")
            if inner is not None:
                return inner
        elif isinstance(rule, tuple):
            for sub in sorted(os.listdir(path)):
                if not any(fnmatch.fnmatchcase(sub, pat) for pat in rule) or os.path.isdir(os.path.join(path, sub)):
                    return f"{name}/{sub}"
        else:  # a name rheobatch writes as a file
            return name
    return None


def _check_replaceable_dir(out: Path, shown: Path) -> None:
    if not any(out.iterdir()):
        return
    kind = folder_kind(out)
    if kind is None:
        raise InputError("--out", f"{shown} was not written by rheobatch (no run.json, spec.json or rheobatch.json "
                         "with a rheobatch signature); refusing to replace it: move it or choose another folder")
    foreign = _foreign_entry(out, kind)
    if foreign is not None:
        raise InputError("--out", f"{shown} holds {foreign}, which rheobatch did not write; refusing to replace it: "
                         "move that file or choose another folder")
    for root, dirs, _ in os.walk(out):
        for d in [root, *(os.path.join(root, x) for x in dirs)]:
            if not os.access(d, os.W_OK | os.X_OK):
                raise InputError("--out", f"{d} is not writable, so {shown} cannot be replaced")


def parquet_signature(path: Path) -> dict | None:
    import pyarrow.parquet as pq
    try:
        meta = pq.read_schema(path).metadata or {}
        sig = json.loads(meta.get(SIGNATURE.encode(), b"null"))
    except Exception:  # not a Parquet file, or damaged: not ours
        return None
    return sig if isinstance(sig, dict) else None


def is_cwd_or_parent(out: Path) -> bool:
    cwd = Path.cwd().resolve()
    return out == cwd or out in cwd.parents


def resolve_out(out) -> tuple[Path, Path]:
    """(absolute path, the path as the user gave it); a symbolic link is refused."""
    shown = Path(out)
    if shown.is_symlink():
        raise InputError("--out", f"{shown} is a symbolic link; give the folder it points to")
    return shown.resolve(), shown


def _writable_ancestor(path: Path) -> None:
    anc = path.parent
    while not anc.exists():
        anc = anc.parent
    if not anc.is_dir():
        raise InputError("--out", f"{anc} is a file, not a folder")
    if not os.access(anc, os.W_OK | os.X_OK):
        raise InputError("--out", f"folder {anc} is not writable; choose another --out")


def check_out_dir(out: Path, overwrite: bool) -> None:
    """Refuse an output folder that exists (unless overwrite and it is rheobatch's or empty),
    that is the working folder or one of its parents, or that cannot be created.

    Missing parent folders are fine (they are made when the results are written, so a
    failed run leaves nothing behind); the nearest existing ancestor must be a writable folder."""
    res, shown = resolve_out(out)
    if is_cwd_or_parent(res):
        raise InputError("--out", f"{shown} is the working folder or one of its parents; choose a new folder "
                         "below or beside it")
    if res.exists():
        if not overwrite:
            raise InputError("--out", f"{shown} exists; choose a new folder or pass --overwrite")
        if not res.is_dir():
            raise InputError("--out", f"{shown} is a file, not a folder")
        _check_replaceable_dir(res, shown)
    _writable_ancestor(res)


def check_out_file(path: Path, overwrite: bool) -> None:
    """The same for a single output file (identify --out): only a file with rheobatch's
    Parquet signature, or an empty one, may be replaced.  Its folder must exist."""
    res, shown = resolve_out(path)
    if res.is_dir():
        raise InputError("--out", f"{shown} is a folder; give a file name (est.parquet)")
    if res.exists():
        if not overwrite:
            raise InputError("--out", f"{shown} exists; choose a new file or pass --overwrite")
        if res.stat().st_size > 0 and parquet_signature(res) is None:
            raise InputError("--out", f"{shown} was not written by rheobatch (no rheobatch signature in its Parquet "
                             "metadata); refusing to replace it: choose another file")
    if not res.parent.is_dir():
        raise InputError("--out", f"folder {res.parent} does not exist")
    if not os.access(res.parent, os.W_OK | os.X_OK):
        raise InputError("--out", f"folder {res.parent} is not writable; choose another --out")


def _token() -> str:
    return f"{os.getpid()}-{os.urandom(4).hex()}"  # secrets.token_hex(4), without importing secrets/hmac


def make_dir(path: Path) -> Path:
    """mkdir with the user's umask (tempfile.mkdtemp would make it 0700)."""
    os.mkdir(path, 0o777)
    return path


@contextlib.contextmanager
def atomic_dir(out: Path, overwrite: bool = False):
    """Yield a new sibling folder of `out`; when the block completes it replaces `out`
    (the previous output is removed only then); on error it vanishes with any parent
    folders it made."""
    check_out_dir(out, overwrite)
    res, shown = resolve_out(out)
    parent = res.parent
    made = []
    p = parent
    while not p.exists():
        made.append(p)
        p = p.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        tmp = make_dir(parent / f".{res.name}.tmp-{_token()}")
    except OSError as e:  # a folder that passed the checks but the system will not write (/proc, quota)
        remove_empty(made)
        raise InputError("--out", f"{shown} cannot be written ({e.strerror or type(e).__name__})") from None
    except BaseException:
        remove_empty(made)
        raise
    try:
        yield tmp
        swap_in(tmp, res, overwrite)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        remove_empty(made)
        raise


def swap_in(new: Path, out: Path, overwrite: bool) -> None:
    """Move the complete folder `new` to `out`, replacing a previous rheobatch output."""
    out = Path(out)
    if out.exists():
        check_out_dir(out, overwrite)  # again: it may have changed while the run ran
        trash = out.with_name(f".{out.name}.old-{_token()}")
        os.replace(out, trash)
        try:
            os.replace(new, out)
        except BaseException:
            os.replace(trash, out)
            raise
        shutil.rmtree(trash, ignore_errors=True)
    else:
        os.replace(new, out)


def remove_empty(folders):
    """Remove the folders given, innermost first, where they are empty."""
    for f in folders:  # innermost first
        with contextlib.suppress(OSError):
            f.rmdir()


def _temp_file(path: Path) -> Path:
    """A new empty file beside `path`, created with the user's umask (mkstemp makes 0600)."""
    tmp = path.with_name(f".{path.name}.{_token()}.tmp")
    try:
        os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
    except OSError as e:
        raise InputError("--out", f"{path} cannot be written ({e.strerror or type(e).__name__})") from None
    return tmp


def write_parquet_atomic(df: pd.DataFrame | pa.Table, path: Path, kind: str | None = None,
                         units: dict | None = None) -> None:
    """Write a DataFrame (without its index) or a pyarrow Table beside, then rename; `kind` adds
    the rheobatch signature to the file's metadata, `units` ({column: unit}) a "units" entry."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    path = Path(path)
    tmp = _temp_file(path)
    try:
        table = df if isinstance(df, pa.Table) else pa.Table.from_pandas(df, preserve_index=False)
        if kind is not None or units:
            meta = dict(table.schema.metadata or {})
            if kind is not None:
                meta[SIGNATURE.encode()] = json.dumps(signature(kind)).encode()
            if units:
                meta[b"units"] = json.dumps(units, sort_keys=True).encode()
            table = table.replace_schema_metadata(meta)
        pq.write_table(table, tmp)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_json_atomic(obj, path: Path) -> None:
    path = Path(path)
    tmp = _temp_file(path)
    try:
        tmp.write_text(json.dumps(obj, indent=2, sort_keys=True, default=str))
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_marker(folder: Path, kind: str, **info) -> None:
    """rheobatch.json: the signature of a folder without a run.json or spec.json."""
    write_json_atomic({SIGNATURE: signature(kind), **info}, Path(folder) / "rheobatch.json")


