import contextlib
import os
import shutil
import stat
import subprocess
from pathlib import Path

import pytest

from rheobatch.cli import main


def run_cli(capsys, *args):
    """Run the command line in-process: (exit code, stdout, stderr)."""
    code = main(list(map(str, args)))
    cap = capsys.readouterr()
    return code, cap.out, cap.err


@contextlib.contextmanager
def readonly_place(path: Path, fill=None):
    """A folder the test process cannot write to, holding what `fill(path)` put there.

    Root ignores permission bits, so as root the folder is a read-only tmpfs mount (skipped
    where mounting is not allowed); otherwise it is chmod a-w."""
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0:
        if fill:
            fill(path)
        modes = {}
        for p in [path, *path.rglob("*")]:
            modes[p] = p.stat().st_mode
            p.chmod(stat.S_IMODE(modes[p]) & ~0o222)
        try:
            yield path
        finally:
            for p, m in modes.items():
                p.chmod(stat.S_IMODE(m))
        return
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64m", "tmpfs", str(path)],
                      capture_output=True).returncode != 0:
        pytest.skip("running as root and cannot mount a read-only tmpfs")
    try:
        if fill:
            fill(path)
        subprocess.run(["mount", "-o", "remount,ro", str(path)], check=True, capture_output=True)
        yield path
    finally:
        subprocess.run(["umount", str(path)], capture_output=True)


def copy_into(src: Path, name: str):
    """fill= helper: copy the folder src into the read-only place as `name`."""
    def fill(place: Path):
        shutil.copytree(src, place / name)
    return fill
