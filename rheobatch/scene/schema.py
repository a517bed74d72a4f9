"""The scene schema: every key with its types, default, SI unit, meaning, and the values it
allows (choices, bounds), and the checks that read them.

`resolve(d)` checks sections, keys and types and fills defaults; `check_values(r)` checks a
resolved dict's values against the choices and bounds written here.  The material's values
are checked per layer, region and branch (scene.materials) against the same entries.
"""
from __future__ import annotations

import copy
import math
from typing import NamedTuple

from ..catalog import METHODS, SOLVERS
from ..errors import InputError


class Key(NamedTuple):
    """One scene key.  bound: "> 0", ">= 1", "(0, 1)", "[1e-5, 1e-2]" (the text the error
    message and the docs show); each: the bound holds for every entry of a list; when
    ("section.key", value): the bound applies only while that key has that value, else
    `otherwise` (a bound, or "" for none); message: the error for a value out of bounds, with
    {value}, where the plain "must be ..." would not say it; noun: what a number of a key that
    also takes strings is ("a step"); retired: {old value: why it is refused}."""

    types: tuple
    default: object
    unit: str
    doc: str
    choices: tuple = ()
    bound: str = ""
    each: bool = False
    when: tuple | None = None
    otherwise: str = ""
    message: str = ""
    noun: str = ""
    retired: dict | None = None


