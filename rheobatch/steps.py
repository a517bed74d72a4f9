"""How a run steps: the step plan of each material and the step-doubling check of dt = "auto".

run_checked(plan, material, run, f_out, u_out) runs a time-stepping solver's loop `run` on the
material's step plan and, for dt = "auto", halves every step until a step doubling shows the
tolerance is met; it returns the step plan that ran and its record (graded_start).
"""
from __future__ import annotations

import math

import numpy as np

from .plan import MAX_DOUBLINGS, doubling_order, halved, needs_doubling


def run_checked(plan, material, run, f_out: np.ndarray, u_out: np.ndarray):
    """(segments, stats, record) of one material: run(segs, f_out, u_out) -> stats on its step
    plan, checked by step doubling where dt = "auto" asks for it (the finest run is kept in
    f_out, u_out)."""
    segs = plan.steps_for(material)
    stats = run(segs, f_out, u_out)
    record = grading(plan, material, segs)
    if needs_doubling(plan, material):
        segs, stats, record = _doubled(plan, material, segs, run, stats, f_out, u_out)
    return segs, stats, record


def _doubled(plan, mat, segs, run, stats, f_out, u_out):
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
        stats = run(segs, f2, u2)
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
    record = dict(grading(plan, mat, segs), error_estimate=est, doublings=k, steps_all_runs=steps_all,
                  error_check=f"step doubling (order {p})")
    return segs, stats, record


def phase_steps(plan, segs) -> list:
    """The main step of each phase [s]: that of the segment covering the most of its time (the
    graded start can hold more steps, of a fraction of the length, than the rest of a phase)."""
    out = []
    for p in plan.phases:
        mine = [s for s in segs if s.name == p.name]
        out.append(max(mine, key=lambda s: s.n_steps * s.dt).dt if mine else None)
    return out


def grading(plan, mat, segs) -> dict | None:
    """The step plan's record: its finest and coarsest steps, and with dt = auto the tolerance
    and the rule's error estimate."""
    multi = [s for s in segs if s.n_steps > 1]
    out = dict(segments=len(segs), coarse_step_s=max(s.dt for s in segs),
               fine_step_s=min(s.dt for s in multi) if multi else None)
    if plan.tolerance is not None:
        out.update(tolerance=plan.tolerance, error_estimate=plan.error_estimate(mat))
    return out
