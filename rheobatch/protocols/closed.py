"""Closed forms of a uniform quasi-static body under a Table (model notes sections 5 and 8).

A uniform body whose branches share one Poisson ratio deforms in the elastic pattern phi of a
unit plate displacement, scaled by w(t); its nodal forces are sigma(t) K1 phi, where sigma is
the stress of the 1D parallel model driven by w (solvers.closed_form).  In terms of the gap
g_b = w - s_b of each branch with a series dashpot (s_b its dashpot strain):

  g_b' = (1 - beta_b) w' - alpha_b g_b,   sigma = K w + sum_b kap_b g_b + H w'
  (K: the springs of branches without a series dashpot; H: every branch's instantaneous
  viscosity, eta_b and the k1 of those branches)

Displacement pieces (w linear at speed v): g_b = g_b0 e^(-alpha tau) + v (1 - beta) (1 - e^(-alpha tau))
/ alpha, exact: the superposition of the pieces' ramps.  Force pieces (sigma = F(t) / Kp, Kp
the plate force of the pattern at unit modulus): a linear ODE in (w, g) with a linear forcing,
solved exactly through the eigenvectors of its matrix (phi-functions, so a body that flows
without limit, a zero eigenvalue, is exact too); a body with no instantaneous viscosity (H = 0)
follows a force step at once by its instantaneous springs.

A unilateral plate: in a displacement piece the plate lifts off where sigma would fall below
zero (the body recovers slower than the plate retracts); the body then recovers free (the
force piece at F = 0) until the plate's path meets its surface again, w = d(t), and follows the
path from there.  The switching times are found by bracketing on a grid of EVENT_GRID points
per piece and Brent's method to 1e-12 of the piece.  Values at a piece end are its left limit.
"""
from __future__ import annotations

import math

import numpy as np

EVENT_GRID = 256
TENSION_TOL = 1e-9  # of the stress scale: a relaxed body at sigma -> 0+ has not pulled on the plate


class Body:
    """The 1D parallel model of a uniform body's branches [(k, k1, k2)] (Young-type moduli)."""

    def __init__(self, branches):
        kap, eta, alpha, beta = [], [], [], []
        self.K = self.H = 0.0
        for k, k1, k2 in branches:
            if math.isfinite(k2):
                s = k1 + k2
                kap.append(k * k2 / s)
                eta.append(k1 * k2 / s)
                alpha.append(k / s)
                beta.append(k1 / s)
            else:
                self.K += k
                self.H += k1
        self.kap, self.eta, self.alpha, self.beta = (np.array(a, float) for a in (kap, eta, alpha, beta))
        self.H += float(self.eta.sum())
        self.K_inst = self.K + float(self.kap.sum())  # the instantaneous spring (what follows a force step)
        self.n = len(self.kap)
        self._eig = None

    def stress(self, w, g, v):
        """sigma of states (w, g) moving at rate v (broadcast over leading axes of g)."""
        return self.K * w + g @ self.kap + self.H * v

    # ------------------------------------------------------------ displacement control
    def gaps(self, g0, v, tau):
        """g (len(tau), n) after tau of a displacement piece at speed v from g0."""
        tau = np.asarray(tau, float)[:, None]
        x = self.alpha[None, :] * tau
        with np.errstate(over="ignore", under="ignore"):
            decay = np.exp(-x)
        return g0[None, :] * decay + v * (1 - self.beta)[None, :] * tau * _phi1(-x)

    # ------------------------------------------------------------ force control
    def matrix(self):
        """(A, c): x' = A x + c p for x = (w, g); p = sigma (H > 0) or sigma' (H = 0)."""
        n = self.n
        A = np.zeros((n + 1, n + 1))
        c = np.zeros(n + 1)
        if self.H > 0:
            A[0, 0] = -self.K / self.H
            A[0, 1:] = -self.kap / self.H
            A[1:, :] = (1 - self.beta)[:, None] * A[0][None, :]
            A[1:, 1:] -= np.diag(self.alpha)
            c[0] = 1 / self.H
            c[1:] = (1 - self.beta) / self.H
        else:
            ka = self.kap * self.alpha / self.K_inst
            A[0, 1:] = ka
            A[1:, 1:] = -np.diag(self.alpha) + ka[None, :]
            c[:] = 1 / self.K_inst
        return A, c

    def propagate(self, x0, p0, p1, tau):
        """x(tau) of x' = A x + c (p0 + p1 tau) from x0 (exact)."""
        if self._eig is None:
            A, c = self.matrix()
            lam, V = np.linalg.eig(A)
            ok = np.linalg.cond(V) < 1e8
            self._eig = (A, c, lam, V, np.linalg.solve(V, c.astype(complex)) if ok else None, ok)
        A, c, lam, V, q, ok = self._eig
        tau = np.asarray(tau, float)
        if not ok:
            return _propagate_expm(A, c, x0, p0, p1, tau)
        y0 = np.linalg.solve(V, x0.astype(complex))
        z = np.outer(tau, lam)
        with np.errstate(over="ignore", under="ignore", invalid="ignore"):
            y = np.exp(z) * y0[None, :] + q[None, :] * (p0 * tau[:, None] * _phi1(z) +
                                                       p1 * tau[:, None] ** 2 * _phi2(z))
        return np.real(y @ V.T)


