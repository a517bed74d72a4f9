"""Scenes: TOML (or dict) -> validated, frozen description of one forward run.

A scene is mesh + boundary + material (by region) + loading protocol + effects + integrator +
output sampling.  The package's parts:

  schema     SCHEMA, the single source of the keys, their types, units, defaults and allowed
             values and bounds; `resolve` (keys, types, defaults) and `check_values`
  materials  the material's values per layer, region and branch; the elements of each region
  body       the mesh (built once per mesh section) and the boundary sets
  files      TOML files, scene files and presets

`from_dict` (here) checks a dict against the schema, builds (or reuses) the mesh, resolves the
boundary sets and assigns the material to regions.
"""
from __future__ import annotations

import copy
import json
import os
from dataclasses import dataclass, field

import numpy as np

from .. import config
from ..catalog import METHODS, PRESETS, SOLVERS  # noqa: F401  (rheobatch.scene.METHODS: the names before the split)
from ..effects import Effects
from ..errors import InputError
from ..mesh import Mesh, specimens
from ..models import Material
from .body import _MESHES, LARGE_SPECIMEN_M, Boundary, boundary_of, mesh_of, mesh_path  # noqa: F401
from .files import MAX_TOML_DEPTH, load, preset, preset_dict, read_toml, with_preset  # noqa: F401
from .materials import check_region, merged, region_material, regions
from .schema import (  # noqa: F401
    BOX_KEYS,
    BRANCH_UNITS,
    LAYER_KEYS,
    MATERIAL_KEYS,
    REGION_KEYS,
    SCHEMA,
    Key,
    check_shape,
    check_values,
    resolve,
    shown,
)

# the names other modules and tests knew before the split
_regions = regions
_region_material = region_material


@dataclass(frozen=True)
class Protocol:
    depth: float  # [m]; with a table, the largest displacement it prescribes
    t_push: float  # [s]
    t_keep: float  # [s]
    t_release: float  # [s]
    table: object = None  # rheobatch.protocols.Table: protocol.displacement / protocol.force, else None

    @property
    def speed(self) -> float:
        """Plate speed during the push [m/s] (with a table: its largest)."""
        if self.table is not None:
            return self.table.speed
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
                out.append(region_material(mat, "material.", self.effects))
                continue
            if name.startswith("layer") and self.raw["material"]["layers"]:
                item = extra[int(name[5:])]
            else:
                item = next(r for r in extra if r["name"] == name)
            out.append(region_material(merged(mat, item), f"material.{name}.", self.effects))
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


