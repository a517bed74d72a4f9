"""The contact of a record, to a part of a sample (rheobatch.experiment reads records through it).

records.conditioning finds contact to within -4..+3 samples (its walk-back).  That is too
coarse for a fit: at 10 Hz one sample of a 25 um/s ramp is 2.5 um, 5 % of a 50 um push, and the
estimates move with it.  contact_hinge refines it by a hinge fit of the force around it, and
refined() re-bases the record there: times from the contact, displacements from the plate's
position at it.  The refined record keeps the one it came from (_unrefined) and the contact's
standard error (_contact_se), which experiment.tare_numbers carries through the model.
"""
from __future__ import annotations

import numpy as np


HINGE_STEPS = 50  # candidate contact times per sample interval
HINGE_SPAN = 6  # samples either side of the detected contact searched
HINGE_RISE = 0.8  # the window ends where the force reaches this part of its peak (or the ramp ends)
HINGE_MAX = 200  # samples after contact at most
HINGE_PRE = 30  # samples before the detected contact (the local level)
JUMP_SIGMA = 3.0  # a viscous jump at contact is fitted only where it lowers the residuals by 3 sd


def _hinge_rss(tt, yy, grid, jump: bool) -> np.ndarray:
    """Residual sums of squares of the hinge at every candidate contact time (one batched
    least-squares solve); with jump, a candidate whose jump comes out negative (a pull) takes
    the fit without it."""
    u = np.maximum(tt[None, :] - grid[:, None], 0.0)
    one = np.ones_like(u)
    # the level before contact, fitted here too: the pre-contact line of the whole record can be
    # tilted by a dip too shallow to be found as one
    cols = [one, one * (tt - tt[0])[None, :], u, u * u, u ** 3] + ([(u > 0).astype(float)] if jump else [])
    X = np.stack(cols, axis=2)  # (G, n, k)
    scale = np.sqrt(np.einsum("gnk,gnk->gk", X, X)) + 1e-300  # columns scaled: u^3 is tiny in seconds
    Xs = X / scale[:, None, :]
    G = np.einsum("gnk,gnl->gkl", Xs, Xs) + 1e-12 * np.eye(X.shape[2])
    coef = np.linalg.solve(G, np.einsum("gnk,n->gk", Xs, yy)[:, :, None])[:, :, 0] / scale
    r = yy[None, :] - np.einsum("gnk,gk->gn", X, coef)
    rss = np.einsum("gn,gn->g", r, r)
    if jump:
        rss = np.where(coef[:, -1] < 0, _hinge_rss(tt, yy, grid, False), rss)
    return rss


def contact_hinge(rec):
    """(t_c [s] on the record's clock, its standard error [s]) from the force around the
    detected contact: after the pre-contact level line (records.conditioning) is subtracted,
    F = l0 + l1 t + a u + b u^2 + c u^3 (+ j, a viscous jump, where it is significant) with
    u = (t - t_c)_+ and the local level l0 + l1 t,
    least squares for every candidate t_c on a grid of 1/HINGE_STEPS of a sample within
    HINGE_SPAN samples of the detected one, over the rise (to HINGE_RISE of the peak or the
    ramp's end); the best kept.  The standard error is the half-width of the candidates whose
    residual sum of squares is within one noise variance of the best (a profile likelihood).
    None where the record has no pre-contact readings to see the contact against."""
    c = rec.contact
    if c is None or rec.F_record is None or rec.contact_index < 3:
        return None
    t, F = rec.t_record, rec.F_record
    ic = rec.contact_index
    y = F - (c.baseline + c.slope * (t - t[ic]))
    peak = float(np.max(y[ic:]))
    lo = max(0, ic - HINGE_PRE) if not c.dip else max(c.dip[2][1], ic - HINGE_PRE)
    above = np.flatnonzero(y[ic:] > HINGE_RISE * peak)
    n_up = _advance_samples(rec)
    hi = min(len(t), ic + max(8, min(int(above[0]) if len(above) else HINGE_MAX, n_up, HINGE_MAX)))
    tt, yy = t[lo:hi], y[lo:hi]
    a_, b_ = max(ic - HINGE_SPAN, lo), min(ic + HINGE_SPAN, hi - 4)
    grid = np.concatenate([np.linspace(t[k], t[k + 1], HINGE_STEPS, endpoint=False) for k in range(a_, b_)])
    var = c.noise ** 2
    rss0, rss1 = _hinge_rss(tt, yy, grid, False), _hinge_rss(tt, yy, grid, True)
    rss = rss1 if rss0.min() - rss1.min() > JUMP_SIGMA ** 2 * var else rss0
    best = int(np.argmin(rss))
    var = max(float(rss[best]) / max(len(tt) - 7, 1), var)
    within = grid[rss <= rss[best] + var]
    return float(grid[best]), float(max(within.max() - grid[best], grid[best] - within.min(), 1e-12))


def refined(rec, t_c: float | None = None, se: float | None = None):
    """The record with its contact at t_c on the record's clock (default: contact_hinge): times
    from there (the samples after it), displacements from the plate's position there (the
    least-squares line through the next samples, extended to t_c).  A sample is too coarse a
    unit: at 10 Hz one sample of a 25 um/s ramp is 2.5 um, 5 % of a 50 um push."""
    from dataclasses import replace
    if t_c is None:
        h = contact_hinge(rec)
        if h is None:
            return rec
        t_c, se = h
    t, d, F = rec.t_record, rec.d_record, rec.F_record
    keep = t > t_c
    i0 = int(np.flatnonzero(keep)[0])
    d_c = _position_at(t, d, t_c, i0)
    Fr = F[keep]
    out = replace(rec, t=t[keep] - t_c, d=d[keep] - d_c, F=Fr - rec.tare_offset, F_raw=Fr.copy(),
                  contact_index=i0, t_contact=float(t_c), d_contact=d_c,
                  notes=[*rec.notes, f"contact: refined to {t_c:.6g} s (+- {se:.2g} s, "
                         f"{se / rec.sampling.dt_median:.2g} samples) by a hinge fit of the force around it, "
                         f"{t_c - rec.t_contact:+.3g} s from the sample found; displacement from {d_c:.6g} m, "
                         "the plate's position there"])
    out._unrefined = getattr(rec, "_unrefined", rec)
    out._contact_se = se
    return out


def _position_at(t, d, t_c: float, i0: int, half: int = 100) -> float:
    """The plate's position at t_c [m]: the least-squares linear path (protocols.path) of the
    displacement channel within `half` samples either side, at t_c (a kink where the plate
    starts to move is followed; one noisy reading is not the position)."""
    from ..protocols import path
    from .conditioning import noise_of_second_difference
    a, b = max(0, i0 - half), min(len(t), i0 + half)
    tt, dd = t[a:b], d[a:b]
    keep, _ = path.simplify(tt, dd, path.noise_factor(len(tt)) * noise_of_second_difference(dd))
    if len(keep) < 2:  # pragma: no cover
        return float(np.interp(t_c, tt, dd))
    return float(np.interp(t_c, tt[keep], path.refit(tt, dd, keep)))


def _advance_samples(rec) -> int:
    """Samples in the first advancing phase after contact."""
    for p in rec.phases:
        if p.kind == "advancing" and p.t1 > 0:
            return p.i1 - max(p.i0, 0) + 1
    return 10
