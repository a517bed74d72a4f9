"""dt = "auto": the error reached against the tolerance asked for, and what it costs.

    python benchmarks/bench_auto_dt.py [--out benchmarks/results/auto_dt.txt]

Errors are against the stored Radau references of tests/data (rtol 1e-7: its own error is
about 1e-6 of the peak), on both paper cases and 20 random points of the bias grid
(tests/golden.py).  Cost is the wall time of the auto run (the rule's plan plus its step
doubling), as a ratio to a fixed-step run at dt = 0.5 s of the same scene in the same
process (warm, one thread, best of 3).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numba
import numpy as np
from threadpoolctl import threadpool_limits

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import rheobatch as rb  # noqa: E402
from rheobatch.simulate import simulate  # noqa: E402
from tests.golden import bias_point_scene, load_bias_points_reference, load_paper_reference  # noqa: E402

TOLS = (1e-2, 1e-3, 1e-4, 1e-5)


def best(f, reps=3):
    f()
    t_best, out = float("inf"), None
    for _ in range(reps):
        t = time.perf_counter()
        out = f()
        t_best = min(t_best, time.perf_counter() - t)
    return t_best, out


def err(res, ref_f) -> float:
    return float(np.max(np.abs(res.total_fy - ref_f)) / np.max(np.abs(ref_f)))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "auto_dt.txt"))
    a = ap.parse_args()
    numba.set_num_threads(1)
    lines = ["# bench_auto_dt: python benchmarks/bench_auto_dt.py (warm, one thread, best of 3)", "",
             "## paper cases", "",
             "| case | setting | error / peak | estimate | doublings | steps in all | wall [ms] | x fixed dt 0.5 |",
             "|---|---|---|---|---|---|---|---|"]
    with threadpool_limits(1):
        refs = load_paper_reference()
        for case in ("paper-case-1", "paper-case-2"):
            sc = rb.preset(case)
            ref_f = refs[case]["total_fy"]
            w_fix, r_fix = best(lambda: simulate(sc.replace(integrator={"dt": 0.5})))
            lines.append(f"| {case} | dt 0.5 s | {err(r_fix, ref_f):.2e} | - | - | {r_fix.steps} | {w_fix * 1e3:.1f} | 1 |")
            for tol in TOLS:
                s2 = sc.replace(integrator={"dt": "auto", "tolerance": tol})
                w, r = best(lambda: simulate(s2))
                g = r.extra["graded_start"]
                lines.append(f"| {case} | auto, tolerance {tol:g} | {err(r, ref_f):.2e} | {g['error_estimate']:.1e} | "
                             f"{g['doublings']} | {g['steps_all_runs']} | {w * 1e3:.1f} | {w / w_fix:.2f} |")
        lines += ["", "## 20 random points of the bias grid", "",
                  "| tolerance | worst error / tolerance | median error | doublings (median, max) | "
                  "steps in all (median, max) | wall (median) x fixed dt 0.5 |", "|---|---|---|---|---|---|"]
        points = load_bias_points_reference()
        fixed, fixed_err = [], []
        for ref in points:
            sc = bias_point_scene(ref["point"]).replace(integrator={"dt": 0.5})
            w, r = best(lambda: simulate(sc), reps=1)
            fixed.append(w)
            fixed_err.append(err(r, ref["total_fy"]))
        fe = np.array(fixed_err)
        lines.append(f"| fixed dt 0.5 s | worst error {fe.max():.2e}; above 1e-4 at {int(np.sum(fe > 1e-4))} of "
                     f"{len(fe)} points | {np.median(fe):.1e} | - | - | 1 |")
        for tol in TOLS:
            errs, dbl, steps, ratio = [], [], [], []
            for ref, w_fix in zip(points, fixed):
                sc = bias_point_scene(ref["point"]).replace(integrator={"dt": "auto", "tolerance": tol})
                w, r = best(lambda: simulate(sc), reps=1)
                g = r.extra["graded_start"]
                errs.append(err(r, ref["total_fy"]))
                dbl.append(g["doublings"])
                steps.append(g["steps_all_runs"])
                ratio.append(w / w_fix)
            lines.append(f"| {tol:g} | {max(errs) / tol:.2f} | {np.median(errs):.1e} | {np.median(dbl):g}, {max(dbl)} | "
                         f"{np.median(steps):g}, {max(steps)} | {np.median(ratio):.1f} |")
            print(lines[-1], flush=True)
    text = "\n".join(lines) + "\n"
    print(text)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(text)


if __name__ == "__main__":
    main()
