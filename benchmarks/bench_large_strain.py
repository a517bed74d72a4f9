"""Cost of the large-strain path against the linear path in the same process (issue 23 section 4):
the paper cube (paper-case-1 protocol and material) and the 26,613-tet gmsh cylinder pushed to
30 % of its height, quasi-static and with inertia.  Each case runs the linear path (sparse
solver, the same steps) and the large-strain path (effects.large_strain) on one mesh, warm,
best of --repeat; the ratio is large / linear.  Steps: the scene's integrator.dt = auto for the
paper cube (what a user gets: step doubling included, on both paths), and 100 load steps for the
cylinder's push (dt = t_push / 100, keep and release off).

    python benchmarks/bench_large_strain.py [--cylinder PATH] [--repeat 3] [--out benchmarks/results/large_strain.md]

Targets: the cylinder quasi-static, 100 load steps, <= 30 s; the paper cube with inertia <= 10x
the linear run.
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
from threadpoolctl import threadpool_limits

import rheobatch as rb
from rheobatch.simulate import simulate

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


def fine_cylinder(path: str | None) -> Path:
    if path:
        return Path(path)
    out = Path(tempfile.gettempdir()) / "rheobatch-cylinder-fine.msh"
    if not out.exists():
        subprocess.run([sys.executable, str(CYL / "make_mesh.py"), "--size", str(FINE_SIZE), "-o", str(out)],
                       check=True, capture_output=True)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cylinder", default=None, help="a mesh file (mm) instead of make_mesh.py --size 1")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "large_strain.md"))
    a = ap.parse_args()
    numba.set_num_threads(1)
    cyl = fine_cylinder(a.cylinder)
    lines = ["# bench_large_strain: large strain against the linear path, same process, warm, best of "
             f"{a.repeat}", "", f"    $ python benchmarks/bench_large_strain.py --repeat {a.repeat}", "",
             f"- load average before: {os.getloadavg()[0]:.2f} (2 cores)", "",
             "| case | steps linear / large | linear [s] | large strain [s] | ratio | Newton iterations per step "
             "| factorizations | peak strain | peak force linear / large [N] |",
             "|---|---|---|---|---|---|---|---|---|"]
    cases = [("paper cube, quasi-static", lambda big: paper(big, False)),
             ("paper cube, inertia", lambda big: paper(big, True)),
             (f"cylinder {cyl.name}, quasi-static, 30 %", lambda big: cylinder(cyl, big, False)),
             (f"cylinder {cyl.name}, inertia, 30 %", lambda big: cylinder(cyl, big, True))]
    with threadpool_limits(1):
        for label, make in cases:
            t_lin, lin = timed(make(False), a.repeat if "paper" in label else 1)
            t_big, big = timed(make(True), a.repeat if "paper" in label else 1)
            x = big.extra
            n = lin.forces.shape[1]
            lines.append(f"| {label} ({n} support nodes, {big.solver}) | {lin.steps} / {big.steps} | {t_lin:.3g} | "
                         f"{t_big:.3g} | {t_big / t_lin:.2f} | {x['iterations_per_step']:.2f} (max "
                         f"{x['max_iterations_per_step']}) | {x['factorizations']} | {100 * x['peak_strain']:.3g} % | "
                         f"{abs(lin.total_fy).max():.4g} / {abs(big.total_fy).max():.4g} |")
            print(lines[-1], flush=True)
    lines += ["", f"- load average after: {os.getloadavg()[0]:.2f}"]
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text("\n".join(lines) + "\n")
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
