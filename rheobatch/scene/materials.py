"""The material of a scene: each layer's, region's and branch's values checked against the
schema's bounds, and the elements given to each region (layers along y, or cell sets)."""
from __future__ import annotations

import functools

import numpy as np

from ..effects import Effects
from ..errors import InputError
from ..models import Branch, Material, RegionMaterial
from .schema import MATERIAL_KEYS, SCHEMA, applicable_bound, check_bound

# every parameter of a spring, dashpot, Voigt or Maxwell branch
BRANCH_BOUND = "> 0"
MERGED_KEYS = (*MATERIAL_KEYS, "branches")


def region_material(m: dict, prefix: str = "material.", effects: Effects | None = None) -> RegionMaterial:
    """The material of one region from its (merged) keys, checked when effects are given."""
    from ..models import KINDS
    if m.get("branches"):
        branches = []
        for n, b in enumerate(m["branches"]):
            br = Branch(b["kind"], tuple(b[k] for k in KINDS[b["kind"]]), b.get("poisson", m["poisson"]))
            if effects is not None:
                _check_branch(f"{prefix}branches[{n}].", br, effects)
            branches.append(br)
        r = RegionMaterial(tuple(branches), float(m["density"]))
    else:
        r = RegionMaterial((Branch.three_element(m["E"], m["c1"], m["c2"], m["poisson"]),), float(m["density"]))
        if effects is not None:
            _check_branch(prefix, r.branches[0], effects)
    if effects is not None:
        _check_density(prefix, r.density, effects)
    return r


@functools.lru_cache(maxsize=256)
def _bound(key: str, eff: Effects) -> str:
    # kept per (key, effects): Effects is frozen, and its as_dict is most of a check's cost
    # where a sweep builds thousands of materials
    return applicable_bound(SCHEMA["material"][key], {"effects": eff.as_dict()})


@functools.lru_cache(maxsize=64)
def _limits(bound: str) -> tuple:
    """(lo, lo included, hi, hi included) of a bound ("> 0", ">= 0", "(a, b]", ...; "" none)."""
    if not bound:
        return -np.inf, True, np.inf, True
    if bound.startswith(">"):
        return float(bound.lstrip(">= ")), bound.startswith(">="), np.inf, True
    lo, hi = (float(x) for x in bound[1:-1].split(","))
    return lo, bound[0] == "[", hi, bound[-1] == "]"


@functools.lru_cache(maxsize=64)
def _three_element_limits(eff: Effects) -> tuple:
    """The limits of E, c1, c2, poisson and density for these effects (one tuple: a batch's
    every material is checked against it; a value outside goes to check_bound for the message)."""
    return tuple(_limits(_bound(k, eff)) for k in ("E", "c1", "c2")) + (
        _limits(SCHEMA["material"]["poisson"].bound), _limits(_bound("density", eff)))


def _within(v: float, lim: tuple) -> bool:
    lo, lo_in, hi, hi_in = lim
    return (lo <= v if lo_in else lo < v) and (v <= hi if hi_in else v < hi)


def _check_density(prefix: str, rho: float, eff: Effects):
    # a negative density is wrong whether or not inertia is simulated
    if not _within(rho, _three_element_limits(eff)[4]):
        check_bound(f"{prefix}density", rho, _bound("density", eff))


def check_region(prefix: str, r: RegionMaterial, eff: Effects):
    for n, b in enumerate(r.branches):
        _check_branch(prefix if len(r.branches) == 1 and b.kind == "three-element" else f"{prefix}branches[{n}].",
                      b, eff)
    _check_density(prefix, r.density, eff)


def _check_branch(prefix: str, b: Branch, eff: Effects):
    from ..models import KINDS
    if b.kind == "three-element":
        lim = _three_element_limits(eff)
        if all(_within(v, x) for v, x in zip((*b.values, b.poisson), lim)):  # the common case, without messages
            return
        for name in ("E", "c1", "c2"):
            check_bound(f"{prefix}{name}", b.get(name), _bound(name, eff))
    else:
        for name, v in zip(KINDS[b.kind], b.values):
            check_bound(f"{prefix}{name}", v, BRANCH_BOUND)
    check_bound(f"{prefix}poisson", b.poisson, SCHEMA["material"]["poisson"].bound)


