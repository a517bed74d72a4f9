"""Parquet/JSON outputs, safe replacement of earlier outputs, and readers for simulated or measured data.

Simulate output folder (SI units; 2D runs write the same columns with z = uz = fz = 0):
  forces.parquet         t [s], node, fx, fy, fz [N]   support reaction on the body at each
                         bottom node (fy > 0 when the body presses down on the support)
  nodes.parquet          node, x, y, z [m] initial coordinates; ux, uy, uz [m] at the end
  displacements.parquet  t [s], node, ux, uy, uz [m]
  run.json               resolved scene, effects simulated, integrator, dt, steps, wall time, versions

What rheobatch wrote carries a signature {"rheobatch": {"kind": ..., "version": ...}}: in
run.json (a simulation), spec.json (a sweep or accuracy study), rheobatch.json (a report or
a VTU export) or the key-value metadata of a single Parquet file (identify --out).
--overwrite replaces only such a target, and only when it holds nothing rheobatch did not
write; an empty folder or file may be replaced too.  New outputs are written beside the
target and swapped in when complete, with the user's umask.
"""
from __future__ import annotations

import contextlib
import fnmatch
import json
import os
import platform
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .errors import InputError

if TYPE_CHECKING:  # pandas is imported where a function needs it: it costs ~0.15 s of start-up,
    import pandas as pd  # and simulate writes its tables with pyarrow alone
    import pyarrow as pa

FORCE_COLUMNS = ("t", "node", "fx", "fy", "fz")
NODE_COLUMNS = ("node", "x", "y", "z", "ux", "uy", "uz")
DISP_COLUMNS = ("t", "node", "ux", "uy", "uz")

SIGNATURE = "rheobatch"
# marker file of each kind of folder, and the entries rheobatch writes at its top level
FOLDER_KINDS = {
    "simulation": ("run.json", ("forces.parquet", "nodes.parquet", "displacements.parquet", "run.json",
                                "report", "vtu")),
    "sweep": ("spec.json", ("spec.json", "results", "report")),
    "accuracy": ("spec.json", ("spec.json", "results", "pareto.parquet", "report")),
    "report": ("rheobatch.json", ("rheobatch.json", "report.md", "*.png")),
    "vtu": ("rheobatch.json", ("rheobatch.json", "run.pvd", "step_*.vtu")),
}
MARKER_FILES = ("run.json", "spec.json", "rheobatch.json")


def _version(name: str) -> str | None:
    """A package's version without importing it: the imported module's own __version__ when
    the run has imported it anyway, else the installed distribution's metadata."""
    v = getattr(sys.modules.get(name), "__version__", None)
    if v is not None:
        return str(v)
    from importlib import metadata
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def versions() -> dict:
    from . import __version__
    return dict(rheobatch=__version__, python=platform.python_version(), numpy=np.__version__,
                **{k: _version(k) for k in ("scipy", "numba", "pandas", "pyarrow")})


def signature(kind: str) -> dict:
    from . import __version__
    return {"kind": kind, "version": __version__}


# ------------------------------------------------------------------ what rheobatch wrote
def folder_kind(folder: Path) -> str | None:
    """The kind named by the folder's rheobatch signature, or None."""
    for name in MARKER_FILES:
        p = Path(folder) / name
        if p.is_file():
            try:
                sig = json.loads(p.read_text()).get(SIGNATURE)
            except (OSError, ValueError, AttributeError):
                continue
            if isinstance(sig, dict) and sig.get("kind") in FOLDER_KINDS:
                return sig["kind"]
    return None


# What the subfolders of rheobatch's folders may hold: a folder of its own kind (the report
# and VTU folders carry their own marker) or files of these names.  Replacing a run folder
# replaces its subfolders too, so a file a user added inside them must stop it as well.
NESTED = {"report": "report", "vtu": "vtu", "results": ("chunk-*.parquet", ".chunk-*.tmp", "accuracy.parquet")}


