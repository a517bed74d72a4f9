"""Results of forward runs: arrays plus the record of what was simulated and how.

Run metadata travels as fields (integrator, solver, effects, steps, dt_crit, warnings,
notes), never as strings parsed back.
"""
from __future__ import annotations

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

    def single(self, i: int) -> SimResult:
        """Set i as a SimResult (forces [N], u_final [m]); wall_time is the batch's mean per set."""
        return SimResult(times=self.times, support_nodes=self.support_nodes, forces=self.forces[i],
                         u_final=self.u_final[i],
                         displacements=None if self.displacements is None else self.displacements[i],
                         method=self.method, effects=self.effects, dt=self.dt[i], steps=self.steps[i],
                         wall_time=self.wall_time / len(self), phases=self.phases, solver=self.solver,
                         notes=list(self.notes), warnings=list(self.warnings), axis=self.axis,
                         direction=self.direction, extra=self.extra[i] if self.extra else {})
