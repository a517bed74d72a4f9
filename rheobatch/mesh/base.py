"""The Mesh: a linear simplex mesh with named node sets and cell sets, its geometry, the two
Lame operators, and the per-mesh cache of everything derived from it.

A Mesh is immutable (its arrays are read-only) and shared by every scene built on it, so
derived quantities (geometry, assembled operators, elastic patterns, modal bases,
factorizations) are cached on the mesh itself, keyed by what else they depend on
(boundary conditions, Poisson ratio, step).  `fingerprint` identifies the mesh's content.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from functools import cached_property
from types import MappingProxyType
from typing import TYPE_CHECKING

import numpy as np

from .._cache import LRU
from . import geometry
from .geometry import STRAIN_W

if TYPE_CHECKING:  # for the annotations; imported where used: a modal run needs no sparse matrix
    import scipy.sparse as sp


def _readonly(a: np.ndarray, dtype) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=dtype)
    if a.flags.writeable and a.base is not None:
        a = a.copy()
    a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class Mesh:
    """coords (n_nodes, dim) [m]; conn (n_elem, dim + 1) node indices (0-based, positively
    oriented); thickness [m] multiplies every element integral in 2D (plane strain).

    node_sets: name -> sorted node indices (the box generators define "bottom" and "top";
    imported meshes carry their physical groups).  cell_sets: name -> sorted element
    indices (regions, layers).  node_ids: the node numbers of the source file (default
    0..n_nodes-1), written to outputs so results join back to the file."""

    coords: np.ndarray
    conn: np.ndarray
    thickness: float = 1.0
    node_sets: dict = field(default_factory=dict)
    cell_sets: dict = field(default_factory=dict)
    node_ids: np.ndarray | None = None
    source: str = "generated"
    cache: LRU = field(default_factory=lambda: LRU(64), repr=False, compare=False)

    def __post_init__(self):
        set_ = object.__setattr__
        set_(self, "coords", _readonly(self.coords, np.float64))
        set_(self, "conn", _readonly(self.conn, np.int64))
        set_(self, "node_sets", MappingProxyType({k: _readonly(np.unique(v), np.int64)
                                                  for k, v in dict(self.node_sets).items()}))
        set_(self, "cell_sets", MappingProxyType({k: _readonly(np.unique(v), np.int64)
                                                  for k, v in dict(self.cell_sets).items()}))
        ids = np.arange(self.n_nodes) if self.node_ids is None else self.node_ids
        set_(self, "node_ids", _readonly(ids, np.int64))

    # ------------------------------------------------------------ sizes
    @property
    def dim(self) -> int:
        """2 (triangles, plane strain) or 3 (tetrahedra)."""
        return self.coords.shape[1]

    @property
    def n_nodes(self) -> int:
        """Number of nodes."""
        return self.coords.shape[0]

    @property
    def n_elem(self) -> int:
        """Number of elements."""
        return self.conn.shape[0]

    @property
    def n_dof(self) -> int:
        """Number of degrees of freedom (n_nodes * dim), node-major."""
        return self.n_nodes * self.dim

    @property
    def n_strain(self) -> int:
        """Number of strain components per element (3 in 2D, 6 in 3D)."""
        return len(STRAIN_W[self.dim])

    def extent(self, axis: int = 1) -> float:
        """Size of the body along an axis [m]."""
        c = self.coords[:, axis]
        return float(c.max() - c.min())

    @property
    def height(self) -> float:
        """Extent along y [m] (the default push axis)."""
        return self.extent(1)

    @cached_property
    def fingerprint(self) -> str:
        """Hash of the content (coordinates, connectivity, thickness, sets, node ids)."""
        h = hashlib.sha256()
        for a in (self.coords, self.conn, self.node_ids):
            h.update(a.tobytes())
            h.update(str(a.shape).encode())
        h.update(repr(float(self.thickness)).encode())
        for kind, sets in (("n", self.node_sets), ("c", self.cell_sets)):
            for k in sorted(sets):
                h.update(f"{kind}:{k}".encode())
                h.update(sets[k].tobytes())
        return h.hexdigest()[:20]

    def cached(self, key, make):
        """A derived quantity kept with the mesh (LRU), keyed by what else it depends on."""
        return self.cache.get(key, make)

    # ------------------------------------------------------------ sets
    def node_set(self, name: str) -> np.ndarray:
        """Sorted node indices of a named set; KeyError naming the sets the mesh has."""
        if name not in self.node_sets:
            have = ", ".join(sorted(self.node_sets)) or "none"
            raise KeyError(f"no node set {name!r} (the mesh has: {have})")
        return self.node_sets[name]

    @property
    def bottom_nodes(self) -> np.ndarray:
        """The "bottom" node set (or the nodes at minimum y when the mesh has none)."""
        if "bottom" in self.node_sets:
            return self.node_sets["bottom"]
        return self._side(1, "min")

    @property
    def top_nodes(self) -> np.ndarray:
        """The "top" node set (or the nodes at maximum y when the mesh has none)."""
        if "top" in self.node_sets:
            return self.node_sets["top"]
        return self._side(1, "max")

    def _side(self, axis: int, side: str, tol: float | None = None) -> np.ndarray:
        c = self.coords[:, axis]
        ref = c.min() if side == "min" else c.max()
        tol = 1e-12 * max(1.0, self.extent(axis)) if tol is None else tol
        return np.flatnonzero(np.abs(c - ref) <= tol)

    @cached_property
    def surface_nodes(self) -> np.ndarray:
        """Nodes on the outer surface (faces of exactly one element): what a 3D scanner sees."""
        nen = self.conn.shape[1]
        faces = np.sort(np.concatenate([np.delete(self.conn, k, axis=1) for k in range(nen)]), axis=1)
        uniq, counts = np.unique(faces, axis=0, return_counts=True)
        out = np.unique(uniq[counts == 1])
        out.flags.writeable = False
        return out

    # ------------------------------------------------------------ geometry
    @cached_property
    def _geometry(self):
        g, v = geometry.element_geometry(self.coords, self.conn, self.thickness)
        g.flags.writeable = False
        v.flags.writeable = False
        return g, v

    @property
    def grads(self) -> np.ndarray:
        """(n_elem, dim + 1, dim) shape-function gradients [1/m]."""
        return self._geometry[0]

    @property
    def vol(self) -> np.ndarray:
        """(n_elem,) element volumes [m^3] (2D: area * thickness)."""
        return self._geometry[1]

    @cached_property
    def lumped_volume(self) -> np.ndarray:
        """(n_nodes,) share of element volume carried by each node [m^3]."""
        out = np.bincount(self.conn.ravel(), weights=np.repeat(self.vol / (self.dim + 1), self.dim + 1),
                          minlength=self.n_nodes)
        out.flags.writeable = False
        return out

    @cached_property
    def local_operators(self):
        """Per-element J_lambda^e = V b b^T and J_mu^e = 2 V Bs^T W Bs, shape (n_elem, nloc, nloc)."""
        jl, jm = geometry.local_operators(self.grads, self.vol, kernel=self._kernel_assembly)
        jl.flags.writeable = False
        jm.flags.writeable = False
        return jl, jm

    @cached_property
    def elem_dofs(self) -> np.ndarray:
        """(n_elem, nloc) global DOF ids of each element, node-major."""
        d = self.dim
        out = (self.conn[:, :, None] * d + np.arange(d)[None, None, :]).reshape(self.n_elem, -1)
        out.flags.writeable = False
        return out

    # ------------------------------------------------------------ assembly
    @cached_property
    def pattern(self):
        """(indptr, indices, emap): the CSR pattern of the assembled DOF graph, and for every
        element-matrix entry (n_elem * nloc * nloc, element-major) its position in the CSR
        data, so any weighted sum of element matrices assembles by one bincount."""
        if self._kernel_assembly:
            from ..kernels.assembly import _pattern
            out = _pattern(np.ascontiguousarray(self.conn, dtype=np.int64), self.n_nodes, self.dim)
        else:
            out = _sorted_pattern(self.elem_dofs, self.n_dof)
        for a in out:
            a.flags.writeable = False
        return out

    @property
    def _kernel_assembly(self) -> bool:
        from ..config import KERNEL_ASSEMBLY_MIN_ENTRIES
        return self.n_elem * (self.conn.shape[1] * self.dim) ** 2 >= KERNEL_ASSEMBLY_MIN_ENTRIES

    def assemble_data(self, w_lambda, w_mu) -> np.ndarray:
        """CSR data (on `pattern`) of sum_e (w_lambda_e J_lambda^e + w_mu_e J_mu^e); the weights
        are scalars or (n_elem,) arrays."""
        jl, jm = self.local_operators
        ne = self.n_elem
        wl = np.broadcast_to(np.asarray(w_lambda, float), (ne,))
        wm = np.broadcast_to(np.asarray(w_mu, float), (ne,))
        if self._kernel_assembly:
            from ..kernels.assembly import _assemble
            return _assemble(self.pattern[2], jl.reshape(-1), jm.reshape(-1), np.ascontiguousarray(wl),
                             np.ascontiguousarray(wm), len(self.pattern[1]))
        vals = wl[:, None, None] * jl + wm[:, None, None] * jm
        return np.bincount(self.pattern[2], weights=vals.ravel(), minlength=len(self.pattern[1]))

    def assemble(self, w_lambda, w_mu) -> sp.csr_matrix:
        """Assembled sum_e (w_lambda_e J_lambda^e + w_mu_e J_mu^e) as a sparse matrix."""
        import scipy.sparse as sp  # here, not at the top: a modal run needs no sparse matrix
        indptr, indices, _ = self.pattern
        return sp.csr_matrix((self.assemble_data(w_lambda, w_mu), indices.copy(), indptr.copy()),
                             shape=(self.n_dof, self.n_dof))

    @cached_property
    def _dense_pattern(self):
        """(flat index, J_lambda values, J_mu values) of the assembled nonzeros."""
        indptr, indices, _ = self.pattern
        rows = np.repeat(np.arange(self.n_dof), np.diff(indptr))
        idx = rows * self.n_dof + indices
        out = (idx, self.assemble_data(1.0, 0.0), self.assemble_data(0.0, 1.0))
        for a in out:
            a.flags.writeable = False
        return out

    def assemble_dense(self, w_lambda: float, w_mu: float) -> np.ndarray:
        """Dense w_lambda J_lambda + w_mu J_mu (uniform weights), for the few-hundred-DOF meshes
        where dense slicing beats sparse indexing.  A new pair of weights only scales two
        vectors."""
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
        """Sparse B_theta (n_elem x n_dof) and B_eps (n_elem*n_strain x n_dof); see
        geometry.strain_operators."""
        return geometry.strain_operators(self.grads, self.elem_dofs, self.n_dof)

    def quality(self) -> np.ndarray:
        """(n_elem,) shape quality in [0, 1] (geometry.quality)."""
        return geometry.quality(self.coords, self.conn)

    def describe(self) -> str:
        """One line for a run's summary: the dimension (and a 2D mesh's plane-strain thickness,
        which scales every force), the element and node counts and the source."""
        if self.dim == 2:
            kind = f"2D plane strain, {self.thickness:g} m thick (mesh.thickness), {self.n_elem} triangles"
        else:
            kind = f"3D, {self.n_elem} tetrahedra"
        return f"mesh: {kind}, {self.n_nodes} nodes ({self.source})"

    def with_sets(self, node_sets: dict | None = None, cell_sets: dict | None = None) -> Mesh:
        """A copy with more named sets (same coordinates and connectivity)."""
        return Mesh(self.coords, self.conn, self.thickness, {**self.node_sets, **(node_sets or {})},
                    {**self.cell_sets, **(cell_sets or {})}, self.node_ids, self.source)


def oriented(coords: np.ndarray, conn: np.ndarray) -> tuple[np.ndarray, int]:
    """(conn, n_flipped): two vertices swapped where needed so every element has positive
    signed volume."""
    neg = geometry.signed_volumes(coords, conn) < 0
    out = np.array(conn, dtype=np.int64, copy=True)
    out[neg, 1], out[neg, 2] = conn[neg, 2], conn[neg, 1]
    return out, int(neg.sum())


def _sorted_pattern(dofs: np.ndarray, n_dof: int):
    """The pattern by sorting every element-matrix entry's (row, column) key: numpy only, for
    small meshes (kernels/assembly.py builds the same arrays from the node adjacency)."""
    nloc = dofs.shape[1]
    rows = np.repeat(dofs, nloc, axis=1).ravel()
    cols = np.tile(dofs, (1, nloc)).ravel()
    uniq, emap = np.unique(rows * n_dof + cols, return_inverse=True)
    indptr = np.zeros(n_dof + 1, np.int64)
    np.add.at(indptr, uniq // n_dof + 1, 1)
    return np.cumsum(indptr), (uniq % n_dof).astype(np.int64), emap.ravel().astype(np.int64)
