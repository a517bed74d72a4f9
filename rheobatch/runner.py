"""run(plan, materials) -> BatchResult: every forward run goes through here; a single run is a
batch of one.

The plan's integrator method picks its solvers from SOLVERS (solvers.base describes the
protocol they follow); the first that applies runs every material.  Every set then passes the
same checks (finite results, no inverted element at any phase end).  Sets run one per thread
(the kernels release the GIL), or for a large modal batch in forked processes (rheobatch.forked:
its Python set-up holds the GIL), each from start to end, so results do not depend on the
thread count.
"""
from __future__ import annotations

import functools
import importlib
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from . import config, forked
from ._cache import one_blas_thread
from .errors import InputError, SimulationError
from .models import Material, finite
from .result import BatchResult, Deferred
from .solvers import common
from .solvers.base import SetOutput, SetStats

# The solvers of each integrator method, in order of preference: the NAME of a module of
# rheobatch.solvers (imported when considered: a modal run loads no sparse kernels)
SOLVERS = {
    "closed-form": ("closed-form",),
    "semi-implicit": ("modal", "sparse", "large-strain"),
    "quasi-static": ("modal", "sparse", "large-strain"),
    "explicit": ("explicit",),
    "reference": ("reference",),
}


def solver_module(name: str):
    """The module of rheobatch.solvers whose NAME is name."""
    return importlib.import_module(f".solvers.{name.replace('-', '_')}", __package__)


def solver_for(plan, materials):
    """The solver module that runs this plan: the first of SOLVERS[plan.method] that applies,
    or the one integrator.solver names (an InputError when it does not apply)."""
    names = SOLVERS.get(plan.method)
    if names is None:  # pragma: no cover
        raise InputError("integrator.method", f"unknown method {plan.method!r}")
    want = plan.scene.integrator.solver
    if want in names:
        why = solver_module(want).applies(plan, materials)
        if why is not None:
            others = " or ".join(f"'{n}'" for n in (*names, "auto")
                                 if n != want and (n == "auto" or solver_module(n).applies(plan, materials) is None))
            raise InputError("integrator.solver", f"'{want}' {why}; use {others}")
        return solver_module(want)
    for name in names:
        mod = solver_module(name)
        why = mod.applies(plan, materials)
        if why is None:
            return mod
    raise SimulationError(f"{name} {why}")


