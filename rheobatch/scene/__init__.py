"""Scenes: TOML (or dict) -> validated, frozen description of one forward run.

A scene is mesh + boundary + material (by region) + loading protocol + effects + integrator +
output sampling.  SCHEMA below is the single source of the keys, their types, units,
defaults and allowed ranges; unknown keys are rejected.  `resolve` fills defaults and
checks types; `from_dict` checks values, builds (or reuses) the mesh, resolves the boundary
sets and assigns the material to regions.
"""
from __future__ import annotations

import copy
import json
import math
import os
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from . import config
from ._cache import LRU
from .catalog import METHODS, PRESETS, SOLVERS  # noqa: E402,F401
from .effects import Effects
from .errors import InputError
from .mesh import Mesh, box3d, rect2d
from .mesh.sets import AXES, select
from .models import Branch, Material, RegionMaterial

# section -> key -> (python types, default, unit, description)
SCHEMA: dict[str, dict[str, tuple]] = {
    "mesh": {
        "file": ((str,), None, "-", "a mesh file meshio reads (.msh, .vtu, .vtk, .inp, .mesh); relative to the "
                 "scene file's folder; absent: the built-in box"),
        "scale": ((int, float), 1.0, "-", "file length unit in m (0.001 for a file in mm)"),
        "dim": ((int,), 3, "-", "box: 2 (triangles, plane strain) or 3 (tetrahedra); file: picked from the cells"),
        "nodes": ((list,), None, "-", "box: nodes per axis [nx, ny(, nz)], each >= 2; default 5 per axis"),
        "spacing": ((list,), None, "m", "box: node spacing per axis; default 0.01 per axis"),
        "diagonal": ((str,), "up", "-", "2D box only: square split 'up' (0,0)-(1,1) or 'down'"),
        "thickness": ((int, float), 1.0, "m", "2D only: out-of-plane thickness"),
        "hold_z": ((bool,), False, "-", "3D only: fix every node in z (a plane-strain slab)"),
    },
    "boundary": {
        "support": ((str, dict), "bottom", "-", "fixed nodes: a node-set name or a rule "
                    "{ axis = \"y\", side = \"min\", tol = [m] }"),
        "plate": ((str, dict), "top", "-", "pushed nodes: a node-set name or a rule; the plate moves along the "
                  "rule's axis (default y), into the body"),
        "plate_lateral": ((str,), "bonded", "-", "'bonded' (paper: in-plane motion of plate nodes fixed) or "
                          "'free' (frictionless plate)"),
    },
    "material": {
        "E": ((int, float), 8.0, "Pa", "Young's modulus of the Voigt spring"),
        "c1": ((int, float), 5.0, "Pa*s", "viscosity of the Voigt dashpot"),
        "c2": ((int, float), 40.0, "Pa*s", "viscosity of the series (plastic) dashpot"),
        "poisson": ((int, float), 0.43, "-", "Poisson ratio, in (-1, 0.5)"),
        "density": ((int, float), 1000.0, "kg/m^3", "mass density (used only with inertia)"),
        "layers": ((list,), None, "-", "optional layers along y, bottom to top: "
                   "tables with y_top [m] and any of E, c1, c2, poisson, density"),
        "regions": ((list,), None, "-", "optional parameters by region: tables with name (a cell set of the "
                    "mesh, e.g. a gmsh physical group) and any of E, c1, c2, poisson, density, branches"),
        "branches": ((list,), None, "-", "optional parallel branches instead of E, c1, c2: tables with kind "
                     "(three-element, spring, dashpot, voigt, maxwell), its parameters and optionally poisson"),
    },
    "protocol": {
        "depth": ((int, float), 0.006, "m", "push depth d of the plate, 0 < d < body extent along the push axis"),
        "t_push": ((int, float), 120.0, "s", "push duration t_p > 0"),
        "t_keep": ((int, float), 120.0, "s", "keep duration t_k >= 0"),
        "t_release": ((int, float), None, "s", "release duration t_r > 0; default t_k"),
    },
    "effects": {
        "inertia": ((bool,), True, "-", "lumped-mass inertia"),
        "voigt_viscosity": ((bool,), True, "-", "Voigt dashpot c1 (off: Maxwell body)"),
        "plastic_flow": ((bool,), True, "-", "series dashpot c2 (off: Kelvin-Voigt body)"),
        "release": ((bool,), True, "-", "simulate the release phase"),
        "constraints": ((str,), "exact", "-", "'exact' prescribed DOFs or 'lagrange' (paper Eq. 2)"),
        "omega": ((int, float), 50.0, "rad/s", "Eq. 2 stabilisation frequency (lagrange only)"),
    },
    "integrator": {
        "method": ((str,), "auto", "-", "auto | " + " | ".join(METHODS[1:])),
        "dt": ((int, float, str), "auto", "s", "time step, at most the output interval, or 'auto': the steps that reach "
               "integrator.tolerance (explicit: an upper bound; it "
               "sub-steps below its stability limit)"),
        "tolerance": ((int, float), 1e-4, "-", "with dt = 'auto': the relative error of the support-force history "
                      "(of its peak) the steps aim at, in [1e-5, 1e-2] (the range validated against the "
                      "reference integrator)"),
        "iv_update": ((str,), "exact", "-", "internal-variable update: 'exact' exponential or 'backward-euler'"),
        "mass_scaling": ((int, float), 1.0, "-", "explicit only: density multiplier >= 1"),
        "max_steps": ((int,), 20_000_000, "-", "explicit only: refuse runs needing more steps"),
        "rtol": ((int, float), 1e-9, "-", "reference only: relative tolerance"),
        "solver": ((str,), "auto", "-", "semi-implicit and quasi-static only: 'modal' (uniform bodies: one "
                   "eigendecomposition, O(n) steps), 'sparse' (any body: a sparse factorization per step size) or "
                   "'auto' (modal where it is faster)"),
    },
    "output": {
        "dt": ((int, float), 1.0, "s", "sampling interval of forces and displacements, from each phase start; "
               "each phase end is recorded too"),
        "displacements": ((bool,), True, "-", "write displacement histories of all nodes"),
    },
}
MATERIAL_KEYS = ("E", "c1", "c2", "poisson", "density")
LAYER_KEYS = {"y_top", "branches", *MATERIAL_KEYS}
REGION_KEYS = {"name", "branches", *MATERIAL_KEYS}
BRANCH_UNITS = {"E": "Pa", "c1": "Pa*s", "c2": "Pa*s", "c": "Pa*s"}
BOX_KEYS = ("dim", "nodes", "spacing", "diagonal")


