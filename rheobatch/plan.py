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
Steps (rheobatch.steps): each output interval is cut into equal steps no longer than
integrator.dt, so the step is capped at the output interval; the plan records where it capped
or shortened it.
"""
from __future__ import annotations

import math
import threading
from dataclasses import dataclass, replace

import numpy as np

from . import config, steps
from ._cache import LRU
from .effects import Effects
from .errors import InputError
from .models import Material


@dataclass(frozen=True, eq=False)
class PhaseSpec:
    name: str
    t0: float
    duration: float
    free_id: int
    vc: np.ndarray
    gc0: np.ndarray
    out_times: np.ndarray  # record times after t0 [s], the phase end last
    control: str = "displacement"  # "force": a rigid plate whose total force follows `force` (protocols)
    force: tuple = (0.0, 0.0)  # control = "force": (total plate force at t0 [N], its rate [N/s])


@dataclass(frozen=True, eq=False)
class RunPlan:
    """What a run of a scene does, prepared once for any number of materials: the integrator
    (method), the phases and their steps [s], the record times `times` [s] (0 first), the
    support and plate DOFs, the coarse step dt_requested [s] (under dt = "auto" the one chosen
    for `tolerance`, the relative force error the steps aim at) and notes on what was changed."""

    scene: object  # rheobatch.scene.Scene
    method: str  # closed-form | semi-implicit | quasi-static | explicit | reference
    effects: Effects  # the effects that run: the scene's, without inertia where the method has none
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

    @property
    def mesh(self):
        """The scene's mesh (coordinates [m])."""
        return self.scene.mesh

    @property
    def inertia(self) -> bool:
        """Whether the run simulates inertia (effects.inertia)."""
        return self.effects.inertia

    @property
    def elem_region(self) -> np.ndarray:
        """(n_elem,) region index of each element."""
        return self.scene.elem_region

    def bc_key(self) -> str:
        """Identifies the boundary conditions, for caches kept with the mesh."""
        return self.scene.boundary.key()

    def steps_for(self, material: Material) -> tuple:
        """The step plan (segments) for one material (steps.for_material)."""
        return steps.for_material(self, material)

    def error_estimate(self, material: Material) -> float | None:
        """dt = "auto": the relative force error the step rule predicts (steps.error_estimate)."""
        return steps.error_estimate(self, material)

    def freeze(self, material: Material) -> RunPlan:
        """This plan with the checked step plan of `material` for every material (steps.freeze)."""
        return steps.freeze(self, material)

    def phase_of_times(self) -> np.ndarray:
        """Index of the phase each record time belongs to (t = 0 belongs to the first)."""
        idx = np.zeros(len(self.times), int)
        for i, p in enumerate(self.phases):
            idx[self.times > p.t0 + 1e-12 * max(1.0, p.t0)] = i
        return idx


# ------------------------------------------------------------------ DOF sets
def constrained_mask(scene, plate_axial: bool) -> np.ndarray:
    """(n_dof,) True where a DOF is prescribed (plate_axial: the plate's push-axis DOFs too)."""
    m = scene.mesh
    b = scene.boundary
    d = m.dim
    mask = np.zeros((m.n_nodes, d), bool)
    if b.support_lateral == "free":
        mask[b.support, b.axis] = True
        if not b.held:  # a quarter model's symmetry planes already hold the rigid motions
            mask[support_pins(m, b)] = True
    else:
        mask[b.support] = True
    if b.lateral == "bonded":
        lateral = [a for a in range(d) if a != b.axis]
        mask[b.plate[:, None], lateral] = True
    if d == 3 and b.hold_z:
        mask[:, 2] = True
    for nodes, axis in b.held:  # symmetry planes: the normal displacement
        mask[nodes, axis] = True
    if plate_axial:
        mask[b.plate, b.axis] = True
    return mask.ravel()


def support_pins(mesh, b) -> tuple[np.ndarray, np.ndarray]:
    """(nodes, axes) a frictionless support also holds, against rigid motion across the push
    axis: its node nearest its centre in every lateral axis and, in 3D, one more node against
    spin about the push axis, on the line through the first along a lateral axis where the mesh
    has one (then a homogeneous deformation about the first node leaves the pins unloaded)."""
    lat = [a for a in range(mesh.dim) if a != b.axis]
    x = mesh.coords[b.support]
    p = int(np.argmin(np.linalg.norm(x[:, lat] - x[:, lat].mean(axis=0), axis=1)))
    nodes, axes = [b.support[p]] * len(lat), list(lat)
    if mesh.dim == 3:
        tol = 1e-9 * max(mesh.extent(a) for a in lat)
        best = None
        for hold, along in ((lat[1], lat[0]), (lat[0], lat[1])):
            on = np.flatnonzero(np.abs(x[:, hold] - x[p, hold]) <= tol)
            if len(on) > 1:
                q = on[np.argmax(np.abs(x[on, along] - x[p, along]))]
                if best is None or abs(x[q, along] - x[p, along]) > best[2]:
                    best = (q, hold, abs(x[q, along] - x[p, along]))
        if best is None:  # no such line: the farthest node, held along its offset's smaller lateral part
            q = int(np.argmax(np.linalg.norm(x[:, lat] - x[p, lat], axis=1)))
            off = np.abs(x[q, lat] - x[p, lat])
            best = (q, lat[int(np.argmin(off))], 0.0)
        nodes.append(b.support[best[0]])
        axes.append(best[1])
    return np.array(nodes, np.int64), np.array(axes, np.int64)


def free_dofs(scene, plate_axial: bool) -> np.ndarray:
    return np.flatnonzero(~constrained_mask(scene, plate_axial))


