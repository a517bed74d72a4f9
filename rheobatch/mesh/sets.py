"""Node sets named by the scene: a set of the mesh (a physical-group name) or a geometric rule
{axis = "y", side = "min" | "max", tol = ...}."""
from __future__ import annotations

import numpy as np

from ..errors import InputError

AXES = {"x": 0, "y": 1, "z": 2}
RULE_KEYS = {"axis", "side", "tol"}


def select(mesh, spec, fld: str) -> tuple[np.ndarray, int | None, str | None]:
    """(sorted node indices, rule axis or None, rule side or None) of a set spec."""
    if isinstance(spec, str):
        if spec not in mesh.node_sets:
            have = ", ".join(sorted(mesh.node_sets)) or "none"
            raise InputError(fld, f"the mesh has no node set {spec!r} (it has: {have}); name one, or give a "
                             "rule such as { axis = \"y\", side = \"min\" }")
        nodes = mesh.node_sets[spec]
        if len(nodes) == 0:
            raise InputError(fld, f"node set {spec!r} is empty")
        return nodes, None, None
    if not isinstance(spec, dict):
        raise InputError(fld, f"must be a set name or a rule table {{ axis, side, tol }} (got {spec!r})")
    for k in spec:
        if k not in RULE_KEYS:
            raise InputError(f"{fld}.{k}", f"unknown key (allowed: {', '.join(sorted(RULE_KEYS))})")
    axis = spec.get("axis", "y")
    if axis not in AXES or AXES[axis] >= mesh.dim:
        allowed = ", ".join(a for a, i in AXES.items() if i < mesh.dim)
        raise InputError(f"{fld}.axis", f"must be one of {allowed} (got {axis!r})")
    side = spec.get("side")
    if side not in ("min", "max"):
        raise InputError(f"{fld}.side", f"must be 'min' or 'max' (got {side!r})")
    a = AXES[axis]
    ext = mesh.extent(a)
    tol = spec.get("tol", 1e-6 * ext)
    if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not (tol >= 0):
        raise InputError(f"{fld}.tol", f"must be a number >= 0 [m] (got {tol!r})")
    c = mesh.coords[:, a]
    ref = c.min() if side == "min" else c.max()
    nodes = np.flatnonzero(np.abs(c - ref) <= tol)
    return nodes, a, side