def _foreign_entry(folder: Path, kind: str, prefix: str = "") -> str | None:
    """The first entry (as a path below folder) that a folder of this kind would not hold."""
    allowed = FOLDER_KINDS[kind][1]
    for entry in sorted(os.listdir(folder)):
        name = prefix + entry
        if not any(fnmatch.fnmatchcase(entry, pat) for pat in allowed):
            return name
        path = os.path.join(folder, entry)
        if not os.path.isdir(path) or os.path.islink(path):
            continue
        rule = NESTED.get(entry)
        if isinstance(rule, str):  # a report or VTU folder: ours only with its marker
            if os.listdir(path) and folder_kind(Path(path)) != rule:
                return name + "/ (no rheobatch marker)"
            inner = _foreign_entry(Path(path), rule, name + "/")
            if inner is not None:
                return inner
        elif isinstance(rule, tuple):
            for sub in sorted(os.listdir(path)):
                if not any(fnmatch.fnmatchcase(sub, pat) for pat in rule) or os.path.isdir(os.path.join(path, sub)):
                    return f"{name}/{sub}"
        else:  # a name rheobatch writes as a file
            return name
    return None


def _check_replaceable_dir(out: Path, shown: Path) -> None:
    if not any(out.iterdir()):
        return
    kind = folder_kind(out)
    if kind is None:
        raise InputError("--out", f"{shown} was not written by rheobatch (no run.json, spec.json or rheobatch.json "
                         "with a rheobatch signature); refusing to replace it: move it or choose another folder")
    foreign = _foreign_entry(out, kind)
    if foreign is not None:
        raise InputError("--out", f"{shown} holds {foreign}, which rheobatch did not write; refusing to replace it: "
                         "move that file or choose another folder")
    for root, dirs, _ in os.walk(out):
        for d in [root, *(os.path.join(root, x) for x in dirs)]:
            if not os.access(d, os.W_OK | os.X_OK):
                raise InputError("--out", f"{d} is not writable, so {shown} cannot be replaced")


def parquet_signature(path: Path) -> dict | None:
    import pyarrow.parquet as pq
    try:
        meta = pq.read_schema(path).metadata or {}
        sig = json.loads(meta.get(SIGNATURE.encode(), b"null"))
    except Exception:  # not a Parquet file, or damaged: not ours
        return None
    return sig if isinstance(sig, dict) else None


def is_cwd_or_parent(out: Path) -> bool:
    cwd = Path.cwd().resolve()
    return out == cwd or out in cwd.parents


def resolve_out(out) -> tuple[Path, Path]:
    """(absolute path, the path as the user gave it); a symbolic link is refused."""
    shown = Path(out)
    if shown.is_symlink():
        raise InputError("--out", f"{shown} is a symbolic link; give the folder it points to")
    return shown.resolve(), shown


def _writable_ancestor(path: Path) -> None:
    anc = path.parent
    while not anc.exists():
        anc = anc.parent
    if not anc.is_dir():
        raise InputError("--out", f"{anc} is a file, not a folder")
    if not os.access(anc, os.W_OK | os.X_OK):
        raise InputError("--out", f"folder {anc} is not writable; choose another --out")


def check_out_dir(out: Path, overwrite: bool) -> None:
    """Refuse an output folder that exists (unless overwrite and it is rheobatch's or empty),
    that is the working folder or one of its parents, or that cannot be created.

    Missing parent folders are fine (they are made when the results are written, so a
    failed run leaves nothing behind); the nearest existing ancestor must be a writable folder."""
    res, shown = resolve_out(out)
    if is_cwd_or_parent(res):
        raise InputError("--out", f"{shown} is the working folder or one of its parents; choose a new folder "
                         "below or beside it")
    if res.exists():
        if not overwrite:
            raise InputError("--out", f"{shown} exists; choose a new folder or pass --overwrite")
        if not res.is_dir():
            raise InputError("--out", f"{shown} is a file, not a folder")
        _check_replaceable_dir(res, shown)
    _writable_ancestor(res)


def check_out_file(path: Path, overwrite: bool) -> None:
    """The same for a single output file (identify --out): only a file with rheobatch's
    Parquet signature, or an empty one, may be replaced.  Its folder must exist."""
    res, shown = resolve_out(path)
    if res.is_dir():
        raise InputError("--out", f"{shown} is a folder; give a file name (est.parquet)")
    if res.exists():
        if not overwrite:
            raise InputError("--out", f"{shown} exists; choose a new file or pass --overwrite")
        if res.stat().st_size > 0 and parquet_signature(res) is None:
            raise InputError("--out", f"{shown} was not written by rheobatch (no rheobatch signature in its Parquet "
                             "metadata); refusing to replace it: choose another file")
    if not res.parent.is_dir():
        raise InputError("--out", f"folder {res.parent} does not exist")
    if not os.access(res.parent, os.W_OK | os.X_OK):
        raise InputError("--out", f"folder {res.parent} is not writable; choose another --out")


