"""How the cost of a run grows with the mesh (issue 11): cubes of 0.04 m with 5^3 ... 25^3 nodes
and the gel cylinder at three refinements, paper-case-1 protocol and material, inertia on,
semi-implicit with the default solver choice, at a step that reaches 1e-4 force accuracy.

Each mesh runs in a fresh subprocess (so its peak RSS is its own), after a warm-up run on the
paper cube (numba cache warm, compile excluded).  Reported per mesh: free DOFs, solver, wall
time of the run, number and time of factorizations, closed-form time (first call on the mesh:
it includes the factorization of the elastic pattern), peak RSS; then the fitted exponent of
time against element count.

    python benchmarks/bench_scaling.py [--sizes 5 9 13 17 25] [--cylinders coarse medium fine]
                                       [--dt 0.5] [--out benchmarks/results/scaling.txt]
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
CYL = ROOT / "examples" / "cylinder"
CYL_SIZES = {"coarse": 5.0, "medium": 2.0, "fine": 1.0}  # gmsh characteristic length [mm]


def _child(spec: dict) -> dict:
    """Runs in the subprocess: one mesh, warm kernels, timings and peak RSS."""
    import resource

    import rheobatch as rb
    from rheobatch.plan import prepare
    from rheobatch.runner import run
    from rheobatch.solvers import closed_form

    warm = rb.preset("paper-case-1").replace(integrator={"dt": spec["dt"], "solver": "sparse"},
                                             output={"dt": spec["out_dt"]})
    rb.simulate(warm)
    rb.simulate(warm.replace(integrator={"solver": "auto"}))
    base = rb.scene.preset_dict("paper-case-1")
    base["integrator"] = {"dt": spec["dt"], "solver": spec.get("solver", "auto")}
    base["output"] = {"dt": spec["out_dt"], "displacements": True}
    if spec["kind"] == "cube":
        n = spec["n"]
        base["mesh"] = {"nodes": [n] * 3, "spacing": [0.04 / (n - 1)] * 3}
    else:
        base["mesh"] = {"file": spec["file"], "scale": 0.001}
        base["protocol"]["depth"] = 0.003  # 15 % of the 20 mm height, as the cube's 0.006 m of 0.04 m
    t0 = time.perf_counter()
    sc = rb.from_dict(base)
    plan = prepare(sc)
    t1 = time.perf_counter()
    res = run(plan)
    t2 = time.perf_counter()
    cf_plan = prepare(sc, "closed-form")
    t3 = time.perf_counter()
    closed_form.unit_pattern(cf_plan, 0.43)
    run(cf_plan)
    t4 = time.perf_counter()
    run(cf_plan)
    t5 = time.perf_counter()
    e = res.extra[0]
    return dict(mesh=spec["label"], elements=sc.mesh.n_elem, nodes=sc.mesh.n_nodes,
                free_dofs=int(len(plan.free_sets[0])), solver=res.solver, steps=int(res.steps[0]),
                setup_s=t1 - t0, run_s=t2 - t1, factorizations=int(e.get("factorizations", 0)),
                factor_s=float(e.get("factor_time_s", 0.0)), closed_form_s=t4 - t3, closed_form_warm_s=t5 - t4,
                peak_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)


def _cylinder(label: str, tmp: Path) -> Path | None:
    if label == "medium":
        return CYL / "cylinder.msh"
    out = tmp / f"cylinder-{label}.msh"
    try:
        subprocess.run([sys.executable, str(CYL / "make_mesh.py"), "--size", str(CYL_SIZES[label]), "-o", str(out)],
                       check=True, capture_output=True)
    except (subprocess.CalledProcessError, FileNotFoundError) as e:
        print(f"skipping cylinder {label}: {e}", file=sys.stderr)
        return None
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="*", default=[5, 9, 13, 17, 25])
    ap.add_argument("--cylinders", nargs="*", default=["coarse", "medium", "fine"])
    ap.add_argument("--dt", type=float, default=0.5)
    ap.add_argument("--out-dt", type=float, default=None)
    ap.add_argument("--solver", default="auto")
    ap.add_argument("--out", default=str(HERE / "results" / "scaling.txt"))
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        print(json.dumps(_child(json.loads(a.child))))
        return
    out_dt = a.out_dt or a.dt
    specs = [dict(kind="cube", n=n, label=f"cube {n}^3") for n in a.sizes]
    tmp = Path(tempfile.mkdtemp(prefix="rheobatch-scaling-"))
    for c in a.cylinders:
        f = _cylinder(c, tmp)
        if f is not None:
            specs.append(dict(kind="cylinder", file=str(f), label=f"cylinder {c}"))
    rows = []
    for s in specs:
        s.update(dt=a.dt, out_dt=out_dt, solver=a.solver)
        p = subprocess.run([sys.executable, __file__, "--child", json.dumps(s)], capture_output=True, text=True)
        if p.returncode != 0:
            print(f"{s['label']}: failed\n{p.stderr[-2000:]}", file=sys.stderr)
            continue
        r = json.loads(p.stdout.strip().splitlines()[-1])
        rows.append(r)
        print(f"{r['mesh']:18s} {r['elements']:7d} tets {r['free_dofs']:6d} free DOFs  {r['solver']:16s} "
              f"run {r['run_s']:7.2f} s  ({r['factorizations']} factorizations {r['factor_s']:6.2f} s)  "
              f"closed form {r['closed_form_s']:6.3f} s  peak {r['peak_rss_mb']:6.0f} MB", flush=True)
    cubes = [r for r in rows if r["mesh"].startswith("cube") and r["elements"] >= 3000]
    lines = [f"# bench_scaling: paper-case-1 protocol, inertia on, dt {a.dt} s, output every {out_dt} s",
             "| mesh | tets | free DOFs | solver | steps | run [s] | factorizations | factor [s] | closed form [s] "
             "| peak RSS [MB] |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['mesh']} | {r['elements']:,} | {r['free_dofs']:,} | {r['solver']} | {r['steps']} | "
                     f"{r['run_s']:.3g} | {r['factorizations']} | {r['factor_s']:.3g} | {r['closed_form_s']:.3g} | "
                     f"{r['peak_rss_mb']:.0f} |")
    if len(cubes) >= 2:
        x = np.log([r["elements"] for r in cubes])
        y = np.log([r["run_s"] for r in cubes])
        slope = np.polyfit(x, y, 1)[0]
        lines.append(f"\nfitted exponent of run time against element count (cubes >= 9^3): {slope:.2f}")
    text = "\n".join(lines)
    print(text)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(text + "\n")
    Path(a.out).with_suffix(".json").write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
