"""Scenes: TOML (or dict) -> validated, frozen description of one forward run.

A scene is mesh + material(s) + loading protocol + effects + integrator +
output sampling.  SCHEMA below is the single source of the keys, their types,
units, defaults and allowed ranges; unknown keys are rejected.
"""
from __future__ import annotations

import copy
import json
import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources

import numpy as np

from ._cache import LRU
from .errors import InputError
from .material import Effects, ElementMaterial
from .mesh import Mesh, box3d, rect2d

METHODS = ("auto", "closed-form", "semi-implicit", "quasi-static", "explicit", "reference")
SOLVERS = ("auto", "modal", "dense")

# section -> key -> (python types, default, unit, description)
SCHEMA: dict[str, dict[str, tuple]] = {
    "mesh": {
        "dim": ((int,), 3, "-", "2 (triangles, plane strain) or 3 (tetrahedra)"),
        "nodes": ((list,), None, "-", "nodes per axis [nx, ny(, nz)], each >= 2; default 5 per axis"),
        "spacing": ((list,), None, "m", "node spacing per axis; default 0.01 per axis"),
        "diagonal": ((str,), "up", "-", "2D only: square split 'up' (0,0)-(1,1) or 'down'"),
        "thickness": ((int, float), 1.0, "m", "2D only: out-of-plane thickness"),
        "hold_z": ((bool,), False, "-", "3D only: fix every node in z (a plane-strain slab)"),
    },
    "material": {
        "E": ((int, float), 8.0, "Pa", "Young's modulus of the Voigt spring"),
        "c1": ((int, float), 5.0, "Pa*s", "viscosity of the Voigt dashpot"),
        "c2": ((int, float), 40.0, "Pa*s", "viscosity of the series (plastic) dashpot"),
        "poisson": ((int, float), 0.43, "-", "Poisson ratio, in (-1, 0.5)"),
        "density": ((int, float), 1000.0, "kg/m^3", "mass density (used only with inertia)"),
        "layers": ((list,), None, "-", "optional layers along y, bottom to top: "
                   "tables with y_top [m] and any of E, c1, c2, poisson, density"),
    },
    "protocol": {
        "depth": ((int, float), 0.006, "m", "push depth d of the top face, 0 < d < height"),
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
        "dt": ((int, float), 0.1, "s", "time step (explicit: upper bound; it sub-steps below its limit)"),
        "iv_update": ((str,), "exact", "-", "internal-variable update: 'exact' exponential or 'backward-euler'"),
        "mass_scaling": ((int, float), 1.0, "-", "explicit only: density multiplier >= 1"),
        "max_steps": ((int,), 20_000_000, "-", "explicit only: refuse runs needing more steps"),
        "rtol": ((int, float), 1e-9, "-", "reference only: relative tolerance"),
        "solver": ((str,), "auto", "-", "semi-implicit and quasi-static only: 'modal' (uniform bodies: one "
                   "eigendecomposition, O(n) steps), 'dense' (element kernels, a dense inverse per step size) "
                   "or 'auto' (modal where it applies)"),
    },
    "output": {
        "dt": ((int, float), 1.0, "s", "sampling interval of forces and displacements"),
        "displacements": ((bool,), True, "-", "write displacement histories of all nodes"),
    },
}
LAYER_KEYS = {"y_top", "E", "c1", "c2", "poisson", "density"}


@dataclass(frozen=True)
class Protocol:
    depth: float
    t_push: float
    t_keep: float
    t_release: float

    @property
    def speed(self) -> float:
        return self.depth / self.t_push


@dataclass(frozen=True)
class Integrator:
    method: str
    dt: float
    iv_update: str
    mass_scaling: float
    max_steps: int
    rtol: float
    solver: str = "auto"


@dataclass(frozen=True)
class Output:
    dt: float
    displacements: bool


@dataclass(frozen=True, eq=False)
class Scene:
    raw: dict  # fully resolved nested dict (defaults filled); the record of the scene
    mesh: Mesh = field(repr=False)
    material: ElementMaterial = field(repr=False)
    protocol: Protocol
    effects: Effects
    integrator: Integrator
    output: Output

    def to_dict(self) -> dict:
        return copy.deepcopy(self.raw)

    def to_json(self) -> str:
        return json.dumps(self.raw, sort_keys=True)

    def replace(self, **sections) -> "Scene":
        """A new scene with some keys changed: replace(material={"E": 10.0})."""
        d = self.to_dict()
        for sec, vals in sections.items():
            d.setdefault(sec, {}).update(vals)
        return from_dict(d)


