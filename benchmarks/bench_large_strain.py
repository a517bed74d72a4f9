"""Cost of the large-strain path against the linear path in the same process (issue 23 section 4):
the paper cube (paper-case-1 protocol and material) and the 26,613-tet gmsh cylinder pushed to
30 % of its height, quasi-static and with inertia.  Each case runs the linear path (sparse
solver, the same steps) and the large-strain path (effects.large_strain) on one mesh, warm,
best of --repeat; the ratio is large / linear.  Steps: the scene's integrator.dt = auto for the
paper cube (what a user gets: step doubling included, on both paths), and 100 load steps for the
cylinder's push (dt = t_push / 100, keep and release off).

    python benchmarks/bench_large_strain.py [--cylinder PATH] [--repeat 3] [--before] [--reference] [--cases a,b]
        [--out benchmarks/results/large_strain.md]

Targets: the cylinder quasi-static, 100 load steps, <= 30 s; the paper cube with inertia <= 10x
the linear run.

--before also runs the large-strain path with the Newton iteration of commit 5ae9d47 (before
the predictor and acceleration changes: the velocity extrapolated linearly after any step of the
same length, no Anderson acceleration, a refactorization at every contraction slower than
REFACTOR_RATIO, the last contraction carried to the next step), in the same process, and
gives its time, its ratio to the linear run, and the largest difference of the two
large-strain force records relative to the peak force.  Each large-strain run's time is
split into its parts (numeric factorizations, element passes for the residual and tangent,
solves, the rest: Python per iteration, records, the internal-variable update).  --reference
also gives each large-strain record's largest deviation from one converged to a tighter RTOL.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numba
import numpy as np
from threadpoolctl import threadpool_limits

import rheobatch as rb
from rheobatch.simulate import simulate
from rheobatch.solvers import large_strain as ls

CYL = Path(__file__).resolve().parents[1] / "examples" / "cylinder"
FINE_SIZE = 1.0  # mm: make_mesh.py --size 1 gives the 26,613-tet cylinder of bench_scaling.py


def paper(large: bool, inertia: bool):
    # the linear path on the sparse solver (not the closed form or the modal basis, which
    # the large-strain path has no counterpart of)
    return rb.preset("paper-case-1").replace(effects={"inertia": inertia, "large_strain": large},
                                             integrator={"solver": "auto" if large else "sparse",
                                                         "method": "semi-implicit" if inertia else "quasi-static"},
                                             output={"displacements": False})


def cylinder(path: Path, large: bool, inertia: bool):
    return rb.from_dict({
        "mesh": {"file": str(path), "scale": 0.001},
        "material": {"E": 8.0, "c1": 5.0, "c2": 40.0, "poisson": 0.43},
        "protocol": {"depth": 0.3 * 0.02, "t_push": 120.0, "t_keep": 0.0},
        "effects": {"inertia": inertia, "release": False, "large_strain": large},
        "integrator": {"method": "semi-implicit" if inertia else "quasi-static", "dt": 1.2,
                       "solver": "auto" if large else "sparse"},
        "output": {"dt": 1.2, "displacements": False},
    })


def timed(sc, repeat: int):
    simulate(sc)  # compile, build the mesh's pattern and orderings
    best, res = float("inf"), None
    for _ in range(repeat):
        t = time.perf_counter()
        res = simulate(sc)
        best = min(best, time.perf_counter() - t)
    return best, res


def _order_before(run, phase: str, dt: float) -> int:
    return 1 if run.prev == (phase, dt) else 0  # 2 v - v_prev after any step of this length


def _choose_before(run, u1, dt: float, available: int) -> None:
    pass  # one order: the velocity extrapolated linearly


def _refactor_before(run, rn: float, target: float, rho: float) -> bool:
    if rho >= ls.REFACTOR_RATIO:
        return True
    return rho > 0.0 and np.log(rn / target) / -np.log(rho) > ls.KEPT_ITERATIONS[run.backend]


def timed_before(sc, repeat: int):
    """timed() with the Newton iteration of before (see the module)."""
    R = ls._Run
    keep = ls.ANDERSON_DEPTH, ls.MEAN_CONTRACTION, R._predictor_order, R._refactor_pays, R._choose_order
    ls.ANDERSON_DEPTH, ls.MEAN_CONTRACTION = dict.fromkeys(ls.ANDERSON_DEPTH, 0), False
    R._predictor_order, R._refactor_pays, R._choose_order = _order_before, _refactor_before, _choose_before
    try:
        return timed(sc, repeat)
    finally:
        ls.ANDERSON_DEPTH, ls.MEAN_CONTRACTION, R._predictor_order, R._refactor_pays, R._choose_order = keep


def reference(sc, rtol: float):
    """The force record converged to rtol instead of RTOL (the release of the cube reaches
    round-off before 1e-12)."""
    keep = ls.RTOL
    ls.RTOL = rtol
    try:
        return simulate(sc).total_fy
    finally:
        ls.RTOL = keep


def parts(t: float, x: dict) -> str:
    """The shares of a large-strain run's time: factor / element passes / solves / rest."""
    f, a, s = x["factor_time_s"], x["assembly_time_s"], x["solve_time_s"]
    return " / ".join(f"{100 * v / t:.0f}" for v in (f, a, s, t - f - a - s))


