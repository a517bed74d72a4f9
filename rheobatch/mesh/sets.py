"""Node sets named by the scene: a set of the mesh (a physical-group name) or a geometric rule
{axis = "y", side = "min" | "max", tol = ...}."""
from __future__ import annotations

import numpy as np

from ..errors import InputError

AXES = {"x": 0, "y": 1, "z": 2}
RULE_KEYS = {"axis", "side", "tol"}
BAND = 0.01  # of the extent: the layer a face's nodes are compared with
FEW = 0.2  # a rule with the default tol that picks fewer than this share of the layer is refused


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
    # a face of a segmented (CT) mesh is rarely flat: the default tolerance then catches a node
    # or two and the support is a point, which gives forces off by orders of magnitude
    band = int(np.count_nonzero(np.abs(c - ref) <= BAND * ext))
    if len(nodes) < mesh.dim or ("tol" not in spec and len(nodes) < FEW * band):
        raise InputError(f"{fld}.tol", f"the rule picks {len(nodes)} node(s) within tol = {tol:.3g} m of {axis} "
                         f"{side}, but {band} lie within {BAND * ext:.3g} m ({100 * BAND:g} % of the body's "
                         f"extent): the face is uneven; give a tolerance, e.g. tol = {BAND * ext:.3g}")
    return nodes, a, side
