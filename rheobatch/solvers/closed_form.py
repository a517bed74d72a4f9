"""Closed form for uniform, quasi-static scenes (model notes section 5), on any mesh.

For a uniform material the deformation pattern is the elastic one, phi (the solution for a
unit plate displacement into the body), scaled in time.  With s(t) the dashpot amplitude,
the nodal force is F(t) = (c2/E) ds/dt K phi.  During release the body is stress free: s is
frozen and the Voigt part recovers at rate E/c1.  Kelvin-Voigt (no flow):
F = (d + (c1/E) d') K phi.  phi costs one sparse solve (the free system of the push phase,
factored once per mesh, boundary conditions and Poisson ratio, and cached with the mesh).
"""
from __future__ import annotations

from contextlib import contextmanager

import numpy as np

from .. import config
from .._cache import one_blas_thread
from ..errors import SimulationError
from ..kernels import ldl
from ..models import Material, lame
from ..models.exact import phi1
from . import sparse
from .base import SetOutput, SetStats

NAME = "closed-form"
LABEL = "one sparse elastic solve"


def unit_pattern(plan, nu: float) -> tuple[np.ndarray, np.ndarray]:
    """(phi (ndof,), K1 phi (ndof,)): quasi-static elastic displacement for a unit plate
    displacement into the body, and its nodal force for E = 1 Pa.  Both depend only on the
    mesh, the boundary conditions and the Poisson ratio, so they are cached with the mesh."""
    key = ("unit-pattern", plan.bc_key(), float(nu))
    with one_blas_thread():
        return plan.mesh.cached(key, lambda: _unit_pattern(plan, nu))


def _unit_pattern(plan, nu: float):
    with _elastic(plan, nu) as (K, fs, solve):
        return _pattern(plan, K, fs, solve)


def unit_pattern_with_tangent(plan, nu: float):
    """(phi, K1 phi, d phi / d nu, d (K1 phi) / d nu): the pattern and its Poisson-ratio
    derivative from one factorization (solvers.closed_form_tangent); phi and K1 phi are kept
    with the mesh as unit_pattern's."""
    from .modal_tangent import lame_derivative
    with _elastic(plan, nu) as (K, fs, solve):
        phi, Kphi = plan.mesh.cached(("unit-pattern", plan.bc_key(), float(nu)), lambda: _pattern(plan, K, fs, solve))
        dK = plan.mesh.assemble(*lame_derivative(float(nu)))
        dKphi = dK @ phi
        dphi = np.zeros(plan.mesh.n_dof)
        dphi[fs.free] = solve(-dKphi[fs.free])  # the plate's displacement does not move with nu
    if not np.all(np.isfinite(dphi)):  # pragma: no cover
        raise SimulationError("closed form: the elastic solve failed (degenerate mesh or material)")
    dK1phi = dKphi + K @ dphi
    for a in (dphi, dK1phi):
        a.flags.writeable = False
    return phi, Kphi, dphi, dK1phi


def _pattern(plan, K, fs, solve):
    phi = np.zeros(plan.mesh.n_dof)
    phi[plan.plate_dofs] = plan.scene.boundary.direction * 1.0
    x = solve(-(K @ phi)[fs.free])
    if not np.all(np.isfinite(x)):  # pragma: no cover
        raise SimulationError("closed form: the elastic solve failed (degenerate mesh or material)")
    phi[fs.free] = x
    phi.flags.writeable = False
    Kphi = K @ phi
    Kphi.flags.writeable = False
    return phi, Kphi


