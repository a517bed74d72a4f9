"""How a run steps: the one owner of the step plan.

- The record rule: step n (0-based) of a segment ends on a record time where is_record(n,
  rec, rec_off); rec = NEVER never records.  The plan, the kernels' set-up (record_arrays), the
  numpy modal loop and the numba kernels (kernels.passes._is_record compiles this function)
  all use it.
- Segments: each phase cut at its output intervals into equal steps no longer than the
  requested step (base_segments); the step is capped at the output interval.
- dt = "auto" (requested_step, auto_step, auto_grading, predicted_error): the coarse step and
  the fine steps after each phase start for a tolerance.
- Graded starts: with inertia every phase starts with geometrically growing steps (ramped,
  start_grading); quasi-static dt = "auto" phases start with fine steps (fine_start).
- for_material(plan, material): the step plan one material runs (frozen for model updating).
- The step-doubling check of dt = "auto" (run_checked, halved, needs_doubling), and freeze():
  a plan with one material's checked step plan for every material (model updating).
- The record of what ran (grading, phase_steps).
"""
from __future__ import annotations

import math
import weakref
from dataclasses import dataclass, replace

import numpy as np

from . import config
from .errors import SimulationError
from .models import Material

NEVER = 2**62
RAMP_LEVELS = 6
FINE_PER_RETARDATION = 8  # fine start steps <= c1/E / 8
FINE_RETARDATIONS = 6  # ... for 6 c1/E after each phase start (the lag has decayed to 0.25 %)


def is_record(n, rec, rec_off):
    """Whether step n (0-based; int or int array) of a segment with (rec, rec_off) ends on a
    record time: every rec-th step, counted from rec_off steps before the segment start."""
    return (n + 1 + rec_off) % rec == 0


def n_records(n_steps: int, rec: int, rec_off: int) -> int:
    """How many of a segment's n_steps steps end on a record time (is_record counted)."""
    return (n_steps + rec_off) // rec - rec_off // rec


def record_arrays(segs) -> tuple[np.ndarray, np.ndarray]:
    """(rec, rec_off) of the segments as int64 arrays: the record rule's inputs for the kernels."""
    return np.array([s.rec for s in segs], np.int64), np.array([s.rec_off for s in segs], np.int64)


def record_times(segs) -> np.ndarray:
    """Record times [s] of a segment list, computed from the counts (for checking kernels)."""
    t = [0.0]
    for q in segs:
        n = np.arange(q.n_steps)
        t.extend(q.t0 + (n[is_record(n, q.rec, q.rec_off)] + 1) * q.dt)
    return np.array(t)



@dataclass(frozen=True, eq=False)
class Segment:
    """A run of equal steps within one phase (the kernels' unit of work)."""

    name: str  # the phase's name
    t0: float  # [s] start
    duration: float  # [s]
    free: np.ndarray  # free DOF ids (sorted)
    vc: np.ndarray  # (ndof,) prescribed velocity of constrained DOFs [m/s]
    gc0: np.ndarray  # (ndof,) prescribed position of constrained DOFs at t0 [m]
    n_steps: int
    rec: int  # records after step n where is_record(n, rec, rec_off); NEVER: no record
    rec_off: int = 0
    cont: bool = False  # continues the previous segment of the same phase
    free_id: int = 0  # index of the free set (plan.free_sets)

    @property
    def dt(self) -> float:
        return self.duration / self.n_steps

    @property
    def n_out(self) -> int:
        return n_records(self.n_steps, self.rec, self.rec_off)




