"""Element-level numba kernels: strains and rates of a nodal field, assembled nodal forces of
element stresses, and the deformed-volume check.

Layout: conn (ne, nen) int64, grads (ne, nen, dim), vol (ne,), DOF = node*dim + axis.
Strain of an element: H[0] = div x, H[1:] = sym grad x (Voigt order, tensor shear).
The public wrappers (`element_strain`, `element_force`) check and normalise arrays, then
call the private jitted kernel (stumpy's stump -> _stump habit).
"""
from __future__ import annotations

import numpy as np

from .._jit import njit, njit_inline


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
def _strain(x, conn, grads, theta, eps):
    """theta = div x and eps = sym grad x per element, for a nodal field x (ndof,)."""
    ne = grads.shape[0]
    ns = eps.shape[1]
    H = np.empty(1 + ns)
    for e in range(ne):
        _grad_local(x, conn, grads, e, H)
        theta[e] = H[0]
        for c in range(ns):
            eps[e, c] = H[1 + c]


@njit
def _force(conn, grads, vol, s_lam, s_mu, f):
    """Assembled nodal force of per-element mode stresses (overwrites f)."""
    f[:] = 0.0
    for e in range(grads.shape[0]):
        _scatter(conn, grads, vol, e, s_lam[e], s_mu[e], f)


def element_strain(x, conn, grads):
    """Public wrapper: (theta (ne,), eps (ne, ns)) of a nodal field x (ns = 6 in 3D, 3 in 2D)."""
    x = np.ascontiguousarray(x, dtype=np.float64)
    ne, _, dim = grads.shape
    theta = np.empty(ne)
    eps = np.empty((ne, 6 if dim == 3 else 3))
    _strain(x, np.ascontiguousarray(conn, np.int64), np.ascontiguousarray(grads, np.float64), theta, eps)
    return theta, eps


def element_force(conn, grads, vol, s_lam, s_mu, n_dof):
    """Public wrapper: assembled nodal force of per-element mode stresses."""
    f = np.empty(n_dof)
    _force(np.ascontiguousarray(conn, np.int64), np.ascontiguousarray(grads, np.float64),
           np.ascontiguousarray(vol, np.float64), np.ascontiguousarray(s_lam, np.float64),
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


