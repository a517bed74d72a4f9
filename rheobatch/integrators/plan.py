"""Loading protocol -> phases (push, keep, release) with their constraints and step counts.

Constraints (model notes section 1): bottom face fixed in every axis (A);
top face fixed in x and z for the whole run (C); top y moves down at the push
speed during push, is held during keep (B) and is free during release.
Phases the scene does not ask for (release off, zero-length keep) are dropped.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..scene import Scene


@dataclass(frozen=True, eq=False)
class Phase:
    name: str
    t0: float  # [s] start
    duration: float  # [s]
    free: np.ndarray  # free DOF ids (sorted)
    vc: np.ndarray  # (ndof,) prescribed velocity of constrained DOFs [m/s]
    gc0: np.ndarray  # (ndof,) prescribed position of constrained DOFs at t0 [m]
    n_steps: int
    rec: int  # record after step n when (n + 1 + rec_off) % rec == 0
    rec_off: int = 0
    cont: bool = False  # continues the previous entry's physical phase (a start ramp)

    @property
    def dt(self) -> float:
        return self.duration / self.n_steps

    @property
    def n_out(self) -> int:
        return (self.n_steps + self.rec_off) // self.rec - self.rec_off // self.rec


NEVER = 2**62


def ramped(plist: list[Phase], levels: int, fine_step: float = math.inf, fine_time: float = 0.0) -> list[Phase]:
    """Graded start of every phase: steps h/2^m, h/2^m, h/2^(m-1), ..., h/(2 q), then steps
    h/q until the first step end at or after fine_time from the phase start, where q is the
    smallest power of two (<= 2^m) with h/q <= fine_step (q = 1: grade up to h/2 only).

    With inertia a jump of the prescribed velocity is absorbed by the body
    within the viscous-inertial time 1/c (milliseconds here); a single
    implicit step of length h spreads that momentum over h and spoils the
    first recorded force, so the steps grow geometrically from h/2^m.  The
    body is then left lagging the quasi-static motion by about V/c, and the
    lag decays over the Voigt retardation time c1/E (0.6 s in the paper
    cases): the first-order momentum step needs steps well below c1/E while
    it lasts, hence the fine segment."""
    if levels <= 0:
        return plist
    out = []
    for p in plist:
        h = p.dt
        j = 0
        while j < levels and h / 2**j > fine_step * (1 + 1e-12):
            j += 1
        fine_div = 2**j
        lengths = [h / 2**levels] + [h / 2**k for k in range(levels, j, -1)]
        t = p.t0
        for i, L in enumerate(lengths):
            rec = 1 if (j == 0 and i == len(lengths) - 1 and p.rec == 1) else NEVER
            out.append(Phase(p.name, t, L, p.free, p.vc, p.gc0 + p.vc * (t - p.t0), 1, rec, 0, i > 0))
            t += L
        n_full = 1
        if j > 0:
            n_full = max(1, min(p.n_steps, int(math.ceil(fine_time / h - 1e-9))))
            hf = h / fine_div
            out.append(Phase(p.name, t, n_full * h - hf, p.free, p.vc, p.gc0 + p.vc * (t - p.t0),
                             n_full * fine_div - 1, p.rec * fine_div, 1, True))
            t = p.t0 + n_full * h
        if p.n_steps > n_full:
            out.append(Phase(p.name, t, p.duration - n_full * h, p.free, p.vc, p.gc0 + p.vc * (t - p.t0),
                             p.n_steps - n_full, p.rec, n_full, True))
    return out


def constrained_dofs(scene: Scene, top_y: bool) -> np.ndarray:
    return np.flatnonzero(_constrained_mask(scene, top_y))


def free_dofs(scene: Scene, top_y: bool) -> np.ndarray:
    return np.flatnonzero(~_constrained_mask(scene, top_y))


def _constrained_mask(scene: Scene, top_y: bool) -> np.ndarray:
    m = scene.mesh
    d = m.dim
    mask = np.zeros((m.n_nodes, d), bool)
    mask[m.bottom_nodes] = True
    lateral = [a for a in range(d) if a != 1]
    mask[m.top_nodes[:, None], lateral] = True
    if d == 3 and scene.raw["mesh"]["hold_z"]:
        mask[:, 2] = True
    if top_y:
        mask[m.top_nodes, 1] = True
    return mask.ravel()


def top_y_dofs(scene: Scene) -> np.ndarray:
    return scene.mesh.top_nodes * scene.mesh.dim + 1


def phases(scene: Scene, dt: float | None = None) -> list[Phase]:
    """Phases with step counts such that every output time is a step end.

    Each phase of length T gets n_out = max(1, round(T / output.dt)) records
    and ceil(T / n_out / dt) steps between records (so the step is <= dt)."""
    dt = scene.integrator.dt if dt is None else dt
    pr = scene.protocol
    ndof = scene.mesh.n_dof
    ty = top_y_dofs(scene)

    def make(name, t0, T, top_y, v_top, g_top):
        free = free_dofs(scene, top_y)
        vc = np.zeros(ndof)
        gc0 = np.zeros(ndof)
        if top_y:
            vc[ty] = v_top
            gc0[ty] = g_top
        n_out = max(1, int(round(T / scene.output.dt)))
        sub = max(1, int(math.ceil(T / n_out / dt * (1 - 1e-12))))
        return Phase(name, t0, T, free, vc, gc0, n_out * sub, sub)

    out = [make("push", 0.0, pr.t_push, True, -pr.speed, 0.0)]
    t = pr.t_push
    if pr.t_keep > 0:
        out.append(make("keep", t, pr.t_keep, True, 0.0, -pr.depth))
        t += pr.t_keep
    if scene.effects.release:
        out.append(make("release", t, pr.t_release, False, 0.0, 0.0))
    return out


def phase_index_at(plist: list[Phase], times: np.ndarray) -> np.ndarray:
    """Index of the phase each output time belongs to (a boundary time belongs to the phase it ends)."""
    idx = np.zeros(len(times), int)
    for i, p in enumerate(plist):
        idx[times > p.t0 + 1e-12 * max(1.0, p.t0)] = i
    return idx


def output_times(plist: list[Phase]) -> np.ndarray:
    """Recorded times [s]: 0, then each phase's records, computed exactly (not by summing steps)."""
    out = [np.zeros(1)]
    for p in plist:
        out.append(p.t0 + p.duration * np.arange(1, p.n_out + 1) / p.n_out)
    return np.concatenate(out)


def checked_times(kernel_times: np.ndarray, exact: np.ndarray) -> np.ndarray:
    """The exact record times, after checking the kernel recorded at those times."""
    if kernel_times.shape != exact.shape or not np.allclose(kernel_times, exact, rtol=1e-9, atol=1e-9):
        raise RuntimeError("internal: kernel record times do not match the plan")
    return exact
