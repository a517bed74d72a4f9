"""An independent static solver for the elastic limit of the large-strain model: the compressible
neo-Hookean solid W = mu/2 (tr C - 3) - mu ln J + lambda/2 (ln J)^2 on linear tetrahedra, assembled
by scikit-fem (test-only dependency) from its first Piola-Kirchhoff stress and that stress's
linearisation, solved by a plain Newton iteration over load steps with scipy's sparse solver.
Nothing of rheobatch is used but the mesh arrays and the boundary node sets."""
from __future__ import annotations

import numpy as np


def neo_hookean_reaction(coords, conn, support, plate, axis, depth, lam, mu, n_load=10, tol=1e-13):
    """Total reaction [N] along `axis` on the support of a body bonded to both plates (support
    fixed, plate fixed laterally and moved by -depth [m] along the axis), after n_load equal load
    steps; also returns the nodal displacement (n_nodes, 3) [m]."""
    import scipy.sparse.linalg as spla
    import skfem
    from skfem.helpers import ddot, det, grad, inv, mul, transpose

    mesh = skfem.MeshTet(np.ascontiguousarray(coords.T), np.ascontiguousarray(conn.T))
    basis = skfem.Basis(mesh, skfem.ElementVector(skfem.ElementTetP1()), intorder=1)

    def parts(w):
        F = grad(w["u"]).copy()  # a view of the field's data otherwise: forms run once per basis pair
        for i in range(3):
            F[i, i] += 1.0
        Fit = transpose(inv(F))
        return F, Fit, np.log(det(F))

    @skfem.LinearForm
    def residual(v, w):
        F, Fit, lnJ = parts(w)
        P = mu * (F - Fit) + lam * lnJ * Fit
        return ddot(P, grad(v))

    @skfem.BilinearForm
    def tangent(du, v, w):
        F, Fit, lnJ = parts(w)
        dF = grad(du)
        # dP = mu dF + (mu - lam ln J) F^-T dF^T F^-T + lam tr(F^-1 dF) F^-T
        tr = ddot(Fit, dF)
        dP = mu * dF + (mu - lam * lnJ) * mul(mul(Fit, transpose(dF)), Fit) + lam * tr * Fit
        return ddot(dP, grad(v))

    n = mesh.p.shape[1]
    dofs = basis.nodal_dofs  # (3, n_nodes): DOF of node j along axis i
    u = np.zeros(basis.N)
    fixed = np.concatenate([dofs[:, support].ravel(), dofs[:, plate].ravel()])
    free = np.setdiff1d(np.arange(basis.N), fixed)
    for k in range(1, n_load + 1):
        u[dofs[axis, plate]] = -depth * k / n_load
        for _ in range(50):
            r = residual.assemble(basis, u=basis.interpolate(u))
            if np.max(np.abs(r[free])) < tol * max(np.max(np.abs(r)), 1e-300):
                break
            K = tangent.assemble(basis, u=basis.interpolate(u))
            u[free] -= spla.spsolve(K[free][:, free].tocsc(), r[free])
        else:  # pragma: no cover
            raise RuntimeError("scikit-fem Newton did not converge")
    r = residual.assemble(basis, u=basis.interpolate(u))
    return float(r[dofs[axis, support]].sum()), u[dofs].T.reshape(n, 3)
