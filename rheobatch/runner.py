"""run(plan, materials) -> BatchResult: every forward run goes through here; a single run is a
batch of one.

For each material: its step plan (plan.steps_for), its coefficient table and masses, then the
plan's integrator with the solver that fits (modal for small uniform bodies, sparse for any
body, or the closed form, explicit and reference integrators).  Every set passes the same
checks (finite results, no inverted element at any phase end).  Sets run one per thread
(the kernels release the GIL), each from start to end, so results do not depend on the
thread count.
"""
from __future__ import annotations

import math
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from ._cache import one_blas_thread
from .errors import InputError, SimulationError
from .models import Material
from .plan import MAX_DOUBLINGS, doubling_order, halved, needs_doubling
from .result import BatchResult
from .solvers import common

LOCKING_POISSON = 0.49


def solver_for(plan, materials) -> str:
    """'modal' or 'sparse' for time-stepped runs (integrator.solver; 'auto' takes modal where
    it applies and is faster)."""
    from .solvers import modal
    want = plan.scene.integrator.solver
    if want == "sparse":
        return "sparse"
    why = modal.eligible(plan, materials)
    if why is None:
        return "modal"
    if want == "modal":
        raise InputError("integrator.solver", f"'modal' needs a uniform body ({why}); use 'sparse' or 'auto'")
    return "sparse"


def run(plan, materials: list[Material] | None = None, threads: int = 1, store_u: bool | None = None,
        extrapolate: bool = True, fail: str = "raise", loop: str = "numba") -> BatchResult:
    """Run the plan once per material (default: the scene's) -> BatchResult (times [s],
    forces [N], u_final [m]).  store_u: keep the displacement history [m] (default: the
    scene's output.displacements).  fail = "raise" raises the first failed set's reason
    (SimulationError); "record" marks it not ok in the result.  loop: the modal solver's time
    loop, "numba" (batches: it releases the GIL, so sets run on parallel threads), "numpy" or
    "auto" (numpy for small runs, which end before numba has started: simulate() uses it)."""
    t0 = time.perf_counter()
    sc = plan.scene
    materials = [sc.material] if materials is None else list(materials)
    if not materials:
        raise InputError("materials", "need at least one material")
    for mat in materials:
        if len(mat.regions) != len(sc.regions):
            raise InputError("material", f"needs {len(sc.regions)} regions (got {len(mat.regions)})")
    store_u = sc.output.displacements if store_u is None else store_u
    method = plan.method
    m = plan.mesh
    B, nt, nrec = len(materials), len(plan.times), len(plan.record_dofs)
    forces = np.zeros((B, nt, nrec))
    rows = common.u_rows(plan, store_u)
    n_u = int(rows.max()) + 1
    disp = np.zeros((B, n_u, m.n_dof))
    ok = np.ones(B, bool)
    errors: list = [None] * B
    steps: list = [0] * B
    dts: list = [[]] * B
    extra: list = [{} for _ in range(B)]
    solver = None
    if method == "closed-form":
        from .solvers import closed_form
        solver = closed_form.SOLVER
        for i, mat in enumerate(materials):
            extra[i] = closed_form.run_set(plan, mat, rows, forces[i], disp[i])
    elif method in ("semi-implicit", "quasi-static"):
        solver = solver_for(plan, materials)
        backend = None
        if solver == "sparse":
            from .solvers import sparse
            backend = sparse.choose_backend(plan)

        def stepped(mat, segs, bal, f_out, u_out):
            coef = common.coefficient_table(plan, mat, segs, bal)
            t_out, stats = _time_step(plan, mat, segs, coef, solver, backend, extrapolate, rows, f_out, u_out, loop)
            common.check_times(plan, t_out)
            return stats

        def one(i):
            mat = materials[i]
            segs = plan.steps_for(mat)
            bal = common.balance(plan, mat)
            stats = stepped(mat, segs, bal, forces[i], disp[i])
            grading = _grading(plan, mat, segs)
            if needs_doubling(plan, mat):
                segs, stats, grading = _doubled(plan, mat, segs, bal, stepped, stats, forces[i], disp[i])
            steps[i] = sum(s.n_steps for s in segs)
            dts[i] = _phase_steps(plan, segs)
            extra[i] = dict(balance=bal, iv_update=sc.integrator.iv_update, graded_start=grading, **stats)

        _map(one, B, threads)
        if solver == "sparse":
            solver = f"sparse ({backend})"
    elif method == "explicit":
        from .solvers import explicit
        solver = "element kernels (symplectic Euler)"
        for i, mat in enumerate(materials):
            forces[i], disp[i], steps[i], dts[i], extra[i] = explicit.run_set(plan, mat, rows)
    elif method == "reference":
        from .solvers import reference
        for i, mat in enumerate(materials):
            forces[i], disp[i], steps[i], extra[i] = reference.run_set(plan, mat, rows)
        solver = extra[0].get("solver")
    else:  # pragma: no cover
        raise InputError("integrator.method", f"unknown method {method!r}")

    for i in range(B):
        if not (np.all(np.isfinite(forces[i])) and np.all(np.isfinite(disp[i]))):
            ok[i], errors[i] = False, f"non-finite result ({method}: unstable run)"
            continue
        snaps = {k: disp[i][rows[k]] for k in common.phase_end_indices(plan)}  # rows keep every phase end
        why = common.inversion_error(plan, snaps)
        if why:
            ok[i], errors[i] = False, why
    if fail == "raise" and not ok.all():
        raise SimulationError(errors[int(np.flatnonzero(~ok)[0])])
    warnings = []
    nus = [b.poisson for mat in materials for r in mat.regions for b in r.branches]
    if max(nus) > LOCKING_POISSON:
        warnings.append(f"Poisson ratio {max(nus):g} > {LOCKING_POISSON}: linear simplices lock volumetrically; "
                        "forces are too stiff on coarse meshes")
    warnings.extend(sc.warnings)
    for i, ex in enumerate(extra):
        g = ex.get("graded_start") or {}
        if g.get("doublings") and g["error_estimate"] > g["tolerance"]:
            warnings.append(f"{f'set {i}: ' if B > 1 else ''}dt = auto reached an estimated force error of {g['error_estimate']:.2g} after "
                            f"{g['doublings']} step doublings, above integrator.tolerance {g['tolerance']:g}")
    d = m.dim
    u_final = disp[:, rows[-1]].reshape(B, -1, d) if rows[-1] >= 0 else np.zeros((B, m.n_nodes, d))
    effects = dict(sc.effects.as_dict(), inertia=plan.inertia)
    return BatchResult(
        times=plan.times, bottom_nodes=sc.boundary.support, forces=forces.reshape(B, nt, -1, d), u_final=u_final,
        displacements=disp.reshape(B, nt, -1, d) if store_u else None, method=method, solver=solver,
        effects=effects, wall_time=time.perf_counter() - t0, ok=ok, errors=errors, steps=steps, dt=dts,
        phases=[dict(name=p.name, t0=p.t0, duration=p.duration, n_out=len(p.out_times)) for p in plan.phases],
        notes=list(plan.notes), warnings=warnings, axis=sc.boundary.axis,
        direction=sc.boundary.direction, extra=extra)


