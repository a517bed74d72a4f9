"""What every time-stepping solver shares: lumped masses, per-segment coefficient tables, the
kernels' structures for a plan, the step-doubling driver (run_stepped), and the checks every
run passes (finite results, no inverted element at any phase end)."""
from __future__ import annotations

import contextlib
import threading
import weakref

import numpy as np

from .. import config
from ..kernels.types import Geometry, Model, Record, State, Steps
from ..mesh import worst_volume_ratio
from ..models import KINDS, Material
from ..steps import record_arrays
from .base import SetStats


def run_stepped(plan, material: Material, out, run_segments, label: str | None = None) -> SetStats:
    """run_set of a time-stepping solver whose loop writes straight into arrays:
    run_segments(segs, coef, f_out, u_out) -> (record times, stats dict), on the step plan of
    rheobatch.steps (run_stepped_records, every run of a doubling check writing its
    displacements into out.disp: the last one is kept)."""
    def records(segs, coef):
        f = np.zeros_like(out.forces)
        t_out, stats = run_segments(segs, coef, f, out.disp)
        return t_out, stats, Written(plan, f)
    return run_stepped_records(plan, material, out, records, label)


def run_stepped_records(plan, material: Material, out, run_segments, label: str | None = None) -> SetStats:
    """run_set of a time-stepping solver: its own loop run_segments(segs, coef) -> (record
    times, stats dict, records) on the step plan of rheobatch.steps (checked by step doubling
    where dt = "auto" asks for it), with this material's coefficient tables.  records has
    total() -> (nt,) the total support force along the push axis [N], and fill(f_out, u_out),
    which writes the run's support forces and displacements (out.rows) and is called for the
    run that is kept only: a doubling check's other runs compare their totals."""
    from .. import steps
    bal = balance(plan, material)
    tables = _Tables(plan, material, bal, steps.needs_doubling(plan, material))

    def once(segs):
        t_out, stats, records = run_segments(segs, tables(segs))
        check_times(plan, t_out)
        return stats, records

    segs, stats, record = steps.run_checked(plan, material, once, out.forces, out.disp)
    return SetStats(steps=sum(s.n_steps for s in segs), dt=steps.phase_steps(plan, segs), label=label,
                    extra=dict(balance=bal, iv_update=plan.scene.integrator.iv_update, graded_start=record, **stats))


class Written:
    """The records of a run that wrote its forces into `forces` and its displacements straight
    into the set's output (the last run of a doubling check is the one kept)."""

    def __init__(self, plan, forces: np.ndarray):
        self.plan, self.forces = plan, forces

    def total(self) -> np.ndarray:
        d = self.plan.mesh.dim
        return self.forces.reshape(len(self.forces), -1, d)[:, :, self.plan.scene.boundary.axis].sum(axis=1)

    def fill(self, f_out: np.ndarray, u_out: np.ndarray) -> None:
        f_out[...] = self.forces


_LOCAL = threading.local()


@contextlib.contextmanager
def batch_thread():
    """Marks the calling thread as one of a batch's threads (runner._map): its sets take the
    serial element passes (a parallel pass per set would oversubscribe the cores, and numba's
    workqueue layer refuses concurrent parallel calls)."""
    _LOCAL.batch = True
    try:
        yield
    finally:
        _LOCAL.batch = False


def pass_mode(mesh):
    """kernels.implicit.Parallel for the element passes of a single run on a large mesh
    (config.PARALLEL_MIN_ELEMENTS) when numba has more than one thread, else Serial (both
    give the same bits: kernels.fused)."""
    import numba

    from ..kernels import implicit as ki
    if (mesh.n_elem >= config.PARALLEL_MIN_ELEMENTS and numba.get_num_threads() > 1
            and not getattr(_LOCAL, "batch", False)):
        return ki.Parallel(0)
    return ki.Serial(0)


_BC_KEYS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def bc_key(plan) -> str:
    """plan.bc_key(), formed once per plan (it serialises the boundary's node sets)."""
    key = _BC_KEYS.get(plan)
    if key is None:
        key = _BC_KEYS[plan] = plan.bc_key()
    return key