def run(plan, materials: list[Material] | None = None, threads: int = 1, store_u: bool | None = None,
        extrapolate: bool = True, fail: str = "raise", loop: str = "numba") -> BatchResult:
    """Run the plan once per material (default: the scene's) -> BatchResult (times [s],
    forces [N], u_final [m]).  store_u: keep the displacement history [m] (default: the
    scene's output.displacements).  fail = "raise" raises the first failed set's reason
    (SimulationError); "record" marks it not ok in the result.  loop: the modal solver's time
    loop, "numba" (the default: the same bits in every process; it releases the GIL, so sets
    run on parallel threads), "numpy" or "auto" (numpy for small runs, which end before numba
    would have started: the command line's single run asks for it; modal_numpy.choose).
    threads: how many sets run at once, on threads, or for a large modal batch in forked
    processes where that is safe (rheobatch.forked: the sets' Python set-up holds the GIL)."""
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
    errors: list = [common.material_error(plan, mat) for mat in materials]
    if fail == "raise" and any(errors):
        raise SimulationError(next(e for e in errors if e))
    solver = solver_for(plan, materials)
    defer = store_u and getattr(solver, "DEFERS_HISTORY", False)  # the history formed when it is read
    rows = common.u_rows(plan, store_u and not defer)
    n_u = int(rows.max()) + 1
    fork = forked.usable(solver.NAME, B, threads)
    zeros = forked.zeros if fork else np.zeros  # a forked batch's outputs untouched before its fork
    forces = zeros((B, nt, nrec))
    disp = zeros((B, n_u, m.n_dof))
    end_rows = rows[common.phase_end_indices(plan)]  # rows keep every phase end

    def one(i) -> tuple:
        """(stats, why the set failed or None, its peak nominal strain): the set and its checks
        (finite results, no inverted element at a phase end), on the set's own thread or
        process."""
        if errors[i] is not None:
            return SetStats(), errors[i], 0.0
        out = SetOutput(forces[i], disp[i], rows, extrapolate=extrapolate, loop=loop, defer_history=defer)
        st = solver.run_set(plan, materials[i], out)
        if not (np.isfinite(forces[i]).all() and np.isfinite(disp[i]).all()
                and (st.history is None or st.history.finite())):
            return st, f"non-finite result ({method}: unstable run)", 0.0
        why, peak = common.phase_end_checks(plan, disp[i][end_rows], not plan.effects.large_strain,
                                            kernel=None if loop == "auto" else loop == "numba")
        return st, why, peak

    done = _map(one, B, threads, [forces, disp] if fork else None)
    stats: list[SetStats] = [st for st, _, _ in done]
    errors = [why for _, why, _ in done]
    ok = np.array([e is None for e in errors])
    strain = max([0.0] + [peak for _, why, peak in done if why is None])  # the small-strain sets' peak
    if fail == "raise" and not ok.all():
        raise SimulationError(errors[int(np.flatnonzero(~ok)[0])])
    warnings = []
    nus = [b.poisson for mat in materials for r in mat.regions for b in r.branches]
    if max(nus) > config.LOCKING_POISSON:
        warnings.append(f"Poisson ratio {max(nus):g} > {config.LOCKING_POISSON}: linear simplices lock volumetrically; "
                        "forces are too stiff on coarse meshes")
    warnings.extend(sc.warnings)
    if finite.strain_warning(strain):
        warnings.append(finite.strain_warning(strain))
    extra = [st.extra for st in stats]
    for i, ex in enumerate(extra):
        g = ex.get("graded_start") or {}
        if g.get("doublings") and g["error_estimate"] > g["tolerance"]:
            warnings.append(f"{f'set {i}: ' if B > 1 else ''}dt = auto reached an estimated force error of "
                            f"{g['error_estimate']:.2g} after "
                            f"{g['doublings']} step doublings, above integrator.tolerance {g['tolerance']:g}")
    d = m.dim
    u_final = disp[:, rows[-1]].reshape(B, -1, d) if rows[-1] >= 0 else np.zeros((B, m.n_nodes, d))
    return BatchResult(
        times=plan.times, support_nodes=sc.boundary.support, forces=forces.reshape(B, nt, -1, d), u_final=u_final,
        displacements=(Deferred([st.history for st in stats], disp, rows, (B, nt, m.n_nodes, d)) if defer
                       else disp.reshape(B, nt, -1, d)) if store_u else None, method=method,
        solver=next((st.label for st in stats if st.label), solver.NAME), effects=dict(_effects_dict(plan.effects)),
        wall_time=time.perf_counter() - t0, ok=ok,
        errors=errors, steps=[st.steps for st in stats], dt=[st.dt for st in stats],
        phases=[dict(name=p.name, t0=p.t0, duration=p.duration, n_out=len(p.out_times)) for p in plan.phases],
        notes=list(plan.notes), warnings=warnings, axis=sc.boundary.axis,
        direction=sc.boundary.direction, extra=extra)


@functools.lru_cache(maxsize=64)
def _effects_dict(effects) -> dict:
    """effects.as_dict() of a frozen Effects, formed once (dataclasses.asdict costs ~0.1 ms a
    run); callers take a copy."""
    return effects.as_dict()


def _map(fn, n: int, threads: int, forked_rows: list | None = None) -> list:
    """[fn(i) for i < n], on up to `threads` threads, or processes (forked.map_sets) when
    forked_rows names the arrays whose row i fn(i) writes; BLAS on one thread throughout, so
    dense results (eigendecompositions, products) are the same whatever the thread count."""
    with one_blas_thread():
        if threads <= 1 or n <= 1:
            return [fn(i) for i in range(n)]
        def in_batch(i):  # a per-thread BLAS limit (MKL) is this thread's own to set
            with common.batch_thread(), one_blas_thread():
                return fn(i)

        def on_threads(first: int = 0) -> list:
            with ThreadPoolExecutor(max_workers=threads) as pool:
                return list(pool.map(in_batch, range(first, n)))
        return on_threads() if forked_rows is None else forked.map_sets(fn, n, threads, forked_rows, on_threads)
