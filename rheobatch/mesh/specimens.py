"""Built-in specimens from a scene's mesh section: the cylinder's keys checked and its mesh
built (mesh.cylinder), and the next finer mesh of a built-in box or cylinder, for a statement
of mesh convergence.

Mesh section keys of the cylinder (SI units):
  shape = "cylinder"       a disc is a cylinder whose height is small against its diameter
  diameter, height [m]     both > 0; the axis is y, the support face at y = 0
  resolution               an integer >= 1: 2 x resolution element edges along a radius
  size [m]                 instead of resolution: the longest edge along a radius
  symmetry                 "full" (default) or "quarter" (x >= 0, z >= 0, its planes
                           x = 0 and z = 0 held normally: the node sets symmetry_x, symmetry_z)

A quarter model's forces are the forces on the quarter (what it simulates): its total
support force is a quarter of the whole specimen's.  `whole_specimen_factor` gives the
multiplier (4) for comparing it with a load cell under the whole specimen.
"""
from __future__ import annotations

import math

from ..errors import InputError
from . import cylinder as cyl

SHAPES = ("cylinder",)
CYLINDER_KEYS = ("diameter", "height", "resolution", "size", "symmetry")
DEFAULT_RESOLUTION = 2
#: a specimen larger than this across is more likely lengths in mm given as metres
LARGE_SPECIMEN_M = 1.0


def _number(ms: dict, key: str):
    v = ms.get(key)
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
        raise InputError(f"mesh.{key}", f"must be a number > 0 [m] (got {v!r})")
    return float(v)


def check_cylinder(ms: dict) -> tuple[dict, list[str]]:
    """(the cylinder's keys resolved: diameter, height, resolution, symmetry; warnings) of a
    mesh section with shape = "cylinder"; InputError naming the key otherwise."""
    shape = ms.get("shape")
    if shape not in SHAPES:
        raise InputError("mesh.shape", f"must be one of {', '.join(SHAPES)} (got {shape!r}); a disc is a cylinder "
                         "with a small height")
    d, h = _number(ms, "diameter"), _number(ms, "height")
    for key, v in (("diameter", d), ("height", h)):
        if v is None:
            raise InputError(f"mesh.{key}", f"is required with mesh.shape = 'cylinder' (the specimen's {key}, m)")
    res, size = ms.get("resolution"), _number(ms, "size")
    if res is not None and size is not None:
        raise InputError("mesh.size", "give mesh.resolution or mesh.size, not both")
    if res is None:
        res = DEFAULT_RESOLUTION if size is None else cyl.size_to_resolution(d / 2, size)
    elif isinstance(res, bool) or not isinstance(res, int) or res < cyl.MIN_RESOLUTION:
        raise InputError("mesh.resolution", f"must be an integer >= {cyl.MIN_RESOLUTION} (2 x resolution element "
                         f"edges along a radius; got {res!r})")
    sym = ms.get("symmetry") or "full"
    if sym not in cyl.SYMMETRIES:
        raise InputError("mesh.symmetry", f"must be one of {', '.join(map(repr, cyl.SYMMETRIES))} (got {sym!r})")
    from .. import config
    n_nodes, n_elem = cyl.counts(d, h, res, sym)
    config._check(n_elem, n_nodes, 3, "mesh.resolution" if size is None else "mesh.size")  # before building it
    warnings = []
    if max(d, h) > LARGE_SPECIMEN_M:
        warnings.append(f"the cylinder is {max(d, h):g} m across: lengths are in metres (a 20 mm diameter is "
                        "diameter = 0.02)")
    return {"diameter": d, "height": h, "resolution": int(res), "symmetry": sym}, warnings


def build(ms: dict):
    """(Mesh, warnings) of a mesh section with a shape."""
    c, warnings = check_cylinder(ms)
    return cyl.cylinder(c["diameter"], c["height"], c["resolution"], c["symmetry"]), warnings


def symmetry_holds(mesh, ms: dict) -> tuple:
    """((node indices, axis), ...) whose displacement along the axis is held: the symmetry
    planes of a quarter model (none otherwise)."""
    if ms.get("shape") is None or (ms.get("symmetry") or "full") == "full":
        return ()
    return tuple((mesh.node_sets[name], axis) for name, axis in cyl.SYMMETRY_SETS.items())


def whole_specimen_factor(ms: dict) -> float:
    """The factor from the modelled body's total force to the whole specimen's: 4 for a
    quarter model, 1 otherwise."""
    return 4.0 if ms.get("shape") is not None and ms.get("symmetry") == "quarter" else 1.0


def summary_line(mesh, ms: dict) -> str:
    """The run summary's mesh line: dimension, a 2D mesh's thickness, counts, and what a
    quarter model's forces are."""
    line = mesh.describe()
    factor = whole_specimen_factor(ms)
    if factor != 1.0:
        line += f"; a quarter model: its forces are the quarter's (x {factor:g} for the whole specimen)"
    return line


def finer_section(ms: dict, ratio: float = 2.0) -> dict:
    """The mesh section of the next finer mesh of a built-in specimen: the cylinder at
    `finer(resolution, ratio)`, or the box with `ratio` times as many cells per axis (rounded
    up) over the same extent.  A mesh file cannot be refined here: InputError."""
    if not ratio > 1:
        raise InputError("ratio", f"must be > 1 (got {ratio!r})")
    out = dict(ms)
    if ms.get("file") is not None:
        raise InputError("mesh.file", "a mesh file cannot be refined by rheobatch: mesh it finer with its mesher "
                         "(the built-in box and cylinder can be)")
    if ms.get("shape") is not None:
        c, _ = check_cylinder(ms)
        out.update(resolution=cyl.finer(c["resolution"], ratio), size=None)
        return out
    nodes, spacing = ms["nodes"], ms["spacing"]
    cells = [max(n, int(math.ceil((n - 1) * ratio - 1e-9)) + 1) - 1 for n in nodes]
    out["nodes"] = [c + 1 for c in cells]
    out["spacing"] = [h * (n - 1) / c for h, n, c in zip(spacing, nodes, cells)]
    return out


def finer(scene, ratio: float = 2.0):
    """The same scene on the next finer mesh of its built-in specimen (finer_section)."""
    from .. import scene as scn
    d = scene.to_dict()
    d["mesh"] = finer_section(d["mesh"], ratio)
    return scn.from_dict(d)
