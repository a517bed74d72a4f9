"""Tangent sensitivities of the closed form (solvers.closed_form): the derivatives of its
observables with respect to a uniform body's moduli, viscosities and Poisson ratio.

The observables are the elastic pattern scaled by the 1D response, F(t) = sigma(t) K1 phi and
u(t) = w(t) phi, so
- a modulus or viscosity moves sigma and w only: their derivatives are those of the 1D
  response, in closed form for push and keep (each branch on its own), and for the release
  through the sensitivity system z' = [[A, 0], [dA, A]] z of its linear ODE x' = A x;
- the Poisson ratio moves the pattern only: K(nu) phi = f with f = 0 on the free rows and phi
  fixed on the plate gives K_ff dphi_f = -(K' phi)_f, one more solve with the factor of phi's
  own solve, and d(K1 phi) = K' phi + K dphi, K' = lf'(nu) J_lambda + mf'(nu) J_mu.
So a Jacobian of every parameter costs one elastic factorization per Poisson ratio (which the
values need anyway) and a second solve, where differences of the Poisson ratio cost a second
factorization.
"""
from __future__ import annotations

import math

import numpy as np

from . import closed_form as cf

# which of a branch's generic moduli (k, k1, k2) each parameter is (models.branches)
MODULUS = {("three-element", "E"): 0, ("three-element", "c1"): 1, ("three-element", "c2"): 2,
           ("spring", "E"): 0, ("dashpot", "c"): 1, ("voigt", "E"): 0, ("voigt", "c"): 1,
           ("maxwell", "E"): 0, ("maxwell", "c"): 2}


def directions(material, params, effects) -> list:
    """For each parameter: ("poisson", None), ("modulus", (branch, 0 | 1 | 2)), or ("none",
    None) for one the effects switch off (a Voigt viscosity or a series dashpot that is not
    simulated moves nothing)."""
    branches = material.regions[0].branches
    out = []
    for p in params:
        if p.key == "poisson":
            out.append(("poisson", None))
            continue
        b = branches[p.branch]
        j = MODULUS[(b.kind, p.key)]
        moved = b.moduli(effects)[j]
        out.append(("none", None) if (j == 1 and moved == 0.0) or (j == 2 and not math.isfinite(moved))
                   else ("modulus", (p.branch, j)))
    return out


def _phi1_prime(x: float) -> float:
    """d/dx of (1 - exp(-x)) / x, accurate for small x."""
    if x < 1e-3:
        return -0.5 + x / 3 - x * x / 8 + x**3 / 30 - x**4 / 144
    return (x * math.exp(-x) + math.expm1(-x)) / (x * x)


def _branch_parts(k, k1, k2):
    """(kap, eta, alpha, beta) of a branch with a series dashpot and their derivatives
    (3, 4) with respect to (k, k1, k2)."""
    s = k1 + k2
    s2 = s * s
    vals = (k * k2 / s, k1 * k2 / s, k / s, k1 / s)
    d = np.array([[k2 / s, 0.0, 1 / s, 0.0],
                  [-k * k2 / s2, k2 * k2 / s2, -k / s2, k2 / s2],
                  [k * k1 / s2, k1 * k1 / s2, -k / s2, -k1 / s2]])
    return vals, d


def response_tangent(branches, protocol, t: np.ndarray, dirs: list) -> tuple[np.ndarray, np.ndarray]:
    """(dsigma, dw), each (len(dirs), len(t)): the derivatives of closed_form.response with
    respect to modulus j of branch b for each (b, j) in dirs (branches: (k, k1, k2) each)."""
    t, push, keep, rel, tau_p, tau_k = cf.phases(protocol, t)
    V, tp, tk, d = protocol.speed, protocol.t_push, protocol.t_keep, protocol.depth
    p = len(dirs)
    dsig = np.zeros((p, len(t)))
    dw = np.zeros((p, len(t)))
    # per branch: (kap, eta, alpha, beta, s0) and per direction their derivatives (zero for
    # the other branches' directions); a branch without a series dashpot adds (k, k1) to sums
    iv, div = [], []
    dK, dH = np.zeros(p), np.zeros(p)
    K = H = 0.0
    with np.errstate(over="ignore", under="ignore"):
        for ib, (k, k1, k2) in enumerate(branches):
            mine = [(i, j) for i, (b, j) in enumerate(dirs) if b == ib]
            if np.isfinite(k2):
                (kap, eta, alpha, beta), dparts = _branch_parts(k, k1, k2)
                x = alpha * tp
                phi1 = float(cf.phi1(np.array([x]))[0])
                gap = V * tp * (1 - beta) * phi1
                e_p, e_k = np.exp(-alpha * tau_p), np.exp(-alpha * tau_k)
                e_tk = math.exp(-alpha * tk)
                d_iv = np.zeros((p, 5))
                for i, j in mine:
                    dkap, deta, dalpha, dbeta = dparts[j]
                    dk2 = 1.0 if j == 2 else 0.0
                    dgap = V * tp * (-dbeta * phi1 + (1 - beta) * _phi1_prime(x) * tp * dalpha)
                    sp = V * (deta * e_p - dk2 * np.expm1(-alpha * tau_p) + tau_p * dalpha * e_p * (k2 - eta))
                    sk = (dk2 * alpha * gap + k2 * dalpha * gap + k2 * alpha * dgap
                          - k2 * alpha * gap * tau_k * dalpha) * e_k
                    dsig[i] += np.where(push, sp, np.where(keep, sk, 0.0))
                    d_iv[i] = (dkap, deta, dalpha, dbeta, -(dgap - gap * tk * dalpha) * e_tk)
                    dK[i] += dkap
                    dH[i] += deta
                iv.append((kap, eta, alpha, beta, float(d - gap * e_tk)))
                div.append(d_iv)
                K += kap
                H += eta
            else:
                for i, j in mine:
                    dsig[i] += np.where(push, V * tau_p if j == 0 else V, np.where(keep, d if j == 0 else 0.0, 0.0))
                    dK[i] += 1.0 if j == 0 else 0.0
                    dH[i] += 1.0 if j == 1 else 0.0
                K += k
                H += k1
    dsig[:, 0] = 0.0  # the initial state at rest, whatever the parameters
    if rel.any():
        dw[:, rel] = _release_tangent(iv, div, K, H, dK, dH, d, t[rel] - tp - tk)
    return dsig, dw


