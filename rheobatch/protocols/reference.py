"""The reference integrator (scipy solve_ivp at tight tolerances) with a rigid plate: force
control and a unilateral plate, for plans that need them (solvers.reference hands them here).

Built on the reference's own sparse operators (solvers.reference._Operators), independently of
the numba kernels.  Generalised coordinates q = (u_I, w): the DOFs free while the plate is held,
and the plate's one axial displacement (u_T = n w); u = P q.  Per mode:
  force      (a force piece, or the plate lifted off at F = 0): w is free and the plate's total
             force on the body is F(t):  P^T (K u + K_eta v - C e_D) = F e_w  (+ P^T M P q''),
  contact    (a displacement piece): w = d(t), the I rows as above, and the plate's force is the
             w row.
Quasi-static: DOP853 on (q, e_D) with q' from the factor of P^T K_eta P (as solvers.reference);
with inertia: Radau on (q, q', e_D) with its exact (constant, sparse) Jacobian.  A unilateral
plate's switches are solve_ivp events: in contact, the plate's force falling through zero
(lift-off); lifted, the plate's path d(t) reaching the body, d - w rising through zero (contact).
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..errors import SimulationError
from ..solvers import common
from ..solvers.base import SetOutput, SetStats


def run_set(plan, material, out: SetOutput, rtol: float | None = None) -> SetStats:
    from scipy.integrate import solve_ivp
    from scipy.sparse.linalg import splu

    from ..solvers.reference import _Operators
    sc = plan.scene
    tab = sc.protocol.table
    rtol = sc.integrator.rtol if rtol is None else rtol
    ops = _Operators(plan, material)
    m = plan.mesh
    ndof = m.n_dof
    held = plan.free_sets[0]
    nI = len(held)
    nq = nI + 1
    direction = float(sc.boundary.direction)
    P = sp.lil_matrix((ndof, nq))
    P[held, np.arange(nI)] = 1.0
    P[plan.plate_dofs, nI] = direction
    P = P.tocsr()
    Kq = (P.T @ ops.Kk @ P).tocsr()
    Keq = (P.T @ ops.Ke @ P).tocsc()
    flow = ops.n_b > 0
    Cq = (P.T @ sp.hstack(ops.C).tocsr()).tocsr() if flow else None
    Bq = (sp.vstack([ops.B] * ops.n_b) @ P).tocsr() if flow else None
    alpha = np.concatenate(ops.alpha) if flow else np.zeros(0)
    beta = np.concatenate(ops.beta) if flow else np.zeros(0)
    n_iv = ops.n_iv
    inertia = plan.inertia
    mq = None
    if inertia:
        mass = common.lumped_mass(plan, material)
        mq = np.concatenate([mass[held], [float(mass[plan.plate_dofs].sum())]])
    else:
        luF = splu(Keq)
        luD = splu(Keq[:nI, :nI].tocsc())
        Ke_Iw = np.asarray(Keq[:nI, nI].todense()).ravel()
    unilateral = tab.contact == "unilateral"
    scale = tab.depth if tab.depth > 0 else 1e-3 * sc.height

    def internal(q, vq, e):
        f = Kq @ q + Keq @ vq
        if flow:
            f -= Cq @ e
        return f

    def qs_velocity(tau, q, e, mode, piece):
        r = -(Kq @ q)
        if flow:
            r += Cq @ e
        if mode == "force":
            r[nI] += piece.F(tau)
            return luF.solve(r)
        vq = np.empty(nq)
        vq[nI] = piece.v
        vq[:nI] = luD.solve(r[:nI] - Ke_Iw * piece.v)
        return vq

    def split(y):
        if inertia:
            return y[:nq], y[nq:2 * nq], y[2 * nq:]
        return y[:nq], None, y[nq:]

    def fun_for(mode, piece):
        if inertia:
            def fun(tau, y):
                q, p, e = split(y)
                f = -internal(q, p, e)
                if mode == "force":
                    f[nI] += piece.F(tau)
                acc = f / mq
                if mode == "contact":
                    acc[nI] = 0.0
                de = alpha * (Bq @ q - e) + beta * (Bq @ p) if flow else np.zeros(0)
                return np.concatenate([p, acc, de])
        else:
            def fun(tau, y):
                q, _, e = split(y)
                vq = qs_velocity(tau, q, e, mode, piece)
                if not flow:
                    return vq
                return np.concatenate([vq, alpha * (Bq @ q - e) + beta * (Bq @ vq)])
        return fun

    def jac_for(mode):
        if not inertia:
            return None
        Mi = sp.diags(1.0 / mq)
        A = -(Mi @ Kq)
        Bm = -(Mi @ Keq)
        Cm = Mi @ Cq if flow else None
        if mode == "contact":
            keep = sp.diags(np.r_[np.ones(nI), 0.0])
            A, Bm = keep @ A, keep @ Bm
            Cm = keep @ Cm if flow else None
        rows = [[None, sp.eye(nq), None], [A, Bm, Cm]]
        if flow:
            rows.append([sp.diags(alpha) @ Bq, sp.diags(beta) @ Bq, -sp.eye(len(alpha))])
            return sp.bmat(rows, format="csc")
        return sp.bmat([r[:2] for r in rows], format="csc")

    def plate_force(tau, y, piece):
        q, p, e = split(y)
        vq = p if inertia else qs_velocity(tau, q, e, "contact", piece)
        return float(internal(q, vq, e)[nI])

    def atol(n):
        a = np.empty(n)
        a[:nq] = rtol * scale * 1e-2
        k = nq
        if inertia:
            a[nq:2 * nq] = rtol * scale / tab.duration * 1e-2
            k = 2 * nq
        a[k:] = rtol * (scale / sc.height) * 1e-2
        return a

    y = np.zeros(2 * nq + n_iv if inertia else nq + n_iv)
    C_all = sp.hstack(ops.C).tocsr() if flow else None
    forces, disp, rows = out.forces, out.disp, out.rows
    io = 1
    nfev = 0
    lifted = False
    events = []
    peak = [0.0]
    just = False  # a switch was made at this very time (do not switch straight back)
    times = plan.times
    for k in range(tab.n):
        t_a, t_b = float(tab.t[k]), float(tab.t[k + 1])
        piece = _Piece(tab, k)
        t = t_a
        while t < t_b * (1 - 1e-14):
            mode = "force" if (tab.control[k] == "F" or lifted) else "contact"
            sub = piece.at(t, lifted)
            if mode == "contact":  # the plate on the body: its position is the path's
                qv = y[:nq]
                qv[nI] = tab.value_at(t, k)
                if inertia:
                    y[nq + nI] = piece.v
            ev = None
            if unilateral and tab.control[k] == "d":
                # a switch right at the start (the plate's speed changed): no sign change to detect
                if mode == "contact":
                    f0 = plate_force(0.0, y, sub)
                    peak[0] = max(peak[0], abs(f0))
                    flip = f0 < -1e-9 * peak[0]
                else:  # lifted: the path at or past the body, and heading into it
                    flip = not just and sub.d(0.0) - y[nI] >= 0
                just = flip
                if flip:
                    lifted = not lifted
                    events.append((t, "lift-off" if lifted else "contact"))
                    continue
                if mode == "contact":
                    def ev(tau, yy, sub=sub):
                        f = plate_force(tau, yy, sub)
                        peak[0] = max(peak[0], abs(f))
                        return f + 1e-9 * peak[0]
                    ev.direction = -1.0
                else:
                    def ev(tau, yy, sub=sub):
                        return sub.d(tau) - yy[nI]
                    ev.direction = 1.0
                ev.terminal = True
            sel = (times > t + 1e-12 * max(1.0, t)) & (times <= t_b * (1 + 1e-14))
            t_eval = times[sel] - t
            span = (0.0, t_b - t)
            kw = dict(rtol=rtol, atol=atol(len(y)), t_eval=t_eval, events=ev)
            if inertia:
                sol = solve_ivp(fun_for(mode, sub), span, y, method="Radau", jac=jac_for(mode), **kw)
            else:
                sol = solve_ivp(fun_for(mode, sub), span, y, method="DOP853", **kw)
            if sol.status < 0:
                raise SimulationError(f"reference: solve_ivp failed in phase {tab.names[k]}: {sol.message}")
            nfev += sol.nfev
            for j in range(len(sol.t)):
                yy = sol.y[:, j]
                q, p, e = split(yy)
                vq = p if inertia else qs_velocity(sol.t[j], q, e, mode, sub)
                u = P @ q
                f = ops.Kk @ u + ops.Ke @ (P @ vq)
                if flow:
                    f -= C_all @ e
                forces[io] = f[plan.record_dofs]
                if rows[io] >= 0:
                    disp[rows[io]] = u
                io += 1
            if sol.status == 1:  # an event: switch mode there
                te = float(sol.t_events[0][0])
                y = sol.y_events[0][0].copy()
                lifted = not lifted
                events.append((t + te, "lift-off" if lifted else "contact"))
                t = t + te
                just = True
            else:
                y = sol.y[:, -1].copy() if len(sol.t) else y
                if len(sol.t) == 0 or sol.t[-1] < span[1] * (1 - 1e-12):
                    y = solve_ivp(fun_for(mode, sub), span, y, method="Radau" if inertia else "DOP853",
                                  jac=jac_for(mode) if inertia else None, rtol=rtol, atol=atol(len(y))).y[:, -1]
                t = t_b
    if io != len(times):  # pragma: no cover
        raise SimulationError(f"reference: recorded {io} of {len(times)} times")
    return SetStats(steps=int(nfev), label=f"solve_ivp {'Radau' if inertia else 'DOP853'} rtol={rtol:g} (rigid plate)",
                    extra=dict(steps_are="rhs evaluations", contact_events=events))


class _Piece:
    """One piece of the Table, seen from a time t inside it (tau = time since t)."""

    def __init__(self, tab, k):
        self.tab, self.k = tab, k
        self.t0 = 0.0
        self.v = tab.rate(k) if tab.control[k] == "d" else 0.0

    def at(self, t, lifted):
        p = _Piece(self.tab, self.k)
        p.t0 = t
        p.lifted = lifted
        return p

    def F(self, tau):
        """The plate's force at tau [N]: the table's, or 0 when lifted off."""
        if self.tab.control[self.k] != "F":
            return 0.0
        return float(self.tab.value_at(self.t0 + tau, self.k))

    def d(self, tau):
        return float(self.tab.value_at(self.t0 + tau, self.k))
