"""A modal run's records and what is formed from them (solvers.modal): the support forces and
displacements as linear maps of the modal records, formed for the run that is kept; the
history as copies of its records until it is read (ModalHistory); and each thread's reused
record buffers and work arrays (fresh arrays of a paper cube's size cost more in page faults
than the time loop that fills them).
"""
from __future__ import annotations

import threading

import numpy as np

from ..kernels.types import ModalRecord
from .common import phase_end_indices


def nodal(proj: tuple, Q: np.ndarray, out: np.ndarray | None = None, compiled: bool = False) -> np.ndarray:
    """Interior nodal values Q Phi^T (rows, nI) of modal coordinates Q (rows, nI) of a basis
    (its projection (I, T, Phi, mirror): Basis.projection), written into out[:, I] when out
    (rows, ndof) is given; with a mirror symmetry as two half-size products (Phi is
    block-structured).  Q with only the even modes' columns (Q.shape[1] == n_even: a symmetric
    run) takes the even product alone, its columns written by a numba kernel when `compiled`
    (the numba time loop ran: numba is loaded)."""
    I, _, Phi, mirror = proj
    cols = I if out is not None else np.arange(len(I))
    if out is None:
        out = np.empty((Q.shape[0], len(I)))
    if mirror is None:
        out[:, cols] = Q @ Phi.T
        return out
    fixed, pair, image, s, ve, vo = mirror
    ne, nf = ve.shape[1], len(fixed)
    Ue = Q[:, :ne] @ ve.T
    r = np.sqrt(0.5)
    if Q.shape[1] == ne and compiled and out.strides[1] == out.itemsize:
        from ..kernels.modal import _even_nodal
        _even_nodal(Ue, nf, cols[fixed], s[fixed], cols[pair], r * s[pair], cols[image], r * s[image], out)
        return out
    E = Ue[:, nf:]
    out[:, cols[fixed]] = Ue[:, :nf] * s[fixed]
    if Q.shape[1] == ne:
        out[:, cols[pair]] = E * (r * s[pair])
        out[:, cols[image]] = E * (r * s[image])
        return out
    Uo = Q[:, ne:] @ vo.T
    out[:, cols[pair]] = (E + Uo) * (r * s[pair])
    out[:, cols[image]] = (E - Uo) * (r * s[image])
    return out


class ModalHistory:
    """One run's displacement history as copies of its modal records (SetStats.history): parts
    [(Basis.projection, modal coordinates Q (rows, n), plate displacements uT (rows, nT), first
    global record)], one per basis stepped.  into() is _Records.fill's product for a kept
    history, on the same rows in the same order, so the bits are the eager history's."""

    def __init__(self, parts: list, compiled: bool):
        self.parts, self.compiled = parts, compiled

    def finite(self) -> bool:
        """Whether every record is finite (the runner's check of a kept history: a non-finite
        record projects to a non-finite row, a finite one to a finite row)."""
        return all(np.isfinite(Q).all() and np.isfinite(uT).all() for _, Q, uT, _ in self.parts)

    def into(self, u: np.ndarray) -> None:
        """Every record's displacements into u (nt, ndof: zeroed, C-contiguous); the phase ends
        among them are the caller's to overwrite with the run's own (result.Deferred)."""
        for proj, Q, uT, g0 in self.parts:
            view = u[g0:g0 + len(Q)]
            nodal(proj, Q, view, self.compiled)
            view[:, proj[1]] = uT


_SCRATCH = threading.local()
SCRATCH_MAX_BYTES = 32 * 2**20  # per thread: a paper cube's records take 1.4 MB


def _scratch(name: str, shape: tuple) -> np.ndarray:
    """This thread's work array `name` of `shape`, reused by its next run (a fresh one of a few
    hundred kB costs page faults); its content lives until the thread asks for it again."""
    pool = getattr(_SCRATCH, "work", None)
    if pool is None:
        pool = _SCRATCH.work = {}
    a = pool.get((name, shape))
    if a is None:
        if len(pool) >= 16:  # a thread running many plans keeps the last few shapes
            pool.clear()
        a = pool[name, shape] = np.empty(shape)
    return a