@dataclass(frozen=True)
class Protocol:
    depth: float  # [m]
    t_push: float  # [s]
    t_keep: float  # [s]
    t_release: float  # [s]

    @property
    def speed(self) -> float:
        """Plate speed during the push [m/s]."""
        return self.depth / self.t_push


@dataclass(frozen=True)
class Integrator:
    method: str
    dt: float | str  # [s] or "auto"
    iv_update: str
    mass_scaling: float
    max_steps: int
    rtol: float
    solver: str = "auto"
    tolerance: float = 1e-4


@dataclass(frozen=True)
class Output:
    dt: float
    displacements: bool


@dataclass(frozen=True, eq=False)
class Boundary:
    """Resolved boundary sets: support nodes (fixed in every axis), plate nodes (pushed along
    `axis` in `direction` (+1/-1); lateral motion fixed when bonded), hold_z."""

    support: np.ndarray
    plate: np.ndarray
    axis: int
    direction: int
    lateral: str  # "bonded" | "free"
    hold_z: bool = False

    def key(self) -> str:
        """Identifies the boundary conditions for caches kept with the mesh."""
        return json.dumps([self.support.tolist(), self.plate.tolist(), self.axis, self.direction, self.lateral,
                           self.hold_z])


@dataclass(frozen=True, eq=False)
class Scene:
    """A validated scene, in SI units: mesh (coordinates [m]), boundary, regions and material
    (moduli [Pa], viscosities [Pa*s], density [kg/m^3]), protocol (depth [m], t_push, t_keep,
    t_release [s]), effects, integrator (dt [s] or "auto"), output (dt [s]).  `raw` is the
    resolved scene dict (defaults filled), the record written to run.json."""

    raw: dict  # fully resolved nested dict (defaults filled); the record of the scene
    mesh: Mesh = field(repr=False)
    boundary: Boundary = field(repr=False)
    regions: tuple  # region names, in the order of material.regions
    elem_region: np.ndarray = field(repr=False)  # (n_elem,) region index of each element
    material: Material = field(repr=False)
    protocol: Protocol
    effects: Effects
    integrator: Integrator
    output: Output
    warnings: tuple = ()  # one-line warnings about the input (mesh import, locking)

    def to_dict(self) -> dict:
        """A copy of the resolved scene dict (SI units), which from_dict accepts."""
        return copy.deepcopy(self.raw)

    def to_json(self) -> str:
        """The resolved scene dict as JSON (sorted keys)."""
        return json.dumps(self.raw, sort_keys=True)

    def replace(self, **sections) -> Scene:
        """A new scene with some keys changed: replace(material={"E": 10.0})."""
        d = self.to_dict()
        for sec, vals in sections.items():
            d.setdefault(sec, {}).update(vals)
        return from_dict(d)

    def with_material(self, material: Material) -> Scene:
        """The same scene with another material of the same region layout (no re-validation
        of the mesh; the material's values are checked)."""
        if len(material.regions) != len(self.regions):
            raise InputError("material", f"needs {len(self.regions)} regions (got {len(material.regions)})")
        for n, r in enumerate(material.regions):
            check_region(f"material.regions[{n}]." if len(self.regions) > 1 else "material.", r, self.effects)
        raw = copy.deepcopy(self.raw)
        if len(self.regions) == 1 and material.is_three_element():
            b = material.regions[0].branches[0]
            raw["material"].update(E=b.get("E"), c1=b.get("c1"), c2=b.get("c2"), poisson=b.poisson,
                                   density=material.regions[0].density)
        from dataclasses import replace
        return replace(self, raw=raw, material=material)

    def material_with(self, values: dict) -> Material:
        """The material with the base values E, c1, c2, poisson, density changed (layers and
        regions that do not set a value inherit it, as in the scene file); checked."""
        for k in values:
            if k not in MATERIAL_KEYS:
                raise InputError(f"material.{k}", f"unknown key (allowed: {', '.join(MATERIAL_KEYS)})")
        mat = dict(self.raw["material"])
        for k, v in values.items():
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
                raise InputError(f"material.{k}", f"must be a number (got {type(v).__name__} {v!r})")
            mat[k] = float(v)
        if mat.get("branches") and any(k in values for k in ("E", "c1", "c2")):
            raise InputError("material.E", "the body is given by material.branches; its E, c1, c2 are per branch")
        extra = self.raw["material"]["layers"] or self.raw["material"]["regions"] or []
        out = []
        for name in self.regions:
            if name == "body":
                out.append(_region_material(mat, "material.", self.effects))
                continue
            if name.startswith("layer") and self.raw["material"]["layers"]:
                item = extra[int(name[5:])]
            else:
                item = next(r for r in extra if r["name"] == name)
            out.append(_region_material(_merged(mat, item), f"material.{name}.", self.effects))
        return Material(tuple(out))

    @property
    def height(self) -> float:
        """Extent of the body along the push axis [m]."""
        return self.mesh.extent(self.boundary.axis)

    @property
    def support_dofs(self) -> np.ndarray:
        """DOFs of the support nodes, node-major (the recorded reaction forces)."""
        m = self.mesh
        return (self.boundary.support[:, None] * m.dim + np.arange(m.dim)).ravel()


