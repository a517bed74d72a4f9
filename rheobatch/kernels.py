"""Numba kernels: element strains, element forces, internal-variable updates, time loops.

Everything here takes and returns plain arrays.  Layout, shared by all kernels:
  conn (ne, nen) int64, grads (ne, nen, dim), vol (ne,), sI/sJ/sW (ns,) strain
  component index pairs and eps:eps weights (mesh.STRAIN_*), DOF = node*dim + axis.
  Mode strain state: theta (ne,) for the lambda mode, eps (ne, ns) for the mu mode.
  coef (2, N_COEF, ne): rows a1, a2, omx, cr, kap, eta (material.COEF_NAMES), mode 0 = lambda.

The public wrappers (`element_strain`, `element_force`) check and normalise
arrays, then call the private jitted kernel (stumpy's stump -> _stump habit).
The time loops keep each simulation's whole history in one jitted call and
allocate only before the loop.
"""
from __future__ import annotations

import numpy as np

from ._jit import njit, njit_inline, njit_parallel, njit_reduce, prange
from .material import N_COEF

A1, A2, OMX, CR, KAP, ETA = range(N_COEF)


# ---------------------------------------------------------------- element level
@njit_inline
def _grad_local(x, conn, grads, e, H):
    """loc[0] = div x, loc[1:] = sym grad x (Voigt, tensor shear) on element e.

    Written out per dimension: with the loop bounds known the compiler keeps
    everything in registers (about 4x faster than the generic loop)."""
    if grads.shape[2] == 3:
        h00 = h01 = h02 = h10 = h11 = h12 = h20 = h21 = h22 = 0.0
        for a in range(4):
            b = conn[e, a] * 3
            x0 = x[b]
            x1 = x[b + 1]
            x2 = x[b + 2]
            g0 = grads[e, a, 0]
            g1 = grads[e, a, 1]
            g2 = grads[e, a, 2]
            h00 += x0 * g0
            h01 += x0 * g1
            h02 += x0 * g2
            h10 += x1 * g0
            h11 += x1 * g1
            h12 += x1 * g2
            h20 += x2 * g0
            h21 += x2 * g1
            h22 += x2 * g2
        H[0] = h00 + h11 + h22
        H[1] = h00
        H[2] = h11
        H[3] = h22
        H[4] = 0.5 * (h01 + h10)
        H[5] = 0.5 * (h12 + h21)
        H[6] = 0.5 * (h02 + h20)
    else:
        h00 = h01 = h10 = h11 = 0.0
        for a in range(3):
            b = conn[e, a] * 2
            x0 = x[b]
            x1 = x[b + 1]
            g0 = grads[e, a, 0]
            g1 = grads[e, a, 1]
            h00 += x0 * g0
            h01 += x0 * g1
            h10 += x1 * g0
            h11 += x1 * g1
        H[0] = h00 + h11
        H[1] = h00
        H[2] = h11
        H[3] = 0.5 * (h01 + h10)


@njit_inline
def _scatter(conn, grads, vol, e, sl, smu, f):
    """f_a += V sigma g_a with sigma = sl I + 2 smu (smu in Voigt order, tensor shear)."""
    V = vol[e]
    if grads.shape[2] == 3:
        s00 = V * (sl + 2.0 * smu[0])
        s11 = V * (sl + 2.0 * smu[1])
        s22 = V * (sl + 2.0 * smu[2])
        s01 = V * 2.0 * smu[3]
        s12 = V * 2.0 * smu[4]
        s02 = V * 2.0 * smu[5]
        for a in range(4):
            b = conn[e, a] * 3
            g0 = grads[e, a, 0]
            g1 = grads[e, a, 1]
            g2 = grads[e, a, 2]
            f[b] += s00 * g0 + s01 * g1 + s02 * g2
            f[b + 1] += s01 * g0 + s11 * g1 + s12 * g2
            f[b + 2] += s02 * g0 + s12 * g1 + s22 * g2
    else:
        s00 = V * (sl + 2.0 * smu[0])
        s11 = V * (sl + 2.0 * smu[1])
        s01 = V * 2.0 * smu[2]
        for a in range(3):
            b = conn[e, a] * 2
            g0 = grads[e, a, 0]
            g1 = grads[e, a, 1]
            f[b] += s00 * g0 + s01 * g1
            f[b + 1] += s01 * g0 + s11 * g1


