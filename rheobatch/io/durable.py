"""What makes a write survive a crash or a power loss: fsync of a file and of its folder
before and after a rename, the atomic exchange of two folders (Linux renameat2 with
RENAME_EXCHANGE), and whether the process that named a temp file is still alive.

RHEOBATCH_FSYNC=0 skips the fsync calls (scratch outputs, the test suite); everything else
stays as it is."""
from __future__ import annotations

import contextlib
import os
import re
import sys

# the token in every temp name rheobatch makes: the writing process's pid and 8 hex digits
TOKEN = r"(?P<pid>\d+)-[0-9a-f]{8}"
TOKEN_RE = re.compile(TOKEN)
_RENAME_EXCHANGE = 2  # linux/fs.h
_AT_FDCWD = -100


def token() -> str:
    return f"{os.getpid()}-{os.urandom(4).hex()}"  # secrets.token_hex(4), without importing secrets/hmac


def fsync_on() -> bool:
    return os.environ.get("RHEOBATCH_FSYNC", "1") != "0"


def fsync_file(path) -> None:
    """Flush a written file's data to the disk (before it is renamed into place)."""
    if not fsync_on():
        return
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_dir(path) -> None:
    """Flush a folder's entries (after a file or folder was created or renamed in it)."""
    if not fsync_on():
        return
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:  # pragma: no cover - a platform that cannot open folders
        return
    try:
        with contextlib.suppress(OSError):  # some file systems refuse fsync on a folder
            os.fsync(fd)
    finally:
        os.close(fd)


def fsync_tree(root) -> None:
    """Every file and folder below root, files first."""
    if not fsync_on():
        return
    for folder, dirs, files in os.walk(root, topdown=False):
        for f in files:
            p = os.path.join(folder, f)
            if not os.path.islink(p):
                fsync_file(p)
        fsync_dir(folder)


_renameat2 = None


def exchange(a, b) -> bool:
    """Swap the folders a and b in one step (renameat2 RENAME_EXCHANGE); False where the
    platform or the file system cannot, so the caller renames twice instead."""
    global _renameat2
    if not sys.platform.startswith("linux"):
        return False
    if _renameat2 is None:
        import ctypes
        try:
            f = ctypes.CDLL(None, use_errno=True).renameat2
        except (AttributeError, OSError):
            f = False
        else:
            f.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
            f.restype = ctypes.c_int
        _renameat2 = f
    if not _renameat2:
        return False
    import ctypes
    if _renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    import errno
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, getattr(errno, "EOPNOTSUPP", errno.ENOTSUP)):
        return False
    raise OSError(err, os.strerror(err), str(b))


def alive(pid: int) -> bool:
    """Whether a process of this pid exists (another user's counts as alive)."""
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    except OverflowError:
        return False
    return True


def pid_of(name: str) -> int | None:
    """The pid in a temp name rheobatch made (.X.tmp-PID-HEX, .X.old-PID-HEX, .X.PID-HEX.tmp)."""
    m = TOKEN_RE.search(name)
    return int(m.group("pid")) if m else None