# ------------------------------------------------------------------ types and defaults
def _type_name(types) -> str:
    names = {bool: "a boolean", int: "an integer", float: "a number", str: "a string", list: "a list",
             dict: "a table"}
    return " or ".join(dict.fromkeys(names[t] for t in types))


def _check_type(fld: str, value, types):
    if isinstance(value, bool) and bool not in types:
        raise InputError(fld, f"must be {_type_name(types)} (got {value!r})")
    if not isinstance(value, types):
        raise InputError(fld, f"must be {_type_name(types)} (got {type(value).__name__} {value!r})")
    if isinstance(value, float) and not math.isfinite(value):
        raise InputError(fld, f"must be finite (got {value!r})")


def _positive(fld, v, allow_zero=False):
    if (v < 0) if allow_zero else (v <= 0):
        raise InputError(fld, f"must be {'>= 0' if allow_zero else '> 0'} (got {v!r})")


def resolve(d: dict) -> dict:
    """Check keys and types and fill defaults; returns a new nested dict."""
    if not isinstance(d, dict):
        raise InputError("scene", "must be a table")
    for sec in d:
        if sec not in SCHEMA:
            raise InputError(sec, f"unknown section (allowed: {', '.join(SCHEMA)})")
    out = {}
    for sec, keys in SCHEMA.items():
        given = d.get(sec, {})
        if not isinstance(given, dict):
            raise InputError(sec, "must be a table")
        for k in given:
            if k not in keys:
                raise InputError(f"{sec}.{k}", f"unknown key (allowed: {', '.join(keys)})")
        res = {}
        for k, (types, default, _unit, _doc) in keys.items():
            if k in given and given[k] is not None:
                _check_type(f"{sec}.{k}", given[k], types)
                v = given[k]
                res[k] = float(v) if float in types and not isinstance(v, (list, bool, str, dict)) else v
            else:
                res[k] = copy.deepcopy(default)
        out[sec] = res
    ms = out["mesh"]
    if ms["file"] is not None:
        for k in BOX_KEYS:
            v = d.get("mesh", {}).get(k)
            if k != "dim" and v is not None and v != SCHEMA["mesh"][k][1]:
                raise InputError(f"mesh.{k}", "describes the built-in box; it cannot be combined with mesh.file")
    if ms["file"] is not None:
        ms["dim"] = d.get("mesh", {}).get("dim")  # a file's cells decide unless dim is given
    dim = ms["dim"]
    if dim not in (2, 3) and not (dim is None and ms["file"] is not None):
        raise InputError("mesh.dim", f"must be 2 or 3 (got {dim})")
    if ms["file"] is None:
        for key, default, typ in (("nodes", 5, (int,)), ("spacing", 0.01, (int, float))):
            v = ms[key]
            if v is None:
                v = [default] * dim
            if len(v) != dim:
                raise InputError(f"mesh.{key}", f"must have {dim} entries for dim = {dim} (got {len(v)})")
            for x in v:
                _check_type(f"mesh.{key}", x, typ)
            ms[key] = [float(x) for x in v] if key == "spacing" else list(v)
    if out["protocol"]["t_release"] is None:
        out["protocol"]["t_release"] = out["protocol"]["t_keep"]
    for key, allowed, tag in (("layers", LAYER_KEYS, "layers"), ("regions", REGION_KEYS, "regions")):
        items = out["material"][key]
        if items is None:
            continue
        for n, item in enumerate(items):
            fld = f"material.{tag}[{n}]"
            if not isinstance(item, dict):
                raise InputError(fld, "must be a table")
            for k in item:
                if k not in allowed:
                    raise InputError(f"{fld}.{k}", f"unknown key (allowed: {', '.join(sorted(allowed))})")
            need = "y_top" if key == "layers" else "name"
            if need not in item:
                raise InputError(f"{fld}.{need}", "is required" + (" (top of the layer, m)" if key == "layers"
                                                                 else " (a cell set of the mesh)"))
            for k, v in item.items():
                _check_type(f"{fld}.{k}", v, (str,) if k == "name" else (list,) if k == "branches" else (int, float))
            items[n] = {k: (v if k == "name" else _branch_tables(v, f"{fld}.branches") if k == "branches"
                            else float(v)) for k, v in item.items()}
    if out["material"]["branches"] is not None:
        given = d.get("material", {})
        for k in ("E", "c1", "c2"):
            if given.get(k) is not None:
                raise InputError(f"material.{k}", "the body is given by material.branches; put the parameters in "
                                 "its branch tables")
            out["material"][k] = None
        out["material"]["branches"] = _branch_tables(out["material"]["branches"], "material.branches")
    for k in ("support", "plate"):
        spec = out["boundary"][k]
        if isinstance(spec, dict):
            out["boundary"][k] = {kk: (float(v) if kk == "tol" and isinstance(v, int) and not isinstance(v, bool)
                                       else v) for kk, v in spec.items()}
    return out


