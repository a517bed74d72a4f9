"""The 0-D reference of the large-strain model (docs/models.md section 7), written from the
formulas and independent of rheobatch: the stress-stretch ODE of a homogeneously deformed block
between two frictionless plates, integrated with scipy's Radau at tight tolerances.

Deformation F = diag(l_x, l_y, l_z): y is the push axis, l_z = l_x in 3D (isotropy), l_z = 1 in
plane strain.  Per branch and Lame mode the stress is the generic element (a Voigt spring k and
dashpot k1 in series with a dashpot k2) acting on the neo-Hookean measures
    lambda mode: e = ln J,                  Kirchhoff stress tau = s I
    mu mode:     e_i = (1 - l_i^-2) / 2,    tau_ii = 2 l_i^2 s_i          (F s F^T)
    s = kap (e - x) + eta de/dt,  dx/dt = alpha (e - x) + beta de/dt      (k2 finite)
    s = k e + k1 de/dt                                                    (k2 = inf)
Push: l_y = 1 - V t / H prescribed, tau_xx = 0; keep: l_y held; release: tau_yy = 0 too.  The
nominal (first Piola-Kirchhoff) stress on the plate is P_yy = tau_yy / l_y.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

KIND_MODULI = {  # (k, k1, k2) of each branch kind from its parameters
    "three-element": lambda p: (p["E"], p["c1"], p["c2"]),
    "spring": lambda p: (p["E"], 0.0, math.inf),
    "dashpot": lambda p: (0.0, p["c"], math.inf),
    "voigt": lambda p: (p["E"], p["c"], math.inf),
    "maxwell": lambda p: (p["E"], 0.0, p["c"]),
}


def _modes(kind: str, params: dict, nu: float):
    """[(k, k1, k2) lambda mode, (k, k1, k2) mu mode] by Eq. 1 of the paper."""
    ks = KIND_MODULI[kind](params)
    lam = [x * nu / ((1 + nu) * (1 - 2 * nu)) if math.isfinite(x) else math.inf for x in ks]
    mu = [x / (2 * (1 + nu)) if math.isfinite(x) else math.inf for x in ks]
    return [tuple(lam), tuple(mu)]


class Mode:
    """One Lame mode of one branch: s = kap (e - x) + eta de/dt (with state) or k e + k1 de/dt."""

    def __init__(self, k, k1, k2):
        self.state = math.isfinite(k2)
        if self.state:
            s = k1 + k2
            self.kap, self.eta, self.alpha, self.beta = k * k2 / s, k1 * k2 / s, k / s, k1 / s
        else:
            self.kap, self.eta, self.alpha, self.beta = k, k1, 0.0, 0.0


class Body:
    """Parallel branches [(kind, params, nu)] of a homogeneous block; dim 3 or 2 (plane strain)."""

    def __init__(self, branches, dim: int = 3):
        self.dim = dim
        self.modes = [[Mode(*m) for m in _modes(kind, p, nu)] for kind, p, nu in branches]
        self.n_state = sum(1 for lam, _ in self.modes if lam.state)  # lam and mu share k2
        self.viscous = sum(lam.eta + mu.eta for lam, mu in self.modes) > 0

    def stretches(self, lx, ly):
        return np.array([lx, ly, lx if self.dim == 3 else 1.0])

    def tau(self, st, ldot, xs):
        """Kirchhoff stress (tau_xx, tau_yy, tau_zz) for stretches st, their rates and the states
        xs = [(x_lambda, x_mu (3,))] of the branches with one."""
        J = st.prod()
        el, elr = math.log(J), float(np.sum(ldot / st))
        em, emr = 0.5 * (1 - st**-2), ldot * st**-3
        out = np.zeros(3)
        i = 0
        for lam, mu in self.modes:
            if lam.state:
                xl, xm = xs[i]
                i += 1
                sl = lam.kap * (el - xl) + lam.eta * elr
                sm = mu.kap * (em - xm) + mu.eta * emr
            else:
                sl = lam.kap * el + lam.eta * elr
                sm = mu.kap * em + mu.eta * emr
            out += sl + 2 * st**2 * sm
        return out

    def state_rates(self, st, ldot, xs):
        el, elr = math.log(st.prod()), float(np.sum(ldot / st))
        em, emr = 0.5 * (1 - st**-2), ldot * st**-3
        out = []
        i = 0
        for lam, mu in self.modes:
            if lam.state:
                xl, xm = xs[i]
                i += 1
                out.append((lam.alpha * (el - xl) + lam.beta * elr, mu.alpha * (em - xm) + mu.beta * emr))
        return out


def history(branches, strain: float, t_push: float, t_keep: float, t_release: float, times, dim: int = 3,
            rtol: float = 1e-12, atol: float = 1e-14):
    """Nominal plate stress P_yy(t) [Pa] (negative in compression) at `times` [s] for a push to
    nominal strain `strain` (depth / height) at constant speed, then hold, then release (t_release
    = 0: none).  Returns (P_yy, l_x, l_y)."""
    body = Body(branches, dim)
    rate = -strain / t_push  # dl_y/dt during the push
    ends = [t_push, t_push + t_keep, t_push + t_keep + t_release]

    def unpack(y):
        xs = [(y[2 + 4 * i], y[3 + 4 * i:6 + 4 * i]) for i in range(body.n_state)]
        return y[0], y[1], xs

    def rates(t, y, phase):
        lx, ly, xs = unpack(y)
        st = body.stretches(lx, ly)
        free_y = phase == 2
        if body.viscous:
            # tau is affine in the stretch rates: solve the traction-free conditions for them
            def tau_of(dlx, dly):
                return body.tau(st, body.stretches(dlx, dly) * np.array([1, 1, 1 if dim == 3 else 0]), xs)
            ly_dot = 0.0 if phase == 1 else rate
            if not free_y:
                t0, t1 = tau_of(0.0, ly_dot)[0], tau_of(1.0, ly_dot)[0]
                lx_dot = -t0 / (t1 - t0)
            else:
                base = tau_of(0.0, 0.0)[:2]
                A = np.column_stack([tau_of(1.0, 0.0)[:2] - base, tau_of(0.0, 1.0)[:2] - base])
                lx_dot, ly_dot = np.linalg.solve(A, -base)
        else:
            # no instantaneous viscosity: the stretches follow from the states algebraically, and
            # the states' rates need no stretch rate (beta = 0 without a Voigt dashpot)
            yy = _project(body, y, phase, t)
            lx, ly = yy[0], yy[1]
            st = body.stretches(lx, ly)
            lx_dot, ly_dot = 0.0, (0.0 if phase == 1 else rate) if not free_y else 0.0
            dx = body.state_rates(st, np.zeros(3), xs)
            out = np.zeros_like(y)
            out[1] = ly_dot
            for i, (a, b) in enumerate(dx):
                out[2 + 4 * i] = a
                out[3 + 4 * i:6 + 4 * i] = b
            return out
        ldot = body.stretches(lx_dot, ly_dot) * np.array([1, 1, 1 if dim == 3 else 0])
        dx = body.state_rates(st, ldot, xs)
        out = np.zeros_like(y)
        out[0], out[1] = lx_dot, ly_dot
        for i, (a, b) in enumerate(dx):
            out[2 + 4 * i] = a
            out[3 + 4 * i:6 + 4 * i] = b
        return out

    times = np.asarray(times, float)
    y = np.zeros(2 + 4 * body.n_state)
    y[0] = y[1] = 1.0
    P, LX, LY = np.zeros(len(times)), np.zeros(len(times)), np.zeros(len(times))
    t0 = 0.0
    for phase, t1 in enumerate(ends):
        if t1 <= t0 + 1e-15 and phase > 0:
            continue
        sel = (times > t0 - 1e-12) & (times <= t1 + 1e-12)
        if phase > 0:
            sel &= times > t0 + 1e-12
        ts = np.clip(times[sel], t0, t1)
        if not body.viscous:
            y = _project(body, y, phase, t0)
        sol = solve_ivp(rates, (t0, t1), y, method="Radau", rtol=rtol, atol=atol, t_eval=ts, args=(phase,),
                        dense_output=False)
        if not sol.success:  # pragma: no cover
            raise RuntimeError(sol.message)
        for j, t in enumerate(sol.t):
            yy = sol.y[:, j]
            if not body.viscous:
                yy = _project(body, yy, phase, t)
            k = np.flatnonzero(sel)[j]
            P[k], LX[k], LY[k] = _plate_stress(body, rates, t, yy, phase, unpack), yy[0], yy[1]
        y = sol.y[:, -1]
        t0 = t1
    return P, LX, LY


def _plate_stress(body, rates, t, y, phase, unpack):
    lx, ly, xs = unpack(y)
    d = rates(t, y, phase)
    st = body.stretches(lx, ly)
    ldot = body.stretches(d[0], d[1]) * np.array([1, 1, 1 if body.dim == 3 else 0])
    return body.tau(st, ldot, xs)[1] / ly


def _project(body, y, phase, t):
    """The stretches that make the free faces traction-free for the states in y (bodies without
    instantaneous viscosity, whose stress has no rate term)."""
    y = y.copy()
    ly = y[1]
    xs = [(y[2 + 4 * i], y[3 + 4 * i:6 + 4 * i]) for i in range(body.n_state)]
    zero = np.zeros(3)
    if phase != 2:
        f = lambda lx: body.tau(body.stretches(lx, ly), zero, xs)[0]  # noqa: E731
        y[0] = brentq(f, 0.2, 5.0, xtol=1e-15, rtol=1e-15)
    else:
        g = lambda v: body.tau(body.stretches(v[0], v[1]), zero, xs)[:2]  # noqa: E731
        y[0], y[1] = _newton2(g, y[:2])
    return y


def _newton2(g, x):
    """Newton on two unknowns with a central-difference Jacobian, to round-off."""
    x = np.array(x, float)
    for _ in range(50):
        r = g(x)
        J = np.empty((2, 2))
        for j in range(2):
            h = 1e-7 * max(1.0, abs(x[j]))
            xp, xm = x.copy(), x.copy()
            xp[j] += h
            xm[j] -= h
            J[:, j] = (g(xp) - g(xm)) / (2 * h)
        dx = np.linalg.solve(J, -r)
        x += dx
        if np.max(np.abs(dx)) < 1e-15:
            break
    return x


# ---------------------------------------------------------------- the discrete 0-D step
def discrete_history(branches, strain: float, phases, dt: float, balance: str, dim: int = 3,
                     extrapolate: bool = True):
    """The large-strain solver's time scheme on the same homogeneous block, written out per step
    (the FE solution of a homogeneous problem must be this to round-off).  phases: (t_push,
    t_keep, t_release) [s], each a whole number of steps dt [s]; balance "mean" (impulse balance,
    mean mode stress pushed forward by the midpoint stretch) or "end".  Returns (times, P_yy)."""
    from rheobatch.models.exact import step_coefficients
    body = Body(branches, dim)
    kinds = [[(m.kap, m.eta) for m in modes] for modes in body.modes]
    raw = [_modes(kind, p, nu) for kind, p, nu in branches]
    lx = ly = 1.0
    nb = len(raw)
    has = [body.modes[b][0].state for b in range(nb)]
    xl, xm = np.zeros(nb), np.zeros((nb, 3))
    mask = np.array([1.0, 1.0, 1.0 if dim == 3 else 0.0])

    def meas(lx_, ly_):
        st = body.stretches(lx_, ly_)
        return st, math.log(st.prod()), 0.5 * (1 - st**-2) * mask

    st, el, em = meas(lx, ly)
    rl = rl_p = 0.0
    rm, rm_p = np.zeros(3), np.zeros(3)
    ts, P = [0.0], [0.0]
    t = 0.0
    dt_prev = 1.0
    for ip, T in enumerate(phases):
        if T <= 0:
            continue
        n_steps = int(round(T / dt))
        C = [[step_coefficients(*(np.array([x]) for x in raw[b][m]), np.array([dt]), balance=balance)[:, 0]
              for m in (0, 1)] for b in range(nb)]
        rate = -strain / phases[0] if ip == 0 else 0.0
        for n in range(n_steps):
            def tau_step(lxn, lyn):
                ln, eln, emn = meas(lxn, lyn)
                rln, rmn = (eln - el) / dt, (emn - em) / dt
                lp = 0.5 * (ln + st) if balance == "mean" else ln
                out = np.zeros(3)
                for b in range(nb):
                    cl, cm = C[b]
                    zl = el - xl[b] if has[b] else el
                    zm = em - xm[b] if has[b] else em
                    out += cl[0] * zl + cl[1] * rln + 2 * lp**2 * (cm[0] * zm + cm[1] * rmn)
                return out
            if ip < 2:
                lyn = ly + rate * dt
                lxn = _newton1(lambda x: tau_step(x, lyn)[0], lx)
            else:
                lxn, lyn = _newton2(lambda v: tau_step(v[0], v[1])[:2], [lx, ly])
            ln, eln, emn = meas(lxn, lyn)
            rl_p, rm_p = rl, rm
            rl, rm = (eln - el) / dt, (emn - em) / dt
            for b in range(nb):
                if has[b]:
                    cl, cm = C[b]
                    xl[b] += cl[2] * (el - xl[b]) + cl[3] * rl
                    xm[b] += cm[2] * (em - xm[b]) + cm[3] * rm
            lx, ly, st, el, em = lxn, lyn, ln, eln, emn
            t += dt
            w = dt / (dt + dt_prev) if (extrapolate and n > 0) else 0.0
            dt_prev = dt
            tau = np.zeros(3)
            for b in range(nb):
                (kl, hl), (km, hm) = kinds[b]
                zl = el - xl[b] if has[b] else el
                zm = em - xm[b] if has[b] else em
                tau += kl * zl + hl * (rl + w * (rl - rl_p)) + 2 * st**2 * (km * zm + hm * (rm + w * (rm - rm_p)))
            ts.append(t)
            P.append(tau[1] / ly)
    return np.array(ts), np.array(P)


def _newton1(g, x):
    for _ in range(50):
        h = 1e-7
        d = (g(x + h) - g(x - h)) / (2 * h)
        dx = -g(x) / d
        x += dx
        if abs(dx) < 1e-15:
            break
    return x
