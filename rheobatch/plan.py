"""prepare(scene) -> RunPlan: boundary sets -> constrained DOFs, phases, output times, the step
plan, and the choice of integrator and solver.  Everything a run needs that does not depend
on the material values is here; `rheobatch.run.run(plan, materials)` runs it.

Constraints (model notes section 1, generalised to named sets): the support's nodes are fixed
in every axis; the plate's nodes move along the push axis into the body at the push speed
during push, are held during keep and are free along the axis during release; when the
plate is bonded its nodes are also fixed in the other axes for the whole run.  Phases the
scene does not ask for (release off, zero-length keep) are dropped.

Outputs: every output.dt from each phase start, and each phase end (so an output.dt that
does not divide a phase is honoured exactly, with one shorter interval at the phase end).
Steps: each output interval is cut into equal steps no longer than integrator.dt, so the
step is capped at the output interval; the plan records where it capped or shortened it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .errors import InputError
from .models import Material

NEVER = 2**62
RAMP_LEVELS = 6
FINE_PER_RETARDATION = 8  # fine start steps <= c1/E / 8
FINE_RETARDATIONS = 6  # ... for 6 c1/E after each phase start (the lag has decayed to 0.25 %)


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
    rec: int  # record after step n when (n + 1 + rec_off) % rec == 0
    rec_off: int = 0
    cont: bool = False  # continues the previous segment of the same phase
    free_id: int = 0  # index of the free set (plan.free_sets)

    @property
    def dt(self) -> float:
        return self.duration / self.n_steps

    @property
    def n_out(self) -> int:
        return (self.n_steps + self.rec_off) // self.rec - self.rec_off // self.rec


@dataclass(frozen=True, eq=False)
class PhaseSpec:
    name: str
    t0: float
    duration: float
    free_id: int
    vc: np.ndarray
    gc0: np.ndarray
    out_times: np.ndarray  # record times after t0 [s], the phase end last


@dataclass(frozen=True, eq=False)
class RunPlan:
    """What a run of a scene does, prepared once for any number of materials: the integrator
    (method), the phases and their steps [s], the record times `times` [s] (0 first), the
    support and plate DOFs, the coarse step dt_requested [s] (under dt = "auto" the one chosen
    for `tolerance`, the relative force error the steps aim at) and notes on what was changed."""

    scene: object  # rheobatch.scene.Scene
    method: str  # closed-form | semi-implicit | quasi-static | explicit | reference
    inertia: bool
    free_sets: tuple  # distinct free-DOF arrays
    phases: tuple  # PhaseSpec
    base: tuple  # Segment: the phases cut at output intervals (no graded start)
    times: np.ndarray  # (nt,) record times [s], 0 first
    record_dofs: np.ndarray  # support DOFs, node-major: the recorded reactions
    plate_dofs: np.ndarray  # plate DOFs along the push axis
    dt_requested: float
    notes: tuple = ()  # what the plan changed (dropped effects, capped steps): one line each
    frozen_steps: tuple | None = None  # a step plan shared by every material (fit), else per material
    tolerance: float | None = None  # dt = "auto": the relative force error the steps aim at
    cache: dict = field(default_factory=dict, repr=False)

    @property
    def mesh(self):
        """The scene's mesh (coordinates [m])."""
        return self.scene.mesh

    @property
    def effects(self):
        """The effects the scene simulates (inertia, dashpots, constraints)."""
        return self.scene.effects

    @property
    def elem_region(self) -> np.ndarray:
        """(n_elem,) region index of each element."""
        return self.scene.elem_region

    def bc_key(self) -> str:
        """Identifies the boundary conditions, for caches kept with the mesh."""
        return self.scene.boundary.key()

    def steps_for(self, material: Material) -> tuple:
        """The step plan (segments) for one material: the frozen plan if set, else graded
        phase starts from this material's Voigt retardation times (with inertia)."""
        if self.frozen_steps is not None:
            return self.frozen_steps
        if self.tolerance is not None and self.method in ("semi-implicit", "quasi-static"):
            fine_step, fine_time = auto_grading(material, self.effects, self.inertia, self.tolerance)
            if self.inertia:
                return tuple(ramped(list(self.base), RAMP_LEVELS, fine_step, fine_time))
            return tuple(fine_start(list(self.base), fine_step, fine_time))
        if not self.inertia or self.method not in ("semi-implicit",):
            return self.base
        fine_step, fine_time = start_grading(material, self.effects)
        return tuple(ramped(list(self.base), RAMP_LEVELS, fine_step, fine_time))

    def error_estimate(self, material: Material) -> float | None:
        """dt = "auto": the relative force error the step rule predicts (validated against the
        reference integrator on the paper cases and 20 bias-grid points, tests/test_auto_dt.py)."""
        if self.tolerance is None:
            return None
        return predicted_error(material, self.effects, self.inertia, self)

    def freeze(self, material: Material) -> RunPlan:
        """The same plan with the step plan of `material` used for every material, so a
        forward map over parameters is smooth (model updating)."""
        from dataclasses import replace
        return replace(self, frozen_steps=self.steps_for(material), cache={})

    def phase_of_times(self) -> np.ndarray:
        """Index of the phase each record time belongs to (t = 0 belongs to the first)."""
        idx = np.zeros(len(self.times), int)
        for i, p in enumerate(self.phases):
            idx[self.times > p.t0 + 1e-12 * max(1.0, p.t0)] = i
        return idx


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
    segs = plan.steps_for(material)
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
MAX_DOUBLINGS = 8


