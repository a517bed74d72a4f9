"""A sweep's spec: the TOML file checked and counted (too many rows are refused before anything
is built), its base scene (a scene file, a preset, or keys; with overrides), its grid points,
noise levels and identification settings, and the digest a resume must match."""
from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

from ..errors import InputError
from .grid import build_points, count_points, is_number, parse_grid

SPEC_SECTIONS = {"study", "base", "grid", "identify", "noise", "output"}
STUDY_KEYS = ("name", "seed", "chunk", "max_rows")
NOISE_KEYS = {"replicates": 0, "force_rel": [0.0], "force_abs": 0.0, "disp_abs": 0.0, "sample_every": 1}
IDENTIFY_KEYS = {"t1", "t2", "keep_end", "keep_fraction", "weights", "lag_multiple", "lag_max_noise", "max_cond",
                 "sigma_disp", "methods", "fit_forces", "fit_displacements"}
# keys of [identify] that configure model updating, not the closed-form estimator's Settings
FIT_KEYS = {"methods", "fit_forces", "fit_displacements"}
METHOD_NAMES = ("closed-form", "fit")

# A sweep is refused before anything is allocated when it has more rows (points x noise
# levels x replicates) than this; [study] max_rows or --max-rows raise it.  At the rates below
# a million rows is about 1.5 h on one worker.
DEFAULT_MAX_ROWS = 1_000_000
# measured per worker on this project's 2-core machine (README, "Sweeps"): paper-mesh points
# simulated per second, and identifications per second (two passes, with standard errors)
SIM_RATE = 100.0
ID_RATE = 250.0
# peak bytes per grid point held in memory, plus per axis (tracemalloc, 4 axes: 290 B)
POINT_BYTES, AXIS_BYTES = 120, 45
# the version of what a row holds: bump it when a release changes a row's numbers for the
# same spec, so that a sweep is not resumed with rows of two versions
RESULTS_FORMAT = 2


@dataclass(frozen=True)
class Spec:
    """A checked study spec: name, seed, chunk (points per chunk), the base scene dict (SI
    units), the grid points ({"section.key": value}), the [identify] and [noise] settings
    and the raw spec (for the digest and spec.json)."""

    name: str
    seed: int
    chunk: int
    base: dict  # resolved scene dict
    points: list  # list of {axis: value} (dotted names)
    identify: dict
    noise: dict
    keep_forces: bool
    raw: dict

    @cached_property
    def mesh_sha256(self) -> str | None:
        """sha256 of the base scene's mesh file (None for a built-in box)."""
        file = (self.base.get("mesh") or {}).get("file")
        if isinstance(file, str) and Path(file).is_file():
            return hashlib.sha256(Path(file).read_bytes()).hexdigest()
        return None

    @cached_property
    def record(self) -> dict:
        """Everything a row's numbers depend on, resolved: the base scene with every default
        filled (a preset or a default that changes between runs changes it) and its mesh file
        by its contents, the grid's points, the noise and identification settings, the seed,
        the chunk size and the results format.  spec.json keeps it; a resume must match it."""
        base = copy.deepcopy(self.base)
        if self.mesh_sha256 is not None:  # by contents: a study moved with its mesh still resumes
            base["mesh"]["file"] = f"sha256:{self.mesh_sha256}"
        points = json.dumps(self.points, sort_keys=True, default=str).encode()
        return {"results_format": RESULTS_FORMAT,
                "study": {"name": self.name, "seed": self.seed, "chunk": self.chunk},
                "base": base,
                "grid": {"n_points": len(self.points), "points_sha256": hashlib.sha256(points).hexdigest()},
                "noise": self.noise, "identify": self.identify, "output": {"keep_forces": self.keep_forces}}

    @cached_property
    def digest(self) -> str:
        """Hash of the resolved record: a rerun resumes only a sweep of the same digest."""
        return _hash(self.record)

    def legacy_digests(self) -> tuple[str, ...]:
        """The digests rheobatch 0.2 wrote for this spec (of the raw spec: with the mesh file
        by its path, and later by its contents), which a folder without a record carries."""
        raw = self.raw
        out = [_hash(raw)]
        mesh = (raw.get("base") or {}).get("mesh")
        if self.mesh_sha256 is not None and isinstance(mesh, dict):
            out.append(_hash({**raw, "base": {**raw["base"], "mesh": {**mesh, "file": f"sha256:{self.mesh_sha256}"}}}))
        return tuple(out)

    def matches(self, digest: str | None) -> bool:
        """Whether a sweep folder's digest is this spec's: today's, or one rheobatch 0.2 wrote
        for the same spec, so an earlier sweep of it still resumes."""
        return digest is not None and (digest == self.digest or digest in self.legacy_digests())

    def differences(self, meta: dict) -> list[str] | None:
        """The keys in which the sweep that wrote spec.json `meta` differs from this spec ([]:
        none, it resumes); None for a folder of rheobatch 0.2 (no record) of another digest.  A
        0.2 folder of this spec differs in the results format: its rows hold 0.2's numbers."""
        rec = meta.get("resolved") if isinstance(meta, dict) else None
        if not isinstance(rec, dict):  # rheobatch 0.2 recorded no resolved spec; its rows are of format 1
            if not self.matches(meta.get("digest") if isinstance(meta, dict) else None):
                return None
            return [] if RESULTS_FORMAT == 1 else [_KEY_NAMES["results_format"]]
        mine, theirs = _flat(json.loads(json.dumps(self.record, default=str))), _flat(rec)
        keys = sorted(k for k in mine.keys() | theirs.keys() if mine.get(k, _MISSING) != theirs.get(k, _MISSING))
        return [_KEY_NAMES.get(k, k) for k in keys]

    @property
    def n_chunks(self) -> int:
        """Number of chunks (ceil(points / chunk))."""
        return math.ceil(len(self.points) / self.chunk)


