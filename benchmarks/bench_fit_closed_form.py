"""Fits on closed-form plans (a uniform quasi-static body): forward-difference Jacobians
against the closed form's tangents (solvers.closed_form_tangent), in the same process,
alternating, best of --reps; one core (numba and BLAS on one thread).

    python benchmarks/bench_fit_closed_form.py [--sizes 4 9 13] [--reps 3] [--out FILE]

The body: a spring + Maxwell branch, one load cell and the final displacements of every
node, fitted from a start 0.4-2.3 x off the truth (all four parameters, the Poisson ratio
included: each new ratio is a new elastic factorization).  Each fit starts from an empty mesh
cache, as a fit on a freshly read mesh does.
"""
from __future__ import annotations

import argparse
import os
import time

import numba
from threadpoolctl import threadpool_limits

import rheobatch as rb
from rheobatch.data import Measurements as Data
from rheobatch.simulate import simulate
from rheobatch.updating import FitOptions, fit

TRUTH = {"b0.E": 50.0, "b1.E": 200.0, "b1.c": 400.0, "gamma": 0.3}
START = {"b0.E": 80.0, "b1.E": 120.0, "b1.c": 900.0, "gamma": 0.2}


def scene(n: int):
    return rb.from_dict({"mesh": {"nodes": [n] * 3, "spacing": [0.03 / (n - 1)] * 3},
                         "material": {"poisson": 0.3, "branches": [{"kind": "spring", "E": 50.0},
                                                                  {"kind": "maxwell", "E": 200.0, "c": 400.0}]},
                         "protocol": {"depth": 0.003, "t_push": 10.0, "t_keep": 20.0, "t_release": 10.0},
                         "effects": {"inertia": False}, "output": {"dt": 0.5}})


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="*", default=[4, 9, 13])
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    numba.set_num_threads(1)
    lines = [f"# bench_fit_closed_form, load {' '.join(f'{x:.2f}' for x in os.getloadavg())} on {os.cpu_count()} cores",
             "| mesh | free DOFs | fd: time [s], evaluations | tangent: time [s], evaluations | tangent / fd | "
             "largest relative difference of the values |", "|---|---|---|---|---|---|"]
    with threadpool_limits(1):
        for n in a.sizes:
            sc = scene(n)
            r = simulate(sc)
            data = Data(times=r.times, forces=r.total_normal[:, None], u_final=r.u_final)
            best, res = {}, {}
            for _ in range(a.reps):
                for jac in ("fd", "tangent"):
                    sc.mesh.cache.clear()  # as a fresh mesh: no elastic pattern kept from the last fit
                    t = time.perf_counter()
                    res[jac] = fit(sc, data, FitOptions(forces="total", displacements="final", start=START,
                                                        jacobian=jac))
                    best[jac] = min(best.get(jac, float("inf")), time.perf_counter() - t)
            assert all(x.ok for x in res.values())
            diff = max(abs(res["tangent"].values[k] / res["fd"].values[k] - 1) for k in TRUTH)
            free = sc.mesh.n_dof - 2 * 3 * n * n  # the bonded plate and the support are held
            lines.append(f"| {n}^3 | {free:,} | {best['fd']:.3f}, {res['fd'].n_forward_runs} | "
                         f"{best['tangent']:.3f}, {res['tangent'].n_forward_runs} | "
                         f"{best['tangent'] / best['fd']:.2f} | {diff:.1e} |")
            print(lines[-1], flush=True)
    if a.out:
        with open(a.out, "w") as f:
            f.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
