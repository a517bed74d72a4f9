"""Readers of simulated or measured data: forces, nodes and tracks tables (CSV or Parquet)
checked against the scene, into rheobatch.data.Measurements, for the closed-form estimator
(read_observations) and for model updating (read_fit_data)."""
from __future__ import annotations

import re
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..data import Measurements, scene_of
from ..errors import InputError

if TYPE_CHECKING:
    import pandas as pd

# the old names: the estimator's Observations is the one measurements type, and the scene
# finder is rheobatch.data.scene_of
Observations = Measurements
read_scene_of = scene_of


def read_table(path: Path, columns: tuple, name: str, nan_ok: tuple = ()) -> pd.DataFrame:
    import pandas as pd
    path = Path(path)
    if not path.exists():
        raise InputError(name, f"{path} not found")
    csv = path.suffix.lower() == ".csv"
    if csv:
        _check_csv_fields(path, name)
    try:
        if csv:
            df = pd.read_csv(path)
        else:
            df = pd.read_parquet(path)
    except pd.errors.EmptyDataError:
        raise InputError(name, f"{path.name} is empty (no header, no rows)") from None
    except Exception as e:  # pyarrow/pandas raise many types for a damaged file
        why = f"{type(e).__name__}: {str(e).splitlines()[0][:120]}"
        raise InputError(name, f"cannot read {path.name} ({why})") from None
    missing = [c for c in columns if c not in df.columns]
    if missing:
        found = [str(c) for c in df.columns]
        hint = _separator_hint(found)
        shown = ", ".join(found[:8]) + (", ..." if len(found) > 8 else "")
        raise InputError(name, f"missing column(s) {', '.join(missing)} (need {', '.join(columns)}; found: "
                         f"{shown}){hint}")
    if len(df) == 0:
        raise InputError(name, f"{path.name} has a header but no rows")
    for c in columns:
        if pd.api.types.is_bool_dtype(df[c]):  # pandas counts true/false as numbers
            raise InputError(f"{name}:{c}", "must be numeric (got true/false values)")
        if not pd.api.types.is_numeric_dtype(df[c]):
            bad = next((str(v) for v in df[c] if not _is_number(v)), "")
            hint = f" (found {bad!r}" + ("; decimal commas? rheobatch reads '.' decimals)" if _DECIMAL_COMMA.fullmatch(
                bad.strip()) else ")") if bad else ""
            raise InputError(f"{name}:{c}", f"must be numeric{hint}")
        if df[c].isna().any() and c not in nan_ok:
            n = int(df[c].isna().sum())
            raise InputError(f"{name}:{c}", f"contains {n} NaN value(s); remove or fill them")
        if np.any(np.isinf(df[c].to_numpy(float))):
            raise InputError(f"{name}:{c}", "contains infinite values")
    return df


_DECIMAL_COMMA = re.compile(r"[-+]?\d+,\d+([eE][-+]?\d+)?")


def _separator_hint(found: list) -> str:
    if len(found) == 1 and any(sep in found[0] for sep in (";", "\t")):
        return "; the file seems separated by ';' or tabs: rheobatch reads comma-separated files with '.' decimals"
    return ""


def _is_number(v) -> bool:
    try:
        float(v)
        return True
    except (TypeError, ValueError):
        return False


def _check_csv_fields(path: Path, name: str) -> None:
    """A comma-separated file written with decimal commas has more fields per row than its
    header: name that instead of whatever pandas makes of it."""
    try:
        with open(path, encoding="utf-8", errors="replace") as fh:
            lines = [ln.rstrip("\r\n") for _, ln in zip(range(6), fh)]
    except OSError:
        return  # read_table reports it
    if len(lines) < 2 or ";" in lines[0] or "\t" in lines[0]:
        return
    import csv
    rows = list(csv.reader(lines))
    k = len(rows[0])
    for i, (ln, row) in enumerate(zip(lines[1:], rows[1:]), 2):
        if len(row) > k:
            raise InputError(name, f"{path.name}: line {i} has {len(row)} fields but the header {k} ({ln[:40]!r}): "
                             "decimal commas? rheobatch reads comma-separated files with '.' decimals")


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