def needs_doubling(plan, material: Material) -> bool:
    """dt = "auto" runs, checked by step doubling (not frozen plans: a fit's forward map must
    keep one step plan)."""
    return plan.tolerance is not None and plan.frozen_steps is None and plan.method in ("semi-implicit",
                                                                                         "quasi-static")


def doubling_order(plan) -> int:
    """Convergence order the step-doubling estimate assumes: 2 quasi-static (measured on two-layer
    bodies), 1 with inertia (the momentum step; measured on the bias grid)."""
    return 1 if plan.inertia else 2


def halved(segs) -> tuple:
    """The same step plan with every step halved (records at the same times)."""
    from dataclasses import replace
    return tuple(replace(s, n_steps=2 * s.n_steps, rec=s.rec if s.rec >= NEVER else 2 * s.rec,
                         rec_off=2 * s.rec_off) for s in segs)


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


def ramped(segs: list[Segment], levels: int, fine_step: float = math.inf, fine_time: float = 0.0) -> list[Segment]:
    """Graded start of every phase: steps h/2^m, h/2^m, h/2^(m-1), ..., h/(2 q), then steps
    h/q until the first step end at or after fine_time from the phase start, where q is the
    smallest power of two (<= 2^m) with h/q <= fine_step (q = 1: grade up to h/2 only).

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


# ------------------------------------------------------------------ DOF sets
def constrained_mask(scene, plate_axial: bool) -> np.ndarray:
    """(n_dof,) True where a DOF is prescribed (plate_axial: the plate's push-axis DOFs too)."""
    m = scene.mesh
    b = scene.boundary
    d = m.dim
    mask = np.zeros((m.n_nodes, d), bool)
    mask[b.support] = True
    if b.lateral == "bonded":
        lateral = [a for a in range(d) if a != b.axis]
        mask[b.plate[:, None], lateral] = True
    if d == 3 and b.hold_z:
        mask[:, 2] = True
    if plate_axial:
        mask[b.plate, b.axis] = True
    return mask.ravel()


def free_dofs(scene, plate_axial: bool) -> np.ndarray:
    return np.flatnonzero(~constrained_mask(scene, plate_axial))


def plate_dofs(scene) -> np.ndarray:
    return scene.boundary.plate * scene.mesh.dim + scene.boundary.axis


# ------------------------------------------------------------------ method
def resolve_method(scene, method: str | None = None) -> tuple[str, bool, list[str]]:
    """(method, inertia, notes): the integrator that runs, whether it simulates inertia, and
    what that changed about the scene."""
    from .scene import METHODS
    method = method or scene.integrator.method
    if method not in METHODS:
        raise InputError("integrator.method", f"must be one of {', '.join(METHODS)} (got {method!r})")
    eff = scene.effects
    inertia = eff.inertia
    notes = []
    if method in ("quasi-static", "closed-form") and inertia:
        if eff.constraints == "lagrange":
            raise InputError("integrator.method", f"{method} has no inertia; 'lagrange' constraints need it")
        inertia = False
        notes.append(f"dropped effect: inertia ({method} is inertia-free; the scene asked for effects.inertia = "
                     "true)")
    if method == "auto":
        if not inertia and scene.material.uniform and eff.constraints == "exact" and \
                scene.material.poisson() is not None:
            method = "closed-form"
        else:
            method = "semi-implicit" if inertia else "quasi-static"
    if method == "semi-implicit" and not inertia:
        method = "quasi-static"
    if method == "explicit" and not inertia:
        raise InputError("integrator.method", "explicit needs effects.inertia = true (it steps the momentum)")
    if method == "closed-form":
        if not scene.material.uniform:
            raise InputError("integrator.method", "closed-form needs a uniform material (no layers or regions)")
        if scene.material.poisson() is None:
            raise InputError("integrator.method", "closed-form needs branches that share one Poisson ratio")
        if eff.constraints != "exact":
            raise InputError("integrator.method", "closed-form needs effects.constraints = 'exact'")
    if method == "reference" and eff.constraints != "exact":
        raise InputError("integrator.method", "reference supports effects.constraints = 'exact' only")
    return method, inertia, notes


# ------------------------------------------------------------------ the plan
def prepare(scene, method: str | None = None, dt: float | None = None) -> RunPlan:
    """The run plan of a scene (method and dt [s] override the scene's integrator)."""
    method, inertia, notes = resolve_method(scene, method)
    dt = scene.integrator.dt if dt is None else dt
    tolerance = None
    if dt == "auto":
        # the coarse step is the output interval (shorter for bodies that are not
        # proportional); the accuracy comes from the fine start steps (auto_grading)
        tolerance = scene.integrator.tolerance
        dt = auto_step(scene.material, scene.effects, tolerance, scene.output.dt, inertia)
        if method in ("explicit", "reference", "closed-form"):
            dt = scene.output.dt
    dt = float(dt)
    if not (dt > 0 and math.isfinite(dt)):
        raise InputError("integrator.dt", f"must be > 0 (got {dt!r})")
    m = scene.mesh
    pr = scene.protocol
    b = scene.boundary
    ndof = m.n_dof
    pd = plate_dofs(scene)
    held = free_dofs(scene, plate_axial=True)
    loose = free_dofs(scene, plate_axial=False)
    free_sets = (held, loose)
    push_v = b.direction * pr.speed
    out_dt = scene.output.dt

    specs = []

    def add(name, t0, T, free_id, v_plate, g_plate):
        vc = np.zeros(ndof)
        gc0 = np.zeros(ndof)
        if free_id == 0:
            vc[pd] = v_plate
            gc0[pd] = g_plate
        n_full = int(math.floor(T / out_dt * (1 + 1e-12)))
        rel = out_dt * np.arange(1, n_full + 1)
        if n_full == 0 or T - rel[-1] > 1e-9 * max(1.0, T):
            rel = np.append(rel, T)
        else:
            rel[-1] = T
        specs.append(PhaseSpec(name, t0, T, free_id, vc, gc0, rel))

    add("push", 0.0, pr.t_push, 0, push_v, 0.0)
    t = pr.t_push
    if pr.t_keep > 0:
        add("keep", t, pr.t_keep, 0, 0.0, b.direction * pr.depth)
        t += pr.t_keep
    if scene.effects.release:
        add("release", t, pr.t_release, 1, 0.0, 0.0)

    base = []
    capped = shortened = uneven = False
    for p in specs:
        rel = p.out_times
        intervals = np.diff(np.concatenate([[0.0], rel]))
        even = np.allclose(intervals, out_dt, rtol=1e-9, atol=0)
        uneven |= not even
        n_main = len(rel) if even else len(rel) - 1
        parts = [(len(rel), p.duration / len(rel), p.duration)] if even else \
            [(n_main, out_dt, n_main * out_dt), (1, p.duration - n_main * out_dt, p.duration - n_main * out_dt)]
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
    if method in ("semi-implicit", "quasi-static", "explicit") and tolerance is None:
        if capped:
            notes.append(f"step capped: integrator.dt = {dt:g} s exceeds an output interval; steps end on every "
                         f"output time, so the step is the output interval there")
        if shortened:
            steps = sorted({float(f"{s.dt:.6g}") for s in base})
            notes.append(f"step shortened: integrator.dt = {dt:g} s does not divide the output intervals; "
                         f"steps of {', '.join(f'{x:g}' for x in steps)} s")
    if uneven:
        notes.append(f"output: output.dt = {out_dt:g} s does not divide every phase; each phase end is recorded "
                     "too (a shorter last interval)")
    times = np.concatenate([[0.0]] + [p.t0 + p.out_times for p in specs])
    if tolerance is not None and method in ("semi-implicit", "quasi-static"):
        notes.append(f"step: dt = auto for tolerance {tolerance:g}: coarse steps of {max(s.dt for s in base):g} s "
                     "(the output interval" + ("" if scene.material.uniform else ", shortened for the regions") +
                     "), fine steps after each phase start, then all steps halved until a step doubling shows "
                     "the tolerance is met")
    return RunPlan(scene=scene, method=method, inertia=inertia, free_sets=free_sets, phases=tuple(specs),
                   base=tuple(base), times=times, record_dofs=scene.support_dofs, plate_dofs=pd,
                   dt_requested=dt, notes=tuple(notes), tolerance=tolerance)


def record_times(segs) -> np.ndarray:
    """Record times [s] of a segment list, computed from the counts (for checking kernels)."""
    t = [0.0]
    for q in segs:
        n = np.arange(1, q.n_steps + 1)
        hit = (n + q.rec_off) % q.rec == 0
        t.extend(q.t0 + n[hit] * q.dt)
    return np.array(t)
