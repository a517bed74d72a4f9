"""What accuracy costs in time, for every integrator, on both paper cases.

Run:  python benchmarks/bench_simulate.py [--quick] [--out benchmarks/results/simulate.json] | tee benchmarks/results/simulate.txt

For each integrator it finds the coarsest setting (step, or tolerance for the reference)
whose total-bottom-force history is within 1e-4 of the peak of a tight reference
(Radau, rtol 1e-8), and times it warm (best of 3, one thread).  Times are reported as
ratios to the reference at equal accuracy, measured in the same process.  "fresh" times
empty the per-process caches (modal basis, elastic pattern) before every call: the cost of
the first run on a new mesh or Poisson ratio.  The semi-implicit step is capped by the
output interval (0.5 s), so 0.5 s is its coarsest setting.
dt = "auto" rows: the tolerance asked for, the error reached and the cost (the rule's plan
plus its step-doubling check).
Also: first-call compile time with a cold and a warm numba cache (fresh subprocesses),
batch throughput for 64 parameter sets on 1 and 2 threads, and the estimator's cost.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from functools import partial
from pathlib import Path

import numba
import numpy as np
from threadpoolctl import threadpool_limits

import rheobatch as rb
from rheobatch.batch import simulate_batch
from rheobatch.identify import identify
from rheobatch.simulate import simulate

TARGET = 1e-4


def err(res, ref):
    return float(np.max(np.abs(res.total_fy - ref.total_fy)) / np.max(np.abs(ref.total_fy)))


def warm(fn, reps=3):
    fn()
    best = np.inf
    out = None
    for _ in range(reps):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def sweep_setting(label, make, settings, ref, reps=3, fresh=None):
    """Errors and warm times over settings (coarse to fine); returns rows and the chosen one.

    fresh: a callable run before each timed call that empties the per-process caches
    (modal basis, elastic pattern), so the time includes building them."""
    rows, chosen = [], None
    for s in settings:
        run = make(s)  # the scene is built outside the timed call
        wall, res = warm(run, reps)
        e = err(res, ref)
        row = dict(integrator=label, setting=s, error=e, wall_s=wall, steps=res.steps)
        if fresh is not None:
            row["wall_fresh_s"], _ = warm(lambda: (fresh(), run())[1], reps)
        rows.append(row)
        if chosen is None and e <= TARGET:
            chosen = rows[-1]
    return rows, chosen


def clear_caches():
    """Empty the mesh's cache (modal bases, elastic patterns, free systems): the cost of the
    first run for a new Poisson ratio (a new mesh also rebuilds its geometry)."""
    rb.preset("paper-case-1").mesh.cache.clear()


def compile_times():
    """The first single run in a fresh process: by default (the numpy modal loop, no numba),
    and with loop="numba" against a cold and a warm numba cache."""
    def code(loop):
        return ("import time; t=time.perf_counter(); import rheobatch as rb; from rheobatch.simulate import simulate; "
                f"simulate(rb.preset('paper-case-2').replace(integrator={{'dt': 1.0}}), loop={loop!r}); "
                "print(time.perf_counter()-t)")

    def once(loop, env):
        return float(subprocess.run([sys.executable, "-c", code(loop)], env=env, capture_output=True, text=True,
                                    check=True).stdout.split()[-1])
    with tempfile.TemporaryDirectory() as d:
        env = {**os.environ, "NUMBA_CACHE_DIR": d}
        default = once("auto", env)
        cold = once("numba", env)
        cached = once("numba", env)
    return dict(first_call_default_s=default, first_call_cold_cache_s=cold, first_call_warm_cache_s=cached)


def batch_throughput(n=64):
    sc = rb.preset("paper-case-2").replace(integrator={"dt": 0.5})
    rng = np.random.default_rng(0)
    params = [dict(E=float(e), c1=float(c1), c2=float(c2), poisson=float(nu)) for e, c1, c2, nu in
              zip(rng.uniform(100, 500, n), rng.uniform(50, 400, n), rng.uniform(200, 900, n), rng.uniform(0.2, 0.45, n))]
    simulate_batch(sc, params[:2], threads=2)
    out = {}
    for th in (1, 2):
        t = time.perf_counter()
        res = simulate_batch(sc, params, threads=th)
        out[th] = time.perf_counter() - t
    one = simulate(sc.replace(material=params[0]))
    assert np.array_equal(res.forces[0], one.forces)
    from rheobatch import forked
    # main() starts numba's pool (set_num_threads), so these batches take threads, never forked
    # processes; bench_paper_cube measures both trees' batches with the pool unstarted
    return dict(n_sets=n, dt_s=0.5, sims_per_s_1_thread=n / out[1], sims_per_s_2_threads=n / out[2],
                speedup_2_threads=out[1] / out[2], forked_processes=forked.usable("modal", n, 2))


def identify_cost():
    out = {}
    for case in ("paper-case-1", "paper-case-2"):
        sc = rb.preset(case)
        r = simulate(sc)
        args = (r.times, r.normal, r.u_final, sc.mesh, sc.protocol.t_push, sc.protocol.t_keep)
        wall, _ = warm(lambda: identify(*args), reps=20)
        out[case] = wall
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="skip the explicit runs and the cold-compile subprocesses")
    ap.add_argument("--out", default="benchmarks/results/simulate.json")
    a = ap.parse_args()
    numba.set_num_threads(1)
    blas = threadpool_limits(1)  # one core: numba and BLAS/LAPACK (eigh, Cholesky) both
    report = dict(machine=dict(cpus=os.cpu_count(), numba_threads=numba.config.NUMBA_NUM_THREADS), cases={})
    for case in ("paper-case-1", "paper-case-2"):
        sc = rb.preset(case)
        t = time.perf_counter()
        ref = simulate(sc.replace(integrator={"rtol": 1e-8}), "reference")
        ref_wall = time.perf_counter() - t
        rows = [dict(integrator="reference", setting=1e-8, error=0.0, wall_s=ref_wall, steps=ref.steps)]
        r_rows, r_best = sweep_setting("reference", lambda tol: partial(simulate, sc.replace(integrator={"rtol": tol}),
                                                                        "reference"), [1e-4, 1e-5, 1e-6], ref, reps=1)
        rows += r_rows
        steps = [0.5, 0.25, 0.1, 0.05]
        run = lambda dt, method, solver: partial(simulate, sc.replace(integrator={"dt": dt, "solver": solver}),  # noqa
                                                 method)
        s_rows, s_best = sweep_setting("semi-implicit (modal)", lambda dt: run(dt, "semi-implicit", "modal"), steps,
                                       ref, fresh=clear_caches)
        rows += s_rows
        a_rows, _ = sweep_setting("dt auto, tolerance (modal)",
                                  lambda tol: partial(simulate, sc.replace(integrator={"dt": "auto", "tolerance": tol,
                                                                                       "solver": "modal"})),
                                  [1e-2, 1e-3, 1e-4, 1e-5], ref, fresh=clear_caches)
        rows += a_rows
        d_rows, d_best = sweep_setting("semi-implicit (sparse)", lambda dt: run(dt, "semi-implicit", "sparse"),
                                       steps[:3], ref)
        rows += d_rows
        q_rows, _ = sweep_setting("quasi-static (modal)", lambda dt: run(dt, "quasi-static", "modal"), [0.5, 0.1], ref,
                                  fresh=clear_caches)
        rows += q_rows
        q_rows, _ = sweep_setting("quasi-static (sparse)", lambda dt: run(dt, "quasi-static", "sparse"), [0.5], ref)
        rows += q_rows
        cf_wall, cf = warm(lambda: simulate(sc, "closed-form"), reps=10)
        cf_fresh, _ = warm(lambda: (clear_caches(), simulate(sc, "closed-form")), reps=10)
        rows.append(dict(integrator="closed-form", setting=None, error=err(cf, ref), wall_s=cf_wall,
                         wall_fresh_s=cf_fresh, steps=0))
        if not a.quick:
            scale = 1.0 if case == "paper-case-1" else 100.0
            t = time.perf_counter()
            ex = simulate(sc.replace(integrator={"dt": 1.0, "mass_scaling": scale}), "explicit")
            rows.append(dict(integrator=f"explicit (mass x{scale:g})", setting=max(ex.dt), error=err(ex, ref),
                             wall_s=time.perf_counter() - t, steps=ex.steps))
        ref_at_target = r_best["wall_s"] if r_best else ref_wall
        for r in rows:
            r["ratio_to_reference_at_1e-4"] = r["wall_s"] / ref_at_target
        report["cases"][case] = dict(rows=rows, chosen=dict(reference=r_best, semi_implicit=s_best,
                                                            semi_implicit_sparse=d_best))
        print(f"\n{case}: reference (rtol 1e-8) {ref_wall:.1f} s")
        print(f"{'integrator':<24}{'setting':>10}{'error/peak':>12}{'wall [ms]':>11}{'fresh [ms]':>12}{'steps':>9}"
              f"{'x ref@1e-4':>12}")
        for r in rows:
            s = "" if r["setting"] is None else f"{r['setting']:g}"
            fr = f"{r['wall_fresh_s'] * 1e3:.2f}" if "wall_fresh_s" in r else ""
            print(f"{r['integrator']:<24}{s:>10}{r['error']:>12.2e}{r['wall_s'] * 1e3:>11.2f}{fr:>12}{r['steps']:>9}"
                  f"{r['ratio_to_reference_at_1e-4']:>12.2e}")
        if s_best and r_best:
            print(f"semi-implicit at 1e-4 (dt {s_best['setting']:g} s): {s_best['wall_s'] * 1e3:.1f} ms "
                  f"({s_best['wall_fresh_s'] * 1e3:.1f} ms building the modal basis), "
                  f"{r_best['wall_s'] / s_best['wall_s']:.0f}x ({r_best['wall_s'] / s_best['wall_fresh_s']:.0f}x) "
                  f"faster than the reference at 1e-4 (rtol {r_best['setting']:g}, {r_best['wall_s']:.2f} s)")
    report["identify_s_per_call"] = identify_cost()
    blas.restore_original_limits()
    print("\nidentify per call [ms]:", {k: round(v * 1e3, 2) for k, v in report["identify_s_per_call"].items()})
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    report["batch"] = batch_throughput()
    print("batch:", report["batch"])
    if not a.quick:
        report["compile"] = compile_times()
        print("compile:", report["compile"])
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