def _hash(raw: dict) -> str:
    return hashlib.sha256(json.dumps(raw, sort_keys=True, default=str).encode()).hexdigest()[:16]


_MISSING = object()
# keys of the record as a user knows them
_KEY_NAMES = {"grid.points_sha256": "grid (its points)", "base.mesh.file": "base.mesh.file (its contents)",
              "results_format": "the results format (rheobatch was upgraded: its numbers changed)"}


def _flat(d, prefix: str = "") -> dict:
    """{"a.b.c": value} of a nested dict (lists are values)."""
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and v:
            out.update(_flat(v, key + "."))
        else:
            out[key] = v
    return out


def load_spec(path, max_rows: int | None = None) -> Spec:
    """Read and check a study spec TOML -> Spec; InputError names the key.

    Sections: [study] name, seed, chunk (points per chunk, default 32), max_rows; [base] a
    scene (scene = FILE, or preset = NAME, plus overrides; a relative path is relative to the
    spec's folder); [grid] mode = product | zip | lhs, axes {name: list | {linspace|logspace =
    [lo, hi, n]} | {range|logrange = [lo, hi]}}, n (lhs); [identify] methods and estimator
    settings; [noise] replicates, force_rel, force_abs [N], disp_abs [m], sample_every;
    [output] keep_forces.  The README's "Sweeps and studies" lists every key."""
    from ..scene import read_toml
    return spec_from_dict(with_spec_folder(read_toml(path, "study spec"), Path(path).parent), max_rows=max_rows)


def _parse_noise(raw: dict) -> dict:
    noise = dict(NOISE_KEYS)
    for k, v in raw.get("noise", {}).items():
        if k not in NOISE_KEYS:
            raise InputError(f"noise.{k}", f"unknown key (allowed: {', '.join(NOISE_KEYS)})")
        noise[k] = v
    for k in ("force_rel", "force_abs", "disp_abs"):
        vals = noise[k] if isinstance(noise[k], list) else [noise[k]]
        if not vals or any(not is_number(x) or not math.isfinite(x) or x < 0 for x in vals):
            raise InputError(f"noise.{k}", "must be numbers >= 0 (a number or a list)")
        if k == "force_rel" and max(vals) > 1:  # a percentage typed as one: 5 for 5 % is 500 % noise
            raise InputError("noise.force_rel", f"must be fractions of the reading in [0, 1] (0.01 is 1 %; got "
                             f"{max(vals)!r})")
    se = noise["sample_every"] if isinstance(noise["sample_every"], list) else [noise["sample_every"]]
    if not se or any(isinstance(x, bool) or not isinstance(x, int) or x < 1 for x in se):
        raise InputError("noise.sample_every", "must be integers >= 1 (a number or a list)")
    r = noise["replicates"]
    if not isinstance(r, int) or isinstance(r, bool) or r < 0:
        raise InputError("noise.replicates", f"must be an integer >= 0 (got {r!r})")
    return noise


