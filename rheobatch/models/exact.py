"""The exact per-step update of one rheological branch, per Lame mode (model notes sections 2-3).

A branch is a Voigt element (spring k, dashpot k1) in series with a dashpot k2; every
branch kind of rheobatch.models.branches is this element with some of k, k1 set to 0 or
k2 to infinity.  Eq. 1 of the paper maps a modulus or viscosity X to a Lame pair
(lambda_X, mu_X), so each branch acts on both Lame modes.

The state of a mode is its dashpot strain e_D (theta_D for the lambda mode,
the strain tensor eps_D for the mu mode); a branch with k2 = inf has none.  Over a step of length dt with the
total strain varying linearly (rate r) the update is exact (notes section 3):

    e_D+ = e_D + omx * (e - e_D) + cr * r           omx = 1 - exp(-alpha dt)
    s_bar = a1 * (e - e_D) + a2 * r                  mean mode stress over the step
    s(t)  = kap * (e - e_D) + eta * de/dt            instantaneous mode stress

COEF_NAMES fixes the row order of the coefficient arrays the kernels read, and A1 .. ETA name
the rows (the one definition: kernels, solvers and vtu import them).
"""
from __future__ import annotations

import numpy as np

COEF_NAMES = ("a1", "a2", "omx", "cr", "kap", "eta")
N_COEF = len(COEF_NAMES)
A1, A2, OMX, CR, KAP, ETA = range(N_COEF)


def lame(X, nu):
    """Eq. 1: (lambda_X, mu_X) for a modulus or viscosity X and Poisson ratio nu."""
    X = np.asarray(X, float)
    nu = np.asarray(nu, float)
    return X * nu / ((1 + nu) * (1 - 2 * nu)), X / (2 * (1 + nu))


def phi1(x):
    """(1 - exp(-x)) / x, accurate for small x."""
    x = np.asarray(x, float)
    out = np.ones_like(x)
    nz = x > 1e-300
    out[nz] = -np.expm1(-x[nz]) / x[nz]
    return out


def one_minus_phi1(x):
    """1 - (1 - exp(-x)) / x without cancellation (series below x = 1e-3)."""
    x = np.asarray(x, float)
    out = np.empty_like(x)
    small = x < 1e-3
    xs = x[small]
    out[small] = xs / 2 - xs**2 / 6 + xs**3 / 24 - xs**4 / 120 + xs**5 / 720
    xl = x[~small]
    out[~small] = 1 + np.expm1(-xl) / xl
    return out


def step_coefficients(k, k1, k2, dt, iv_update: str = "exact", kv_theta: float = 0.5,
                      balance: str = "mean"):
    """Coefficient array (N_COEF, *shape) for one step of length dt [s]; k, k1, k2 and dt
    broadcast together to shape (so many step sizes take one call).

    iv_update = "exact" uses the exponential update above; "backward-euler"
    replaces it by the first-order implicit update (kept for the accuracy
    study: it biases the relaxation rate by about alpha dt / 2).  Where k2 is
    infinite (no plastic flow) the mode is Kelvin-Voigt: no internal variable,
    mean stress k (e + kv_theta r dt) + k1 r.

    balance = "mean" (a1, a2 give the mean stress over the step: the impulse balance,
    second order) or "end" (a1, a2 give the stress at the step's end: equilibrium
    collocated there, L-stable).  Quasi-static bodies whose instantaneous response is
    elastic (no Voigt viscosity) need "end": with the mean balance the instantaneous
    elastic part rings (amplification -> -1) after a release.
    """
    k, k1, k2, dt = np.broadcast_arrays(*(np.asarray(a, float) for a in (k, k1, k2, dt)))
    out = np.zeros((N_COEF,) + k.shape)
    # a mode with no stiffness and no viscosity at all (the lambda mode at Poisson ratio 0)
    # carries no stress: all its coefficients stay zero
    live = (k != 0) | (k1 != 0) | (k2 != 0)
    flow = np.isfinite(k2) & live
    kv = ~np.isfinite(k2) & live
    # Kelvin-Voigt / elastic modes
    out[A1][kv] = k[kv]
    out[A2][kv] = k1[kv] + kv_theta * k[kv] * dt[kv]
    out[KAP][kv] = k[kv]
    out[ETA][kv] = k1[kv]
    if np.any(flow):
        kf, k1f, k2f, dtf = k[flow], k1[flow], k2[flow], dt[flow]
        s = k1f + k2f
        alpha = kf / s
        x = alpha * dtf
        kap = kf * k2f / s
        eta = k1f * k2f / s
        if iv_update == "exact":
            p1 = phi1(x)
            omx = x * p1
            a1 = kap * p1
            a2 = eta + (k2f * k2f / s) * one_minus_phi1(x)
            rest = dtf * (k2f / s) * p1  # dt - cr without cancellation (k1/s + k2/s = 1)
            keep = np.exp(-x)  # 1 - omx
        elif iv_update == "backward-euler":
            # e_D+ = (e_D + dt alpha (e+ - ...)): with e+ = e + r dt,
            # e_D+ = e_D + x/(1+x) (e - e_D) + dt (x + beta)/(1+x) r, beta = k1/(k1+k2)
            beta = k1f / s
            omx = x / (1 + x)
            cr_be = dtf * (x + beta) / (1 + x)
            a1 = k2f * omx / dtf
            a2 = k2f * cr_be / dtf
            rest = dtf * (k2f / s) / (1 + x)
            keep = 1 / (1 + x)
        else:
            raise ValueError("integrator.iv_update: must be 'exact' or 'backward-euler'")
        out[A1][flow] = a1
        out[A2][flow] = a2
        out[OMX][flow] = omx
        out[CR][flow] = dtf * a2 / k2f
        out[KAP][flow] = kap
        out[ETA][flow] = eta
    if balance == "end":
        # s(t_n+1) = kap (z (1 - omx) + r (dt - cr)) + eta r
        dt_minus_cr = dt.copy()
        one_minus_omx = 1 - out[OMX]
        if np.any(flow):
            dt_minus_cr[flow] = rest
            one_minus_omx[flow] = keep
        out[A1] = out[KAP] * one_minus_omx
        out[A2] = out[KAP] * dt_minus_cr + out[ETA]
        out[A2][kv] = k1[kv] + k[kv] * dt[kv]
    elif balance != "mean":
        raise ValueError("balance must be 'mean' or 'end'")
    return out


def update(eD, e, r, coef):
    """State in, state out: (e_D at the step end, mean mode stress over the step) of one branch
    mode for a strain that starts at e and grows at rate r over the step (numpy reference of
    the kernels' update; coef is one column of step_coefficients)."""
    a1, a2, omx, cr = coef[A1], coef[A2], coef[OMX], coef[CR]
    return eD + omx * (e - eD) + cr * r, a1 * (e - eD) + a2 * r