NUMBER = (int, float)
SCHEMA: dict[str, dict[str, Key]] = {
    "mesh": {
        "file": Key((str,), None, "-", "a mesh file meshio reads (.msh, .vtu, .vtk, .inp, .mesh); relative to the "
                    "scene file's folder; absent: the built-in box"),
        "scale": Key(NUMBER, 1.0, "-", "file length unit in m (0.001 for a file in mm)", bound="> 0"),
        "dim": Key((int,), 3, "-", "box: 2 (triangles, plane strain) or 3 (tetrahedra); file: picked from the cells",
                   choices=(2, 3)),
        "nodes": Key((list,), None, "-", "box: nodes per axis [nx, ny(, nz)], each >= 2; default 5 per axis",
                     bound=">= 2", each=True, message="every axis needs >= 2 nodes (got {value})"),
        "spacing": Key((list,), None, "m", "box: node spacing per axis; default 0.01 per axis", bound="> 0",
                       each=True),
        "diagonal": Key((str,), "up", "-", "2D box only: square split 'up' (0,0)-(1,1) or 'down'",
                        choices=("up", "down")),
        "thickness": Key(NUMBER, 1.0, "m", "2D only: out-of-plane thickness", bound="> 0"),
        "hold_z": Key((bool,), False, "-", "3D only: fix every node in z (a plane-strain slab)"),
        "shape": Key((str,), None, "-", "a built-in specimen instead of the box: 'cylinder' (axis y; a disc is a "
                     "short cylinder; docs/specimens.md)"),
        "diameter": Key(NUMBER, None, "m", "cylinder: diameter", bound="> 0"),
        "height": Key(NUMBER, None, "m", "cylinder: height along y (the support face at y = 0)", bound="> 0"),
        "resolution": Key((int,), None, "-", "cylinder: 2 x resolution element edges along a radius (default 2, "
                          "or from mesh.size)", bound=">= 1"),
        "size": Key(NUMBER, None, "m", "cylinder: instead of resolution, the longest element edge along a radius",
                    bound="> 0"),
        "symmetry": Key((str,), "full", "-", "cylinder: 'full' or 'quarter' (x, z >= 0, the planes x = 0 and z = 0 "
                        "held normally; forces are the quarter's)", choices=("full", "quarter")),
    },
    "boundary": {
        "support": Key((str, dict), "bottom", "-", "fixed nodes: a node-set name or a rule "
                       "{ axis = \"y\", side = \"min\", tol = [m] }"),
        "plate": Key((str, dict), "top", "-", "pushed nodes: a node-set name or a rule; the plate moves along the "
                     "rule's axis (default y), into the body"),
        "plate_lateral": Key((str,), "bonded", "-", "'bonded' (paper: in-plane motion of plate nodes fixed) or "
                             "'free' (frictionless plate)", choices=("bonded", "free")),
        "support_lateral": Key((str,), "bonded", "-", "'bonded' (paper: support nodes fixed in every axis) or "
                               "'free' (frictionless support: fixed along the push axis, one node pinned "
                               "laterally and one against spin)", choices=("bonded", "free")),
    },
    "material": {
        "E": Key(NUMBER, 8.0, "Pa", "Young's modulus of the Voigt spring", bound="> 0"),
        "c1": Key(NUMBER, 5.0, "Pa*s", "viscosity of the Voigt dashpot", bound="> 0",
                  when=("effects.voigt_viscosity", True), otherwise=">= 0"),
        "c2": Key(NUMBER, 40.0, "Pa*s", "viscosity of the series (plastic) dashpot", bound="> 0",
                  when=("effects.plastic_flow", True), otherwise=">= 0"),
        "poisson": Key(NUMBER, 0.43, "-", "Poisson ratio, in (-1, 0.5)", bound="(-1, 0.5)"),
        "density": Key(NUMBER, 1000.0, "kg/m^3", "mass density (used only with inertia)", bound="> 0",
                       when=("effects.inertia", True), otherwise=">= 0"),
        "layers": Key((list,), None, "-", "optional layers along y, bottom to top: "
                      "tables with y_top [m] and any of E, c1, c2, poisson, density"),
        "regions": Key((list,), None, "-", "optional parameters by region: tables with name (a cell set of the "
                       "mesh, e.g. a gmsh physical group) and any of E, c1, c2, poisson, density, branches"),
        "branches": Key((list,), None, "-", "optional parallel branches instead of E, c1, c2: tables with kind "
                        "(three-element, spring, dashpot, voigt, maxwell), its parameters and optionally poisson"),
    },
    "protocol": {
        "depth": Key(NUMBER, 0.006, "m", "push depth d of the plate, 0 < d < body extent along the push axis",
                     bound="> 0"),
        "t_push": Key(NUMBER, 120.0, "s", "push duration t_p > 0", bound="> 0"),
        "t_keep": Key(NUMBER, 120.0, "s", "keep duration t_k >= 0", bound=">= 0"),
        "t_release": Key(NUMBER, None, "s", "release duration t_r > 0; default t_k", bound="> 0",
                         when=("effects.release", True)),
        "displacement": Key((list, dict, str), None, "s, m", "instead of push / keep / release: the plate's "
                            "displacement into the body, linear between rows [t, d] from contact (t = 0, d = 0): "
                            "rows, { t = [...], d = [...] }, a CSV file or 'record' (docs/protocols.md)"),
        "force": Key((list, dict, str), None, "s, N", "the plate's total force on the body (compression > 0), "
                     "linear between rows [t, F]: rows, { t = [...], F = [...] } or a CSV file; alone, or after "
                     "protocol.displacement (creep)"),
        "contact": Key((str,), "unilateral", "-", "with a table: 'unilateral' (the plate only pushes; it lifts off "
                       "where the body recovers slower than it retracts) or 'bilateral' (it holds on)",
                       choices=("unilateral", "bilateral")),
        "path_tolerance": Key((int, float, str), "auto", "m", "a noisy displacement table or record is followed "
                              "within this distance by the fewest linear pieces; 'auto': 3 x its noise (none for "
                              "fewer than 50 rows)", choices=("auto",), bound=">= 0", noun="a distance"),
    },
    "effects": {
        "inertia": Key((bool,), True, "-", "lumped-mass inertia"),
        "voigt_viscosity": Key((bool,), True, "-", "Voigt dashpot c1 (off: Maxwell body)"),
        "plastic_flow": Key((bool,), True, "-", "series dashpot c2 (off: Kelvin-Voigt body)"),
        "release": Key((bool,), True, "-", "simulate the release phase"),
        "constraints": Key((str,), "exact", "-", "'exact' prescribed DOFs or 'lagrange' (paper Eq. 2)",
                           choices=("exact", "lagrange")),
        "omega": Key(NUMBER, 50.0, "rad/s", "Eq. 2 stabilisation frequency (lagrange only)", bound="> 0",
                     when=("effects.constraints", "lagrange")),
        "large_strain": Key((bool,), False, "-", "finite strain: neo-Hookean base, Simo branches, Newton "
                            "iterations per step (docs/models.md section 7)"),
    },
    "integrator": {
        "method": Key((str,), "auto", "-", "auto | " + " | ".join(METHODS[1:]), choices=METHODS),
        "dt": Key((int, float, str), "auto", "s", "time step, at most the output interval, or 'auto': the steps "
                  "that reach integrator.tolerance (explicit: an upper bound; it "
                  "sub-steps below its stability limit)", choices=("auto",), bound="> 0", noun="a step"),
        "tolerance": Key(NUMBER, 1e-4, "-", "with dt = 'auto': the relative error of the support-force history "
                         "(of its peak) the steps aim at, in [1e-5, 1e-2] (the range validated against the "
                         "reference integrator)", bound="[1e-5, 1e-2]"),
        "iv_update": Key((str,), "exact", "-", "internal-variable update: 'exact' exponential or 'backward-euler'",
                         choices=("exact", "backward-euler")),
        "mass_scaling": Key(NUMBER, 1.0, "-", "explicit only: density multiplier >= 1", bound=">= 1"),
        "max_steps": Key((int,), 20_000_000, "-", "explicit only: refuse runs needing more steps", bound="> 0"),
        "rtol": Key(NUMBER, 1e-9, "-", "reference only: relative tolerance", bound="(0, 1)"),
        "solver": Key((str,), "auto", "-", "semi-implicit and quasi-static only: 'modal' (uniform bodies: one "
                      "eigendecomposition, O(n) steps), 'sparse' (any body: a sparse factorization per step size), "
                      "'large-strain' (effects.large_strain: Newton iterations on the sparse system) "
                      "or 'auto' (modal where it is faster)", choices=SOLVERS,
                      retired={"dense": "'dense' was replaced by 'sparse' (the same scheme and numbers, with sparse "
                               "factorizations); use 'sparse' or 'auto'"}),
    },
    "record": {
        "files": Key((str, list), None, "-", "a test record (file, or the files of a split record in time order, "
                     "relative to the scene file): the plate follows its displacement, the fit uses its force "
                     "(docs/protocols.md, docs/records.md)"),
        "format": Key((str,), "auto", "-", "auto | bose-wintest | mts-testsuite | csv"),
        "columns": Key((dict,), None, "-", "{ time = ..., displacement = ..., force = ... }: a column's header name "
                       "or 0-based number"),
        "units": Key((dict,), None, "-", "{ role = unit }: overrides the file's units row and header"),
        "compression": Key((str,), "auto", "-", "the force's sign in compression: auto | negative | positive"),
        "tare": Key((str,), "pre", "-", "the load cell's zero: pre (pre-contact mean) | end (end of hold) | fit "
                    "(a fitted offset, with its standard error) | none"),
        "tare_drift": Key((bool,), False, "-", "with tare = 'fit': a linear drift of the load cell, fitted too"),
        "contact": Key((str, int, float), "auto", "s", "auto | start | a time on the record's clock [s]"),
        "contact_k": Key(NUMBER, 5.0, "-", "contact: the first sustained force above k x the pre-contact noise",
                         bound="> 0"),
    },
    "output": {
        "dt": Key(NUMBER, 1.0, "s", "sampling interval of forces and displacements, from each phase start; "
                  "each phase end is recorded too", bound="> 0"),
        "displacements": Key((bool,), True, "-", "write displacement histories of all nodes"),
    },
}
MATERIAL_KEYS = ("E", "c1", "c2", "poisson", "density")
LAYER_KEYS = {"y_top", "branches", *MATERIAL_KEYS}
REGION_KEYS = {"name", "branches", *MATERIAL_KEYS}
BRANCH_UNITS = {"E": "Pa", "c1": "Pa*s", "c2": "Pa*s", "c": "Pa*s"}
BOX_KEYS = ("dim", "nodes", "spacing", "diagonal")
SHAPE_KEYS = ("diameter", "height", "resolution", "size", "symmetry")