def noise_levels(noise: dict) -> list[dict]:
    """The product of the listed force_rel, force_abs, disp_abs and sample_every values."""
    keys = ("force_rel", "force_abs", "disp_abs", "sample_every")
    vals = [noise[k] if isinstance(noise[k], list) else [noise[k]] for k in keys]
    return [dict(zip(keys, combo)) for combo in itertools.product(*vals)]


def is_noisy(level: dict) -> bool:
    return level["force_rel"] > 0 or level["force_abs"] > 0 or level["disp_abs"] > 0


def rows_per_point(noise: dict) -> int:
    """Rows each grid point yields: one per noise level and replicate (a noise-free level: one)."""
    return sum(max(1, noise["replicates"]) if is_noisy(lv) else 1 for lv in noise_levels(noise))


def check_size(n_points: int, noise: dict, n_axes: int, limit: int) -> None:
    """Refuse a sweep whose rows exceed `limit`, with the estimated work and memory."""
    per = rows_per_point(noise)
    rows = n_points * per
    if rows <= limit:
        return
    seconds = n_points / SIM_RATE + rows / ID_RATE
    mem = n_points * (POINT_BYTES + AXIS_BYTES * n_axes)
    raise InputError("grid", f"{_count(n_points, 'point')} x {_count(per, 'row')} per point = {_count(rows, 'row')} "
                     f"exceed the limit of {limit:,} rows (estimated {_human_time(seconds)} on one worker and "
                     f"{_human_bytes(mem)} for the point list); split the grid, or raise [study] max_rows or "
                     "--max-rows")


def _count(n: int, word: str) -> str:
    return f"{n:,} {word}{'' if n == 1 else 's'}"


def _human_time(s: float) -> str:
    for unit, size, upto in (("s", 1, 120), ("min", 60, 7200), ("h", 3600, 48 * 3600), ("days", 86400, 2 * 3.156e7)):
        if s < upto:
            return f"{s / size:.3g} {unit}"
    return f"{s / 3.156e7:.3g} years"


def _human_bytes(b: float) -> str:
    for unit, size in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if b >= size:
            return f"{b / size:.3g} {unit}"
    return f"{b:.0f} B"


def _check_int(field: str, v, low: int) -> None:
    if not isinstance(v, int) or isinstance(v, bool) or v < low:
        raise InputError(field, f"must be an integer >= {low} (got {v!r})")


def spec_from_dict(raw: dict, max_rows: int | None = None) -> Spec:
    """Check a study spec dict and build its grid points; a spec with more rows than
    max_rows (default: [study] max_rows, else 1,000,000) is refused before it is built."""
    from ..scene import with_preset
    for k in raw:
        if k not in SPEC_SECTIONS:
            raise InputError(k, f"unknown section (allowed: {', '.join(sorted(SPEC_SECTIONS))})")
    if isinstance(raw.get("base"), dict) and "scene" in raw["base"]:  # relative to the working folder
        raw = {**raw, "base": _scene_file_base(raw["base"], Path("."))}
    st = raw.get("study", {})
    for k in st:
        if k not in STUDY_KEYS:
            raise InputError(f"study.{k}", f"unknown key (allowed: {', '.join(STUDY_KEYS)})")
    seed = st.get("seed", 0)
    chunk = st.get("chunk", 32)
    _check_int("study.seed", seed, 0)
    _check_int("study.chunk", chunk, 1)
    limit = st.get("max_rows", DEFAULT_MAX_ROWS) if max_rows is None else max_rows
    _check_int("--max-rows" if max_rows is not None else "study.max_rows", limit, 1)
    base = with_preset(raw.get("base", {}))
    grid = raw.get("grid", {})
    mode, axes, names = parse_grid(grid)
    noise = _parse_noise(raw)
    # count first, build after: the size check must come before any allocation
    n_points = count_points(grid, mode, axes)
    check_size(n_points, noise, len(axes), limit)
    pts = build_points(mode, axes, names, n_points, seed)
    ident = _parse_identify(raw.get("identify", {}))
    outp = raw.get("output", {})
    for k in outp:
        if k != "keep_forces":
            raise InputError(f"output.{k}", "unknown key (allowed: keep_forces)")
    _check_base(base)
    return Spec(name=st.get("name", "study"), seed=seed, chunk=chunk, base=base, points=pts, identify=ident,
                noise=noise, keep_forces=bool(outp.get("keep_forces", False)), raw=raw)