def _token() -> str:
    return f"{os.getpid()}-{os.urandom(4).hex()}"  # secrets.token_hex(4), without importing secrets/hmac


def make_dir(path: Path) -> Path:
    """mkdir with the user's umask (tempfile.mkdtemp would make it 0700)."""
    os.mkdir(path, 0o777)
    return path


@contextlib.contextmanager
def atomic_dir(out: Path, overwrite: bool = False):
    """Yield a new sibling folder of `out`; when the block completes it replaces `out`
    (the previous output is removed only then); on error it vanishes with any parent
    folders it made."""
    check_out_dir(out, overwrite)
    res, shown = resolve_out(out)
    parent = res.parent
    made = []
    p = parent
    while not p.exists():
        made.append(p)
        p = p.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        tmp = make_dir(parent / f".{res.name}.tmp-{_token()}")
    except OSError as e:  # a folder that passed the checks but the system will not write (/proc, quota)
        remove_empty(made)
        raise InputError("--out", f"{shown} cannot be written ({e.strerror or type(e).__name__})") from None
    except BaseException:
        remove_empty(made)
        raise
    try:
        yield tmp
        swap_in(tmp, res, overwrite)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        remove_empty(made)
        raise


def swap_in(new: Path, out: Path, overwrite: bool) -> None:
    """Move the complete folder `new` to `out`, replacing a previous rheobatch output."""
    out = Path(out)
    if out.exists():
        check_out_dir(out, overwrite)  # again: it may have changed while the run ran
        trash = out.with_name(f".{out.name}.old-{_token()}")
        os.replace(out, trash)
        try:
            os.replace(new, out)
        except BaseException:
            os.replace(trash, out)
            raise
        shutil.rmtree(trash, ignore_errors=True)
    else:
        os.replace(new, out)


def remove_empty(folders):
    """Remove the folders given, innermost first, where they are empty."""
    for f in folders:  # innermost first
        with contextlib.suppress(OSError):
            f.rmdir()


def _temp_file(path: Path) -> Path:
    """A new empty file beside `path`, created with the user's umask (mkstemp makes 0600)."""
    tmp = path.with_name(f".{path.name}.{_token()}.tmp")
    try:
        os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
    except OSError as e:
        raise InputError("--out", f"{path} cannot be written ({e.strerror or type(e).__name__})") from None
    return tmp


def column_units(columns, units: dict) -> dict:
    """{column: SI unit} of a result table: parameter columns (NAME, NAME_hat, NAME_se) take the
    parameter's unit from `units`; relative errors err_* are fractions ("-"); the rest by
    their suffix ([s], [N], [m]) or "-"."""
    out = {}
    for c in columns:
        base = c[4:] if c.startswith("fit_") else c
        for suffix in ("_hat", "_se"):
            if base.endswith(suffix):
                base = base[: -len(suffix)]
        if c.startswith(("err_", "fit_err_")):
            out[c] = "-"
        elif base in units:
            out[c] = units[base]
        elif c.endswith("_s"):
            out[c] = "s"
        elif c.endswith("_N"):
            out[c] = "N"
        elif c.endswith("_m"):
            out[c] = "m"
    return out