def merged(base: dict, item: dict) -> dict:
    """A layer's or region's keys over the base material: a layer that gives E, c1 or c2 of a
    branch body, or branches, replaces what it names."""
    if base.get("branches") and any(k in item for k in ("E", "c1", "c2")):
        raise InputError("material.regions", "the body is given by material.branches: give a region or layer its "
                         "own branches, not E, c1, c2")
    return {k: item.get(k, base.get(k)) for k in MERGED_KEYS}


def regions(mesh, mat: dict, effects: Effects, boundary):
    """(region names, elem_region, Material): the base material everywhere, overridden by
    layers (along y) or by named regions."""
    ne = mesh.n_elem
    layers, named = mat["layers"], mat["regions"]
    if layers and named:
        raise InputError("material.regions", "give material.layers or material.regions, not both")
    if not layers and not named:
        return ("body",), np.zeros(ne, np.int64), Material((region_material(mat, "material.", effects),))
    elem_region = np.zeros(ne, np.int64)
    names, mats = ["body"], [region_material(mat, "material.", effects)]
    if layers:
        _layers(mesh, mat, layers, effects, names, mats, elem_region)
    else:
        seen = set()
        for n, reg in enumerate(named):
            name = reg["name"]
            if name not in mesh.cell_sets:
                have = ", ".join(sorted(mesh.cell_sets)) or "none"
                raise InputError(f"material.regions[{n}].name", f"the mesh has no cell set {name!r} (it has: {have})")
            if name in seen:
                raise InputError(f"material.regions[{n}].name", f"region {name!r} is listed twice")
            seen.add(name)
            rm = region_material(merged(mat, reg), f"material.regions[{n}].", effects)
            names.append(name)
            mats.append(rm)
            elem_region[mesh.cell_sets[name]] = len(mats) - 1
    used = np.unique(elem_region)
    keep = [i for i in range(len(names)) if i in set(used.tolist())]
    remap = np.full(len(names), -1, np.int64)
    remap[keep] = np.arange(len(keep))
    return tuple(names[i] for i in keep), remap[elem_region], Material(tuple(mats[i] for i in keep))


def _layers(mesh, mat, layers, effects, names, mats, elem_region) -> None:
    """Layers along y, bottom to top: each element goes to the layer holding its centre."""
    ne = mesh.n_elem
    yc = mesh.coords[mesh.conn][:, :, 1].mean(axis=1)
    y0 = float(mesh.coords[:, 1].min())
    height = mesh.extent(1)
    lo = y0
    assigned = np.zeros(ne, bool)
    for n, layer in enumerate(layers):
        top = y0 + layer["y_top"]
        if top <= lo:
            raise InputError(f"material.layers[{n}].y_top",
                             f"must increase bottom to top (> {lo - y0:g} m, got {layer['y_top']:g})")
        rm = region_material(merged(mat, layer), f"material.layers[{n}].", effects)
        sel = (yc > lo) & (yc <= top) & ~assigned
        if not sel.any():
            raise InputError(f"material.layers[{n}].y_top",
                             f"layer {n} holds no element: no element centre lies between {lo - y0:g} and "
                             f"{layer['y_top']:g} m above the bottom of the body, which is {height:g} m tall "
                             "(y_top is in metres, after mesh.scale)")
        names.append(f"layer{n}")
        mats.append(rm)
        elem_region[sel] = len(mats) - 1
        assigned |= sel
        lo = top
    if lo - y0 < height - 1e-12 * height:
        raise InputError(f"material.layers[{len(layers) - 1}].y_top",
                         f"the last layer must reach the top of the body ({height:g} m, got {lo - y0:g})")
