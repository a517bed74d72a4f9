"""The modal time loop of kernels.modal in numpy, for one small run in a fresh process.

numba's first call in a process costs about 0.4 s even when every kernel comes from the disk
cache (the CPU target installs its typing and lowering registries; benchmarks/bench_cli.py
measures it as the "numba floor"), while the whole paper-case run steps in tens of
milliseconds.  So the command line's single run (`rheobatch simulate`) asks for loop="auto",
which steps a small run here; the library's default is the numba loop (3-4x faster warm, it
releases the GIL so sets run on parallel threads, and its bits do not depend on what the
process imported before).  The equations, the order of the updates and the records are those
of kernels.modal._run_modal (see its docstring); the two agree to rounding (tests), not to
the bit, so the choice is always the caller's, never the process's state.

Where the plate is prescribed (push, keep) the plate DOFs do not depend on the interior, so a
segment steps the plate first and its coupling into the interior becomes one matrix product;
the interior modes are then independent recurrences, stepped as whole vectors.
"""
from __future__ import annotations

import numpy as np

from .. import config
from ..steps import is_record
from ..models.exact import A1, A2, CR, ETA, KAP, OMX


def choose(n_steps: int, n_interior: int) -> str:
    """The loop "auto" takes for a run of n_steps steps over n_interior modal DOFs: numpy up to
    config.NUMPY_LOOP_MAX_WORK steps x DOFs, numba past it (by the run's size alone, so a
    scene always gets the same bits)."""
    return "numpy" if n_steps * n_interior <= config.NUMPY_LOOP_MAX_WORK else "numba"


def _branches(c: np.ndarray, slot: np.ndarray):
    """([(k, a1, kap, omx, cr)] of the branches with a dashpot slot k, and the sums of a1, a2,
    kap and eta over all branches)."""
    live = [(int(slot[b]), c[b, A1], c[b, KAP], c[b, OMX], c[b, CR]) for b in range(len(slot)) if slot[b] >= 0]
    return live, c[:, A1].sum(), c[:, A2].sum(), c[:, KAP].sum(), c[:, ETA].sum()


def _spring(x: np.ndarray, w: np.ndarray, live, total: float, which: int) -> np.ndarray:
    """sum_b coef_b (x - w_b) with coef = a1 (which = 1) or kap (which = 2); branches without
    a dashpot contribute coef_b x."""
    out = total * x
    for br in live:
        out -= br[which] * w[br[0]]
    return out


def _relax(w: np.ndarray, x: np.ndarray, rate: np.ndarray, live) -> None:
    """The exact dashpot update w_b += omx_b (x - w_b) + cr_b rate, in place."""
    for k, _, _, omx, cr in live:
        w[k] += omx * (x - w[k]) + cr * rate


def _prescribed(b, steps, ph, live, a1s, a2, mdt, dinv, st, rec_at):
    """Steps one segment with the plate prescribed; returns the state at the record steps."""
    n_steps, dt, omega = int(steps.n_steps[ph]), float(steps.dt[ph]), float(steps.omega[ph])
    vc, gc = steps.vcT[ph], steps.gcT[ph]
    q, p, om, uT, vT, wT = st
    ZT = np.empty((n_steps, len(uT)))
    plate = []
    for n in range(n_steps):
        vTp = vT
        zT = _spring(uT, wT, live, a1s, 1)
        if omega == 0.0:
            vTn = vc  # never changed in place: the plate's arrays are rebound each step
        else:  # paper Eq. 2 taken implicitly in v
            den = 1.0 + 2.0 * omega * dt + omega * omega * dt * dt
            g = gc + vc * ((n + 1) * dt)
            vTn = (vT + dt * (2.0 * omega * vc + omega * omega * (g - uT))) / den
        ZT[n] = zT + a2 * vTn
        _relax(wT, uT, vTn, live)
        uT = uT + dt * vTn
        vT = vTn
        if rec_at[n]:
            plate.append((uT, vT, vTp, wT.copy()))
    # p+ = (mdt p - lam sum_b a1_b (q - om_b) - y) dinv with its factors folded per mode
    D = (ZT @ b.BTt) * dinv
    alpha, beta = mdt * dinv, (a1s * b.lam) * dinv
    gam = [(k, (a1 * b.lam) * dinv, omx, cr) for k, a1, _, omx, cr in live]
    inner = []
    for n in range(n_steps):
        pp = p
        p = alpha * p - beta * q - D[n]
        for k, g, _, _ in gam:
            p += g * om[k]
        for k, _, omx, cr in gam:
            om[k] += omx * (q - om[k]) + cr * p
        q = q + dt * p
        if rec_at[n]:
            inner.append((q, p, pp, om.copy()))
    return [a + c for a, c in zip(inner, plate)], (q, p, om, uT, vT, wT)


def run_modal(basis, steps, slot, rho: float, extrap: bool, st, rec, t0: float) -> int:
    """Same arguments and results as kernels.modal._run_modal (st's arrays end as the final
    state, the records are written into rec); returns the number of records."""
    store_u = rec.q_out.shape[0] > 0
    state = tuple(a.copy() for a in st)
    live, _, _, kaps, etas = _branches(steps.c[0], slot)
    rec.t_out[0] = t0
    q, p, om, uT, vT, wT = state
    rec.sig[0] = _spring(q, om, live, kaps, 2) + etas * p
    rec.sigT[0] = _spring(uT, wT, live, kaps, 2) + etas * vT
    if store_u:
        rec.q_out[0], rec.uT_out[0] = q, uT
    t, dt_prev, io = t0, 1.0, 1
    for ph in range(len(steps.n_steps)):
        n_steps, dt = int(steps.n_steps[ph]), float(steps.dt[ph])
        live, a1s, a2, kaps, etas = _branches(steps.c[ph], slot)
        mdt = rho / dt
        dinv = 1.0 / (mdt + a2 * basis.lam)
        rec_at = is_record(np.arange(n_steps), steps.rec[ph], steps.rec_off[ph])
        snaps, state = _prescribed(basis, steps, ph, live, a1s, a2, mdt, dinv, state, rec_at)
        at = np.flatnonzero(rec_at)
        if len(at):  # all records of the segment at once: rows are records, the slot axis second
            q, p, pp, om, uT, vT, vTp, wT = (np.array(x) for x in zip(*snaps))
            # velocity extrapolated to the record time: w = dt / (dt + previous step)
            w = np.where(at > 0, 0.5, dt / (dt + dt_prev)) if extrap else np.zeros(len(at))
            if extrap and not steps.cont[ph]:
                w[at == 0] = 0.0
            rows = slice(io, io + len(at))
            rec.t_out[rows] = t + (at + 1) * dt
            w = w[:, None]
            rec.sig[rows] = _spring(q, om.swapaxes(0, 1), live, kaps, 2) + etas * (p + w * (p - pp))
            rec.sigT[rows] = _spring(uT, wT.swapaxes(0, 1), live, kaps, 2) + etas * (vT + w * (vT - vTp))
            if store_u:
                rec.q_out[rows], rec.uT_out[rows] = q, uT
            io += len(at)
        if n_steps > 0:
            dt_prev = dt
        t += n_steps * dt
    for a, final in zip(st, state):
        a[...] = final
    return io
