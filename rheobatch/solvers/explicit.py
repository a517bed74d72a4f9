"""Explicit symplectic Euler with the exact internal-variable update.

Its step is bounded by the viscous and elastic terms (model notes section 4).  For the mode
stiffness kap and damping eta assembled into K_kap and K_eta, with omega^2 =
lambda_max(M^-1 K_kap) and c = lambda_max(M^-1 K_eta), a damped oscillator stepped this way
is stable for
    dt < dt_crit = 4 / (c + sqrt(c^2 + 4 omega^2))
(-> 2/c when damping dominates, 2/omega without damping).  The integrator sub-steps below
config.EXPLICIT_SAFETY * dt_crit, or refuses when that needs more than integrator.max_steps steps.  Mass
scaling multiplies the density.
"""
from __future__ import annotations

import math

import numpy as np

from .. import config
from ..errors import SimulationError
from ..kernels import explicit as ke
from ..kernels import implicit as ki
from ..models import Material
from ..models.exact import ETA, KAP
from . import common
from .base import SetOutput, SetStats

NAME = "explicit"
LABEL = "element kernels (symplectic Euler)"


def _lam_max(A, minv_sqrt):
    from scipy.sparse.linalg import eigsh
    S = A.multiply(minv_sqrt[:, None]).multiply(minv_sqrt[None, :]).tocsr()
    if S.shape[0] <= config.EXPLICIT_DENSE_EIGEN_MAX:
        return float(np.linalg.eigvalsh(S.toarray())[-1])
    return float(eigsh(S, k=1, which="LA", return_eigenvectors=False, tol=config.EXPLICIT_EIGEN_TOL)[0])


def element_weights(plan, material: Material, which: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-element (lambda, mu) weights of the summed instantaneous stiffness (which = KAP)
    or damping (which = ETA) over branches."""
    c = material.coefficients(plan.effects, [1.0])[0]  # (n_region, n_branch, 2, N_COEF)
    per_region = c[..., which].sum(axis=1)  # (n_region, 2)
    r = plan.elem_region
    return per_region[r, 0], per_region[r, 1]


def critical_step(plan, material: Material, mass_scaling: float | None = None) -> float:
    """dt_crit [s] over the phases' free sets."""
    ms = plan.scene.integrator.mass_scaling if mass_scaling is None else mass_scaling
    mass = common.lumped_mass(plan, material, ms)
    m = plan.mesh
    Kk = m.assemble(*element_weights(plan, material, KAP))
    we = element_weights(plan, material, ETA)
    Ke = m.assemble(*we)
    out = math.inf
    for f in plan.free_sets[:2 if plan.effects.release else 1]:
        s = 1.0 / np.sqrt(mass[f])
        w2 = _lam_max(Kk[f][:, f], s)
        cc = _lam_max(Ke[f][:, f], s) if np.any(we[0] > 0) or np.any(we[1] > 0) else 0.0
        out = min(out, 4.0 / (cc + math.sqrt(cc * cc + 4.0 * w2)))
    return out


def applies(plan, materials) -> str | None:
    """Any body (prepare refuses explicit without inertia), on a prescribed plate."""
    from ..protocols import unsupported
    return unsupported(plan, NAME)


def run_set(plan, material: Material, out: SetOutput, dt_crit: float | None = None) -> SetStats:
    """One material (see solvers.base); dt_crit [s] overrides the computed critical step."""
    from ..steps import base_segments
    it = plan.scene.integrator
    dtc = critical_step(plan, material) if dt_crit is None else dt_crit
    dt = min(plan.dt_requested, config.EXPLICIT_SAFETY * dtc)
    def refuse_over(steps):
        if steps > it.max_steps:
            raise SimulationError(
                f"explicit: critical step {dtc:.3g} s (mass scaling {it.mass_scaling:g}) needs {steps:.0f} steps, "
                f"over integrator.max_steps = {it.max_steps}; raise max_steps or mass_scaling, or use semi-implicit")

    # first from the run's length, before the steps are cut: a critical step far below
    # max_steps' reach is refused with this limit, not the step planner's generic one
    refuse_over(sum(p.duration for p in plan.phases) / dt)
    segs = base_segments(plan.phases, plan.free_sets, dt, plan.scene.output.dt)[0]
    steps = sum(s.n_steps for s in segs)
    refuse_over(steps)
    m = plan.mesh
    mdl = common.model(plan, material, segs, "mean")
    mass = common.lumped_mass(plan, material, it.mass_scaling)
    st = common.state(plan, material)
    rec = common.Record(plan.record_dofs, np.zeros(len(plan.times)), out.forces, out.disp, out.rows)
    w = ki.work(m.n_elem, m.n_dof, m.dim, max(len(f) for f in plan.free_sets))
    rc = ke._run(common.geometry(m), mdl, common.steps_arrays(plan, segs), mass, st, rec, w)
    if rc < 0:
        raise SimulationError(f"explicit: non-finite state at step {-rc} (dt {dt:.3g} s, critical {dtc:.3g} s)")
    common.check_times(plan, rec.t_out)
    return SetStats(steps=steps, dt=[s.dt for s in segs], label=LABEL,
                    extra=dict(dt_crit=dtc, mass_scaling=it.mass_scaling))
