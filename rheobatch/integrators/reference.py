"""Reference integrator: scipy solve_ivp at tight tolerances on the model's ODE.

Built from sparse strain operators (mesh.strain_operators), independently of
the numba kernels, so it is a second method for the tests.
  inertia on:  y = (u_f, v_f, e_D), Radau with the exact (constant, sparse) Jacobian.
  inertia off: y = (u_f, e_D) with v_f from K_eta,ff v_f = -(...), DOP853
               (the quasi-static system is not stiff for viscous bodies).
Each phase is integrated separately, so the jumps of the prescribed velocity
fall on interval ends.  Exact constraints only.
"""
from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp
from scipy.integrate import solve_ivp
from scipy.sparse.linalg import splu

from ..errors import InputError, SimulationError
from ..material import step_coefficients
from ..mesh import STRAIN_W
from ..result import SimResult
from ..scene import Scene
from .plan import phases
from .semi_implicit import lumped_mass


class _Operators:
    def __init__(self, scene: Scene):
        m = scene.mesh
        self.flow = scene.effects.plastic_flow
        k, k1, k2 = scene.material.modes(scene.effects)
        c = step_coefficients(k, k1, k2, 1.0)
        kap, eta = c[4], c[5]
        ns = m.n_strain
        Bt, Be = m.strain_operators()
        W = np.tile(STRAIN_W[m.dim], m.n_elem)
        V = m.vol
        Vm = np.repeat(V, ns)
        self.Bt, self.Be = Bt, Be
        Dkl, Del = sp.diags(V * kap[0]), sp.diags(V * eta[0])
        Dkm, Dem = sp.diags(2 * Vm * W * np.repeat(kap[1], ns)), sp.diags(2 * Vm * W * np.repeat(eta[1], ns))
        self.Kk = (Bt.T @ Dkl @ Bt + Be.T @ Dkm @ Be).tocsr()
        self.Ke = (Bt.T @ Del @ Bt + Be.T @ Dem @ Be).tocsr()
        self.C = sp.hstack([Bt.T @ Dkl, Be.T @ Dkm]).tocsr()  # force per unit e_D
        self.B = sp.vstack([Bt, Be]).tocsr()
        if self.flow:
            s = k1 + k2
            al, be = k / s, k1 / s
            self.alpha = np.concatenate([al[0], np.repeat(al[1], ns)])
            self.beta = np.concatenate([be[0], np.repeat(be[1], ns)])
        self.n_iv = self.B.shape[0] if self.flow else 0

    def force(self, u, v, eD):
        f = self.Kk @ u + self.Ke @ v
        if self.flow:
            f -= self.C @ eD
        return f


