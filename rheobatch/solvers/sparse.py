"""The semi-implicit / quasi-static scheme on element kernels with sparse factorizations: any
body (layers, regions, imported meshes).

The system matrix of a step, S = M_ff / dt + sum_r (a2_lambda,r J_lambda,r + a2_mu,r J_mu,r)_ff
(r the regions, a2 summed over a region's branches), has one sparsity pattern per free-DOF
set.  The pattern, its region-restricted operators and its symbolic analysis are built once
per mesh, boundary conditions and free set (cached with the mesh); each distinct step size
then costs one numeric factorization, and each step one solve, O(nnz(L)).

Backends (solver.backend):
- "ldl": numba LDL^T with a geometric nested-dissection ordering; the whole run, solves
  included, stays inside one jitted call.  Small and medium meshes.
- "pardiso": MKL PARDISO through pypardiso (an optional extra), stepped from Python
  around the library solve; large meshes, where its parallel supernodal factorization is
  many times faster than a simplicial one.
- "superlu": scipy's SuperLU, stepped from Python: the fallback when pypardiso is absent.
Factors are kept only while a later segment still needs them, so at most one set of step
sizes per free set is in memory.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np

from .. import config
from ..errors import SimulationError
from ..kernels import implicit as ki
from ..kernels import ldl
from ..models.exact import A2
from . import common, ordering
from .base import SetOutput, SetStats

if TYPE_CHECKING:  # for the annotations; imported where used: a modal run needs no sparse matrix
    import scipy.sparse as sp

NAME = "sparse"


@dataclass(frozen=True, eq=False)
class LdlSymbolic:
    """The numba LDL^T's ordering and symbolic analysis of one free block."""

    perm: np.ndarray  # nested-dissection ordering (positions in free)
    Ap: np.ndarray  # upper triangle of the permuted block, CSC
    Ai: np.ndarray
    src: np.ndarray  # data position of each upper-triangle entry
    parent: np.ndarray
    Lnz: np.ndarray
    Lp: np.ndarray


@dataclass(frozen=True, eq=False)
class FreeSystem:
    """The free-free block of the stiffness pattern for one free set and region layout."""

    free: np.ndarray
    indptr: np.ndarray  # CSR of the full symmetric block
    indices: np.ndarray
    diag: np.ndarray  # positions of the diagonal entries in the data
    Jl: np.ndarray  # (n_region, nnz) J_lambda restricted to each region, on the pattern
    Jm: np.ndarray
    mesh: object = field(repr=False)

    @property
    def n(self) -> int:
        return len(self.free)

    @cached_property
    def ldl(self) -> LdlSymbolic:
        """Built on first use: a library backend (PARDISO, SuperLU) orders the block itself, and
        on large meshes the ordering and symbolic analysis cost as much as its factorization."""
        import scipy.sparse as sp
        perm = ordering.dof_ordering(self.mesh, self.free)
        nnz = len(self.indices)
        Q = sp.csr_matrix((np.arange(1, nnz + 1, dtype=np.float64), self.indices, self.indptr), shape=(self.n, self.n))
        U = sp.triu(Q[perm][:, perm], format="csc")
        U.sort_indices()
        Ap, Ai = U.indptr.astype(np.int64), U.indices.astype(np.int64)
        parent, Lnz, Lp = ldl.symbolic(Ap, Ai, self.n)
        return LdlSymbolic(perm=perm.astype(np.int64), Ap=Ap, Ai=Ai, src=U.data.astype(np.int64) - 1,
                           parent=parent, Lnz=Lnz, Lp=Lp)

    def data(self, a2: np.ndarray, mass_dt: np.ndarray | None) -> np.ndarray:
        """CSR data of S for per-region mode coefficients a2 (n_region, 2) and diagonal M/dt."""
        d = a2[:, 0] @ self.Jl + a2[:, 1] @ self.Jm
        if mass_dt is not None:
            d[self.diag] += mass_dt
        return d

    def csr(self, data: np.ndarray) -> sp.csr_matrix:
        import scipy.sparse as sp
        return sp.csr_matrix((data, self.indices, self.indptr), shape=(self.n, self.n))


def free_system(plan, free_id: int) -> FreeSystem:
    mesh = plan.mesh
    regions = plan.elem_region
    key = ("free-system", plan.bc_key(), free_id, regions.tobytes() if regions.max() > 0 else 0)
    return mesh.cached(key, lambda: _free_system(mesh, plan.free_sets[free_id], regions))


