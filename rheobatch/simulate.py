"""Pick the integrator and the effects for a scene; run it; return a SimResult.

Method "auto": the closed form for uniform quasi-static scenes with exact
constraints, the semi-implicit integrator otherwise.  "quasi-static" and
"closed-form" are inertia-free by definition: asking for them switches the
inertia effect off, and the result's effects say so.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from .errors import InputError, SimulationError
from .integrators import closed_form, semi_implicit
from .mesh import worst_volume_ratio
from .result import SimResult
from .scene import METHODS, Scene


def resolve_method(scene: Scene, method: str | None = None) -> tuple[Scene, str]:
    method = method or scene.integrator.method
    if method not in METHODS:
        raise InputError("integrator.method", f"must be one of {', '.join(METHODS)} (got {method!r})")
    eff = scene.effects
    if method in ("quasi-static", "closed-form") and eff.inertia:
        if eff.constraints == "lagrange":
            raise InputError("integrator.method", f"{method} has no inertia; 'lagrange' constraints need it")
        scene = _without_inertia(scene)
    if method == "auto":
        if not scene.effects.inertia and scene.material.uniform and eff.constraints == "exact":
            method = "closed-form"
        else:
            method = "semi-implicit" if scene.effects.inertia else "quasi-static"
    if method == "semi-implicit" and not scene.effects.inertia:
        method = "quasi-static"
    return scene, method


def _without_inertia(scene: Scene) -> Scene:
    raw = {sec: dict(v) for sec, v in scene.raw.items()}  # sections copied; values are never mutated
    raw["effects"]["inertia"] = False
    return replace(scene, raw=raw, effects=replace(scene.effects, inertia=False))


LOCKING_POISSON = 0.49


def simulate(scene: Scene, method: str | None = None) -> SimResult:
    scene, method = resolve_method(scene, method)
    if method == "closed-form":
        res = closed_form.run(scene)
    elif method == "quasi-static":
        res = semi_implicit.run(scene, inertia=False)
    elif method == "semi-implicit":
        res = semi_implicit.run(scene, inertia=True)
    elif method == "explicit":
        # imported here: scipy.sparse.linalg and scipy.integrate load only when used
        from .integrators import explicit
        res = explicit.run(scene)
    else:
        from .integrators import reference
        res = reference.run(scene)
    check_inversion(scene, res)
    if np.max(scene.material.nu) > LOCKING_POISSON:
        res.notes.append(f"warning: Poisson ratio {np.max(scene.material.nu):g} > {LOCKING_POISSON}: linear "
                         "simplices lock volumetrically; forces are too stiff on coarse meshes")
    return res


def check_inversion(scene: Scene, res: SimResult) -> None:
    """Raise if an element's deformed volume det(I + grad u) is <= 0 at the end of a phase.

    The model is small-strain, so nothing in the equations stops a deep push from folding
    an element; such a result is meaningless and is reported with the time and element.
    Each phase loads monotonically (push, hold, free recovery), so its end is where the
    deformation is largest; checking there keeps the check cheap (a few snapshots)."""
    if res.displacements is None:
        snaps = [(res.times[-1], res.u_final)]
    else:
        ends = [p["t0"] + p["duration"] for p in res.phases]
        idx = sorted({int(np.argmin(np.abs(res.times - t))) for t in ends} | {len(res.times) - 1})
        snaps = [(res.times[i], res.displacements[i]) for i in idx]
    for t, u in snaps:
        e, det = worst_volume_ratio(scene.mesh, u)
        if det <= 0:
            raise SimulationError(f"element {e} inverted at t = {t:g} s (det(I + grad u) = {det:.3g}); "
                                  "the push is too deep for this small-strain model")
