"""The semi-implicit (inertia on) and quasi-static (inertia off) step on element kernels.

Per step: velocities solved implicitly from the mean-stress impulse balance
    (M/dt + G_ff) v_f = M v_f^n / dt - F(e^n, e_D^n, v_c),   G = sum_b a2_b J
then the exact internal-variable update (model notes section 3).  A step is `_begin` (the
right-hand side), a solve with the factor of the segment's system matrix, and `_end`
(update, advance, record).  Small and medium meshes run the whole history inside one
jitted call (`_run`, solving with numba LDL^T factors); large meshes step from Python around
a library factorization (solvers.sparse), where the per-step overhead is small beside the
solve.  Both call the same compiled `_begin` / `_end`: they are calls, not inlined, because a
step's O(n) work dwarfs a call, and one compilation serves both paths (inlined, each path
compiled its own copy: 2.4 s more of a cold test run).

The step's mean rate belongs to its midpoint, so with extrap the recorded force uses the
rate extrapolated half a step (second order), never across a phase change.
"""
from __future__ import annotations

from collections import namedtuple

import numpy as np

from .._jit import njit, njit_inline
from . import ldl
from .passes import (
    _constrained_velocity,
    _copy,
    _copy2,
    _inst_force,
    _is_record,
    _mask_constrained,
    _mean_force,
    _record,
    _strain_state,
    _update,
)

Work = namedtuple("Work", ["th", "ep", "rth", "rep", "rth_p", "rep_p", "H", "smu", "F", "vnew", "cmask", "rhs",
                           "sol", "y"])
# LDL^T factors of several matrices, concatenated: factor f has n[f] rows, its permutation in
# perm[perm_ptr[f]:perm_ptr[f+1]], column pointers Lp[Lp_ptr[f]:Lp_ptr[f+1]] (local to the
# factor), entries Li/Lx[L_ptr[f]:L_ptr[f+1]] and 1/D in Dinv[perm_ptr[f]:perm_ptr[f+1]]
Factors = namedtuple("Factors", ["n", "perm_ptr", "perm", "Lp_ptr", "Lp", "L_ptr", "Li", "Lx", "Dinv"])


def work(ne: int, ndof: int, dim: int, nmax: int) -> Work:
    ns = 6 if dim == 3 else 3
    return Work(np.empty(ne), np.empty((ne, ns)), np.zeros(ne), np.zeros((ne, ns)), np.zeros(ne), np.zeros((ne, ns)),
                np.empty(1 + ns), np.empty(ns), np.empty(ndof), np.empty(ndof), np.empty(ndof, np.bool_),
                np.empty(nmax), np.empty(nmax), np.empty(nmax))


@njit
def _initial(geo, mdl, st, rec, w):
    """Strain and rate of the initial state, and its record at t = 0."""
    _strain_state(st.u, geo, w.th, w.ep, w.H)
    _strain_state(st.v, geo, w.rth, w.rep, w.H)
    _inst_force(geo, mdl.coef[0], mdl.region, mdl.slot, w.th, w.ep, st.thD, st.epD, w.rth, w.rep, w.rth, w.rep, 0.0,
                w.F, w.smu)
    _record(0, 0.0, w.F, rec, st.u)


@njit_inline
def _segment_free(steps, s):
    fid = steps.free_id[s]
    return steps.free[steps.free_ptr[fid]:steps.free_ptr[fid + 1]]


@njit
def _begin(geo, mdl, steps, mass, s, n, st, w):
    """Right-hand side w.rhs[:nf] of step n of segment s (constrained velocities in w.vnew)."""
    dt = steps.dt[s]
    free = _segment_free(steps, s)
    if n == 0:
        _mask_constrained(w.cmask, free)
    _constrained_velocity(st.u, st.v, w.vnew, w.cmask, steps.vc[s], steps.gc0[s], steps.omega[s], dt, (n + 1) * dt)
    _mean_force(geo, mdl.coef[s], mdl.region, mdl.slot, w.th, w.ep, st.thD, st.epD, w.vnew, w.F, w.H, w.smu)
    inertia = mass.shape[0] > 0
    for k in range(free.shape[0]):
        d = free[k]
        r = -w.F[d]
        if inertia:
            r += mass[d] * st.v[d] / dt
        w.rhs[k] = r


@njit
def _end(geo, mdl, steps, s, n, extrap, st, rec, w, io, t0, dt_prev):
    """Take the solved free velocities w.sol[:nf]; update, advance and record.  Returns the
    next record index."""
    dt = steps.dt[s]
    free = _segment_free(steps, s)
    for k in range(free.shape[0]):
        w.vnew[free[k]] = w.sol[k]
    if extrap:
        _copy(w.rth, w.rth_p)
        _copy2(w.rep, w.rep_p)
    coef = mdl.coef[s]
    _update(geo, coef, mdl.region, mdl.slot, w.th, w.ep, st.thD, st.epD, w.vnew, dt, w.rth, w.rep, w.H)
    u, v = st.u, st.v
    for k in range(u.shape[0]):
        u[k] += dt * w.vnew[k]
        v[k] = w.vnew[k]
    if _is_record(n, steps.rec[s], steps.rec_off[s]):
        wx = dt / (dt + dt_prev) if (extrap and (n > 0 or steps.cont[s])) else 0.0
        _inst_force(geo, coef, mdl.region, mdl.slot, w.th, w.ep, st.thD, st.epD, w.rth, w.rep, w.rth_p, w.rep_p,
                    wx, w.F, w.smu)
        _record(io, t0 + (n + 1) * dt, w.F, rec, u)
        io += 1
    return io


@njit_inline
def _factor_solve(fac, f, b, x, y):
    p0, p1 = fac.perm_ptr[f], fac.perm_ptr[f + 1]
    ldl._solve(fac.Lp[fac.Lp_ptr[f]:fac.Lp_ptr[f + 1]], fac.Li[fac.L_ptr[f]:fac.L_ptr[f + 1]],
               fac.Lx[fac.L_ptr[f]:fac.L_ptr[f + 1]], fac.Dinv[p0:p1], fac.perm[p0:p1], b, x, y)


@njit
def _run(geo, mdl, steps, fac, seg_fac, mass, extrap, st, rec, w):
    """The whole run in one call, solving with the LDL^T factor seg_fac[s] of each segment."""
    _initial(geo, mdl, st, rec, w)
    t = 0.0
    dt_prev = 1.0
    io = np.int64(1)  # not the literal 1: _end would compile once for Literal[int](1), once for int64
    for s in range(steps.n_steps.shape[0]):
        nf = _segment_free(steps, s).shape[0]
        f = seg_fac[s]
        rhs = w.rhs[:nf]
        sol = w.sol[:nf]
        y = w.y[:nf]
        for n in range(steps.n_steps[s]):
            _begin(geo, mdl, steps, mass, s, n, st, w)
            _factor_solve(fac, f, rhs, sol, y)
            io = _end(geo, mdl, steps, s, n, extrap, st, rec, w, io, t, dt_prev)
            dt_prev = steps.dt[s]
        t += steps.n_steps[s] * steps.dt[s]
    return io
