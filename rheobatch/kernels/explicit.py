"""Explicit symplectic Euler on element kernels:
v+ = v - dt M^-1 f(u, v, e_D); u+ = u + dt v+; then the exact internal-variable update."""
from __future__ import annotations

import numpy as np

from .._jit import njit
from .implicit import _initial, _segment_free
from .passes import _constrained_velocity, _inst_force, _is_record, _mask_constrained, _record, _update


@njit
def _run(geo, mdl, steps, mass, st, rec, w):
    """Returns the number of records, or -(step+1) if a non-finite value appears."""
    _initial(geo, mdl, st, rec, w)
    u, v = st.u, st.v
    ndof = u.shape[0]
    t = 0.0
    io = 1
    step = 0
    for s in range(steps.n_steps.shape[0]):
        dt = steps.dt[s]
        coef = mdl.coef[s]
        free = _segment_free(steps, s)
        _mask_constrained(w.cmask, free)
        for n in range(steps.n_steps[s]):
            tau = (n + 1) * dt
            _inst_force(geo, coef, mdl.region, mdl.slot, w.th, w.ep, st.thD, st.epD, w.rth, w.rep, w.rth, w.rep, 0.0,
                        w.F, w.smu)
            _constrained_velocity(u, v, w.vnew, w.cmask, steps.vc[s], steps.gc0[s], steps.omega[s], dt, tau)
            for k in range(free.shape[0]):
                d = free[k]
                w.vnew[d] = v[d] - dt * w.F[d] / mass[d]
            _update(geo, coef, mdl.region, mdl.slot, w.th, w.ep, st.thD, st.epD, w.vnew, dt, w.rth, w.rep, w.H)
            bad = False
            for k in range(ndof):
                u[k] += dt * w.vnew[k]
                v[k] = w.vnew[k]
                if not np.isfinite(u[k]):
                    bad = True
            step += 1
            if bad:
                return -step
            if _is_record(n, steps.rec[s], steps.rec_off[s]):
                _inst_force(geo, coef, mdl.region, mdl.slot, w.th, w.ep, st.thD, st.epD, w.rth, w.rep, w.rth, w.rep,
                            0.0, w.F, w.smu)
                _record(io, t + tau, w.F, rec, u)
                io += 1
        t += steps.n_steps[s] * dt
    return io