@njit
def _strain(x, conn, grads, sI, sJ, theta, eps):
    """theta = div x and eps = sym grad x per element, for a nodal field x (ndof,)."""
    ne = grads.shape[0]
    ns = sI.shape[0]
    H = np.empty(1 + ns)
    for e in range(ne):
        _grad_local(x, conn, grads, e, H)
        theta[e] = H[0]
        for c in range(ns):
            eps[e, c] = H[1 + c]


@njit
def _force(conn, grads, vol, sI, sJ, s_lam, s_mu, f):
    """Assembled nodal force of per-element mode stresses (overwrites f)."""
    f[:] = 0.0
    for e in range(grads.shape[0]):
        _scatter(conn, grads, vol, e, s_lam[e], s_mu[e], f)


@njit
def _pass_mean_force(conn, grads, vol, sI, sJ, coef, th, ep, thD, epD, flow, vtrial, F, H, smu):
    """F = assembled mean stress a1 (e - e_D) + a2 r, r the rate of the trial velocity."""
    ns = sI.shape[0]
    F[:] = 0.0
    for e in range(grads.shape[0]):
        _grad_local(vtrial, conn, grads, e, H)
        z = th[e] - thD[e] if flow else th[e]
        sl = coef[0, A1, e] * z + coef[0, A2, e] * H[0]
        a1 = coef[1, A1, e]
        a2 = coef[1, A2, e]
        for c in range(ns):
            z = ep[e, c] - epD[e, c] if flow else ep[e, c]
            smu[c] = a1 * z + a2 * H[1 + c]
        _scatter(conn, grads, vol, e, sl, smu, F)


@njit
def _pass_update(conn, grads, sI, sJ, coef, th, ep, thD, epD, flow, vnew, dt, rth, rep, H):
    """Step rates from the final velocity, exact dashpot update from the start-of-step
    strain, then advance the strain."""
    ns = sI.shape[0]
    for e in range(grads.shape[0]):
        _grad_local(vnew, conn, grads, e, H)
        rt = H[0]
        rth[e] = rt
        if flow:
            thD[e] += coef[0, OMX, e] * (th[e] - thD[e]) + coef[0, CR, e] * rt
        th[e] += dt * rt
        om = coef[1, OMX, e]
        cr = coef[1, CR, e]
        for c in range(ns):
            rc = H[1 + c]
            rep[e, c] = rc
            if flow:
                epD[e, c] += om * (ep[e, c] - epD[e, c]) + cr * rc
            ep[e, c] += dt * rc


@njit
def _pass_inst_force(conn, grads, vol, sI, sJ, coef, th, ep, thD, epD, flow, rth, rep, rth_p, rep_p, w, F, smu):
    """F = assembled instantaneous stress kap (e - e_D) + eta r_hat.

    r_hat = r + w (r - r_prev): w = dt / (dt + dt_prev) extrapolates the
    step's mean rate from its midpoint to its end; w = 0 takes r as is."""
    ns = sI.shape[0]
    F[:] = 0.0
    for e in range(grads.shape[0]):
        r = rth[e] + w * (rth[e] - rth_p[e])
        z = th[e] - thD[e] if flow else th[e]
        sl = coef[0, KAP, e] * z + coef[0, ETA, e] * r
        for c in range(ns):
            r = rep[e, c] + w * (rep[e, c] - rep_p[e, c])
            z = ep[e, c] - epD[e, c] if flow else ep[e, c]
            smu[c] = coef[1, KAP, e] * z + coef[1, ETA, e] * r
        _scatter(conn, grads, vol, e, sl, smu, F)


@njit_reduce
def _symv(Sinv, n, b, x):
    """x = Sinv b for the dense inverse of the phase's SPD system matrix.

    A dense inverse is one contiguous pass over n^2 numbers (vectorised), about
    3x faster here than two dependent triangular sweeps; S is SPD and, for the
    meshes targeted, far from the conditioning where the difference matters."""
    for i in range(n):
        s = 0.0
        for k in range(n):
            s += Sinv[i, k] * b[k]
        x[i] = s