def base_segments(phases, free_sets, dt: float, out_dt: float) -> tuple[list, bool, bool, bool]:
    """(segments, capped, shortened, uneven): every phase cut at its output intervals into
    equal steps no longer than dt [s].  capped: dt exceeds an output interval (the step is the
    interval there); shortened: dt does not divide an interval; uneven: out_dt [s] does not
    divide a phase (its last interval is shorter)."""
    base = []
    capped = shortened = uneven = False
    total = sum(p.duration for p in phases) / dt
    if not total <= config.MAX_RUN_STEPS:
        raise SimulationError(f"a step of {dt:.3g} s needs {total:.3g} steps over the run, more than any run can take "
                              f"(at most {config.MAX_RUN_STEPS:g}); with dt = auto the body relaxes too fast for "
                              "its protocol: check the material values, or set integrator.dt")
    for p in phases:
        rel = p.out_times
        intervals = np.diff(np.concatenate([[0.0], rel]))
        # np.allclose(intervals, out_dt, rtol=1e-9, atol=0) as one comparison (allclose costs
        # ~30 us a call, and this runs per phase of every run's set-up)
        dev = np.abs(intervals - out_dt) <= 1e-9 * abs(out_dt)
        even = bool(dev.all())
        uneven |= not even
        n_main = len(rel) if even else len(rel) - 1
        parts = [(len(rel), p.duration / len(rel), p.duration)] if even else \
            [(n_main, out_dt, n_main * out_dt), (1, p.duration - n_main * out_dt, p.duration - n_main * out_dt)]
        if not even and not dev[:-1].all():
            parts = _runs(intervals)  # record times of a table's own samples (rheobatch.protocols)
        free = free_sets[p.free_id]
        t0 = p.t0
        for n_int, length, span in parts:
            if n_int == 0:
                continue
            sub = max(1, int(math.ceil(length / dt * (1 - 1e-12))))
            if dt > length * (1 + 1e-12):
                capped = True
            elif abs(length / sub - dt) > 1e-9 * dt:
                shortened = True
            base.append(Segment(p.name, t0, span, free, p.vc, p.gc0 + p.vc * (t0 - p.t0), n_int * sub, sub, 0,
                                t0 > p.t0, p.free_id))
            t0 += span
    return base, capped, shortened, uneven


def _runs(intervals: np.ndarray) -> list:
    """[(intervals, length, span)] of runs of equal output intervals [s]."""
    out = []
    i = 0
    while i < len(intervals):
        j = i + 1
        while j < len(intervals) and abs(intervals[j] - intervals[i]) <= 1e-9 * intervals[i]:
            j += 1
        span = float(np.sum(intervals[i:j]))
        out.append((j - i, span / (j - i), span))
        i = j
    return out


def requested_step(scene, method: str, inertia: bool, dt) -> tuple[float, float | None]:
    """(coarse step [s], tolerance or None) for integrator.dt = dt (a step [s] or "auto")."""
    tolerance = None
    if dt == "auto":
        # the coarse step is the output interval (shorter for bodies that are not
        # proportional); the accuracy comes from the fine start steps (auto_grading)
        tolerance = scene.integrator.tolerance
        dt = auto_step(scene.material, scene.effects, tolerance, scene.output.dt, inertia)
        if method in ("explicit", "reference", "closed-form"):
            dt = scene.output.dt
    return dt, tolerance


_LAST: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # plan -> (material, its step plan)


def for_material(plan, material) -> tuple:
    """The step plan (segments) for one material: the frozen plan if set, else graded
    phase starts from this material's Voigt retardation times (with inertia).  A run asks for
    it several times (its steps, the grading record, the error estimate), so the last
    material's plan is kept with the plan (materials are frozen values; segments are never
    written to)."""
    if plan.frozen_steps is not None:
        return plan.frozen_steps
    last = _LAST.get(plan)
    if last is not None and last[0] == material:
        return last[1]
    segs = _for_material(plan, material)
    try:
        _LAST[plan] = (material, segs)
    except TypeError:  # pragma: no cover - a plan that cannot be weakly referenced
        pass
    return segs


def _for_material(plan, material) -> tuple:
    # a large body's start in steps of one size (ramped): each size costs a sparse factorization
    uniform = max(len(f) for f in plan.free_sets) > config.UNIFORM_START_MIN_FREE
    if plan.tolerance is not None and plan.method in ("semi-implicit", "quasi-static"):
        fine_step, fine_time = auto_grading(material, plan.effects, plan.inertia, plan.tolerance)
        if plan.inertia:
            return tuple(ramped(list(plan.base), RAMP_LEVELS, fine_step, fine_time, uniform))
        return tuple(fine_start(list(plan.base), fine_step, fine_time))
    if not plan.inertia or plan.method not in ("semi-implicit",):
        return plan.base
    fine_step, fine_time = start_grading(material, plan.effects)
    return tuple(ramped(list(plan.base), RAMP_LEVELS, fine_step, fine_time, uniform))


def error_estimate(plan, material) -> float | None:
    """dt = "auto": the relative force error the step rule predicts (validated against the
    reference integrator on the paper cases and 20 bias-grid points, tests/test_auto_dt.py)."""
    if plan.tolerance is None:
        return None
    return predicted_error(material, plan.effects, plan.inertia, plan)


