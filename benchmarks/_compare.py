"""Before/after measurements in one benchmark run (issue 24's rule: ratios, not absolute times).

The "before" code is a git worktree of a base commit (created under /tmp on first use, read
only afterwards); the same child function runs in a fresh interpreter against either tree,
repetitions alternate between them so a change of the machine's load hits both alike, and
the ratio of the best times is reported with the spread of every repetition.

    from _compare import BASE_COMMIT, alternate
    rows = alternate("bench_x:child", spec, reps=3)   # {"before": [...], "after": [...]}
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
BASE_COMMIT = "519a917"  # main before issue 24's speed work


def base_tree(commit: str = BASE_COMMIT) -> Path:
    """A worktree of `commit` (created once, detached, under the temporary directory)."""
    path = Path(tempfile.gettempdir()) / f"rheobatch-base-{commit}"
    if not (path / "rheobatch").is_dir():
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(path), commit], check=True,
                       capture_output=True)
    return path


def child(tree: Path, target: str, spec: dict, threads: int | None = None, timeout: float = 3600) -> dict:
    """Run benchmarks/<module>.<function>(spec) -> dict in a fresh interpreter importing
    rheobatch from `tree`; returns its dict.  target is "module:function"."""
    mod, fn = target.split(":")
    code = (f"import json, sys; sys.path.insert(0, {str(HERE)!r}); import {mod}; "
            f"print('@@' + json.dumps({mod}.{fn}(json.loads(sys.argv[1]))))")
    env = {**os.environ, "PYTHONPATH": str(tree)}
    if threads is not None:
        env["NUMBA_NUM_THREADS"] = str(threads)
    p = subprocess.run([sys.executable, "-c", code, json.dumps(spec)], env=env, capture_output=True, text=True,
                       timeout=timeout, cwd=str(tree))
    if p.returncode != 0:
        raise RuntimeError(f"child {target} in {tree} failed:\n{p.stderr[-3000:]}")
    line = [x for x in p.stdout.splitlines() if x.startswith("@@")][-1]
    return json.loads(line[2:])


def alternate(target: str, spec: dict, reps: int = 3, base: str = BASE_COMMIT, **kw) -> dict:
    """{"before": [result per repetition], "after": [...]}: the child run `reps` times against
    each tree, alternating (before, after, before, ...)."""
    trees = {"before": base_tree(base), "after": ROOT}
    out: dict = {"before": [], "after": []}
    for _ in range(reps):
        for k, tree in trees.items():
            out[k].append(child(tree, target, spec, **kw))
    return out


def spread(xs) -> str:
    """'best (min-max over n)' of a list of seconds, in ms below 1 s."""
    xs = sorted(xs)
    unit, f = ("ms", 1e3) if xs[-1] < 1.0 else ("s", 1.0)
    return f"{xs[0] * f:.3g} {unit} ({xs[0] * f:.3g}-{xs[-1] * f:.3g}, n={len(xs)})"


def load() -> str:
    return "load average %.2f %.2f %.2f" % os.getloadavg()
