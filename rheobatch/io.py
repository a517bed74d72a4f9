"""Parquet/JSON outputs, atomic writes, and readers for simulated or measured data.

Simulate output folder (SI units; 2D runs write the same columns with z = uz = fz = 0):
  forces.parquet         t [s], node, fx, fy, fz [N]   support reaction on the body at each
                         bottom node (fy > 0 when the body presses down on the support)
  nodes.parquet          node, x, y, z [m] initial coordinates; ux, uy, uz [m] at the end
  displacements.parquet  t [s], node, ux, uy, uz [m]
  run.json               resolved scene, effects simulated, integrator, dt, steps, wall time, versions
"""
from __future__ import annotations

import contextlib
import json
import os
import platform
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from .errors import InputError

FORCE_COLUMNS = ("t", "node", "fx", "fy", "fz")
NODE_COLUMNS = ("node", "x", "y", "z", "ux", "uy", "uz")
DISP_COLUMNS = ("t", "node", "ux", "uy", "uz")


def versions() -> dict:
    import numba
    import pyarrow
    import scipy

    from . import __version__
    return dict(rheobatch=__version__, python=platform.python_version(), numpy=np.__version__,
                scipy=scipy.__version__, numba=numba.__version__, pandas=pd.__version__,
                pyarrow=pyarrow.__version__)


def check_out_dir(out: Path, overwrite: bool) -> None:
    """Refuse an existing output folder unless overwrite, and a place that cannot hold one.

    Missing parent folders are fine (they are made when the results are written, so a
    failed run leaves nothing behind); the nearest existing ancestor must be a writable folder."""
    out = Path(out)
    if out.exists() and not overwrite:
        raise InputError("--out", f"{out} exists; choose a new folder or pass --overwrite")
    anc = out.resolve().parent
    while not anc.exists():
        anc = anc.parent
    if not anc.is_dir():
        raise InputError("--out", f"{anc} is a file, not a folder")
    if not os.access(anc, os.W_OK):
        raise InputError("--out", f"folder {anc} is not writable")


@contextlib.contextmanager
def atomic_dir(out: Path, overwrite: bool = False):
    """Yield a temporary sibling folder; on success it replaces `out`, on error it vanishes."""
    out = Path(out)
    check_out_dir(out, overwrite)
    parent = out.resolve().parent
    made = []
    p = parent
    while not p.exists():
        made.append(p)
        p = p.parent
    parent.mkdir(parents=True, exist_ok=True)
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=parent))
    except BaseException:
        _remove_empty(made)
        raise
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        _remove_empty(made)
        raise
    if out.exists():
        trash = out.with_name(f".{out.name}.old-{os.getpid()}")
        os.replace(out, trash)
        os.replace(tmp, out)
        shutil.rmtree(trash, ignore_errors=True)
    else:
        os.replace(tmp, out)


def _remove_empty(folders):
    for f in folders:  # innermost first
        with contextlib.suppress(OSError):
            f.rmdir()


def write_parquet_atomic(df: pd.DataFrame, path: Path) -> None:
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        df.to_parquet(tmp, index=False)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def _pad3(a: np.ndarray) -> np.ndarray:
    if a.shape[-1] == 3:
        return a
    pad = np.zeros(a.shape[:-1] + (1,))
    return np.concatenate([a, pad], axis=-1)


def forces_frame(result) -> pd.DataFrame:
    nt, nb = result.forces.shape[:2]
    f = _pad3(result.forces)
    return pd.DataFrame({
        "t": np.repeat(result.times, nb), "node": np.tile(result.bottom_nodes, nt).astype(np.int64),
        "fx": f[:, :, 0].ravel(), "fy": f[:, :, 1].ravel(), "fz": f[:, :, 2].ravel()})


def nodes_frame(coords: np.ndarray, u_final: np.ndarray) -> pd.DataFrame:
    x = _pad3(coords)
    u = _pad3(u_final)
    return pd.DataFrame({"node": np.arange(len(x), dtype=np.int64), "x": x[:, 0], "y": x[:, 1], "z": x[:, 2],
                         "ux": u[:, 0], "uy": u[:, 1], "uz": u[:, 2]})


def displacements_frame(result) -> pd.DataFrame:
    d = _pad3(result.displacements)
    nt, nn = d.shape[:2]
    return pd.DataFrame({"t": np.repeat(result.times, nn), "node": np.tile(np.arange(nn), nt).astype(np.int64),
                         "ux": d[:, :, 0].ravel(), "uy": d[:, :, 1].ravel(), "uz": d[:, :, 2].ravel()})


