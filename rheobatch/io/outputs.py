"""Outputs that never lose or mix data: the checks before an output place is used or
replaced, one run per output place (io.locks), atomic writes that are on the disk before
they are renamed into place (io.durable), folders built beside their place and swapped in
when complete, and the repair of what a killed run left.

--overwrite replaces only a rheobatch output, and only when it holds nothing but the files its
marker records (io.records); an empty folder or file may be replaced too.  New outputs are
written beside the target and swapped in when complete, with the user's umask.
"""
from __future__ import annotations

import contextlib
import json
import os
import shutil
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import InputError
from . import durable
from .locks import lock_into, locked
from .records import (
    REJECTED,
    SIGNATURE,
    STAGING_MARKER,
    file_record,
    folder_kind,
    foreign_entry,
    holds_nothing,
    leftover_pid,
    read_marker,
    record_files,
    remove_recorded,
    signature,
)

if TYPE_CHECKING:  # pandas is imported where a function needs it: it costs ~0.15 s of start-up,
    import pandas as pd  # and simulate writes its tables with pyarrow alone
    import pyarrow as pa

_token = durable.token


def _check_replaceable_dir(out: Path, shown: Path) -> None:
    if holds_nothing(out):
        return
    if folder_kind(out) is None:
        raise InputError("--out", f"{shown} was not written by rheobatch (no run.json, spec.json or rheobatch.json "
                         "with a rheobatch signature); refusing to replace it: move it or choose another folder")
    foreign = foreign_entry(out)
    if foreign is not None and foreign.startswith(f"results/{REJECTED}/ ("):
        raise InputError("--out", f"{shown} holds {foreign}; refusing to replace it: move results/{REJECTED}/ out "
                         "of it (or delete it) first, or choose another folder")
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
    """(absolute path, the path as the user gave it); a symbolic link is refused, and so is a
    path starting with "~" (a quoted ~ the shell did not expand: rheobatch does not either)."""
    shown = Path(out)
    if str(out).startswith("~"):
        said = (f"{shown} starts with '~', which the shell expands only when it is not quoted; rheobatch does not "
                "expand it")
        try:
            home = shown.expanduser()
        except RuntimeError:  # ~name of no known user
            raise InputError("--out", f"{said}: give the full path of the folder") from None
        if len(shown.parts) == 1:  # ~ or ~name alone: a home folder itself
            raise InputError("--out", f"{said}: give a folder below {home} for one in your home")
        raise InputError("--out", f"{said}: write {home} for the folder in your home")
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


def check_inputs(res: Path, shown: Path, inputs) -> None:
    """--out may not be a command's input, nor a folder holding it: replacing it would
    destroy what the command reads."""
    for inp in inputs:
        inp = Path(inp).resolve()
        if res == inp or res in inp.parents:
            what = "the input" if res == inp else "a folder holding the input"
            raise InputError("--out", f"{shown} is {what} {inp}; writing there would replace what this command "
                             "reads: choose another --out")


def check_out_dir(out: Path, overwrite: bool, inputs=()) -> None:
    """Refuse an output folder that exists (unless overwrite and it holds only what rheobatch
    recorded writing there, or nothing), that is the working folder or one of its parents,
    the command's input or a folder holding it, or that cannot be created.

    Missing parent folders are fine (they are made when the results are written, so a
    failed run leaves nothing behind); the nearest existing ancestor must be a writable folder."""
    res, shown = resolve_out(out)
    if is_cwd_or_parent(res):
        raise InputError("--out", f"{shown} is the working folder or one of its parents; choose a new folder "
                         "below or beside it")
    check_inputs(res, shown, inputs)
    if res.exists():
        if not overwrite:
            raise InputError("--out", f"{shown} exists; choose a new folder or pass --overwrite")
        if not res.is_dir():
            raise InputError("--out", f"{shown} is a file, not a folder")
        _check_replaceable_dir(res, shown)
    _writable_ancestor(res)


