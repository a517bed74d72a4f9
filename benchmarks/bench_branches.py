"""Cost per run against the number of parallel branches (issue 14): 1, 2 and 4 branches on the
paper cube (modal and sparse solvers) and on the 13^3 cube (sparse), paper-case-1 protocol,
inertia on, dt 0.5 s, as ratios to the one-branch run in the same process (warm, best of 3).

    python benchmarks/bench_branches.py [--out benchmarks/results/branches.txt]
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numba
from threadpoolctl import threadpool_limits

import rheobatch as rb

BRANCHES = {1: [("three-element", dict(E=8.0, c1=5.0, c2=40.0))],
            2: [("three-element", dict(E=8.0, c1=5.0, c2=40.0)), ("spring", dict(E=2.0))],
            4: [("three-element", dict(E=8.0, c1=5.0, c2=40.0)), ("spring", dict(E=2.0)),
                ("maxwell", dict(E=3.0, c=90.0)), ("three-element", dict(E=4.0, c1=2.0, c2=300.0))]}


def scene(n_branches, n_nodes, solver):
    d = rb.scene.preset_dict("paper-case-1")
    d["material"] = {"poisson": 0.43, "density": 1000.0,
                     "branches": [dict(kind=k, **v) for k, v in BRANCHES[n_branches]]}
    d["mesh"] = {"nodes": [n_nodes] * 3, "spacing": [0.04 / (n_nodes - 1)] * 3}
    d["integrator"] = {"dt": 0.5, "solver": solver}
    d["output"] = {"dt": 0.5, "displacements": False}
    return rb.from_dict(d)


def best(f, reps=3):
    t_best = float("inf")
    for _ in range(reps):
        t = time.perf_counter()
        f()
        t_best = min(t_best, time.perf_counter() - t)
    return t_best


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "branches.txt"))
    ap.add_argument("--big", type=int, default=13)
    a = ap.parse_args()
    numba.set_num_threads(1)
    lines = ["# bench_branches: paper-case-1 protocol, inertia on, dt 0.5 s, warm, best of 3, one core",
             "| mesh | solver | branches | wall [s] | ratio to 1 branch |", "|---|---|---|---|---|"]
    with threadpool_limits(1):
        for n_nodes, solver, reps in ((5, "modal", 5), (5, "sparse", 3), (a.big, "sparse", 1)):
            base = None
            for nb in (1, 2, 4):
                sc = scene(nb, n_nodes, solver)
                rb.simulate(sc)  # compile and cache the mesh's operators
                t = best(lambda: rb.simulate(sc), reps)
                base = base or t
                lines.append(f"| {n_nodes}^3 | {solver} | {nb} | {t:.4g} | {t / base:.2f} |")
                print(lines[-1], flush=True)
    text = "\n".join(lines)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
