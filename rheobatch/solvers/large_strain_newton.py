"""The kept factor's Newton iteration of the large-strain path (solvers/large_strain.py, docs/models.md
section 7): one factorization by the run's backend, the step's predictor, and the Anderson
acceleration of the iterations with a kept factor."""
from __future__ import annotations

from math import comb

import numpy as np

from . import sparse


class Factor:
    """One factorization of a free block by the run's backend, solving one right-hand side.
    PARDISO factors go into slots of the free set's one PardisoPattern (pattern): its analysis
    (the METIS ordering, most of a factorization's cost) is done once per run."""

    def __init__(self, fs, backend: str, data: np.ndarray, what: str, pattern=None):
        self.backend = backend
        self.fs = fs
        if backend == "ldl":
            self.f = sparse.ldl_factor(fs, data, what)
            self.y = np.empty(fs.n)
        elif backend == "pardiso":
            self.f = pattern
            self.key = id(self)
            pattern.factor(self.key, data)
        else:
            self.f = sparse._LibraryFactor(fs.csr(data), backend, what)

    def solve(self, b: np.ndarray, x: np.ndarray) -> None:
        if self.backend == "ldl":
            from ..kernels import ldl
            sy = self.fs.ldl
            Li, Lx, Dinv = self.f
            ldl._solve(sy.Lp, Li, Lx, Dinv, sy.perm, b, x, self.y)
        elif self.backend == "pardiso":
            self.f.solve(self.key, b, x)
        else:
            self.f.solve(b, x)

    def close(self) -> None:
        if self.backend == "pardiso" and self.key in self.f.slots:
            self.f.drop(self.key)


def predict(u: np.ndarray, v: np.ndarray, v_old: list, dt: float, order: int) -> np.ndarray:
    """The step's first iterate from the last velocities v = (u_n - u_n-1) / dt and v_old (the
    ones before, newest first) extrapolated to order 0 .. len(v_old): exact for a displacement
    polynomial in time of degree order + 1 (binomial weights: 2 v - v1, 3 v - 3 v1 + v2, ...)."""
    w = comb(order + 1, 1)
    vp = w * v
    for j in range(1, order + 1):
        vp += (-1) ** j * comb(order + 1, j + 1) * v_old[j - 1]
    return u + dt * vp


class Anderson:
    """Anderson acceleration (type II, Walker & Ni 2011) of the modified Newton iteration
    x <- x + d, d = -K0^-1 R(x) with the kept factor K0: the update is d minus the combination
    of the last steps that best cancels d (least squares over the differences of d).  On a
    linear R it is GMRES preconditioned by K0; the kept factor's slow contraction (a tangent
    that drifted from K0) is what it removes.  Sums by einsum, not BLAS: the same bits on any
    number of threads."""

    def __init__(self, depth: int):
        self.depth = depth
        self.reset()

    def reset(self) -> None:
        self.dx: list = []
        self.dd: list = []
        self.d_last = None
        self.dx_last = None

    def new_step(self) -> None:
        """Keep the differences, not the last point: a new step is a new residual function."""
        self.d_last = None

    def update(self, d: np.ndarray, du: np.ndarray) -> None:
        """du = the accelerated update for the preconditioned residual d at the current x."""
        if self.d_last is not None and self.depth > 0:
            self.dd.append(d - self.d_last)
            self.dx.append(self.dx_last)
            del self.dd[:-self.depth], self.dx[:-self.depth]
        self.d_last = d.copy()
        du[:] = d
        if self.dd:
            D = np.array(self.dd)
            g = np.linalg.lstsq(np.einsum("ij,kj->ik", D, D), np.einsum("ij,j->i", D, d), rcond=1e-12)[0]
            du -= np.einsum("i,ij->j", g, D + np.array(self.dx))
        self.dx_last = du.copy()