def _record_buffers(k: int, n_rec: int, n: int, nT: int) -> ModalRecord:
    """The kernel's record arrays of stretch k, this thread's own and reused by its next run
    (fresh arrays of this size cost more in the allocator and page faults than the time loop
    that fills them).  Safe because a run's records live only until the next run of the
    thread: a step-doubling check takes each run's total force before the next run starts and
    fills the outputs from the last run alone (steps.run_checked), a deferred history copies
    the records it keeps, and the sets of a batch run one after another on each thread."""
    key = (k, n_rec, n, nT)
    pool = getattr(_SCRATCH, "pool", None)
    if pool is None:
        pool = _SCRATCH.pool = {}
    rec = pool.get(key)
    if rec is None:
        rec = ModalRecord(np.empty(n_rec), np.empty((n_rec, n)), np.empty((n_rec, nT)), np.empty((n_rec, n)),
                          np.empty((n_rec, nT)))
        size = 8 * n_rec * (1 + 2 * n + 2 * nT)
        if size <= SCRATCH_MAX_BYTES:
            held = sum(8 * r.t_out.shape[0] * (1 + 2 * r.sig.shape[1] + 2 * r.sigT.shape[1]) for r in pool.values())
            if held + size > SCRATCH_MAX_BYTES:
                pool.clear()
            pool[key] = rec
    return rec


class _Records:
    """A modal run's records per basis: the support forces and displacements are linear maps of
    them, formed only for the run that is kept (a step-doubling check compares the other runs'
    total forces alone).  With `defer`, fill projects the phase ends only and keeps the
    history as `deferred` (a ModalHistory)."""

    def __init__(self, plan, rows: np.ndarray, compiled: bool, defer: bool = False):
        self.plan, self.rows, self.compiled, self.defer = plan, rows, compiled, defer
        self.parts = []  # (basis, record, first local row, first global record)
        self.deferred: ModalHistory | None = None

    def total(self) -> np.ndarray:
        """(nt,) the support force along the push axis, summed over the support [N]."""
        b0 = self.plan.scene.boundary
        d = self.plan.mesh.dim
        out = np.empty(len(self.plan.times))
        for b, rec, first, g in self.parts:
            n = rec.sig.shape[1]
            R_I = b.R_I[:, :n] if n < len(b.lam) else b.R_I
            w = R_I[b0.axis::d].sum(axis=0), b.R_T[b0.axis::d].sum(axis=0)
            out[g:g + len(rec.t_out) - first] = rec.sig[first:] @ w[0] + rec.sigT[first:] @ w[1]
        return out

    def fill(self, f_out: np.ndarray, u_out: np.ndarray) -> None:
        """The support forces (nt, n_rec) and the displacements (rows, ndof) of the records whose
        rows >= 0.  The phase ends (u_final among them) are projected on their own, so their
        bits do not depend on whether the history is kept (a product's rounding depends on
        how many rows it has)."""
        rows = self.rows
        ends = np.array(phase_end_indices(self.plan), np.int64)
        kept = []
        for b, rec, first, g0 in self.parts:
            n = len(rec.t_out) - first
            b.forces(rec.sig[first:], rec.sigT[first:], f_out[g0:g0 + n])
            mine = ends[(ends >= g0) & (ends < g0 + n)]
            mine_rows = rows[g0:g0 + n]
            keep = np.flatnonzero(mine_rows >= 0) + g0  # every phase end among them (common.u_rows)
            if len(keep) == n and np.array_equal(mine_rows, keep):  # the whole history, in order
                view = u_out[g0:g0 + n]  # straight into the output: no second copy of the history
                b.nodal(rec.q_out[first:], view, self.compiled)
                view[:, b.T] = rec.uT_out[first:]
            elif len(keep) > len(mine):  # records kept besides the phase ends
                self._project(b, rec, keep - g0 + first, rows[keep], u_out)
            self._project(b, rec, mine - g0 + first, rows[mine], u_out)
            if self.defer:  # the buffers are this thread's next run's: the history keeps a copy
                kept.append((b.projection(rec.q_out.shape[1] < len(b.lam)), rec.q_out[first:].copy(),
                             rec.uT_out[first:].copy(), g0))
        if self.defer:
            self.deferred = ModalHistory(kept, self.compiled)

    def _project(self, b, rec, local: np.ndarray, to: np.ndarray, u_out: np.ndarray) -> None:
        tmp = np.zeros((len(local), u_out.shape[1]))
        b.nodal(rec.q_out[local], tmp, self.compiled)
        tmp[:, b.T] = rec.uT_out[local]
        u_out[to] = tmp
