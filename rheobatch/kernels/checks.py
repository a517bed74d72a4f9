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
from .finite import _hgrad


@njit
def _phase_end_checks(U, conn, grads, strain):
    """(at (k,), det (k,), lo, hi) for the k displacement fields U (k, ndof): the element with
    the smallest det(I + grad u) of each field and that det, and (with `strain`) the smallest and
    largest eigenvalue of C = F^T F over every element and field (else lo = hi = 1)."""
    k = U.shape[0]
    ne, _, dim = grads.shape
    at = np.zeros(k, np.int64)
    worst = np.full(k, np.inf)
    lo, hi = np.inf, -np.inf
    third = 2.0 * np.pi / 3.0
    for f in range(k):
        u = U[f]
        for e in range(ne):
            # grad u summed over the nodes in order, then the identity added (as models.finite)
            h00, h01, h02, h10, h11, h12, h20, h21, h22 = _hgrad(u, conn, grads, e)
            F00, F01, F02, F10, F11, F12, F20, F21, F22 = h00 + 1.0, h01, h02, h10, h11 + 1.0, h12, h20, h21, h22
            if dim == 3:
                F22 += 1.0
                det = (F00 * (F11 * F22 - F12 * F21) - F01 * (F10 * F22 - F12 * F20)
                       + F02 * (F10 * F21 - F11 * F20))
            else:
                det = F00 * F11 - F01 * F10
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
                c00 = F00 * F00 + F10 * F10
                c11 = F01 * F01 + F11 * F11
                c01 = F00 * F01 + F10 * F11
                m = 0.5 * (c00 + c11)
                rr = math.hypot(0.5 * (c00 - c11), c01)
                small, large = m - rr, m + rr
            lo = min(lo, small)
            hi = max(hi, large)
    if not strain or ne == 0:
        lo = hi = 1.0
    return at, worst, lo, hi

