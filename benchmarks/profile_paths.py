"""Where the time goes (issue 24): the paper cube's modal run, the sparse path per step, and one
fit's Jacobian, as shares of the warm wall time.

    python benchmarks/profile_paths.py [--sparse 9 13] [--reps 10] [--out benchmarks/results/profile.txt]

Functions of rheobatch are wrapped with accumulating timers (CPU time around the call, the
call count kept); "other" is the run's wall time outside every wrapped function.  The wrappers
cost about a microsecond a call, which matters only for the per-step wrappers of the sparse
path (counted, and small beside a step there).  On the sparse path the compiled element passes
are also timed inside one compiled loop (no solve, no dispatch), so "dispatch" is the stepped
loop's time per step minus the compiled passes and the solve.  It runs against whichever
rheobatch is on PYTHONPATH (a worktree of the base commit for "before") and wraps only what
exists there.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import numba
import numpy as np
from threadpoolctl import threadpool_limits

import rheobatch as rb
from rheobatch.plan import prepare
from rheobatch.runner import run
from rheobatch.kernels.implicit import _begin as _BEGIN, _end as _END  # the compiled originals

ACC: dict = defaultdict(lambda: [0.0, 0])
# the CPU time of this thread: on a shared, loaded machine it varies far less than the wall
# time (everything profiled here runs on one thread: numba, BLAS and MKL are pinned to one)
CLOCK = time.thread_time


def wrap(mod, name, label=None):
    """Replace mod.name by a timed wrapper (no-op when mod has no such name)."""
    f = getattr(mod, name, None)
    if f is None:
        return None
    label = label or f"{mod.__name__.split('.')[-1]}.{name}"

    def timed(*a, **k):
        t = CLOCK()
        try:
            return f(*a, **k)
        finally:
            r = ACC[label]
            r[0] += CLOCK() - t
            r[1] += 1
    setattr(mod, name, timed)
    return f


def report(title, total, n, lines, extra=()):
    lines.append(f"\n## {title}: {total / n * 1e3:.3f} ms per run (mean of {n} warm runs)")
    lines.append(f"{'part':<44}{'ms/run':>10}{'share':>8}{'calls/run':>11}")
    inner = 0.0
    for k, (t, c) in sorted(ACC.items(), key=lambda kv: -kv[1][0]):
        lines.append(f"{k:<44}{t / n * 1e3:>10.3f}{t / total * 100:>7.1f}%{c / n:>11.1f}")
    for k, t in extra:
        lines.append(f"{k:<44}{t * 1e3:>10.3f}{t / (total / n) * 100:>7.1f}%")
    lines.append("(nested parts overlap: shares of nested timers are within their parent's)")
    ACC.clear()
    return inner


def plan_of(scene):
    """The plan simulate() runs: the scene's kept plan where the tree has plan.plan_for (a
    scene's next run reuses it), else a fresh one."""
    import rheobatch.plan as plan_mod
    return getattr(plan_mod, "plan_for", plan_mod.prepare)(scene)