def material_error(plan, material: Material) -> str | None:
    """Why a material cannot run in double precision, or None.  The step coefficients multiply
    two moduli or viscosities (and a Lame factor of up to ~5e3), so values up to
    config.MAX_MATERIAL_VALUE keep every coefficient finite; E = c1 = 1e308 does not."""
    top = config.MAX_MATERIAL_VALUE
    for i, r in enumerate(material.regions):
        if all(abs(v) <= top for b in r.branches for v in b.values) and abs(r.density) <= top:
            continue
        where = f"region {plan.scene.regions[i]!r}: " if len(material.regions) > 1 else ""
        vals = "; ".join(f"{b.kind} " + ", ".join(f"{k} = {v:g}" for k, v in zip(KINDS[b.kind], b.values))
                         for b in r.branches)
        return (f"{where}material values out of range: {vals}, density = {r.density:g}; moduli, viscosities and "
                f"densities must be at most {top:g} (products of two would overflow double precision)")
    return None


def lumped_mass(plan, material: Material, scaling: float = 1.0) -> np.ndarray:
    """(ndof,) lumped nodal masses [kg]: rho * V / nen per element, shared by its nodes."""
    m = plan.mesh
    rho = material.density()[plan.elem_region] * scaling
    node = np.bincount(m.conn.ravel(), weights=np.repeat(rho * m.vol / (m.dim + 1), m.dim + 1),
                       minlength=m.n_nodes)
    return np.repeat(node, m.dim)


def geometry(mesh) -> Geometry:
    return Geometry(mesh.conn, mesh.grads, mesh.vol)


def balance(plan, material: Material) -> str:
    return material.balance_for(plan.effects, plan.inertia, min(s.dt for s in plan.base))


class _Tables:
    """The coefficient tables of one material's runs (coefficient_table), each step size's row
    formed once: a doubling check's halved steps are formed with the first run's in one call
    (a call costs ~0.1 ms whatever its size; each row is the same elementwise arithmetic)."""

    def __init__(self, plan, material: Material, bal: str, doubling: bool):
        self.plan, self.material, self.bal, self.doubling = plan, material, bal, doubling
        self.rows: dict = {}  # step [s] -> (n_region, n_branch, 2, N_COEF)

    def __call__(self, segs) -> np.ndarray:
        if not self.doubling:
            return coefficient_table(self.plan, self.material, segs, self.bal)
        dts = [s.dt for s in segs]
        new = [d for d in dict.fromkeys(dts) if d not in self.rows]
        if not self.rows:  # the first halving's steps (steps.halved: Segment.dt of 2 n_steps)
            new += [d for d in dict.fromkeys(s.duration / (2 * s.n_steps) for s in segs) if d not in new]
        if new:
            c = self.material.coefficients(self.plan.effects, np.array(new), self.plan.scene.integrator.iv_update,
                                           self.bal)
            self.rows.update(zip(new, c))
        return np.stack([self.rows[d] for d in dts])


def coefficient_table(plan, material: Material, segs, bal: str) -> np.ndarray:
    """(n_seg, n_region, n_branch, 2, N_COEF) step coefficients of each segment."""
    dts = np.array([s.dt for s in segs])
    return material.coefficients(plan.effects, dts, plan.scene.integrator.iv_update, bal)


def model(plan, material: Material, segs, bal: str) -> Model:
    slot, _ = material.slots(plan.effects)
    return Model(coefficient_table(plan, material, segs, bal), plan.elem_region, slot)


def steps_arrays(plan, segs) -> Steps:
    eff = plan.effects
    omega = eff.omega if eff.constraints == "lagrange" else 0.0
    free_ptr = np.cumsum([0] + [len(f) for f in plan.free_sets]).astype(np.int64)
    rec, rec_off = record_arrays(segs)
    return Steps(n_steps=np.array([s.n_steps for s in segs], np.int64), dt=np.array([s.dt for s in segs]),
                 rec=rec, rec_off=rec_off,
                 cont=np.array([s.cont for s in segs], np.bool_), free_id=np.array([s.free_id for s in segs], np.int64),
                 omega=np.full(len(segs), omega), free_ptr=free_ptr,
                 free=np.concatenate(plan.free_sets).astype(np.int64),
                 vc=np.stack([s.vc for s in segs]), gc0=np.stack([s.gc0 for s in segs]))


def state(plan, material: Material) -> State:
    m = plan.mesh
    _, n_slot = material.slots(plan.effects)
    return State(np.zeros(m.n_dof), np.zeros(m.n_dof), np.zeros((m.n_elem, n_slot)),
                 np.zeros((m.n_elem, n_slot, m.n_strain)))