def _phi1(z):
    """(e^z - 1) / z, 1 at z = 0 (real or complex arrays)."""
    z = np.asarray(z)
    small = np.abs(z) < 1e-5
    zs = np.where(small, 1.0, z)
    with np.errstate(over="ignore", under="ignore", invalid="ignore"):
        big = np.expm1(zs) / zs if not np.iscomplexobj(z) else (np.exp(zs) - 1) / zs
    return np.where(small, 1 + z / 2 + z * z / 6, big)


def _phi2(z):
    """(e^z - 1 - z) / z^2, 1/2 at z = 0."""
    z = np.asarray(z)
    small = np.abs(z) < 1e-3
    zs = np.where(small, 1.0, z)
    with np.errstate(over="ignore", under="ignore", invalid="ignore"):
        big = ((np.expm1(zs) if not np.iscomplexobj(z) else np.exp(zs) - 1) - zs) / (zs * zs)
    return np.where(small, 0.5 + z / 6 + z * z / 24 + z ** 3 / 120, big)


def _propagate_expm(A, c, x0, p0, p1, tau):
    """The same through the matrix exponential of the augmented system (ill-conditioned
    eigenvectors)."""
    from scipy.linalg import expm
    n = len(x0)
    M = np.zeros((n + 2, n + 2))
    M[:n, :n] = A
    M[:n, n] = c
    M[n, n + 1] = 1.0
    z0 = np.concatenate([x0, [p0, p1]])
    return np.array([(expm(M * t) @ z0)[:n] for t in tau])


# ------------------------------------------------------------------ a Table's history
def history(body: Body, tab, times: np.ndarray, Kp: float) -> tuple[np.ndarray, np.ndarray, list]:
    """(sigma(times), w(times), events): the stress amplitude [Pa], the plate-displacement
    amplitude [m] and the contact events [(time, "lift-off" | "contact")] of the Table."""
    times = np.asarray(times, float)
    sigma = np.zeros(len(times))
    w_out = np.zeros(len(times))
    state = _State(body)
    unilateral = tab.contact == "unilateral"
    for k in range(tab.n):
        t1 = float(tab.t[k + 1])
        while state.t < t1 * (1 - 1e-14) - 1e-300:
            if tab.control[k] == "F":
                f0 = (tab.start[k] + tab.rate(k) * (state.t - tab.t[k])) / Kp
                state.force(f0, tab.rate(k) / Kp, t1, times, sigma, w_out)
            elif state.lifted:
                state.free(tab, k, t1, times, sigma, w_out)
            else:
                state.follow(tab, k, t1, times, sigma, w_out, unilateral)
    sigma[times <= 0] = 0.0
    w_out[times <= 0] = 0.0
    return sigma, w_out, state.events