def modal_profile(lines, reps):
    from rheobatch.solvers import common, modal
    from rheobatch import steps as st
    from rheobatch.kernels import modal as km
    from rheobatch.models import finite
    from rheobatch.models.material import Material
    import rheobatch.runner as runner_mod
    sc = rb.preset("paper-case-1")
    for dt in (0.5, "auto"):
        s = sc.replace(integrator={"dt": dt})
        for _ in range(3):
            run(plan_of(s))
        wall = []
        for _ in range(reps):
            t = CLOCK()
            run(plan_of(s))
            wall.append(CLOCK() - t)
        lines.append(f"\npaper-case-1 dt={dt}: warm run min {min(wall) * 1e3:.2f} ms, median "
                     f"{np.median(wall) * 1e3:.2f} ms, max {max(wall) * 1e3:.2f} ms over {reps} runs (unwrapped, CPU time)")
    # wrapped
    saved = []
    for mod, name, label in ((km, "_run_modal", "kernel: mode updates + records (numba)"),
                             (modal.Basis, "nodal", "nodal projection (phase ends; eager history)"),
                             (modal, "ModalHistory", None),
                             (modal.Basis, "forces", "support forces from modal stresses"),
                             (modal, "steps_arrays", "per-set arrays (Schur inverses)"),
                             (modal, "basis", "modal basis lookup (cached)"),
                             (common, "inversion_error", "inversion check (phase ends)"),
                             (common, "phase_end_checks", "phase-end checks: inversion + strain (compiled)"),
                             (Material, "coefficients", "coefficient tables (Material.coefficients)"),
                             (st, "for_material", "step plan"),
                             (st, "_doubled", "doubling check: halved re-run(s) + compare"),
                             (modal, "_run_segments", "one run's set-up + kernel (per run of a check)"),
                             (modal, "_Records", None),
                             (km, "_even_nodal", "  nodal columns written (numba)"),
                             (modal, "carried", "release start: state carried to the release basis"),
                             (finite, "peak_nominal_strain", "strain check (phase ends)"),
                             (runner_mod, "solver_for", "solver choice"),
                             (runner_mod, "run", "runner.run (all of the run but prepare)")):
        if label is None:  # a class: its methods
            for meth, lab in (("fill", "records -> forces + displacements (kept run)"),
                              ("total", "records -> total force (each run of a check)"),
                              ("into", "deferred history formed (on the first read)")):
                f = getattr(getattr(mod, name, None), meth, None)
                if f is not None:
                    saved.append((getattr(mod, name), meth, f))
                    wrap(getattr(mod, name), meth, lab)
            continue
        f = getattr(mod, name, None)
        if f is None:
            continue
        saved.append((mod, name, f))
        wrap(mod, name, label)
    import rheobatch.plan as plan_mod
    run_mod = runner_mod
    f = plan_mod.prepare
    saved.append((plan_mod, "prepare", f))
    wrap(plan_mod, "prepare", "prepare (plan)")
    # the solver's own modules import run functions by attribute, so the wrappers are seen
    for dt, disp in ((0.5, True), ("auto", True), (0.5, "read"), ("auto", "read"), (0.5, False), ("auto", False)):
        s = sc.replace(integrator={"dt": dt}, output={"displacements": bool(disp)})
        run_mod.run(plan_of(s))
        ACC.clear()
        t = CLOCK()
        for _ in range(reps):
            r = run_mod.run(plan_of(s))
            if disp == "read":  # a modal run's history is formed on this first read
                r.displacements
        total = CLOCK() - t
        report(f"paper-case-1 modal, dt = {dt}, displacements {disp} (wrapped)", total, reps, lines)
    for mod, name, f in saved:
        setattr(mod, name, f)


def sparse_profile(lines, sizes, reps_small):
    from rheobatch.kernels import implicit as ki
    from rheobatch.solvers import pardiso, sparse
    for n in sizes:
        base = rb.scene.preset_dict("paper-case-1")
        base["integrator"] = {"dt": 0.5, "solver": "sparse"}
        base["mesh"] = {"nodes": [n] * 3, "spacing": [0.04 / (n - 1)] * 3}
        sc = rb.from_dict(base)
        plan = prepare(sc)
        run(plan)  # warm: pattern, analysis, compile
        t = CLOCK()
        res = run(plan)
        wall = CLOCK() - t
        steps_n = res.steps[0]
        saved = []
        for mod, name, label in ((ki, "_begin", "element passes: _begin (rhs)"),
                                 (ki, "_end", "element passes: _end (update, record)"),
                                 (ki, "_run", "compiled loop _run (ldl: passes + solves)"),
                                 (ki, "_run_library", "compiled loop _run_library (passes + solves)"),
                                 (pardiso.PardisoPattern, "solve", "triangular solves (PARDISO)"),
                                 (pardiso.PardisoPattern, "factor", "factorization (PARDISO)"),
                                 (sparse._LibraryFactor, "solve", "triangular solves (SuperLU)"),
                                 (sparse, "ldl_factor", "factorization (LDL)"),
                                 (sparse, "_stepped", "stepped loop (total)")):
            f = getattr(mod, name, None)
            if f is None:
                continue
            saved.append((mod, name, f))
            wrap(mod, name, label)
        ACC.clear()
        t = CLOCK()
        run(plan)
        total = CLOCK() - t
        extra = []
        b = ACC.get("element passes: _begin (rhs)")
        e = ACC.get("element passes: _end (update, record)")
        sol = ACC.get("triangular solves (PARDISO)") or ACC.get("triangular solves (SuperLU)")
        for mod, name, f in saved:
            setattr(mod, name, f)
        if b and e:
            compiled = compiled_passes(plan, steps_n)
            per_call = (b[0] + e[0]) / steps_n
            extra.append(("  element passes, compiled (no dispatch)", compiled))
            extra.append(("  dispatch + wrapper (begin/end calls - compiled)", per_call * steps_n - compiled))
            if sol:
                extra.append(("  solves per step [ms]", sol[0] / steps_n))
        lines.append(f"\ncube {n}^3: {len(plan.free_sets[0])} free DOFs, solver {res.solver}, {steps_n} steps, "
                     f"unwrapped warm run {wall:.3f} s")
        report(f"cube {n}^3 sparse (wrapped)", total, 1, lines, extra)


