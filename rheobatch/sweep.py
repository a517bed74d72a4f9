"""Parameter sweeps: study specs -> grid points -> batched runs + identification -> Parquet chunks.

A spec (TOML) has sections:
  [study]     name, seed (int), chunk (points per chunk, default 32), max_rows (default 1,000,000)
  [base]      a scene (the simulate schema) or `preset = "paper-case-1"` plus overrides
  [grid]      mode = "product" | "zip" | "lhs"; [grid.axes] NAME = axis; lhs: n = samples
              an axis is a list of values, {values = [...]}, {linspace = [lo, hi, n]},
              {logspace = [log10 lo, log10 hi, n]}; for lhs {range = [lo, hi]} or {logrange = [lo, hi]}
              NAME is "section.key" or a short alias (E, c1, c2, poisson, density, depth,
              t_push, t_keep, t_release, dt, method, nodes, dim); every value must have the
              scene key's type
  [identify]  rheobatch.identify.Settings: t1, t2, keep_end, keep_fraction, weights,
              lag_multiple, lag_max_noise, max_cond, sigma_disp
  [noise]     replicates (per noise level); force_rel (relative sd), force_abs [N], disp_abs [m],
              sample_every (keep every k-th force sample): each a value or a list, and the
              levels are their product
  [output]    keep_forces (store each point's noise-free total force history)

The spec is counted before it is built: more rows (points x levels x replicates) than
max_rows is refused with the estimated work and memory.  Every grid point is simulated
once; each noise level gets `replicates` noisy copies of its data (level 0 gets one,
noise-free), each identified.  One row per (point, level, replicate), with status ok,
failed or implausible.  Chunks are written atomically as DIR/results/chunk-NNNNN.parquet;
a rerun skips finished chunks.  DIR/spec.json carries the rheobatch signature.
"""
from __future__ import annotations

import contextlib
import copy
import hashlib
import itertools
import json
import math
import os
import shutil
import time
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import pandas as pd

from . import io
from . import scene as scene_mod
from .batch import simulate_batch
from .errors import (
    EstimateError,
    ImplausibleEstimate,
    InputError,
    Interrupted,
    SimulationError,
)
from .columns import ALIASES, PARAMS, RESULT_FLOATS, TEXT_COLUMNS, relative_error
from .identify import Settings, checks, identify
from .plan import resolve_method
from .scene import from_dict, read_toml, with_preset
from .simulate import simulate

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
        mesh = (self.raw.get("base") or {}).get("mesh")
        if isinstance(mesh, dict) and isinstance(mesh.get("file"), str) and Path(mesh["file"]).is_file():
            return hashlib.sha256(Path(mesh["file"]).read_bytes()).hexdigest()
        return None

    @cached_property
    def digest(self) -> str:
        """Hash of the raw spec: a rerun resumes only a sweep of the same digest.  A mesh file
        enters by its contents, not its path: a study folder moved with its mesh still
        resumes, and an edited mesh does not."""
        raw = self.raw
        if self.mesh_sha256 is not None:
            mesh = raw["base"]["mesh"]
            raw = {**raw, "base": {**raw["base"], "mesh": {**mesh, "file": f"sha256:{self.mesh_sha256}"}}}
        return _hash(raw)

    def matches(self, digest: str | None) -> bool:
        """Whether a sweep folder's digest is this spec's: today's, or the one rheobatch 0.2
        wrote before a mesh file entered by its contents (the file's path then), so an
        earlier sweep of the same spec still resumes."""
        return digest is not None and digest in (self.digest, _hash(self.raw))

    @property
    def n_chunks(self) -> int:
        """Number of chunks (ceil(points / chunk))."""
        return math.ceil(len(self.points) / self.chunk)