def from_dict(d: dict, base_dir: str | os.PathLike | None = None) -> Scene:
    """Validate a scene dict and build the Scene.  A relative mesh.file resolves against
    base_dir (the scene file's folder; default the working folder).  Values are SI: lengths
    [m], times [s], moduli [Pa], viscosities [Pa*s], density [kg/m^3]."""
    r = resolve(d)
    ms, bd, mat, pr, eff, it, outp = (r[s] for s in ("mesh", "boundary", "material", "protocol", "effects",
                                                      "integrator", "output"))
    check_values(r, ("mesh", "boundary", "effects"))
    check_shape(ms)
    if ms["file"] is None and ms["shape"] is None:
        config.check_box_size(ms["nodes"], ms["dim"])
    if eff["constraints"] == "lagrange" and not eff["inertia"]:
        raise InputError("effects.constraints", "'lagrange' (Eq. 2) needs effects.inertia = true")
    effects = Effects(inertia=eff["inertia"], voigt_viscosity=eff["voigt_viscosity"],
                      plastic_flow=eff["plastic_flow"], release=eff["release"],
                      constraints=eff["constraints"], omega=eff["omega"] if eff["constraints"] == "lagrange" else 0.0,
                      large_strain=eff["large_strain"])
    region_material(mat, "material.", effects)
    check_values(r, ("protocol", "integrator", "output", "record"))
    record = None
    if r["record"]["files"] is not None:  # a test record: the plate follows it (rheobatch.experiment)
        from ..experiment import record_of
        record = record_of(r["record"], base_dir)
        if pr["displacement"] is None and pr["force"] is None:
            pr["displacement"] = "record"

    mesh, warnings = mesh_of(ms, base_dir)
    if ms["file"] is not None:
        ms["file"] = str(mesh_path(ms["file"], base_dir).resolve())
        ms["dim"] = mesh.dim
    if ms["hold_z"] and mesh.dim != 3:
        raise InputError("mesh.hold_z", "applies to 3D meshes only")
    config.check_mesh_size(mesh)
    boundary = boundary_of(mesh, bd, ms["hold_z"], specimens.symmetry_holds(mesh, ms))
    height = mesh.extent(boundary.axis)
    table = _table(pr, d, base_dir, mesh, boundary, record)
    _check_samples(pr, eff, outp, mesh, len(boundary.support), table)
    if table is None and pr["depth"] >= height:
        raise InputError("protocol.depth", f"must be < body height {height:g} m (got {pr['depth']!r}); "
                         "a deeper push inverts elements")
    names, elem_region, material = regions(mesh, mat, effects, boundary)
    from ..identify.checks import protocol_warnings
    if table is None:
        warnings = [*warnings, *protocol_warnings(pr["t_push"], pr["t_keep"], pr["t_release"])]
    return Scene(
        raw=r, mesh=mesh, boundary=boundary, regions=names, elem_region=elem_region, material=material,
        protocol=Protocol(pr["depth"], pr["t_push"], pr["t_keep"], pr["t_release"]) if table is None else
        Protocol(table.depth, np.nan, np.nan, np.nan, table),
        effects=effects,
        integrator=Integrator(it["method"], it["dt"], it["iv_update"], it["mass_scaling"], it["max_steps"],
                              it["rtol"], it["solver"], it["tolerance"]),
        output=Output(outp["dt"], outp["displacements"]), warnings=tuple(warnings))


def _table(pr: dict, d: dict, base_dir, mesh: Mesh, boundary, record=None):
    """The protocol's Table (rheobatch.protocols), or None for push / keep / release."""
    if pr["displacement"] is None and pr["force"] is None and pr["contact"] == "unilateral" and \
            pr["path_tolerance"] == "auto":
        return None
    from ..protocols import path, table
    tab = path.from_protocol(pr, d.get("protocol", {}), base_dir, record)
    if tab is not None:
        table.check_depth(tab, mesh.extent(boundary.axis))
        for k in ("depth", "t_push", "t_keep", "t_release"):  # not used; the record says so
            pr[k] = None
        for k in ("displacement", "force"):
            if isinstance(pr[k], str) and pr[k] != "record":  # the file, absolute (run.json re-reads it)
                pr[k] = str(table.file_path(pr[k], base_dir))
    return tab


def _check_samples(pr: dict, eff: dict, outp: dict, mesh: Mesh, n_support: int, table=None) -> None:
    """Refuse an output interval whose histories would not fit in memory, before the run
    allocates them (output.dt = 1e-6 on the paper cube: 3.6e8 samples).  Each sample holds
    the time, dim force components per support node and, with displacements, dim components
    per node, as arrays [8 B each] and then as the long tables' rows (t, node and three
    components: 5 x 8 B per node)."""
    if table is not None:
        from ..protocols.phases import n_samples
        duration, samples = table.duration, n_samples(table, outp["dt"])
    else:
        duration = pr["t_push"] + pr["t_keep"] + (pr["t_release"] if eff["release"] else 0.0)
        samples = duration / outp["dt"] + 4  # from each phase start, and each phase end
    per_node = 8 * (mesh.dim + 5)
    need = samples * (8 + per_node * (n_support + (mesh.n_nodes if outp["displacements"] else 0)))
    limit = config.max_memory()
    if need > limit:
        n = f"{samples:,.0f}" if samples < 1e15 else f"{samples:.3g}"
        raise InputError("output.dt", f"{outp['dt']!r} s gives {n} output samples over the {duration:g} s run, "
                         f"which need about {_gib(need)} GiB, over the limit of {_gib(limit)} GiB; "
                         "choose a larger output.dt (or set RHEOBATCH_MAX_MEMORY_GB)")




def _gib(b: float) -> str:
    g = b / 2**30
    return f"{g:,.0f}" if 100 <= g < 1e6 else f"{g:.3g}"