def compiled_passes(plan, n_steps):
    """Seconds for n_steps of _begin + _end inside one compiled call (no solve: the solution is
    left as it is), the element passes' own cost without dispatch."""
    from rheobatch.kernels import implicit as ki
    from rheobatch.solvers import common
    mat = plan.scene.material
    segs = plan.steps_for(mat)
    bal = common.balance(plan, mat)
    mdl = common.model(plan, mat, segs, bal)
    steps_ = common.steps_arrays(plan, segs)
    st = common.state(plan, mat)
    m = plan.mesh
    w = ki.work(m.n_elem, m.n_dof, m.dim, max(len(f) for f in plan.free_sets))
    w.sol[:] = 0.0
    rec = common.record(plan, False)
    geo = common.geometry(m)
    mass = common.lumped_mass(plan, mat)
    _passes_loop(geo, mdl, steps_, mass, st, rec, w, 3)
    st = common.state(plan, mat)
    rec = common.record(plan, False)
    t = CLOCK()
    _passes_loop(geo, mdl, steps_, mass, st, rec, w, n_steps)
    return CLOCK() - t


@numba.njit
def _passes_loop(geo, mdl, steps, mass, st, rec, w, limit):
    io = np.int64(1)
    done = 0
    for s in range(steps.n_steps.shape[0]):
        for n in range(steps.n_steps[s]):
            if done == limit:
                return done
            _BEGIN(geo, mdl, steps, mass, s, n, st, w)
            io = _END(geo, mdl, steps, s, n, True, st, rec, w, io, 0.0, 1.0)
            done += 1
    return done


def fit_profile(lines, reps):
    from rheobatch.updating import Data, FitOptions, fit
    from rheobatch.updating import problem
    from rheobatch import runner
    sc = rb.preset("paper-case-1")
    r = rb.simulate(sc)
    d = Data(times=r.times, forces=r.normal, nodes=r.support_nodes,
             u_final=r.u_final)
    fit(sc, d, FitOptions())
    saved = []
    for mod, name, label in ((problem._Problem, "jacobian", "Jacobians"),
                             (problem._Problem, "residual", "residuals (incl. their runs)"),
                             (runner, "run", "forward runs (runner.run)")):
        f = getattr(mod, name)
        saved.append((mod, name, f))
        wrap(mod, name, label)
    import rheobatch.forward as fw
    ACC.clear()
    t = CLOCK()
    for _ in range(reps):
        res = fit(sc, d, FitOptions())
    total = CLOCK() - t
    for mod, name, f in saved:
        setattr(mod, name, f)
    lines.append(f"\npaper-case-1 fit (per-node forces + final displacements): {res.n_forward_runs} forward runs, "
                 f"{res.n_jacobians} Jacobians")
    report("paper-case-1 fit (wrapped)", total, reps, lines)
    del fw


