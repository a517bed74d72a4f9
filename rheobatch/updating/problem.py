"""The least-squares problem of a fit: residuals and Jacobians in fit coordinates (log units
for moduli and viscosities, units of POISSON_SCALE for a Poisson ratio), sharing batched
forward runs, and the observed layout of the data."""
from __future__ import annotations

import math

import numpy as np

from ..errors import InputError, SimulationError
from ..forward import ForwardModel, Observed
from ..models.parameters import POISSON_BOUNDS
from .types import Data, FitOptions

POISSON_SCALE = 0.1  # a change of the Poisson ratio comparable to a 10 % change of a modulus
FD_STEP = 1e-6  # forward-difference step, in fit coordinates


class _Problem:
    """Residuals and Jacobians in fit coordinates, sharing batched forward runs."""

    def __init__(self, fm: ForwardModel, data: Data, opts: FitOptions, free: list, sig_f: float, sig_u: float,
                 f_scale_rel: np.ndarray | None):
        self.fm, self.data, self.opts = fm, data, opts
        self.free = free  # Parameter objects that are fitted
        self.sig_f, self.sig_u = sig_f, sig_u
        self.f_rel = f_scale_rel
        self.fixed = dict(opts.fix)
        self.cache: dict = {}
        self.n_jac = 0
        y = []
        if data.forces is not None and opts.forces != "none":
            y.append(self._force_data())
        if data.u_final is not None and opts.displacements != "none":
            y.append(np.asarray(data.u_final, float)[self.fm.observed.disp_rows].ravel())
        if data.track_u is not None:
            y.append(np.asarray(data.track_u, float).ravel())
        self.y = np.concatenate(y) if y else np.zeros(0)

    # ------------------------------------------------------------ coordinates
    def to_values(self, x: np.ndarray) -> dict:
        v = dict(self.fixed)
        for p, xi in zip(self.free, x):
            v[p.name] = math.exp(xi) if p.positive else xi * POISSON_SCALE
        return v

    def to_x(self, vals: dict) -> np.ndarray:
        return np.array([math.log(vals[p.name]) if p.positive else vals[p.name] / POISSON_SCALE for p in self.free])

    def bounds(self):
        lo = [-np.inf if p.positive else POISSON_BOUNDS[0] / POISSON_SCALE for p in self.free]
        hi = [np.inf if p.positive else POISSON_BOUNDS[1] / POISSON_SCALE for p in self.free]
        return np.array(lo), np.array(hi)

    # ------------------------------------------------------------ data and residuals
    def _force_data(self):
        f = np.asarray(self.data.forces, float)
        if self.opts.forces == "total" and f.shape[1] > 1:
            f = f.sum(axis=1, keepdims=True)
        return f.ravel()

    def _disp_sel(self):
        return self.fm.observed.disp_nodes

    def weights(self) -> np.ndarray:
        w = []
        if self.data.forces is not None and self.opts.forces != "none":
            n = self._force_data().size
            if self.f_rel is not None and self.opts.sigma_force_rel > 0:
                s = np.sqrt(self.sig_f ** 2 + (self.opts.sigma_force_rel * self.f_rel) ** 2)
            else:
                s = np.full(n, self.sig_f)
            w.append(1.0 / s)
        if self.data.u_final is not None and self.opts.displacements != "none":
            n = len(self.fm.observed.disp_rows) * np.asarray(self.data.u_final).shape[1]
            w.append(np.full(n, 1.0 / self.sig_u))
        if self.data.track_u is not None:
            w.append(np.full(np.asarray(self.data.track_u).size, 1.0 / self.sig_u))
        return np.concatenate(w) if w else np.zeros(0)

    def predictions(self, sets: list[dict]) -> list[np.ndarray]:
        res = self.fm.simulate(sets)
        out = []
        for i in range(len(sets)):
            if not res.ok[i]:
                out.append(None)
                continue
            ob = self.fm.observables(res, i)
            parts = [ob[k].ravel() for k in ("forces", "disp", "track") if k in ob]
            out.append(np.concatenate(parts))
        return out

    def residual(self, x: np.ndarray) -> np.ndarray:
        key = x.tobytes()
        if key not in self.cache:
            self.cache = {key: self.predictions([self.to_values(x)])[0]}
        pred = self.cache[key]
        if pred is None:  # an unstable or folded run: push the optimizer away
            return np.full(self.y.size, 1e6)
        return (pred - self.y) * self.weights()

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        self.n_jac += 1
        r0 = self.residual(x)
        sets = []
        hs = []
        lo, hi = self.bounds()
        for k in range(len(x)):
            h = FD_STEP * max(1.0, abs(x[k])) if not self.free[k].positive else FD_STEP
            if x[k] + h > hi[k]:
                h = -h
            xp = x.copy()
            xp[k] += h
            sets.append(self.to_values(xp))
            hs.append(h)
        preds = self.predictions(sets)
        w = self.weights()
        J = np.empty((r0.size, len(x)))
        for k, (p, h) in enumerate(zip(preds, hs)):
            if p is None:
                raise SimulationError(f"fit: the forward run failed next to {self.to_values(x)}")
            J[:, k] = ((p - self.y) * w - r0) / h
        return J


def observed_for(scene, data: Data, opts: FitOptions, fm_plan_times=None) -> Observed:
    """The Observed layout of the data (validated against the scene)."""
    if opts.forces == "none" and opts.displacements == "none" and data.track_u is None:
        raise InputError("--forces", "with --displacements none there are no data to fit")
    if opts.forces != "none" and data.forces is None:
        raise InputError("--forces", f"{opts.forces} forces were asked for but the data have none")
    if opts.displacements != "none" and data.u_final is None:
        raise InputError("--displacements", f"{opts.displacements} displacements were asked for but the data have "
                         "no final displacements (nodes file)")
    if opts.forces == "nodes" and data.forces is not None and data.forces.shape[1] == 1 and \
            len(scene.boundary.support) > 1:
        raise InputError("--forces", "the data hold one total force; use --forces total")
    disp_nodes = disp_rows = None
    if opts.displacements != "none":
        # u_final's rows are the nodes data.disp_nodes (default every node); "surface" keeps
        # those on the outer surface, as a 3D scanner sees them
        have = np.arange(scene.mesh.n_nodes) if data.disp_nodes is None else np.asarray(data.disp_nodes)
        disp_rows = np.arange(len(have)) if opts.displacements == "final" else \
            np.flatnonzero(np.isin(have, scene.mesh.surface_nodes))
        if len(disp_rows) == 0:
            raise InputError("--displacements", "none of the displaced nodes lies on the surface")
        disp_nodes = have[disp_rows]
    return Observed(forces=opts.forces, disp=opts.displacements, disp_nodes=disp_nodes, disp_rows=disp_rows,
                    track_nodes=None if data.track_nodes is None else np.asarray(data.track_nodes))