# ------------------------------------------------------------------ values
def _branch_tables(items, fld: str) -> list[dict]:
    """Check the keys and types of branch tables; values are checked with the material."""
    from .models import KINDS
    if not items:
        raise InputError(fld, "needs at least one branch table")
    out = []
    for n, b in enumerate(items):
        f = f"{fld}[{n}]"
        if not isinstance(b, dict):
            raise InputError(f, "must be a table with kind and its parameters")
        kind = b.get("kind")
        if kind not in KINDS:
            raise InputError(f"{f}.kind", f"must be one of {', '.join(KINDS)} (got {kind!r})")
        allowed = ("kind", *KINDS[kind], "poisson")
        for k in b:
            if k not in allowed:
                raise InputError(f"{f}.{k}", f"unknown key for a {kind} branch (allowed: {', '.join(allowed[1:])})")
        for k in KINDS[kind]:
            if k not in b:
                raise InputError(f"{f}.{k}", f"is required for a {kind} branch [{BRANCH_UNITS[k]}]")
        res = {"kind": kind}
        for k in allowed[1:]:
            if k in b:
                _check_type(f"{f}.{k}", b[k], (int, float))
                res[k] = float(b[k])
        out.append(res)
    return out


def _region_material(m: dict, prefix: str = "material.", effects: Effects | None = None) -> RegionMaterial:
    """The material of one region from its (merged) keys, checked when effects are given."""
    from .models import KINDS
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


