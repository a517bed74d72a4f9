"""Sparse LDL^T factorization and solves of symmetric positive definite matrices, in numba.

An up-looking, simplicial factorization (the algorithm of QDLDL, https://github.com/osqp/qdldl,
Apache-2.0, which this module follows closely: see NOTICE; elimination tree + row-by-row
elimination), split into a symbolic phase (the tree and the
column counts, shared by every matrix of one pattern) and a numeric phase, so that the
factors of many step sizes on one free-DOF set cost one analysis.  The factors are plain
CSC arrays, so the whole time loop of a run can solve inside one jitted call; _lu_solve does
the same with the triangular factors of a library's LU (SuperLU's).

Input: the upper triangle (including the diagonal) of the already permuted matrix, in CSC
(column j holds rows <= j).  Output: L (unit lower triangular, strictly-lower part in CSC:
Lp, Li, Lx) and D.  P A P^T = L D L^T; fill-reducing orderings live in solvers.ordering.
"""
from __future__ import annotations

import numpy as np

from .._jit import njit, njit_inline


@njit
def _etree(n, Ap, Ai, parent, Lnz, work):
    """Elimination tree and the number of below-diagonal entries of each column of L.
    Returns the total count, or -1 if the input is not upper triangular."""
    for i in range(n):
        work[i] = -1
        Lnz[i] = 0
        parent[i] = -1
    for j in range(n):
        work[j] = j
        for p in range(Ap[j], Ap[j + 1]):
            i = Ai[p]
            if i > j:
                return -1
            while work[i] != j:
                if parent[i] == -1:
                    parent[i] = j
                Lnz[i] += 1
                work[i] = j
                i = parent[i]
    total = 0
    for i in range(n):
        total += Lnz[i]
    return total


@njit
def _factor(n, Ap, Ai, Ax, Lp, Li, Lx, D, Dinv, Lnz, parent):
    """Numeric LDL^T.  Lp must hold the column pointers from the counts.  Returns the number
    of positive pivots (n for an SPD matrix), or -1 on a zero pivot."""
    yIdx = np.empty(n, np.int64)
    elim = np.empty(n, np.int64)
    nxt = np.empty(n, np.int64)
    yVals = np.zeros(n)
    used = np.zeros(n, np.bool_)
    for i in range(n):
        nxt[i] = Lp[i]
        D[i] = 0.0
    n_pos = 0
    for k in range(n):
        nnzY = 0
        for p in range(Ap[k], Ap[k + 1]):
            b = Ai[p]
            if b == k:
                D[k] = Ax[p]
                continue
            yVals[b] = Ax[p]
            if not used[b]:
                used[b] = True
                elim[0] = b
                nE = 1
                j = parent[b]
                while j != -1 and j < k:
                    if used[j]:
                        break
                    used[j] = True
                    elim[nE] = j
                    nE += 1
                    j = parent[j]
                while nE > 0:
                    nE -= 1
                    yIdx[nnzY] = elim[nE]
                    nnzY += 1
        for i in range(nnzY - 1, -1, -1):
            c = yIdx[i]
            t = nxt[c]
            yc = yVals[c]
            for j in range(Lp[c], t):
                yVals[Li[j]] -= Lx[j] * yc
            Li[t] = k
            lx = yc * Dinv[c]
            Lx[t] = lx
            D[k] -= yc * lx
            nxt[c] = t + 1
            yVals[c] = 0.0
            used[c] = False
        if D[k] == 0.0:
            return -1
        if D[k] > 0.0:
            n_pos += 1
        Dinv[k] = 1.0 / D[k]
    return n_pos


@njit
def _solve(Lp, Li, Lx, Dinv, perm, b, x, y):
    """x = A^-1 b for P A P^T = L D L^T (perm[i] = the original index of row i of P A P^T);
    y is scratch of length n.  b and x may not alias."""
    n = Dinv.shape[0]
    for i in range(n):
        y[i] = b[perm[i]]
    for i in range(n):
        yi = y[i]
        for j in range(Lp[i], Lp[i + 1]):
            y[Li[j]] -= Lx[j] * yi
    for i in range(n):
        y[i] *= Dinv[i]
    for i in range(n - 1, -1, -1):
        s = y[i]
        for j in range(Lp[i], Lp[i + 1]):
            s -= Lx[j] * y[Li[j]]
        y[i] = s
    for i in range(n):
        x[perm[i]] = y[i]