def u_rows(plan, store_u: bool) -> np.ndarray:
    """(nt,) row of each record in the stored displacements, -1 for none: every record, or
    the phase ends only (kept for the inversion check)."""
    held = _U_ROWS.get(plan)
    if held is None:
        held = _U_ROWS[plan] = [None, None]
    rows = held[bool(store_u)]
    if rows is None:
        nt = len(plan.times)
        if store_u:
            rows = np.arange(nt, dtype=np.int64)
        else:
            rows = np.full(nt, -1, np.int64)
            ends = phase_end_indices(plan)
            rows[ends] = np.arange(len(ends))
        rows.flags.writeable = False  # shared by every run of the plan
        held[bool(store_u)] = rows
    return rows


_U_ROWS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # plan -> [rows without, with the history]


def record(plan, store_u: bool) -> Record:
    nt = len(plan.times)
    rows = u_rows(plan, store_u)
    return Record(plan.record_dofs, np.zeros(nt), np.zeros((nt, len(plan.record_dofs))),
                  np.zeros((int(rows.max()) + 1, plan.mesh.n_dof)), rows)


def phase_end_snapshots(plan, rec: Record) -> dict:
    """{record index: u} of the stored displacements."""
    return {int(i): rec.u_out[r] for i, r in enumerate(rec.u_row) if r >= 0}


def check_times(plan, t_out: np.ndarray) -> None:
    """The kernel's record times are the plan's (np.allclose(rtol=1e-9, atol=1e-9) as one
    comparison: allclose costs ~30 us, and this runs for every run of a doubling check)."""
    times = plan.times
    if t_out.shape != times.shape or not (np.abs(t_out - times) <= 1e-9 + 1e-9 * np.abs(times)).all():
        raise RuntimeError("internal: kernel record times do not match the plan")


def inversion_error(plan, snapshots: dict) -> str | None:
    """The reason a run is meaningless, or None: an element with det(I + grad u) <= 0 at the
    end of any phase.  The model is small-strain, so nothing in the equations stops a deep
    push from folding an element.  Each phase loads monotonically (push, hold, free
    recovery), so its end is where the deformation is largest; checking there keeps the check
    cheap.  snapshots: {record index: u}, holding at least the phase ends."""
    ends = phase_end_indices(plan)
    return phase_end_checks(plan, np.stack([np.asarray(snapshots[i], float).ravel() for i in ends]), False)[0]


def phase_end_checks(plan, U: np.ndarray, strain: bool, kernel: bool | None = None) -> tuple[str | None, float]:
    """(inversion_error's reason or None, the peak nominal strain (0 unless `strain`)) of the
    displacements U (k, ndof) [m] at the phase ends (phase_end_indices, in order).  kernel=True:
    one compiled pass over the elements (kernels.checks: the numpy forms' arithmetic); False:
    the numpy forms (mesh.worst_volume_ratio, models.finite); None: by the mesh's size alone
    (config.NUMPY_CHECK_MAX_ELEMENTS), never by what the process has imported."""
    m = plan.mesh
    U = np.ascontiguousarray(U, dtype=np.float64)
    if kernel is None:
        kernel = m.n_elem > config.NUMPY_CHECK_MAX_ELEMENTS
    if kernel:
        from ..kernels.checks import _phase_end_checks
        at, det, lo, hi = _phase_end_checks(U, m.conn, m.grads, strain)
        peak = max(np.sqrt(max(hi, 0.0)) - 1.0, 1.0 - np.sqrt(max(lo, 0.0))) if strain and m.n_elem else 0.0
        worst = [(int(e), float(x)) for e, x in zip(at, det)]
    else:
        from ..models.finite import peak_nominal_strain
        worst = [worst_volume_ratio(m, u, False) for u in U]
        peak = peak_nominal_strain(m, *U) if strain else 0.0
    for i, (e, det) in zip(phase_end_indices(plan), worst):
        if det <= 0:
            return (f"element {e} inverted at t = {plan.times[i]:g} s (det(I + grad u) = {det:.3g}); the push is "
                    "too deep for this small-strain model"), float(peak)
    return None, float(peak)


def phase_end_indices(plan) -> list[int]:
    """The record index of each phase end, sorted (formed once per plan)."""
    out = _PHASE_ENDS.get(plan)
    if out is None:
        ends = [p.t0 + p.duration for p in plan.phases]
        out = _PHASE_ENDS[plan] = sorted({int(np.argmin(np.abs(plan.times - t))) for t in ends})
    return list(out)


_PHASE_ENDS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # plan -> its phase ends' record indices
