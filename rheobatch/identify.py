"""The paper's estimator (section 3): Eq. 9 -> Eq. 8 -> Eq. 14, with standard errors.

Data: bottom-node normal forces F_i(t) [N] over push and keep, final displacements of
all nodes [m], the mesh (J_lambda, J_mu) and t_p, t_k [s].

1. Eq. 9 on the keep window [t2, t_keep_end]: F_i(t) = A_i exp(-alpha (t - t2)).
   Nonlinear least squares on F itself (not on log F), all nodes jointly with one alpha.
2. Eq. 8 on the push window [t1, t_p] with alpha fixed:
   F_i(t) = P_i e + (lambda2 a_i + mu2 b_i)(1 - e), e = exp(-alpha (t - t1)),
   a = (J_lambda u_final)_bottom,y / t_p, b = (J_mu u_final)_bottom,y / t_p.
   Linear least squares for P_i, lambda2, mu2.
3. Eq. 14: F_p,i(t_p) = r F_k,i(t_p) over nodes, with F_p from step 2 at t_p and F_k from
   step 1 extrapolated back to t_p; r = (lambda1 + lambda2) / lambda2.
Back to the paper's parameters: gamma = lambda2 / (2 (lambda2 + mu2)), c2 = 2 mu2 (1 + gamma),
c1 = (r - 1) c2, E = alpha (c1 + c2).

Weights: "relative" (default) weights each residual by 1 / |model force|, the right choice
for a sensor whose error is a fixed fraction of its reading; "uniform" weights all residuals
equally (absolute sensor error).  Weights come from a first unweighted fit, never from the
noisy data themselves.

Standard errors: the whole estimator is linearised in the force data (each stage's
normal equations differentiated, stages chained by the delta method) and the force noise
variance is estimated from the weighted residuals of both fits, pooled.  They cover force
noise only; displacement noise enters through a and b and is not included.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .errors import InputError

PARAMS = ("E", "c1", "c2", "gamma")
MIN_RELAXATION = 0.01  # alpha * window length: the keep force must fall by >= 1 % to be fitted


@dataclass(frozen=True)
class Settings:
    """Fit windows [s] and weighting.  None means the documented default:
    t1 = first sample after 0; t2 = first sample after t_p; keep_end = last keep sample
    where the total force is still >= keep_fraction of its value at t2."""

    t1: float | None = None
    t2: float | None = None
    keep_end: float | None = None
    keep_fraction: float = 0.05
    weights: str = "relative"
    min_samples: int = 4

    def __post_init__(self):
        if self.weights not in ("relative", "uniform"):
            raise InputError("weights", f"must be 'relative' or 'uniform' (got {self.weights!r})")
        if not (0 < self.keep_fraction < 1):
            raise InputError("keep_fraction", f"must be in (0, 1) (got {self.keep_fraction!r})")


@dataclass
class Estimate:
    values: dict  # E [Pa], c1 [Pa*s], c2 [Pa*s], gamma [-], alpha [1/s], lambda2, mu2 [Pa*s], r [-]
    stderr: dict
    diagnostics: dict = field(default_factory=dict)

    def errors_pct(self, truth: dict) -> dict:
        return {k: 100.0 * (self.values[k] - truth[k]) / truth[k] for k in PARAMS if k in truth}

    def as_row(self) -> dict:
        row = {f"{k}_hat": v for k, v in self.values.items()}
        row.update({f"{k}_se": v for k, v in self.stderr.items()})
        row.update({f"diag_{k}": v for k, v in self.diagnostics.items() if np.isscalar(v)})
        return row


def geometry_vectors(mesh, u_final: np.ndarray, t_push: float, nodes: np.ndarray):
    """a, b of Eq. 8 at the given bottom nodes: (J u_final)_y / t_p for each Lame operator."""
    u = np.ascontiguousarray(u_final, float).ravel()
    dof = nodes * mesh.dim + 1
    return (mesh.J_lambda @ u)[dof] / t_push, (mesh.J_mu @ u)[dof] / t_push


def _window(times, lo, hi, name, min_samples):
    sel = np.flatnonzero((times >= lo - 1e-12 * max(1.0, abs(lo))) & (times <= hi + 1e-12 * max(1.0, abs(hi))))
    if len(sel) < min_samples:
        raise InputError(name, f"needs >= {min_samples} samples in [{lo:g}, {hi:g}] s (got {len(sel)})")
    return sel


def check_data(times: np.ndarray, fy: np.ndarray, t_push: float, t_keep: float):
    times = np.asarray(times, float)
    fy = np.asarray(fy, float)
    if times.ndim != 1 or fy.shape[0] != times.shape[0]:
        raise InputError("forces", "need one force row per sample time")
    if not np.all(np.isfinite(fy)):
        raise InputError("forces:fy", "contains NaN or infinite values")
    if np.any(np.diff(times) <= 0):
        raise InputError("forces:t", "must be strictly increasing (no duplicated or unordered times)")
    if t_keep <= 0:
        raise InputError("protocol.t_keep", "the estimator needs a keep phase (t_k > 0)")
    if not (times[0] < t_push < times[-1]):
        raise InputError("protocol.t_push", f"t_p = {t_push:g} s lies outside the data [{times[0]:g}, {times[-1]:g}] s")
    return times, fy


def identify(times, fy, u_final, mesh, t_push: float, t_keep: float, settings: Settings | None = None,
             nodes: np.ndarray | None = None) -> Estimate:
    """Identify E, c1, c2 and Poisson ratio.  fy: (nt, nb) normal forces at `nodes`
    (default: the mesh's bottom nodes), > 0 in compression."""
    st = settings or Settings()
    times, fy = check_data(times, fy, t_push, t_keep)
    nodes = mesh.bottom_nodes if nodes is None else np.asarray(nodes)
    # nodes that carry no force (none on the paper mesh) would add empty rows
    keep_nodes = np.max(np.abs(fy), axis=0) > 1e-9 * np.max(np.abs(fy))
    fy, nodes = fy[:, keep_nodes], nodes[keep_nodes]
    a, b = geometry_vectors(mesh, u_final, t_push, nodes)

    t_end_keep = t_push + t_keep
    t2 = st.t2 if st.t2 is not None else _first_after(times, t_push)
    if not (t_push <= t2 < t_end_keep):
        raise InputError("t2", f"must lie in the keep phase [{t_push:g}, {t_end_keep:g}) s (got {t2:g})")
    if st.keep_end is not None:
        keep_end = st.keep_end
    else:
        tot = np.abs(fy.sum(axis=1))
        i2 = int(np.searchsorted(times, t2 - 1e-12 * max(1.0, t2)))
        i = i2
        while (i + 1 < len(times) and times[i + 1] <= t_end_keep * (1 + 1e-12)
               and tot[i + 1] >= st.keep_fraction * tot[i2]):
            i += 1
        keep_end = float(times[i])
    W1 = _window(times, t2, keep_end, "keep window", st.min_samples)
    t1 = st.t1 if st.t1 is not None else _first_after(times, 0.0)
    if not (0 <= t1 < t_push):
        raise InputError("t1", f"must lie in the push phase [0, {t_push:g}) s (got {t1:g})")
    W2 = _window(times, t1, t_push, "push window", st.min_samples)

    # ---- stage 1: Eq. 9
    y1 = fy[W1]
    tau1 = times[W1] - t2
    alpha, A, w1 = _fit_keep(tau1, y1, st.weights)
    if not (np.isfinite(alpha) and alpha * tau1[-1] >= MIN_RELAXATION):
        raise InputError("forces", f"do not relax during keep (fitted alpha = {alpha:.3g} 1/s, a drop of "
                         f"{100 * -math.expm1(-alpha * tau1[-1]):.2g} % over the window; need >= 1 %)")
    # ---- stage 2: Eq. 8
    y2 = fy[W2]
    tau2 = times[W2] - t1
    theta2, H2, w2 = _fit_push(alpha, tau2, y2, a, b, st.weights)
    lam2, mu2 = theta2[-2], theta2[-1]
    # ---- stage 3: Eq. 14
    r = _ratio(alpha, A, theta2, a, b, t_push, t1, t2)
    vals = _to_params(alpha, lam2, mu2, r)
    if not all(np.isfinite(v) for v in vals.values()):
        raise InputError("forces", "the fits gave non-finite parameters (data too noisy or windows wrong)")

    # ---- uncertainty: linearise everything in the force data
    res1 = (y1 - A[None, :] * np.exp(-alpha * tau1)[:, None]).ravel()
    res2 = (y2 - _push_model(alpha, tau2, theta2, a, b)).ravel()
    w1, w2 = w1.ravel(), w2.ravel()
    n1, n2 = res1.size, res2.size
    p1, p2 = 1 + len(A), len(theta2)
    s2 = (np.sum(w1 * res1**2) + np.sum(w2 * res2**2)) / max(1, n1 + n2 - p1 - p2)
    cov = _covariance(alpha, A, theta2, tau1, tau2, res2, a, b, w1, w2, H2, s2, t_push, t1, t2, r)
    se_all = np.sqrt(np.maximum(np.diag(cov), 0.0))
    names = ("alpha", "lambda2", "mu2", "r") + PARAMS
    stderr = dict(zip(names, se_all))
    ab = np.stack([a, b], axis=1)
    ab = ab / np.linalg.norm(ab, axis=0)
    peak = float(np.max(np.abs(fy)))
    diag = dict(rms_keep=float(np.sqrt(np.mean(res1**2)) / peak), rms_push=float(np.sqrt(np.mean(res2**2)) / peak),
                noise_rel=float(math.sqrt(s2)) if st.weights == "relative" else float(math.sqrt(s2)) / peak,
                cond_split=float(np.linalg.cond(ab)), n_keep=int(len(W1)), n_push=int(len(W2)),
                n_nodes=int(len(nodes)), t1=float(t1), t2=float(t2), keep_end=float(keep_end),
                weights=st.weights)
    values = dict(alpha=alpha, lambda2=lam2, mu2=mu2, r=r, **vals)
    return Estimate(values=values, stderr=stderr, diagnostics=diag)


def _first_after(times, t):
    i = np.searchsorted(times, t, side="right")
    if i >= len(times):
        raise InputError("forces:t", f"no samples after t = {t:g} s")
    return float(times[i])


def _to_params(alpha, lam2, mu2, r):
    gamma = lam2 / (2 * (lam2 + mu2))
    c2 = 2 * mu2 * (1 + gamma)
    c1 = (r - 1) * c2
    return dict(E=alpha * (c1 + c2), c1=c1, c2=c2, gamma=gamma)


def _fit_keep(tau, y, weights, iters=30):
    """Gauss-Newton for F_i = A_i exp(-alpha tau) (one alpha, one A per node)."""
    tot = y.sum(axis=1)
    pos = tot > 0
    if pos.sum() >= 2:
        alpha = -np.polyfit(tau[pos], np.log(tot[pos]), 1)[0]
    else:
        alpha = 1.0 / max(tau[-1], 1e-300)
    if not np.isfinite(alpha) or alpha <= 0:
        alpha = 1.0 / max(tau[-1], 1e-300)
    w = np.ones(y.size)
    for stage in range(2 if weights == "relative" else 1):
        for _ in range(iters):
            e = np.exp(-alpha * tau)
            wm = w.reshape(y.shape)
            A = (wm * y * e[:, None]).sum(0) / (wm * (e**2)[:, None]).sum(0)
            res = y - A[None, :] * e[:, None]
            # variable projection: one-dimensional Gauss-Newton in alpha with A eliminated
            dmodel = -(tau * e)[:, None] * A[None, :]
            # derivative of the projected model includes dA/dalpha
            de = -tau * e
            dA = ((wm * y * de[:, None]).sum(0) - 2 * A * (wm * (e * de)[:, None]).sum(0)) / (wm * (e**2)[:, None]).sum(0)
            dmodel = dmodel + dA[None, :] * e[:, None]
            step = (wm * dmodel * res).sum() / (wm * dmodel**2).sum()
            alpha_new = alpha + step
            if alpha_new <= 0:
                alpha_new = alpha / 2
            if abs(alpha_new - alpha) <= 1e-14 * abs(alpha):
                alpha = alpha_new
                break
            alpha = alpha_new
        e = np.exp(-alpha * tau)
        A = (wm * y * e[:, None]).sum(0) / (wm * (e**2)[:, None]).sum(0)
        if weights == "relative":
            model = A[None, :] * e[:, None]
            w = 1.0 / np.maximum(np.abs(model), 1e-300 + 1e-12 * np.abs(model).max()).ravel() ** 2
    return float(alpha), A, w


def _push_normal(alpha, tau, y, a, b, w):
    """Normal equations of the Eq. 8 fit, built from its arrow structure (one P per node,
    two shared columns) instead of the (nt nb) x (nb + 2) design matrix."""
    nb = len(a)
    e = np.exp(-alpha * tau)[:, None]
    g = 1 - e
    H = np.zeros((nb + 2, nb + 2))
    H[np.arange(nb), np.arange(nb)] = (w * e * e).sum(0)
    weg = (w * e * g).sum(0)
    H[:nb, nb], H[:nb, nb + 1] = a * weg, b * weg
    wgg = (w * g * g).sum(0)
    H[nb, nb], H[nb, nb + 1], H[nb + 1, nb + 1] = (a * a * wgg).sum(), (a * b * wgg).sum(), (b * b * wgg).sum()
    H = np.triu(H) + np.triu(H, 1).T
    wgy = (w * g * y).sum(0)
    rhs = np.concatenate([(w * e * y).sum(0), [(a * wgy).sum(), (b * wgy).sum()]])
    return H, rhs


def _push_model(alpha, tau, theta, a, b):
    nb = len(a)
    e = np.exp(-alpha * tau)[:, None]
    return theta[:nb][None, :] * e + (theta[nb] * a + theta[nb + 1] * b)[None, :] * (1 - e)


def _fit_push(alpha, tau, y, a, b, weights):
    w = np.ones_like(y)
    for stage in range(2 if weights == "relative" else 1):
        H, rhs = _push_normal(alpha, tau, y, a, b, w)
        theta = np.linalg.solve(H, rhs)
        if weights == "relative":
            model = _push_model(alpha, tau, theta, a, b)
            w = 1.0 / np.maximum(np.abs(model), 1e-12 * np.abs(model).max()) ** 2
    return theta, H, w


def _ratio(alpha, A, theta2, a, b, t_push, t1, t2):
    nb = len(a)
    ep = math.exp(-alpha * (t_push - t1))
    Fp = theta2[:nb] * ep + (theta2[nb] * a + theta2[nb + 1] * b) * (1 - ep)
    Fk = A * math.exp(-alpha * (t_push - t2))
    return float(Fp @ Fk / (Fk @ Fk))


def _ratio_grad(alpha, A, theta2, a, b, t_push, t1, t2, r):
    """d r / d(alpha, A, theta2) for r = (F_p . F_k) / (F_k . F_k)."""
    nb = len(a)
    cp = math.exp(-alpha * (t_push - t1))
    ck = math.exp(-alpha * (t_push - t2))
    P, l2, m2 = theta2[:nb], theta2[nb], theta2[nb + 1]
    q = l2 * a + m2 * b
    Fp = P * cp + q * (1 - cp)
    AA = A @ A
    den = ck * AA
    dFp_da = (P - q) * (-(t_push - t1) * cp)
    g_alpha = (dFp_da @ A) / den + r * (t_push - t2)
    g_A = Fp / den - 2 * r * A / AA
    g_th = np.concatenate([cp * A / den, [(1 - cp) * (a @ A) / den, (1 - cp) * (b @ A) / den]])
    return np.concatenate([[g_alpha], g_A, g_th])


def _covariance(alpha, A, theta2, tau1, tau2, res2, a, b, w1, w2, H2, s2, t_push, t1, t2, r):
    """Covariance of (alpha, lambda2, mu2, r, E, c1, c2, gamma) by the delta method.

    The force noise has variance s2 / w (w the fit weights).  y1 and y2 are independent,
    so: C11 = s2 H1^-1; theta2 depends on y2 and, through alpha, on y1:
    d theta2 / d alpha = h = H2^-1 (D^T W res - X^T W D theta2)."""
    nb = len(A)
    e1 = np.exp(-alpha * tau1)
    wm1 = w1.reshape(len(tau1), nb)
    # H1 = J1^T W J1 for theta1 = (alpha, A)
    dA = -(tau1 * e1)[:, None] * A[None, :]
    H1 = np.zeros((1 + nb, 1 + nb))
    H1[0, 0] = (wm1 * dA * dA).sum()
    H1[0, 1:] = H1[1:, 0] = (wm1 * dA * e1[:, None]).sum(0)
    H1[1 + np.arange(nb), 1 + np.arange(nb)] = (wm1 * (e1**2)[:, None]).sum(0)
    C11 = s2 * np.linalg.inv(H1)
    wm2 = w2.reshape(len(tau2), nb)
    e2 = np.exp(-alpha * tau2)[:, None]
    de = -tau2[:, None] * e2
    q = theta2[:nb] - (theta2[nb] * a + theta2[nb + 1] * b)
    Dth = de * q[None, :]  # (D theta2)
    rm = res2.reshape(len(tau2), nb)
    v = np.concatenate([(wm2 * de * rm).sum(0), [-(a * (wm2 * de * rm).sum(0)).sum(), -(b * (wm2 * de * rm).sum(0)).sum()]])
    g2 = 1 - e2
    u = np.concatenate([(wm2 * e2 * Dth).sum(0), [(a * (wm2 * g2 * Dth).sum(0)).sum(), (b * (wm2 * g2 * Dth).sum(0)).sum()]])
    H2inv = np.linalg.inv(H2)
    h = H2inv @ (v - u)
    p1, p2 = 1 + nb, nb + 2
    C = np.zeros((p1 + p2, p1 + p2))
    C[:p1, :p1] = C11
    C[p1:, :p1] = h[:, None] * C11[0][None, :]
    C[:p1, p1:] = C[p1:, :p1].T
    C[p1:, p1:] = s2 * H2inv + np.outer(h, h) * C11[0, 0]
    # (alpha, lambda2, mu2, r) as linear maps of (theta1, theta2)
    L = np.zeros((4, p1 + p2))
    L[0, 0] = 1.0
    L[1, p1 + nb] = 1.0
    L[2, p1 + nb + 1] = 1.0
    L[3] = _ratio_grad(alpha, A, theta2, a, b, t_push, t1, t2, r)
    Cq = L @ C @ L.T
    # back-transform (alpha, lambda2, mu2, r) -> (E, c1, c2, gamma), central differences
    q0 = np.array([alpha, theta2[nb], theta2[nb + 1], r])

    def f(qv):
        p = _to_params(*qv)
        return np.array([p[k] for k in PARAMS])

    Jt = np.zeros((4, 4))
    for k in range(4):
        hk = 1e-6 * abs(q0[k])
        qp, qm = q0.copy(), q0.copy()
        qp[k] += hk
        qm[k] -= hk
        Jt[:, k] = (f(qp) - f(qm)) / (2 * hk)
    M = np.vstack([np.eye(4), Jt])
    return M @ Cq @ M.T


def identify_observations(obs, settings: Settings | None = None) -> Estimate:
    """identify() on an io.Observations (simulate output folder or measured data)."""
    pr = obs.scene.protocol
    return identify(obs.times, obs.fy, obs.u_final, obs.scene.mesh, pr.t_push, pr.t_keep, settings, nodes=obs.nodes)