def batch_profile(lines, reps):
    """A forked batch of paper case 2 (dt 0.5 s, one Poisson ratio, random E, c1, c2) on 2
    threads: CPU ms per batch of this process's parts and of the worker's, their page faults
    (about 4 us each here), and the 1-thread batch beside it."""
    import json
    import resource
    import tempfile

    import multiprocessing.process as mpp

    from rheobatch import forked
    from rheobatch.batch import simulate_batch
    from rheobatch.solvers import modal
    sc = rb.preset("paper-case-2").replace(integrator={"dt": 0.5})
    faults = lambda: resource.getrusage(resource.RUSAGE_SELF).ru_minflt  # noqa: E731
    saved = []
    for mod, name, label in ((type(sc), "material_with", "materials (Scene.material_with, every set)"),
                             (forked, "map_sets", "forked.map_sets: set 0 to the last row"),
                             (mpp.BaseProcess, "start", "  the fork (Process.start)"),
                             (forked, "_sets", "  the sets this process claimed"),
                             (getattr(forked, "_Push", None), "__call__", "    rows written into the parent's arrays"),
                             (forked, "_receive", "  the worker's values (pipe)")):
        if mod is not None:
            saved.append((mod, name, wrap(mod, name, label)))
    per_set = []
    run_set = modal.run_set

    def timed_set(*a):
        t = CLOCK()
        f0 = faults()
        try:
            return run_set(*a)
        finally:
            per_set.append((CLOCK() - t, faults() - f0))
    modal.run_set = timed_set
    saved.append((modal, "run_set", run_set))
    report_file = tempfile.mktemp(prefix="profile-worker-")
    work = forked._work

    def worker(*a):  # the worker's own timers, written for this process to read
        ACC.clear()
        per_set.clear()
        f0, t = faults(), CLOCK()
        try:
            work(*a)
        finally:
            Path(report_file).write_text(json.dumps(dict(acc=dict(ACC), whole=CLOCK() - t, faults=faults() - f0,
                                                         sets=per_set)))
    forked._work = worker
    saved.append((forked, "_work", work))
    rng = np.random.default_rng(0)
    for n in (64, 256):
        params = [dict(E=float(e), c1=float(c1), c2=float(c2), poisson=0.35)
                  for e, c1, c2 in zip(rng.uniform(100, 500, n), rng.uniform(50, 400, n), rng.uniform(200, 900, n))]
        simulate_batch(sc, params, threads=1)
        simulate_batch(sc, params, threads=2)
        one, rows, serial = [], [], []
        for _ in range(reps):
            time.sleep(0.3)  # OpenBLAS's re-created pool asleep again (bench_paper_cube.PAUSE)
            per_set.clear()
            t = CLOCK()
            simulate_batch(sc, params, threads=1)
            one.append(CLOCK() - t)
            serial.append(np.median([x[0] for x in per_set]))
            time.sleep(0.3)
            ACC.clear()
            per_set.clear()
            f0, t = faults(), CLOCK()
            simulate_batch(sc, params, threads=2)
            total, flt = CLOCK() - t, faults() - f0
            getattr(forked, "_reap", lambda: None)()  # the worker has written its timers once it exited
            rows.append((total, flt, {k: list(v) for k, v in ACC.items()}, list(per_set), json.loads(Path(report_file).read_text())))
        total, flt, acc, mine, wk = min(rows, key=lambda r: max(r[0], r[4]["whole"]))
        lines.append(f"\n## forked batch, {n} sets (2 processes; the run with the smallest max(this process, the "
                     f"worker) of {reps}): this process {total * 1e3:.1f} ms CPU ({flt} page faults), the worker "
                     f"{wk['whole'] * 1e3:.1f} ms ({wk['faults']} faults); the 1-thread batch {min(one) * 1e3:.1f} ms "
                     f"(best of {reps}): bound {min(one) / max(total, wk['whole']):.2f}")
        lines.append(f"{'part (this process)':<52}{'ms':>9}{'calls':>7}")
        for k, (tk, c) in sorted(acc.items(), key=lambda kv: -kv[1][0]):
            lines.append(f"{k:<52}{tk * 1e3:>9.2f}{c:>7}")
        for who, sets in (("this process", mine[1:]), ("the worker", wk["sets"])):
            if sets:
                ts = [x[0] for x in sets]
                lines.append(f"modal sets of {who}: {len(sets)}, the first after the fork {ts[0] * 1e3:.2f} ms "
                             f"({sets[0][1]} faults), the others median {np.median(ts[1:]) * 1e3:.2f} ms "
                             f"({np.median([x[1] for x in sets[1:]]):.0f} faults)")
        lines.append(f"set 0 (before the fork) {mine[0][0] * 1e3:.2f} ms; the 1-thread batch's sets median "
                     f"{min(serial) * 1e3:.2f} ms")
        for k, (tk, c) in sorted(wk["acc"].items(), key=lambda kv: -kv[1][0]):
            lines.append(f"{'worker: ' + k.strip():<52}{tk * 1e3:>9.2f}{c:>7}")
    for mod, name, f in saved:
        setattr(mod, name, f)
    Path(report_file).unlink(missing_ok=True)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sparse", type=int, nargs="*", default=[9, 13])
    ap.add_argument("--reps", type=int, default=10)
    ap.add_argument("--only", nargs="*", default=["modal", "sparse", "fit"],
                    choices=["modal", "sparse", "fit", "batch"])
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    root = Path(rb.__file__).resolve().parent.parent
    commit = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip()
    lines = [f"# profile_paths: rheobatch from {root} at {commit}", f"$ python benchmarks/profile_paths.py "
             + " ".join(sys.argv[1:]), f"load average at start: {os.getloadavg()}", "one thread (numba, BLAS)"]
    with threadpool_limits(1):
        if "batch" in a.only:  # first: numba's thread pool unstarted, so the batch forks (forked.usable)
            batch_profile(lines, max(2, a.reps // 5))
        numba.set_num_threads(1)
        if "modal" in a.only:
            modal_profile(lines, a.reps)
        if "sparse" in a.only:
            sparse_profile(lines, a.sparse, a.reps)
        if "fit" in a.only:
            fit_profile(lines, max(1, a.reps // 5))
    lines.append(f"\nload average at end: {os.getloadavg()}")
    text = "\n".join(lines)
    print(text)
    if a.out:
        Path(a.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
