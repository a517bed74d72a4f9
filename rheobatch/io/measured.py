"""Readers of simulated or measured data: forces, nodes and tracks tables (CSV or Parquet)
checked against the scene, for the closed-form estimator (Observations) and for model
updating (read_fit_data)."""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..errors import InputError

if TYPE_CHECKING:
    import pandas as pd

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
        if pd.api.types.is_bool_dtype(df[c]):  # pandas counts true/false as numbers
            raise InputError(f"{name}:{c}", "must be numeric (got true/false values)")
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

    from .. import scene as scn
    from ..identify import checks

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

    from ..identify import checks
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
    from .. import scene as scn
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
    from ..models.parameters import layout, values
    from ..updating import Data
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
            from ..identify import checks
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
    from ..identify import checks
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