def read_observations(folder: Path, scene_path: Path | None = None) -> Measurements:
    """Read a simulate output folder, or measured data with the same file names, and check
    them against the scene (rheobatch.identify.checks): node numbers and positions, bottom
    nodes, units of time and displacement, force sign.

    Measured data: forces.{parquet,csv} and nodes.{parquet,csv} with the columns
    above, plus the scene (mesh and protocol) as scene.toml in the folder or
    given with scene_path; a run.json (from simulate) serves as the scene too."""

    from ..data import truth_of
    from ..identify import checks

    sc, simulated = scene_of(folder, scene_path)
    truth = None
    if simulated:
        # the closed form's truth: a one-branch three-element body (E, c1, c2, gamma)
        t = truth_of(sc)
        truth = t if set(t) == {"E", "c1", "c2", "gamma"} else None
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
    return Measurements(times=times, forces=fy, nodes=nodes, u_final=u, scene=sc, truth=truth)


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
        numeric = all(pd.api.types.is_numeric_dtype(cols[c]) for c in "xyz")
        if not (numeric and np.all(np.isfinite(cols.to_numpy(float)))):
            raise InputError("nodes:x", "x, y, z must be finite numbers [m] when given")
        xyz = cols.to_numpy(float)
    u = ndf[["ux", "uy", "uz"]].to_numpy(float)[:, : mesh.dim]
    if not np.all(np.isfinite(u)):
        raise InputError("nodes:ux", "ux, uy, uz must be finite numbers [m]")
    checks.check_nodes(mesh.node_ids[ids], xyz, u, mesh, sc.protocol.depth,
                       sc.boundary.support, rows=None if full else ids)
    return ids, u


# ------------------------------------------------------------------ model-updating data
def read_fit_data(folder: Path, scene_path: Path | None = None, forces: str = "nodes", displacements: str = "final"):
    """(scene, Measurements, truth) for model updating.

    forces.{csv,parquet}: t [s], node, f<push axis> [N] per support node (the reaction, as
    simulate writes it), or t, F [N]: one load-cell series (compression > 0, rows in time
    order), for --forces total.  nodes.{csv,parquet}: node, ux, uy, uz [m] final
    displacements: every node (final) or any subset, such as the surface a scanner sees
    (surface).  tracks.{csv,parquet} (optional): t, node and any of ux, uy, uz [m]: histories
    of tracked nodes (one camera sees two components); an empty cell or a missing row is a
    sample the tracker lost."""
    from ..data import truth_of
    folder = Path(folder)
    sc, simulated = scene_of(folder, scene_path)
    mesh = sc.mesh
    times = f = nodes = None
    fcol = normal_column(sc)
    if forces != "none":
        path = _find(folder, "forces")
        cols = _table_columns(path)
        if forces == "nodes":
            _refuse_load_cell(path, cols, fcol, "fit it with --forces total")
        if forces == "total" and "node" not in cols and not {"t", "F"} <= set(cols):
            raise InputError("forces", f"missing column(s) {', '.join(c for c in ('t', 'F') if c not in cols)} "
                             f"(need t, F for one load cell, or t, node, {fcol} per support node)"
                             f"{_separator_hint([str(c) for c in cols])}")
        if forces == "total" and "F" in cols and "node" not in cols:
            df = read_table(path, ("t", "F"), "forces")
            times, f = _load_cell_series(df["t"].to_numpy(float), df["F"].to_numpy(float))
            fcol = "F"
        else:
            df = read_table(path, ("t", "node", fcol), "forces")
            times, ids, fy = forces_matrix(df, column=fcol)
            nodes = to_index(ids, mesh, "forces:node")
            from ..identify import checks
            checks.check_force_nodes(nodes, mesh, sc.boundary.support)
            f = -sc.boundary.direction * fy
            if forces == "total":
                f = f.sum(axis=1, keepdims=True)
    if times is not None:
        _check_fit_forces(times, f, sc, fcol)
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
        track = read_tracks(tpath, sc)
    truth = truth_of(sc) if simulated else None
    data = Measurements(times=times, forces=f, nodes=nodes, u_final=u, disp_nodes=disp_nodes,
                        full_u=displacements == "final", truth=truth, scene=sc, **track)
    return sc, data, truth


