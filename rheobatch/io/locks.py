"""One rheobatch run per output place: an exclusive flock held for the whole run.

The lock file is inside the output folder when it exists (DIR/.rheobatch.lock), and beside it
(.DIR.lock in its parent) while it does not; a folder rheobatch creates is made with its lock
inside and renamed into place, so a second run finds it locked either way.  A second run is
refused at once ("DIR is in use by another rheobatch run (pid N)").  Lock files are removed
when the run ends; one left by a killed run holds no lock and is removed by the next run.
Locks are held per process and nest: a command that locks its output and then calls a
library function that locks the same place holds one lock."""
from __future__ import annotations

import contextlib
import os
from pathlib import Path

from ..errors import InputError

LOCK_NAME = ".rheobatch.lock"
_HELD: dict[str, list] = {}  # resolved output path -> [[fd, lock path], ...]


def lock_file_of(res: Path) -> Path:
    """Where the lock of the output place `res` (absolute) lives now."""
    if res.is_dir() and not res.is_symlink():
        return res / LOCK_NAME
    return res.parent / f".{res.name}.lock"


def holds(res: Path) -> bool:
    return str(res) in _HELD


def _acquire(lock: Path, shown) -> int | None:
    """An fd holding lock's flock; None where no lock file can be made (a read-only place:
    nothing can be written there either, and the output checks say why)."""
    import fcntl
    while True:
        try:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o666)
        except OSError:
            return None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            try:
                pid = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
            finally:
                os.close(fd)
            raise InputError("--out", f"{shown} is in use by another rheobatch run (pid {pid})") from None
        # its last holder may have removed the file between our open and our lock: then the
        # lock is on a file nobody else will see; take the one at the path now
        try:
            same = os.stat(lock).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            os.ftruncate(fd, 0)
            os.pwrite(fd, str(os.getpid()).encode(), 0)
            return fd
        os.close(fd)


def _release(fd: int, lock: Path) -> None:
    with contextlib.suppress(OSError):
        if os.stat(lock).st_ino == os.fstat(fd).st_ino:
            os.unlink(lock)
    os.close(fd)


@contextlib.contextmanager
def locked(out):
    """Hold the output place `out` for this block.  Missing parent folders are made for the
    lock beside a new folder, and removed again at the end where they are still empty."""
    shown = Path(out)
    res = Path(os.path.abspath(shown))
    key = str(res)
    if key in _HELD:
        yield
        return
    made = []
    p = res.parent
    while not p.exists():
        made.append(p)
        p = p.parent
    if made:
        try:
            res.parent.mkdir(parents=True, exist_ok=True)
        except OSError:  # not a folder, or not writable: the output checks say which
            made = []
    lock = lock_file_of(res)
    try:
        fd = _acquire(lock, shown)
        _HELD[key] = [] if fd is None else [[fd, lock]]
        yield
    finally:
        for fd, path in _HELD.pop(key, []):
            _release(fd, path)
        for f in made:  # innermost first
            with contextlib.suppress(OSError):
                f.rmdir()


def lock_into(folder: Path, out) -> None:
    """Lock `folder`/.rheobatch.lock as part of the lock this process holds on `out`: `folder`
    is about to be renamed to `out`, and its lock goes with it."""
    key = str(Path(os.path.abspath(out)))
    lock = Path(folder) / LOCK_NAME
    fd = _acquire(lock, out)
    if fd is not None and key in _HELD:
        _HELD[key].append([fd, Path(os.path.abspath(out)) / LOCK_NAME])
    elif fd is not None:
        _release(fd, lock)


def is_stale_lock(path: Path) -> bool:
    """A lock file nobody holds (left by a killed run)."""
    import fcntl
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    finally:
        os.close(fd)
    return True


def _forget_in_child() -> None:
    """A forked child (a sweep's worker) does not hold its parent's locks: its copies of the
    lock files' descriptors are closed, so a lock dies with the process that took it."""
    for held in _HELD.values():
        for fd, _ in held:
            with contextlib.suppress(OSError):
                os.close(fd)
    _HELD.clear()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_in_child)