def write_parquet_atomic(df: pd.DataFrame | pa.Table, path: Path, kind: str | None = None,
                         units: dict | None = None) -> None:
    """Write a DataFrame (without its index) or a pyarrow Table beside, then rename; `kind` adds
    the rheobatch signature to the file's metadata, `units` ({column: unit}) a "units" entry."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    path = Path(path)
    tmp = _temp_file(path)
    try:
        table = df if isinstance(df, pa.Table) else pa.Table.from_pandas(df, preserve_index=False)
        if kind is not None or units:
            meta = dict(table.schema.metadata or {})
            if kind is not None:
                meta[SIGNATURE.encode()] = json.dumps(signature(kind)).encode()
            if units:
                meta[b"units"] = json.dumps(units, sort_keys=True).encode()
            table = table.replace_schema_metadata(meta)
        pq.write_table(table, tmp)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_json_atomic(obj, path: Path) -> None:
    path = Path(path)
    tmp = _temp_file(path)
    try:
        tmp.write_text(json.dumps(obj, indent=2, sort_keys=True, default=str))
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_marker(folder: Path, kind: str, **info) -> None:
    """rheobatch.json: the signature of a folder without a run.json or spec.json."""
    write_json_atomic({SIGNATURE: signature(kind), **info}, Path(folder) / "rheobatch.json")


def _pad3(a: np.ndarray) -> np.ndarray:
    if a.shape[-1] == 3:
        return a
    pad = np.zeros(a.shape[:-1] + (1,))
    return np.concatenate([a, pad], axis=-1)


def _ids(node_ids, n):
    return np.arange(n, dtype=np.int64) if node_ids is None else np.asarray(node_ids, np.int64)


# The simulate tables are built as {column: 1-D numpy array}; the *_frame functions give them
# as DataFrames, write_simulation writes them through pyarrow alone (arrow_table).
def forces_columns(result, node_ids=None) -> dict:
    """t [s], node (the mesh file's numbers), fx, fy, fz [N]: the support's reaction on the body
    (for the default bottom support and top plate, fy > 0 in compression)."""
    nt, nb = result.forces.shape[:2]
    f = _pad3(result.forces)
    ids = _ids(node_ids, int(np.max(result.bottom_nodes)) + 1)[result.bottom_nodes]
    return {"t": np.repeat(result.times, nb), "node": np.tile(ids, nt).astype(np.int64),
            "fx": f[:, :, 0].ravel(), "fy": f[:, :, 1].ravel(), "fz": f[:, :, 2].ravel()}


def nodes_columns(coords: np.ndarray, u_final: np.ndarray, node_ids=None) -> dict:
    """node, x, y, z [m] initial coordinates; ux, uy, uz [m] final displacements."""
    x = _pad3(coords)
    u = _pad3(u_final)
    return {"node": _ids(node_ids, len(x)), "x": x[:, 0], "y": x[:, 1], "z": x[:, 2],
            "ux": u[:, 0], "uy": u[:, 1], "uz": u[:, 2]}


def displacements_columns(result, node_ids=None) -> dict:
    """t [s], node, ux, uy, uz [m] at every output time."""
    d = _pad3(result.displacements)
    nt, nn = d.shape[:2]
    return {"t": np.repeat(result.times, nn), "node": np.tile(_ids(node_ids, nn), nt).astype(np.int64),
            "ux": d[:, :, 0].ravel(), "uy": d[:, :, 1].ravel(), "uz": d[:, :, 2].ravel()}


def forces_frame(result, node_ids=None) -> pd.DataFrame:
    import pandas as pd
    return pd.DataFrame(forces_columns(result, node_ids))


def nodes_frame(coords: np.ndarray, u_final: np.ndarray, node_ids=None) -> pd.DataFrame:
    import pandas as pd
    return pd.DataFrame(nodes_columns(coords, u_final, node_ids))


def displacements_frame(result, node_ids=None) -> pd.DataFrame:
    import pandas as pd
    return pd.DataFrame(displacements_columns(result, node_ids))


def _arrow_array(values: np.ndarray) -> pa.Array:
    """A pyarrow array of a 1-D numeric numpy array (no nulls), made from its buffer.
    pa.array(ndarray) would do the same but imports pandas (it checks for pandas types)."""
    import pyarrow as pa
    a = np.asarray(values)
    if a.ndim != 1 or a.dtype.kind not in "iuf":
        return pa.array(a)  # not met by the simulate tables
    a = np.ascontiguousarray(a, dtype=a.dtype.newbyteorder("="))
    return pa.Array.from_buffers(pa.from_numpy_dtype(a.dtype), len(a), [None, pa.py_buffer(a)])


def arrow_table(columns: dict) -> pa.Table:
    """{name: 1-D numpy array} -> pyarrow Table with the same column order and dtypes as
    pandas.DataFrame(columns) written with to_parquet(index=False) (without the pandas
    metadata), built without importing pandas."""
    import pyarrow as pa
    return pa.Table.from_arrays([_arrow_array(v) for v in columns.values()], names=list(columns))


def write_simulation(folder: Path, scene, result) -> None:
    import pyarrow.parquet as pq
    folder = Path(folder)
    ids = scene.mesh.node_ids
    # dictionary pages only for the repeating key columns: on the float columns they cost more
    # than half the write and do not shrink the file
    keys = dict(use_dictionary=["t", "node"])
    pq.write_table(arrow_table(forces_columns(result, ids)), folder / "forces.parquet", **keys)
    pq.write_table(arrow_table(nodes_columns(scene.mesh.coords, result.u_final, ids)), folder / "nodes.parquet", **keys)
    if result.displacements is not None:
        pq.write_table(arrow_table(displacements_columns(result, ids)), folder / "displacements.parquet", **keys)
    meta = {SIGNATURE: signature("simulation"), "scene": scene.to_dict(), **result.meta(), "versions": versions()}
    (folder / "run.json").write_text(json.dumps(meta, indent=2, sort_keys=True))


# ------------------------------------------------------------------ readers
@dataclass
class Observations:
    """What the estimator needs: bottom normal forces, final displacements, the mesh, t_p and t_k."""

    times: np.ndarray  # (nt,) [s]
    nodes: np.ndarray  # (nb,) bottom node ids
    fy: np.ndarray  # (nt, nb) [N]
    u_final: np.ndarray  # (n_nodes, dim) [m]
    scene: object  # rheobatch.scene.Scene (mesh, protocol, and the truth if simulated)
    truth: dict | None = None  # E, c1, c2, gamma when known


def read_table(path: Path, columns: tuple, name: str) -> pd.DataFrame:
    import pandas as pd
    path = Path(path)
    if not path.exists():
        raise InputError(name, f"{path} not found")
    try:
        if path.suffix.lower() == ".csv":
            df = pd.read_csv(path)
        else:
            df = pd.read_parquet(path)
    except pd.errors.EmptyDataError:
        raise InputError(name, f"{path.name} is empty (no header, no rows)") from None
    except Exception as e:  # pyarrow/pandas raise many types for a damaged file
        raise InputError(name, f"cannot read {path.name} ({type(e).__name__}: {str(e).splitlines()[0][:120]})") from None
    missing = [c for c in columns if c not in df.columns]
    if missing:
        found = [str(c) for c in df.columns]
        hint = ""
        if len(found) == 1 and any(sep in found[0] for sep in (";", "\t")):
            hint = "; the file seems separated by ';' or tabs: rheobatch reads comma-separated files with '.' decimals"
        shown = ", ".join(found[:8]) + (", ..." if len(found) > 8 else "")
        raise InputError(name, f"missing column(s) {', '.join(missing)} (need {', '.join(columns)}; found: "
                         f"{shown}){hint}")
    if len(df) == 0:
        raise InputError(name, f"{path.name} has a header but no rows")
    for c in columns:
        if not pd.api.types.is_numeric_dtype(df[c]):
            raise InputError(f"{name}:{c}", "must be numeric")
        if df[c].isna().any():
            n = int(df[c].isna().sum())
            raise InputError(f"{name}:{c}", f"contains {n} NaN value(s); remove or fill them")
        if not np.all(np.isfinite(df[c].to_numpy(float))):
            raise InputError(f"{name}:{c}", "contains infinite values")
    return df


def _find(folder: Path, stem: str) -> Path:
    for ext in (".parquet", ".csv"):
        p = folder / f"{stem}{ext}"
        if p.exists():
            return p
    raise InputError(stem, f"no {stem}.csv or {stem}.parquet in {folder}")


def _integer_ids(df: pd.DataFrame, name: str) -> np.ndarray:
    v = df["node"].to_numpy(float)
    if np.any(v != np.round(v)) or np.any(v < 0):
        raise InputError(f"{name}:node", "must hold node numbers (integers >= 0)")
    return v.astype(np.int64)


def normal_column(scene) -> str:
    """The forces table's column along the push axis (the support's reaction component)."""
    return f"f{'xyz'[scene.boundary.axis]}"


def to_index(ids: np.ndarray, mesh, name: str, strict: bool = True) -> np.ndarray:
    """Node numbers of the mesh file (mesh.node_ids) -> mesh node indices.  Unknown numbers are
    an error naming the first (strict) or map to -1."""
    ref = mesh.node_ids
    if np.array_equal(ref, np.arange(mesh.n_nodes)):
        out = np.asarray(ids, np.int64).copy()
        bad = (out < 0) | (out >= mesh.n_nodes)
    else:
        order = np.argsort(ref)
        pos = np.clip(np.searchsorted(ref[order], ids), 0, len(ref) - 1)
        out = order[pos]
        bad = ref[out] != ids
    if bad.any():
        if strict:
            raise InputError(name, f"node {int(np.asarray(ids)[np.flatnonzero(bad)[0]])} is not a node of the mesh "
                             "(nodes are numbered as in the mesh file)")
        out = np.where(bad, -1, out)
    return out


def forces_matrix(df: pd.DataFrame, name: str = "forces", column: str = "fy"):
    """Long forces table -> (times, nodes, f (nt, nb)) of one force column.  Rows may come in any
    order; each node needs one force at each time."""
    node = _integer_ids(df, name)
    t = df["t"].to_numpy(float)
    order = np.lexsort((t, node))
    node, t, fy = node[order], t[order], df[column].to_numpy(float)[order]
    dup = np.flatnonzero((np.diff(node) == 0) & (np.diff(t) == 0))
    if len(dup):
        i = dup[0]
        raise InputError(f"{name}:t", f"has duplicated times for a node (node {node[i]} at t = {t[i]:g} s, "
                         f"{len(dup)} duplicate row(s))")
    nodes, start, count = np.unique(node, return_index=True, return_counts=True)
    times = np.unique(t)
    if np.any(count != len(times)):
        k = int(np.flatnonzero(count != len(times))[0])
        have = set(t[start[k]:start[k] + count[k]].tolist())
        gap = next(x for x in times if x not in have)
        raise InputError(f"{name}:t", f"every bottom node needs a force at every time (node {nodes[k]} has none at "
                         f"t = {gap:g} s)")
    return times, nodes, np.ascontiguousarray(fy.reshape(len(nodes), len(times)).T)


def read_observations(folder: Path, scene_path: Path | None = None) -> Observations:
    """Read a simulate output folder, or measured data with the same file names, and check
    them against the scene (rheobatch.identify.checks): node numbers and positions, bottom
    nodes, units of time and displacement, force sign.

    Measured data: forces.{parquet,csv} and nodes.{parquet,csv} with the columns
    above, plus the scene (mesh and protocol) as scene.toml in the folder or
    given with scene_path; a run.json (from simulate) serves as the scene too."""

    from . import scene as scn
    from .identify import checks

    folder = Path(folder)
    if not folder.is_dir():
        raise InputError("DIR", f"{folder} is not a folder")
    truth = None
    if scene_path is not None:
        sc = scn.load(scene_path)
    elif (folder / "run.json").exists():
        try:
            meta = json.loads((folder / "run.json").read_text())
            raw = meta["scene"]
        except (json.JSONDecodeError, KeyError, TypeError) as e:
            raise InputError("run.json", f"unreadable ({e})") from None
        sc = scn.from_dict(raw)
        m = raw["material"]
        if not m.get("layers") and not m.get("regions") and not m.get("branches"):
            truth = dict(E=m["E"], c1=m["c1"], c2=m["c2"], gamma=m["poisson"])
    elif (folder / "scene.toml").exists():
        sc = scn.load(folder / "scene.toml")
    else:
        raise InputError("--scene", f"no run.json or scene.toml in {folder}; give the mesh and protocol with --scene")
    mesh = sc.mesh
    fcol = normal_column(sc)
    fpath = _find(folder, "forces")
    _refuse_load_cell(fpath, _table_columns(fpath), fcol, "the closed-form estimator needs one force per support "
                      "node; fit one load cell with `rheobatch fit DIR --forces total`")
    fdf = read_table(fpath, ("t", "node", fcol), "forces")
    ndf = read_table(_find(folder, "nodes"), ("node", "ux", "uy", "uz"), "nodes")
    times, nodes, fy = forces_matrix(fdf, column=fcol)
    fy = -sc.boundary.direction * fy  # the normal force, > 0 in compression
    nodes = to_index(nodes, mesh, "forces:node")
    checks.check_force_nodes(nodes, mesh, sc.boundary.support)
    _, u = node_table(ndf, sc, full=True)
    return Observations(times=times, nodes=nodes, fy=fy, u_final=u, scene=sc, truth=truth)


def node_table(ndf, sc, full: bool):
    """(mesh node indices, sorted; final displacements (n, dim) [m]) of a nodes table, checked
    against the scene (rheobatch.identify.checks): every mesh node once (full) or any subset
    of them (a surface scan), positions in the mesh's numbering when x, y, z are given,
    displacements in metres, the support not moving."""
    import pandas as pd

    from .identify import checks
    mesh = sc.mesh
    raw_ids = _integer_ids(ndf, "nodes")
    ids = to_index(raw_ids, mesh, "nodes:node", strict=False)
    n_nodes = mesh.n_nodes
    span = "0.." + str(n_nodes - 1) if np.array_equal(mesh.node_ids, np.arange(n_nodes)) else "of the mesh file"
    if full and (len(ids) != n_nodes or not np.array_equal(np.sort(ids), np.arange(n_nodes))):
        missing = np.setdiff1d(np.arange(n_nodes), ids)
        what = (f"node {raw_ids[ids < 0][0]} is not in the mesh" if np.any(ids < 0) else
                f"node {mesh.node_ids[missing[0]]} is missing" if len(missing) else "some nodes are listed twice")
        raise InputError("nodes:node", f"must list every mesh node {span} once (got {len(ndf)} rows; {what})")
    if not full:
        if np.any(ids < 0):
            raise InputError("nodes:node", f"node {raw_ids[ids < 0][0]} is not in the mesh (nodes {span})")
        if len(np.unique(ids)) != len(ids):
            raise InputError("nodes:node", "lists a node twice")
    order = np.argsort(ids, kind="stable")
    ndf = ndf.iloc[order]
    ids = ids[order]
    xyz = None
    if {"x", "y", "z"} <= set(ndf.columns):
        cols = ndf[["x", "y", "z"]]
        if not (all(pd.api.types.is_numeric_dtype(cols[c]) for c in "xyz") and np.all(np.isfinite(cols.to_numpy(float)))):
            raise InputError("nodes:x", "x, y, z must be finite numbers [m] when given")
        xyz = cols.to_numpy(float)
    u = ndf[["ux", "uy", "uz"]].to_numpy(float)[:, : mesh.dim]
    if not np.all(np.isfinite(u)):
        raise InputError("nodes:ux", "ux, uy, uz must be finite numbers [m]")
    checks.check_nodes(mesh.node_ids[ids], xyz, u, mesh, sc.protocol.depth,
                       sc.boundary.support, rows=None if full else ids)
    return ids, u


# ------------------------------------------------------------------ model-updating data
def read_scene_of(folder: Path, scene_path: Path | None = None):
    """(scene, from simulate) of a data folder: --scene, run.json or scene.toml."""
    from . import scene as scn
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError("DIR", f"{folder} is not a folder")
    if scene_path is not None:
        return scn.load(scene_path), False
    if (folder / "run.json").exists():
        try:
            raw = json.loads((folder / "run.json").read_text())["scene"]
        except (json.JSONDecodeError, KeyError, TypeError) as e:
            raise InputError("run.json", f"unreadable ({e})") from None
        return scn.from_dict(raw), True
    if (folder / "scene.toml").exists():
        return scn.load(folder / "scene.toml"), False
    raise InputError("--scene", f"no run.json or scene.toml in {folder}; give the mesh and protocol with --scene")


def read_fit_data(folder: Path, scene_path: Path | None = None, forces: str = "nodes", displacements: str = "final"):
    """(scene, updating.Data, truth) for model updating.

    forces.{csv,parquet}: t [s], node, f<push axis> [N] per support node (the reaction, as
    simulate writes it), or t, F [N]: one load-cell series (compression > 0), for --forces total.
    nodes.{csv,parquet}: node, ux, uy, uz [m] final displacements: every node (final) or any
    subset, such as the surface a scanner sees (surface).  tracks.{csv,parquet} (optional):
    t, node, ux, uy, uz [m] histories of tracked nodes."""
    from .models.parameters import layout, values
    from .updating import Data
    folder = Path(folder)
    sc, simulated = read_scene_of(folder, scene_path)
    mesh = sc.mesh
    times = f = nodes = None
    if forces != "none":
        path = _find(folder, "forces")
        cols = _table_columns(path)
        if forces == "nodes":
            _refuse_load_cell(path, cols, normal_column(sc), "fit it with --forces total")
        if forces == "total" and "node" not in cols and not {"t", "F"} <= set(cols):
            raise InputError("forces", f"missing column(s) {', '.join(c for c in ('t', 'F') if c not in cols)} "
                             f"(need t, F for one load cell, or t, node, {normal_column(sc)} per support node)")
        if forces == "total" and "F" in cols and "node" not in cols:
            df = read_table(path, ("t", "F"), "forces")
            df = df.sort_values("t")
            t = df["t"].to_numpy(float)
            if np.any(np.diff(t) <= 0):
                raise InputError("forces:t", "has duplicated times")
            times, f = t, df["F"].to_numpy(float)[:, None]
        else:
            col = normal_column(sc)
            df = read_table(path, ("t", "node", col), "forces")
            times, ids, fy = forces_matrix(df, column=col)
            nodes = to_index(ids, mesh, "forces:node")
            from .identify import checks
            checks.check_force_nodes(nodes, mesh, sc.boundary.support)
            f = -sc.boundary.direction * fy
            if forces == "total":
                f = f.sum(axis=1, keepdims=True)
    if times is not None:
        _check_fit_forces(times, f, sc)
    u = disp_nodes = None
    if displacements != "none":
        try:
            npath = _find(folder, "nodes")
        except InputError as e:
            raise InputError("nodes", f"{e.message}; without displacements, fit with --displacements none") from None
        ndf = read_table(npath, ("node", "ux", "uy", "uz"), "nodes")
        if displacements == "final" and len(ndf) < mesh.n_nodes and len(np.unique(ndf["node"])) == len(ndf):
            raise InputError("nodes:node", f"--displacements final needs every mesh node ({mesh.n_nodes}; got "
                             f"{len(ndf)}); use --displacements surface for a partial scan")
        disp_nodes, u = node_table(ndf, sc, full=displacements == "final")
    track = {}
    tpath = next((folder / f"tracks{e}" for e in (".parquet", ".csv") if (folder / f"tracks{e}").exists()), None)
    if tpath is not None:
        tdf = read_table(tpath, ("t", "node", "ux", "uy", "uz"), "tracks")
        tid = to_index(_integer_ids(tdf, "tracks"), mesh, "tracks:node")
        tt = tdf["t"].to_numpy(float)
        tn = np.unique(tid)
        tts = np.unique(tt)
        if len(tdf) != len(tn) * len(tts):
            raise InputError("tracks:t", "every tracked node needs a displacement at every time")
        order = np.lexsort((tid, tt))
        U = tdf[["ux", "uy", "uz"]].to_numpy(float)[order].reshape(len(tts), len(tn), 3)[:, :, : mesh.dim]
        track = dict(track_times=tts, track_nodes=tn, track_u=U)
    truth = None
    if simulated:
        truth = values(sc.material, layout(sc.material, sc.regions))
    data = Data(times=times, forces=f, nodes=nodes, u_final=u, disp_nodes=disp_nodes,
                full_u=displacements == "final", truth=truth, **track)
    return sc, data, truth


def _check_fit_forces(times, f, sc) -> None:
    """The same checks of a force record as the closed-form estimator's (units, sign, clock),
    where the record covers push and keep; else the ones any record must pass."""
    from .identify import checks
    pr = sc.protocol
    checks.check_not_minutes(np.asarray(times, float), pr.t_push)
    if pr.t_keep > 0 and len(times) and times[0] < pr.t_push < times[-1]:
        checks.check_forces(times, f, pr.t_push, pr.t_keep)
        return
    if not np.all(np.isfinite(f)):
        raise InputError("forces:fy", "contains NaN or infinite values")
    if not np.any(f):
        raise InputError("forces:fy", "all zero; there is nothing to fit")


def _refuse_load_cell(path: Path, cols: list, col: str, advice: str) -> None:
    """A t, F table (its columns `cols`) given where per-node forces are needed: say what it
    is, not which columns it lacks."""
    if "node" not in cols and "F" in cols:
        raise InputError("forces", f"{path.name} holds one load-cell series (t, F); {advice} "
                         f"(per-node forces are t, node, {col})")


def _table_columns(path: Path) -> list:
    try:
        if path.suffix.lower() == ".csv":
            import pandas as pd
            return list(pd.read_csv(path, nrows=0).columns)
        import pyarrow.parquet as pq
        return list(pq.read_schema(path).names)
    except Exception:  # an unreadable file is reported by read_table with its reason
        return []
