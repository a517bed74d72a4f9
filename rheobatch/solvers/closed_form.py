"""Closed form for uniform, quasi-static scenes (model notes section 5), on any mesh.

For a uniform material the deformation pattern is the elastic one, phi (the solution for a
unit plate displacement into the body), scaled in time.  With s(t) the dashpot amplitude,
the nodal force is F(t) = (c2/E) ds/dt K phi.  During release the body is stress free: s is
frozen and the Voigt part recovers at rate E/c1.  Kelvin-Voigt (no flow):
F = (d + (c1/E) d') K phi.  phi costs one sparse solve (the free system of the push phase,
factored once per mesh, boundary conditions and Poisson ratio, and cached with the mesh).
"""
from __future__ import annotations

import numpy as np

from .._cache import one_blas_thread
from ..errors import SimulationError
from ..kernels import ldl
from ..models import Material, lame
from . import sparse

SOLVER = "one sparse elastic solve"


def unit_pattern(plan, nu: float) -> tuple[np.ndarray, np.ndarray]:
    """(phi (ndof,), K1 phi (ndof,)): quasi-static elastic displacement for a unit plate
    displacement into the body, and its nodal force for E = 1 Pa.  Both depend only on the
    mesh, the boundary conditions and the Poisson ratio, so they are cached with the mesh."""
    key = ("unit-pattern", plan.bc_key(), float(nu))
    with one_blas_thread():
        return plan.mesh.cached(key, lambda: _unit_pattern(plan, nu))


def _unit_pattern(plan, nu: float):
    m = plan.mesh
    lf, mf = (float(x) for x in lame(1.0, nu))
    fs = sparse.free_system(plan, 0)
    n_reg = fs.Jl.shape[0]
    a2 = np.tile([lf, mf], (n_reg, 1))
    data = fs.data(a2, None)
    K = m.assemble(lf, mf)
    phi = np.zeros(m.n_dof)
    phi[plan.plate_dofs] = plan.scene.boundary.direction * 1.0
    rhs = -(K @ phi)[fs.free]
    x = np.empty(fs.n)
    if fs.n <= sparse.LDL_MAX_FREE:
        Li, Lx, Dinv = sparse.ldl_factor(fs, data, "closed form")
        ldl._solve(fs.Lp, Li, Lx, Dinv, fs.perm, rhs, x, np.empty(fs.n))
    else:
        f = sparse._LibraryFactor(fs.csr(data), sparse.choose_backend(plan), "closed form")
        f.solve(rhs, x)
    if not np.all(np.isfinite(x)):  # pragma: no cover
        raise SimulationError("closed form: the elastic solve failed (degenerate mesh or material)")
    phi[fs.free] = x
    phi.flags.writeable = False
    Kphi = K @ phi
    Kphi.flags.writeable = False
    return phi, Kphi


def amplitude(plan, material: Material, t: np.ndarray):
    """(d(t), s(t), s'(t), w(t)): plate displacement, dashpot amplitude, its rate, and the
    displacement amplitude of the pattern (m or m/s), at times t [s]."""
    eff = plan.effects
    pr = plan.scene.protocol
    b = material.regions[0].branches[0]
    E, c1, c2 = b.moduli(eff)
    V, tp, tk, d = pr.speed, pr.t_push, pr.t_keep, pr.depth
    t = np.asarray(t, float)
    push = t <= tp
    keep = (t > tp) & (t <= tp + tk)
    rel = t > tp + tk
    dd = np.where(push, V * t, d)
    w = dd.copy()
    with np.errstate(over="ignore", under="ignore"):
        if np.isfinite(c2):
            a = E / (c1 + c2)
            ea = -np.expm1(-a * tp)
            s_p = V * tp - (V / a) * (1 - a * c1 / E) * ea
            s = np.where(push, V * t - (V / a) * (1 - a * c1 / E) * (-np.expm1(-a * np.minimum(t, tp))), 0.0)
            ds = np.where(push, V + (a * c1 * V / E - V) * np.exp(-a * np.minimum(t, tp)), 0.0)
            tau = np.maximum(t - tp, 0.0)
            s = np.where(keep | rel, d - (d - s_p) * np.exp(-a * np.minimum(tau, tk)), s)
            ds = np.where(keep, a * (d - s_p) * np.exp(-a * tau), ds)
            s_r = d - (d - s_p) * np.exp(-a * tk)
        else:
            s = np.zeros_like(t)
            ds = np.zeros_like(t)
            s_r = 0.0
        tr = np.maximum(t - tp - tk, 0.0)
        if c1 > 0:
            w = np.where(rel, s_r + (d - s_r) * np.exp(-(E / c1) * tr), w)
        else:
            w = np.where(rel, s_r, w)
    return dd, s, ds, w


def run_set(plan, material: Material, rows: np.ndarray):
    """(forces (nt, n_rec), displacements (n_u, ndof), extra) of one uniform material."""
    if not material.is_three_element():
        raise SimulationError("closed-form: only the three-element model has a closed form here")
    nu = material.regions[0].branches[0].poisson
    phi, K1phi = unit_pattern(plan, nu)
    b = material.regions[0].branches[0]
    E, c1, c2 = b.moduli(plan.effects)
    times = plan.times
    pr = plan.scene.protocol
    Kb = K1phi[plan.record_dofs] * E  # K(E) phi at the support
    dd, s, ds, w = amplitude(plan, material, times)
    # at a phase boundary the recorded value is the left limit (end of the phase)
    if np.isfinite(c2):
        amp = (c2 / E) * ds
    else:
        rate = np.where(times <= pr.t_push, pr.speed, 0.0)
        amp = np.where(times <= pr.t_push + pr.t_keep, dd + (c1 / E) * rate, 0.0)
    amp = np.where(times > pr.t_push + pr.t_keep, 0.0, amp)
    amp[0] = 0.0  # initial state at rest
    forces = amp[:, None] * Kb[None, :]
    keep = np.flatnonzero(rows >= 0)
    disp = np.zeros((len(keep), len(phi)))
    disp[rows[keep]] = w[keep, None] * phi[None, :]
    return forces, disp, dict(note="one elastic solve; exact for uniform quasi-static scenes")