# a quoted value in an error line is cut to this many characters (a 20 MB string given as a
# node-set name must not become a 20 MB error line)
SHOWN_CHARS = 80


def shown(value) -> str:
    """repr(value), cut to SHOWN_CHARS characters with the full length said."""
    text = repr(value)
    if len(text) <= SHOWN_CHARS:
        return text
    return f"{text[:SHOWN_CHARS - 3]}... ({len(text):,} characters)"


# ------------------------------------------------------------------ types and defaults
def _type_name(types) -> str:
    names = {bool: "a boolean", int: "an integer", float: "a number", str: "a string", list: "a list",
             dict: "a table"}
    return " or ".join(dict.fromkeys(names[t] for t in types))


def check_type(fld: str, value, types):
    if isinstance(value, bool) and bool not in types:
        raise InputError(fld, f"must be {_type_name(types)} (got {value!r})")
    if not isinstance(value, types):
        raise InputError(fld, f"must be {_type_name(types)} (got {type(value).__name__} {shown(value)})")
    if isinstance(value, float) and not math.isfinite(value):
        raise InputError(fld, f"must be finite (got {value!r})")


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
        for k, key in keys.items():
            if k in given and given[k] is not None:
                check_type(f"{sec}.{k}", given[k], key.types)
                v = given[k]
                res[k] = float(v) if float in key.types and not isinstance(v, (list, bool, str, dict)) else v
            else:
                res[k] = copy.deepcopy(key.default)
        out[sec] = res
    ms = out["mesh"]
    if ms["file"] is not None:
        for k in BOX_KEYS:
            v = d.get("mesh", {}).get(k)
            if k != "dim" and v is not None and v != SCHEMA["mesh"][k].default:
                raise InputError(f"mesh.{k}", "describes the built-in box; it cannot be combined with mesh.file")
    if ms["file"] is not None:
        ms["dim"] = d.get("mesh", {}).get("dim")  # a file's cells decide unless dim is given
    dim = ms["dim"]
    if not (dim is None and ms["file"] is not None):
        check_choice("mesh.dim", dim, SCHEMA["mesh"]["dim"])
    if ms["file"] is None and ms["shape"] is None:
        for key, default, typ in (("nodes", 5, (int,)), ("spacing", 0.01, NUMBER)):
            v = ms[key]
            if v is None:
                v = [default] * dim
            if len(v) != dim:
                raise InputError(f"mesh.{key}", f"must have {dim} entries for dim = {dim} (got {len(v)})")
            for x in v:
                check_type(f"mesh.{key}", x, typ)
            ms[key] = [float(x) for x in v] if key == "spacing" else list(v)
    if out["protocol"]["t_release"] is None:
        out["protocol"]["t_release"] = out["protocol"]["t_keep"]
    _resolve_tables(out, d)
    return out


