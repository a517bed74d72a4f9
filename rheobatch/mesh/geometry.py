"""Linear-simplex geometry: shape-function gradients, volumes, the two Lame operators, strain
operators and element quality.

Conventions (used everywhere in rheobatch):
- DOF of node n along axis a is n * dim + a.
- Strain components are stored in Voigt order with tensor (not engineering) shear:
  3D (xx, yy, zz, xy, yz, xz), 2D plane strain (xx, yy, xy).  STRAIN_W holds the weights
  that turn a component sum into the double contraction eps:eps (1 for normal, 2 for shear).
"""
from __future__ import annotations

import numpy as np

from .. import config

STRAIN_I = {2: np.array([0, 1, 0]), 3: np.array([0, 1, 2, 0, 1, 0])}
STRAIN_J = {2: np.array([0, 1, 1]), 3: np.array([0, 1, 2, 1, 2, 2])}
STRAIN_W = {2: np.array([1.0, 1.0, 2.0]), 3: np.array([1.0, 1.0, 1.0, 2.0, 2.0, 2.0])}


def signed_volumes(coords: np.ndarray, conn: np.ndarray) -> np.ndarray:
    """(n_elem,) signed volume (3D) or area (2D) of each simplex [m^3 or m^2]."""
    x = coords[conn]
    D = np.swapaxes(x[:, 1:, :] - x[:, :1, :], 1, 2)  # columns are edge vectors
    d = coords.shape[1]
    return np.linalg.det(D) / (2.0 if d == 2 else 6.0)


def element_geometry(coords: np.ndarray, conn: np.ndarray, thickness: float = 1.0):
    """Gradients (n_elem, dim+1, dim) [1/m] and volumes (n_elem,) [m^3] of linear simplices
    (2D: area times thickness).  Every element must be positively oriented."""
    x = coords[conn]
    d = coords.shape[1]
    D = np.swapaxes(x[:, 1:, :] - x[:, :1, :], 1, 2)
    det = np.linalg.det(D)
    if np.any(det <= 0):
        bad = int(np.flatnonzero(det <= 0)[0])
        raise ValueError(f"element {bad} is inverted or degenerate (signed volume {det[bad]:.3e})")
    inv = np.linalg.inv(D)  # rows are gradients of barycentrics 1..d
    grads = np.empty((conn.shape[0], d + 1, d))
    grads[:, 1:, :] = inv
    grads[:, 0, :] = -inv.sum(axis=1)
    vol = det / (2.0 if d == 2 else 6.0)
    if d == 2:
        vol = vol * thickness
    return np.ascontiguousarray(grads), vol


def symmetric_gradient_operator(grads: np.ndarray) -> np.ndarray:
    """(n_elem, n_strain, nloc) Bs mapping an element's DOFs to its strain (Voigt, tensor shear)."""
    ne, nen, d = grads.shape
    ns = len(STRAIN_W[d])
    Bs = np.zeros((ne, ns, nen * d))
    for c, (i, j) in enumerate(zip(STRAIN_I[d], STRAIN_J[d])):
        for a in range(nen):
            if i == j:
                Bs[:, c, a * d + i] += grads[:, a, i]
            else:
                Bs[:, c, a * d + i] += 0.5 * grads[:, a, j]
                Bs[:, c, a * d + j] += 0.5 * grads[:, a, i]
    return Bs


def local_operators(grads: np.ndarray, vol: np.ndarray, kernel: bool = False):
    """Per-element J_lambda^e = V b b^T and J_mu^e = 2 V Bs^T W Bs, each (n_elem, nloc, nloc), so
    that (1/2) u^T (lambda J_lambda + mu J_mu) u is the element's strain energy.

    With b_a the gradient of node a's shape function, entry (a i, b k) is V b_a,i b_b,k for
    J_lambda and V (delta_ik b_a.b_b + b_a,k b_b,i) for J_mu (the Hessian of V eps:eps), written
    out rather than as the Bs product, which was most of the set-up time on large meshes.
    kernel: the numba version (kernels/assembly.py, no temporaries), for large meshes."""
    if kernel:
        from ..kernels.assembly import _local_operators
        return _local_operators(np.ascontiguousarray(grads, float), np.ascontiguousarray(vol, float))
    ne, nen, d = grads.shape
    v = vol[:, None, None, None, None]
    jl = (v * grads[:, :, :, None, None] * grads[:, None, None, :, :]).reshape(ne, nen * d, nen * d)
    dot = np.einsum("eai,ebi->eab", grads, grads)
    jm = v * (dot[:, :, None, :, None] * np.eye(d)[None, None, :, None, :]
              + grads[:, :, None, None, :] * np.swapaxes(grads, 1, 2)[:, None, :, :, None])
    return jl, jm.reshape(ne, nen * d, nen * d)