class _State:
    """The 1D body between pieces: time, w, the gaps, contact."""

    def __init__(self, body: Body):
        self.body = body
        self.t = 0.0
        self.w = 0.0
        self.g = np.zeros(body.n)
        self.lifted = False
        self.events: list = []
        self.scale = 0.0  # the largest |sigma| so far: what "tension" is measured against

    def _out(self, times, t1):
        return np.flatnonzero((times > self.t) & (times <= t1))

    def follow(self, tab, k, t1, times, sigma, w_out, unilateral):
        """Displacement control from self.t to t1 (or to a lift-off)."""
        b = self.body
        v = tab.rate(k)
        w0 = float(tab.value_at(self.t, k))
        g0 = self.g

        def sig(tau):
            tau = np.atleast_1d(tau)
            return b.stress(w0 + v * tau, b.gaps(g0, v, tau), v)

        end = t1 - self.t
        if unilateral:
            grid = np.linspace(0.0, end, EVENT_GRID + 1)
            s = sig(grid)
            s[0] = b.stress(w0, g0, v)  # the right limit at the start: the new speed
            self.scale = max(self.scale, float(np.max(np.abs(s))), b.K_inst * abs(w0))
            tol = TENSION_TOL * self.scale
            neg = np.flatnonzero(s < -tol)
            if len(neg):
                j = int(neg[0])
                tl = 0.0 if j == 0 else _root(lambda x: float(sig(x)[0]), grid[j - 1], grid[j])
                end = tl
        idx = self._out(times, self.t + end)
        tau = times[idx] - self.t
        g = b.gaps(g0, v, tau)
        sigma[idx] = b.stress(w0 + v * tau, g, v)
        w_out[idx] = w0 + v * tau
        self.g = b.gaps(g0, v, [end])[0]
        self.w = w0 + v * end
        if end < t1 - self.t:
            self.events.append((self.t + end, "lift-off"))
            self.lifted = True
            self.t = self.t + end
        else:
            self.t = t1

    def force(self, f0, f1, t1, times, sigma, w_out):
        """Force control (sigma = f0 + f1 tau) from self.t to t1."""
        b = self.body
        x0 = np.concatenate([[self.w], self.g])
        if b.H > 0:
            p0, p1 = f0, f1
        else:  # springs take a force step at once
            jump = (f0 - b.stress(self.w, self.g, 0.0)) / b.K_inst
            x0 = x0 + jump
            p0, p1 = f1, 0.0
        idx = self._out(times, t1)
        tau = times[idx] - self.t
        x = b.propagate(x0, p0, p1, tau)
        sigma[idx] = f0 + f1 * tau
        w_out[idx] = x[:, 0]
        xe = b.propagate(x0, p0, p1, [t1 - self.t])[0]
        self.w, self.g = float(xe[0]), xe[1:]
        self.t = t1
        self.lifted = False  # a plate that presses with a force is on the body

    def free(self, tab, k, t1, times, sigma, w_out):
        """Lifted off: the body recovers at zero force until the plate meets it (d = w)."""
        b = self.body
        x0 = np.concatenate([[self.w], self.g])
        p0 = 0.0  # sigma = 0 (H > 0) or sigma' = 0 (H = 0)

        def gap(tau):  # plate path minus body surface: >= 0 is contact again
            tau = np.atleast_1d(np.asarray(tau, float))
            return tab.value_at(self.t + tau, k) - b.propagate(x0, p0, 0.0, tau)[:, 0]

        end = t1 - self.t
        grid = np.linspace(0.0, end, EVENT_GRID + 1)[1:]
        h = gap(grid)
        scale = max(abs(self.w), 1e-300)
        hit = np.flatnonzero(h >= -1e-12 * scale)
        touched = False
        if len(hit):
            j = int(hit[0])
            lo = grid[j - 1] if j > 0 else 0.0
            end = grid[j] if j == 0 or h[j] == 0 else _root(lambda x: float(gap(x)[0]), lo, grid[j])
            touched = end < t1 - self.t or h[-1] >= 0
        idx = self._out(times, self.t + end)
        tau = times[idx] - self.t
        x = b.propagate(x0, p0, 0.0, tau)
        sigma[idx] = 0.0
        w_out[idx] = x[:, 0]
        xe = b.propagate(x0, p0, 0.0, [end])[0]
        self.w, self.g = float(xe[0]), xe[1:]
        self.t = self.t + end if end < t1 - self.t else t1
        if touched:
            self.events.append((self.t, "contact"))
            self.lifted = False


def _root(f, a, b):
    from scipy.optimize import brentq
    fa, fb = f(a), f(b)
    if fa == 0:
        return a
    if fa * fb > 0:  # pragma: no cover - the grid bracketed it
        return b
    return brentq(f, a, b, xtol=1e-12 * max(b, 1e-300), rtol=1e-14)


def plate_stiffness(K1phi: np.ndarray, plan) -> float:
    """Kp: the total plate force [N] of the unit pattern at unit modulus (compression > 0)."""
    b = plan.scene.boundary
    return float(b.direction * K1phi[plan.plate_dofs].sum())