def _load_cell_series(t: np.ndarray, F: np.ndarray):
    """(times, forces (nt, 1)) of a load-cell table, its rows in time order: a time column
    that goes back or below zero is named as such (t and F swapped is the usual cause)."""
    if np.any(t < 0):
        k = int(np.flatnonzero(t < 0)[0])
        raise InputError("forces:t", f"holds negative times ({t[k]:g} s in row {k + 1}); times are seconds from the "
                         "start of the push (are the t and F columns swapped?)")
    back = np.flatnonzero(np.diff(t) < 0)
    if len(back):
        k = int(back[0]) + 1
        raise InputError("forces:t", f"is not increasing (row {k + 1}: {t[k]:g} s after {t[k - 1]:g} s): a load cell's "
                         "rows are samples in time order (are the t and F columns swapped?)")
    if np.any(np.diff(t) == 0):
        raise InputError("forces:t", "has duplicated times")
    return t, F[:, None]


def read_tracks(path: Path, sc) -> dict:
    """{track_times, track_nodes, track_u (n_t, n_track, dim) [m]} of a tracks table: t, node
    and any of ux, uy, uz; a component not given, an empty cell and a missing (t, node) row
    are NaN (not measured).  Checked as the nodes table is: node numbers of the mesh,
    metres (no more than 3 x the push depth)."""
    from ..identify import checks
    mesh = sc.mesh
    cols = _table_columns(path)
    comps = [c for c in ("ux", "uy", "uz")[: mesh.dim] if c in cols]
    if not comps:
        want = ", ".join(("ux", "uy", "uz")[: mesh.dim])
        raise InputError("tracks", f"{path.name} needs at least one of the columns {want} (found: "
                         f"{', '.join(map(str, cols[:8]))})")
    tdf = read_table(path, ("t", "node", *comps), "tracks", nan_ok=tuple(comps))
    tid = to_index(_integer_ids(tdf, "tracks"), mesh, "tracks:node")
    tt = tdf["t"].to_numpy(float)
    if np.any(tt < 0):
        raise InputError("tracks:t", f"holds negative times ({tt[tt < 0][0]:g} s); times are seconds from the start of "
                         "the push")
    tn, ni = np.unique(tid, return_inverse=True)
    tts, ti = np.unique(tt, return_inverse=True)
    if len(np.unique(ti * len(tn) + ni)) != len(tdf):
        raise InputError("tracks:t", "lists a tracked node twice at one time")
    U = np.full((len(tts), len(tn), mesh.dim), np.nan)
    for c in comps:
        U[ti, ni, "xyz".index(c[1])] = tdf[c].to_numpy(float)
    if not np.isfinite(U).any():
        raise InputError("tracks", f"{path.name} holds no measured sample (every {', '.join(comps)} is empty)")
    big = float(np.nanmax(np.abs(U)))
    if big > checks.DISP_OVER_DEPTH * sc.protocol.depth:
        k = np.unravel_index(int(np.nanargmax(np.abs(U))), U.shape)
        raise InputError(f"tracks:u{'xyz'[k[2]]}", f"the largest tracked displacement is {big:g} m (node "
                         f"{int(mesh.node_ids[tn[k[1]]])} at t = {tts[k[0]]:g} s), more than "
                         f"{checks.DISP_OVER_DEPTH:g} x the push depth {sc.protocol.depth:g} m; displacements must be "
                         "in metres")
    return dict(track_times=tts, track_nodes=tn, track_u=U)


def _check_fit_forces(times, f, sc, column: str = "fy") -> None:
    """The same checks of a force record as the closed-form estimator's (units, sign, clock),
    where the record covers push and keep; else the ones any record must pass (column: the
    file's force column, which the messages name)."""
    from ..identify import checks
    pr = sc.protocol
    checks.check_not_minutes(np.asarray(times, float), pr.t_push)
    if pr.t_keep > 0 and len(times) and times[0] < pr.t_push < times[-1]:
        checks.check_forces(times, f, pr.t_push, pr.t_keep, column)
        return
    if not np.all(np.isfinite(f)):
        raise InputError(f"forces:{column}", "contains NaN or infinite values")
    if not np.any(f):
        raise InputError(f"forces:{column}", "all zero; there is nothing to fit")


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