def _hash(raw: dict) -> str:
    return hashlib.sha256(json.dumps(raw, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _is_number(v) -> bool:
    return not isinstance(v, bool) and isinstance(v, (int, float))


def _axis_form(name, ax):
    """(kind, payload) of an axis, checked without building it: a grid of 1e9 points must be
    refused before its values exist."""
    field = f"grid.axes.{name}"
    if isinstance(ax, list):
        return "values", ax
    if isinstance(ax, dict) and len(ax) == 1:
        (kind, v), = ax.items()
        if kind == "values" and isinstance(v, list):
            return "values", v
        if kind in ("linspace", "logspace") and isinstance(v, list) and len(v) == 3:
            lo, hi, n = v
            if not (_is_number(lo) and _is_number(hi) and math.isfinite(lo) and math.isfinite(hi)):
                raise InputError(field, f"{kind} needs numbers lo, hi in [lo, hi, n] (got {lo!r}, {hi!r})")
            if not isinstance(n, int) or isinstance(n, bool) or n < 1:
                raise InputError(field, f"{kind} needs [lo, hi, n] with integer n >= 1")
            return kind, v
        if kind in ("range", "logrange") and isinstance(v, list) and len(v) == 2:
            lo, hi = v
            if not (_is_number(lo) and _is_number(hi) and math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
                raise InputError(field, f"{kind} needs numbers [lo, hi] with lo <= hi (got {v!r})")
            if kind == "logrange" and lo <= 0:
                raise InputError(field, f"logrange needs lo > 0 (got {lo!r})")
            return kind, v
    raise InputError(field, "must be a list, {values = [...]}, {linspace = [lo, hi, n]} "
                     "or {logspace = [lo, hi, n]} (lhs: {range = [lo, hi]} or {logrange = [lo, hi]})")


def _axis_len(name, ax) -> int:
    kind, v = _axis_form(name, ax)
    if kind in ("range", "logrange"):
        raise InputError(f"grid.axes.{name}", f"{{{kind} = ...}} is for mode = 'lhs' only")
    return len(v) if kind == "values" else v[2]


def _axis_values(name, ax):
    kind, v = _axis_form(name, ax)
    if kind == "values":
        return v
    if kind in ("range", "logrange"):
        raise InputError(f"grid.axes.{name}", f"{{{kind} = ...}} is for mode = 'lhs' only")
    lo, hi, n = v
    return (np.linspace if kind == "linspace" else np.logspace)(lo, hi, n).tolist()


def _lhs(axes: dict, n: int, seed: int):
    rng = np.random.default_rng(seed)
    cols = {}
    for name, ax in axes.items():
        kind, (lo, hi) = _axis_form(name, ax)
        if kind not in ("range", "logrange"):
            raise InputError(f"grid.axes.{name}", "lhs axes must be {range = [lo, hi]} or {logrange = [lo, hi]}")
        u = (rng.permutation(n) + rng.random(n)) / n
        if kind == "range":
            cols[name] = lo + (hi - lo) * u
        else:
            cols[name] = 10 ** (math.log10(lo) + (math.log10(hi) - math.log10(lo)) * u)
    return [{k: float(cols[k][i]) for k in axes} for i in range(n)]


def _dotted(name: str) -> str:
    full = ALIASES.get(name, name)
    if full.count(".") != 1:
        raise InputError(f"grid.axes.{name}", f"unknown axis (use section.key or one of {', '.join(ALIASES)})")
    sec, key = full.split(".")
    schema = getattr(scene_mod, "SCHEMA", None)
    if schema and sec in schema and key not in schema[sec]:
        raise InputError(f"grid.axes.{name}", f"unknown scene key {full} (allowed in [{sec}]: "
                         f"{', '.join(schema[sec])})")
    if schema and sec not in schema:
        raise InputError(f"grid.axes.{name}", f"unknown scene section in {full} (allowed: {', '.join(schema)})")
    return full


_TYPE_WORDS = {int: "integers", float: "numbers", str: "strings", bool: "booleans (true/false)", list: "lists"}


def _check_axis_types(name: str, dotted: str, values: list) -> None:
    """Every value of an axis must have its scene key's type, so that a typo ("100" for 100.0)
    is one line before anything runs, not a column of mixed types that cannot be stored."""
    sec, key = dotted.split(".")
    schema = getattr(scene_mod, "SCHEMA", None) or {}
    entry = schema.get(sec, {}).get(key)
    if entry is None:
        return
    types = entry[0]
    numeric = int in types or float in types
    for i, v in enumerate(values):
        ok = (_is_number(v) if numeric else isinstance(v, types) and not (bool not in types and isinstance(v, bool)))
        if ok and isinstance(v, list):
            ok = all(_is_number(x) for x in v)
        if not ok:
            want = "numbers" if numeric else " or ".join(dict.fromkeys(_TYPE_WORDS[t] for t in types
                                                                         if t in _TYPE_WORDS))
            raise InputError(f"grid.axes.{name}", f"must hold {want} (got {type(v).__name__} {v!r} at position {i})")


def load_spec(path, max_rows: int | None = None) -> Spec:
    """Read and check a study spec TOML -> Spec; InputError names the key.

    Sections: [study] name, seed, chunk (points per chunk, default 32), max_rows; [base] a
    scene (or preset = NAME plus overrides; a relative mesh.file is relative to the spec's
    folder); [grid] mode = product | zip | lhs, axes {name: list | {linspace|logspace = [lo, hi,
    n]} | {range|logrange = [lo, hi]}}, n (lhs); [identify] methods and estimator settings;
    [noise] replicates, force_rel, force_abs [N], disp_abs [m], sample_every; [output]
    keep_forces.  The README's "Sweeps and studies" lists every key."""
    return spec_from_dict(with_spec_folder(read_toml(path, "study spec"), Path(path).parent), max_rows=max_rows)


def _parse_noise(raw: dict) -> dict:
    noise = dict(NOISE_KEYS)
    for k, v in raw.get("noise", {}).items():
        if k not in NOISE_KEYS:
            raise InputError(f"noise.{k}", f"unknown key (allowed: {', '.join(NOISE_KEYS)})")
        noise[k] = v
    for k in ("force_rel", "force_abs", "disp_abs"):
        vals = noise[k] if isinstance(noise[k], list) else [noise[k]]
        if not vals or any(not _is_number(x) or not math.isfinite(x) or x < 0 for x in vals):
            raise InputError(f"noise.{k}", "must be numbers >= 0 (a number or a list)")
    se = noise["sample_every"] if isinstance(noise["sample_every"], list) else [noise["sample_every"]]
    if not se or any(isinstance(x, bool) or not isinstance(x, int) or x < 1 for x in se):
        raise InputError("noise.sample_every", "must be integers >= 1 (a number or a list)")
    r = noise["replicates"]
    if not isinstance(r, int) or isinstance(r, bool) or r < 0:
        raise InputError("noise.replicates", f"must be an integer >= 0 (got {r!r})")
    return noise


def rows_per_point(noise: dict) -> int:
    """Rows each grid point yields: one per noise level and replicate (a noise-free level: one)."""
    n = 0
    for lv in noise_levels(noise):
        noisy = lv["force_rel"] > 0 or lv["force_abs"] > 0 or lv["disp_abs"] > 0
        n += max(1, noise["replicates"]) if noisy else 1
    return n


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


def spec_from_dict(raw: dict, max_rows: int | None = None) -> Spec:
    """Check a study spec dict and build its grid points; a spec with more rows than
    max_rows (default: [study] max_rows, else 1,000,000) is refused before it is built."""
    for k in raw:
        if k not in SPEC_SECTIONS:
            raise InputError(k, f"unknown section (allowed: {', '.join(sorted(SPEC_SECTIONS))})")
    st = raw.get("study", {})
    for k in st:
        if k not in STUDY_KEYS:
            raise InputError(f"study.{k}", f"unknown key (allowed: {', '.join(STUDY_KEYS)})")
    seed = st.get("seed", 0)
    chunk = st.get("chunk", 32)
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise InputError("study.seed", f"must be an integer >= 0 (got {seed!r})")
    if not isinstance(chunk, int) or isinstance(chunk, bool) or chunk < 1:
        raise InputError("study.chunk", f"must be an integer >= 1 (got {chunk!r})")
    limit = st.get("max_rows", DEFAULT_MAX_ROWS) if max_rows is None else max_rows
    if not isinstance(limit, int) or isinstance(limit, bool) or limit < 1:
        raise InputError("--max-rows" if max_rows is not None else "study.max_rows",
                         f"must be an integer >= 1 (got {limit!r})")
    base = with_preset(raw.get("base", {}))
    grid = raw.get("grid", {})
    for k in grid:
        if k not in ("mode", "axes", "n"):
            raise InputError(f"grid.{k}", "unknown key (allowed: mode, axes, n)")
    mode = grid.get("mode", "product")
    axes = grid.get("axes", {})
    if not isinstance(axes, dict):
        raise InputError("grid.axes", "must be a table of axes")
    names = {n: _dotted(n) for n in axes}
    noise = _parse_noise(raw)
    # count first, build after: the size check must come before any allocation
    if mode == "product":
        n_points = math.prod(_axis_len(n, ax) for n, ax in axes.items())
    elif mode == "zip":
        lens = {_axis_len(n, ax) for n, ax in axes.items()}
        if len(lens) > 1:
            raise InputError("grid.axes", f"zip needs axes of equal length (got {sorted(lens)})")
        n_points = max(1, lens.pop()) if lens else 1
    elif mode == "lhs":
        n = grid.get("n")
        if not isinstance(n, int) or isinstance(n, bool) or n < 1:
            raise InputError("grid.n", f"lhs needs an integer number of samples n >= 1 (got {n!r})")
        n_points = n
    else:
        raise InputError("grid.mode", f"must be product, zip or lhs (got {mode!r})")
    check_size(n_points, noise, len(axes), limit)
    if mode == "product":
        pts = [{}]
        for n, ax in axes.items():
            vals = _axis_values(n, ax)
            _check_axis_types(n, names[n], vals)
            pts = [{**p, names[n]: v} for p in pts for v in vals]
    elif mode == "zip":
        cols = {n: _axis_values(n, ax) for n, ax in axes.items()}
        for n, vals in cols.items():
            _check_axis_types(n, names[n], vals)
        length = len(next(iter(cols.values()))) if cols else 0
        pts = [{names[n]: cols[n][i] for n in cols} for i in range(length)] or [{}]
    else:
        for n in axes:
            _check_axis_types(n, names[n], [0.5])  # lhs values are floats: the key must take numbers
        pts = [{names[k]: v for k, v in p.items()} for p in _lhs(axes, n_points, seed)]
    ident = raw.get("identify", {})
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
        Settings(**{k: v for k, v in ident.items() if k not in FIT_KEYS})  # validates
    except InputError as e:
        raise InputError(f"identify.{e.field}", e.message) from None
    outp = raw.get("output", {})
    for k in outp:
        if k != "keep_forces":
            raise InputError(f"output.{k}", "unknown key (allowed: keep_forces)")
    _check_base(base)
    return Spec(name=st.get("name", "study"), seed=seed, chunk=chunk, base=base, points=pts, identify=ident,
                noise=noise, keep_forces=bool(outp.get("keep_forces", False)), raw=raw)


def _check_base(base: dict) -> None:
    """The base scene must stand on its own (a missing mesh file, a typo in a key): every row
    would fail for the same reason, so the sweep is refused before it starts.  Grid values
    out of range stay failed rows."""
    try:
        from_dict(base)
    except InputError as e:
        raise InputError(f"base.{e.field}", e.message) from None


def with_spec_folder(raw: dict, folder) -> dict:
    """The spec with a relative base.mesh.file made absolute against the spec file's folder, as a
    scene file's is against its own folder."""
    mesh = (raw.get("base") or {}).get("mesh")
    if not isinstance(mesh, dict) or not isinstance(mesh.get("file"), str):
        return raw
    f = Path(mesh["file"]).expanduser()
    if f.is_absolute():
        return raw
    return {**raw, "base": {**raw["base"], "mesh": {**mesh, "file": str((Path(folder) / f).resolve())}}}


# ------------------------------------------------------------------ one chunk
def point_scene_dict(spec: Spec, point: dict) -> dict:
    d = copy.deepcopy(spec.base)
    for k, v in point.items():
        sec, key = k.split(".")
        d.setdefault(sec, {})[key] = v
    return d


def run_id(scene_dict: dict, seed: int) -> str:
    return hashlib.sha256(json.dumps([scene_dict, seed], sort_keys=True, default=str).encode()).hexdigest()[:16]


def _row_seed(spec_seed: int, rid: str, level: int, rep: int) -> int:
    h = hashlib.sha256(f"{spec_seed}:{rid}:{level}:{rep}".encode()).digest()
    return int.from_bytes(h[:8], "little") >> 1


def _batch_key(d: dict) -> str:
    """Everything but the uniform material values: points sharing it run in one batch."""
    k = copy.deepcopy(d)
    for key in ("E", "c1", "c2", "poisson", "density"):
        k["material"].pop(key, None)
    return json.dumps(k, sort_keys=True, default=str)


def _input_columns(d: dict) -> dict:
    m, p = d["material"], d["protocol"]
    return dict(E=m["E"], c1=m["c1"], c2=m["c2"], gamma=m["poisson"], density=m["density"], d=p["depth"],
                tp=p["t_push"], tk=p["t_keep"], tr=p["t_release"], dim=d["mesh"]["dim"],
                nodes="x".join(str(n) for n in (d["mesh"]["nodes"] or [])),
                dt=float("nan") if isinstance(d["integrator"]["dt"], str) else d["integrator"]["dt"],
                tolerance=d["integrator"]["tolerance"] if isinstance(d["integrator"]["dt"], str) else float("nan"))


def run_chunk(spec: Spec, k: int) -> pd.DataFrame:
    """Simulate and identify the points of chunk k; one row per (point, noise level, replicate).

    BLAS runs single-threaded here whatever the executor: a LAPACK factorisation's
    summation order depends on its thread count, and rows must not depend on where the
    chunk ran (serial, worker process or dask worker give the same bits)."""
    from threadpoolctl import threadpool_limits
    with threadpool_limits(limits=1):
        return _run_chunk(spec, k)


def _run_chunk(spec: Spec, k: int) -> pd.DataFrame:
    lo, hi = k * spec.chunk, min(len(spec.points), (k + 1) * spec.chunk)
    entries = []  # (index, scene dict, scene or None, error)
    for i in range(lo, hi):
        d = point_scene_dict(spec, spec.points[i])
        try:
            sc = from_dict(d)
            method, effects, _ = resolve_method(sc)
            ran = sc.to_dict()
            ran["effects"]["inertia"] = effects.inertia  # the effects that run (plan.RunPlan.effects)
            entries.append([i, ran, sc, method, None])
        except InputError as e:
            entries.append([i, d, None, None, str(e)])
    sims: dict[int, tuple] = {}
    groups: dict[str, list] = {}
    for e in entries:
        if e[2] is None:
            continue
        # points that differ only in material values share a run plan: one batch (layered and
        # region-wise bodies too; bodies given by branches vary per point through their scene)
        batchable = e[3] in ("semi-implicit", "quasi-static", "closed-form") and not e[1]["material"].get("branches")
        if batchable:
            groups.setdefault(_batch_key(e[1]), []).append(e)
        else:
            t0 = time.perf_counter()
            try:
                r = simulate(e[2])
                sims[e[0]] = (r.times, r.fy, r.u_final, r.method, time.perf_counter() - t0, None)
            except (SimulationError, InputError) as err:
                sims[e[0]] = (None, None, None, e[3], time.perf_counter() - t0, str(err))
    for members in groups.values():
        sc0 = members[0][2]
        params = [dict(E=m[1]["material"]["E"], c1=m[1]["material"]["c1"], c2=m[1]["material"]["c2"],
                       poisson=m[1]["material"]["poisson"], density=m[1]["material"]["density"]) for m in members]
        try:
            br = simulate_batch(sc0, params, threads=1)
            per = br.wall_time / len(members)
            for j, m in enumerate(members):
                if br.ok[j]:
                    sims[m[0]] = (br.times, br.fy[j], br.u_final[j], br.method, per, None)
                else:
                    sims[m[0]] = (None, None, None, br.method, per, br.errors[j])
        except (SimulationError, InputError) as err:
            for m in members:
                sims[m[0]] = (None, None, None, m[3], 0.0, str(err))
    rows = []
    st = Settings(**{k: v for k, v in spec.identify.items() if k not in FIT_KEYS})
    methods = spec.identify.get("methods", ["closed-form"])
    levels = noise_levels(spec.noise)
    for i, d, sc, method, err in entries:
        rid = run_id(d, spec.seed)
        base = dict(run_id=rid, point=i, **_input_columns(d),
                    effects=json.dumps(d["effects"], sort_keys=True), integrator=method or "")
        if err is None:
            times, fy, u, method, wall, err = sims[i]
            base["integrator"] = method
            base["wall_time_s"] = wall
        else:
            times = fy = u = None
            base["wall_time_s"] = 0.0
        layered = bool(d["material"].get("layers"))
        for li, lv in enumerate(levels):
            rel = lv["force_rel"]
            noisy = lv["force_rel"] > 0 or lv["force_abs"] > 0 or lv["disp_abs"] > 0
            reps = max(1, spec.noise["replicates"]) if noisy else 1
            for rep in range(reps):
                seed = _row_seed(spec.seed, rid, li, rep)
                row = dict(base, noise_force_rel=float(rel), noise_force_abs=float(lv["force_abs"]),
                           noise_disp_abs=float(lv["disp_abs"]), sample_every=int(lv["sample_every"]),
                           replicate=rep, seed=seed, status="failed", error=err or "", warnings="")
                if err is None:
                    data = _noisy(times, fy, u, lv, seed)
                    if "closed-form" in methods:
                        row.update(_identify_row_status(sc, *data, st, d, layered))
                    if "fit" in methods:
                        row.update(_fit_row(sc, *data, spec.identify))
                        if "closed-form" not in methods:
                            row["status"], row["error"] = row["fit_status"], row["fit_error"]
                if spec.keep_forces and err is None and li == 0 and rep == 0:
                    row["t_samples"] = times.tolist()
                    row["fy_total"] = fy.sum(axis=1).tolist()
                rows.append(row)
    return _frame(rows, spec)


def noise_levels(noise: dict) -> list[dict]:
    """The product of the listed force_rel, force_abs, disp_abs and sample_every values."""
    keys = ("force_rel", "force_abs", "disp_abs", "sample_every")
    vals = [noise[k] if isinstance(noise[k], list) else [noise[k]] for k in keys]
    return [dict(zip(keys, combo)) for combo in itertools.product(*vals)]


def _noisy(times, fy, u, lv, seed):
    """The data of one row: every sample_every-th sample, with the level's noise drawn from the
    row's seed (the closed-form estimator and the fit see the same realisation)."""
    rng = np.random.default_rng(seed)
    k = lv["sample_every"]
    t, f = times[::k], fy[::k]
    if lv["force_rel"] > 0 or lv["force_abs"] > 0:
        f = f * (1 + lv["force_rel"] * rng.standard_normal(f.shape)) + lv["force_abs"] * rng.standard_normal(f.shape)
    if lv["disp_abs"] > 0:
        u = u + lv["disp_abs"] * rng.standard_normal(u.shape)
    return t, f, u, lv


def _fit_row(sc, t, f, u, lv, ident: dict) -> dict:
    """fit_* columns: model updating of the point's own scene on the row's data (the step plan
    frozen at the point's material; the start from the data: closed-form estimate or search)."""
    from .models.parameters import layout, values
    from .updating import Data, FitOptions, fit
    forces = ident.get("fit_forces", "nodes")
    disp = ident.get("fit_displacements", "final")
    rel, ab = float(lv["force_rel"]), float(lv["force_abs"])
    if forces == "total":
        # the noise was added per support node: the load cell's sum carries sqrt(sum f_i^2) of
        # it, a fraction sqrt(sum f_i^2) / |sum f_i| of the total (about 1/sqrt(n) for n
        # similar nodes), and sqrt(n) times an absolute level
        tot = f.sum(axis=1)
        big = np.abs(tot) > 1e-3 * np.abs(tot).max() if np.any(tot) else np.zeros(len(tot), bool)
        if rel and big.any():
            rel *= float(np.median(np.sqrt((f[big] ** 2).sum(axis=1)) / np.abs(tot[big])))
        ab *= math.sqrt(f.shape[1])
    opts = FitOptions(forces=forces, displacements=disp, sigma_force_rel=rel, sigma_force=ab or None,
                      sigma_disp=float(lv["disp_abs"]) or None)
    d = Data(times=t, forces=f if forces == "nodes" else f.sum(axis=1, keepdims=True),
             nodes=sc.boundary.support, u_final=None if disp == "none" else u)
    truth = values(sc.material, layout(sc.material, sc.regions))
    out = {}
    t0 = time.perf_counter()
    try:
        res = fit(sc, d, opts)
    except (InputError, SimulationError, EstimateError, ArithmeticError, ValueError, np.linalg.LinAlgError) as e:
        return dict(fit_status="failed", fit_error=f"fit: {e}", fit_wall_time_s=time.perf_counter() - t0)
    for k, v in res.values.items():
        out[f"fit_{k}_hat"] = v
        out[f"fit_{k}_se"] = res.stderr[k]
        out[f"fit_err_{k}"] = relative_error(v, truth.get(k))
    bad = [k for k, ok in res.identifiable.items() if not ok]
    out.update(fit_status="ok" if not bad else "not identifiable", fit_error="; ".join(res.directions),
               fit_n_forward_runs=res.n_forward_runs, fit_iterations=res.iterations,
               fit_wall_time_s=time.perf_counter() - t0, fit_start=res.start_from,
               fit_residual_lag1=res.residual_lag1 if res.residual_lag1 is not None else float("nan"),
               fit_warnings="; ".join(res.warnings))
    return out


def _identify_row_status(sc, times, fy, u, lv, st, d, layered) -> dict:
    """The estimate columns and the row status: ok, implausible (an estimate outside the
    physical domain, kept with its reason) or failed (no estimate, with its reason).  No
    failure of one row stops the sweep."""
    truth = _truth(d)
    try:
        checks.three_element_only(sc)
        out = _identify_row(sc, times, fy, u, st, truth)
    except ImplausibleEstimate as e:
        return dict(_value_columns(e.values, truth), status="implausible", error=f"identify: {e}")
    except (InputError, EstimateError) as e:
        return dict(status="failed", error=f"identify: {e}")
    except (ArithmeticError, ValueError, np.linalg.LinAlgError) as e:  # a defect, recorded per row
        return dict(status="failed", error=f"identify: {type(e).__name__}: {e}")
    if layered:
        out["warnings"] = "; ".join(filter(None, [out["warnings"], *checks.layered_warning(sc)]))
    return dict(out, status="ok", error="")


def _truth(d: dict) -> dict:
    m = d["material"]
    nan = float("nan")
    return dict(E=m["E"] if m["E"] is not None else nan, c1=m["c1"] if m["c1"] is not None else nan,
                c2=m["c2"] if m["c2"] is not None else nan, gamma=m["poisson"])


def _value_columns(values: dict, truth: dict) -> dict:
    out = {}
    for p in PARAMS:
        out[f"{p}_hat"] = values[p]
        out[f"err_{p}"] = relative_error(values[p], truth[p])
    for key in ("alpha", "lambda2", "mu2", "r"):
        out[f"{key}_hat"] = values[key]
    return out


def _identify_row(sc, t, f, u, st, truth):
    pr = sc.protocol
    est = identify(t, f, u, sc.mesh, pr.t_push, pr.t_keep, st, boundary=sc.boundary)
    out = _value_columns(est.values, truth)
    for p in PARAMS:
        out[f"{p}_se"] = est.stderr[p]
    dg = est.diagnostics
    out.update(cond_split=dg["cond_split"], rms_push=dg["rms_push"], rms_keep=dg["rms_keep"],
               n_push=dg["n_push"], n_keep=dg["n_keep"], t1=dg["t1"], t2=dg["t2"], keep_end=dg["keep_end"],
               lag_s=dg["lag_s"], sigma_disp=dg["sigma_disp"], warnings="; ".join(est.warnings))
    return out


def _frame(rows, spec: Spec) -> pd.DataFrame:
    df = pd.DataFrame(rows)
    for c in RESULT_FLOATS:
        if c not in df:
            df[c] = np.nan
        df[c] = df[c].astype(float)
    for c in ("n_push", "n_keep"):
        if c not in df:
            df[c] = 0
        df[c] = df[c].fillna(0).astype(np.int64)
    df["seed"] = df["seed"].astype(np.int64)
    text = TEXT_COLUMNS
    for c in text:
        if c in df:
            df[c] = df[c].fillna("").astype(str)
    for c in [c for c in df.columns if c.startswith("fit_") and c not in text]:
        df[c] = df[c].astype(float)
    df["study"] = spec.name
    return df


# ------------------------------------------------------------------ the driver
def chunk_path(out: Path, k: int) -> Path:
    return Path(out) / "results" / f"chunk-{k:05d}.parquet"


@dataclass
class Target:
    """Where a sweep writes: `work` receives the chunks; for an --overwrite of an earlier
    output it is a staging folder beside `final`, swapped in when every chunk is done."""

    final: Path
    work: Path
    staged: bool
    created: list  # folders this call made (removed again if it fails before any chunk)
    todo: list


def _manifest(spec: Spec) -> dict:
    out = {io.SIGNATURE: io.signature("sweep"), "name": spec.name, "digest": spec.digest,
           "n_points": len(spec.points), "chunk": spec.chunk, "spec": spec.raw, "versions": io.versions()}
    if spec.mesh_sha256 is not None:  # the mesh as run: the path in "spec" is where it was then
        out["mesh_file_sha256"] = spec.mesh_sha256
    return out


def _digest_of(folder: Path) -> str | None:
    try:
        return json.loads((Path(folder) / "spec.json").read_text()).get("digest")
    except (OSError, ValueError, AttributeError):
        return None


def _new_sweep_dir(folder: Path, spec: Spec) -> None:
    io.make_dir(folder)
    io.make_dir(folder / "results")
    io.write_json_atomic(_manifest(spec), folder / "spec.json")


def prepare_out(spec: Spec, out: Path, overwrite: bool) -> Target:
    """Check DIR and decide where the chunks go; a rerun resumes (finished chunks are skipped).

    - DIR missing: it is made, and the chunks go there.
    - DIR a sweep of the same spec, no --overwrite: resume it.
    - DIR an earlier rheobatch output (or empty) with --overwrite: the new sweep runs in the
      staging folder .DIR.overwrite-<digest> beside it, which replaces DIR only when complete,
      so a failing run leaves DIR as it was.  An interrupted one leaves the staging folder,
      and the same command resumes it.
    Anything else is refused before a file is written."""
    res, shown = io.resolve_out(out)
    if res.exists() and not overwrite:
        if io.is_cwd_or_parent(res) and not spec.matches(_digest_of(res)):
            io.check_out_dir(out, overwrite=True)  # names the working folder
        if not res.is_dir() or not (res / "spec.json").exists():
            raise InputError("--out", f"{shown} exists and is not a sweep folder; choose a new folder or --overwrite")
        if not spec.matches(_digest_of(res)):
            raise InputError("--out", f"{shown} holds a sweep of a different spec; choose a new folder or --overwrite")
        work, staged, created = res, False, []
        if not os.access(res / "results", os.W_OK | os.X_OK):
            raise InputError("--out", f"{shown}/results is not writable, so the sweep cannot resume there")
    elif res.exists():
        io.check_out_dir(out, overwrite=True)
        work, staged, created = res.parent / f".{res.name}.overwrite-{spec.digest}", True, []
        if work.exists() and (io.folder_kind(work) != "sweep" or not spec.matches(_digest_of(work))):
            shutil.rmtree(work)  # a staging folder of ours from another spec
        if not work.exists():
            _new_sweep_dir(work, spec)
            created = [work]
    else:
        io.check_out_dir(out, overwrite=False)
        created = []
        p = res.parent
        while not p.exists():
            created.append(p)
            p = p.parent
        res.parent.mkdir(parents=True, exist_ok=True)
        try:
            _new_sweep_dir(res, spec)
        except BaseException:
            shutil.rmtree(res, ignore_errors=True)
            io.remove_empty(created)
            raise
        work, staged = res, False
        created = [res, *created]
    for stale in (work / "results").glob(".chunk-*.tmp"):  # left by a killed run
        stale.unlink()
    todo = [k for k in range(spec.n_chunks) if not chunk_path(work, k).exists()]
    return Target(final=res, work=work, staged=staged, created=created, todo=todo)


def _write_chunk(out: Path, k: int, df: pd.DataFrame):
    io.write_parquet_atomic(df, chunk_path(out, k), kind="sweep-chunk")


def run_sweep(spec: Spec, out: Path, workers: int = 1, executor: str = "local", scheduler: str | None = None,
              overwrite: bool = False, progress=None) -> dict:
    """Simulate and identify every grid point of `spec` into the folder `out`, one Parquet
    chunk at a time (out/results/chunk-NNNNN.parquet; read them with read_results).

    workers: processes (the calling one included); executor "local" or "dask" (scheduler: a
    dask scheduler address); overwrite: replace an earlier rheobatch output in `out` once the
    new one is complete; progress: a tqdm-like object (total, update(n)) or None.  Returns
    {chunks_total, chunks_skipped, chunks_run, points, wall_time_s [s]}.

    An existing `out` of the same spec resumes: finished chunks are skipped.  A failure leaves
    no trace of this call (a fresh folder is removed, a staging folder for overwrite too, and an
    earlier output is untouched); Ctrl-C raises Interrupted and keeps what is finished."""
    tg = prepare_out(spec, out, overwrite)
    todo = tg.todo
    done = spec.n_chunks - len(todo)
    stats = dict(chunks_total=spec.n_chunks, chunks_skipped=done, chunks_run=0, points=len(spec.points))
    t0 = time.perf_counter()
    if progress:
        progress.total = spec.n_chunks
        progress.update(done)

    def counted(k):
        stats["chunks_run"] += 1
        if progress:
            progress.update(1)

    def finished(k, df):
        _write_chunk(tg.work, k, df)
        counted(k)

    try:
        if executor == "dask":
            _run_dask(spec, todo, scheduler, workers, finished)
        elif workers <= 1 or len(todo) <= 1:
            for k in todo:
                finished(k, run_chunk(spec, k))
        else:
            _run_local(spec, todo, workers, tg.work, finished, counted)
        if tg.staged:
            io.swap_in(tg.work, tg.final, overwrite=True)
    except KeyboardInterrupt:
        for stale in (tg.work / "results").glob(".chunk-*.tmp"):  # the killed workers' unfinished writes
            with contextlib.suppress(OSError):
                stale.unlink()
        n = len(list((tg.work / "results").glob("chunk-*.parquet")))
        where = (f"{n} of {spec.n_chunks} chunks are in the staging folder {tg.work}, and {tg.final} is untouched: "
                 "rerun the same command (with --overwrite) to resume" if tg.staged else
                 f"{n} of {spec.n_chunks} chunks are in {tg.final}/results: rerun the same command to resume")
        raise Interrupted(f"sweep stopped; {where}") from None
    except BaseException:
        if tg.staged:
            shutil.rmtree(tg.work, ignore_errors=True)
        elif tg.created and stats["chunks_run"] == 0 and done == 0:
            shutil.rmtree(tg.created[0], ignore_errors=True)
            io.remove_empty(tg.created[1:])
        raise
    stats["wall_time_s"] = time.perf_counter() - t0
    return stats


def _run_local(spec: Spec, todo: list[int], workers: int, out: Path, finished, counted):
    """The calling process is one of the workers: a thread of it runs chunks from the back
    of the queue while workers - 1 worker processes take them from the front, one at a
    time each, and write their own chunk files (atomically, as the caller does).  A spawned
    worker needs about 1.5 s to import and load the compiled kernels; this way those seconds
    are not lost, and at the end nobody waits for a chunk queued behind another.

    Workers die with this process (see _worker_init); on Ctrl-C they are killed at once, and
    this process finishes (and keeps) the chunk its thread is running before it stops."""
    import threading
    from collections import deque
    queue = deque(todo)
    lock = threading.Lock()
    local_error: list = []
    stop = threading.Event()

    def take(front: bool):
        with lock:
            return (queue.popleft() if front else queue.pop()) if queue and not stop.is_set() else None

    def local():
        try:
            while (k := take(front=False)) is not None:
                df = run_chunk(spec, k)
                with lock:
                    finished(k, df)  # also after Ctrl-C: a complete chunk is worth keeping
        except BaseException as e:  # re-raised in the calling thread
            local_error.append(e)

    parent = os.getpid()
    with _single_threaded_children():
        _pool(spec, out, workers, parent, take, local, local_error, stop, lock, queue, counted)
    if local_error:
        raise local_error[0]


def _pool(spec, out, workers, parent, take, local, local_error, stop, lock, queue, counted):
    """The worker pool's loop (processes start on submit, inside _single_threaded_children)."""
    import threading
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    ex = ProcessPoolExecutor(max_workers=workers - 1, mp_context=_start_method(),
                             initializer=_worker_init, initargs=(parent,))
    interrupted = False
    try:
        futs: dict = {}
        for _ in range(workers - 1):
            if (k := take(front=True)) is not None:
                futs[ex.submit(_run_and_write, spec, k, out, parent)] = k
        th = threading.Thread(target=local, name="rheobatch-local-chunks")
        th.start()
        try:
            while futs:
                done, _ = wait(futs, return_when=FIRST_COMPLETED)
                for f in done:
                    k = futs.pop(f)
                    f.result()
                    with lock:
                        counted(k)
                    if not local_error and (nk := take(front=True)) is not None:
                        futs[ex.submit(_run_and_write, spec, nk, out, parent)] = nk
        except KeyboardInterrupt:
            interrupted = True
            raise
        finally:
            if local_error or futs or interrupted:
                with lock:
                    queue.clear()
            if interrupted:
                stop.set()
                _kill_workers(ex)
            # this thread's current chunk is finished, not abandoned: a thread left running in
            # native code while the interpreter exits aborts the process
            th.join()
    finally:
        if not interrupted:
            ex.shutdown(wait=True)


def _kill_workers(ex) -> None:
    """End the pool's processes now (Ctrl-C): their unfinished chunks are simply rerun."""
    procs = list(getattr(ex, "_processes", {}).values())
    for p in procs:
        with contextlib.suppress(Exception):
            p.kill()
    ex.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        with contextlib.suppress(Exception):
            p.join(timeout=5)


PR_SET_PDEATHSIG = 1  # linux/prctl.h


def _worker_init(parent_pid: int) -> None:
    """Workers die with the sweep process: the kernel sends SIGKILL when it dies (Linux
    prctl PR_SET_PDEATHSIG), and every task first checks that it is still alive (other
    systems, and a parent that died before prctl took effect).  Ctrl-C reaches the whole
    process group; only the parent acts on it (it kills the workers), so workers ignore it."""
    import signal
    import sys
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        import ctypes
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    _exit_if_orphaned(parent_pid)


def _exit_if_orphaned(parent_pid: int) -> None:
    if os.getppid() != parent_pid:
        os._exit(1)


def _start_method():
    """fork where it is safe, spawn otherwise.  A forked worker starts in milliseconds with
    the kernels loaded; a spawned one needs about 1.5 s (imports, numba's first cache
    load), which is a sixth of a 1,000-point sweep.  Forking is safe on Linux as long as no
    thread pool that the child would use exists yet: BLAS re-initialises after a fork, the
    workers run numba single-threaded (its parallel pool must not have started here), and
    the chunk threads of this module start only after the workers are forked."""
    import multiprocessing as mp
    import sys
    try:
        import numba.np.ufunc.parallel as nbp
        pool_started = bool(getattr(nbp, "_is_initialized", True))
    except ImportError:  # pragma: no cover
        pool_started = True
    if sys.platform == "linux" and not pool_started:
        return mp.get_context("fork")
    return mp.get_context("spawn")


def _run_and_write(spec: Spec, k: int, out: Path, parent_pid: int) -> int:
    _exit_if_orphaned(parent_pid)
    _write_chunk(out, k, run_chunk(spec, k))
    return k


THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")


@contextlib.contextmanager
def _single_threaded_children():
    """Workers are the parallelism: each must use one thread for BLAS and numba, or two
    workers on two cores oversubscribe them (measured: 2 workers slower than 1).  Spawned
    children read these variables at import, so they are set around the pool's start."""
    old = {k: os.environ.get(k) for k in THREAD_VARS}
    os.environ.update({k: "1" for k in THREAD_VARS})
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _run_dask(spec, todo, scheduler, workers, finished):
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise InputError("--executor", "dask needs the optional extra: pip install 'rheobatch[dask]'") from None
    cluster = None
    if scheduler:
        client = Client(scheduler)
    else:
        cluster = LocalCluster(n_workers=max(1, workers), threads_per_worker=1, processes=True,
                               dashboard_address=None)
        client = Client(cluster)
    try:
        futs = [client.submit(run_chunk, spec, k, key=f"chunk-{spec.digest}-{k}", pure=False) for k in todo]
        keyed = {f.key: k for f, k in zip(futs, todo)}
        for f in as_completed(futs):
            finished(keyed[f.key], f.result())
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def read_results(out: Path) -> pd.DataFrame:
    """Every finished chunk of the sweep in `out` as one table (relative errors err_* as fractions)."""
    return pd.read_parquet(Path(out) / "results")
