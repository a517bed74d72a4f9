"""The paper cube's warm run, before and after (issue 24 section 3), in one command.

    python benchmarks/bench_paper_cube.py [--reps 5] [--runs 30] [--base 519a917] [--out benchmarks/results/paper_cube.txt]

Times are the CPU time of the calling thread (time.thread_time: on a loaded machine it
varies far less than the wall time, which is printed too) and the wall time.  Each repetition
is a fresh interpreter per tree (the base commit's worktree, then this tree,
alternating), one core (numba and BLAS on one thread), warm: the kernels compiled and the
modal basis cached, best of --runs calls of simulate().  Cases: both paper cases at dt 0.5 s
and at the default dt = auto (tolerance 1e-4, with its step-doubling check), with their
preset outputs (every displacement recorded), and paper case 1 without the displacement
history (a sweep's or a force-only run).  Batch throughput: 64 parameter sets of paper case 2
at dt 0.5 s on 1 and 2 threads (numba's pool), sims/s and the 2-thread speed-up.  Targets:
2 ms at dt 0.5 s and 5 ms at dt = auto, from 7.4 and 17 ms at the base commit on a quiet
machine: ratios 0.27 and 0.29.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _compare  # noqa: E402

CASES = [("paper-case-1", 0.5, True), ("paper-case-1", "auto", True), ("paper-case-2", 0.5, True),
         ("paper-case-2", "auto", True), ("paper-case-1", 0.5, False), ("paper-case-1", "auto", False)]


def child_runs(spec: dict) -> dict:
    """Warm best-of-N simulate() times [s] of every case, in this interpreter's rheobatch."""
    import numba
    from threadpoolctl import threadpool_limits

    import rheobatch as rb
    from rheobatch.simulate import simulate
    numba.set_num_threads(1)
    out = {}
    with threadpool_limits(1):
        for case, dt, disp in CASES:
            sc = rb.preset(case).replace(integrator={"dt": dt}, output={"displacements": disp})
            for _ in range(3):
                r = simulate(sc)
            ts, cs = [], []
            for _ in range(spec["runs"]):
                t, c = time.perf_counter(), time.thread_time()
                simulate(sc)
                cs.append(time.thread_time() - c)
                ts.append(time.perf_counter() - t)
            out[f"{case} dt={dt} disp={disp}"] = dict(best=min(ts), median=float(np.median(ts)), cpu=min(cs),
                                                      cpu_median=float(np.median(cs)), steps=int(r.steps))
    return out


def child_batch(spec: dict) -> dict:
    """sims/s of 64 sets on 1 and 2 threads (best of 3 batches each)."""
    import numba

    import rheobatch as rb
    from rheobatch.batch import simulate_batch
    n = 64
    sc = rb.preset("paper-case-2").replace(integrator={"dt": 0.5})
    rng = np.random.default_rng(0)
    params = [dict(E=float(e), c1=float(c1), c2=float(c2), poisson=float(nu)) for e, c1, c2, nu in
              zip(rng.uniform(100, 500, n), rng.uniform(50, 400, n), rng.uniform(200, 900, n), rng.uniform(0.2, 0.45, n))]
    simulate_batch(sc, params[:4], threads=2)
    out = {}
    for th in (1, 2):
        numba.set_num_threads(min(th, numba.config.NUMBA_NUM_THREADS))
        best = np.inf
        for _ in range(3):
            t = time.perf_counter()
            simulate_batch(sc, params, threads=th)
            best = min(best, time.perf_counter() - t)
        out[th] = n / best
    return {"sims_per_s_1": out[1], "sims_per_s_2": out[2], "speedup_2": out[2] / out[1]}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--reps", type=int, default=5, help="fresh interpreters per tree, alternating")
    ap.add_argument("--runs", type=int, default=30, help="warm calls per interpreter (best taken)")
    ap.add_argument("--base", default=_compare.BASE_COMMIT)
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    lines = [f"# bench_paper_cube: $ python benchmarks/bench_paper_cube.py {' '.join(sys.argv[1:])}",
             f"base {a.base} vs this tree; {_compare.load()} at start", ""]
    res = _compare.alternate("bench_paper_cube:child_runs", dict(runs=a.runs), reps=a.reps, base=a.base)
    for what, label in (("cpu", "CPU time of the run's thread"), ("best", "wall time")):
        lines += [f"{label} (best of {a.runs} calls per interpreter; range over {a.reps} interpreters per tree):", "",
                  "| case | steps before / after | before | after | after / before | ratio range |",
                  "|---|---|---|---|---|---|"]
        for key in res["before"][0]:
            b = [r[key][what] for r in res["before"]]
            f = [r[key][what] for r in res["after"]]
            ratios = [y / x for x, y in zip(b, f)]
            lines.append(f"| {key} | {res['before'][0][key]['steps']} / {res['after'][0][key]['steps']} | "
                         f"{_compare.spread(b)} | {_compare.spread(f)} | **{min(f) / min(b):.3f}** | "
                         f"{min(ratios):.3f}-{max(ratios):.3f} |")
            print(lines[-1], flush=True)
        lines.append("")
    bat = _compare.alternate("bench_paper_cube:child_batch", {}, reps=max(1, a.reps // 2), base=a.base)
    lines += ["", "| batch of 64 (paper case 2, dt 0.5 s) | sims/s 1 thread | sims/s 2 threads | 2-thread speed-up |",
              "|---|---|---|---|"]
    for k in ("before", "after"):
        for r in bat[k]:
            lines.append(f"| {k} | {r['sims_per_s_1']:.0f} | {r['sims_per_s_2']:.0f} | {r['speedup_2']:.2f} |")
    lines.append(f"\n{_compare.load()} at end (a loaded machine inflates both sides; the ratios are what counts)")
    text = "\n".join(lines)
    print(text)
    if a.out:
        Path(a.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