@njit
def _lu_solve(Lp, Li, Lx, Up, Ui, Ux, Udinv, perm_r, perm_c, b, x, y):
    """x = A^-1 b for Pr A Pc = L U (SuperLU's factors: L unit lower and U upper triangular,
    their off-diagonal parts in CSC, 1/diag(U) in Udinv; (Pr b)[perm_r[i]] = b[i] and
    x[i] = z[perm_c[i]] for z = U^-1 L^-1 Pr b); y is scratch of length n."""
    n = Udinv.shape[0]
    for i in range(n):
        y[perm_r[i]] = b[i]
    for j in range(n):
        yj = y[j]
        for p in range(Lp[j], Lp[j + 1]):
            y[Li[p]] -= Lx[p] * yj
    for j in range(n - 1, -1, -1):
        yj = y[j] * Udinv[j]
        y[j] = yj
        for p in range(Up[j], Up[j + 1]):
            y[Ui[p]] -= Ux[p] * yj
    for i in range(n):
        x[i] = y[perm_c[i]]



@njit_inline
def _lower_many(Lp, Li, Lx, y, n, p):
    """y = L^-1 y for unit lower triangular L (strictly-lower part in CSC), on the p vectors
    interleaved in y: _solve's and _lu_solve's forward sweep, column by column."""
    for j in range(n):
        jp = j * p
        for q in range(Lp[j], Lp[j + 1]):
            l = Lx[q]
            ip = Li[q] * p
            for k in range(p):
                y[ip + k] -= l * y[jp + k]


@njit
def _solve_many(Lp, Li, Lx, Dinv, perm, b, x, y, n, p):
    """p right-hand sides at once, b[k * n:(k + 1) * n] -> x[k * n:(k + 1) * n] (_solve's
    factor): one sweep over L applies each entry to the p vectors, held interleaved in the
    scratch y (p * n), so the factor is read once, not p times.  Each vector sees _solve's
    operations in _solve's order: the same bits as p calls of _solve."""
    for k in range(p):
        o = k * n
        for i in range(n):
            y[i * p + k] = b[o + perm[i]]
    _lower_many(Lp, Li, Lx, y, n, p)
    for i in range(n):
        d = Dinv[i]
        for k in range(p):
            y[i * p + k] *= d
    for i in range(n - 1, -1, -1):
        ip = i * p
        for j in range(Lp[i], Lp[i + 1]):
            l = Lx[j]
            jp = Li[j] * p
            for k in range(p):
                y[ip + k] -= l * y[jp + k]
    for k in range(p):
        o = k * n
        for i in range(n):
            x[o + perm[i]] = y[i * p + k]


@njit
def _lu_solve_many(Lp, Li, Lx, Up, Ui, Ux, Udinv, perm_r, perm_c, b, x, y, n, p):
    """p right-hand sides at once with _lu_solve's factors (columns of n in b and x, y scratch of
    p * n, interleaved): one sweep over L and U; the same bits as p calls of _lu_solve."""
    for k in range(p):
        o = k * n
        for i in range(n):
            y[perm_r[i] * p + k] = b[o + i]
    _lower_many(Lp, Li, Lx, y, n, p)
    for j in range(n - 1, -1, -1):
        jp = j * p
        d = Udinv[j]
        for k in range(p):
            y[jp + k] *= d
        for q in range(Up[j], Up[j + 1]):
            u = Ux[q]
            ip = Ui[q] * p
            for k in range(p):
                y[ip + k] -= u * y[jp + k]
    for k in range(p):
        o = k * n
        for i in range(n):
            x[o + i] = y[perm_c[i] * p + k]

def symbolic(Ap: np.ndarray, Ai: np.ndarray, n: int):
    """(parent, Lnz, Lp) of the upper-triangular CSC pattern (Ap, Ai)."""
    parent = np.empty(n, np.int64)
    Lnz = np.empty(n, np.int64)
    work = np.empty(n, np.int64)
    total = _etree(n, Ap, Ai, parent, Lnz, work)
    if total < 0:
        raise ValueError("internal: the matrix given to the LDL factorization is not upper triangular")
    Lp = np.zeros(n + 1, np.int64)
    np.cumsum(Lnz, out=Lp[1:])
    return parent, Lnz, Lp


def numeric(Ap, Ai, Ax, parent, Lnz, Lp):
    """(Li, Lx, D, Dinv, n_positive)."""
    n = len(Lnz)
    nnz = int(Lp[-1])
    Li = np.empty(nnz, np.int64)
    Lx = np.empty(nnz)
    D = np.empty(n)
    Dinv = np.empty(n)
    npos = _factor(n, Ap, Ai, Ax, Lp, Li, Lx, D, Dinv, Lnz, parent)
    return Li, Lx, D, Dinv, npos
