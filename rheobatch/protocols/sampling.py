"""The model at a record's own sample times, for the solvers that record on a grid.

A stepping solver records every output.dt from each phase start and at each phase end; a
record's logger samples where its clock says (jitter of 13 % of the interval is common).  Its
times are not refused: the model is interpolated onto them, linearly between the two records
of the same phase that bracket a sample (extrapolated from the phase's first two records before
the first, since the force can jump at a phase start, where the plate's speed changes).  The
error is stated: h^2 / 8 |F''| from the model's own records within each phase
(experiment.sample_error).  The closed form and the reference integrator record at the
record's own times (protocols.phases), where no interpolation is needed.
"""
from __future__ import annotations

import numpy as np


def interpolation(plan, times: np.ndarray):
    """(i0, i1, w): value(t) = (1 - w) y[i0] + w y[i1] at each sample time, or None when the
    plan's protocol is not a measured table (push / keep / release times must be output times)."""
    tab = getattr(plan.scene.protocol, "table", None)
    if tab is None:
        return None
    t = plan.times
    times = np.asarray(times, float)
    phase_t = plan.phase_of_times()
    i0 = np.zeros(len(times), np.int64)
    i1 = np.zeros(len(times), np.int64)
    w = np.zeros(len(times))
    for k, p in enumerate(plan.phases):
        lo = p.t0 + 1e-12 * max(1.0, p.t0)
        sel = np.flatnonzero(((times > lo) | ((k == 0) & (times <= lo))) & (times <= p.t0 + p.duration + 1e-9))
        if not len(sel):
            continue
        own = np.flatnonzero(phase_t == k)
        own = own[t[own] > lo] if k > 0 or len(own) > 1 else own
        if len(own) == 1:  # one record in the phase: from the phase start (the previous record)
            own = np.array([max(int(own[0]) - 1, 0), int(own[0])])
        tt = t[own]
        j = np.clip(np.searchsorted(tt, times[sel]), 1, len(own) - 1)
        a, b = own[j - 1], own[j]
        i0[sel], i1[sel] = a, b
        w[sel] = (times[sel] - t[a]) / (t[b] - t[a])
    # a sample at a record time takes that record (t = 0: the body at rest)
    j = np.clip(np.searchsorted(t, times), 0, len(t) - 1)
    jl = np.maximum(j - 1, 0)
    near = np.where(np.abs(t[jl] - times) < np.abs(t[j] - times), jl, j)
    hit = np.abs(t[near] - times) <= 1e-9 * np.maximum(1.0, np.abs(times))
    i0[hit], i1[hit], w[hit] = near[hit], near[hit], 0.0
    return i0, i1, w


def at(y: np.ndarray, interp) -> np.ndarray:
    """y (nt, ...) at the sample times of `interpolation`."""
    i0, i1, w = interp
    shape = (-1,) + (1,) * (y.ndim - 1)
    return (1 - w).reshape(shape) * y[i0] + w.reshape(shape) * y[i1]


def bound(t: np.ndarray, y: np.ndarray, phase: np.ndarray, interp) -> float:
    """The largest error of `at` over the samples: |(t - t_a)(t - t_b)| / 2 |y''| (the Taylor
    remainder of the line through the records a, b; for a sample between them it is at most
    h^2 / 8 |y''|, more where it extrapolates), with |y''| the largest second divided
    difference of y over the records of the sample's phase.  t, y: the plan's record times and
    values; phase: plan.phase_of_times()."""
    i0, i1, w = interp
    curv = np.zeros(int(phase.max()) + 1)
    for k in range(len(curv)):
        sel = np.flatnonzero(phase == k)
        if len(sel) >= 3:
            tt, yy = t[sel], y[sel]
            s1 = np.diff(yy) / np.diff(tt)
            curv[k] = float(np.max(np.abs(2 * np.diff(s1) / (tt[2:] - tt[:-2]))))
    ts = t[i0] + w * (t[i1] - t[i0])
    return float(np.max(np.abs((ts - t[i0]) * (ts - t[i1])) / 2 * curv[phase[i1]], initial=0.0))