def check_shape(ms: dict) -> None:
    """A resolved mesh section: a built-in shape excludes a file and the box's keys, and its
    own keys need the shape (after check_values: a bad value is named first)."""
    if ms["shape"] is None:
        for k in SHAPE_KEYS:
            if ms[k] is not None and ms[k] != SCHEMA["mesh"][k].default:
                raise InputError(f"mesh.{k}", "describes a built-in specimen; set mesh.shape = 'cylinder'")
        return
    if ms["file"] is not None:
        raise InputError("mesh.shape", "a built-in specimen cannot be combined with mesh.file")
    for k in ("nodes", "spacing", "diagonal"):
        if ms[k] is not None and ms[k] != SCHEMA["mesh"][k].default:
            raise InputError(f"mesh.{k}", "describes the built-in box; it cannot be combined with mesh.shape")
    if ms["dim"] != 3:
        raise InputError("mesh.dim", f"a cylinder is 3D (got dim = {ms['dim']})")


def _resolve_tables(out: dict, d: dict) -> None:
    """The keys and types of the material's layer, region and branch tables, and the boundary
    rules' tolerances as numbers."""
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
                check_type(f"{fld}.{k}", v, (str,) if k == "name" else (list,) if k == "branches" else NUMBER)
            items[n] = {k: (v if k == "name" else branch_tables(v, f"{fld}.branches") if k == "branches"
                            else float(v)) for k, v in item.items()}
    if out["material"]["branches"] is not None:
        given = d.get("material", {})
        for k in ("E", "c1", "c2"):
            if given.get(k) is not None:
                raise InputError(f"material.{k}", "the body is given by material.branches; put the parameters in "
                                 "its branch tables")
            out["material"][k] = None
        out["material"]["branches"] = branch_tables(out["material"]["branches"], "material.branches")
    for k in ("support", "plate"):
        spec = out["boundary"][k]
        if isinstance(spec, dict):
            out["boundary"][k] = {kk: (float(v) if kk == "tol" and isinstance(v, int) and not isinstance(v, bool)
                                       else v) for kk, v in spec.items()}


