"""Reference integrator: scipy solve_ivp at tight tolerances on the model's ODE.

Built from sparse strain operators (mesh.strain_operators), independently of the numba
kernels, so it is a second method for the tests.
  inertia on:  y = (u_f, v_f, e_D of every branch with one), Radau with the exact (constant,
               sparse) Jacobian.
  inertia off: y = (u_f, e_D...) with v_f from K_eta,ff v_f = -(...), DOP853 (the
               quasi-static system is not stiff for viscous bodies).
Each phase is integrated separately, so the jumps of the prescribed velocity fall on
interval ends.  Exact constraints only.  Per branch b with (k, k1, k2) per mode:
  stress s_b = kap_b (e - e_D,b) + eta_b de/dt,  de_D,b/dt = alpha_b (e - e_D,b) + beta_b de/dt
  (kap = k k2/(k1+k2), eta = k1 k2/(k1+k2), alpha = k/(k1+k2), beta = k1/(k1+k2));
  a branch without e_D (k2 = inf): s_b = k e + k1 de/dt.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..errors import InputError, SimulationError
from ..mesh import STRAIN_W
from ..models import Material
from . import common
from .base import SetOutput, SetStats

NAME = "reference"


class _Operators:
    def __init__(self, plan, material: Material):
        m = plan.mesh
        eff = plan.effects
        ns = m.n_strain
        Bt, Be = m.strain_operators()
        W = np.tile(STRAIN_W[m.dim], m.n_elem)
        V = m.vol
        Vm = np.repeat(V, ns)
        reg = plan.elem_region
        kk, k1k, k2k = material.mode_moduli(eff)  # (n_region, n_branch, 2)
        self.B = sp.vstack([Bt, Be]).tocsr()
        nd = m.n_dof
        self.Kk = sp.csr_matrix((nd, nd))
        self.Ke = sp.csr_matrix((nd, nd))
        self.C, self.alpha, self.beta = [], [], []
        for b in range(kk.shape[1]):
            k, k1, k2 = kk[reg, b].T, k1k[reg, b].T, k2k[reg, b].T  # (2, ne)
            flow = np.isfinite(k2)
            with np.errstate(invalid="ignore", divide="ignore"):
                s = k1 + k2
                kap = np.where(flow, k * k2 / np.where(s > 0, s, 1.0), k)
                eta = np.where(flow, k1 * k2 / np.where(s > 0, s, 1.0), k1)
                kap = np.where(flow & (s == 0), 0.0, kap)
                eta = np.where(flow & (s == 0), 0.0, eta)
            Dkl, Del = sp.diags(V * kap[0]), sp.diags(V * eta[0])
            Dkm = sp.diags(2 * Vm * W * np.repeat(kap[1], ns))
            Dem = sp.diags(2 * Vm * W * np.repeat(eta[1], ns))
            self.Kk = self.Kk + Bt.T @ Dkl @ Bt + Be.T @ Dkm @ Be
            self.Ke = self.Ke + Bt.T @ Del @ Bt + Be.T @ Dem @ Be
            if flow.all() and np.any(k2 > 0):
                with np.errstate(invalid="ignore", divide="ignore"):
                    al = np.where(s > 0, k / s, 0.0)
                    be = np.where(s > 0, k1 / s, 0.0)
                self.C.append(sp.hstack([Bt.T @ Dkl, Be.T @ Dkm]).tocsr())  # force per unit e_D
                self.alpha.append(np.concatenate([al[0], np.repeat(al[1], ns)]))
                self.beta.append(np.concatenate([be[0], np.repeat(be[1], ns)]))
            elif flow.any():
                raise InputError("integrator.method", "reference: a branch has a series dashpot in some regions "
                                 "only; give it one everywhere")
        self.Kk = self.Kk.tocsr()
        self.Ke = self.Ke.tocsr()
        self.n_b = len(self.C)
        self.ni = self.B.shape[0]
        self.n_iv = self.ni * self.n_b

    def force(self, u, v, eD):
        f = self.Kk @ u + self.Ke @ v
        for b in range(self.n_b):
            f -= self.C[b] @ eD[b * self.ni:(b + 1) * self.ni]
        return f


def applies(plan, materials) -> str | None:
    """Any body with exact constraints (prepare refuses the others)."""
    return None


def run_set(plan, material: Material, out: SetOutput, rtol: float | None = None) -> SetStats:
    """One material (see solvers.base); steps are right-hand-side evaluations."""
    from scipy.integrate import solve_ivp
    from scipy.sparse.linalg import splu
    sc = plan.scene
    if sc.effects.constraints != "exact":
        raise InputError("integrator.method", "reference supports effects.constraints = 'exact' only")
    from .. import protocols
    if protocols.needs_rigid(plan):  # a force-controlled or unilateral plate (rheobatch.protocols.reference)
        from ..protocols import reference
        return reference.run_set(plan, material, out, rtol)
    rtol = sc.integrator.rtol if rtol is None else rtol
    m = plan.mesh
    ops = _Operators(plan, material)
    ndof = m.n_dof
    inertia = plan.inertia
    mass = common.lumped_mass(plan, material) if inertia else None
    if not inertia and not np.all(ops.Ke.diagonal()[plan.free_sets[0]] > 0):
        raise InputError("integrator.method", "reference without inertia needs a viscous body (c1 > 0)")
    u = np.zeros(ndof)
    v = np.zeros(ndof)
    eD = np.zeros(ops.n_iv)
    bd = plan.record_dofs
    forces, disp, rows = out.forces, out.disp, out.rows
    io = 1
    nfev = 0
    flow = ops.n_b > 0
    alpha = np.concatenate(ops.alpha) if flow else np.zeros(0)
    beta = np.concatenate(ops.beta) if flow else np.zeros(0)
    Brep = sp.vstack([ops.B] * ops.n_b).tocsr() if flow else None
    Call = sp.hstack(ops.C).tocsr() if flow else None
    for p in plan.phases:
        f = plan.free_sets[p.free_id]
        c = np.setdiff1d(np.arange(ndof), f)
        nf = len(f)
        uc0, vc = u[c].copy(), p.vc[c]
        t_eval = p.out_times
        if inertia:
            minv = 1.0 / mass[f]
            Kkf, Kef = ops.Kk[f], ops.Ke[f]
            Mi = sp.diags(minv)
            blocks = [[None, sp.eye(nf), None],
                      [-Mi @ Kkf[:, f], -Mi @ Kef[:, f], Mi @ Call[f] if flow else None]]
            if flow:
                Bf, Bc = Brep[:, f], Brep[:, c]
                Al, Be_ = sp.diags(alpha), sp.diags(beta)
                blocks.append([Al @ Bf, Be_ @ Bf, -Al])
                J = sp.bmat(blocks, format="csc")
            else:
                J = sp.bmat([blocks[0][:2], blocks[1][:2]], format="csc")
            # the forcing is affine in time: b(tau) = b0 + b1 tau
            b0 = np.zeros(J.shape[0])
            b1 = np.zeros(J.shape[0])
            Kkc = Kkf[:, c]
            b0[nf:2 * nf] = -minv * (Kkc @ uc0 + Kef[:, c] @ vc)
            b1[nf:2 * nf] = -minv * (Kkc @ vc)
            if flow:
                b0[2 * nf:] = alpha * (Bc @ uc0) + beta * (Bc @ vc)
                b1[2 * nf:] = alpha * (Bc @ vc)
            y0 = np.concatenate([u[f], v[f], eD])
            fun = lambda tau, y: J @ y + b0 + b1 * tau  # noqa: E731
            sol = solve_ivp(fun, (0.0, p.duration), y0, method="Radau", jac=J, rtol=rtol,
                            atol=_atol(rtol, sc, y0.size, nf), t_eval=t_eval, dense_output=False)
        else:
            lu = splu(ops.Ke[f][:, f].tocsc())
            Kkf, Kef = ops.Kk[f], ops.Ke[f]
            Cf = Call[f] if flow else None

            def vel(tau, uf, e):
                uu = np.empty(ndof)
                uu[f], uu[c] = uf, uc0 + vc * tau
                r = Kkf @ uu + Kef[:, c] @ vc
                if flow:
                    r -= Cf @ e
                return lu.solve(-r), uu

            def fun(tau, y):
                uf, e = y[:nf], y[nf:]
                vf, uu = vel(tau, uf, e)
                if not flow:
                    return vf
                vv = np.empty(ndof)
                vv[f], vv[c] = vf, vc
                return np.concatenate([vf, alpha * (Brep @ uu - e) + beta * (Brep @ vv)])

            y0 = np.concatenate([u[f], eD])
            sol = solve_ivp(fun, (0.0, p.duration), y0, method="DOP853", rtol=rtol,
                            atol=_atol(rtol, sc, y0.size, nf, quasi=True), t_eval=t_eval)
        if sol.status != 0:
            raise SimulationError(f"reference: solve_ivp failed in phase {p.name}: {sol.message}")
        nfev += sol.nfev
        for j, tau in enumerate(sol.t):
            y = sol.y[:, j]
            u = np.empty(ndof)
            u[f], u[c] = y[:nf], uc0 + vc * tau
            vv = np.empty(ndof)
            if inertia:
                vv[f], vv[c] = y[nf:2 * nf], vc
                e = y[2 * nf:]
            else:
                e = y[nf:]
                vv[f], vv[c] = vel(tau, y[:nf], e)[0], vc
            forces[io] = ops.force(u, vv, e)[bd]
            if rows[io] >= 0:
                disp[rows[io]] = u
            io += 1
        v, eD = vv, e
    return SetStats(steps=int(nfev), label=f"solve_ivp {'Radau' if inertia else 'DOP853'} rtol={rtol:g}",
                    extra=dict(steps_are="rhs evaluations"))


def _atol(rtol, scene, n, nf, quasi=False):
    """Absolute tolerances scaled to the size of each block of the state."""
    d = scene.protocol.depth
    h = scene.height
    v = scene.protocol.speed
    a = np.empty(n)
    a[:nf] = rtol * d * 1e-2
    if quasi:
        a[nf:] = rtol * (d / h) * 1e-2
    else:
        a[nf:2 * nf] = rtol * v * 1e-2
        a[2 * nf:] = rtol * (d / h) * 1e-2
    return a
