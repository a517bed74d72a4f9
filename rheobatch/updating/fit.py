"""fit(scene, data, options) -> FitResult: the scene's own run fitted to measured data by
weighted least squares (scipy's trust-region reflective least_squares), the noise levels
estimated where not given, with standard errors and an identifiability verdict."""
from __future__ import annotations

import math
import time

import numpy as np

from ..errors import InputError, SimulationError
from ..forward import ForwardModel, Observed
from ..models.parameters import POISSON_BOUNDS
from .diagnostics import (EST_FLOOR_REL, IDENT_RCOND, _covariance, _group_rss, _groups, _identifiability, _misfit,
                          _phase_rms)
from .problem import POISSON_SCALE, _Problem, observed_for
from .start import START_RCOND, _start
from .types import Data, Direction, FitOptions, FitResult

IDENT_SE_LOG = 1.0  # a parameter known only to within a factor e (at the data's noise) is not identified
MAX_NFEV = 60
LSQ_TOL = 1e-10  # relative: far below any noise, and 1e-10 in log coordinates is 1e-8 % of a modulus
FLOOR_REL = 1e-6  # an absolute force noise floor under a relative one [of the peak]: readings near zero (the
# release, t = 0) would otherwise get weights that let their round-off steer the fit
LOG_RANGE = 30.0  # the fit stays within e^30 of its start in every log coordinate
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
    # a held direction is also found at the solution
    directions = list({str(d): d for d in held_dirs + directions}.values())
    _plausible(vals, fm)
    return FitResult(
        values={n: float(vals[n]) for n in names}, stderr={n: float(stderr[n]) for n in names}, correlation=corr,
        names=[p.name for p in free], identifiable=ident, unidentified=directions,
        fixed={k: v for k, v in opts.fix.items() if k not in held},
        n_forward_runs=fm.n_runs, n_jacobians=n_jac, iterations=iterations, cost=float(0.5 * r @ r),
        status=sol.message, wall_time_s=time.perf_counter() - t_start, start=start, start_from=start_from,
        sigma_force=sig_f if data.forces is not None and opts.forces != "none" else None,
        sigma_disp=sig_u if data.u_final is not None and opts.displacements != "none" else None,
        singular_values=sv.tolist(), n_residuals=int(r.size), chi2=float(r @ r),
        residual_rms=_phase_rms(prob, r, fm), units={p.name: p.unit for p in fm.params},
        group_rss=_group_rss(prob, r), forces=fm.observed.forces, displacements=fm.observed.disp,
        integrator=opts.method or scene.integrator.method, sigma_force_rel=opts.sigma_force_rel,
        n_regions=len(scene.regions), **_with_time_note(_misfit(prob, r, data, opts), fm)), others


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
            directions.append(Direction(params=(p.name,), reason="noise", stderr=float(se[i]),
                                        value=float(vals[p.name]), unit=p.unit))
    if runs is not None:
        n_jac += runs["n_jac"]
        iterations += runs["iterations"]
    return dict(vals=vals, se=se, corr=corr, ident=ident, directions=directions, sv=sv, sol=sol, r=r, prob=prob,
                n_jac=n_jac, iterations=iterations, sig_f=sig_f, sig_u=sig_u)


# a noise level estimated from residuals is not taken below this fraction of the group's peak:
# "exact" data still carry the forward model's discretisation error (~1e-7 here), and weights
# of 1e14 would make the standard errors of the directions those data fix claim a precision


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