def _check_density(prefix: str, rho: float, eff: Effects):
    if eff.inertia or rho != 0:
        # a negative density is wrong whether or not inertia is simulated
        _positive(f"{prefix}density", rho, allow_zero=not eff.inertia)


def check_region(prefix: str, r: RegionMaterial, eff: Effects):
    for n, b in enumerate(r.branches):
        _check_branch(prefix if len(r.branches) == 1 and b.kind == "three-element" else f"{prefix}branches[{n}].",
                      b, eff)
    _check_density(prefix, r.density, eff)


def _check_branch(prefix: str, b: Branch, eff: Effects):
    from .models import KINDS
    if b.kind == "three-element":
        _positive(f"{prefix}E", b.get("E"))
        _positive(f"{prefix}c1", b.get("c1"), allow_zero=not eff.voigt_viscosity)
        _positive(f"{prefix}c2", b.get("c2"), allow_zero=not eff.plastic_flow)
    else:
        for name, v in zip(KINDS[b.kind], b.values):
            _positive(f"{prefix}{name}", v)
    if not (-1.0 < b.poisson < 0.5):
        raise InputError(f"{prefix}poisson", f"must be in (-1, 0.5) (got {b.poisson!r})")


MERGED_KEYS = (*MATERIAL_KEYS, "branches")


def _merged(base: dict, item: dict) -> dict:
    """A layer's or region's keys over the base material: a layer that gives E, c1 or c2 of a
    branch body, or branches, replaces what it names."""
    if base.get("branches") and any(k in item for k in ("E", "c1", "c2")):
        raise InputError("material.regions", "the body is given by material.branches: give a region or layer its "
                         "own branches, not E, c1, c2")
    return {k: item.get(k, base.get(k)) for k in MERGED_KEYS}


