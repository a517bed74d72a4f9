"""The large-strain path (effects.large_strain): Total Lagrangian steps on the sparse system,
solved by Newton iterations (docs/models.md section 7).

A step mirrors the linear semi-implicit / quasi-static step (kernels.implicit) with the strain
measures of the finite-strain model in place of the small strain, so at small strain it is that
step to round-off.  Unknown: the end-of-step displacement u+ = u + dt v+ of the free DOFs,
    R(u+) = M (u+ - u - dt v) / dt^2 + f(u+) = 0,       tangent  M / dt^2 + K(u+),
with f and K from kernels.finite (mean or end balance, the linear path's choice).  Constrained
DOFs move at their prescribed velocity.  After convergence the exact internal-variable update
runs and the record takes the instantaneous force.

Newton: the tangent is factored when a step starts without a factor for its step size and free
set, and again whenever an iteration reduces the residual by less than REFACTOR_RATIO (modified
Newton: the factor is kept across iterations and steps while it converges).  The kept
factor's iterations are Anderson-accelerated (large_strain_newton.Anderson) on the library backends, with the
differences of earlier steps, and a run of steps of one length starts from an extrapolation of
the velocity (predict: up to PREDICTOR_ORDER, the order that predicted the last step best): on
the 26k-tet cylinder at 30 % that took 5.4 iterations per step down to 2.7
(benchmarks/bench_large_strain.py --before).  The converged state satisfies the same residual
criterion (RTOL) either way.  `newton = "full"` refactors every iteration.  A step that does
not converge in MAX_ITERATIONS, or whose iterate inverts an element, is halved (up to
MAX_HALVINGS times, each noted); past that the run fails with one line naming the time.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .. import steps
from ..errors import SimulationError
from ..kernels import finite as kf
from ..models.finite import MODEL, peak_nominal_strain
from ..steps import is_record
from . import common, sparse
from .large_strain_newton import Anderson, Factor, predict
from .base import SetOutput, SetStats

NAME = "large-strain"

# the residual, relative to the largest internal (or inertial) nodal force of the run so far:
# the forces then carry a relative error of about 1e-9, far below the time discretisation's
RTOL = 1e-9
MAX_ITERATIONS = 25
REFACTOR_RATIO = 0.5  # modified Newton refactors at least when |R_k| > REFACTOR_RATIO |R_k-1|
# ... and when the kept factor would need more iterations than these to converge: a numba LDL^T
# factor of a small mesh costs a few iterations, a library factor of a large one many more
KEPT_ITERATIONS = {"ldl": 3, "pardiso": 8, "superlu": 8}
# differences kept by the acceleration of the kept factor's iterations: none for the numba
# LDL^T of small meshes, where a solve costs less than the acceleration's Python (the paper
# cube: 1.78 against 1.73 iterations per step, 12 % faster without; bench_large_strain.py)
ANDERSON_DEPTH = {"ldl": 0, "pardiso": 4, "superlu": 4}
PREDICTOR_ORDER = 3  # of the velocity extrapolation (the cylinder: 3.07 iterations per step at 2, 2.69 at 3, 2.73 at 4)
MEAN_CONTRACTION = True  # the next step's refactorization rule takes this step's mean contraction
MAX_HALVINGS = 8
MAX_BACKTRACKS = 6  # halvings of a Newton update that raised the residual or inverted an element
_NO_EMAP = np.zeros(0, np.int64)
_NO_DATA = np.zeros(0)


@dataclass
class Stats:
    """What the Newton iterations did over a run."""

    iterations: int = 0
    steps: int = 0
    max_iterations: int = 0
    factorizations: int = 0
    factor_time_s: float = 0.0
    assembly_time_s: float = 0.0
    solve_time_s: float = 0.0
    halvings: int = 0
    material_tangents: int = 0  # factorizations of the material part only (indefinite tangent)
    peak_strain: float = 0.0  # largest nominal principal strain magnitude of any element

    def as_dict(self, backend: str, newton: str, notes: list) -> dict:
        return dict(backend=backend, newton=newton, model=MODEL, factorizations=self.factorizations,
                    factor_time_s=self.factor_time_s, assembly_time_s=self.assembly_time_s,
                    solve_time_s=self.solve_time_s, newton_iterations=self.iterations, newton_steps=self.steps,
                    iterations_per_step=self.iterations / max(self.steps, 1),
                    max_iterations_per_step=self.max_iterations, halved_steps=self.halvings,
                    material_tangents=self.material_tangents, peak_strain=self.peak_strain,
                    large_strain_notes=notes)


def free_block(plan, free_id: int):
    """(FreeSystem, emap): the free-free block of the pattern (sparse.free_system) and, for every
    element-matrix entry, its position in that block's data (nnz, one past the block, where its
    row or column is constrained: the kernel adds those to a spare slot).  Cached with the mesh."""
    fs = sparse.free_system(plan, free_id)
    mesh = plan.mesh
    key = ("finite-emap", plan.bc_key(), free_id)
    return fs, mesh.cached(key, lambda: _free_emap(mesh, fs.free))


def _free_emap(mesh, free: np.ndarray) -> np.ndarray:
    import scipy.sparse as sp
    indptr, indices, emap = mesh.pattern
    nnz = len(indices)
    # the free block's data positions, in the order sparse.free_system builds it
    P = sp.csr_matrix((np.arange(1, nnz + 1, dtype=np.float64), indices, indptr), shape=(mesh.n_dof, mesh.n_dof))
    Pf = P[free][:, free].tocsr()
    Pf.sort_indices()
    inv = np.full(nnz, len(Pf.data), np.int64)
    inv[Pf.data.astype(np.int64) - 1] = np.arange(len(Pf.data))
    return inv[emap]


class _Run:
    """The state of one material's run and its step."""

    def __init__(self, plan, material, mass, backend: str, newton: str):
        m = plan.mesh
        self.plan, self.material, self.mesh = plan, material, m
        self.region = np.array(plan.elem_region, np.int64)  # writable, as every caller passes it (one specialization)
        self.slot = material.slots(plan.effects)[0]
        st = common.state(plan, material)
        self.u, self.v, self.thD, self.epD = st.u, st.v, st.thD, st.epD
        ne, ns = m.n_elem, m.n_strain
        self.th, self.ep = np.zeros(ne), np.zeros((ne, ns))
        self.rth, self.rep = np.zeros(ne), np.zeros((ne, ns))
        self.rth_p, self.rep_p = np.zeros(ne), np.zeros((ne, ns))
        self.th1, self.ep1 = np.zeros(ne), np.zeros((ne, ns))  # the measures of the last iterate
        self.f = np.zeros(m.n_dof)
        self.mass = mass
        self.backend, self.newton = backend, newton
        self.factors: dict = {}  # (free_id, dt) -> Factor, the latest tangent of that system
        self.stats = Stats()
        self.notes: list = []
        self.coef_cache: dict = {}
        self.force_scale = 1e-300
        self.blocks: dict = {}
        self.patterns: dict = {}  # free set -> PardisoPattern (one analysis each)
        self.prev = None  # (phase, dt) of the last step
        self.same_steps = 0  # how many steps in a row (up to PREDICTOR_ORDER + 1) had the last step's (phase, dt)
        self.best_order = PREDICTOR_ORDER  # the predictor order that did best on the last step
        self.v_old = [np.zeros(m.n_dof) for _ in range(PREDICTOR_ORDER)]  # velocities before v
        self.rho_last: dict = {}
        self.accel: dict = {}  # (free_id, dt) -> Anderson of its kept factor

    # ------------------------------------------------------------ one step
    def coefficients(self, dt: float, seg_coef: np.ndarray, seg_dt: float, bal: str) -> np.ndarray:
        if dt == seg_dt:
            return seg_coef
        key = (dt, bal)
        if key not in self.coef_cache:
            sc = self.plan.scene
            self.coef_cache[key] = self.material.coefficients(self.plan.effects, [dt], sc.integrator.iv_update,
                                                              bal)[0]
        return self.coef_cache[key]

    def block(self, free_id: int):
        """(FreeSystem, emap, constrained mask, tangent buffer) of a free set, kept for the run."""
        if free_id not in self.blocks:
            fs, emap = free_block(self.plan, free_id)
            cons = np.ones(self.mesh.n_dof, bool)
            cons[fs.free] = False
            # the last entry: a spare slot for the entries of constrained rows and columns
            self.blocks[free_id] = (fs, emap, cons, np.zeros(len(fs.indices) + 1))
        return self.blocks[free_id]

    def step(self, seg, coef, dt: float, tau: float, mean: bool, smooth: int) -> int | None:
        """Advance u, v and the state by one step of dt ending tau after the segment start.
        smooth: the highest predictor order the velocities of this phase and step length allow
        (_predictor_order); the step takes it or the order that did best on the last step.  Returns the
        iterations, or None when the step failed (state untouched)."""
        fs, emap, cons, data = self.block(seg.free_id)
        free = fs.free
        u, v = self.u, self.v
        u1 = predict(u, v, self.v_old, dt, min(smooth, self.best_order))
        vc = self._constrained_velocity(seg, dt, tau)
        u1[cons] = u[cons] + dt * vc[cons]
        mdt2 = None if self.mass is None else self.mass[free] / dt**2
        key = (seg.free_id, dt)
        fac = self.factors.get(key)
        r_prev = np.inf
        rho = self.rho_last.get(key, 0.0)  # the kept factor's mean contraction in the last step
        r0, it0 = 0.0, 0  # the residual and iteration where the step's factor started
        du = np.zeros(len(free))
        d = np.zeros(len(free))
        res = np.zeros(len(free))
        # the last differences of the kept factor's iterations carry over from step to step: the
        # tangent, and so the factor's error they capture, moves little in one step
        acc = self.accel.setdefault(key, Anderson(ANDERSON_DEPTH[self.backend]))
        acc.new_step()
        backtracks = 0
        dropped = False
        for it in range(1, MAX_ITERATIONS + 1):
            tangent = 1 if (fac is None or self.newton == "full") else 0
            bad = self._assemble(coef, u1, dt, mean, tangent, emap, data)
            if bad:
                if it == 1 or backtracks >= MAX_BACKTRACKS:
                    return None
                # the update overshot into an inverted element: go back halfway
                u1[free] -= 0.5 * du
                du *= 0.5
                backtracks += 1
                acc.reset()
                continue
            res[:] = self.f[free]
            scale = np.max(np.abs(self.f))
            if mdt2 is not None:
                inert = mdt2 * (u1[free] - u[free] - dt * v[free])
                res += inert
                scale = max(scale, np.max(np.abs(inert)))
            rn = np.max(np.abs(res)) if len(res) else 0.0
            if not np.isfinite(rn):
                return None
            # relative to the largest force of the run so far: in a release the net nodal
            # forces fall to round-off of element forces that do not
            self.force_scale = max(self.force_scale, scale)
            target = RTOL * self.force_scale
            if rn <= target:
                if smooth > 0:
                    self._choose_order(u1, dt, smooth)
                self._accept(u1, dt)
                # the mean over the step, not the last contraction: the last iterations are
                # near round-off and contract at random
                mean_rho = MEAN_CONTRACTION and it > it0 > 0
                self.rho_last[key] = (rn / r0) ** (1.0 / (it - it0)) if mean_rho else rho
                return it
            if it == MAX_ITERATIONS:
                return None
            if rn > r_prev and backtracks < MAX_BACKTRACKS:
                u1[free] -= 0.5 * du
                du *= 0.5
                backtracks += 1
                acc.reset()
                continue
            backtracks = 0
            if np.isfinite(r_prev):
                rho = rn / r_prev
            if tangent == 0 and self._refactor_pays(rn, target, rho):
                if it > 1 and acc.dd and not dropped:
                    # first drop the differences of earlier steps, which can stall the iteration
                    acc.reset()
                    dropped = True
                else:
                    tangent = 1
                    self._assemble(coef, u1, dt, mean, tangent, emap, data)
            if tangent:
                fac = self._factor(fs, key, data, mdt2, seg.t0 + tau, (coef, u1, dt, mean, emap))
                if fac is None:
                    return None
                rho = 0.0
                r0, it0 = rn, it
                acc.reset()
            if it0 == 0:
                r0, it0 = rn, it
            r_prev = rn
            t1 = time.perf_counter()
            fac.solve(-res, d)
            self.stats.solve_time_s += time.perf_counter() - t1
            acc.update(d, du)
            u1[free] += du
        return None  # pragma: no cover

    def _choose_order(self, u1: np.ndarray, dt: float, available: int) -> None:
        """The order (up to available) whose prediction came closest to the converged u1 is the
        next step's; where that is the highest, the next may go one higher.  Where the steps are
        long against the material's time scales, a high order extrapolates a fast transient
        (the paper cube: 1.70 iterations per step at order 2, 1.93 at 3)."""
        errs = [np.max(np.abs(predict(self.u, self.v, self.v_old, dt, k) - u1)) for k in range(available + 1)]
        k = int(np.argmin(errs))
        self.best_order = PREDICTOR_ORDER if k == available else k

    def _predictor_order(self, phase: str, dt: float) -> int:
        """The highest velocity extrapolation order for the next step: the number of velocities
        of this phase and step length known, less one (a phase start from rest has one, whose
        extrapolation against the velocity before the phase would double it)."""
        if self.prev != (phase, dt):
            return 0
        return min(PREDICTOR_ORDER, self.same_steps - 1)

    def _refactor_pays(self, rn: float, target: float, rho: float) -> bool:
        """Modified Newton: refactor when the kept factor, at its contraction rho, still needs more
        iterations than a factorization is worth (KEPT_ITERATIONS of the backend).  Counts, not
        timings: the iterates, and so the last bits of the result, must not depend on the load."""
        if rho <= 0.0:
            return False
        if rho >= 1.0:
            return True
        needed = np.log(rn / target) / -np.log(rho)
        # a slow contraction refactors, unless one more iteration at it reaches the target: near
        # the tolerance the residual is a few ulps of the element forces and contracts slowly
        return needed > (1.0 if rho >= REFACTOR_RATIO else KEPT_ITERATIONS[self.backend])

    def _assemble(self, coef, u1, dt, mean, tangent, emap, data) -> bool:
        """Forces (self.f) and, with tangent > 0, the tangent (data) at u1; True where an element
        inverts or a value is not finite."""
        t0 = time.perf_counter()
        if tangent:
            data[:] = 0.0
        what = (kf.FORCE, kf.TANGENT, kf.MATERIAL)[tangent]
        bad = self._pass(what, coef, u1, dt, 0.0, mean, emap, data)
        self.stats.assembly_time_s += time.perf_counter() - t0
        return bad >= 0

    def _factor(self, fs, key, data, mdt2, t: float, again):
        """Factor the assembled tangent (plus M / dt^2); where it is not positive definite (the
        compressive stress terms of a state far from equilibrium, as in the first step of a
        release), its material part instead.  None when neither factors."""
        t0 = time.perf_counter()
        old = self.factors.pop(key, None)
        if old is not None:
            old.close()
        fac = None
        for tangent in (1, 2):
            if tangent == 2:
                self._assemble(*again[:4], 2, again[4], data)
            if mdt2 is not None:
                data[fs.diag] += mdt2
            try:
                fac = Factor(fs, self.backend, data[:-1], f"large strain at t = {t:g} s", self._pattern(key[0], fs))
                break
            except SimulationError:
                continue
        self.stats.factor_time_s += time.perf_counter() - t0
        if fac is not None:
            self.factors[key] = fac
            self.stats.factorizations += 1
            self.stats.material_tangents += tangent == 2
        return fac

    def _constrained_velocity(self, seg, dt: float, tau: float) -> np.ndarray:
        """End-of-step velocity of the constrained DOFs (kernels.passes._constrained_velocity)."""
        eff = self.plan.effects
        omega = eff.omega if eff.constraints == "lagrange" else 0.0
        if omega == 0.0:
            return seg.vc
        den = 1.0 + 2.0 * omega * dt + (omega * dt) ** 2
        g = seg.gc0 + seg.vc * tau
        return (self.v + dt * (2.0 * omega * seg.vc + omega**2 * (g - self.u))) / den

    def _accept(self, u1: np.ndarray, dt: float) -> None:
        np.copyto(self.rth_p, self.rth)
        np.copyto(self.rep_p, self.rep)
        # the update from the measures of the step's last force pass (at u1); coef of the step
        # is kept by the caller in self._coef
        self._pass(kf.ADVANCE, self._coef, u1, dt, 0.0, False)
        if self.v_old:
            self.v_old.insert(0, self.v_old.pop())
            np.copyto(self.v_old[0], self.v)
        self.v[:] = (u1 - self.u) / dt
        self.u[:] = u1

    def advance(self, seg, seg_coef, bal: str, n: int) -> float:
        """Step n of segment seg, halved where it does not converge.  Returns the last sub-step
        length (for the rate extrapolation of the record)."""
        mean = bal == "mean"
        t_start = n * seg.dt
        pieces = [(t_start, seg.dt, 0)]
        last = seg.dt
        if n == 0 and not seg.cont:
            self.prev = None  # a phase start: the velocity jumps
            self.same_steps = 0
        while pieces:
            t0, dt, depth = pieces.pop(0)
            self._coef = self.coefficients(dt, seg_coef, seg.dt, bal)
            it = self.step(seg, self._coef, dt, t0 + dt, mean, self._predictor_order(seg.name, dt))
            if it is None:
                if depth >= MAX_HALVINGS:
                    raise SimulationError(f"large strain: Newton iterations did not converge at t = "
                                          f"{seg.t0 + t0 + dt:g} s (the step was halved {depth} times)")
                self.stats.halvings += 1
                if len(self.notes) < 20:
                    self.notes.append(f"large strain: step at t = {seg.t0 + t0:g} s halved to {dt / 2:g} s "
                                      "(Newton did not converge)")
                pieces[:0] = [(t0, dt / 2, depth + 1), (t0 + dt / 2, dt / 2, depth + 1)]
                continue
            self.same_steps = min(self.same_steps + 1, PREDICTOR_ORDER + 1) if self.prev == (seg.name, dt) else 1
            self.prev = (seg.name, dt)
            self.stats.iterations += it
            self.stats.steps += 1
            self.stats.max_iterations = max(self.stats.max_iterations, it)
            last = dt
        return last

    def record(self, seg_coef, w: float) -> np.ndarray:
        self._pass(kf.RECORD, seg_coef, self.u, 1.0, w, False)
        return self.f

    def _pass(self, what, coef, u1, dt, w, mean, emap=None, data=None) -> int:
        m = self.mesh
        return kf._pass(what, m.conn, m.grads, m.vol, coef, self.region, self.slot, self.u, u1,
                        self.th, self.ep, self.thD, self.epD, self.rth, self.rep, self.rth_p, self.rep_p, self.th1,
                        self.ep1, dt, w, mean, _NO_EMAP if emap is None else emap, _NO_DATA if data is None else data,
                        self.f)

    def _pattern(self, free_id: int, fs):
        """The free set's PARDISO pattern (None for the other backends)."""
        if self.backend != "pardiso":
            return None
        if free_id not in self.patterns:
            from . import pardiso
            self.patterns[free_id] = pardiso.PardisoPattern(fs.indptr, fs.indices, f"large strain, free set {free_id}")
        return self.patterns[free_id]

    def close(self):
        for f in self.factors.values():
            f.close()
        self.factors.clear()
        for p in self.patterns.values():
            p.close()
        self.patterns.clear()