def _type_name(types) -> str:
    names = {bool: "a boolean", int: "an integer", float: "a number", str: "a string", list: "a list"}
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
                res[k] = float(v) if float in types and not isinstance(v, (list, bool, str)) else v
            else:
                res[k] = copy.deepcopy(default)
        out[sec] = res
    dim = out["mesh"]["dim"]
    if dim not in (2, 3):
        raise InputError("mesh.dim", f"must be 2 or 3 (got {dim})")
    for key, default, typ in (("nodes", 5, int), ("spacing", 0.01, (int, float))):
        v = out["mesh"][key]
        if v is None:
            v = [default] * dim
        if len(v) != dim:
            raise InputError(f"mesh.{key}", f"must have {dim} entries for dim = {dim} (got {len(v)})")
        for x in v:
            _check_type(f"mesh.{key}", x, typ if isinstance(typ, tuple) else (typ,))
        out["mesh"][key] = [float(x) for x in v] if key == "spacing" else list(v)
    if out["protocol"]["t_release"] is None:
        out["protocol"]["t_release"] = out["protocol"]["t_keep"]
    layers = out["material"]["layers"]
    if layers is not None:
        for n, layer in enumerate(layers):
            fld = f"material.layers[{n}]"
            if not isinstance(layer, dict):
                raise InputError(fld, "must be a table")
            for k in layer:
                if k not in LAYER_KEYS:
                    raise InputError(f"{fld}.{k}", f"unknown key (allowed: {', '.join(sorted(LAYER_KEYS))})")
            if "y_top" not in layer:
                raise InputError(f"{fld}.y_top", "is required (top of the layer, m)")
            for k, v in layer.items():
                _check_type(f"{fld}.{k}", v, (int, float))
            layers[n] = {k: float(v) for k, v in layer.items()}
    return out


def _validate_material(prefix: str, m: dict, eff: dict):
    _positive(f"{prefix}E", m["E"])
    if eff["voigt_viscosity"]:
        _positive(f"{prefix}c1", m["c1"])
    if eff["plastic_flow"]:
        _positive(f"{prefix}c2", m["c2"])
    if not (-1.0 < m["poisson"] < 0.5):
        raise InputError(f"{prefix}poisson", f"must be in (-1, 0.5) (got {m['poisson']!r})")
    if eff["inertia"]:
        _positive(f"{prefix}density", m["density"])


def from_dict(d: dict) -> Scene:
    r = resolve(d)
    ms, mat, pr, eff, it, outp = (r[s] for s in ("mesh", "material", "protocol", "effects", "integrator", "output"))
    dim = ms["dim"]
    for n in ms["nodes"]:
        if n < 2:
            raise InputError("mesh.nodes", f"every axis needs >= 2 nodes (got {ms['nodes']})")
    for h in ms["spacing"]:
        _positive("mesh.spacing", h)
    if ms["diagonal"] not in ("up", "down"):
        raise InputError("mesh.diagonal", f"must be 'up' or 'down' (got {ms['diagonal']!r})")
    _positive("mesh.thickness", ms["thickness"])
    if ms["hold_z"] and dim != 3:
        raise InputError("mesh.hold_z", "applies to 3D meshes only")
    if eff["constraints"] not in ("exact", "lagrange"):
        raise InputError("effects.constraints", f"must be 'exact' or 'lagrange' (got {eff['constraints']!r})")
    if eff["constraints"] == "lagrange":
        _positive("effects.omega", eff["omega"])
        if not eff["inertia"]:
            raise InputError("effects.constraints", "'lagrange' (Eq. 2) needs effects.inertia = true")
    _validate_material("material.", mat, eff)
    height = (ms["nodes"][1] - 1) * ms["spacing"][1]
    _positive("protocol.depth", pr["depth"])
    if pr["depth"] >= height:
        raise InputError("protocol.depth", f"must be < body height {height:g} m (got {pr['depth']!r}); "
                         "a deeper push inverts elements")
    _positive("protocol.t_push", pr["t_push"])
    _positive("protocol.t_keep", pr["t_keep"], allow_zero=True)
    if eff["release"]:
        _positive("protocol.t_release", pr["t_release"])
    if it["method"] not in METHODS:
        raise InputError("integrator.method", f"must be one of {', '.join(METHODS)} (got {it['method']!r})")
    _positive("integrator.dt", it["dt"])
    if it["iv_update"] not in ("exact", "backward-euler"):
        raise InputError("integrator.iv_update", f"must be 'exact' or 'backward-euler' (got {it['iv_update']!r})")
    if it["mass_scaling"] < 1:
        raise InputError("integrator.mass_scaling", f"must be >= 1 (got {it['mass_scaling']!r})")
    _positive("integrator.max_steps", it["max_steps"])
    if not (0 < it["rtol"] < 1):
        raise InputError("integrator.rtol", f"must be in (0, 1) (got {it['rtol']!r})")
    if it["solver"] not in SOLVERS:
        raise InputError("integrator.solver", f"must be one of {', '.join(SOLVERS)} (got {it['solver']!r})")
    _positive("output.dt", outp["dt"])

    mesh = _mesh(ms)
    material = _element_material(mesh, mat, eff, height)
    effects = Effects(inertia=eff["inertia"], voigt_viscosity=eff["voigt_viscosity"],
                      plastic_flow=eff["plastic_flow"], release=eff["release"],
                      constraints=eff["constraints"], omega=eff["omega"] if eff["constraints"] == "lagrange" else 0.0)
    return Scene(
        raw=r, mesh=mesh, material=material,
        protocol=Protocol(pr["depth"], pr["t_push"], pr["t_keep"], pr["t_release"]),
        effects=effects,
        integrator=Integrator(it["method"], it["dt"], it["iv_update"], it["mass_scaling"], it["max_steps"], it["rtol"],
                              it["solver"]),
        output=Output(outp["dt"], outp["displacements"]),
    )