def check_out_file(path: Path, overwrite: bool, inputs=()) -> None:
    """The same for a single output file (identify --out): only a file with rheobatch's
    Parquet signature, or an empty one, may be replaced, and never one the command reads (an
    input file, or a file of an input folder: a new file beside them is fine).  Its folder
    must exist."""
    res, shown = resolve_out(path)
    for inp in inputs:
        inp = Path(inp).resolve()
        if res == inp or (res.exists() and inp.is_dir() and inp in res.parents):
            what = "the input" if res == inp else "a file of the input"
            raise InputError("--out", f"{shown} is {what} {inp}; writing there would replace what this command "
                             "reads: choose another --out")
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


def make_dir(path: Path) -> Path:
    """mkdir with the user's umask (tempfile.mkdtemp would make it 0700)."""
    os.mkdir(path, 0o777)
    return path


def make_staging(parent: Path, name: str, shown) -> Path:
    """A new folder .NAME.tmp-PID-HEX in parent, marked as rheobatch's staging folder."""
    try:
        tmp = make_dir(Path(parent) / f".{name}.tmp-{_token()}")
    except OSError as e:  # a folder that passed the checks but the system will not write (/proc, quota)
        raise InputError("--out", f"{shown} cannot be written ({e.strerror or type(e).__name__})") from None
    (tmp / STAGING_MARKER).write_text(json.dumps({"pid": os.getpid(), "target": str(Path(parent) / name)}))
    return tmp


@contextlib.contextmanager
def holding(out):
    """This process's exclusive hold on the output place `out` (io.locks) for the block, with
    the leftovers of killed runs on it repaired or removed first; yields the notes saying what
    was removed (empty for a hold this process already has)."""
    from .locks import holds
    res = Path(os.path.abspath(out))
    first = not holds(res)
    with locked(out):
        yield tidy(res, Path(out)) if first else []


@contextlib.contextmanager
def atomic_dir(out: Path, overwrite: bool = False, inputs=(), read_from: dict | None = None):
    """Yield a new sibling folder of `out`; when the block completes it replaces `out`
    (the previous output is removed only then, and only what rheobatch recorded writing
    there); on error it vanishes with any parent folders it made.  `out` is held for the
    block (io.locks); `inputs` are places the block reads, which `out` may not replace, and
    which must still be the same folders and files when it ends (read_from: their
    identities() from before the block, for a caller that reads them first)."""
    with holding(out):
        check_out_dir(out, overwrite, inputs)
        res, shown = resolve_out(out)
        read_from = identities(inputs) if read_from is None else read_from
        tmp = make_staging(res.parent, res.name, shown)
        try:
            yield tmp
            _unchanged(read_from)
            lock_into(tmp, res)  # the lock goes with the folder into its place
            durable.fsync_tree(tmp)
            swap_in(tmp, res, overwrite)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise


def _identity(path) -> tuple | None:
    try:
        st = os.stat(path)
    except OSError:
        return None
    return st.st_dev, st.st_ino


def identities(paths) -> dict:
    """{path: its (device, inode)}: what atomic_dir checks its inputs against."""
    return {Path(p): _identity(p) for p in paths}


def _unchanged(read_from: dict) -> None:
    """A command's inputs are the same folders and files as when it started: another run's
    --overwrite swaps a whole new folder into the input's place, and an output made from
    both (run.json of one run, forces of the next) would mix two runs."""
    for path, ident in read_from.items():
        if _identity(path) != ident:
            raise InputError("input", f"{path} was replaced by another run while this command read it; nothing "
                             "was written: run the command again")


def swap_in(new: Path, out: Path, overwrite: bool) -> None:
    """Move the complete folder `new` to `out`, replacing a previous rheobatch output: in one
    step where the platform exchanges folders, else by two renames (a kill between them is
    repaired by the next run on `out`: tidy).  The previous output's recorded files are
    deleted; anything else in it is left where it is."""
    out, new = Path(out), Path(new)
    if not durable.TOKEN_RE.search(new.name):  # a swapped-out output must carry a pid in its name
        named = new.with_name(f".{out.name}.tmp-{_token()}")
        os.replace(new, named)
        new = named
    if out.exists():
        check_out_dir(out, overwrite)  # again: it may have changed while the run ran
        if durable.exchange(new, out):
            old = new
        else:
            old = out.with_name(f".{out.name}.old-{_token()}")
            os.replace(out, old)
            try:
                os.replace(new, out)
            except BaseException:
                os.replace(old, out)
                raise
        durable.fsync_dir(out.parent)
        _unstage(out)
        remove_recorded(old)
    else:
        os.replace(new, out)
        durable.fsync_dir(out.parent)
        _unstage(out)


