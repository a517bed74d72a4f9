"""State and output arrays of one time-stepped run, and the SimResult made from them.

Only the state a scene asks for is allocated: no internal variables without plastic flow,
no displacement history unless output.displacements."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..result import SimResult
from ..scene import Scene
from .plan import Phase, checked_times, output_times


@dataclass
class RunArrays:
    u: np.ndarray  # (ndof,) [m]
    v: np.ndarray  # (ndof,) [m/s]
    thD: np.ndarray  # (ne,) or (0,)
    epD: np.ndarray  # (ne, ns) or (0, ns)
    t_out: np.ndarray
    f_out: np.ndarray
    u_out: np.ndarray
    bdofs: np.ndarray

    def kernel_tail(self):
        """The arrays every time loop takes last, in order."""
        return self.u, self.v, self.thD, self.epD, self.t_out, self.f_out, self.u_out


def allocate(scene: Scene, plist: list[Phase]) -> RunArrays:
    m = scene.mesh
    flow = scene.effects.plastic_flow
    ne, ns, ndof = m.n_elem, m.n_strain, m.n_dof
    nt = 1 + sum(p.n_out for p in plist)
    bdofs = (m.bottom_nodes[:, None] * m.dim + np.arange(m.dim)).ravel()
    return RunArrays(u=np.zeros(ndof), v=np.zeros(ndof), thD=np.zeros(ne if flow else 0),
                     epD=np.zeros((ne if flow else 0, ns)), t_out=np.zeros(nt), f_out=np.zeros((nt, len(bdofs))),
                     u_out=np.zeros((nt if scene.output.displacements else 0, ndof)), bdofs=bdofs)


def to_result(scene: Scene, a: RunArrays, base: list[Phase], method: str, steps: int, wall: float,
              notes: list[str]) -> SimResult:
    m = scene.mesh
    nt = a.t_out.shape[0]
    return SimResult(
        times=checked_times(a.t_out, output_times(base)), bottom_nodes=m.bottom_nodes,
        forces=a.f_out.reshape(nt, -1, m.dim), u_final=a.u.reshape(-1, m.dim),
        displacements=a.u_out.reshape(nt, -1, m.dim) if scene.output.displacements else None,
        method=method, effects=scene.effects.as_dict(), dt=[p.dt for p in base], steps=steps, wall_time=wall,
        phases=[dict(name=p.name, t0=p.t0, duration=p.duration, n_steps=p.n_steps) for p in base], notes=notes)
