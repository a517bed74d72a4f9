"""What model updating costs (issue 12), against the closed-form estimator in the same run.

    python benchmarks/bench_fit.py [--out benchmarks/results/fit.txt]

Warm (kernels compiled, one fit done first), one core (numba and BLAS on one thread), best
of 3.  Cases:
- the paper cases, simulated with inertia by the default integrator, fitted from per-node
  forces and final displacements (closed-form start) and from one load cell plus final
  displacements (a start 2x / 0.5x / 1.5x / 0.7x off);
- a two-layer paper cube (different E, c1, c2, Poisson ratio per layer), quasi-static, fitted
  from per-node forces and final displacements (8 parameters).
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numba
from threadpoolctl import threadpool_limits

import rheobatch as rb
from rheobatch.identify import identify
from rheobatch.updating import Data, FitOptions, fit

OFF = dict(E=2.0, c1=0.5, c2=1.5, gamma=0.7)
LAYERS = [{"y_top": 0.02, "E": 150.0, "c1": 100.0, "c2": 400.0, "poisson": 0.3},
          {"y_top": 0.04, "E": 300.0, "c1": 250.0, "c2": 700.0, "poisson": 0.4}]


def best(f, reps=3):
    out, tb = None, float("inf")
    for _ in range(reps):
        t = time.perf_counter()
        out = f()
        tb = min(tb, time.perf_counter() - t)
    return tb, out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "fit.txt"))
    a = ap.parse_args()
    numba.set_num_threads(1)
    lines = ["# bench_fit: warm, one core, best of 3",
             "| case | data | start | wall [s] | forward runs | Jacobians | max error [%] | closed-form estimator [s] |",
             "|---|---|---|---|---|---|---|---|"]
    with threadpool_limits(1):
        for case in ("paper-case-1", "paper-case-2"):
            sc = rb.preset(case)
            r = rb.simulate(sc)
            m = sc.raw["material"]
            truth = dict(E=m["E"], c1=m["c1"], c2=m["c2"], gamma=m["poisson"])
            t_cf, _ = best(lambda: identify(r.times, r.fy, r.u_final, sc.mesh, sc.protocol.t_push,
                                            sc.protocol.t_keep), reps=5)
            for label, d, opts in (
                    ("per-node forces + final displacements",
                     Data(times=r.times, forces=r.fy, nodes=r.bottom_nodes, u_final=r.u_final), FitOptions()),
                    ("one load cell + final displacements",
                     Data(times=r.times, forces=r.total_fy[:, None], u_final=r.u_final),
                     FitOptions(forces="total", start={k: v * OFF[k] for k, v in truth.items()}))):
                fit(sc, d, opts)
                wall, res = best(lambda: fit(sc, d, opts))
                err = max(abs(res.values[k] / v - 1) * 100 for k, v in truth.items())
                lines.append(f"| {case} | {label} | {res.start_from} | {wall:.3g} | {res.n_forward_runs} | "
                             f"{res.n_jacobians} | {err:.1e} | {t_cf:.3g} |")
                print(lines[-1], flush=True)
        sc = rb.preset("paper-case-2").replace(material={"layers": LAYERS}, integrator={"dt": 0.5},
                                               output={"dt": 1.0}, effects={"inertia": False})
        r = rb.simulate(sc)
        truth = {f"layer{i}.{k}": (L[k] if k != "gamma" else L["poisson"]) for i, L in enumerate(LAYERS)
                 for k in ("E", "c1", "c2", "gamma")}
        start = {k: v * (1.2 if not k.endswith("gamma") else 0.9) for k, v in truth.items()}
        d = Data(times=r.times, forces=r.fy, nodes=r.bottom_nodes, u_final=r.u_final)
        wall, res = best(lambda: fit(sc, d, FitOptions(start=start)), reps=2)
        err = max(abs(res.values[k] / v - 1) * 100 for k, v in truth.items())
        t_cf, _ = best(lambda: identify(r.times, r.fy, r.u_final, sc.mesh, 80.0, 60.0), reps=5)
        lines.append(f"| two-layer cube (8 parameters) | per-node forces + final displacements | 20 % off | {wall:.3g} | "
                     f"{res.n_forward_runs} | {res.n_jacobians} | {err:.1e} | {t_cf:.3g} (biased) |")
        print(lines[-1], flush=True)
    text = "\n".join(lines)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
