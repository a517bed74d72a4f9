"""The paper cube's warm run, before and after (issue 24 section 3), in one command.

    python benchmarks/bench_paper_cube.py [--reps 5] [--runs 30] [--base 519a917] [--out benchmarks/results/paper_cube.txt]

Times are the CPU time of the calling thread (time.thread_time: on a loaded machine it
varies far less than the wall time, which is printed too) and the wall time.  Each repetition
is a fresh interpreter per tree (the base commit's worktree, then this tree,
alternating), one core (numba and BLAS on one thread), warm: the kernels compiled and the
modal basis cached, best of --runs calls of simulate().  Cases: both paper cases at dt 0.5 s
and at the default dt = auto (tolerance 1e-4, with its step-doubling check), with their
preset outputs (every displacement recorded: disp=True).  A modal run keeps that history as
its modal records until it is read (result.Deferred), so disp=True times a run whose history
is not read, and disp=read a run whose history is then read once (simulate(sc).displacements:
the projection included); at a tree with an eager history the two are the same run.  Paper
case 1 without the displacement history (disp=False: a sweep's or a force-only run).  Batch
throughput: 64 and 256 parameter sets of paper case 2 at dt 0.5 s sharing one Poisson ratio,
and 64 with one each, on 1 and 2 threads: sims/s, the 2-thread speed-up and the machine's own
(a GIL-free reference in the same interpreter), each after a pause (OpenBLAS's pool, which a
fork shuts down, spins its new threads for ~0.1 s when a thread count is next set).  Targets:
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
         ("paper-case-2", "auto", True), ("paper-case-1", 0.5, False), ("paper-case-1", "auto", False),
         ("paper-case-1", 0.5, "read"), ("paper-case-1", "auto", "read"), ("paper-case-2", 0.5, "read")]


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
            sc = rb.preset(case).replace(integrator={"dt": dt}, output={"displacements": bool(disp)})
            for _ in range(3):
                r = simulate(sc)
            ts, cs = [], []
            for _ in range(spec["runs"]):
                t, c = time.perf_counter(), time.thread_time()
                if disp == "read":
                    simulate(sc).displacements
                else:
                    simulate(sc)
                cs.append(time.thread_time() - c)
                ts.append(time.perf_counter() - t)
            out[f"{case} dt={dt} disp={disp}"] = dict(best=min(ts), median=float(np.median(ts)), cpu=min(cs),
                                                      cpu_median=float(np.median(cs)), steps=int(r.steps))
    return out


BATCHES = (("shared", 64), ("shared", 256), ("random", 64))  # (Poisson ratio, sets)
PAUSE = 0.3  # s before each timed batch and reference: the BLAS threads a fork re-created are asleep again


def child_batch(spec: dict) -> dict:
    """sims/s of batches of paper case 2 (dt 0.5 s; random E, c1, c2; one Poisson ratio for all
    sets or one each) on 1 and 2 threads (best of 3 batches each, alternating), whether the
    2-thread batch equals the 1-thread one bit for bit, and the machine's own 2-thread speed-up
    at the moment (a GIL-free reference: the same count of 200 x 200 products on 1 and 2
    threads), so a loaded machine's limit is visible; and the CPU time of the 1-thread batch over
    the most CPU time any one process spent on the 2-thread batch (this one, or a forked worker):
    the speed-up two free cores would give when the processes share no lock (with threads, both
    count in this process, so the figure says nothing about the GIL).  numba's thread pool is left unstarted
    (a batch's sets run serial kernels), as a sweep worker's."""
    import resource
    from concurrent.futures import ThreadPoolExecutor

    from threadpoolctl import threadpool_limits

    import rheobatch as rb
    from rheobatch.batch import simulate_batch
    sc = rb.preset("paper-case-2").replace(integrator={"dt": 0.5})
    out = {}
    A = np.random.default_rng(1).standard_normal((200, 200))

    def products(k):
        for _ in range(40):
            A @ A

    for nu, n in BATCHES:
        rng = np.random.default_rng(0)
        params = [dict(E=float(e), c1=float(c1), c2=float(c2), poisson=0.35 if nu == "shared" else float(p))
                  for e, c1, c2, p in zip(rng.uniform(100, 500, n), rng.uniform(50, 400, n), rng.uniform(200, 900, n),
                                          rng.uniform(0.2, 0.45, n))]
        ref = simulate_batch(sc, params, threads=1)
        same = bool(np.array_equal(ref.forces, simulate_batch(sc, params, threads=2).forces))
        best = {1: np.inf, 2: np.inf}
        machine = {1: np.inf, 2: np.inf}
        cpu = {1: np.inf, 2: np.inf}  # CPU seconds of this process, and (2) the most any worker process took
        for _ in range(3):
            for th in (1, 2):
                time.sleep(PAUSE)
                # CPU of this process's threads (a 1-thread batch runs on this one: process_time would
                # also count BLAS threads spinning after a fork) and of the forked workers
                clock = time.thread_time if th == 1 else time.process_time
                t, c, kids = time.perf_counter(), clock(), resource.getrusage(resource.RUSAGE_CHILDREN)
                simulate_batch(sc, params, threads=th)
                best[th] = min(best[th], time.perf_counter() - t)
                c = clock() - c
                k1 = resource.getrusage(resource.RUSAGE_CHILDREN)
                cpu[th] = min(cpu[th], max(c, k1.ru_utime + k1.ru_stime - kids.ru_utime - kids.ru_stime))
                with threadpool_limits(1):
                    time.sleep(PAUSE)  # inside: setting the limit re-creates a pool a fork shut down
                    t = time.perf_counter()
                    with ThreadPoolExecutor(th) as pool:
                        list(pool.map(products, range(8)))
                    machine[th] = min(machine[th], time.perf_counter() - t)
        out[f"{nu} {n}"] = {"sims_per_s_1": n / best[1], "sims_per_s_2": n / best[2], "speedup_2": best[1] / best[2],
                            "machine_2": machine[1] / machine[2], "bit_identical": same,
                            "cpu_bound_2": cpu[1] / cpu[2]}
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--reps", type=int, default=5, help="fresh interpreters per tree, alternating")
    ap.add_argument("--runs", type=int, default=30, help="warm calls per interpreter (best taken)")
    ap.add_argument("--base", default=_compare.BASE_COMMIT)
    ap.add_argument("--out", default=None)
    ap.add_argument("--only", choices=["runs", "batches"], default=None, help="one half (a short quiet window)")
    a = ap.parse_args()
    lines = [f"# bench_paper_cube: $ python benchmarks/bench_paper_cube.py {' '.join(sys.argv[1:])}",
             f"base {a.base} vs this tree; {_compare.load()} at start", ""]
    res = {"before": [], "after": []} if a.only == "batches" else \
        _compare.alternate("bench_paper_cube:child_runs", dict(runs=a.runs), reps=a.reps, base=a.base)
    for what, label in ([] if a.only == "batches" else (("cpu", "CPU time of the run's thread"), ("best", "wall time"))):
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
    bat = {"before": [], "after": [{}]} if a.only == "runs" else \
        _compare.alternate("bench_paper_cube:child_batch", {}, reps=max(1, a.reps // 2), base=a.base)
    lines += ["", "| batch (paper case 2, dt 0.5 s), Poisson ratio, sets | tree | sims/s 1 thread | sims/s 2 threads | "
              "2-thread speed-up | the machine's 2-thread speed-up then | CPU of 1 thread / most CPU of one process on 2 | "
              "2 threads = 1 thread bit for bit |",
              "|---|---|---|---|---|---|---|---|"]
    for key in bat["after"][0]:
        for k in ("before", "after"):
            for r in bat[k]:
                if key not in r:
                    continue
                x = r[key]
                lines.append(f"| {key} | {k} | {x['sims_per_s_1']:.0f} | {x['sims_per_s_2']:.0f} | {x['speedup_2']:.2f} | "
                             f"{x['machine_2']:.2f} | {x.get('cpu_bound_2', float('nan')):.2f} | {x['bit_identical']} |")
    lines.append(f"\n{_compare.load()} at end (a loaded machine inflates both sides; the ratios are what counts)")
    text = "\n".join(lines)
    print(text)
    if a.out:
        Path(a.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
