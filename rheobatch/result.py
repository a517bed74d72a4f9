"""Results of forward runs: arrays plus the record of what was simulated and how.

Run metadata travels as fields (integrator, solver, effects, steps, dt_crit, warnings,
notes), never as strings parsed back.

The displacement history of a modal run is kept as its modal records and formed on first
access of `displacements`, once (Deferred): a run whose user never reads it does not pay for
the projection (about 1 ms of paper case 1's 2.7), and the array read is the one the eager
product gave, bit for bit.  Pickling or deep-copying a result forms it first, so what travels
is plain arrays; a shallow copy shares the deferred history (and so its one formed array).
"""
from __future__ import annotations

import threading
import warnings
from dataclasses import dataclass, field

import numpy as np


def _deprecated(old: str, new: str) -> None:
    warnings.warn(f"{old} is deprecated (it will be removed after rheobatch 0.3); use {new}", DeprecationWarning,
                  stacklevel=3)


@dataclass(eq=False)
class _SupportForces:
    """What one run (SimResult) and a batch (BatchResult) both hold first: times [s], the
    support's nodes, the support forces [N] (leading axes: the set of a batch, then the time;
    the last two are (support node, axis)), the final and stored displacements [m] and the
    integrator that ran; and the support's normal force under its names."""

    times: np.ndarray
    support_nodes: np.ndarray
    forces: np.ndarray
    u_final: np.ndarray
    displacements: np.ndarray | None
    method: str

    @property
    def normal(self) -> np.ndarray:
        """(..., nt, nb) normal support force [N] along the push axis, > 0 in compression (for
        the default bottom support and top plate it is the y component of the reaction)."""
        f = self.forces[..., self.axis]
        return f if self.direction < 0 else -f

    @property
    def total_normal(self) -> np.ndarray:
        """(..., nt) total normal support force [N] (normal summed over the support nodes)."""
        return self.normal.sum(axis=-1)

    @property
    def total_fy(self) -> np.ndarray:
        """(..., nt) total normal support force [N]: the same as total_normal (its first name)."""
        return self.total_normal

    @property
    def fy(self) -> np.ndarray:
        """Deprecated name of `normal` (it is along the push axis, whichever that is)."""
        _deprecated("fy", "normal")
        return self.normal

    @property
    def bottom_nodes(self) -> np.ndarray:
        """Deprecated name of `support_nodes` (the support need not be the bottom face)."""
        _deprecated("bottom_nodes", "support_nodes")
        return self.support_nodes


class Deferred:
    """A displacement history (nt, n_nodes, dim) per set, or (B, nt, n_nodes, dim) for a batch,
    formed on first access and then kept.  sets[i]: set i's deferred part (into(u) writes its
    records' displacements into u (nt, ndof), which starts zeroed; None: a set that did not
    run); known (B, n_u, ndof): the rows the run stored itself (at least the phase ends, which
    win over the deferred part's rows: they are the values u_final and the checks saw); rows
    (nt,): each record's row in known, -1 for none."""

    def __init__(self, sets: list, known: np.ndarray, rows: np.ndarray, shape: tuple):
        self.sets, self.known, self.rows, self.shape = sets, known, rows, tuple(shape)
        self._value: np.ndarray | None = None
        self._lock = threading.Lock()

    def value(self) -> np.ndarray:
        """The history, formed once (BLAS on one thread, as the run's own products were)."""
        with self._lock:
            if self._value is None:
                from ._cache import one_blas_thread
                B, nt = len(self.sets), len(self.rows)
                out = np.zeros((B, nt, self.known.shape[-1]))
                have = np.flatnonzero(self.rows >= 0)
                with one_blas_thread():
                    for i, part in enumerate(self.sets):
                        if part is not None:
                            part.into(out[i])
                out[:, have] = self.known[:, self.rows[have]]
                self._value = out.reshape(self.shape)
            return self._value

    def take(self, i: int):
        """Set i's history: a view of the formed batch when it is formed, else deferred alone."""
        if self._value is not None:
            return self._value[i]
        return Deferred([self.sets[i]], self.known[i:i + 1], self.rows, self.shape[-3:])

    def __reduce__(self):  # a pickled history travels formed
        return np.asarray, (self.value(),)


def _get_displacements(self) -> np.ndarray | None:
    """Displacements [m] of every record (..., nt, n_nodes, dim), or None when not kept; a modal
    run's are formed from its modal records on first access (Deferred), then kept."""
    d = self.__dict__["displacements"]
    if isinstance(d, Deferred):
        d = self.__dict__["displacements"] = d.value()
    return d