def _free_system(mesh, free: np.ndarray, regions: np.ndarray) -> FreeSystem:
    import scipy.sparse as sp
    indptr, indices, _ = mesh.pattern
    nnz = len(indices)
    # positions of the full pattern carried through the free-free slicing (1-based: no zeros
    # to drop)
    P = sp.csr_matrix((np.arange(1, nnz + 1, dtype=np.float64), indices, indptr), shape=(mesh.n_dof, mesh.n_dof))
    Pf = P[free][:, free].tocsr()
    Pf.sort_indices()
    pos = Pf.data.astype(np.int64) - 1
    n_reg = int(regions.max()) + 1
    Jl = np.empty((n_reg, len(pos)))
    Jm = np.empty((n_reg, len(pos)))
    for r in range(n_reg):
        w = 1.0 if n_reg == 1 else (regions == r).astype(float)
        Jl[r] = mesh.assemble_data(w, 0.0)[pos]
        Jm[r] = mesh.assemble_data(0.0, w)[pos]
    rows = np.repeat(np.arange(len(free)), np.diff(Pf.indptr))
    diag = np.flatnonzero(rows == Pf.indices)
    if len(diag) != len(free):  # pragma: no cover
        raise RuntimeError("internal: the free block lacks diagonal entries")
    return FreeSystem(free=free, indptr=Pf.indptr.astype(np.int64), indices=Pf.indices.astype(np.int64), diag=diag,
                      Jl=Jl, Jm=Jm, mesh=mesh)


def mode_a2(coef_seg: np.ndarray) -> np.ndarray:
    """(n_region, 2) a2 summed over branches, from one segment's table."""
    return coef_seg[:, :, :, A2].sum(axis=1)


def ldl_factor(fs: FreeSystem, data: np.ndarray, what: str):
    sy = fs.ldl
    Li, Lx, D, Dinv, npos = ldl.numeric(sy.Ap, sy.Ai, data[sy.src], sy.parent, sy.Lnz, sy.Lp)
    if npos != fs.n:
        raise SimulationError(f"{what}: system matrix is not positive definite (degenerate mesh or material)")
    return Li, Lx, Dinv


def choose_backend(plan) -> str:
    n = max(len(f) for f in plan.free_sets)
    if n <= config.LDL_MAX_FREE:
        return "ldl"
    from . import pardiso
    return "pardiso" if pardiso.available() else "superlu"


def applies(plan, materials) -> str | None:
    """Any body: element kernels take every region and branch layout."""
    return None


def run_set(plan, material, out: SetOutput) -> SetStats:
    """One material on the step plan of rheobatch.steps (see solvers.base); the backend
    (choose_backend) depends only on the plan, so every set of a batch takes the same."""
    backend = choose_backend(plan)
    mass = common.lumped_mass(plan, material) if plan.inertia else None

    def segments(segs, coef):
        # every run of a doubling check writes its displacements straight into out.disp (the
        # kept run is the last one): no second history in memory on a large mesh
        rec = common.Record(plan.record_dofs, np.zeros(len(plan.times)), np.zeros_like(out.forces), out.disp,
                            out.rows)
        stats = _run_segments(plan, material, segs, coef, mass, out.extrapolate, rec, backend)
        return rec.t_out, stats, _Written(plan, rec.f_out)

    return common.run_stepped(plan, material, out, segments, label=f"{NAME} ({backend})")


def _run_segments(plan, material, segs, coef, mass, extrapolate: bool, rec, backend: str) -> dict:
    """One material through all segments; fills rec (kernels.types.Record).  Returns the
    factorization record {factorizations, factor_time_s, backend}."""
    mdl = common.Model(coef, plan.elem_region, material.slots(plan.effects)[0])
    steps = common.steps_arrays(plan, segs)
    st = common.state(plan, material)
    mesh = plan.mesh
    nmax = max(len(f) for f in plan.free_sets)
    w = ki.work(mesh.n_elem, mesh.n_dof, mesh.dim, nmax)
    geo = common.geometry(mesh)
    m = mass if mass is not None else np.zeros(0)
    keys = [(s.free_id, s.dt) for s in segs]
    stats = dict(backend=backend, factorizations=0, factor_time_s=0.0)
    if backend == "ldl":
        t0 = time.perf_counter()
        fac, seg_fac = _ldl_factors(plan, segs, mdl.coef, mass, keys)
        stats.update(factorizations=len(fac.n), factor_time_s=time.perf_counter() - t0)
        ki._run(geo, mdl, steps, fac, seg_fac, m, extrapolate, st, rec, w)
    else:
        _stepped(plan, segs, mdl, steps, mass, m, extrapolate, st, rec, w, geo, keys, backend, stats)
    return stats


def _ldl_factors(plan, segs, coef, mass, keys):
    uniq: dict = {}
    for i, k in enumerate(keys):
        uniq.setdefault(k, i)
    parts = []
    for (fid, dt), i in uniq.items():
        fs = free_system(plan, fid)
        data = fs.data(mode_a2(coef[i]), None if mass is None else mass[fs.free] / dt)
        Li, Lx, Dinv = ldl_factor(fs, data, f"segment {segs[i].name}")
        parts.append((fs, Li, Lx, Dinv))
    n = np.array([p[0].n for p in parts], np.int64)
    perm_ptr = np.concatenate([[0], np.cumsum(n)]).astype(np.int64)
    Lp_ptr = np.concatenate([[0], np.cumsum(n + 1)]).astype(np.int64)
    L_ptr = np.concatenate([[0], np.cumsum([len(p[1]) for p in parts])]).astype(np.int64)
    fac = ki.Factors(n=n, perm_ptr=perm_ptr, perm=np.concatenate([p[0].ldl.perm for p in parts]),
                     Lp_ptr=Lp_ptr, Lp=np.concatenate([p[0].ldl.Lp for p in parts]),
                     L_ptr=L_ptr, Li=np.concatenate([p[1] for p in parts]), Lx=np.concatenate([p[2] for p in parts]),
                     Dinv=np.concatenate([p[3] for p in parts]))
    index = {k: j for j, k in enumerate(uniq)}
    return fac, np.array([index[k] for k in keys], np.int64)


