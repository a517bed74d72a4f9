"""Slow plain-numpy versions of the kernels, written from the formulas, for the tests."""
import numpy as np

from rheobatch.mesh import STRAIN_I, STRAIN_J


def strain(x, coords, conn):
    """Per element: theta = tr(grad u), eps = sym(grad u) in Voigt (tensor shear) order."""
    d = coords.shape[1]
    ne = conn.shape[0]
    theta = np.empty(ne)
    eps = np.empty((ne, len(STRAIN_I[d])))
    xn = x.reshape(-1, d)
    for e in range(ne):
        X = coords[conn[e]]
        # linear interpolation: u(X) = u0 + G (X - X0); solve G from the edge vectors
        D = (X[1:] - X[0]).T
        dU = (xn[conn[e]][1:] - xn[conn[e]][0]).T
        G = dU @ np.linalg.inv(D)
        S = 0.5 * (G + G.T)
        theta[e] = np.trace(G)
        eps[e] = S[STRAIN_I[d], STRAIN_J[d]]
    return theta, eps


def force(coords, conn, thickness, s_lam, s_mu):
    """Nodal force f = sum_e int sigma grad N, sigma = s_lam I + 2 S_mu (by virtual work)."""
    d = coords.shape[1]
    f = np.zeros(coords.shape[0] * d)
    for e in range(conn.shape[0]):
        X = coords[conn[e]]
        D = (X[1:] - X[0]).T
        vol = abs(np.linalg.det(D)) / (2 if d == 2 else 6) * (thickness if d == 2 else 1.0)
        Ginv = np.linalg.inv(D)
        grads = np.vstack([-Ginv.sum(axis=0), Ginv])  # rows: grad N_a
        S = np.zeros((d, d))
        S[STRAIN_I[d], STRAIN_J[d]] = s_mu[e]
        S[STRAIN_J[d], STRAIN_I[d]] = s_mu[e]
        sigma = s_lam[e] * np.eye(d) + 2 * S
        for a, n in enumerate(conn[e]):
            f[n * d:(n + 1) * d] += vol * sigma @ grads[a]
    return f