def _set_displacements(self, value) -> None:
    self.__dict__["displacements"] = value


def _getstate(self) -> dict:
    """The instance's state with the history formed (a pickle or deep copy holds plain arrays)."""
    state = dict(self.__dict__)
    if isinstance(state.get("displacements"), Deferred):
        state["displacements"] = self.displacements
    return state


def _copy(self):
    """A shallow copy: it shares the arrays, and a deferred history (formed once for both)."""
    new = type(self).__new__(type(self))
    new.__dict__.update(self.__dict__)
    return new


# the dataclass stores `displacements` in the instance's __dict__ through this property (set
# after the decorator: a property in the class body would be taken as the field's default)
_SupportForces.displacements = property(_get_displacements, _set_displacements)
_SupportForces.__getstate__ = _getstate
_SupportForces.__copy__ = _copy


@dataclass(eq=False)
class SimResult(_SupportForces):
    """Arrays (SI units):

    times (nt,) [s]; support_nodes (nb,) the support's node indices; forces (nt, nb, dim) [N]:
    the support's reaction on the body at each support node (equal and opposite to the force
    the body exerts on the support), so along the push axis it is > 0 when the body presses
    on the support; u_final (n_nodes, dim) [m]; displacements (nt, n_nodes, dim) [m] or None.

    method: the integrator that ran; solver: how its linear systems were solved (modal,
    sparse backend, ...) or None; effects: the effects simulated (after any the method
    dropped); dt: the step of each phase's main segment [s]; steps: number of time steps
    (reference: right-hand-side evaluations); notes: what the run changed about the scene
    (dropped effects, capped or shortened steps), one line each; warnings: what the user
    should know about the result (locking, mesh quality), one line each.
    """

    effects: dict
    dt: list
    steps: int
    wall_time: float
    phases: list = field(default_factory=list)  # [{name, t0, duration, n_steps}]
    solver: str | None = None
    dt_crit: float | None = None
    notes: list = field(default_factory=list)
    warnings: list = field(default_factory=list)
    axis: int = 1  # the push axis
    direction: int = -1  # the plate moves along -axis (-1) or +axis (+1)
    extra: dict = field(default_factory=dict)  # method-specific record (graded start, balance, ...)

    def meta(self) -> dict:
        """The run's record for run.json: method, solver, effects, dt [s], steps, wall_time_s [s],
        phases, notes, warnings, push axis and direction."""
        out = dict(method=self.method, solver=self.solver, effects=self.effects, dt=self.dt, steps=self.steps,
                   wall_time_s=self.wall_time, phases=self.phases, dt_crit=self.dt_crit, notes=self.notes,
                   warnings=self.warnings, push_axis="xyz"[self.axis], push_direction=self.direction)
        for k, v in self.extra.items():  # the solver's record; a field of the result wins (dt_crit is both)
            out.setdefault(k, v)
        return out


@dataclass(eq=False)
class BatchResult(_SupportForces):
    """Runs of one plan with many materials: forces (B, nt, nb, dim) [N], u_final (B, n_nodes,
    dim) [m], displacements (B, nt, n_nodes, dim) or None; ok (B,) and errors (B,): a set whose
    run failed (non-finite, inverted element) has ok False and its reason."""

    solver: str | None
    effects: dict
    wall_time: float
    ok: np.ndarray
    errors: list
    steps: list  # per set
    dt: list  # per set: the main step of each phase [s]
    phases: list
    notes: list = field(default_factory=list)
    warnings: list = field(default_factory=list)
    axis: int = 1
    direction: int = -1
    extra: list = field(default_factory=list)  # per set

    def __len__(self) -> int:
        return self.forces.shape[0]

    def _history(self, i: int):
        """Set i's displacement history, still deferred when the batch's is."""
        d = self.__dict__["displacements"]
        if isinstance(d, Deferred):
            return d.take(i)
        return None if d is None else d[i]

    def single(self, i: int) -> SimResult:
        """Set i as a SimResult (forces [N], u_final [m]); wall_time is the batch's mean per set."""
        return SimResult(times=self.times, support_nodes=self.support_nodes, forces=self.forces[i],
                         u_final=self.u_final[i],
                         displacements=self._history(i),
                         method=self.method, effects=self.effects, dt=self.dt[i], steps=self.steps[i],
                         wall_time=self.wall_time / len(self), phases=self.phases, solver=self.solver,
                         notes=list(self.notes), warnings=list(self.warnings), axis=self.axis,
                         direction=self.direction, extra=self.extra[i] if self.extra else {})
