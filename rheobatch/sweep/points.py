"""The scenes of a chunk's points.

A sweep's points usually differ from each other only in material values (E, c1, c2,
poisson, density).  The first point of each combination of its other keys is built in full
(`scene.from_dict`); every later one takes that scene and changes only its material: a copy
of its resolved dict with the new values and a material checked against the same bounds
(`scene.materials.regions`).  Nothing is shared that a point could change: each point's
scene dict is its own copy, and mesh, boundary and protocol are immutable.  Whatever the
shortcut does not cover (another key, a body given by branches, a value that is not a plain
number, a value out of bounds) takes the full path, so its scene and its error text are
exactly from_dict's."""
from __future__ import annotations

import copy
import json
import math
from dataclasses import replace
from typing import NamedTuple

from ..errors import InputError

# the uniform material values: points differing only in these share a scene's other parts
# and run in one batch
VALUES = ("E", "c1", "c2", "poisson", "density")
_VALUE_KEYS = frozenset(f"material.{k}" for k in VALUES)


class Entry(NamedTuple):
    """A grid point of the chunk: its scene, or why it has none."""

    index: int  # the point's index in the spec
    scene_dict: dict  # resolved when the scene is valid, as given otherwise
    scene: object  # rheobatch.scene.Scene, or None
    method: str | None  # the integrator the point runs
    error: str | None  # why the point has no scene
    batch: str | None = None  # the batch key (batch_key(scene_dict)) when known


def point_scene_dict(spec, point: dict) -> dict:
    d = copy.deepcopy(spec.base)
    for k, v in point.items():
        sec, key = k.split(".")
        d.setdefault(sec, {})[key] = v
    return d


def batch_key(d: dict) -> str:
    """Everything but the uniform material values: points sharing it run in one batch."""
    k = dict(d, material={key: v for key, v in d["material"].items() if key not in VALUES})
    return json.dumps(k, sort_keys=True, default=str)


_ATOMS = frozenset((str, int, float, bool, type(None)))


def tree_copy(x):
    """A copy of a scene dict (nested dicts and lists of numbers, strings, booleans and None):
    copy.deepcopy's result at a fraction of its cost; anything else is deep-copied."""
    if type(x) is dict:
        return {k: v if type(v) in _ATOMS else tree_copy(v) for k, v in x.items()}
    if type(x) is list:
        return [v if type(v) in _ATOMS else tree_copy(v) for v in x]
    if type(x) in _ATOMS:
        return x
    return copy.deepcopy(x)


def entries(spec, lo: int, hi: int) -> list[Entry]:
    """The entries of points lo .. hi - 1."""
    first: dict = {}  # the other keys of a point -> the first valid entry with them
    out = []
    for i in range(lo, hi):
        point = spec.points[i]
        key = _others(point)
        e = None
        if key is not None and key in first:
            e = _with_values(first[key], i, point)
        if e is None:
            e = _full(spec, i, point)
            if key is not None and e.scene is not None and key not in first:
                first[key] = e
        out.append(e)
    return out


def _full(spec, i: int, point: dict) -> Entry:
    from ..plan import resolve_method
    from ..scene import from_dict
    d = point_scene_dict(spec, point)
    try:
        sc = from_dict(d)
        method, effects, _ = resolve_method(sc)
        ran = tree_copy(sc.raw)
        ran["effects"]["inertia"] = effects.inertia  # the effects that run (plan.RunPlan.effects)
        return Entry(i, ran, sc, method, None, batch_key(ran))
    except InputError as e:
        return Entry(i, d, None, None, str(e))


def _others(point: dict):
    """The point's keys other than the material values, as a dict key (None: not hashable)."""
    try:
        return json.dumps({k: v for k, v in point.items() if k not in _VALUE_KEYS}, sort_keys=True)
    except (TypeError, ValueError):
        return None


def _with_values(base: Entry, i: int, point: dict) -> Entry | None:
    """base's scene with the point's material values, or None where from_dict must decide."""
    from ..plan import resolve_method
    from ..scene import SCHEMA
    from ..scene.materials import regions
    sc = base.scene
    if sc.raw["material"].get("branches"):
        return None  # resolve refuses E, c1, c2 of a branch body: from_dict words it
    raw = tree_copy(sc.raw)
    mat = raw["material"]
    for k, v in point.items():
        if k not in _VALUE_KEYS:
            continue
        name = k.split(".")[1]
        if v is None or isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or \
                float not in SCHEMA["material"][name].types:
            return None  # a default, a type error or a non-number: from_dict's words
        mat[name] = float(v)
    try:
        names, elem_region, material = regions(sc.mesh, mat, sc.effects, sc.boundary)
        new = replace(sc, raw=raw, regions=names, elem_region=elem_region, material=material)
        method, effects, _ = resolve_method(new)
    except InputError:
        return None
    ran = tree_copy(raw)
    ran["effects"]["inertia"] = effects.inertia
    same = method == base.method and effects.inertia == base.scene_dict["effects"]["inertia"]
    return Entry(i, ran, new, method, None, base.batch if same else batch_key(ran))