def _unstage(folder: Path) -> None:
    with contextlib.suppress(FileNotFoundError):
        (folder / STAGING_MARKER).unlink()


def tidy(res: Path, shown: Path) -> list[str]:
    """Repair or remove what killed rheobatch runs left on the output place `res`: a swap cut
    between its two renames is completed (the new output is whole) or rolled back; staging
    and swapped-out folders, temp files and unheld locks of runs no longer alive, beside it
    and inside it, are removed.  Returns one note for each."""
    notes = []
    parent = res.parent
    if not parent.is_dir():
        return notes
    mine = [p for p in parent.iterdir() if p.name.startswith(f".{res.name}.") and leftover_pid(p) is not None]
    if not res.exists():
        for old in [p for p in mine if p.name.startswith(f".{res.name}.old-")]:
            pid = durable.pid_of(old.name)
            done = [p for p in mine if p.name.startswith(f".{res.name}.tmp-{pid}-") and read_marker(p) is not None]
            back = done[0] if done else old
            os.replace(back, res)
            _unstage(res)
            mine.remove(back)
            notes.append(f"{'completed' if done else 'rolled back'} the replacement of {shown} that a killed "
                         f"rheobatch run (pid {pid}) left half done")
            break
    if res.is_dir() and not res.is_symlink() and read_marker(res) is not None:
        for root, dirs, files in os.walk(res):
            here = Path(root)
            for name in [*dirs, *files]:
                if leftover_pid(here / name) is not None:
                    mine.append(here / name)
            dirs[:] = [d for d in dirs if (here / d) not in mine and not (here / d).is_symlink()]
    for p in mine:
        pid = leftover_pid(p)
        if pid is None:
            continue
        if p.is_dir():
            remove_recorded(p)
        else:
            with contextlib.suppress(OSError):
                p.unlink()
        if pid and not p.exists():  # unheld locks (pid 0) go without a note
            notes.append(f"removed {p}, left by a killed rheobatch run (pid {pid})")
    return notes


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


def _place(tmp: Path, path: Path, before=None) -> dict:
    """Rename a written temp file into place, on the disk before and after; its record
    (`before(record)` runs after the file is on the disk and before it is renamed)."""
    durable.fsync_file(tmp)
    rec = file_record(tmp)
    if before is not None:
        before(rec)
    os.replace(tmp, path)
    durable.fsync_dir(path.parent)
    return rec


def write_parquet_atomic(df: pd.DataFrame | pa.Table, path: Path, kind: str | None = None,
                         units: dict | None = None, meta: dict | None = None, before_rename=None) -> dict:
    """Write a DataFrame (without its index) or a pyarrow Table beside, then rename; `kind` adds
    the rheobatch signature to the file's metadata, `units` ({column: unit}) a "units" entry,
    `meta` more entries (JSON).  Returns the file's record (bytes, sha256), which is given to
    `before_rename` first."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    path = Path(path)
    tmp = _temp_file(path)
    try:
        table = df if isinstance(df, pa.Table) else pa.Table.from_pandas(df, preserve_index=False)
        if kind is not None or units or meta:
            kv = dict(table.schema.metadata or {})
            if kind is not None:
                kv[SIGNATURE.encode()] = json.dumps(signature(kind)).encode()
            if units:
                kv[b"units"] = json.dumps(units, sort_keys=True).encode()
            for k, v in (meta or {}).items():
                kv[k.encode()] = json.dumps(v, sort_keys=True).encode()
            table = table.replace_schema_metadata(kv)
        pq.write_table(table, tmp)
        return _place(tmp, path, before_rename)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_json_atomic(obj, path: Path) -> None:
    path = Path(path)
    tmp = _temp_file(path)
    try:
        tmp.write_text(json.dumps(obj, indent=2, sort_keys=True, default=str))
        _place(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_marker(folder: Path, kind: str, **info) -> None:
    """rheobatch.json: the signature of a folder without a run.json or spec.json, with the
    files rheobatch wrote in it (written last, so the record is complete)."""
    write_json_atomic({SIGNATURE: signature(kind), **info, "files": record_files(folder)},
                      Path(folder) / "rheobatch.json")
