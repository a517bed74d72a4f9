"""The checks every run passes at its phase ends, in one pass over the elements: the smallest
deformed volume ratio det(I + grad u) (an inverted element) and the extreme eigenvalues of
C = F^T F (the peak nominal strain of a small-strain run).

The same arithmetic, in the same order, as the numpy forms (models.finite.peak_nominal_strain:
the gradient summed over the element's nodes, then the identity added; the trigonometric
solution of the cubic), for the runs that have numba loaded: there the numpy forms cost more
than a paper cube's time loop (about 0.5 ms for three phase ends)."""
from __future__ import annotations

import math

import numpy as np

from .._jit import njit, njit_inline


@njit
def _phase_end_checks(U, conn, grads, strain):
    """(at (k,), det (k,), lo, hi) for the k displacement fields U (k, ndof): the element with
    the smallest det(I + grad u) of each field and that det, and (with `strain`) the smallest and
    largest eigenvalue of C = F^T F over every element and field (else lo = hi = 1)."""
    k = U.shape[0]
    ne, nen, dim = grads.shape
    at = np.zeros(k, np.int64)
    worst = np.full(k, np.inf)
    F = np.empty((dim, dim))
    lo, hi = np.inf, -np.inf
    third = 2.0 * np.pi / 3.0
    for f in range(k):
        u = U[f]
        for e in range(ne):
            if dim == 3:
                F00, F01, F02, F10, F11, F12, F20, F21, F22 = _gradient_3(u, conn[e], grads[e])
                det = (F00 * (F11 * F22 - F12 * F21) - F01 * (F10 * F22 - F12 * F20)
                       + F02 * (F10 * F21 - F11 * F20))
            else:
                for i in range(dim):
                    for j in range(dim):
                        g = u[conn[e, 0] * dim + i] * grads[e, 0, j]
                        for a in range(1, nen):
                            g += u[conn[e, a] * dim + i] * grads[e, a, j]
                        F[i, j] = g + 1.0 if i == j else g
                det = F[0, 0] * F[1, 1] - F[0, 1] * F[1, 0]
            if det < worst[f]:
                worst[f] = det
                at[f] = e
            if not strain:
                continue
            if dim == 3:
                c00 = F00 * F00 + F10 * F10 + F20 * F20
                c11 = F01 * F01 + F11 * F11 + F21 * F21
                c22 = F02 * F02 + F12 * F12 + F22 * F22
                a01 = F00 * F01 + F10 * F11 + F20 * F21
                a02 = F00 * F02 + F10 * F12 + F20 * F22
                a12 = F01 * F02 + F11 * F12 + F21 * F22
                q = (c00 + c11 + c22) / 3.0
                b00, b11, b22 = c00 - q, c11 - q, c22 - q
                p2 = (b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * (a01 * a01 + a02 * a02 + a12 * a12)) / 6.0
                p = math.sqrt(p2)
                # the roots are q + 2 p cos(.) within q -+ 2 p, as rounded too (each operation is
                # monotonic): an element inside the extremes so far cannot move them
                if q + 2.0 * p <= hi and q - 2.0 * p >= lo:
                    continue
                dc = (b00 * (b11 * b22 - a12 * a12) - a01 * (a01 * b22 - a12 * a02)
                      + a02 * (a01 * a12 - b11 * a02))
                r = dc / (2.0 * p * p2) if p > 0 else 0.0
                phi = math.acos(min(max(r, -1.0), 1.0)) / 3.0
                small = q + 2.0 * p * math.cos(phi + third)
                large = q + 2.0 * p * math.cos(phi)
            else:
                c00 = F[0, 0] * F[0, 0] + F[1, 0] * F[1, 0]
                c11 = F[0, 1] * F[0, 1] + F[1, 1] * F[1, 1]
                c01 = F[0, 0] * F[0, 1] + F[1, 0] * F[1, 1]
                m = 0.5 * (c00 + c11)
                rr = math.hypot(0.5 * (c00 - c11), c01)
                small, large = m - rr, m + rr
            lo = min(lo, small)
            hi = max(hi, large)
    if not strain or ne == 0:
        lo = hi = 1.0
    return at, worst, lo, hi


@njit_inline
def _gradient_3(u, nodes, g):
    """F = I + grad u of a tetrahedron (u nodal, node-major; g (4, 3) shape-function
    gradients), each entry summed over the nodes in order, then the identity added."""
    b0, b1, b2, b3 = nodes[0] * 3, nodes[1] * 3, nodes[2] * 3, nodes[3] * 3
    F00, F01, F02 = _row(u[b0], u[b1], u[b2], u[b3], g)
    F10, F11, F12 = _row(u[b0 + 1], u[b1 + 1], u[b2 + 1], u[b3 + 1], g)
    F20, F21, F22 = _row(u[b0 + 2], u[b1 + 2], u[b2 + 2], u[b3 + 2], g)
    return F00 + 1.0, F01, F02, F10, F11 + 1.0, F12, F20, F21, F22 + 1.0


@njit_inline
def _row(x0, x1, x2, x3, g):
    """One row of grad u: sum over the nodes a of x_a g[a, j], in node order."""
    r0 = x0 * g[0, 0]
    r0 += x1 * g[1, 0]
    r0 += x2 * g[2, 0]
    r0 += x3 * g[3, 0]
    r1 = x0 * g[0, 1]
    r1 += x1 * g[1, 1]
    r1 += x2 * g[2, 1]
    r1 += x3 * g[3, 1]
    r2 = x0 * g[0, 2]
    r2 += x1 * g[1, 2]
    r2 += x2 * g[2, 2]
    r2 += x3 * g[3, 2]
    return r0, r1, r2