class _LibraryFactor:
    """A factorization by a library, solving one right-hand side at a time (SuperLU here;
    PARDISO through solvers.pardiso)."""

    def __init__(self, A: sp.csr_matrix, backend: str, what: str):
        from scipy.sparse.linalg import splu
        self.backend = backend
        try:
            self.lu = splu(A.tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                           options=dict(SymmetricMode=True))
        except RuntimeError as e:
            raise SimulationError(f"{what}: system matrix is singular ({e})") from None

    def solve(self, b: np.ndarray, out: np.ndarray) -> None:
        out[:] = self.lu.solve(b)


class _PardisoFactors:
    """PARDISO factors of a run, one analysis per free set (kept with the mesh), at most as
    many numeric factors alive as config.MAX_FACTOR_BYTES allows: when a new one would pass it,
    the one needed farthest in the future is dropped (and refactored if it is needed again)."""

    def __init__(self, plan, keys):
        self.plan = plan
        self.keys = keys
        self.patterns = {}
        self.alive = []

    def pattern(self, fid):
        from . import pardiso
        if fid not in self.patterns:
            fs = free_system(self.plan, fid)
            self.patterns[fid] = pardiso.PardisoPattern(fs.indptr, fs.indices, f"free set {fid}")
        return self.patterns[fid]

    def ensure(self, s, key, data):
        pat = self.pattern(key[0])
        if key in pat.slots:
            return False
        nnz = pat.factor_nonzeros()
        if nnz > 0:
            limit = max(1, int(config.MAX_FACTOR_BYTES // (12 * nnz)))
            while len(self.alive) >= limit:
                future = {k: next((i for i in range(s, len(self.keys)) if self.keys[i] == k), 10**9)
                          for k in self.alive}
                victim = max(future, key=future.get)
                self.patterns[victim[0]].drop(victim)
                self.alive.remove(victim)
        pat.factor(key, data)
        self.alive.append(key)
        return True

    def solve(self, key, b, x):
        self.patterns[key[0]].solve(key, b, x)

    def close(self):
        for p in self.patterns.values():
            p.close()


def _stepped(plan, segs, mdl, steps, mass, m, extrapolate, st, rec, w, geo, keys, backend, stats):
    """The run stepped from Python around a library solve; factors live while needed."""
    last_use = {k: i for i, k in enumerate(keys)}
    live: dict = {}
    par = _PardisoFactors(plan, keys) if backend == "pardiso" else None
    ki._initial(geo, mdl, st, rec, w)
    t = 0.0
    dt_prev = 1.0
    io = 1
    try:
        for s, seg in enumerate(segs):
            k = keys[s]
            fs = free_system(plan, seg.free_id)
            t0 = time.perf_counter()
            made = False
            if par is not None:
                if k not in par.patterns.get(k[0], _NoSlots).slots:
                    data = fs.data(mode_a2(mdl.coef[s]), None if mass is None else mass[fs.free] / seg.dt)
                    made = par.ensure(s, k, data)
            elif k not in live:
                data = fs.data(mode_a2(mdl.coef[s]), None if mass is None else mass[fs.free] / seg.dt)
                live[k] = _LibraryFactor(fs.csr(data), backend, f"segment {seg.name}")
                made = True
            if made:
                stats["factorizations"] += 1
                stats["factor_time_s"] += time.perf_counter() - t0
            nf = len(seg.free)
            rhs, sol = w.rhs[:nf], w.sol[:nf]
            solve = (lambda b, x, k=k: par.solve(k, b, x)) if par is not None else live[k].solve
            for n in range(seg.n_steps):
                ki._begin(geo, mdl, steps, m, s, n, st, w)
                solve(rhs, sol)
                io = ki._end(geo, mdl, steps, s, n, extrapolate, st, rec, w, io, t, dt_prev)
                dt_prev = seg.dt
            t += seg.n_steps * seg.dt
            for kk in [kk for kk in live if last_use[kk] <= s]:
                del live[kk]
    finally:
        if par is not None:
            par.close()
    return io


class _Written:
    """A sparse run's records (solvers.common.run_stepped): its forces, and its displacements
    already in place."""

    def __init__(self, plan, forces: np.ndarray):
        self.plan, self.forces = plan, forces

    def total(self) -> np.ndarray:
        d = self.plan.mesh.dim
        return self.forces.reshape(len(self.forces), -1, d)[:, :, self.plan.scene.boundary.axis].sum(axis=1)

    def fill(self, f_out: np.ndarray, u_out: np.ndarray) -> None:
        f_out[...] = self.forces


class _NoSlots:
    slots: dict = {}