def _doubled(plan, mat, segs, bal, stepped, stats, f_out, u_out):
    """Halve every step until the support-force history moves by at most the tolerance times
    (2^p - 1) (the finer run's error for a scheme of order p).  Keeps the finest run in f_out,
    u_out and returns its steps, stats and record."""
    axis = plan.scene.boundary.axis
    d = plan.mesh.dim
    total = lambda f: f.reshape(len(f), -1, d)[:, :, axis].sum(axis=1)  # noqa: E731
    p = doubling_order(plan)
    tol = plan.tolerance
    est, prev = math.inf, 0.0  # no shrink can be seen after the first halving
    steps_all = sum(s.n_steps for s in segs)
    for k in range(1, MAX_DOUBLINGS + 1):
        segs = halved(segs)
        f2, u2 = np.zeros_like(f_out), np.zeros_like(u_out)
        stats = stepped(mat, segs, bal, f2, u2)
        steps_all += sum(s.n_steps for s in segs)
        a, b = total(f_out), total(f2)
        est = float(np.max(np.abs(b - a)) / max(np.max(np.abs(b)), 1e-300) / (2**p - 1))
        f_out[...], u_out[...] = f2, u2
        # Richardson holds only once the runs converge: a change that did not shrink since the
        # last halving is pre-asymptotic (the graded start's and the coarse steps' errors can
        # cancel; measured 5 x underestimates on the bias grid), unless it is far below tol
        if est <= tol and (est <= tol / 10 or est <= 0.75 * prev):
            break
        prev = est
    grading = dict(_grading(plan, mat, segs), error_estimate=est, doublings=k, steps_all_runs=steps_all,
                   error_check=f"step doubling (order {p})")
    return segs, stats, grading


def _map(fn, n: int, threads: int):
    """fn(i) for i < n, on up to `threads` threads; BLAS on one thread throughout, so dense
    results (eigendecompositions, products) are the same whatever the thread count."""
    with one_blas_thread():
        if threads <= 1 or n <= 1:
            for i in range(n):
                fn(i)
            return
        with ThreadPoolExecutor(max_workers=threads) as pool:
            list(pool.map(fn, range(n)))


def _time_step(plan, mat, segs, coef, solver, backend, extrapolate, rows, f_out, u_out, loop) -> np.ndarray:
    if solver == "modal":
        from .solvers import modal
        t_out, ran = modal.run_set(plan, mat, segs, coef, extrapolate, rows, f_out, u_out, loop)
        return t_out, {"time_loop": ran}
    from .solvers import sparse
    mass = common.lumped_mass(plan, mat) if plan.inertia else None
    rec = common.Record(plan.record_dofs, np.zeros(len(plan.times)), f_out, u_out, rows)
    stats = sparse.run_set(plan, mat, segs, coef, mass, extrapolate, rec, backend)
    return rec.t_out, stats


def _phase_steps(plan, segs) -> list:
    """The main step of each phase [s]: that of the segment covering the most of its time (the
    graded start can hold more steps, of a fraction of the length, than the rest of a phase)."""
    out = []
    for p in plan.phases:
        mine = [s for s in segs if s.name == p.name]
        out.append(max(mine, key=lambda s: s.n_steps * s.dt).dt if mine else None)
    return out


def _grading(plan, mat, segs) -> dict | None:
    """The step plan's record: its finest and coarsest steps, and with dt = auto the tolerance
    and the rule's error estimate."""
    multi = [s for s in segs if s.n_steps > 1]
    out = dict(segments=len(segs), coarse_step_s=max(s.dt for s in segs),
               fine_step_s=min(s.dt for s in multi) if multi else None)
    if plan.tolerance is not None:
        out.update(tolerance=plan.tolerance, error_estimate=plan.error_estimate(mat))
    return out


def simulate(scene, method: str | None = None, dt: float | None = None):
    """One forward run of a scene -> SimResult (method and dt override the scene's integrator)."""
    from .plan import prepare
    plan = prepare(scene, method, dt)
    res = run(plan, loop="auto")
    return res.single(0)