def strain_operators(grads: np.ndarray, elem_dofs: np.ndarray, n_dof: int):
    """Sparse B_theta (n_elem x n_dof) and B_eps (n_elem*n_strain x n_dof):
    theta_e = (B_theta u)_e, eps_e,c = (B_eps u)_{e*n_strain + c}.  Built from the same
    gradients but independently of the kernels, so the reference integrator is a second
    method for the tests."""
    import scipy.sparse as sp
    ne, nen, d = grads.shape
    ns = len(STRAIN_W[d])
    rows_t = np.repeat(np.arange(ne), nen * d)
    bt = sp.csr_matrix((grads.reshape(ne, -1).ravel(), (rows_t, elem_dofs.ravel())), shape=(ne, n_dof))
    Bs = symmetric_gradient_operator(grads)
    rows = np.repeat(np.arange(ne * ns), nen * d)
    cols = np.repeat(elem_dofs[:, None, :], ns, axis=1).ravel()
    be = sp.csr_matrix((Bs.ravel(), (rows, cols)), shape=(ne * ns, n_dof))
    be.eliminate_zeros()
    return bt, be


def quality(coords: np.ndarray, conn: np.ndarray) -> np.ndarray:
    """(n_elem,) normalised shape quality in [0, 1]: 1 for the equilateral simplex, -> 0 for a
    sliver.  3D: 6 sqrt(2) V / l_rms^3; 2D: 4 sqrt(3) A / (3 l_rms^2) (l_rms: the root mean
    square edge length)."""
    d = coords.shape[1]
    x = coords[conn]
    nen = d + 1
    pairs = [(i, j) for i in range(nen) for j in range(i + 1, nen)]
    l2 = np.stack([np.sum((x[:, i] - x[:, j]) ** 2, axis=1) for i, j in pairs], axis=1).mean(axis=1)
    v = np.abs(signed_volumes(coords, conn))
    with np.errstate(divide="ignore", invalid="ignore"):
        if d == 3:
            q = 6.0 * np.sqrt(2.0) * v / l2 ** 1.5
        else:
            q = 4.0 * np.sqrt(3.0) * v / (3.0 * l2)
    return np.nan_to_num(q, nan=0.0)


def scaled_jacobian(coords: np.ndarray, conn: np.ndarray) -> np.ndarray:
    """(n_elem,) the scaled Jacobian of each simplex: at each corner, the determinant of its
    edge vectors over the product of their lengths, the smallest over the corners, scaled to
    1 for the equilateral simplex (the Verdict library's definition; < 0: inverted, -> 0: a
    sliver or needle; the 6-tet cube split has 0.577)."""
    d = coords.shape[1]
    x = coords[conn]
    nen = d + 1
    worst = np.zeros(len(conn))
    for i in range(nen):
        lengths = np.prod([np.linalg.norm(x[:, j] - x[:, i], axis=1) for j in range(nen) if j != i], axis=0)
        worst = np.maximum(worst, lengths)
    det = signed_volumes(coords, conn) * (6.0 if d == 3 else 2.0)  # the same at every corner
    with np.errstate(divide="ignore", invalid="ignore"):
        out = det / worst * (np.sqrt(2.0) if d == 3 else 2.0 / np.sqrt(3.0))
    return np.nan_to_num(out, nan=0.0)


def worst_volume_ratio(mesh, u: np.ndarray, kernel: bool | None = None) -> tuple[int, float]:
    """(element, det(I + grad u)) of the element whose deformed volume ratio is smallest.

    The model is small-strain; a ratio <= 0 means the displacement folds that element.
    kernel: True takes the numba kernel, False its numpy twin (they agree to rounding, ~1e-16);
    None chooses by the mesh alone, numpy up to config.NUMPY_CHECK_MAX_ELEMENTS (the kernel's
    first call in a process costs more than a small check).  Never by what the process has
    imported before, so one call gives the same bits in every process: a caller that runs
    compiled kernels anyway (the runner's numba loop) says kernel=True, where it is 6x faster
    on the paper cube."""
    u = np.ascontiguousarray(u, float).ravel()
    if kernel is None:
        kernel = mesh.n_elem > config.NUMPY_CHECK_MAX_ELEMENTS
    if kernel:
        from ..kernels import _worst_volume_ratio
        e, det = _worst_volume_ratio(u, mesh.conn, mesh.grads)
        return int(e), float(det)
    d = mesh.dim
    F = np.einsum("eai,eaj->eij", u.reshape(-1, d)[mesh.conn], mesh.grads) + np.eye(d)
    if d == 3:
        det = (F[:, 0, 0] * (F[:, 1, 1] * F[:, 2, 2] - F[:, 1, 2] * F[:, 2, 1])
               - F[:, 0, 1] * (F[:, 1, 0] * F[:, 2, 2] - F[:, 1, 2] * F[:, 2, 0])
               + F[:, 0, 2] * (F[:, 1, 0] * F[:, 2, 1] - F[:, 1, 1] * F[:, 2, 0]))
    else:
        det = F[:, 0, 0] * F[:, 1, 1] - F[:, 0, 1] * F[:, 1, 0]
    e = int(np.argmin(det))
    return e, float(det[e])
