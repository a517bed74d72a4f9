"""Element passes of one step, for a body of parallel branches (models.material):

  mean force   F = sum_e V (sigma_bar g_a), sigma_bar = sum_b a1_b (e - e_D,b) + a2_b r  (per mode)
  update       rates r from the end-of-step velocity, e_D,b += omx_b (e - e_D,b) + cr_b r,
               then e += dt r (the exact update, model notes section 3)
  inst. force  F = sum_e V (sigma g_a), sigma = sum_b kap_b (e - e_D,b) + eta_b r_hat

A branch without internal variables (slot -1) uses e in place of e - e_D.  coef here is one
segment's table (n_region, n_branch, 2, N_COEF).
"""
from __future__ import annotations

from .._jit import njit, njit_inline
from ..models.exact import A1, A2, CR, ETA, KAP, OMX
from ..steps import is_record
from .element import _grad_local, _scatter

# the record rule of rheobatch.steps, compiled for the time loops (one definition of it)
_is_record = njit_inline(is_record)



@njit_inline
def _copy(a, out):
    """out[:] = a as a loop: numba's slice assignment compiles a shape-mismatch error path
    with string formatting that costs seconds of compile time per caller."""
    for i in range(a.shape[0]):
        out[i] = a[i]


@njit_inline
def _copy2(a, out):
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            out[i, j] = a[i, j]


@njit
def _strain_state(x, geo, th, ep, H):
    """th, ep = div x, sym grad x per element."""
    ns = ep.shape[1]
    for e in range(geo.conn.shape[0]):
        _grad_local(x, geo.conn, geo.grads, e, H)
        th[e] = H[0]
        for c in range(ns):
            ep[e, c] = H[1 + c]


@njit
def _mean_force(geo, coef, region, slot, th, ep, thD, epD, vtrial, F, H, smu):
    """F = assembled mean stress over the step, with the rate of the trial velocity."""
    ns = ep.shape[1]
    nb = slot.shape[1]
    F[:] = 0.0
    for e in range(geo.conn.shape[0]):
        _grad_local(vtrial, geo.conn, geo.grads, e, H)
        r = region[e]
        sl = 0.0
        for c in range(ns):
            smu[c] = 0.0
        for b in range(nb):
            s = slot[r, b]
            cl = coef[r, b, 0]
            cm = coef[r, b, 1]
            z = th[e] - thD[e, s] if s >= 0 else th[e]
            sl += cl[A1] * z + cl[A2] * H[0]
            a1 = cm[A1]
            a2 = cm[A2]
            for c in range(ns):
                z = ep[e, c] - epD[e, s, c] if s >= 0 else ep[e, c]
                smu[c] += a1 * z + a2 * H[1 + c]
        _scatter(geo.conn, geo.grads, geo.vol, e, sl, smu, F)


@njit_inline
def _dashpot_update(coef, region, slot, e, th, ep, thD, epD, rt, rep):
    """The exact update of every branch's dashpot strains at element e over a step (model notes
    section 3), e_D += omx (e_n - e_D) + cr r, from the start-of-step measures th, ep and the
    step's rates: rt (lambda mode) and rep[e] (mu mode).  The large-strain kernels
    (kernels/finite.py) run the same update on their measures."""
    r = region[e]
    for b in range(slot.shape[1]):
        s = slot[r, b]
        if s < 0:
            continue
        cl = coef[r, b, 0]
        cm = coef[r, b, 1]
        thD[e, s] += cl[OMX] * (th[e] - thD[e, s]) + cl[CR] * rt
        om = cm[OMX]
        cr = cm[CR]
        for c in range(ep.shape[1]):
            epD[e, s, c] += om * (ep[e, c] - epD[e, s, c]) + cr * rep[e, c]


@njit
def _update(geo, coef, region, slot, th, ep, thD, epD, vnew, dt, rth, rep, H):
    """Step rates from the final velocity, exact dashpot update from the start-of-step strain,
    then advance the strain."""
    ns = ep.shape[1]
    for e in range(geo.conn.shape[0]):
        _grad_local(vnew, geo.conn, geo.grads, e, H)
        rt = H[0]
        rth[e] = rt
        for c in range(ns):
            rep[e, c] = H[1 + c]
        _dashpot_update(coef, region, slot, e, th, ep, thD, epD, rt, rep)
        th[e] += dt * rt
        for c in range(ns):
            ep[e, c] += dt * H[1 + c]


@njit
def _inst_force(geo, coef, region, slot, th, ep, thD, epD, rth, rep, rth_p, rep_p, w, F, smu):
    """F = assembled instantaneous stress kap (e - e_D) + eta r_hat, r_hat = r + w (r - r_prev):
    w = dt / (dt + dt_prev) extrapolates the step's mean rate from its midpoint to its end;
    w = 0 takes r as is."""
    ns = ep.shape[1]
    nb = slot.shape[1]
    F[:] = 0.0
    for e in range(geo.conn.shape[0]):
        r = region[e]
        rt = rth[e] + w * (rth[e] - rth_p[e])
        sl = 0.0
        for c in range(ns):
            smu[c] = 0.0
        for b in range(nb):
            s = slot[r, b]
            cl = coef[r, b, 0]
            cm = coef[r, b, 1]
            z = th[e] - thD[e, s] if s >= 0 else th[e]
            sl += cl[KAP] * z + cl[ETA] * rt
            for c in range(ns):
                rc = rep[e, c] + w * (rep[e, c] - rep_p[e, c])
                z = ep[e, c] - epD[e, s, c] if s >= 0 else ep[e, c]
                smu[c] += cm[KAP] * z + cm[ETA] * rc
        _scatter(geo.conn, geo.grads, geo.vol, e, sl, smu, F)


@njit_inline
def _constrained_velocity(u, v, vnew, cmask, vc, gc0, omega, dt, tau):
    """Velocities of constrained DOFs at the end of a step (free DOFs set to 0).

    Exact constraints (omega == 0): the prescribed velocity.  Paper Eq. 2 (omega > 0):
    A^T(dv/dt + 2 omega (v - g') + omega^2 (u - g)) = 0, taken implicitly in v so that the
    stabilisation itself never limits the step.  tau is the time since the segment start at
    the end of the step."""
    n = u.shape[0]
    if omega == 0.0:
        for k in range(n):
            vnew[k] = vc[k] if cmask[k] else 0.0
    else:
        den = 1.0 + 2.0 * omega * dt + omega * omega * dt * dt
        for k in range(n):
            if cmask[k]:
                g = gc0[k] + vc[k] * tau
                vnew[k] = (v[k] + dt * (2.0 * omega * vc[k] + omega * omega * (g - u[k]))) / den
            else:
                vnew[k] = 0.0


@njit_inline
def _mask_constrained(cmask, free):
    cmask[:] = True
    for k in range(free.shape[0]):
        cmask[free[k]] = False


@njit_inline
def _record(io, t, F, rec, u):
    rec.t_out[io] = t
    for k in range(rec.dofs.shape[0]):
        rec.f_out[io, k] = F[rec.dofs[k]]
    row = rec.u_row[io]
    if row >= 0:
        _copy(u, rec.u_out[row])