def branch_tables(items, fld: str) -> list[dict]:
    """Check the keys and types of branch tables; values are checked with the material."""
    from ..models import KINDS
    if not items:
        raise InputError(fld, "needs at least one branch table")
    out = []
    for n, b in enumerate(items):
        f = f"{fld}[{n}]"
        if not isinstance(b, dict):
            raise InputError(f, "must be a table with kind and its parameters")
        kind = b.get("kind")
        if kind not in KINDS:
            raise InputError(f"{f}.kind", f"must be one of {', '.join(KINDS)} (got {shown(kind)})")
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
                check_type(f"{f}.{k}", b[k], NUMBER)
                res[k] = float(b[k])
        out.append(res)
    return out


# ------------------------------------------------------------------ values
def _bound_holds(v, bound: str) -> bool:
    if bound.startswith((">=", ">")):
        lo = float(bound.lstrip(">= "))
        return v >= lo if bound.startswith(">=") else v > lo
    lo, hi = (float(x) for x in bound[1:-1].split(","))
    return (lo <= v if bound[0] == "[" else lo < v) and (v <= hi if bound[-1] == "]" else v < hi)


def bound_text(bound: str) -> str:
    """"> 0" -> "> 0"; "(0, 1)" -> "in (0, 1)": what follows "must be"."""
    return bound if bound.startswith(">") else f"in {bound}"


def check_bound(fld: str, v, bound: str, message: str = "") -> None:
    """v within bound, else InputError(fld, "must be <bound> (got v)")."""
    if bound and not _bound_holds(v, bound):
        raise InputError(fld, message.format(value=v) if message else f"must be {bound_text(bound)} (got {v!r})")


def applicable_bound(key: Key, values: dict) -> str:
    """The bound of a key for a resolved scene `values` ({"effects": {...}, ...}): its bound,
    or `otherwise` while its `when` does not hold."""
    if key.when is None:
        return key.bound
    sec, k = key.when[0].split(".")
    return key.bound if values[sec][k] == key.when[1] else key.otherwise


def check_choice(fld: str, v, key: Key) -> None:
    if key.retired and v in key.retired:
        raise InputError(fld, key.retired[v])
    if v in key.choices:
        return
    if len(key.choices) == 2:
        allowed = " or ".join(repr(c) for c in key.choices)
    else:
        allowed = "one of " + ", ".join(str(c) for c in key.choices)
    raise InputError(fld, f"must be {allowed} (got {shown(v)})")


def check_value(fld: str, v, key: Key, values: dict) -> None:
    """A resolved value against its key's choices and (applicable) bound; None is unset."""
    if v is None:
        return
    bound = applicable_bound(key, values)
    if key.choices and key.bound:  # a number within bound, or one of some words
        if isinstance(v, str):
            if v not in key.choices:
                words = " or ".join(repr(c) for c in key.choices)
                raise InputError(fld, f"must be {key.noun} [{key.unit}] {key.bound} or {words} (got {shown(v)})")
            return
    elif key.choices:
        check_choice(fld, v, key)
        return
    if key.each:
        for x in v:
            if bound and not _bound_holds(x, bound):
                raise InputError(fld, key.message.format(value=v) if key.message else
                                 f"must be {bound_text(bound)} (got {x!r})")
    else:
        check_bound(fld, v, bound, key.message)


# the order in which sections are checked: the effects decide which bounds the material and
# the protocol have; the material is checked per region (scene.materials), not here
CHECK_ORDER = ("mesh", "boundary", "effects", "protocol", "integrator", "output", "record")


def check_values(r: dict, sections=CHECK_ORDER) -> None:
    """Every value of a resolved scene dict against the schema's choices and bounds."""
    for sec in sections:
        for k, key in SCHEMA[sec].items():
            if k == "dim":  # resolve checked it: a file's dim is read from its cells
                continue
            check_value(f"{sec}.{k}", r[sec][k], key, r)
