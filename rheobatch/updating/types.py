"""The data, options and result of a fit (model updating)."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass
class Data:
    """Measured data on the scene's record times (SI units).

    times (nt,) [s]; forces: (nt, nb) normal support forces per node [N], compression > 0,
    or (nt, 1) a total force, or None; nodes (nb,) support nodes of the per-node forces;
    u_final (n_nodes, dim) [m] or None; disp_nodes: the nodes u_final covers (default all);
    track_times, track_nodes, track_u (n_t, n_track, dim): displacement histories or None."""

    times: np.ndarray | None = None
    forces: np.ndarray | None = None
    nodes: np.ndarray | None = None
    u_final: np.ndarray | None = None
    disp_nodes: np.ndarray | None = None
    track_times: np.ndarray | None = None
    track_nodes: np.ndarray | None = None
    track_u: np.ndarray | None = None
    truth: dict | None = None
    full_u: bool = True  # u_final covers every node (disp_nodes None or all)

    @classmethod
    def from_result(cls, result) -> Data:
        """The per-node support forces [N] and final displacements [m] of a SimResult (a
        simulated experiment, e.g. to test what a fit recovers)."""
        return cls(times=result.times, forces=result.fy, nodes=result.bottom_nodes, u_final=result.u_final)


@dataclass
class FitOptions:
    """What the fit uses and how: forces (nodes, total or none), displacements (final,
    surface or none), noise levels sigma_force [N], sigma_force_rel (fraction of the
    reading), sigma_disp [m] (None: estimated from the residuals), parameters to fix and
    a start (by name, in their units: [Pa], [Pa*s]), the integrator, threads and the seed
    of the start search."""

    forces: str = "nodes"  # nodes | total | none
    displacements: str = "final"  # final | surface | none
    sigma_force: float | None = None  # [N]
    sigma_force_rel: float = 0.0  # fraction of the reading
    sigma_disp: float | None = None  # [m]
    fix: dict = field(default_factory=dict)
    start: dict | None = None
    method: str | None = None
    threads: int = 1
    seed: int = 0
    progress: object = None  # called as progress(forward runs so far) after every batch of runs


@dataclass
class FitResult:
    """The fitted parameters by name (values, stderr: moduli [Pa], viscosities [Pa*s],
    Poisson ratios; `units` gives each), their correlation, the identifiability verdict and
    poorly determined directions, the noise levels used (sigma_force [N], sigma_disp [m]),
    chi2, residual RMS per data group and phase, cost and wall_time_s [s]."""

    values: dict
    stderr: dict
    correlation: np.ndarray
    names: list
    identifiable: dict
    directions: list  # poorly determined directions, one sentence each
    fixed: dict
    n_forward_runs: int
    n_jacobians: int
    iterations: int
    cost: float
    status: str
    wall_time_s: float
    start: dict
    start_from: str
    sigma_force: float | None
    sigma_disp: float | None
    singular_values: list
    n_residuals: int
    chi2: float
    residual_rms: dict  # per data group and phase, in units of sigma
    units: dict = field(default_factory=dict)
    group_rss: dict = field(default_factory=dict)  # per data group: (n, sum of squared raw residuals)
    residual_lag1: float | None = None  # lag-1 autocorrelation of the force residuals in time
    misfit: bool = False  # the force residuals say the model does not describe the data (a warning says why)
    warnings: list = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """Whether every fitted parameter is identifiable from the data."""
        return all(self.identifiable.values())

    def aic_bic(self) -> tuple[float, float]:
        """Akaike and Bayesian information criteria of the weighted fit (Gaussian errors with
        the sigmas used): chi2 + 2 p and chi2 + p ln n."""
        p = len(self.names)
        return self.chi2 + 2 * p, self.chi2 + p * math.log(max(self.n_residuals, 1))

