"""Pick the integrator and the effects for a scene; run it; return a SimResult.

Method "auto": the closed form for uniform quasi-static scenes with exact
constraints, the semi-implicit integrator otherwise.  "quasi-static" and
"closed-form" are inertia-free by definition: asking for them switches the
inertia effect off, and the result's effects say so.
"""
from __future__ import annotations

from dataclasses import replace

from .errors import InputError
from .integrators import closed_form, explicit, reference, semi_implicit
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
    raw = scene.to_dict()
    raw["effects"]["inertia"] = False
    return replace(scene, raw=raw, effects=replace(scene.effects, inertia=False))


def simulate(scene: Scene, method: str | None = None) -> SimResult:
    scene, method = resolve_method(scene, method)
    if method == "closed-form":
        return closed_form.run(scene)
    if method == "quasi-static":
        return semi_implicit.run(scene, inertia=False)
    if method == "semi-implicit":
        return semi_implicit.run(scene, inertia=True)
    if method == "explicit":
        return explicit.run(scene)
    return reference.run(scene)
