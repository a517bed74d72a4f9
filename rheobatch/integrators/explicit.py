"""Explicit symplectic Euler with the exact internal-variable update.

Its step is bounded by the viscous and elastic terms (model notes section 4).
For the mode stiffness kap and damping eta assembled into K_kap and K_eta,
with omega^2 = lambda_max(M^-1 K_kap) and c = lambda_max(M^-1 K_eta), a
damped oscillator stepped this way is stable for
    dt < dt_crit = 4 / (c + sqrt(c^2 + 4 omega^2))
(-> 2/c when damping dominates, 2/omega without damping).  The integrator
sub-steps below safety * dt_crit, or refuses when that needs more than
integrator.max_steps steps.  Mass scaling multiplies the density.
"""
from __future__ import annotations

import math
import time

import numpy as np
from scipy.sparse.linalg import eigsh

from .. import kernels
from ..errors import InputError, SimulationError
from ..material import step_coefficients
from ..mesh import STRAIN_I, STRAIN_J
from ..result import SimResult
from ..scene import Scene
from .plan import phases
from .semi_implicit import lumped_mass, pack, phase_coefficients
from .state import allocate, to_result

SAFETY = 0.9


def _lam_max(A, minv_sqrt):
    S = A.multiply(minv_sqrt[:, None]).multiply(minv_sqrt[None, :]).tocsr()
    if S.shape[0] <= 400:
        return float(np.linalg.eigvalsh(S.toarray())[-1])
    return float(eigsh(S, k=1, which="LA", return_eigenvectors=False, tol=1e-6)[0])


def critical_step(scene: Scene, mass_scaling: float | None = None) -> float:
    """dt_crit [s] of the push phase (the most constrained set has the same bound to a few %;
    the release phase is checked too)."""
    ms = scene.integrator.mass_scaling if mass_scaling is None else mass_scaling
    mass = lumped_mass(scene, ms)
    k, k1, k2 = scene.material.modes(scene.effects)
    c = step_coefficients(k, k1, k2, 1.0)
    kap, eta = c[4], c[5]
    m = scene.mesh
    Kk = m.assemble(kap[0], kap[1])
    Ke = m.assemble(eta[0], eta[1])
    out = math.inf
    for p in phases(scene, dt=scene.protocol.t_push):
        f = p.free
        ms_ = 1.0 / np.sqrt(mass[f])
        w2 = _lam_max(Kk[f][:, f], ms_)
        cc = _lam_max(Ke[f][:, f], ms_) if np.any(eta > 0) else 0.0
        out = min(out, 4.0 / (cc + math.sqrt(cc * cc + 4.0 * w2)))
    return out


def run(scene: Scene, dt_crit: float | None = None) -> SimResult:
    if not scene.effects.inertia:
        raise InputError("integrator.method", "explicit needs effects.inertia = true (it steps the momentum)")
    t0 = time.perf_counter()
    it = scene.integrator
    dtc = critical_step(scene) if dt_crit is None else dt_crit
    dt = min(it.dt, SAFETY * dtc)
    plist = phases(scene, dt=dt)
    steps = sum(p.n_steps for p in plist)
    if steps > it.max_steps:
        raise SimulationError(
            f"explicit: critical step {dtc:.3g} s (mass scaling {it.mass_scaling:g}) needs {steps} steps, "
            f"over integrator.max_steps = {it.max_steps}; raise max_steps or mass_scaling, or use semi-implicit")
    m = scene.mesh
    coef = phase_coefficients(scene, plist, it.iv_update)
    mass = lumped_mass(scene, it.mass_scaling)
    args = pack(scene, plist, coef, None)
    a = allocate(scene, plist)
    rc = kernels._run_explicit(m.conn, m.grads, m.vol, STRAIN_I[m.dim], STRAIN_J[m.dim], mass,
                               scene.effects.plastic_flow, *args, a.bdofs, *a.kernel_tail())
    if rc < 0:
        raise SimulationError(f"explicit: non-finite state at step {-rc} (dt {dt:.3g} s, critical {dtc:.3g} s)")
    return to_result(scene, a, plist, "explicit", steps, time.perf_counter() - t0,
                     [f"dt_crit={dtc:.6g} s", f"mass_scaling={it.mass_scaling:g}"])