def freeze(plan, material):
    """The plan with the step plan of `material` used for every material, so a forward map over
    parameters is smooth (model updating); with dt = "auto" halved as many times as a run of
    this material needs to pass its step-doubling check (the map then has the accuracy of the
    data run, and stays smooth)."""
    frozen = replace(plan, frozen_steps=for_material(plan, material))
    if not needs_doubling(plan, material):
        return frozen
    from .runner import run
    res = run(plan, [material], fail="record", store_u=False)  # only its step-doubling record is read
    k = (res.extra[0].get("graded_start") or {}).get("doublings", 0) if res.ok[0] else 0
    return replace(frozen, frozen_steps=halved(frozen.frozen_steps, k))


# The step rule of dt = "auto" (tolerance tau).  Measured against Radau (README, "Accuracy as
# an input"): with inertia, the error after a phase start is the first-order momentum lag,
# about LAG_ERROR / N for fine steps of c1/E / N; quasi-static, the error is that of the
# exponential Voigt recovery, about RECOVERY_ERROR (h E / c1)^2 for a step h; a body that is
# not proportional (regions) adds about SPLIT_ERROR (alpha h)^2 on the coarse steps.
LAG_ERROR = 2.5e-4
RECOVERY_ERROR = 8e-4
SPLIT_ERROR = 3e-4
COARSE_ERROR = 6e-5  # with inertia, a uniform body's coarse steps: about COARSE_ERROR (alpha h)^2
SAFETY = 2.0


def auto_grading(material: Material, effects, inertia: bool, tol: float) -> tuple[float, float]:
    """(fine_step, fine_time) [s] of the start of every phase for a tolerance."""
    taus = material.retardation_times(effects)
    if not taus:
        return math.inf, 0.0
    if inertia:
        # FINE_PER_RETARDATION at the default tolerance and below (the paper cases' estimates
        # then sit within 1e-5 %); a looser tolerance buys coarser start steps
        n = max(4, math.ceil(SAFETY * LAG_ERROR / tol), min(FINE_PER_RETARDATION, math.ceil(8e-4 / tol)))
    else:
        n = max(2, math.ceil(math.sqrt(SAFETY * RECOVERY_ERROR / tol)))
    return min(taus) / n, auto_fine_retardations(tol) * max(taus)


def auto_fine_retardations(tol: float) -> int:
    """How many Voigt retardation times the fine start steps last with dt = "auto": the lag
    they resolve decays as exp(-t E / c1), and what is left of it when the coarse steps take
    over is what those steps get wrong (measured: 10 c1/E puts the paper cases' estimates
    within 1e-5 %, where 6 left case 1's c1 at 1.8e-4 %); one more per factor e below 1e-4,
    one fewer per factor e above."""
    return max(4, 10 + math.ceil(math.log(1e-4 / tol)))


def auto_step(material: Material, effects, tol: float, out_dt: float, inertia: bool = True) -> float:
    """The coarse step [s] of dt = "auto": the output interval, shortened where the body's
    relaxation needs it (with inertia, or a body that is not proportional)."""
    if material.uniform:
        rate = _fastest_rate(material, effects, voigt=False)
        if not inertia or rate == 0:
            return out_dt
        return min(out_dt, math.sqrt(tol / (SAFETY * COARSE_ERROR)) / rate)
    rate = _fastest_rate(material, effects)
    if rate == 0:
        return out_dt
    return min(out_dt, math.sqrt(tol / (SAFETY * SPLIT_ERROR)) / rate)


def _fastest_rate(material: Material, effects, voigt: bool = True) -> float:
    """The fastest relaxation (E / (c1 + c2)) or, with voigt, Voigt recovery (E / c1) rate of
    any branch [1/s]."""
    rates = [0.0]
    for r in material.regions:
        for b in r.branches:
            k, k1, k2 = b.moduli(effects)
            if math.isfinite(k2) and k > 0:
                rates.append(k / (k1 + k2))
            if voigt and k > 0 and k1 > 0:
                rates.append(k / k1)
    return max(rates)