def from_dict(d: dict, base_dir: str | os.PathLike | None = None) -> Scene:
    """Validate a scene dict and build the Scene.  A relative mesh.file resolves against
    base_dir (the scene file's folder; default the working folder).  Values are SI: lengths
    [m], times [s], moduli [Pa], viscosities [Pa*s], density [kg/m^3]."""
    r = resolve(d)
    ms, bd, mat, pr, eff, it, outp = (r[s] for s in ("mesh", "boundary", "material", "protocol", "effects",
                                                      "integrator", "output"))
    if ms["file"] is None:
        dim = ms["dim"]
        for n in ms["nodes"]:
            if n < 2:
                raise InputError("mesh.nodes", f"every axis needs >= 2 nodes (got {ms['nodes']})")
        for h in ms["spacing"]:
            _positive("mesh.spacing", h)
        if ms["diagonal"] not in ("up", "down"):
            raise InputError("mesh.diagonal", f"must be 'up' or 'down' (got {ms['diagonal']!r})")
        config.check_box_size(ms["nodes"], dim)
    _positive("mesh.scale", ms["scale"])
    _positive("mesh.thickness", ms["thickness"])
    if bd["plate_lateral"] not in ("bonded", "free"):
        raise InputError("boundary.plate_lateral", f"must be 'bonded' or 'free' (got {bd['plate_lateral']!r})")
    if eff["constraints"] not in ("exact", "lagrange"):
        raise InputError("effects.constraints", f"must be 'exact' or 'lagrange' (got {eff['constraints']!r})")
    if eff["constraints"] == "lagrange":
        _positive("effects.omega", eff["omega"])
        if not eff["inertia"]:
            raise InputError("effects.constraints", "'lagrange' (Eq. 2) needs effects.inertia = true")
    effects = Effects(inertia=eff["inertia"], voigt_viscosity=eff["voigt_viscosity"],
                      plastic_flow=eff["plastic_flow"], release=eff["release"],
                      constraints=eff["constraints"], omega=eff["omega"] if eff["constraints"] == "lagrange" else 0.0)
    _region_material(mat, "material.", effects)
    _positive("protocol.depth", pr["depth"])
    _positive("protocol.t_push", pr["t_push"])
    _positive("protocol.t_keep", pr["t_keep"], allow_zero=True)
    if eff["release"]:
        _positive("protocol.t_release", pr["t_release"])
    if it["method"] not in METHODS:
        raise InputError("integrator.method", f"must be one of {', '.join(METHODS)} (got {it['method']!r})")
    if isinstance(it["dt"], str):
        if it["dt"] != "auto":
            raise InputError("integrator.dt", f"must be a step [s] > 0 or 'auto' (got {it['dt']!r})")
    else:
        _positive("integrator.dt", it["dt"])
    if not (1e-5 <= it["tolerance"] <= 1e-2):
        raise InputError("integrator.tolerance", f"must be in [1e-5, 1e-2] (got {it['tolerance']!r})")
    if it["iv_update"] not in ("exact", "backward-euler"):
        raise InputError("integrator.iv_update", f"must be 'exact' or 'backward-euler' (got {it['iv_update']!r})")
    if it["mass_scaling"] < 1:
        raise InputError("integrator.mass_scaling", f"must be >= 1 (got {it['mass_scaling']!r})")
    _positive("integrator.max_steps", it["max_steps"])
    if not (0 < it["rtol"] < 1):
        raise InputError("integrator.rtol", f"must be in (0, 1) (got {it['rtol']!r})")
    if it["solver"] == "dense":
        raise InputError("integrator.solver", "'dense' was replaced by 'sparse' (the same scheme and numbers, "
                         "with sparse factorizations); use 'sparse' or 'auto'")
    if it["solver"] not in SOLVERS:
        raise InputError("integrator.solver", f"must be one of {', '.join(SOLVERS)} (got {it['solver']!r})")
    _positive("output.dt", outp["dt"])

    mesh, warnings = _mesh(ms, base_dir)
    if ms["file"] is not None:
        ms["file"] = str(_mesh_path(ms["file"], base_dir).resolve())
        ms["dim"] = mesh.dim
    if ms["hold_z"] and mesh.dim != 3:
        raise InputError("mesh.hold_z", "applies to 3D meshes only")
    config.check_mesh_size(mesh)
    boundary = _boundary(mesh, bd, ms["hold_z"])
    height = mesh.extent(boundary.axis)
    if pr["depth"] >= height:
        raise InputError("protocol.depth", f"must be < body height {height:g} m (got {pr['depth']!r}); "
                         "a deeper push inverts elements")
    names, elem_region, material = _regions(mesh, mat, effects, boundary)
    return Scene(
        raw=r, mesh=mesh, boundary=boundary, regions=names, elem_region=elem_region, material=material,
        protocol=Protocol(pr["depth"], pr["t_push"], pr["t_keep"], pr["t_release"]),
        effects=effects,
        integrator=Integrator(it["method"], it["dt"], it["iv_update"], it["mass_scaling"], it["max_steps"],
                              it["rtol"], it["solver"], it["tolerance"]),
        output=Output(outp["dt"], outp["displacements"]), warnings=tuple(warnings))


_MESHES = LRU(8)


