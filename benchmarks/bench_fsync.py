"""What durability costs a sweep: the same sweep with the fsync calls (the default) and with
RHEOBATCH_FSYNC=0, alternated in one process so both see the same machine.

Run:  python benchmarks/bench_fsync.py [--points 256] [--chunk 8] [--repeats 3]

Each chunk costs three fsync calls (the chunk file before its rename, its folder after, the
manifest line) plus the few of the folder's creation.  The grid is paper case 1
(quasi-static, outputs every 1 s) over E x c1; the time is wall time of run_sweep on one
worker, chunks of --chunk points.
"""
from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

from rheobatch.sweep import run_sweep, spec_from_dict


def spec(points: int, chunk: int):
    n = int(round(points ** 0.5))
    return spec_from_dict({
        "study": {"name": "fsync", "seed": 1, "chunk": chunk},
        "base": {"preset": "paper-case-1", "effects": {"inertia": False},
                 "integrator": {"dt": 0.5, "method": "quasi-static"}, "output": {"dt": 1.0, "displacements": False}},
        "grid": {"axes": {"E": {"linspace": [4.0, 16.0, n]}, "c1": {"logspace": [0.0, 1.3, n]}}},
    })


def timed(sp, fsync: bool) -> float:
    os.environ["RHEOBATCH_FSYNC"] = "1" if fsync else "0"
    with tempfile.TemporaryDirectory(dir=".") as d:  # on the disk the user's outputs go to
        t = time.perf_counter()
        run_sweep(sp, Path(d) / "o")
        return time.perf_counter() - t


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--points", type=int, default=256)
    ap.add_argument("--chunk", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    sp = spec(a.points, a.chunk)
    timed(spec(16, a.chunk), True)  # warm: compile and cache
    runs = {True: [], False: []}
    for _ in range(a.repeats):
        for f in (True, False):
            runs[f].append(timed(sp, f))
    best = {f: min(v) for f, v in runs.items()}
    print(json.dumps({"points": len(sp.points), "chunks": sp.n_chunks, "chunk": sp.chunk,
                      "wall_s_fsync": runs[True], "wall_s_no_fsync": runs[False],
                      "best_ratio_fsync_over_none": best[True] / best[False],
                      "ms_per_chunk": 1e3 * (best[True] - best[False]) / sp.n_chunks}, indent=1))


if __name__ == "__main__":
    main()