@contextmanager
def _elastic(plan, nu: float):
    """(K (E = 1 Pa), the push phase's free system, solve(rhs) -> x): the free system factored
    once for as many solves as the caller makes (LDL^T, PARDISO or SuperLU, as the sparse path
    chooses)."""
    m = plan.mesh
    lf, mf = (float(x) for x in lame(1.0, nu))
    fs = sparse.free_system(plan, 0)
    n_reg = fs.Jl.shape[0]
    a2 = np.tile([lf, mf], (n_reg, 1))
    data = fs.data(a2, None)
    K = m.assemble(lf, mf)
    if fs.n <= config.LDL_MAX_FREE:
        Li, Lx, Dinv = sparse.ldl_factor(fs, data, "closed form")

        def solve(rhs):
            x = np.empty(fs.n)
            ldl._solve(fs.ldl.Lp, Li, Lx, Dinv, fs.ldl.perm, rhs, x, np.empty(fs.n))
            return x
        yield K, fs, solve
    elif sparse.choose_backend(plan) == "pardiso":
        from . import pardiso
        pat = pardiso.PardisoPattern(fs.indptr, fs.indices, "closed form")
        try:
            pat.factor("elastic", data)

            def solve(rhs):
                x = np.empty(fs.n)
                pat.solve("elastic", rhs, x)
                return x
            yield K, fs, solve
        finally:
            pat.close()
    else:
        lu = sparse._LibraryFactor(fs.csr(data), "superlu", "closed form")

        def solve(rhs):
            x = np.empty(fs.n)
            lu.solve(rhs, x)
            return x
        yield K, fs, solve


def branch_scalars(material: Material, effects):
    """Young-type (k, k1, k2) of every branch of a uniform body (k2 = inf: no dashpot strain)."""
    return [b.moduli(effects) for b in material.regions[0].branches]


def response(branches, protocol, t: np.ndarray):
    """(sigma(t), w(t)): the stress amplitude [Pa] of the 1D parallel model (the sum of its
    branches' stresses, in units of the unit-modulus pattern K1 phi) and the plate-displacement
    amplitude w(t) [m] of the pattern, at times t [s] (model notes sections 5 and 8).

    Push and keep prescribe w = d(t), so each branch evolves on its own:
      dashpot strain s_b' = alpha_b (w - s_b) + beta_b w',  sigma_b = kap_b (w - s_b) + eta_b w'
      (a branch without one: sigma_b = k_b w + k1_b w').
    Release frees the plate: the body is stress free, sum_b sigma_b = 0, a linear ODE in
    (w, s_b) solved exactly by matrix exponentials (an algebraic constraint on w when no
    branch is viscous at once).  Values at a phase boundary are the left limit."""
    t, push, keep, rel, tau_p, tau_k = phases(protocol, t)
    V, tp, tk, d = protocol.speed, protocol.t_push, protocol.t_keep, protocol.depth
    sigma = np.zeros_like(t)
    w = np.where(push, V * tau_p, d)
    iv = []  # (kap, eta, alpha, beta, s at the release start)
    kap_sum = eta_sum = 0.0
    with np.errstate(over="ignore", under="ignore"):
        for k, k1, k2 in branches:
            if np.isfinite(k2):
                s_ = k1 + k2
                kap, eta, alpha, beta = k * k2 / s_, k1 * k2 / s_, k / s_, k1 / s_
                # written without differences of nearly equal terms, so a huge c2 (a branch
                # close to Kelvin-Voigt) keeps its digits: 1 - (1 - beta) e^-x = beta e^-x - expm1(-x)
                sig_push = V * (eta * np.exp(-alpha * tau_p) - k2 * np.expm1(-alpha * tau_p))
                gap_p = V * tp * (1 - beta) * float(phi1(np.array([alpha * tp]))[0])  # d - s(t_p)
                sig_keep = k2 * alpha * gap_p * np.exp(-alpha * tau_k)
                sigma += np.where(push, sig_push, np.where(keep, sig_keep, 0.0))
                iv.append((kap, eta, alpha, beta, float(d - gap_p * np.exp(-alpha * tk))))
                kap_sum += kap
                eta_sum += eta
            else:
                sigma += np.where(push, k * V * tau_p + k1 * V, np.where(keep, k * d, 0.0))
                kap_sum += k
                eta_sum += k1
    sigma[0] = 0.0  # initial state at rest
    if rel.any():
        w[rel] = _release(iv, kap_sum, eta_sum, d, t[rel] - tp - tk)
    return sigma, w


def phases(protocol, t):
    """(t, push, keep, release masks, the time into the push and into the keep, each capped at
    its phase's length) of the push, keep and release protocol at times t [s]."""
    tp, tk = protocol.t_push, protocol.t_keep
    t = np.asarray(t, float)
    return t, t <= tp, (t > tp) & (t <= tp + tk), t > tp + tk, np.minimum(t, tp), np.clip(t - tp, 0.0, tk)


