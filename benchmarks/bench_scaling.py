"""How the cost of a run grows with the mesh (issue 11): cubes of 0.04 m with 5^3 ... 25^3 nodes
and the gel cylinder at three refinements, paper-case-1 protocol and material, inertia on,
semi-implicit.

Every (mesh, backend, step) case runs in its own subprocess, once per repetition, so its peak
RSS is its own (the parent reads it with os.wait4; the child also reports its own maximum right
after the run, before the closed form).  Each child first warms the kernels on the paper cube
with the backends the case may use, and on an 8^3 cube (numba compile and cache loads and MKL
loading excluded), then builds the
mesh afresh and times prepare + run: the pattern, ordering, symbolic analysis and every
factorization are inside the run time, as for a user's first run on a mesh.  The closed form is
timed on another fresh copy of the mesh (scene._MESHES cleared; cold: pattern and factorization included) and then
again on the same plan (warm: cached elastic pattern).  Small runs (< 0.5 s) are also repeated
on the same plan (warm caches), which is how the README's paper-cube times are measured.

Reported per case: nodes, tets, free DOFs (push set), solver/backend, steps (and for dt = auto
the steps of all doubling runs), wall and CPU time of the run, number and time of
factorizations (ldl: pattern build, ordering and symbolic analysis included; pardiso: its
analysis included, the pattern build not), pattern build time, closed-form times, peak RSS,
the 1-minute load average at the start and end of the child.  Summary: log-log slopes of
the run time against free DOFs and against tets.

Backends (--backends): "auto" (sparse.choose_backend, i.e. config.LDL_MAX_FREE), or forced "ldl",
"pardiso", "superlu" (by overriding config.LDL_MAX_FREE, and pardiso.available for superlu).

    python benchmarks/bench_scaling.py [--sizes 5 9 13 17 21 25] [--cylinders coarse medium fine]
        [--dt 0.5 | auto] [--solver auto|sparse] [--backends auto | ldl pardiso ...]
        [--repeat 3] [--repeat-below 60] [--no-closed-form] [--out benchmarks/results/scaling-table]

writes <out>.json (every repetition) and <out>.md (best-of-N tables).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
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
FORCED = {"ldl": 10**12, "pardiso": -1, "superlu": -1}  # config.LDL_MAX_FREE override per backend


def _rss_now_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def _force(backend: str):
    from rheobatch import config
    from rheobatch.solvers import pardiso
    if backend == "superlu":
        pardiso.available = lambda: False
        config.LDL_MAX_FREE_WITHOUT_PARDISO = -1
    if backend in FORCED:
        config.LDL_MAX_FREE = FORCED[backend]


def _scene_dict(spec: dict) -> dict:
    import rheobatch as rb
    base = rb.scene.preset_dict("paper-case-1")  # output every 0.5 s, displacements on
    dt = spec["dt"] if spec["dt"] == "auto" else float(spec["dt"])
    base["integrator"] = {"dt": dt, "solver": spec["solver"]}
    if spec["kind"] == "cube":
        n = spec["n"]
        base["mesh"] = {"nodes": [n] * 3, "spacing": [0.04 / (n - 1)] * 3}
    else:
        base["mesh"] = {"file": spec["file"], "scale": 0.001}
        base["protocol"]["depth"] = 0.003  # 15 % of the 20 mm height, as the cube's 0.006 m of 0.04 m
    return base


def _child(spec: dict) -> dict:
    """Runs in the subprocess: warm-up, one cold-mesh run, closed form; times and RSS."""
    import resource

    la0 = os.getloadavg()[0]
    import rheobatch as rb
    from rheobatch.plan import prepare
    from rheobatch.runner import run
    from rheobatch.solvers import pardiso, sparse

    backend = spec["backend"]
    t = time.perf_counter()
    mkl = pardiso.available() if backend in ("auto", "pardiso") else False
    mkl_load_s = time.perf_counter() - t
    if backend == "pardiso" and not mkl:
        raise SystemExit("pardiso forced but pypardiso/MKL is not available")
    # warm-up on the paper cube: every backend this case may take, time-stepped and closed form
    warm_dt = spec["dt"] if spec["dt"] == "auto" else float(spec["dt"])
    from rheobatch import config
    default_max = config.LDL_MAX_FREE
    warm_backends = [backend] if backend != "auto" else (["ldl", "pardiso"] if mkl else ["ldl", "superlu"])
    for b in warm_backends:
        _force(b)
        warm = rb.preset("paper-case-1").replace(integrator={"dt": warm_dt, "solver": "sparse"})
        rb.simulate(warm)
        rb.simulate(warm, "closed-form")
    if backend == "auto":
        config.LDL_MAX_FREE = default_max  # pardiso.available untouched: the module's own choice
    else:
        _force(backend)
    rb.simulate(rb.preset("paper-case-1").replace(integrator={"dt": warm_dt, "solver": "auto"}))
    # and on a cube above config.KERNEL_ASSEMBLY_MIN_ENTRIES (the paper cube is below it): the
    # pattern and assembly kernels, and the case's backend on such a mesh, load here, not inside the
    # timed run (loading them from numba's cache took ~30 ms of a 0.6 s run of the 9^3 cube)
    warm_big = rb.scene.preset_dict("paper-case-1")
    warm_big["integrator"] = {"dt": warm_dt, "solver": spec["solver"]}
    warm_big["mesh"] = {"nodes": [8] * 3, "spacing": [0.04 / 7] * 3}
    warm_big["protocol"].update(t_push=2.0, t_keep=1.0, t_release=1.0)
    rb.simulate(rb.from_dict(warm_big))

    # pattern build time (FreeSystem: slicing, region operators, ordering, symbolic LDL^T)
    pattern_s = [0.0]
    orig = sparse._free_system

    def timed(*a, **k):
        t0 = time.perf_counter()
        try:
            return orig(*a, **k)
        finally:
            pattern_s[0] += time.perf_counter() - t0

    sparse._free_system = timed
    base = _scene_dict(spec)
    rb.scene._MESHES.clear()  # scenes share meshes (and their caches) by mesh section: start cold
    rss_before = _rss_now_mb()
    t0 = time.perf_counter()
    sc = rb.from_dict(base)
    t1 = time.perf_counter()
    ru0 = resource.getrusage(resource.RUSAGE_SELF)
    plan = prepare(sc)
    res = run(plan)
    t2 = time.perf_counter()
    ru1 = resource.getrusage(resource.RUSAGE_SELF)
    run_rss = ru1.ru_maxrss / 1024
    e = res.extra[0]
    g = e.get("graded_start") or {}
    row = dict(mesh=spec["label"], kind=spec["kind"], backend_forced=backend, dt_setting=spec["dt"],
               solver_setting=spec["solver"], elements=int(sc.mesh.n_elem), nodes=int(sc.mesh.n_nodes),
               free_dofs=int(len(plan.free_sets[0])), free_dofs_release=int(len(plan.free_sets[-1])),
               solver=res.solver, steps=int(res.steps[0]), dt_main=[float(x) for x in res.dt[0] if x is not None],
               doublings=g.get("doublings"), steps_all_runs=g.get("steps_all_runs", int(res.steps[0])),
               error_estimate=g.get("error_estimate"),
               mesh_s=t1 - t0, run_s=t2 - t1, run_cpu_s=(ru1.ru_utime + ru1.ru_stime) - (ru0.ru_utime + ru0.ru_stime),
               factorizations=int(e.get("factorizations", 0)), factor_s=float(e.get("factor_time_s", 0.0)),
               factor_cpu_s=e.get("factor_cpu_s"),
               pattern_s=pattern_s[0], mkl_load_s=mkl_load_s, rss_before_run_mb=rss_before, run_peak_rss_mb=run_rss)
    if spec.get("shares") and res.solver.startswith("sparse"):
        sys.path.insert(0, str(HERE))
        import _shares
        b = res.solver.split("(")[-1].rstrip(")")
        row.update(_shares.shares(plan, res, b))
    if row["run_s"] < 0.5:  # warm repeats on the same plan (caches full), as the README's paper-cube times
        best = np.inf
        for _ in range(20):
            ta = time.perf_counter()
            run(prepare(sc))
            best = min(best, time.perf_counter() - ta)
        row["run_warm_s"] = best
    del res, plan
    if spec["closed_form"]:
        rb.scene._MESHES.clear()
        sc2 = rb.from_dict(base)  # a fresh mesh: nothing cached from the time-stepped run
        assert sc2.mesh is not sc.mesh
        ta = time.perf_counter()
        cf = prepare(sc2, "closed-form")
        run(cf)
        tb = time.perf_counter()
        best = np.inf
        for _ in range(3):
            tc = time.perf_counter()
            run(prepare(sc2, "closed-form"))
            best = min(best, time.perf_counter() - tc)
        row.update(closed_form_s=tb - ta, closed_form_warm_s=best)
    row["load_start"] = la0
    row["load_end"] = os.getloadavg()[0]
    return row


def _cylinder(label: str, tmp: Path) -> Path | None:
    if label == "medium":
        return CYL / "cylinder.msh"  # the shipped mesh (make_mesh.py --size 2, seed 1)
    out = tmp / f"cylinder-{label}.msh"
    try:
        subprocess.run([sys.executable, str(CYL / "make_mesh.py"), "--size", str(CYL_SIZES[label]), "-o", str(out)],
                       check=True, capture_output=True)
    except (subprocess.CalledProcessError, FileNotFoundError) as e:
        print(f"skipping cylinder {label}: {e}", file=sys.stderr)
        return None
    return out


def _run_child(spec: dict, tmp: Path, tree: Path | None = None) -> dict | None:
    """One subprocess; its peak RSS from os.wait4 (the whole process: imports, warm-up, run,
    closed form).  tree: the rheobatch to import (default this one); spec["threads"]: numba's
    thread count."""
    out = tmp / "child.json"
    err = tmp / "child.err"
    env = dict(os.environ)
    if tree is not None:
        env["PYTHONPATH"] = str(tree)
    if spec.get("threads"):
        env["NUMBA_NUM_THREADS"] = str(spec["threads"])
    with open(err, "w") as ferr:
        p = subprocess.Popen([sys.executable, __file__, "--child", json.dumps(spec), "--child-out", str(out)],
                             stdout=subprocess.DEVNULL, stderr=ferr, env=env, cwd=str(tree or ROOT))
        t0 = time.perf_counter()
        _, status, ru = os.wait4(p.pid, 0)
        p.returncode = os.waitstatus_to_exitcode(status)
    if p.returncode != 0:
        print(f"{spec['label']} ({spec['backend']}): failed\n{err.read_text()[-2000:]}", file=sys.stderr)
        return None
    r = json.loads(out.read_text())
    r.update(process_peak_rss_mb=ru.ru_maxrss / 1024, process_wall_s=time.perf_counter() - t0,
             process_cpu_s=ru.ru_utime + ru.ru_stime)
    return r


def _slope(rows, xkey):
    if len(rows) < 2:
        return None
    return float(np.polyfit(np.log([r[xkey] for r in rows]), np.log([r["run_s"] for r in rows]), 1)[0])


def _best(reps: list[dict]) -> dict:
    b = dict(min(reps, key=lambda r: r["run_s"]))
    b["n_rep"] = len(reps)
    b["run_s_all"] = [r["run_s"] for r in reps]
    b["run_peak_rss_mb"] = max(r["run_peak_rss_mb"] for r in reps)
    b["process_peak_rss_mb"] = max(r["process_peak_rss_mb"] for r in reps)
    for k in ("closed_form_s", "closed_form_warm_s", "run_warm_s"):
        have = [r[k] for r in reps if k in r]
        if have:
            b[k] = min(have)
    b["load_max"] = max(max(r["load_start"], r["load_end"]) for r in reps)
    return b


def _uptime() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    except FileNotFoundError:  # pragma: no cover
        return "load average %.2f, %.2f, %.2f" % os.getloadavg()


def _table(best: list[dict], closed_form: bool) -> list[str]:
    head = ("| mesh | nodes | tets | free DOFs | solver | steps (all runs) | run [s] (all reps) | CPU [s] | "
            "factorizations | factor [s] | pattern [s] |")
    sep = "|---|---|---|---|---|---|---|---|---|---|---|"
    if closed_form:
        head += " closed form cold / warm [s] |"
        sep += "---|"
    head += " peak RSS run / process [MB] | load |"
    sep += "---|---|"
    lines = [head, sep]
    for r in best:
        steps = f"{r['steps']}" + (f" ({r['steps_all_runs']})" if r.get("doublings") else "")
        reps = " / ".join(f"{x:.3g}" for x in r["run_s_all"])
        run_s = f"**{r['run_s']:.3g}** ({reps})" if r["n_rep"] > 1 else f"**{r['run_s']:.3g}**"
        if "run_warm_s" in r:
            run_s += f", warm {r['run_warm_s'] * 1e3:.1f} ms"
        line = (f"| {r['mesh']} | {r['nodes']:,} | {r['elements']:,} | {r['free_dofs']:,} | {r['solver']} | {steps} | "
                f"{run_s} | {r['run_cpu_s']:.3g} | {r['factorizations']} | {r['factor_s']:.3g} | {r['pattern_s']:.3g} |")
        if closed_form:
            line += f" {r['closed_form_s']:.3g} / {r['closed_form_warm_s']:.2g} |"
        line += f" {r['run_peak_rss_mb']:.0f} / {r['process_peak_rss_mb']:.0f} | {r['load_max']:.1f} |"
        lines.append(line)
    return lines


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="*", default=[5, 9, 13, 17, 21, 25])
    ap.add_argument("--cylinders", nargs="*", default=["coarse", "medium", "fine"])
    ap.add_argument("--dt", default="0.5", help="fixed step [s] or 'auto'")
    ap.add_argument("--solver", default="auto", choices=["auto", "sparse"])
    ap.add_argument("--backends", nargs="+", default=["auto"], choices=["auto", "ldl", "pardiso", "superlu"])
    ap.add_argument("--repeat", type=int, default=3, help="best of N (fresh subprocess each)")
    ap.add_argument("--repeat-below", type=float, default=60.0,
                    help="repeat a case only while its runs take less than this [s]")
    ap.add_argument("--no-closed-form", dest="closed_form", action="store_false")
    ap.add_argument("--out", default=str(HERE / "results" / "scaling-table"))
    ap.add_argument("--base", default=None, help="also run a worktree of this commit (before/after ratios)")
    ap.add_argument("--threads", type=int, nargs="*", default=[None], help="numba threads of the runs (one run each)")
    ap.add_argument("--shares", action="store_true", help="time the solves and element passes on their own")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--child-out", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        Path(a.child_out).write_text(json.dumps(_child(json.loads(a.child))))
        return
    if a.dt != "auto":
        float(a.dt)
    if a.base:
        return _compare_main(a)
    cmd = "python benchmarks/bench_scaling.py " + " ".join(sys.argv[1:])
    up0 = _uptime()
    t_start = time.perf_counter()
    print(f"$ {cmd}\n{up0}", flush=True)
    tmp = Path(tempfile.mkdtemp(prefix="rheobatch-scaling-"))
    meshes = [dict(kind="cube", n=n, label=f"cube {n}^3") for n in a.sizes]
    for c in a.cylinders:
        f = _cylinder(c, tmp)
        if f is not None:
            meshes.append(dict(kind="cylinder", file=str(f), label=f"cylinder {c}"))
    allrows, best = [], []
    for m in meshes:
        # repetitions interleave the backends, so a change in the machine load hits them alike
        reps: dict = {b: [] for b in a.backends}
        for i in range(a.repeat):
            for b in a.backends:
                if i > 0 and (not reps[b] or reps[b][-1]["run_s"] >= a.repeat_below):
                    continue
                spec = dict(m, dt=a.dt, solver=a.solver, backend=b, closed_form=a.closed_form, shares=a.shares)
                r = _run_child(spec, tmp)
                if r is None:
                    continue
                reps[b].append(r)
                allrows.append(r)
                Path(a.out).with_suffix(".partial.json").write_text(json.dumps(allrows, indent=1))
                print(f"  {r['mesh']:18s} {b:8s} {r['free_dofs']:6d} free DOFs {r['solver']:18s} run {r['run_s']:8.3f} s "
                      f"(cpu {r['run_cpu_s']:.3g}, {r['factorizations']} fact. {r['factor_s']:.3g} s) "
                      f"peak {r['run_peak_rss_mb']:.0f}/{r['process_peak_rss_mb']:.0f} MB load {r['load_end']:.2f} "
                      f"{_share_text(r)}",
                      flush=True)
        best += [_best(reps[b]) for b in a.backends if reps[b]]
    up1 = _uptime()
    total = time.perf_counter() - t_start
    lines = [f"# bench_scaling: paper-case-1 protocol and material, inertia on, dt {a.dt}, "
             f"solver {a.solver}, backends {' '.join(a.backends)}", "",
             f"    $ {cmd}", "",
             f"- machine: {platform.node()}, {os.cpu_count()} cores, Python {platform.python_version()}",
             f"- uptime before: `{up0}`", f"- uptime after:  `{up1}`",
             f"- benchmark wall time {total / 60:.1f} min; best of {a.repeat} fresh processes "
             f"(one when a run takes >= {a.repeat_below:g} s); 'load' = highest 1-min load average seen by the "
             "case's children", ""]
    for b in a.backends:
        rows = [r for r in best if r["backend_forced"] == b]
        lines += [f"## backend {b}", ""] + _table(rows, a.closed_form) + [""]
        cubes = [r for r in rows if r["kind"] == "cube" and r["solver"].startswith("sparse")]
        if len(cubes) >= 2:
            lines.append(f"- log-log slope of run time, sparse cubes {cubes[0]['mesh']} ... {cubes[-1]['mesh']}: "
                         f"{_slope(cubes, 'free_dofs'):.2f} against free DOFs, "
                         f"{_slope(cubes, 'elements'):.2f} against tets")
            local = ", ".join(f"{p['mesh'].split()[1]}->{q['mesh'].split()[1]}: {_slope([p, q], 'free_dofs'):.2f}"
                              for p, q in zip(cubes, cubes[1:]))
            lines.append(f"- local slopes against free DOFs: {local}")
            lines.append("")
    if len(a.backends) > 1:  # side by side: the crossover
        bs = a.backends
        head = "| mesh | free DOFs | " + " | ".join(f"{b} run [s]" for b in bs) + f" | {bs[0]} / {bs[1]} |"
        sep = "|---|---|" + "---|" * len(bs) + "---|"
        if a.closed_form:
            head += " " + " | ".join(f"{b} closed form [s]" for b in bs) + " |"
            sep += "---|" * len(bs)
        head += " " + " | ".join(f"{b} peak RSS [MB]" for b in bs) + " |"
        sep += "---|" * len(bs)
        lines += ["## side by side (best run times)", "", head, sep]
        for m in meshes:
            by = {r["backend_forced"]: r for r in best if r["mesh"] == m["label"]}
            if not all(b in by for b in bs):
                continue
            r0 = by[bs[0]]
            line = (f"| {m['label']} | {r0['free_dofs']:,} | " + " | ".join(f"{by[b]['run_s']:.3g}" for b in bs)
                    + f" | {by[bs[0]]['run_s'] / by[bs[1]]['run_s']:.2f} |")
            if a.closed_form:
                line += " " + " | ".join(f"{by[b]['closed_form_s']:.3g}" for b in bs) + " |"
            line += " " + " | ".join(f"{by[b]['run_peak_rss_mb']:.0f}" for b in bs) + " |"
            lines.append(line)
        lines.append("")
    text = "\n".join(lines)
    print(text)
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".md").write_text(text + "\n")
    out.with_suffix(".partial.json").unlink(missing_ok=True)
    out.with_suffix(".json").write_text(json.dumps(dict(command=cmd, uptime_before=up0, uptime_after=up1,
                                                        total_s=total, best=best, runs=allrows), indent=1))


def _share_text(r: dict) -> str:
    if "solves_s" not in r:
        return ""
    # shares of the run's CPU time: the factorizations' CPU where the tree records it (else their
    # wall time), the solves' and passes' CPU timed on their own (benchmarks/_shares.py)
    total = r["run_cpu_s"]
    fac = r.get("factor_cpu_s")
    parts = dict(factor=r["factor_s"] if fac is None else fac, solves=r["solves_s"], passes=r["passes_s"])
    rest = total - sum(parts.values())
    return (", ".join(f"{k} {v / total * 100:.0f} %" for k, v in parts.items())
            + f", dispatch and rest {rest / total * 100:.0f} %")


def _compare_main(a):
    """Before (a worktree of a.base) and after (this tree), alternating per repetition."""
    sys.path.insert(0, str(HERE))
    import _compare
    cmd = "python benchmarks/bench_scaling.py " + " ".join(sys.argv[1:])
    up0 = _uptime()
    print(f"$ {cmd}\n{up0}", flush=True)
    trees = {"before": _compare.base_tree(a.base), "after": ROOT}
    tmp = Path(tempfile.mkdtemp(prefix="rheobatch-scaling-"))
    meshes = [dict(kind="cube", n=n, label=f"cube {n}^3") for n in a.sizes]
    for c in a.cylinders:
        f = _cylinder(c, tmp)
        if f is not None:
            meshes.append(dict(kind="cylinder", file=str(f), label=f"cylinder {c}"))
    rows = []
    for m in meshes:
        for th in a.threads:
            reps = {k: [] for k in trees}
            for i in range(a.repeat):
                for k, tree in trees.items():
                    if i > 0 and reps[k] and reps[k][-1]["run_s"] >= a.repeat_below:
                        continue
                    spec = dict(m, dt=a.dt, solver=a.solver, backend=a.backends[0], closed_form=False, threads=th,
                                shares=a.shares)
                    r = _run_child(spec, tmp, tree)
                    if r is not None:
                        reps[k].append(r)
                        print(f"  {m['label']:16s} threads {th or 'default'} {k:6s} run {r['run_s']:8.3f} s "
                              f"cpu {r['run_cpu_s']:8.3f} s  {r['solver']}  load {r['load_end']:.1f}  {_share_text(r)}",
                              flush=True)
            if reps["before"] and reps["after"]:
                rows.append((m["label"], th, reps))
    up1 = _uptime()
    lines = [f"# bench_scaling, before ({a.base}) and after: paper-case-1 protocol and material, inertia on, "
             f"dt {a.dt}", "", f"    $ {cmd}", "", f"- machine: {platform.node()}, {os.cpu_count()} cores",
             f"- uptime before: `{up0}`", f"- uptime after:  `{up1}`",
             f"- best of up to {a.repeat} fresh processes per tree, alternating; run = prepare + run on a fresh mesh "
             "(pattern, ordering, factorizations inside); CPU = user + system time of every thread", "",
             "| mesh | free DOFs | numba threads | solver (after) | before run [s] | after run [s] | after / before | "
             "before CPU [s] | after CPU [s] | CPU after / before | shares of CPU before | shares of CPU after |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for label, th, reps in rows:
        b = min(reps["before"], key=lambda r: r["run_s"])
        f = min(reps["after"], key=lambda r: r["run_s"])
        bc = min(r["run_cpu_s"] for r in reps["before"])
        fc = min(r["run_cpu_s"] for r in reps["after"])
        allb = " / ".join(f"{r['run_s']:.3g}" for r in reps["before"])
        allf = " / ".join(f"{r['run_s']:.3g}" for r in reps["after"])
        lines.append(f"| {label} | {f['free_dofs']:,} | {th or 'default'} | {f['solver']} | {b['run_s']:.3g} ({allb}) | "
                     f"{f['run_s']:.3g} ({allf}) | **{f['run_s'] / b['run_s']:.2f}** | {bc:.3g} | {fc:.3g} | "
                     f"**{fc / bc:.2f}** | {_share_text(b)} | {_share_text(f)} |")
    text = "\n".join(lines)
    print(text)
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".md").write_text(text + "\n")
    out.with_suffix(".json").write_text(json.dumps(dict(command=cmd, uptime_before=up0, uptime_after=up1,
                                                        rows=[dict(mesh=l, threads=t, **r) for l, t, r in rows]),
                                                   indent=1))


if __name__ == "__main__":
    main()
