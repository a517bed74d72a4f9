"""Structured simplex meshes and their element geometry.

Conventions (used everywhere in rheobatch):
- y (axis 1) is the vertical push axis; the bottom face is y = 0, the top y = H.
- 3D node (i, j, k) has id i + nx * (j + ny * k); 2D node (i, j) has id i + nx * j.
- DOF of node n along axis a is n * dim + a.
- Strain components are stored in Voigt order with tensor (not engineering)
  shear: 3D (xx, yy, zz, xy, yz, xz), 2D plane strain (xx, yy, xy).  STRAIN_W
  holds the weights that turn a component sum into the double contraction
  eps:eps (1 for normal, 2 for shear components).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from itertools import permutations

import numpy as np
import scipy.sparse as sp

STRAIN_I = {2: np.array([0, 1, 0]), 3: np.array([0, 1, 2, 0, 1, 0])}
STRAIN_J = {2: np.array([0, 1, 1]), 3: np.array([0, 1, 2, 1, 2, 2])}
STRAIN_W = {2: np.array([1.0, 1.0, 2.0]), 3: np.array([1.0, 1.0, 1.0, 2.0, 2.0, 2.0])}


@dataclass(frozen=True, eq=False)
class Mesh:
    """A simplex mesh with precomputed linear-element geometry.

    coords: (n_nodes, dim) initial positions [m]; conn: (n_elem, dim + 1) node ids.
    thickness [m] multiplies every element integral in 2D (plane strain).
    """

    coords: np.ndarray
    conn: np.ndarray
    thickness: float = 1.0

    def __post_init__(self):
        # meshes are shared between scenes (scene._mesh): nothing may change them in place
        for a in (self.coords, self.conn):
            a.flags.writeable = False

    @property
    def dim(self) -> int:
        return self.coords.shape[1]

    @property
    def n_nodes(self) -> int:
        return self.coords.shape[0]

    @property
    def n_elem(self) -> int:
        return self.conn.shape[0]

    @property
    def n_dof(self) -> int:
        return self.n_nodes * self.dim

    @property
    def n_strain(self) -> int:
        return len(STRAIN_W[self.dim])

    @property
    def height(self) -> float:
        return float(self.coords[:, 1].max() - self.coords[:, 1].min())

    @cached_property
    def _geometry(self):
        return _frozen(element_geometry(self.coords, self.conn, self.thickness))

    @property
    def grads(self) -> np.ndarray:
        """(n_elem, dim + 1, dim) shape-function gradients [1/m]."""
        return self._geometry[0]

    @property
    def vol(self) -> np.ndarray:
        """(n_elem,) element volumes [m^3] (2D: area * thickness)."""
        return self._geometry[1]

    @cached_property
    def bottom_nodes(self) -> np.ndarray:
        y = self.coords[:, 1]
        return np.flatnonzero(np.isclose(y, y.min(), rtol=0, atol=1e-12 * max(1.0, self.height)))

    @cached_property
    def top_nodes(self) -> np.ndarray:
        y = self.coords[:, 1]
        return np.flatnonzero(np.isclose(y, y.max(), rtol=0, atol=1e-12 * max(1.0, self.height)))

    @cached_property
    def lumped_volume(self) -> np.ndarray:
        """(n_nodes,) share of element volume carried by each node [m^3]."""
        out = np.zeros(self.n_nodes)
        np.add.at(out, self.conn.ravel(), np.repeat(self.vol / (self.dim + 1), self.dim + 1))
        return out

    @cached_property
    def local_operators(self):
        """Per-element J_lambda^e = V b b^T and J_mu^e = 2 V Bs^T W Bs, shape (n_elem, nloc, nloc)."""
        return _frozen(local_operators(self.grads, self.vol))

    @cached_property
    def elem_dofs(self) -> np.ndarray:
        """(n_elem, nloc) global DOF ids of each element, node-major."""
        d = self.dim
        return (self.conn[:, :, None] * d + np.arange(d)[None, None, :]).reshape(self.n_elem, -1)

    def assemble(self, w_lambda: np.ndarray | float, w_mu: np.ndarray | float) -> sp.csr_matrix:
        """Assembled sum_e (w_lambda_e J_lambda^e + w_mu_e J_mu^e) as a sparse matrix."""
        jl, jm = self.local_operators
        wl = np.broadcast_to(np.asarray(w_lambda, float), (self.n_elem,))
        wm = np.broadcast_to(np.asarray(w_mu, float), (self.n_elem,))
        data = wl[:, None, None] * jl + wm[:, None, None] * jm
        dofs = self.elem_dofs
        nloc = dofs.shape[1]
        rows = np.repeat(dofs, nloc, axis=1).ravel()
        cols = np.tile(dofs, (1, nloc)).ravel()
        return sp.csr_matrix((data.ravel(), (rows, cols)), shape=(self.n_dof, self.n_dof))

    @cached_property
    def _dense_index(self) -> np.ndarray:
        dofs = self.elem_dofs
        return (dofs[:, :, None] * self.n_dof + dofs[:, None, :]).ravel()

    @cached_property
    def _dense_pattern(self):
        """(flat index, J_lambda values, J_mu values) of the assembled nonzeros."""
        jl, jm = self.local_operators
        idx, inv = np.unique(self._dense_index, return_inverse=True)
        return _frozen((idx, np.bincount(inv, weights=jl.ravel()), np.bincount(inv, weights=jm.ravel())))

    def assemble_dense(self, w_lambda: float, w_mu: float) -> np.ndarray:
        """Dense w_lambda J_lambda + w_mu J_mu (uniform weights), for the few-hundred-DOF
        meshes where dense slicing beats sparse indexing.  The element sums are done once
        per mesh; a new pair of weights only scales two vectors."""
        idx, vl, vm = self._dense_pattern
        n = self.n_dof
        K = np.zeros(n * n)
        K[idx] = w_lambda * vl + w_mu * vm
        return K.reshape(n, n)

    @cached_property
    def J_lambda(self) -> sp.csr_matrix:
        return self.assemble(1.0, 0.0)

    @cached_property
    def J_mu(self) -> sp.csr_matrix:
        return self.assemble(0.0, 1.0)

    def strain_operators(self):
        """Sparse B_theta (n_elem x n_dof) and B_eps (n_elem*n_strain x n_dof).

        theta_e = (B_theta u)_e, eps_e,c = (B_eps u)_{e*n_strain + c}.  Built
        from the same gradients but independently of the kernels, so the
        reference integrator is a second method for the tests.
        """
        d, ne, ns = self.dim, self.n_elem, self.n_strain
        g = self.grads
        dofs = self.elem_dofs
        nen = d + 1
        rows_t = np.repeat(np.arange(ne), nen * d)
        bt = sp.csr_matrix((g.reshape(ne, -1).ravel(), (rows_t, dofs.ravel())), shape=(ne, self.n_dof))
        rows, cols, vals = [], [], []
        for c, (i, j) in enumerate(zip(STRAIN_I[d], STRAIN_J[d])):
            for a in range(nen):
                r = np.arange(ne) * ns + c
                if i == j:
                    rows.append(r); cols.append(dofs[:, a * d + i]); vals.append(g[:, a, i])
                else:
                    rows.append(r); cols.append(dofs[:, a * d + i]); vals.append(0.5 * g[:, a, j])
                    rows.append(r); cols.append(dofs[:, a * d + j]); vals.append(0.5 * g[:, a, i])
        be = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                           shape=(ne * ns, self.n_dof))
        return bt, be


def _frozen(arrays):
    for a in arrays:
        a.flags.writeable = False
    return arrays


def worst_volume_ratio(mesh: "Mesh", u: np.ndarray) -> tuple[int, float]:
    """(element, det(I + grad u)) of the element whose deformed volume ratio is smallest.

    The model is small-strain; a ratio <= 0 means the displacement folds that element."""
    from .kernels import _worst_volume_ratio
    e, det = _worst_volume_ratio(np.ascontiguousarray(u, float).ravel(), mesh.conn, mesh.grads)
    return int(e), float(det)


def element_geometry(coords: np.ndarray, conn: np.ndarray, thickness: float = 1.0):
    """Gradients (n_elem, dim+1, dim) and volumes (n_elem,) of linear simplices."""
    x = coords[conn]  # (ne, nen, dim)
    d = coords.shape[1]
    D = np.swapaxes(x[:, 1:, :] - x[:, :1, :], 1, 2)  # columns are edge vectors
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


def local_operators(grads: np.ndarray, vol: np.ndarray):
    ne, nen, d = grads.shape
    b = grads.reshape(ne, nen * d)
    jl = vol[:, None, None] * b[:, :, None] * b[:, None, :]
    ns = len(STRAIN_W[d])
    Bs = np.zeros((ne, ns, nen * d))
    for c, (i, j) in enumerate(zip(STRAIN_I[d], STRAIN_J[d])):
        for a in range(nen):
            if i == j:
                Bs[:, c, a * d + i] += grads[:, a, i]
            else:
                Bs[:, c, a * d + i] += 0.5 * grads[:, a, j]
                Bs[:, c, a * d + j] += 0.5 * grads[:, a, i]
    W = STRAIN_W[d]
    jm = 2.0 * vol[:, None, None] * np.einsum("eci,c,ecj->eij", Bs, W, Bs)
    return jl, jm


def box3d(nx: int, ny: int, nz: int, hx: float, hy: float, hz: float) -> Mesh:
    """nx x ny x nz nodes, every cube cut into 6 tetrahedra along its main diagonal."""
    i, j, k = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    nid = lambda a, b, c: a + nx * (b + ny * c)  # noqa: E731
    coords = np.zeros((nx * ny * nz, 3))
    ids = nid(i, j, k).ravel()
    coords[ids, 0] = i.ravel() * hx
    coords[ids, 1] = j.ravel() * hy
    coords[ids, 2] = k.ravel() * hz
    ci, cj, ck = np.meshgrid(np.arange(nx - 1), np.arange(ny - 1), np.arange(nz - 1), indexing="ij")
    ci, cj, ck = ci.ravel(), cj.ravel(), ck.ravel()
    tets = []
    eye = np.eye(3, dtype=int)
    for p in permutations(range(3)):
        path = [np.zeros(3, int), eye[p[0]], eye[p[0]] + eye[p[1]], np.ones(3, int)]
        tets.append(np.stack([nid(ci + o[0], cj + o[1], ck + o[2]) for o in path], axis=1))
    # cube-major order so that elements of one cube are neighbours in memory
    conn = np.stack(tets, axis=1).reshape(-1, 4)
    return _oriented(Mesh(coords, conn))


def rect2d(nx: int, ny: int, hx: float, hy: float, diagonal: str = "up", thickness: float = 1.0) -> Mesh:
    """nx x ny nodes, every square cut into 2 triangles (diagonal 'up' = (0,0)-(1,1), 'down' = (1,0)-(0,1))."""
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    coords = np.zeros((nx * ny, 2))
    ids = (i + nx * j).ravel()
    coords[ids, 0] = i.ravel() * hx
    coords[ids, 1] = j.ravel() * hy
    ci, cj = np.meshgrid(np.arange(nx - 1), np.arange(ny - 1), indexing="ij")
    ci, cj = ci.ravel(), cj.ravel()
    n00, n10, n01, n11 = ci + nx * cj, ci + 1 + nx * cj, ci + nx * (cj + 1), ci + 1 + nx * (cj + 1)
    if diagonal == "up":
        tris = [np.stack([n00, n10, n11], 1), np.stack([n00, n11, n01], 1)]
    elif diagonal == "down":
        tris = [np.stack([n00, n10, n01], 1), np.stack([n10, n11, n01], 1)]
    else:
        raise ValueError("mesh.diagonal: must be 'up' or 'down'")
    conn = np.stack(tris, axis=1).reshape(-1, 3)
    return _oriented(Mesh(coords, conn, thickness))


def _oriented(mesh: Mesh) -> Mesh:
    """Swap two vertices where needed so every element has positive signed volume."""
    x = mesh.coords[mesh.conn]
    D = np.swapaxes(x[:, 1:, :] - x[:, :1, :], 1, 2)
    neg = np.linalg.det(D) < 0
    conn = mesh.conn.copy()
    conn[neg, 1], conn[neg, 2] = mesh.conn[neg, 2], mesh.conn[neg, 1]
    return Mesh(np.ascontiguousarray(mesh.coords), np.ascontiguousarray(conn, dtype=np.int64), mesh.thickness)