_MESHES = LRU(8)


def _mesh(ms: dict) -> Mesh:
    """The mesh of a resolved mesh section, shared by every scene with the same section
    (meshes are immutable), so its cached geometry and operators are built once: a sweep
    builds thousands of scenes on one mesh."""
    def make():
        if ms["dim"] == 3:
            return box3d(*ms["nodes"], *ms["spacing"])
        return rect2d(*ms["nodes"], *ms["spacing"], diagonal=ms["diagonal"], thickness=ms["thickness"])
    return _MESHES.get(json.dumps({k: ms[k] for k in ("dim", "nodes", "spacing", "diagonal", "thickness")},
                                  sort_keys=True), make)


def _element_material(mesh: Mesh, mat: dict, eff: dict, height: float) -> ElementMaterial:
    ne = mesh.n_elem
    keys = ("E", "c1", "c2", "poisson", "density")
    arrays = {k: np.full(ne, mat[k], float) for k in keys}
    layers = mat["layers"]
    if layers:
        yc = mesh.coords[mesh.conn][:, :, 1].mean(axis=1)
        lo = 0.0
        assigned = np.zeros(ne, bool)
        for n, layer in enumerate(layers):
            top = layer["y_top"]
            if top <= lo:
                raise InputError(f"material.layers[{n}].y_top", f"must increase bottom to top (> {lo:g} m, got {top:g})")
            merged = {k: layer.get(k, mat[k]) for k in keys}
            _validate_material(f"material.layers[{n}].", merged, eff)
            sel = (yc > lo) & (yc <= top) & ~assigned
            for k in keys:
                arrays[k][sel] = merged[k]
            assigned |= sel
            lo = top
        if lo < height - 1e-12 * height:
            raise InputError(f"material.layers[{len(layers) - 1}].y_top",
                             f"the last layer must reach the top of the body ({height:g} m, got {lo:g})")
    return ElementMaterial(E=arrays["E"], c1=arrays["c1"], c2=arrays["c2"], nu=arrays["poisson"], rho=arrays["density"])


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
    """Read and validate a scene TOML file."""
    return from_dict(read_toml(path))


def with_preset(base: dict) -> dict:
    """A scene dict that may name `preset = ...`: the preset with the other keys laid over it,
    resolved (checked, defaults filled)."""
    base = copy.deepcopy(base)
    name = base.pop("preset", None)
    if name is not None:
        b = preset_dict(name)
        for sec, vals in base.items():
            b.setdefault(sec, {}).update(vals)
        base = b
    return resolve(base)


PRESETS = ("paper-case-1", "paper-case-2")


def preset_dict(name: str) -> dict:
    if name not in PRESETS:
        raise InputError("--preset", f"unknown preset {name!r} (allowed: {', '.join(PRESETS)})")
    text = resources.files("rheobatch").joinpath("presets", f"{name}.toml").read_text()
    return tomllib.loads(text)


def preset(name: str) -> Scene:
    """The paper's Table 1 cases (t_r = t_k, rho = 1000 kg/m^3, inertia on)."""
    return from_dict(preset_dict(name))