def predicted_error(material: Material, effects, inertia: bool, plan) -> float:
    taus = material.retardation_times(effects)
    segs = for_material(plan, material)
    h = max(s.dt for s in segs)
    fine = min(s.dt for s in segs if s.n_steps > 1) if any(s.n_steps > 1 for s in segs) else h
    err = 0.0
    if taus:
        ratio = fine / min(taus)
        err += LAG_ERROR * ratio if inertia else RECOVERY_ERROR * ratio**2
    if not material.uniform:
        err += SPLIT_ERROR * (_fastest_rate(material, effects) * h) ** 2
    elif inertia:
        err += COARSE_ERROR * (_fastest_rate(material, effects, voigt=False) * h) ** 2
    return float(err)


# The step rule alone does not hold everywhere: a quasi-static body that is not proportional
# (regions) has a recovery error whose coefficient spans 4e-5 to 2e-2 on three two-layer
# bodies, and with inertia a soft, lightly damped body rings after the release (periods of
# about 2 s on the bias grid), which the first-order momentum step damps: 4.6e-3 at the rule's
# steps on one bias-grid point.  So every dt = "auto" run checks itself by step doubling: the
# rule's plan, then halved steps until the change is within the tolerance.


def needs_doubling(plan, material: Material) -> bool:
    """dt = "auto" runs, checked by step doubling (not frozen plans: a fit's forward map must
    keep one step plan)."""
    return plan.tolerance is not None and plan.frozen_steps is None and plan.method in ("semi-implicit",
                                                                                         "quasi-static")


def doubling_order(plan) -> int:
    """Convergence order the step-doubling estimate assumes: 2 quasi-static (measured on two-layer
    bodies), 1 with inertia (the momentum step; measured on the bias grid)."""
    return 1 if plan.inertia else 2


def halved(segs, times: int = 1) -> tuple:
    """The same step plan with every step halved `times` times (records at the same times)."""
    for _ in range(times):  # the constructor, not dataclasses.replace (a third of its cost)
        segs = tuple(Segment(s.name, s.t0, s.duration, s.free, s.vc, s.gc0, 2 * s.n_steps,
                             s.rec if s.rec >= NEVER else 2 * s.rec, 2 * s.rec_off, s.cont, s.free_id) for s in segs)
    return tuple(segs)


def fine_start(segs: list[Segment], fine_step: float, fine_time: float) -> list[Segment]:
    """Quasi-static phases start with steps h/q <= fine_step for fine_time (no graded levels:
    without inertia there is no transient to absorb), then continue at h."""
    if not math.isfinite(fine_step):
        return segs
    out = []
    for p in segs:
        h = p.dt
        j = 0
        while h / 2**j > fine_step * (1 + 1e-12) and j < 20:
            j += 1
        if p.cont or j == 0:
            out.append(p)
            continue
        q = 2**j
        n_full = max(1, min(p.n_steps, int(math.ceil(fine_time / h - 1e-9))))
        out.append(Segment(p.name, p.t0, n_full * h, p.free, p.vc, p.gc0, n_full * q, p.rec * q, 0, False, p.free_id))
        if p.n_steps > n_full:
            t = p.t0 + n_full * h
            out.append(Segment(p.name, t, p.duration - n_full * h, p.free, p.vc, p.gc0 + p.vc * (t - p.t0),
                               p.n_steps - n_full, p.rec, n_full, True, p.free_id))
    return out


def start_grading(material: Material, effects) -> tuple[float, float]:
    """(fine_step, fine_time) [s] of the graded phase start: resolve the body's shortest Voigt
    retardation time c1/E, cover its longest."""
    taus = material.retardation_times(effects)
    if not taus:
        return math.inf, 0.0
    return min(taus) / FINE_PER_RETARDATION, FINE_RETARDATIONS * max(taus)


