"""The keep fit's Gauss-Newton iterations (Eq. 9, F_i = A_i exp(-alpha tau), one alpha, one A
per node, A eliminated by variable projection) in one compiled call.

The same steps as rheobatch.identify.closed_form._fit_keep's numpy loop (its sums, step, halving
and stopping rule); the sums are taken in sample order here, where numpy's matrix products take
BLAS's order, so alpha agrees to rounding (the tests: identified values to 1e-12).  The numpy
loop is some 60 small operations per estimate stage; a sweep chooses this kernel explicitly
(identify(..., compiled=True)), the single `rheobatch identify` keeps numpy and loads no numba.
"""
from __future__ import annotations

import math

import numpy as np

from .._jit import njit


@njit
def _gauss_newton(tau, wy, w, uniform, alpha, iters):
    """alpha after at most `iters` steps from `alpha`.  tau (nt,) [s]; wy (nt, nb) the weighted
    forces w * y [N]; w (nt, nb) the weights (ignored, and may be empty, when `uniform`: then
    every node's sums of e^2 (1, -tau, tau^2) are one number)."""
    nt, nb = wy.shape
    e = np.empty(nt)
    S0 = np.empty(nb)
    Sed = np.empty(nb)
    Sdd = np.empty(nb)
    Sye = np.empty(nb)
    Syd = np.empty(nb)
    for _ in range(iters):
        for j in range(nt):
            e[j] = math.exp(-alpha * tau[j])
        if uniform:
            s0 = 0.0
            sed = 0.0
            sdd = 0.0
            for j in range(nt):
                ee = e[j] * e[j]
                s0 += ee
                sed += ee * -tau[j]
                sdd += ee * (tau[j] * tau[j])
            S0[:] = s0
            Sed[:] = sed
            Sdd[:] = sdd
        else:
            S0[:] = 0.0
            Sed[:] = 0.0
            Sdd[:] = 0.0
            for j in range(nt):
                ee = e[j] * e[j]
                p1 = ee * -tau[j]
                p2 = ee * (tau[j] * tau[j])
                for i in range(nb):
                    S0[i] += w[j, i] * ee
                    Sed[i] += w[j, i] * p1
                    Sdd[i] += w[j, i] * p2
        Sye[:] = 0.0
        Syd[:] = 0.0
        for j in range(nt):
            q0 = e[j]
            q1 = -tau[j] * e[j]
            for i in range(nb):
                Sye[i] += wy[j, i] * q0
                Syd[i] += wy[j, i] * q1
        num = 0.0
        den = 0.0
        for i in range(nb):
            A = Sye[i] / S0[i]
            AS = A * Sed[i]
            dA = (Syd[i] - 2 * AS) / S0[i]
            den += A * A * Sdd[i] + dA * dA * S0[i] + 2 * dA * AS
            num += A * (Syd[i] - AS)
        alpha_new = alpha + num / den
        if alpha_new <= 0:
            alpha_new = alpha / 2
        if abs(alpha_new - alpha) <= 1e-14 * abs(alpha):
            return alpha_new
        alpha = alpha_new
    return alpha