def fine_cylinder(path: str | None) -> Path:
    if path:
        return Path(path)
    out = Path(tempfile.gettempdir()) / "rheobatch-cylinder-fine.msh"
    if not out.exists():
        subprocess.run([sys.executable, str(CYL / "make_mesh.py"), "--size", str(FINE_SIZE), "-o", str(out)],
                       check=True, capture_output=True)
    return out


CASES = {"cube-qs": "paper cube, quasi-static", "cube-inertia": "paper cube, inertia",
         "cyl-qs": "cylinder {}, quasi-static, 30 %", "cyl-inertia": "cylinder {}, inertia, 30 %"}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cylinder", default=None, help="a mesh file (mm) instead of make_mesh.py --size 1")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--before", action="store_true", help="also time the Newton iteration of before")
    ap.add_argument("--reference", action="store_true",
                    help="also run at RTOL 1e-12 (cylinder) or 1e-11 (cube) and give each record's deviation from it")
    ap.add_argument("--cases", default=",".join(CASES), help=f"comma-separated, of {', '.join(CASES)}")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "large_strain.md"))
    a = ap.parse_args()
    chosen = a.cases.split(",")
    if not set(chosen) <= set(CASES):
        ap.error(f"--cases: unknown {sorted(set(chosen) - set(CASES))}; allowed: {', '.join(CASES)}")
    numba.set_num_threads(1)
    cyl = fine_cylinder(a.cylinder) if any(c.startswith("cyl") for c in chosen) else None
    cmd = " ".join(["python benchmarks/bench_large_strain.py"] + sys.argv[1:])
    lines = ["# bench_large_strain: large strain against the linear path, same process, warm, best of "
             f"{a.repeat} (cube) or 1 (cylinder)", "", f"    $ {cmd}", "",
             f"- load average before: {os.getloadavg()[0]:.2f} (2 cores)", "",
             "| case | steps linear / large | linear [s] | large strain [s] | ratio | Newton iterations per step "
             "| factorizations | time: factor / passes / solves / rest [%] | peak strain "
             "| peak force linear / large [N] |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    makes = {"cube-qs": lambda big: paper(big, False), "cube-inertia": lambda big: paper(big, True),
             "cyl-qs": lambda big: cylinder(cyl, big, False), "cyl-inertia": lambda big: cylinder(cyl, big, True)}
    with threadpool_limits(1):
        for name in chosen:
            label, make = CASES[name].format(cyl.name if cyl else ""), makes[name]
            rep = a.repeat if name.startswith("cube") else 1
            t_lin, lin = timed(make(False), rep)
            runs = [("", *timed(make(True), rep))]
            if a.before:
                runs.append((" **before**", *timed_before(make(True), rep)))
            ref = reference(make(True), 1e-12 if name.startswith("cyl") else 1e-11) if a.reference else None
            for tag, t_big, big in runs:
                x = big.extra
                n = lin.forces.shape[1]
                peak = np.max(np.abs(big.total_fy))
                diff = ""
                if tag:
                    d = np.max(np.abs(big.total_fy - runs[0][2].total_fy)) / peak
                    diff = f"; after - before: {d:.1e} of the peak"
                if ref is not None:
                    diff += f"; - tight RTOL: {np.max(np.abs(big.total_fy - ref)) / peak:.1e}"
                lines.append(f"| {label}{tag} ({n} support nodes, {big.solver}) | {lin.steps} / {big.steps} | "
                             f"{t_lin:.3g} | {t_big:.3g} | {t_big / t_lin:.2f} | {x['iterations_per_step']:.2f} (max "
                             f"{x['max_iterations_per_step']}) | {x['factorizations']} | {parts(t_big, x)} | "
                             f"{100 * x['peak_strain']:.3g} % | {abs(lin.total_fy).max():.4g} / "
                             f"{abs(big.total_fy).max():.4g}{diff} |")
                print(lines[-1], flush=True)
    lines += ["", f"- load average after: {os.getloadavg()[0]:.2f}"]
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text("\n".join(lines) + "\n")
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