def plate_dofs(scene) -> np.ndarray:
    return scene.boundary.plate * scene.mesh.dim + scene.boundary.axis


# ------------------------------------------------------------------ method
def resolve_method(scene, method: str | None = None) -> tuple[str, Effects, list[str]]:
    """(method, effects, notes): the integrator that runs, the effects it simulates (the
    scene's, without inertia where the method has none: RunPlan.effects), and what that
    changed about the scene."""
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
    if eff.large_strain and method in ("closed-form", "explicit", "reference"):
        raise InputError("integrator.method", f"{method} is small-strain; effects.large_strain = true needs "
                         "semi-implicit, quasi-static or auto")
    if method == "auto":
        if not inertia and scene.material.uniform and eff.constraints == "exact" and \
                scene.material.poisson() is not None and not eff.large_strain:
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
    return method, replace(eff, inertia=inertia), notes


# ------------------------------------------------------------------ the plan
def record_grid(T: float, out_dt: float) -> np.ndarray:
    """Record times after a phase start [s]: every out_dt, and the phase end T."""
    n_full = int(math.floor(T / out_dt * (1 + 1e-12)))
    rel = out_dt * np.arange(1, n_full + 1)
    if n_full == 0 or T - rel[-1] > 1e-9 * max(1.0, T):
        rel = np.append(rel, T)
    else:
        rel[-1] = T
    return rel


def prepare(scene, method: str | None = None, dt: float | None = None) -> RunPlan:
    """The run plan of a scene (method and dt [s] override the scene's integrator)."""
    method, effects, notes = resolve_method(scene, method)
    inertia = effects.inertia
    dt, tolerance = steps.requested_step(scene, method, inertia, scene.integrator.dt if dt is None else dt)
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
        specs.append(PhaseSpec(name, t0, T, free_id, vc, gc0, record_grid(T, out_dt)))

    if pr.table is not None:  # a measured protocol: one phase per linear piece (rheobatch.protocols)
        from .protocols.phases import table_phases
        specs, free_sets, more = table_phases(scene, method, free_sets, out_dt, PhaseSpec)
        notes.extend(more)
    else:
        add("push", 0.0, pr.t_push, 0, push_v, 0.0)
        t = pr.t_push
        if pr.t_keep > 0:
            add("keep", t, pr.t_keep, 0, 0.0, b.direction * pr.depth)
            t += pr.t_keep
        if effects.release:
            add("release", t, pr.t_release, 1, 0.0, 0.0)

    base, capped, shortened, uneven = steps.base_segments(specs, free_sets, dt, out_dt)
    if method in ("semi-implicit", "quasi-static", "explicit") and tolerance is None:
        if capped:
            notes.append(f"step capped: integrator.dt = {dt:g} s exceeds an output interval; steps end on every "
                         f"output time, so the step is the output interval there")
        if shortened:
            sizes = sorted({float(f"{s.dt:.6g}") for s in base})
            notes.append(f"step shortened: integrator.dt = {dt:g} s does not divide the output intervals; "
                         f"steps of {', '.join(f'{x:g}' for x in sizes)} s")
    if uneven:
        notes.append(f"output: output.dt = {out_dt:g} s does not divide every phase; each phase end is recorded "
                     "too (a shorter last interval)")
    times = np.concatenate([[0.0]] + [p.t0 + p.out_times for p in specs])
    if tolerance is not None and method in ("semi-implicit", "quasi-static"):
        notes.append(f"step: dt = auto for tolerance {tolerance:g}: coarse steps of {max(s.dt for s in base):g} s "
                     "(the output interval" + ("" if scene.material.uniform else ", shortened for the regions") +
                     "), fine steps after each phase start, then all steps halved until a step doubling shows "
                     "the tolerance is met")
    return RunPlan(scene=scene, method=method, effects=effects, free_sets=free_sets, phases=tuple(specs),
                   base=tuple(base), times=times, record_dofs=scene.support_dofs, plate_dofs=pd,
                   dt_requested=dt, notes=tuple(notes), tolerance=tolerance)


# ------------------------------------------------------------------ plans kept for a scene's next run
# (id(scene), method, dt, ...) -> (scene, its plan); the scene is held, so its id stays its own.
# Few: a kept scene keeps its mesh and the mesh's caches (factorizations) alive
_PLANS = LRU(4)
_PLANS_LOCK = threading.RLock()


def plan_for(scene, method: str | None = None, dt: float | None = None) -> RunPlan:
    """prepare(scene, method, dt), kept for the scene's next run (simulate, simulate_batch): the
    plan's own caches (its step plan, record rows, solver checks) then serve every run of the
    same scene.  Only for a scene nothing can change: a Scene is frozen, its mesh read-only, its
    material, effects, integrator and output frozen values; the boundary's arrays must be
    read-only too, and a measured protocol (a table) is prepared afresh every time."""
    if not _frozen(scene):
        return prepare(scene, method, dt)
    key = (id(scene), method, dt, config.MAX_RUN_STEPS)  # the one crossover prepare() reads
    try:
        hash(key)
    except TypeError:  # an unhashable override (prepare says what is wrong with it)
        return prepare(scene, method, dt)
    with _PLANS_LOCK:  # an InputError of prepare raises before anything is kept
        held, plan = _PLANS.get(key, lambda: (scene, prepare(scene, method, dt)))
    return plan if held is scene else prepare(scene, method, dt)


def _frozen(scene) -> bool:
    """Whether everything prepare() reads from the scene is immutable (a changed scene can then
    only be a new Scene object)."""
    b = scene.boundary
    if scene.protocol.table is not None:
        return False
    return all(not a.flags.writeable for a in (b.support, b.plate, *(n for n, _ in b.held)))