def run(scene: Scene, rtol: float | None = None) -> SimResult:
    if scene.effects.constraints != "exact":
        raise InputError("integrator.method", "reference supports effects.constraints = 'exact' only")
    t0 = time.perf_counter()
    rtol = scene.integrator.rtol if rtol is None else rtol
    m = scene.mesh
    ops = _Operators(scene)
    plist = phases(scene)
    ndof = m.n_dof
    inertia = scene.effects.inertia
    mass = lumped_mass(scene) if inertia else None
    if not inertia and not np.all(ops.Ke.diagonal() > 0):
        raise InputError("integrator.method", "reference without inertia needs a viscous body (c1 > 0)")
    u = np.zeros(ndof)
    v = np.zeros(ndof)
    eD = np.zeros(ops.n_iv)
    bd = (m.bottom_nodes[:, None] * m.dim + np.arange(m.dim)).ravel()
    times, forces, disps = [0.0], [np.zeros(len(bd))], [u.copy()]
    nfev = 0
    for p in plist:
        f = p.free
        c = np.setdiff1d(np.arange(ndof), f)
        nf, ni = len(f), ops.n_iv
        uc0, vc = u[c].copy(), p.vc[c]
        t_eval = p.t0 + p.duration * np.arange(1, p.n_out + 1) / p.n_out
        t_rec = t_eval.copy()
        Bf, Bc = ops.B[:, f], ops.B[:, c]
        if inertia:
            minv = 1.0 / mass[f]
            Kkf, Kef = ops.Kk[f], ops.Ke[f]
            Cf = ops.C[f]
            Mi = sp.diags(minv)
            blocks = [[None, sp.eye(nf), None],
                      [-Mi @ Kkf[:, f], -Mi @ Kef[:, f], Mi @ Cf if ops.flow else None]]
            if ops.flow:
                Al, Be_ = sp.diags(ops.alpha), sp.diags(ops.beta)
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
            if ops.flow:
                b0[2 * nf:] = ops.alpha * (Bc @ uc0) + ops.beta * (Bc @ vc)
                b1[2 * nf:] = ops.alpha * (Bc @ vc)

            y0 = np.concatenate([u[f], v[f], eD]) if ops.flow else np.concatenate([u[f], v[f]])
            fun = lambda tau, y: J @ y + b0 + b1 * tau  # noqa: E731
            sol = solve_ivp(fun, (0.0, p.duration), y0, method="Radau", jac=J, rtol=rtol,
                            atol=_atol(rtol, scene, y0.size, nf, ni), t_eval=t_eval - p.t0, dense_output=False)
        else:
            lu = splu(ops.Ke[f][:, f].tocsc())
            Kkf, Kef, Cf = ops.Kk[f], ops.Ke[f], ops.C[f]

            def vel(tau, uf, e):
                uu = np.empty(ndof)
                uu[f], uu[c] = uf, uc0 + vc * tau
                r = Kkf @ uu + Kef[:, c] @ vc
                if ops.flow:
                    r -= Cf @ e
                return lu.solve(-r), uu

            def fun(tau, y):
                uf, e = y[:nf], y[nf:]
                vf, uu = vel(tau, uf, e)
                if not ops.flow:
                    return vf
                vv = np.empty(ndof)
                vv[f], vv[c] = vf, vc
                return np.concatenate([vf, ops.alpha * (ops.B @ uu - e) + ops.beta * (ops.B @ vv)])

            y0 = np.concatenate([u[f], eD])
            sol = solve_ivp(fun, (0.0, p.duration), y0, method="DOP853", rtol=rtol,
                            atol=_atol(rtol, scene, y0.size, nf, ni, quasi=True), t_eval=t_eval - p.t0)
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
                e = y[2 * nf:] if ops.flow else eD
            else:
                e = y[nf:] if ops.flow else eD
                vv[f], vv[c] = vel(tau, y[:nf], e)[0], vc
            times.append(t_rec[j])
            forces.append(ops.force(u, vv, e)[bd])
            disps.append(u.copy())
        v, eD = vv, e
    nt = len(times)
    forces = np.array(forces)
    return SimResult(
        times=np.array(times), bottom_nodes=m.bottom_nodes, forces=forces.reshape(nt, -1, m.dim),
        u_final=u.reshape(-1, m.dim),
        displacements=np.array(disps).reshape(nt, -1, m.dim) if scene.output.displacements else None,
        method="reference", effects=scene.effects.as_dict(), dt=[], steps=int(nfev),
        wall_time=time.perf_counter() - t0,
        phases=[dict(name=p.name, t0=p.t0, duration=p.duration, n_steps=0) for p in plist],
        notes=[f"solve_ivp {'Radau' if inertia else 'DOP853'} rtol={rtol:g}", "steps = rhs evaluations"])


def _atol(rtol, scene: Scene, n, nf, ni, quasi=False):
    """Absolute tolerances scaled to the size of each block of the state."""
    d = scene.protocol.depth
    h = scene.mesh.height
    v = scene.protocol.speed
    a = np.empty(n)
    a[:nf] = rtol * d * 1e-2
    if quasi:
        a[nf:] = rtol * (d / h) * 1e-2
    else:
        a[nf:2 * nf] = rtol * v * 1e-2
        a[2 * nf:] = rtol * (d / h) * 1e-2
    return a