def ramped(segs: list[Segment], levels: int, fine_step: float = math.inf, fine_time: float = 0.0,
           uniform: bool = False) -> list[Segment]:
    """Graded start of every phase: steps h/2^m, h/2^m, h/2^(m-1), ..., h/(2 q), then steps
    h/q until the first step end at or after fine_time from the phase start, where q is the
    smallest power of two (<= 2^m) with h/q <= fine_step (q = 1: grade up to h/2 only).
    uniform (and q > 1): the graded steps, which sum to h/q, as 2^m / q steps of h/2^m instead,
    a refinement of the same plan with one step size where the graded start has m - log2(q) + 1
    (on a sparse solver each size is a factorization; tests/test_steps.py checks the accuracy).

    With inertia a jump of the prescribed velocity is absorbed by the body within the
    viscous-inertial time 1/c (milliseconds here); a single implicit step of length h spreads
    that momentum over h and spoils the first recorded force, so the steps grow
    geometrically from h/2^m.  The body is then left lagging the quasi-static motion by
    about V/c, and the lag decays over the Voigt retardation time c1/E (0.6 s in the paper
    cases): the first-order momentum step needs steps well below c1/E while it lasts, hence
    the fine segment.  Only a phase's first segment is graded."""
    if levels <= 0:
        return segs
    out = []
    for p in segs:
        if p.cont:
            out.append(p)
            continue
        h = p.dt
        j = 0
        while j < levels and h / 2**j > fine_step * (1 + 1e-12):
            j += 1
        fine_div = 2**j
        lengths = [h / 2**levels] + [h / 2**k for k in range(levels, j, -1)]
        t = p.t0
        if uniform and j > 0:
            out.append(Segment(p.name, t, h / fine_div, p.free, p.vc, p.gc0, 2**levels // fine_div, NEVER, 0, False,
                               p.free_id))
            t += h / fine_div
            lengths = []
        for i, L in enumerate(lengths):
            rec = 1 if (j == 0 and i == len(lengths) - 1 and p.rec == 1) else NEVER
            out.append(Segment(p.name, t, L, p.free, p.vc, p.gc0 + p.vc * (t - p.t0), 1, rec, 0, i > 0, p.free_id))
            t += L
        n_full = 1
        if j > 0:
            n_full = max(1, min(p.n_steps, int(math.ceil(fine_time / h - 1e-9))))
            hf = h / fine_div
            out.append(Segment(p.name, t, n_full * h - hf, p.free, p.vc, p.gc0 + p.vc * (t - p.t0),
                               n_full * fine_div - 1, p.rec * fine_div, 1, True, p.free_id))
            t = p.t0 + n_full * h
        if p.n_steps > n_full:
            out.append(Segment(p.name, t, p.duration - n_full * h, p.free, p.vc, p.gc0 + p.vc * (t - p.t0),
                               p.n_steps - n_full, p.rec, n_full, True, p.free_id))
    return out


def run_checked(plan, material, run, f_out: np.ndarray, u_out: np.ndarray):
    """(segments, stats, record) of one material: run(segs) -> (stats, records) on its step
    plan, checked by step doubling where dt = "auto" asks for it.  The kept (finest) run's
    records fill f_out and u_out (records.fill); the other runs of the check only compare
    their total forces (records.total())."""
    segs = for_material(plan, material)
    stats, records = run(segs)
    record = grading(plan, material, segs)
    if needs_doubling(plan, material):
        segs, stats, record, records = _doubled(plan, material, segs, run, records)
    records.fill(f_out, u_out)
    return segs, stats, record


def _doubled(plan, mat, segs, run, records):
    """Halve every step until the total support force history moves by at most the tolerance
    times (2^p - 1) (the finer run's error for a scheme of order p).  Returns the finest run's
    steps, stats, record and records."""
    p = doubling_order(plan)
    tol = plan.tolerance
    est, prev = math.inf, 0.0  # no shrink can be seen after the first halving
    steps_all = sum(s.n_steps for s in segs)
    a = records.total()
    for k in range(1, config.MAX_STEP_DOUBLINGS + 1):
        segs = halved(segs)
        stats, records = run(segs)
        steps_all += sum(s.n_steps for s in segs)
        b = records.total()
        est = float(np.max(np.abs(b - a)) / max(np.max(np.abs(b)), 1e-300) / (2**p - 1))
        a = b
        # Richardson holds only once the runs converge: a change that did not shrink since the
        # last halving is pre-asymptotic (the graded start's and the coarse steps' errors can
        # cancel; measured 5 x underestimates on the bias grid), unless it is far below tol
        if est <= tol and (est <= tol / 10 or est <= 0.75 * prev):
            break
        prev = est
    record = dict(grading(plan, mat, segs), error_estimate=est, doublings=k, steps_all_runs=steps_all,
                  error_check=f"step doubling (order {p})")
    return segs, stats, record, records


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
        out.update(tolerance=plan.tolerance, error_estimate=error_estimate(plan, mat))
    return out