def _mesh(ms: dict, base_dir) -> tuple[Mesh, list[str]]:
    """The mesh of a resolved mesh section, shared by every scene with the same section (meshes
    are immutable), so its cached geometry, operators and factorizations are built once: a
    sweep builds thousands of scenes on one mesh.  A file's cache key includes its size and
    modification time."""
    if ms["file"] is None:
        key = json.dumps({k: ms[k] for k in ("dim", "nodes", "spacing", "diagonal", "thickness")}, sort_keys=True)

        def make():
            if ms["dim"] == 3:
                return box3d(*ms["nodes"], *ms["spacing"]), []
            return rect2d(*ms["nodes"], *ms["spacing"], diagonal=ms["diagonal"], thickness=ms["thickness"]), []
        return _MESHES.get(key, make)
    path = _mesh_path(ms["file"], base_dir)
    try:
        st = path.stat()
    except OSError:
        raise InputError("mesh.file", f"{path} not found") from None
    key = json.dumps([str(path.resolve()), st.st_size, st.st_mtime_ns, ms["scale"], ms["thickness"]])

    def read(dim=None):
        from .mesh.read import read_mesh
        res = read_mesh(path, scale=ms["scale"], dim=dim, thickness=ms["thickness"])
        return res.mesh, list(res.warnings)
    mesh, warnings = _MESHES.get(key, read)
    if ms["dim"] is not None and mesh.dim != ms["dim"]:
        read(ms["dim"])  # the reader says why the file is not a dim-D mesh
    size = max(mesh.extent(k) for k in range(mesh.dim))
    if size > LARGE_SPECIMEN_M:
        warnings = [*warnings, f"the body is {size:g} m across after mesh.scale = {ms['scale']:g}: if the file's "
                    f"lengths are in mm, set mesh.scale = 0.001"]
    return mesh, warnings


# a soft-tissue or food specimen larger than this is more likely a file in mm read as metres
LARGE_SPECIMEN_M = 1.0


def _mesh_path(file: str, base_dir) -> Path:
    path = Path(file).expanduser()
    return path if path.is_absolute() else Path(base_dir or ".") / path


def _boundary(mesh: Mesh, bd: dict, hold_z: bool) -> Boundary:
    support, s_axis, s_side = select(mesh, bd["support"], "boundary.support")
    plate, p_axis, p_side = select(mesh, bd["plate"], "boundary.plate")
    axis = p_axis if p_axis is not None else (s_axis if s_axis is not None else AXES["y"])
    both = np.intersect1d(support, plate)
    if len(both):
        raise InputError("boundary.plate", f"shares {len(both)} node(s) with boundary.support (first: node "
                         f"{int(mesh.node_ids[both[0]])}); the plate and the support must be apart")
    _check_parts_supported(mesh, support)
    c = mesh.coords[:, axis]
    gap = float(c[support].mean() - c[plate].mean())
    if gap == 0.0:
        raise InputError("boundary.plate", "lies level with the support along the push axis; the plate must face it")
    direction = 1 if gap > 0 else -1
    if p_side is not None and (p_side == "max") != (direction < 0):
        raise InputError("boundary.plate", f"side = {p_side!r} moves the plate away from the support")
    return Boundary(support=support, plate=plate, axis=axis, direction=direction, lateral=bd["plate_lateral"],
                    hold_z=hold_z)


def _parts(mesh: Mesh) -> tuple[int, np.ndarray]:
    """(number of connected parts, (n_elem,) part index of each element), the same numbers as
    rheobatch.mesh.read.parts (parts in the order of their lowest node; a node no element
    uses is a part of its own), by union-find in numpy: a generated box does not import
    scipy.sparse.csgraph (and with it scipy.sparse.linalg and scipy.linalg) for this check."""
    conn = np.asarray(mesh.conn, np.int64)
    a = np.repeat(conn[:, :1], conn.shape[1] - 1, axis=1).ravel()  # elements link their first node to the others
    b = conn[:, 1:].ravel()
    root = np.arange(mesh.n_nodes)
    while True:
        ra, rb = root[a], root[b]
        apart = ra != rb
        if not apart.any():
            break
        # hook each root onto the smallest root it links to (pointers only decrease: no cycles)
        np.minimum.at(root, np.maximum(ra, rb)[apart], np.minimum(ra, rb)[apart])
        while True:  # pointer jumping: every node to its tree's root
            up = root[root]
            if np.array_equal(up, root):
                break
            root = up
    roots, node_label = np.unique(root, return_inverse=True)  # each root is its part's lowest node
    return len(roots), node_label[conn[:, 0]]