def element_strain(x, conn, grads, sI, sJ):
    """Public wrapper: (theta (ne,), eps (ne, ns)) of a nodal field x."""
    x = np.ascontiguousarray(x, dtype=np.float64)
    ne = conn.shape[0]
    theta = np.empty(ne)
    eps = np.empty((ne, sI.shape[0]))
    _strain(x, np.ascontiguousarray(conn, np.int64), np.ascontiguousarray(grads, np.float64),
            np.ascontiguousarray(sI, np.int64), np.ascontiguousarray(sJ, np.int64), theta, eps)
    return theta, eps


def element_force(conn, grads, vol, sI, sJ, s_lam, s_mu, n_dof):
    """Public wrapper: assembled nodal force of per-element mode stresses."""
    f = np.empty(n_dof)
    _force(np.ascontiguousarray(conn, np.int64), np.ascontiguousarray(grads, np.float64),
           np.ascontiguousarray(vol, np.float64), np.ascontiguousarray(sI, np.int64),
           np.ascontiguousarray(sJ, np.int64), np.ascontiguousarray(s_lam, np.float64),
           np.ascontiguousarray(s_mu, np.float64), f)
    return f


@njit
def _worst_volume_ratio(u, conn, grads):
    """(element, det(I + grad u)) of the element with the smallest deformed volume ratio."""
    ne, nen, dim = grads.shape
    F = np.empty((dim, dim))
    worst = np.inf
    at = 0
    for e in range(ne):
        for i in range(dim):
            for j in range(dim):
                F[i, j] = 1.0 if i == j else 0.0
        for a in range(nen):
            b = conn[e, a] * dim
            for i in range(dim):
                for j in range(dim):
                    F[i, j] += u[b + i] * grads[e, a, j]
        if dim == 3:
            det = (F[0, 0] * (F[1, 1] * F[2, 2] - F[1, 2] * F[2, 1])
                   - F[0, 1] * (F[1, 0] * F[2, 2] - F[1, 2] * F[2, 0])
                   + F[0, 2] * (F[1, 0] * F[2, 1] - F[1, 1] * F[2, 0]))
        else:
            det = F[0, 0] * F[1, 1] - F[0, 1] * F[1, 0]
        if det < worst:
            worst = det
            at = e
    return at, worst


# ---------------------------------------------------------------- constraints
@njit
def _constrained_velocity(u, v, vnew, cmask, vc, gc0, omega, dt, tau):
    """Velocities of constrained DOFs at the end of a step.

    Exact constraints (omega == 0): the prescribed velocity.  Paper Eq. 2
    (omega > 0): A^T(dv/dt + 2 omega (v - g') + omega^2 (u - g)) = 0, taken
    implicitly in v so that the stabilisation itself never limits the step.
    tau is the time since the phase start at the end of the step."""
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


# ---------------------------------------------------------------- time loops
@njit
def _record(io, t, F, bottom_dofs, u, t_out, f_out, u_out):
    t_out[io] = t
    for k in range(bottom_dofs.shape[0]):
        f_out[io, k] = F[bottom_dofs[k]]
    if u_out.shape[0] > 0:
        u_out[io, :] = u


@njit
def _mask_constrained(cmask, free):
    cmask[:] = True
    for k in range(free.shape[0]):
        cmask[free[k]] = False


@njit
def _record_initial(conn, grads, vol, sI, sJ, coef, u, v, thD, epD, flow, th, ep, rth, rep, F, smu,
                    bottom_dofs, t_out, f_out, u_out):
    """Strain and rate of the initial state, and its record at t = 0."""
    _strain(u, conn, grads, sI, sJ, th, ep)
    _strain(v, conn, grads, sI, sJ, rth, rep)
    _pass_inst_force(conn, grads, vol, sI, sJ, coef, th, ep, thD, epD, flow, rth, rep, rth, rep, 0.0, F, smu)
    _record(0, 0.0, F, bottom_dofs, u, t_out, f_out, u_out)


