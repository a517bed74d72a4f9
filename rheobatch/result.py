"""The result of one forward run: arrays plus the record of what was simulated."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(eq=False)
class SimResult:
    """Arrays (SI units):

    times (nt,) [s]; bottom_nodes (nb,); forces (nt, nb, dim) [N]: the support's
    reaction on the body at each bottom node (equal and opposite to the force
    the body exerts on the support), so the y component is > 0 when the body
    presses down; u_final (n_nodes, dim) [m]; displacements (nt, n_nodes, dim)
    [m] or None.
    """

    times: np.ndarray
    bottom_nodes: np.ndarray
    forces: np.ndarray
    u_final: np.ndarray
    displacements: np.ndarray | None
    method: str
    effects: dict
    dt: list  # step per phase [s]
    steps: int
    wall_time: float
    phases: list = field(default_factory=list)  # [{name, t0, duration, n_steps}]
    notes: list = field(default_factory=list)

    @property
    def fy(self) -> np.ndarray:
        """(nt, nb) normal bottom force [N], > 0 in compression."""
        return self.forces[:, :, 1]

    @property
    def total_fy(self) -> np.ndarray:
        return self.fy.sum(axis=1)

    def meta(self) -> dict:
        return dict(method=self.method, effects=self.effects, dt=self.dt, steps=self.steps,
                    wall_time_s=self.wall_time, phases=self.phases, notes=self.notes)