def _check_parts_supported(mesh: Mesh, support: np.ndarray):
    """A part of the body that no support node holds floats: its stiffness is singular."""
    n, label = mesh.cached(("parts",), lambda: _parts(mesh))
    if n <= 1:
        return
    node_part = np.full(mesh.n_nodes, -1)
    node_part[mesh.conn.ravel()] = np.repeat(label, mesh.conn.shape[1])
    held = set(np.unique(node_part[support]).tolist())
    for k in range(n):
        if k not in held:
            ne = int(np.sum(label == k))
            raise InputError("boundary.support", f"part {k + 1} of {n} of the body ({ne} elements) touches no support "
                             "node; every part needs its own support")


def _regions(mesh: Mesh, mat: dict, effects: Effects, boundary: Boundary):
    """(region names, elem_region, Material): the base material everywhere, overridden by
    layers (along y) or by named regions."""
    ne = mesh.n_elem
    layers, regions = mat["layers"], mat["regions"]
    if layers and regions:
        raise InputError("material.regions", "give material.layers or material.regions, not both")
    if not layers and not regions:
        return ("body",), np.zeros(ne, np.int64), Material((_region_material(mat, "material.", effects),))
    elem_region = np.zeros(ne, np.int64)
    names, mats = ["body"], [_region_material(mat, "material.", effects)]
    if layers:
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
            rm = _region_material(_merged(mat, layer), f"material.layers[{n}].", effects)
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
    else:
        seen = set()
        for n, reg in enumerate(regions):
            name = reg["name"]
            if name not in mesh.cell_sets:
                have = ", ".join(sorted(mesh.cell_sets)) or "none"
                raise InputError(f"material.regions[{n}].name", f"the mesh has no cell set {name!r} (it has: {have})")
            if name in seen:
                raise InputError(f"material.regions[{n}].name", f"region {name!r} is listed twice")
            seen.add(name)
            rm = _region_material(_merged(mat, reg), f"material.regions[{n}].", effects)
            names.append(name)
            mats.append(rm)
            elem_region[mesh.cell_sets[name]] = len(mats) - 1
    used = np.unique(elem_region)
    keep = [i for i in range(len(names)) if i in set(used.tolist())]
    remap = np.full(len(names), -1, np.int64)
    remap[keep] = np.arange(len(keep))
    return tuple(names[i] for i in keep), remap[elem_region], Material(tuple(mats[i] for i in keep))


# ------------------------------------------------------------------ files and presets
def read_toml(path, what: str = "scene file") -> dict:
    """A TOML file as a dict; malformed or unreadable files are input errors naming the file."""
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise InputError(str(path), f"malformed TOML ({e})") from None
    except OSError as e:
        raise InputError(str(path), f"cannot read {what} ({e.strerror})") from None


def load(path) -> Scene:
    """Read and validate a scene TOML file (a relative mesh.file is relative to its folder).
    Values are SI: lengths [m], times [s], moduli [Pa], viscosities [Pa*s], density [kg/m^3]."""
    return from_dict(read_toml(path), base_dir=Path(path).parent)


def with_preset(base: dict, field: str = "base.preset") -> dict:
    """A scene dict that may name `preset = ...` (a study spec's [base]): the preset with the
    other keys laid over it, resolved (checked, defaults filled).  field names the key in
    errors."""
    base = copy.deepcopy(base)
    name = base.pop("preset", None)
    if name is not None:
        try:
            b = preset_dict(name)
        except InputError as e:
            raise InputError(field, e.message) from None
        for sec, vals in base.items():
            b.setdefault(sec, {}).update(vals)
        base = b
    return resolve(base)


def preset_dict(name: str) -> dict:
    if name not in PRESETS:
        raise InputError("--preset", f"unknown preset {name!r} (allowed: {', '.join(PRESETS)})")
    text = resources.files("rheobatch").joinpath("presets", f"{name}.toml").read_text()
    return tomllib.loads(text)


def preset(name: str) -> Scene:
    """The paper's Table 1 cases, "paper-case-1" and "paper-case-2" (t_r = t_k, density
    1000 [kg/m^3], inertia on); case 1: E = 8 [Pa], c1 = 5 [Pa*s], c2 = 40 [Pa*s]."""
    return from_dict(preset_dict(name))
