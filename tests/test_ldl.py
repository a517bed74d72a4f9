"""The numba LDL^T factorization and the nested-dissection ordering against scipy."""
import numpy as np
import pytest
import scipy.sparse as sp

from rheobatch.kernels import ldl
from rheobatch.mesh import box3d
from rheobatch.models import lame
from rheobatch.solvers import ordering


def _spd(n_nodes=4, seed=0):
    m = box3d(n_nodes, n_nodes, n_nodes, 0.01, 0.01, 0.01)
    lf, mf = lame(1.0, 0.3)
    K = m.assemble(float(lf), float(mf))
    free = np.setdiff1d(np.arange(m.n_dof), np.arange(3 * n_nodes * n_nodes))  # a fixed face
    A = K[free][:, free] + sp.diags(np.random.default_rng(seed).uniform(0.1, 1.0, len(free)))
    return m, free, A.tocsr()


def _factor(A, perm):
    U = sp.triu(A.tocsr()[perm][:, perm], format="csc")
    U.sort_indices()
    Ap, Ai = U.indptr.astype(np.int64), U.indices.astype(np.int64)
    parent, Lnz, Lp = ldl.symbolic(Ap, Ai, A.shape[0])
    Li, Lx, D, Dinv, npos = ldl.numeric(Ap, Ai, U.data, parent, Lnz, Lp)
    return Lp, Li, Lx, D, Dinv, npos


@pytest.mark.parametrize("order", ["natural", "nested-dissection"])
def test_ldl_solves_like_scipy(order):
    m, free, A = _spd()
    n = A.shape[0]
    perm = np.arange(n) if order == "natural" else ordering.dof_ordering(m, free)
    assert np.array_equal(np.sort(perm), np.arange(n))
    Lp, Li, Lx, D, Dinv, npos = _factor(A, perm)
    assert npos == n and np.all(D > 0)
    b = np.random.default_rng(1).normal(size=n)
    x = np.empty(n)
    ldl._solve(Lp, Li, Lx, Dinv, perm.astype(np.int64), b, x, np.empty(n))
    ref = sp.linalg.spsolve(A.tocsc(), b)
    np.testing.assert_allclose(x, ref, rtol=0, atol=1e-11 * np.abs(ref).max())
    # L D L^T reproduces the permuted matrix
    L = sp.csc_matrix((Lx, Li, Lp), shape=(n, n)) + sp.eye(n)
    P = A.tocsr()[perm][:, perm]
    np.testing.assert_allclose((L @ sp.diags(D) @ L.T).toarray(), P.toarray(), atol=1e-12 * abs(P).max())


def test_nested_dissection_cuts_fill():
    m, free, A = _spd(7)
    nat = _factor(A, np.arange(A.shape[0]))[0][-1]
    nd = _factor(A, ordering.dof_ordering(m, free))[0][-1]
    assert nd < 0.7 * nat, (nd, nat)


def test_indefinite_matrix_is_reported():
    A = sp.csr_matrix(np.array([[1.0, 2.0], [2.0, 1.0]]))
    *_, npos = _factor(A, np.arange(2))
    assert npos == 1


@pytest.mark.slow  # compiles the multi-RHS sweeps (the sparse tangents' solves)
def test_multi_rhs_sweeps_equal_single_solves_bit_for_bit():
    """ldl._solve_many and ldl._lu_solve_many (p right-hand sides in one sweep over the factor)
    give the bits of p calls of _solve / _lu_solve, and solve the system."""
    from scipy.sparse.linalg import splu
    m, free, A = _spd()
    n, p = A.shape[0], 3
    perm = ordering.dof_ordering(m, free).astype(np.int64)
    Lp, Li, Lx, D, Dinv, _ = _factor(A, perm)
    b = np.random.default_rng(2).normal(size=p * n)
    one, many = np.empty(p * n), np.empty(p * n)
    for k in range(p):
        ldl._solve(Lp, Li, Lx, Dinv, perm, b[k * n:(k + 1) * n], one[k * n:(k + 1) * n], np.empty(n))
    ldl._solve_many(Lp, Li, Lx, Dinv, perm, b, many, np.empty(p * n), n, p)
    np.testing.assert_array_equal(many, one)
    ref = sp.linalg.spsolve(A.tocsc(), b.reshape(p, n).T).T.ravel()
    np.testing.assert_allclose(many, ref, rtol=0, atol=1e-11 * np.abs(ref).max())
    lu = splu(A.tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))
    L, U = lu.L.tocsc(), lu.U.tocsc()
    Ls = sp.tril(L, -1, format="csc")
    Us = sp.triu(U, 1, format="csc")
    args = (Ls.indptr.astype(np.int64), Ls.indices.astype(np.int64), Ls.data, Us.indptr.astype(np.int64),
            Us.indices.astype(np.int64), Us.data, 1.0 / U.diagonal(), lu.perm_r.astype(np.int64),
            lu.perm_c.astype(np.int64))
    for k in range(p):
        ldl._lu_solve(*args, b[k * n:(k + 1) * n], one[k * n:(k + 1) * n], np.empty(n))
    ldl._lu_solve_many(*args, b, many, np.empty(p * n), n, p)
    np.testing.assert_array_equal(many, one)
    np.testing.assert_allclose(many, ref, rtol=0, atol=1e-10 * np.abs(ref).max())
