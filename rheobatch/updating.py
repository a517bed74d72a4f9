"""Model updating (FEMU): fit the simulator itself to measured forces and displacements by
weighted least squares, with standard errors, correlations and an identifiability verdict.

    fit(scene, data, FitOptions(...)) -> FitResult

The forward map is the scene's own run (rheobatch.forward.ForwardModel: its effects, a step
plan frozen at the start).  The fit works in log coordinates for moduli and viscosities and
in the Poisson ratio itself (bounded to (-1, 0.5)), with scipy's trust-region reflective
least_squares.  Jacobians are forward finite differences: the p perturbed parameter sets run
as one batch.  The start is the closed-form estimate (Eq. 9 -> 8 -> 14) where its data exist
(per-node forces and final displacements of a uniform three-element body), otherwise the best
point of a small Latin-hypercube search around the scene's material.

Residuals: (simulated - measured) / sigma, per force sample (per node or total) and per
displacement component.  sigma_force [N] and sigma_disp [m] are the noise levels; where not
given they are estimated from the residuals of a first fit (each group's RMS) and the fit is
repeated with them, so the weights and the covariance follow the data.  sigma_force_rel adds
a noise proportional to the reading (a sensor whose error is a fraction of its value).

Uncertainty: cov = (J^T J)^-1 of the weighted residuals at the solution (Gauss-Newton);
standard errors and correlations follow.  Identifiability: the singular values of J (columns
in log units for moduli, in units of 0.1 for the Poisson ratio); a direction whose singular
value is below IDENT_RCOND times the largest is poorly determined, and the parameters it
mixes are named.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from .errors import InputError, SimulationError
from .forward import ForwardModel, Observed
from .models.parameters import POISSON_BOUNDS

IDENT_RCOND = 1e-5
START_RCOND = 1e-4  # looser at the start: a direction nearly flat there is held while the others converge
IDENT_SE_LOG = 1.0  # a parameter known only to within a factor e (at the data's noise) is not identified
POISSON_SCALE = 0.1  # a change of the Poisson ratio comparable to a 10 % change of a modulus
FD_STEP = 1e-6  # forward-difference step, in fit coordinates
MAX_NFEV = 60
LSQ_TOL = 1e-10  # relative: far below any noise, and 1e-10 in log coordinates is 1e-8 % of a modulus
LHS_POINTS = 16
FLOOR_REL = 1e-6  # an absolute force noise floor under a relative one [of the peak]: readings near zero (the
# release, t = 0) would otherwise get weights that let their round-off steer the fit
LOG_RANGE = 30.0  # the fit stays within e^30 of its start in every log coordinate


@dataclass
class Data:
    """Measured data on the scene's record times (SI units).

    times (nt,) [s]; forces: (nt, nb) normal support forces per node [N], compression > 0,
    or (nt, 1) a total force, or None; nodes (nb,) support nodes of the per-node forces;
    u_final (n_nodes, dim) [m] or None; disp_nodes: the nodes u_final covers (default all);
    track_times, track_nodes, track_u (n_t, n_track, dim): displacement histories or None."""

    times: np.ndarray | None = None
    forces: np.ndarray | None = None
    nodes: np.ndarray | None = None
    u_final: np.ndarray | None = None
    disp_nodes: np.ndarray | None = None
    track_times: np.ndarray | None = None
    track_nodes: np.ndarray | None = None
    track_u: np.ndarray | None = None
    truth: dict | None = None
    full_u: bool = True  # u_final covers every node (disp_nodes None or all)

    @classmethod
    def from_result(cls, result) -> Data:
        """The per-node support forces [N] and final displacements [m] of a SimResult (a
        simulated experiment, e.g. to test what a fit recovers)."""
        return cls(times=result.times, forces=result.fy, nodes=result.bottom_nodes, u_final=result.u_final)


@dataclass
class FitOptions:
    """What the fit uses and how: forces (nodes, total or none), displacements (final,
    surface or none), noise levels sigma_force [N], sigma_force_rel (fraction of the
    reading), sigma_disp [m] (None: estimated from the residuals), parameters to fix and
    a start (by name, in their units: [Pa], [Pa*s]), the integrator, threads and the seed
    of the start search."""

    forces: str = "nodes"  # nodes | total | none
    displacements: str = "final"  # final | surface | none
    sigma_force: float | None = None  # [N]
    sigma_force_rel: float = 0.0  # fraction of the reading
    sigma_disp: float | None = None  # [m]
    fix: dict = field(default_factory=dict)
    start: dict | None = None
    method: str | None = None
    threads: int = 1
    seed: int = 0
    progress: object = None  # called as progress(forward runs so far) after every batch of runs


@dataclass
class FitResult:
    """The fitted parameters by name (values, stderr: moduli [Pa], viscosities [Pa*s],
    Poisson ratios; `units` gives each), their correlation, the identifiability verdict and
    poorly determined directions, the noise levels used (sigma_force [N], sigma_disp [m]),
    chi2, residual RMS per data group and phase, cost and wall_time_s [s]."""

    values: dict
    stderr: dict
    correlation: np.ndarray
    names: list
    identifiable: dict
    directions: list  # poorly determined directions, one sentence each
    fixed: dict
    n_forward_runs: int
    n_jacobians: int
    iterations: int
    cost: float
    status: str
    wall_time_s: float
    start: dict
    start_from: str
    sigma_force: float | None
    sigma_disp: float | None
    singular_values: list
    n_residuals: int
    chi2: float
    residual_rms: dict  # per data group and phase, in units of sigma
    units: dict = field(default_factory=dict)
    group_rss: dict = field(default_factory=dict)  # per data group: (n, sum of squared raw residuals)
    residual_lag1: float | None = None  # lag-1 autocorrelation of the force residuals in time
    misfit: bool = False  # the force residuals say the model does not describe the data (a warning says why)
    warnings: list = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """Whether every fitted parameter is identifiable from the data."""
        return all(self.identifiable.values())

    def aic_bic(self) -> tuple[float, float]:
        """Akaike and Bayesian information criteria of the weighted fit (Gaussian errors with
        the sigmas used): chi2 + 2 p and chi2 + p ln n."""
        p = len(self.names)
        return self.chi2 + 2 * p, self.chi2 + p * math.log(max(self.n_residuals, 1))


class _Problem:
    """Residuals and Jacobians in fit coordinates, sharing batched forward runs."""

    def __init__(self, fm: ForwardModel, data: Data, opts: FitOptions, free: list, sig_f: float, sig_u: float,
                 f_scale_rel: np.ndarray | None):
        self.fm, self.data, self.opts = fm, data, opts
        self.free = free  # Parameter objects that are fitted
        self.sig_f, self.sig_u = sig_f, sig_u
        self.f_rel = f_scale_rel
        self.fixed = dict(opts.fix)
        self.cache: dict = {}
        self.n_jac = 0
        y = []
        if data.forces is not None and opts.forces != "none":
            y.append(self._force_data())
        if data.u_final is not None and opts.displacements != "none":
            y.append(np.asarray(data.u_final, float)[self.fm.observed.disp_rows].ravel())
        if data.track_u is not None:
            y.append(np.asarray(data.track_u, float).ravel())
        self.y = np.concatenate(y) if y else np.zeros(0)

    # ------------------------------------------------------------ coordinates
    def to_values(self, x: np.ndarray) -> dict:
        v = dict(self.fixed)
        for p, xi in zip(self.free, x):
            v[p.name] = math.exp(xi) if p.positive else xi * POISSON_SCALE
        return v

    def to_x(self, vals: dict) -> np.ndarray:
        return np.array([math.log(vals[p.name]) if p.positive else vals[p.name] / POISSON_SCALE for p in self.free])

    def bounds(self):
        lo = [-np.inf if p.positive else POISSON_BOUNDS[0] / POISSON_SCALE for p in self.free]
        hi = [np.inf if p.positive else POISSON_BOUNDS[1] / POISSON_SCALE for p in self.free]
        return np.array(lo), np.array(hi)

    # ------------------------------------------------------------ data and residuals
    def _force_data(self):
        f = np.asarray(self.data.forces, float)
        if self.opts.forces == "total" and f.shape[1] > 1:
            f = f.sum(axis=1, keepdims=True)
        return f.ravel()

    def _disp_sel(self):
        return self.fm.observed.disp_nodes

    def weights(self) -> np.ndarray:
        w = []
        if self.data.forces is not None and self.opts.forces != "none":
            n = self._force_data().size
            if self.f_rel is not None and self.opts.sigma_force_rel > 0:
                s = np.sqrt(self.sig_f ** 2 + (self.opts.sigma_force_rel * self.f_rel) ** 2)
            else:
                s = np.full(n, self.sig_f)
            w.append(1.0 / s)
        if self.data.u_final is not None and self.opts.displacements != "none":
            w.append(np.full(len(self.fm.observed.disp_rows) * np.asarray(self.data.u_final).shape[1], 1.0 / self.sig_u))
        if self.data.track_u is not None:
            w.append(np.full(np.asarray(self.data.track_u).size, 1.0 / self.sig_u))
        return np.concatenate(w) if w else np.zeros(0)

    def predictions(self, sets: list[dict]) -> list[np.ndarray]:
        res = self.fm.simulate(sets)
        out = []
        for i in range(len(sets)):
            if not res.ok[i]:
                out.append(None)
                continue
            ob = self.fm.observables(res, i)
            parts = [ob[k].ravel() for k in ("forces", "disp", "track") if k in ob]
            out.append(np.concatenate(parts))
        return out

    def residual(self, x: np.ndarray) -> np.ndarray:
        key = x.tobytes()
        if key not in self.cache:
            self.cache = {key: self.predictions([self.to_values(x)])[0]}
        pred = self.cache[key]
        if pred is None:  # an unstable or folded run: push the optimizer away
            return np.full(self.y.size, 1e6)
        return (pred - self.y) * self.weights()

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        self.n_jac += 1
        r0 = self.residual(x)
        sets = []
        hs = []
        lo, hi = self.bounds()
        for k in range(len(x)):
            h = FD_STEP * max(1.0, abs(x[k])) if not self.free[k].positive else FD_STEP
            if x[k] + h > hi[k]:
                h = -h
            xp = x.copy()
            xp[k] += h
            sets.append(self.to_values(xp))
            hs.append(h)
        preds = self.predictions(sets)
        w = self.weights()
        J = np.empty((r0.size, len(x)))
        for k, (p, h) in enumerate(zip(preds, hs)):
            if p is None:
                raise SimulationError(f"fit: the forward run failed next to {self.to_values(x)}")
            J[:, k] = ((p - self.y) * w - r0) / h
        return J


def observed_for(scene, data: Data, opts: FitOptions, fm_plan_times=None) -> Observed:
    """The Observed layout of the data (validated against the scene)."""
    if opts.forces not in ("nodes", "total", "none"):
        raise InputError("--forces", f"must be nodes, total or none (got {opts.forces!r})")
    if opts.displacements not in ("final", "surface", "none"):
        raise InputError("--displacements", f"must be final, surface or none (got {opts.displacements!r})")
    if opts.forces != "none" and data.forces is None:
        raise InputError("--forces", f"{opts.forces} forces were asked for but the data have none")
    if opts.displacements != "none" and data.u_final is None:
        raise InputError("--displacements", f"{opts.displacements} displacements were asked for but the data have "
                         "no final displacements (nodes file)")
    if opts.forces == "nodes" and data.forces is not None and data.forces.shape[1] == 1 and \
            len(scene.boundary.support) > 1:
        raise InputError("--forces", "the data hold one total force; use --forces total")
    disp_nodes = disp_rows = None
    if opts.displacements != "none":
        # u_final's rows are the nodes data.disp_nodes (default every node); "surface" keeps
        # those on the outer surface, as a 3D scanner sees them
        have = np.arange(scene.mesh.n_nodes) if data.disp_nodes is None else np.asarray(data.disp_nodes)
        disp_rows = np.arange(len(have)) if opts.displacements == "final" else \
            np.flatnonzero(np.isin(have, scene.mesh.surface_nodes))
        if len(disp_rows) == 0:
            raise InputError("--displacements", "none of the displaced nodes lies on the surface")
        disp_nodes = have[disp_rows]
    return Observed(forces=opts.forces, disp=opts.displacements, disp_nodes=disp_nodes, disp_rows=disp_rows,
                    track_nodes=None if data.track_nodes is None else np.asarray(data.track_nodes))


RESTARTS = 2  # Latin-hypercube points tried again when a fit leaves correlated residuals


def fit(scene, data: Data, opts: FitOptions | None = None) -> FitResult:
    """Fit the scene's material parameters to the data (times [s], forces [N], displacements
    [m]) -> FitResult: moduli [Pa], viscosities [Pa*s] and Poisson ratios, by name.

    A fit whose residuals are a smooth curve (the misfit warning) may have stopped short or sit
    in a local minimum of a many-branch model: it is refitted from its own solution and from
    the next best Latin-hypercube points, and the fit of lowest cost is kept (start_from says
    which; n_forward_runs counts them all)."""
    from dataclasses import replace
    opts = opts or FitOptions()
    t0 = time.perf_counter()
    res, others = _fit_once(scene, data, opts)
    if not res.misfit or opts.start is not None:
        return res
    # first from its own solution (a fresh trust region, noise estimate and set of held
    # parameters), then from the next best Latin-hypercube points
    starts = [("its own solution", res.values)] + [(f"Latin-hypercube point {i + 2}", alt)
                                                  for i, alt in enumerate(others[:RESTARTS])]
    best, runs = res, res.n_forward_runs
    for label, alt in starts:
        try:
            r2, _ = _fit_once(scene, data, replace(opts, start={k: v for k, v in alt.items() if k not in opts.fix}))
        except (SimulationError, np.linalg.LinAlgError, ValueError):
            continue
        runs += r2.n_forward_runs
        if _comparable_cost(r2, res) < _comparable_cost(best, res):
            best = replace(r2, start_from=f"{res.start_from}; refitted from {label} (lower cost)")
    return replace(best, wall_time_s=time.perf_counter() - t0, n_forward_runs=runs)


def _with_time_note(m: dict, fm: ForwardModel) -> dict:
    if fm.time_shift_s > 1e-9 * max(1.0, float(fm.plan.times[-1])):
        m = {**m, "warnings": [*m.get("warnings", []), f"sample times were moved onto the nearest simulated output "
                               f"time, by up to {fm.time_shift_s:.3g} s"]}
    return m


def _comparable_cost(r: FitResult, ref: FitResult) -> float:
    """Sum of squared raw residuals per data group over the reference fit's noise levels: each
    fit estimates its own noise from its own residuals, so their costs do not compare."""
    total = 0.0
    for g, (_, rss) in r.group_rss.items():
        sig = ref.sigma_force if g == "forces" else ref.sigma_disp
        total += rss / (sig * sig) if sig else rss
    return total


def _fit_once(scene, data: Data, opts: FitOptions) -> tuple[FitResult, list]:
    """One fit from the start _start picks -> (result, the other start points worth trying)."""
    t_start = time.perf_counter()
    ob = observed_for(scene, data, opts)
    fm = ForwardModel(scene, ob, method=opts.method, threads=opts.threads, progress=opts.progress)
    if data.forces is not None and opts.forces != "none":
        if data.times is None:
            raise InputError("forces:t", "the force samples need their times")
        ob = Observed(**{**ob.__dict__, "t_index": fm.record_index(np.asarray(data.times, float), "forces")})
    if data.track_u is not None:
        ob = Observed(**{**ob.__dict__, "track_index": fm.record_index(np.asarray(data.track_times, float),
                                                                        "tracks")})
    fm.observed = ob
    names = fm.names
    for k, v in opts.fix.items():
        p = fm.parameter(k)
        _check_value(p, v, "--fix")
    free = [p for p in fm.params if p.name not in opts.fix]
    if not free:
        raise InputError("--fix", "every parameter is fixed; nothing to fit")
    start, start_from, others = _start(scene, data, opts, fm, free)
    for k, v in opts.fix.items():
        start[k] = float(v)
    # a parameter the data cannot determine is held at its start: the others are fitted given
    # it, and the result says it was not identified (not a number the data never fixed).  A
    # direction that is flat at the start is held from the first pass (a fit along it only
    # wanders); the verdict at the solution decides, and a held parameter that turns out to
    # be determined there is freed and fitted.
    all_free = list(free)
    held_dirs: list = []
    weak0 = _weak_at(fm, data, opts, free, start, rcond=START_RCOND)
    # a start far from the data (a Latin-hypercube point) can look flat in every direction:
    # then nothing is held, and the verdict at the solution decides
    held = {k: start[k] for k in weak0} if len(weak0) < len(all_free) else {}
    res = None
    weak_now: set = set()
    held_fit: dict = {}
    for _ in range(3):
        if res is not None and not [p for p in all_free if p.name not in held]:
            break  # every parameter is weak at the solution: keep that fit, none of them identified
        held_fit = dict(held)
        free = [p for p in all_free if p.name not in held]
        opts2 = FitOptions(**{**opts.__dict__, "fix": {**opts.fix, **held}})
        res = _fit_free(fm, data, opts2, free, {**(start if res is None else res["vals"]), **held}, runs=res)
        check = _weak_at(fm, data, opts, all_free, res["vals"], with_directions=True)
        weak_now = set(check[0])
        held_dirs = check[1]
        if weak_now == set(held):
            break
        held = {k: start[k] for k in weak_now}
    held = held_fit
    vals, se, corr, ident, directions, sv = (res[k] for k in ("vals", "se", "corr", "ident", "directions", "sv"))
    sol, r, prob, n_jac, iterations, sig_f, sig_u = (res[k] for k in ("sol", "r", "prob", "n_jac", "iterations",
                                                                     "sig_f", "sig_u"))
    stderr = {p.name: s_ for p, s_ in zip(free, se)}
    for k in opts.fix:
        stderr[k] = 0.0
    for k in held:
        stderr[k] = math.nan
        ident[k] = False
    for k in weak_now - set(held):  # fitted, but weakly determined at the solution
        ident[k] = False
    directions = list(dict.fromkeys(held_dirs + directions))  # a held direction is also found at the solution
    _plausible(vals, fm)
    return FitResult(
        values={n: float(vals[n]) for n in names}, stderr={n: float(stderr[n]) for n in names}, correlation=corr,
        names=[p.name for p in free], identifiable=ident, directions=directions,
        fixed={k: v for k, v in opts.fix.items() if k not in held},
        n_forward_runs=fm.n_runs, n_jacobians=n_jac, iterations=iterations, cost=float(0.5 * r @ r),
        status=sol.message, wall_time_s=time.perf_counter() - t_start, start=start, start_from=start_from,
        sigma_force=sig_f if data.forces is not None and opts.forces != "none" else None,
        sigma_disp=sig_u if data.u_final is not None and opts.displacements != "none" else None,
        singular_values=sv.tolist(), n_residuals=int(r.size), chi2=float(r @ r),
        residual_rms=_phase_rms(prob, r, fm), units={p.name: p.unit for p in fm.params},
        group_rss=_group_rss(prob, r), **_with_time_note(_misfit(prob, r, data, opts), fm)), others


def _weak_at(fm, data, opts, free, vals, with_directions=False, rcond=None):
    """Names (and the directions in words) of the parameters the data do not determine at vals."""
    f_peak = float(np.max(np.abs(data.forces))) if data.forces is not None else 1.0
    u_peak = float(np.max(np.abs(data.u_final))) if data.u_final is not None else 1.0
    prob = _Problem(fm, data, opts, free, 1e-3 * f_peak, 1e-3 * u_peak, None)
    ident, directions, _ = _identifiability(prob.jacobian(prob.to_x(vals)), free, rcond or IDENT_RCOND)
    weak = [k for k, ok in ident.items() if not ok]
    return (weak, directions) if with_directions else weak


def _inside(x, lo, hi):
    """x moved strictly inside [lo, hi] (least_squares needs a feasible start)."""
    pad = 1e-9 * np.maximum(1.0, np.abs(x))
    return np.minimum(np.maximum(x, lo + pad), hi - pad)


def _fit_free(fm, data: Data, opts: FitOptions, free: list, start: dict, runs: dict | None = None) -> dict:
    """Fit the free parameters from start; returns the solution and its uncertainty."""
    from scipy.optimize import least_squares
    f_peak = float(np.max(np.abs(data.forces))) if data.forces is not None else 1.0
    u_peak = float(np.max(np.abs(data.u_final))) if data.u_final is not None else 1.0
    # provisional noise levels: 1e-3 of each group's peak (also the scale of the
    # identifiability test, which must not depend on how noisy each group happens to be)
    unit_f, unit_u = 1e-3 * f_peak, 1e-3 * u_peak
    sig_f = opts.sigma_force if opts.sigma_force is not None else \
        (FLOOR_REL * f_peak if opts.sigma_force_rel > 0 else unit_f)
    sig_u = opts.sigma_disp if opts.sigma_disp is not None else unit_u
    estimate = (opts.sigma_force is None and data.forces is not None and opts.forces != "none") or \
        (opts.sigma_disp is None and data.u_final is not None and opts.displacements != "none") or \
        opts.sigma_force_rel > 0
    f_rel = None
    x = None
    n_jac = iterations = 0
    sol = None
    if opts.sigma_force_rel > 0 and data.forces is not None and opts.forces != "none":
        f_rel = np.abs(_Problem(fm, data, opts, free, sig_f, sig_u, None)._force_data())  # the readings, to start
    for _ in range(6):
        prob = _Problem(fm, data, opts, free, sig_f, sig_u, f_rel)
        if x is None:
            lo, hi = prob.bounds()
            xs = prob.to_x(start)
            lo, hi = np.maximum(lo, xs - LOG_RANGE), np.minimum(hi, xs + LOG_RANGE)
        x0 = _inside(prob.to_x(start) if x is None else x, lo, hi)
        sol = least_squares(prob.residual, x0, jac=prob.jacobian, bounds=(lo, hi), method="trf", x_scale="jac",
                            ftol=LSQ_TOL, xtol=LSQ_TOL, gtol=LSQ_TOL, max_nfev=MAX_NFEV)
        x = sol.x
        n_jac += prob.n_jac
        iterations += int(sol.nfev)
        vals = prob.to_values(x)
        replanned = fm.refine_at(vals)
        if not estimate and not replanned:
            break
        if estimate:
            r = prob.residual(x)
            rel_moved = False
            if opts.sigma_force_rel > 0:
                # iteratively reweighted: the noise of a reading is a fraction of the model's value
                pred = prob.predictions([vals])[0]
                nf = prob._force_data().size if data.forces is not None and opts.forces != "none" else 0
                new_rel = np.abs(pred[:nf]) if pred is not None else f_rel
                if f_rel is not None and new_rel is not None:
                    w_old = 1 / np.sqrt(sig_f**2 + (opts.sigma_force_rel * f_rel) ** 2)
                    w_new = 1 / np.sqrt(sig_f**2 + (opts.sigma_force_rel * new_rel) ** 2)
                    rel_moved = bool(np.max(np.abs(w_new / w_old - 1)) > 0.01)
                f_rel = new_rel
            groups = _groups(prob)
            new_f, new_u = sig_f, sig_u
            if opts.sigma_force is None and opts.sigma_force_rel == 0 and "forces" in groups:
                g = groups["forces"]
                new_f = max(float(np.sqrt(np.mean((r[g] * prob.sig_f) ** 2))), EST_FLOOR_REL * f_peak)
            if opts.sigma_disp is None and "disp" in groups:
                g = groups["disp"]
                new_u = max(float(np.sqrt(np.mean((r[g] * prob.sig_u) ** 2))), EST_FLOOR_REL * u_peak)
            # only the ratio of the groups' noise levels moves the solution (one common factor
            # does not); exact data leave both at round-off, where refitting buys nothing
            two = len(groups) > 1
            exact = new_f <= 1e-9 * f_peak and new_u <= 1e-9 * u_peak
            settled = (not two or exact or abs((new_f / new_u) / (sig_f / sig_u) - 1) < 0.1) and not rel_moved
            sig_f, sig_u = new_f, new_u
            if settled and not replanned:
                break
    prob = _Problem(fm, data, opts, free, sig_f, sig_u, f_rel)
    r = prob.residual(x)
    J = prob.jacobian(x)
    unit = _Problem(fm, data, opts, free, unit_f, unit_u, None)
    unit.cache = {}
    J_unit = unit.jacobian(x)
    n_jac += 2
    vals = prob.to_values(x)
    se, corr = _covariance(J, free, vals)
    ident, directions, sv = _identifiability(J_unit, free)
    for i, p in enumerate(free):
        # practical identifiability: at the data's noise the parameter is known only within
        # a factor e (moduli) or 0.1 (Poisson ratio)
        rel = se[i] / vals[p.name] if p.positive else se[i] / POISSON_SCALE
        if ident[p.name] and not rel <= IDENT_SE_LOG:
            ident[p.name] = False
            directions.append(f"{p.name} not identifiable at this noise level (standard error {se[i]:.3g} "
                              f"{p.unit} for {vals[p.name]:.4g})")
    if runs is not None:
        n_jac += runs["n_jac"]
        iterations += runs["iterations"]
    return dict(vals=vals, se=se, corr=corr, ident=ident, directions=directions, sv=sv, sol=sol, r=r, prob=prob,
                n_jac=n_jac, iterations=iterations, sig_f=sig_f, sig_u=sig_u)


# a noise level estimated from residuals is not taken below this fraction of the group's peak:
# "exact" data still carry the forward model's discretisation error (~1e-7 here), and weights
# of 1e14 would make the standard errors of the directions those data fix claim a precision
# the optimiser never reaches
EST_FLOOR_REL = 1e-6
MISFIT_LAG1 = 0.3  # white noise gives ~0 (+-1/sqrt(n)); a model that cannot follow the data, towards 1
MISFIT_RMS = 2.0  # residual rms over a noise level the user gave
EXACT_REL = 1e-6  # raw force residuals below this fraction of the peak: exact data, no noise to test


def _misfit(prob: _Problem, r: np.ndarray, data: Data, opts: FitOptions) -> dict:
    """{residual_lag1, warnings}: where the noise level is estimated from the residuals, a
    wrong model still reaches rms / noise = 1; what gives it away is that its residuals are
    not noise but a smooth curve, correlated from one sample to the next."""
    groups = _groups(prob)
    if "forces" not in groups:
        return {}
    w = prob.weights()
    sl = groups["forces"]
    idx = prob.fm.observed.t_index
    raw = (r[sl] / w[sl]).reshape(len(idx), -1)
    rr = r[sl].reshape(raw.shape)
    # push and keep only: in the release the support force of a free body is about zero, and
    # its residuals are the noise floor's, whatever the model
    names = [p.name for p in prob.fm.plan.phases]
    loaded = np.isin(prob.fm.plan.phase_of_times()[idx], [i for i, n in enumerate(names) if n != "release"])
    raw, rr = raw[loaded], rr[loaded]
    den = float(np.sum(rr ** 2))
    if den == 0 or len(rr) < 3:
        return {}
    lag1 = float(np.sum(rr[1:] * rr[:-1]) / den)
    out = {"residual_lag1": lag1, "misfit": False, "warnings": []}
    peak = float(np.max(np.abs(data.forces)))
    if np.sqrt(np.mean(raw ** 2)) <= EXACT_REL * peak:
        return out
    limit = max(MISFIT_LAG1, 3.0 / np.sqrt(rr.size))  # white noise: 0 +- 1/sqrt(n)
    if lag1 > limit:
        out["misfit"] = True
        out["warnings"].append(f"the force residuals are correlated in time (lag-1 autocorrelation {lag1:.2f}; "
                               "noise gives about 0): the model does not describe these data; compare models "
                               "with --compare")
    elif opts.sigma_force is not None or opts.sigma_force_rel > 0:
        ratio = float(np.sqrt(den / rr.size))
        if ratio > MISFIT_RMS:
            out["misfit"] = True
            out["warnings"].append(f"the force residuals during push and keep are {ratio:.2g} x the noise level "
                                   "given: the model does not describe these data, or the noise is larger; compare "
                                   "models with --compare")
    return out


def _group_rss(prob: _Problem, r: np.ndarray) -> dict:
    w = prob.weights()
    out = {}
    for g, sl in _groups(prob).items():
        raw = r[sl] / w[sl]
        out[g] = (int(raw.size), float(raw @ raw))
    return out


def _groups(prob: _Problem) -> dict:
    out = {}
    k = 0
    if prob.data.forces is not None and prob.opts.forces != "none":
        n = prob._force_data().size
        out["forces"] = slice(k, k + n)
        k += n
    if prob.data.u_final is not None and prob.opts.displacements != "none":
        n = len(prob.fm.observed.disp_rows) * np.asarray(prob.data.u_final).shape[1]
        out["disp"] = slice(k, k + n)
        k += n
    if prob.data.track_u is not None:
        out["track"] = slice(k, k + np.asarray(prob.data.track_u).size)
    return out


def _phase_rms(prob: _Problem, r: np.ndarray, fm: ForwardModel) -> dict:
    """RMS of the weighted residuals per data group and, for time series, per phase."""
    out = {}
    groups = _groups(prob)
    times = fm.plan.times
    phase = fm.plan.phase_of_times()
    names = [p.name for p in fm.plan.phases]
    for g, sl in groups.items():
        rg = r[sl]
        out[g] = float(np.sqrt(np.mean(rg ** 2))) if rg.size else 0.0
        if g == "forces":
            idx = fm.observed.t_index
            per = rg.reshape(len(idx), -1)
            for i, nm in enumerate(names):
                sel = phase[idx] == i
                if sel.any():
                    out[f"forces/{nm}"] = float(np.sqrt(np.mean(per[sel] ** 2)))
        if g == "track":
            idx = fm.observed.track_index
            per = rg.reshape(len(idx), -1)
            for i, nm in enumerate(names):
                sel = phase[idx] == i
                if sel.any():
                    out[f"track/{nm}"] = float(np.sqrt(np.mean(per[sel] ** 2)))
    del times
    return out


def _covariance(J: np.ndarray, free: list, vals: dict):
    """Standard errors (in the parameters' units) and the correlation matrix from the
    Gauss-Newton covariance (J^T J)^-1 of the weighted residuals."""
    U, s, Vt = np.linalg.svd(J, full_matrices=False)
    smax = s.max() if s.size else 1.0
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where(s > 1e-300 * max(smax, 1e-300), 1.0 / s**2, np.inf)
    cov_x = (Vt.T * inv) @ Vt
    se_x = np.sqrt(np.maximum(np.diag(cov_x), 0.0))
    se = np.array([vals[p.name] * se_x[i] if p.positive else se_x[i] * POISSON_SCALE for i, p in enumerate(free)])
    d = np.where((se_x > 0) & np.isfinite(se_x), se_x, 1.0)
    corr = cov_x / d[:, None] / d[None, :]
    return se, corr


def _identifiability(J: np.ndarray, free: list, rcond: float = None):
    """(identifiable by name, the poorly determined directions in words, relative singular
    values).  J is weighted at 1e-3 of each data group's peak, with columns per log unit of a
    modulus and per POISSON_SCALE of a Poisson ratio, so the test measures relative
    sensitivity, not how noisy the data are."""
    U, s, Vt = np.linalg.svd(J, full_matrices=False)
    smax = s.max() if s.size else 1.0
    ident = {p.name: True for p in free}
    directions = []
    for k in np.flatnonzero(s < (rcond or IDENT_RCOND) * smax):
        v = Vt[k]
        # the parameters that carry the direction are the ones not identified; the rest of it
        # says what they trade off against
        involved = [free[i] for i in np.flatnonzero(np.abs(v) > 0.3)]
        for p in involved:
            ident[p.name] = False
        terms = " ".join(f"{v[i]:+.2f} {'log ' if free[i].positive else ''}{free[i].name}"
                         for i in np.argsort(-np.abs(v)) if abs(v[i]) > 0.05)
        names_ = [p.name for p in involved]
        who = names_[0] if len(names_) == 1 else ", ".join(names_[:-1]) + " and " + names_[-1]
        others = [free[i].name for i in np.flatnonzero((np.abs(v) > 0.05) & (np.abs(v) <= 0.3))]
        against = f": it trades off against {', '.join(others)}" if others else ""
        directions.append(f"{who} not identifiable from these data{against} (direction {terms}; singular value "
                          f"{s[k] / smax:.2e} of the largest)")
    return ident, directions, s / smax


def _check_value(p, v, fld: str):
    try:
        v = float(v)
    except (TypeError, ValueError):
        raise InputError(fld, f"{p.name} must be a number (got {v!r})") from None
    if not math.isfinite(v):
        raise InputError(fld, f"{p.name} must be finite (got {v!r})")
    if p.positive and v <= 0:
        raise InputError(fld, f"{p.name} must be > 0 [{p.unit}] (got {v:g})")
    if not p.positive and not (POISSON_BOUNDS[0] <= v <= POISSON_BOUNDS[1]):
        raise InputError(fld, f"{p.name} must be in (-1, 0.5) (got {v:g})")


def _plausible(vals: dict, fm: ForwardModel):
    for p in fm.params:
        v = vals[p.name]
        if (p.positive and not v > 0) or (not p.positive and not (-1 < v < 0.5)) or not math.isfinite(v):
            raise SimulationError(f"fit: {p.name} = {v:g} lies outside physics")


def _start(scene, data: Data, opts: FitOptions, fm: ForwardModel, free: list) -> tuple[dict, str]:
    """(start values, how they were found)."""
    if opts.start is not None:
        return {**fm.start(), **opts.start}, "given", []
    if (data.forces is not None and opts.forces == "nodes" and data.u_final is not None and data.full_u
            and (data.disp_nodes is None or len(data.disp_nodes) == scene.mesh.n_nodes)
            and scene.material.is_three_element() and data.times is not None):
        # the closed-form estimate of the body as if it were uniform: the start of every region
        try:
            from .identify import identify
            pr = scene.protocol
            est = identify(data.times, data.forces, data.u_final, scene.mesh, pr.t_push, pr.t_keep,
                           nodes=data.nodes, boundary=scene.boundary)
            v = est.values
            if all(math.isfinite(v[k]) for k in ("E", "c1", "c2", "gamma")) and v["E"] > 0 and v["c1"] > 0 and \
                    v["c2"] > 0 and -1 < v["gamma"] < 0.5:
                key = {"E": "E", "c1": "c1", "c2": "c2", "poisson": "gamma"}
                start = {p.name: v[key[p.key]] for p in fm.params}
                how = "closed-form estimate" + ("" if scene.material.uniform else " (of the body as uniform)")
                return start, how, []
        except (InputError, SimulationError, np.linalg.LinAlgError, ValueError):
            pass
    return _lhs_start(fm, data, opts, free)


def _lhs_start(fm: ForwardModel, data: Data, opts: FitOptions, free: list) -> tuple[dict, str, list]:
    """The best of a Latin-hypercube sample: moduli within a factor 10 of the scene's values
    (log-uniform), Poisson ratios in [0.05, 0.48]; one batched run.  Also returns the next
    best points (best first), for a restart."""
    rng = np.random.default_rng(opts.seed)
    base = fm.start()
    f_peak = float(np.max(np.abs(data.forces))) if data.forces is not None else 1.0
    u_peak = float(np.max(np.abs(data.u_final))) if data.u_final is not None else 1.0
    prob = _Problem(fm, data, opts, free, opts.sigma_force or 1e-3 * f_peak, opts.sigma_disp or 1e-3 * u_peak, None)
    scaled = ""
    if data.forces is not None and opts.forces != "none":
        # the forces of a linear body scale with all its moduli and viscosities together: one
        # run sets the level, so a record in other units or of a much stiffer body starts right
        nf = prob._force_data().size
        pred = prob.predictions([{**base, **opts.fix}])[0]
        if pred is not None:
            pf, yf = pred[:nf], prob.y[:nf]
            k = float(pf @ yf / (pf @ pf)) if pf @ pf > 0 else float("nan")
            if math.isfinite(k) and k > 0 and not 1 / 3 < k < 3:
                base = {name: v * k if fm.parameter(name).positive and name not in opts.fix else v
                        for name, v in base.items()}
                scaled = f", around the scene's moduli and viscosities x {k:.3g} (the force level)"
    n = LHS_POINTS
    sets = []
    cols = {}
    for p in free:
        u = (rng.permutation(n) + rng.random(n)) / n
        cols[p.name] = base[p.name] * 10 ** (2 * u - 1) if p.positive else 0.05 + 0.43 * u
    for i in range(n):
        v = dict(base)
        v.update({k: float(c[i]) for k, c in cols.items()})
        v.update(opts.fix)
        sets.append(v)
    sets.append({**base, **opts.fix})
    preds = prob.predictions(sets)
    w = prob.weights()
    costs = [np.inf if p is None else float(np.sum(((p - prob.y) * w) ** 2)) for p in preds]
    order = [int(i) for i in np.argsort(costs) if np.isfinite(costs[i])]
    if not order:
        raise SimulationError("fit: every start point of the Latin-hypercube search failed to run")
    return sets[order[0]], f"best of {len(sets)} Latin-hypercube points{scaled}", [sets[i] for i in order[1:]]


# ------------------------------------------------------------------ model selection
CANDIDATES = ("three-element", "three-element+spring", "two-three-element", "maxwell+spring", "voigt")


def candidate(name: str, scene):
    """A named candidate model as a Material template (one region), its start values taken from
    the scene's first three-element branch (or E = 8 Pa, c1 = 5 Pa*s, c2 = 40 Pa*s)."""
    from .models import Branch, Material, RegionMaterial
    reg = scene.material.regions[0]
    te = next((b for b in reg.branches if b.kind == "three-element"), None)
    E, c1, c2 = (te.values if te is not None else (8.0, 5.0, 40.0))
    nu = reg.branches[0].poisson
    kinds = {
        "three-element": [Branch("three-element", (E, c1, c2), nu)],
        "three-element+spring": [Branch("three-element", (E, c1, c2), nu), Branch("spring", (E / 4,), nu)],
        "two-three-element": [Branch("three-element", (E, c1, c2), nu),
                              Branch("three-element", (E / 2, 4 * c1, 4 * c2), nu)],
        "maxwell+spring": [Branch("maxwell", (E, c2), nu), Branch("spring", (E / 4,), nu)],
        "voigt": [Branch("voigt", (E, c1), nu)],
    }
    if name not in kinds:
        raise InputError("--model", f"unknown model {name!r} (built in: {', '.join(CANDIDATES)}; or a TOML file with "
                         "[[material.branches]])")
    return Material((RegionMaterial(tuple(kinds[name]), reg.density),) * len(scene.regions))


def model_from_file(path, scene):
    """A Material template from a TOML file's [material] section (branches or E, c1, c2)."""
    from .scene import read_toml
    d = read_toml(path, "model file")
    raw = scene.to_dict()
    mat = d.get("material")
    if not isinstance(mat, dict):
        raise InputError(str(path), "needs a [material] table (with [[material.branches]] or E, c1, c2)")
    new = {k: v for k, v in raw["material"].items() if k not in ("E", "c1", "c2", "branches")}
    new.update(mat)
    raw["material"] = new
    from .scene import from_dict
    return from_dict(raw).material


@dataclass
class Comparison:
    names: list
    results: list  # FitResult per model (None where the fit failed)
    errors: list  # reason per model, or None
    aic: list
    bic: list

    def ranking(self, by: str = "bic") -> list[int]:
        crit = self.bic if by == "bic" else self.aic
        return sorted(range(len(self.names)), key=lambda i: (not math.isfinite(crit[i]), crit[i]))


def information(res: FitResult, n_groups: dict, known_sigma: bool) -> tuple[float, float]:
    """(AIC, BIC).  With the noise levels given, -2 log L = chi2; with estimated levels, the
    profile likelihood of each data group, sum_g n_g ln(RSS_g / n_g)."""
    p = len(res.names)
    n = res.n_residuals
    if known_sigma:
        m2ll = res.chi2
    else:
        m2ll = sum(ng * math.log(max(rss / ng, 1e-300)) for ng, rss in n_groups.values())
    return m2ll + 2 * p, m2ll + p * math.log(max(n, 1))


def compare(scene, data: Data, models: list, opts: FitOptions | None = None) -> Comparison:
    """Fit each (name, Material template) to the same data; rank by AIC and BIC."""
    opts = opts or FitOptions()
    names, results, errors, aic, bic = [], [], [], [], []
    known = opts.sigma_force is not None or opts.sigma_force_rel > 0
    known = known and (opts.sigma_disp is not None or data.u_final is None or opts.displacements == "none")
    for name, template in models:
        names.append(name)
        try:
            sc = scene.with_material(template)
            res = fit(sc, data, FitOptions(**{**opts.__dict__, "start": None}))
            results.append(res)
            errors.append(None)
            a, b = information(res, res.group_rss, known)
        except (InputError, SimulationError) as e:
            results.append(None)
            errors.append(str(e))
            a = b = math.inf
        aic.append(a)
        bic.append(b)
    return Comparison(names, results, errors, aic, bic)