def _release_tangent(iv, div, K, H, dK, dH, d, tau) -> np.ndarray:
    """(p, len(tau)): d w / d each direction during the stress-free recovery (closed_form._release)."""
    p = len(dK)
    n = len(iv)
    if n == 0:
        if not H > 0:
            return np.zeros((p, len(tau)))
        e = d * np.exp(-(K / H) * tau)
        return -(tau * e)[None, :] * (dK / H - K * dH / (H * H))[:, None]
    kap, eta, alpha, beta, s0 = (np.array([b[i] for b in iv]) for i in range(5))
    D = np.stack(div, axis=1)  # (p, n, 5): d (kap, eta, alpha, beta, s0) of each branch
    out = np.empty((p, len(tau)))
    if H > 0:
        A0 = np.concatenate([[-K / H], kap / H])
        A = np.zeros((n + 1, n + 1))
        A[0] = A0
        A[1:, 0] = alpha + beta * A0[0]
        A[1:, 1:] = -np.diag(alpha) + beta[:, None] * A0[1:][None, :]
        x0 = np.concatenate([[d], s0])
        for i in range(p):
            dkap, dalpha, dbeta, ds0 = D[i, :, 0], D[i, :, 2], D[i, :, 3], D[i, :, 4]
            dA0 = np.concatenate([[-dK[i] / H + K * dH[i] / (H * H)], dkap / H - kap * dH[i] / (H * H)])
            dA = np.zeros_like(A)
            dA[0] = dA0
            dA[1:, 0] = dalpha + dbeta * A0[0] + beta * dA0[0]
            dA[1:, 1:] = -np.diag(dalpha) + dbeta[:, None] * A0[1:][None, :] + beta[:, None] * dA0[1:][None, :]
            z = cf.propagate_expm(_sensitivity_system(A, dA), np.concatenate([x0, [0.0], ds0]), tau)
            out[i] = z[:, n + 1]
        return out
    L = kap / K
    A = np.diag(-alpha) + alpha[:, None] * L[None, :]
    for i in range(p):
        dkap, dalpha, ds0 = D[i, :, 0], D[i, :, 2], D[i, :, 4]
        dL = dkap / K - kap * dK[i] / (K * K)
        dA = np.diag(-dalpha) + dalpha[:, None] * L[None, :] + alpha[:, None] * dL[None, :]
        z = cf.propagate_expm(_sensitivity_system(A, dA), np.concatenate([s0, ds0]), tau)
        out[i] = z[:, n:] @ L + z[:, :n] @ dL
    return out


def _sensitivity_system(A, dA):
    m = len(A)
    M = np.zeros((2 * m, 2 * m))
    M[:m, :m] = A
    M[m:, :m] = dA
    M[m:, m:] = A
    return M


def pattern_tangent(plan, nu: float) -> tuple[np.ndarray, np.ndarray]:
    """(d phi / d nu (ndof,), d (K1 phi) / d nu (ndof,)) of closed_form.unit_pattern, from one
    more solve with the factor of phi's own (both are cached with the mesh, and phi's too)."""
    from .._cache import one_blas_thread
    key = ("unit-pattern-dnu", plan.bc_key(), float(nu))
    with one_blas_thread():
        return plan.mesh.cached(key, lambda: cf.unit_pattern_with_tangent(plan, nu)[2:])