def _parse_identify(ident: dict) -> dict:
    from ..identify import Settings
    for k in ident:
        if k not in IDENTIFY_KEYS:
            raise InputError(f"identify.{k}", f"unknown key (allowed: {', '.join(sorted(IDENTIFY_KEYS))})")
    methods = ident.get("methods", ["closed-form"])
    if not isinstance(methods, list) or not methods or any(m not in METHOD_NAMES for m in methods):
        raise InputError("identify.methods", f"must be a list of {', '.join(METHOD_NAMES)} (got {methods!r})")
    if ident.get("fit_forces", "nodes") not in ("nodes", "total"):
        raise InputError("identify.fit_forces", f"must be 'nodes' or 'total' (got {ident.get('fit_forces')!r})")
    if ident.get("fit_displacements", "final") not in ("final", "surface", "none"):
        raise InputError("identify.fit_displacements",
                         f"must be 'final', 'surface' or 'none' (got {ident.get('fit_displacements')!r})")
    try:
        Settings(**estimator_settings(ident))  # validates
    except InputError as e:
        raise InputError(f"identify.{e.field}", e.message) from None
    return ident


def estimator_settings(ident: dict) -> dict:
    """The closed-form estimator's Settings keys of an [identify] table."""
    return {k: v for k, v in ident.items() if k not in FIT_KEYS}


def _check_base(base: dict) -> None:
    """The base scene must stand on its own (a missing mesh file, a typo in a key): every row
    would fail for the same reason, so the sweep is refused before it starts.  Grid values
    out of range stay failed rows."""
    from ..scene import from_dict
    try:
        from_dict(base)
    except InputError as e:
        raise InputError(f"base.{e.field}", e.message) from None


def with_spec_folder(raw: dict, folder) -> dict:
    """The spec with its base scene's files found against the spec file's folder: a relative
    base.mesh.file made absolute, as a scene file's is against its own folder, and base.scene
    (a scene TOML) read, with the [base] keys beside it laid over its sections."""
    base = raw.get("base")
    if isinstance(base, dict) and "scene" in base:
        raw = {**raw, "base": _scene_file_base(base, Path(folder))}
    mesh = (raw.get("base") or {}).get("mesh")
    if not isinstance(mesh, dict) or not isinstance(mesh.get("file"), str):
        return raw
    f = Path(mesh["file"]).expanduser()
    if f.is_absolute():
        return raw
    return {**raw, "base": {**raw["base"], "mesh": {**mesh, "file": str((Path(folder) / f).resolve())}}}


def _scene_file_base(base: dict, folder: Path) -> dict:
    """[base] scene = "cyl.toml" (relative to the spec's folder) with per-key overrides."""
    from ..scene import read_toml, shown
    path = base["scene"]
    if not isinstance(path, str):
        raise InputError("base.scene", f"must be the path of a scene TOML file (got {shown(path)})")
    if "preset" in base:
        raise InputError("base.scene", "give base.scene or base.preset, not both")
    file = Path(path).expanduser()
    file = file if file.is_absolute() else folder / file
    if not file.is_file():
        raise InputError("base.scene", f"{file} not found")
    scene = read_toml(file)
    mesh = scene.get("mesh")
    if isinstance(mesh, dict) and isinstance(mesh.get("file"), str):  # relative to the scene file, as load() has it
        mfile = Path(mesh["file"]).expanduser()
        scene["mesh"] = {**mesh, "file": str(mfile if mfile.is_absolute() else (file.parent / mfile).resolve())}
    out = copy.deepcopy(scene)
    for sec, vals in base.items():
        if sec == "scene":
            continue
        if not isinstance(vals, dict) or not isinstance(out.get(sec, {}), dict):
            raise InputError(f"base.{sec}", "must be a table (of the scene's keys)")
        out.setdefault(sec, {}).update(vals)
    return out