def write_simulation(folder: Path, scene, result) -> None:
    folder = Path(folder)
    forces_frame(result).to_parquet(folder / "forces.parquet", index=False)
    nodes_frame(scene.mesh.coords, result.u_final).to_parquet(folder / "nodes.parquet", index=False)
    if result.displacements is not None:
        displacements_frame(result).to_parquet(folder / "displacements.parquet", index=False)
    meta = dict(scene=scene.to_dict(), **result.meta(), versions=versions())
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
    path = Path(path)
    if not path.exists():
        raise InputError(name, f"{path} not found")
    try:
        if path.suffix.lower() == ".csv":
            df = pd.read_csv(path)
        else:
            df = pd.read_parquet(path)
    except Exception as e:  # pyarrow/pandas raise many types for a damaged file
        raise InputError(name, f"cannot read {path.name} ({type(e).__name__}: {str(e).splitlines()[0][:120]})") from None
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise InputError(name, f"missing column(s) {', '.join(missing)} (need {', '.join(columns)})")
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
    return folder / f"{stem}.parquet"


def forces_matrix(df: pd.DataFrame, name: str = "forces"):
    """Long forces table -> (times, nodes, fy (nt, nb)); checks the time axis."""
    nodes = np.unique(df["node"].to_numpy(np.int64))
    piv = df.pivot_table(index="t", columns="node", values="fy", aggfunc="count")
    if (piv.to_numpy() > 1).any():
        raise InputError(f"{name}:t", "has duplicated times for a node")
    if piv.isna().to_numpy().any():
        raise InputError(f"{name}:t", "every bottom node needs a force at every time")
    per_node = df.groupby("node", sort=True)["t"]
    for _, t in per_node:
        tv = t.to_numpy(float)
        if np.any(np.diff(tv) <= 0):
            if np.any(np.diff(tv) == 0):
                raise InputError(f"{name}:t", "has duplicated times for a node")
            raise InputError(f"{name}:t", "must increase within each node (rows out of time order)")
    wide = df.pivot(index="t", columns="node", values="fy").sort_index()
    return wide.index.to_numpy(float), nodes, np.ascontiguousarray(wide[nodes].to_numpy(float))


def read_observations(folder: Path, scene_path: Path | None = None) -> Observations:
    """Read a simulate output folder, or measured data with the same file names.

    Measured data: forces.{parquet,csv} and nodes.{parquet,csv} with the columns
    above, plus the scene (mesh and protocol) as scene.toml in the folder or
    given with scene_path; a run.json (from simulate) serves as the scene too."""
    from . import scene as scn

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
        except (json.JSONDecodeError, KeyError) as e:
            raise InputError("run.json", f"unreadable ({e})") from None
        sc = scn.from_dict(raw)
        m = raw["material"]
        if not m.get("layers"):
            truth = dict(E=m["E"], c1=m["c1"], c2=m["c2"], gamma=m["poisson"])
    elif (folder / "scene.toml").exists():
        sc = scn.load(folder / "scene.toml")
    else:
        raise InputError("--scene", f"no run.json or scene.toml in {folder}; give the mesh and protocol with --scene")
    fdf = read_table(_find(folder, "forces"), ("t", "node", "fy"), "forces")
    ndf = read_table(_find(folder, "nodes"), ("node", "ux", "uy", "uz"), "nodes")
    times, nodes, fy = forces_matrix(fdf)
    n_nodes = sc.mesh.n_nodes
    if len(ndf) != n_nodes or not np.array_equal(np.sort(ndf["node"].to_numpy(np.int64)), np.arange(n_nodes)):
        raise InputError("nodes:node", f"must list every mesh node 0..{n_nodes - 1} once (got {len(ndf)} rows)")
    ndf = ndf.sort_values("node")
    u = ndf[["ux", "uy", "uz"]].to_numpy(float)[:, : sc.mesh.dim]
    bottom = sc.mesh.bottom_nodes
    if not np.array_equal(nodes, bottom):
        raise InputError("forces:node", f"must be the {len(bottom)} bottom nodes of the mesh")
    return Observations(times=times, nodes=nodes, fy=fy, u_final=u, scene=sc, truth=truth)
