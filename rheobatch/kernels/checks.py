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

from .._jit import njit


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
        for e in range(ne):
            for i in range(dim):
                for j in range(dim):
                    g = U[f, conn[e, 0] * dim + i] * grads[e, 0, j]
                    for a in range(1, nen):
                        g += U[f, conn[e, a] * dim + i] * grads[e, a, j]
                    F[i, j] = g + 1.0 if i == j else g
            if dim == 3:
                det = (F[0, 0] * (F[1, 1] * F[2, 2] - F[1, 2] * F[2, 1])
                       - F[0, 1] * (F[1, 0] * F[2, 2] - F[1, 2] * F[2, 0])
                       + F[0, 2] * (F[1, 0] * F[2, 1] - F[1, 1] * F[2, 0]))
            else:
                det = F[0, 0] * F[1, 1] - F[0, 1] * F[1, 0]
            if det < worst[f]:
                worst[f] = det
                at[f] = e
            if not strain:
                continue
            if dim == 3:
                c00 = F[0, 0] * F[0, 0] + F[1, 0] * F[1, 0] + F[2, 0] * F[2, 0]
                c11 = F[0, 1] * F[0, 1] + F[1, 1] * F[1, 1] + F[2, 1] * F[2, 1]
                c22 = F[0, 2] * F[0, 2] + F[1, 2] * F[1, 2] + F[2, 2] * F[2, 2]
                a01 = F[0, 0] * F[0, 1] + F[1, 0] * F[1, 1] + F[2, 0] * F[2, 1]
                a02 = F[0, 0] * F[0, 2] + F[1, 0] * F[1, 2] + F[2, 0] * F[2, 2]
                a12 = F[0, 1] * F[0, 2] + F[1, 1] * F[1, 2] + F[2, 1] * F[2, 2]
                q = (c00 + c11 + c22) / 3.0
                b00, b11, b22 = c00 - q, c11 - q, c22 - q
                p2 = (b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * (a01 * a01 + a02 * a02 + a12 * a12)) / 6.0
                p = math.sqrt(p2)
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