def _release(iv, kap_sum, eta_sum, d, tau):
    """w(tau) of the stress-free recovery."""
    n = len(iv)
    if n == 0:  # no dashpot strains: sum k w + k1 w' = 0
        return d * np.exp(-(kap_sum / eta_sum) * tau) if eta_sum > 0 else np.zeros_like(tau)
    kap = np.array([b[0] for b in iv])
    alpha = np.array([b[2] for b in iv])
    beta = np.array([b[3] for b in iv])
    s0 = np.array([b[4] for b in iv])
    if eta_sum > 0:
        # x = (w, s_1..s_n): w' = (-K w + kap.s)/Eta, s_b' = alpha_b (w - s_b) + beta_b w'
        A = np.zeros((n + 1, n + 1))
        A[0, 0] = -kap_sum / eta_sum
        A[0, 1:] = kap / eta_sum
        A[1:, 0] = alpha + beta * A[0, 0]
        A[1:, 1:] = -np.diag(alpha) + beta[:, None] * A[0, 1:][None, :]
        x0 = np.concatenate([[d], s0])
        return _propagate(A, x0, tau)[:, 0]
    # no instantaneous viscosity: w = kap.s / K at once; s_b' = alpha_b (w - s_b)
    L = kap / kap_sum
    A = np.diag(-alpha) + alpha[:, None] * L[None, :]
    return _propagate(A, s0, tau) @ L


def _propagate(A, x0, tau):
    """x(tau_i) = expm(A tau_i) x0 for increasing tau.  A is tiny (one row per branch); through
    its eigenvectors when they are well conditioned (a few microseconds), else one scipy
    expm per distinct interval."""
    lam, V = np.linalg.eig(A)
    if np.linalg.cond(V) < config.CLOSED_FORM_EIGEN_COND_MAX:
        c = np.linalg.solve(V, x0.astype(complex))
        with np.errstate(under="ignore"):
            return np.real((np.exp(np.outer(tau, lam)) * c[None, :]) @ V.T)
    return propagate_expm(A, x0, tau)


def propagate_expm(A, x0, tau):
    """x(tau_i) = expm(A tau_i) x0 for increasing tau, one scipy expm per distinct interval
    (also for a defective A, such as a sensitivity system's)."""
    from scipy.linalg import expm
    out = np.empty((len(tau), len(x0)))
    x, prev, cache = x0, 0.0, {}
    for i, ti in enumerate(tau):
        h = float(ti - prev)
        key = round(h, 12)
        if key not in cache:
            cache[key] = expm(A * h)
        x = cache[key] @ x
        out[i] = x
        prev = ti
    return out


def applies(plan, materials) -> str | None:
    """None for uniform bodies whose branches share one Poisson ratio (prepare refuses
    closed-form for any other scene; a batch can still bring other materials)."""
    for mat in materials:
        if not mat.uniform or mat.poisson() is None:
            return "needs a uniform body whose branches share one Poisson ratio"
    return None


def run_set(plan, material: Material, out: SetOutput) -> SetStats:
    """One uniform material whose branches share one Poisson ratio: fills out.forces (nt, n_rec)
    [N] and out.disp (n_u, ndof) [m] in place (on large meshes the displacement history is the
    biggest array of the run; writing it once is a good part of the cost)."""
    nu = material.poisson()
    if nu is None or not material.uniform:
        raise SimulationError("closed-form needs a uniform body whose branches share one Poisson ratio")
    phi, K1phi = unit_pattern(plan, nu)
    extra = dict(note="one elastic solve; exact for uniform quasi-static scenes")
    if plan.scene.protocol.table is not None:  # a measured protocol (rheobatch.protocols)
        from ..protocols import closed
        sigma, w, events = closed.history(closed.Body(branch_scalars(material, plan.effects)),
                                          plan.scene.protocol.table, plan.times, closed.plate_stiffness(K1phi, plan))
        extra["contact_events"] = events
    else:
        sigma, w = response(branch_scalars(material, plan.effects), plan.scene.protocol, plan.times)
    np.multiply.outer(sigma, K1phi[plan.record_dofs], out=out.forces)
    rows = out.rows
    keep = np.flatnonzero(rows >= 0)
    wk = np.empty(len(keep))
    wk[rows[keep]] = w[keep]
    np.multiply.outer(wk, phi, out=out.disp)
    return SetStats(label=LABEL, extra=extra)