def applies(plan, materials) -> str | None:
    """Any body, with effects.large_strain (the small-strain solvers refuse it), on a prescribed plate."""
    from ..protocols import unsupported
    return ("needs effects.large_strain = true" if not plan.effects.large_strain else unsupported(plan, NAME))


def run_set(plan, material, out: SetOutput, newton: str = "modified") -> SetStats:
    """One material on the step plan of rheobatch.steps (solvers.base), with the linear path's
    backend choice (sparse.choose_backend)."""
    backend = sparse.choose_backend(plan)
    mass = common.lumped_mass(plan, material) if plan.inertia else None

    def segments(segs, coef, f_out, u_out):
        rec = common.Record(plan.record_dofs, np.zeros(len(plan.times)), f_out, u_out, out.rows)
        stats = run_segments(plan, material, segs, coef, mass, out.extrapolate, rec, backend, newton)
        return rec.t_out, stats

    return common.run_stepped(plan, material, out, segments, label=f"{NAME} ({backend})")


def run_segments(plan, material, segs, coef, mass, extrapolate: bool, rec, backend: str,
                 newton: str = "modified") -> dict:
    """One material through the segments segs with their coefficient table coef (whose balance,
    mean or end, the step takes); fills rec (kernels.types.Record) as the linear path does.
    Returns the run's record (backend, factorizations, Newton iterations per step, halved
    steps, peak strain)."""
    bal = common.balance(plan, material)
    run = _Run(plan, material, mass, backend, newton)
    try:
        f = run.record(coef[0], 0.0)
        rec.t_out[0] = 0.0
        rec.f_out[0] = f[rec.dofs]
        if rec.u_row[0] >= 0:
            rec.u_out[rec.u_row[0]] = run.u
        io = 1
        t = 0.0
        dt_prev = 1.0
        for s, seg in enumerate(segs):
            for n in range(seg.n_steps):
                last = run.advance(seg, coef[s], bal, n)
                if is_record(n, seg.rec, seg.rec_off):
                    w = last / (last + dt_prev) if (extrapolate and (n > 0 or seg.cont)) else 0.0
                    f = run.record(run._coef, w)
                    rec.t_out[io] = t + (n + 1) * seg.dt
                    rec.f_out[io] = f[rec.dofs]
                    if rec.u_row[io] >= 0:
                        rec.u_out[rec.u_row[io]] = run.u
                    io += 1
                dt_prev = last
            t += seg.n_steps * seg.dt
    finally:
        run.close()
    # each phase loads monotonically, so its end holds its largest strain (phase ends are stored)
    ends = [rec.u_out[rec.u_row[i]] for i in common.phase_end_indices(plan)]
    run.stats.peak_strain = max(peak_nominal_strain(plan.mesh, u) for u in ends)
    return run.stats.as_dict(backend, newton, run.notes)


def run(plan, material=None, store_u: bool = True, newton: str = "modified", backend: str | None = None,
        extrapolate: bool = True):
    """One material (default: the scene's) on its step plan, outside the runner (no step
    doubling): (times [s], support forces (nt, n_rec) [N], displacements (n_u, ndof) [m],
    record)."""
    material = plan.scene.material if material is None else material
    segs = steps.for_material(plan, material)
    coef = common.coefficient_table(plan, material, segs, common.balance(plan, material))
    mass = common.lumped_mass(plan, material) if plan.inertia else None
    rec = common.record(plan, store_u)
    stats = run_segments(plan, material, segs, coef, mass, extrapolate, rec, backend or sparse.choose_backend(plan),
                         newton)
    common.check_times(plan, rec.t_out)
    return rec.t_out, rec.f_out, rec.u_out, stats