@njit
def _run_implicit(conn, grads, vol, sI, sJ, mass, flow,
                  ph_nsteps, ph_dt, ph_rec, ph_recoff, ph_cont, ph_coef, ph_free_ptr, ph_free, ph_L, ph_Lidx,
                  ph_vc, ph_gc0, ph_omega, extrap, bottom_dofs,
                  u, v, thD, epD, t_out, f_out, u_out):
    """Semi-implicit (mass.size > 0) or quasi-static (mass.size == 0) run over all phases.

    Per step: velocities solved implicitly from the mean-stress impulse balance
    (M/dt + G_ff) v_f = M v_f^n / dt - F(e^n, e_D^n, v_c), G = sum a2 J, with
    the phase's Cholesky factor; then the exact internal-variable update.
    Records instantaneous bottom forces (and displacements when u_out has
    rows) every ph_rec[p] steps, plus the initial state.  The step's mean
    rate belongs to its midpoint, so with extrap the recorded force uses the
    rate extrapolated half a step (second order), never across a phase change.
    """
    ne, nen, dim = grads.shape
    ns = sI.shape[0]
    ndof = u.shape[0]
    inertia = mass.shape[0] > 0
    th = np.empty(ne)
    ep = np.empty((ne, ns))
    rth = np.zeros(ne)
    rep = np.zeros((ne, ns))
    rth_p = np.zeros(ne)
    rep_p = np.zeros((ne, ns))
    H = np.empty(1 + ns)
    smu = np.empty(ns)
    F = np.empty(ndof)
    vnew = np.empty(ndof)
    cmask = np.empty(ndof, np.bool_)
    nmax = 0
    for p in range(ph_nsteps.shape[0]):
        nmax = max(nmax, ph_free_ptr[p + 1] - ph_free_ptr[p])
    rhs = np.empty(nmax)
    sol = np.empty(nmax)

    _record_initial(conn, grads, vol, sI, sJ, ph_coef[0], u, v, thD, epD, flow, th, ep, rth, rep, F, smu,
                    bottom_dofs, t_out, f_out, u_out)
    t = 0.0
    dt_prev = 1.0
    io = 1
    for p in range(ph_nsteps.shape[0]):
        dt = ph_dt[p]
        coef = ph_coef[p]
        free = ph_free[ph_free_ptr[p]:ph_free_ptr[p + 1]]
        nf = free.shape[0]
        Sinv = ph_L[ph_Lidx[p]]
        _mask_constrained(cmask, free)
        vc = ph_vc[p]
        gc0 = ph_gc0[p]
        omega = ph_omega[p]
        for n in range(ph_nsteps[p]):
            tau = (n + 1) * dt
            _constrained_velocity(u, v, vnew, cmask, vc, gc0, omega, dt, tau)
            _pass_mean_force(conn, grads, vol, sI, sJ, coef, th, ep, thD, epD, flow, vnew, F, H, smu)
            for k in range(nf):
                d = free[k]
                rhs[k] = -F[d]
                if inertia:
                    rhs[k] += mass[d] * v[d] / dt
            _symv(Sinv, nf, rhs, sol)
            for k in range(nf):
                vnew[free[k]] = sol[k]
            if extrap:
                rth_p[:] = rth
                rep_p[:, :] = rep
            _pass_update(conn, grads, sI, sJ, coef, th, ep, thD, epD, flow, vnew, dt, rth, rep, H)
            for k in range(ndof):
                u[k] += dt * vnew[k]
                v[k] = vnew[k]
            dt_prev_next = dt
            if (n + 1 + ph_recoff[p]) % ph_rec[p] == 0:
                w = dt / (dt + dt_prev) if (extrap and (n > 0 or ph_cont[p])) else 0.0
                _pass_inst_force(conn, grads, vol, sI, sJ, coef, th, ep, thD, epD, flow, rth, rep, rth_p, rep_p,
                                 w, F, smu)
                _record(io, t + tau, F, bottom_dofs, u, t_out, f_out, u_out)
                io += 1
            dt_prev = dt_prev_next
        t += ph_nsteps[p] * dt
    return io


@njit_parallel
def _run_implicit_batch(conn, grads, vol, sI, sJ, mass, flow,
                        ph_nsteps, ph_dt, ph_rec, ph_recoff, ph_cont, ph_coef, ph_free_ptr, ph_free, ph_L, ph_Lidx,
                        ph_vc, ph_gc0, ph_omega, extrap, bottom_dofs,
                        u, v, thD, epD, t_out, f_out, u_out):
    """Batched _run_implicit: axis 0 of mass, ph_coef, ph_L and the state/output
    arrays is the parameter set.  Each set runs on one thread from start to end,
    so results do not depend on the thread count."""
    nb = u.shape[0]
    for b in prange(nb):
        _run_implicit(conn, grads, vol, sI, sJ, mass[b], flow,
                      ph_nsteps, ph_dt, ph_rec, ph_recoff, ph_cont, ph_coef[b], ph_free_ptr, ph_free, ph_L[b], ph_Lidx,
                      ph_vc, ph_gc0, ph_omega, extrap, bottom_dofs,
                      u[b], v[b], thD[b], epD[b], t_out[b], f_out[b], u_out[b])


@njit
def _run_explicit(conn, grads, vol, sI, sJ, mass, flow,
                  ph_nsteps, ph_dt, ph_rec, ph_recoff, ph_cont, ph_coef, ph_free_ptr, ph_free,
                  ph_vc, ph_gc0, ph_omega, bottom_dofs,
                  u, v, thD, epD, t_out, f_out, u_out):
    """Symplectic Euler: v+ = v - dt M^-1 f(u, v, e_D); u+ = u + dt v+; exact e_D update.

    Returns the number of records, or -(step+1) if a non-finite value appears."""
    ne, nen, dim = grads.shape
    ns = sI.shape[0]
    ndof = u.shape[0]
    th = np.empty(ne)
    ep = np.empty((ne, ns))
    rth = np.zeros(ne)
    rep = np.zeros((ne, ns))
    H = np.empty(1 + ns)
    smu = np.empty(ns)
    F = np.empty(ndof)
    vnew = np.empty(ndof)
    cmask = np.empty(ndof, np.bool_)
    _record_initial(conn, grads, vol, sI, sJ, ph_coef[0], u, v, thD, epD, flow, th, ep, rth, rep, F, smu,
                    bottom_dofs, t_out, f_out, u_out)
    t = 0.0
    io = 1
    step = 0
    for p in range(ph_nsteps.shape[0]):
        dt = ph_dt[p]
        coef = ph_coef[p]
        free = ph_free[ph_free_ptr[p]:ph_free_ptr[p + 1]]
        nf = free.shape[0]
        _mask_constrained(cmask, free)
        vc = ph_vc[p]
        gc0 = ph_gc0[p]
        omega = ph_omega[p]
        for n in range(ph_nsteps[p]):
            tau = (n + 1) * dt
            _pass_inst_force(conn, grads, vol, sI, sJ, coef, th, ep, thD, epD, flow, rth, rep, rth, rep,
                             0.0, F, smu)
            _constrained_velocity(u, v, vnew, cmask, vc, gc0, omega, dt, tau)
            for k in range(nf):
                d = free[k]
                vnew[d] = v[d] - dt * F[d] / mass[d]
            _pass_update(conn, grads, sI, sJ, coef, th, ep, thD, epD, flow, vnew, dt, rth, rep, H)
            bad = False
            for k in range(ndof):
                u[k] += dt * vnew[k]
                v[k] = vnew[k]
                if not np.isfinite(u[k]):
                    bad = True
            step += 1
            if bad:
                return -step
            if (n + 1 + ph_recoff[p]) % ph_rec[p] == 0:
                _pass_inst_force(conn, grads, vol, sI, sJ, coef, th, ep, thD, epD, flow, rth, rep, rth, rep,
                                 0.0, F, smu)
                _record(io, t + tau, F, bottom_dofs, u, t_out, f_out, u_out)
                io += 1
        t += ph_nsteps[p] * dt
    return io
