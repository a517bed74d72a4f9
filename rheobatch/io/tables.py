"""The simulate tables: column builders (numpy arrays, or DataFrames), pyarrow tables built
without pandas, and the simulate folder's writer.

Simulate output folder (SI units; 2D runs write the same columns with z = uz = fz = 0):
  forces.parquet         t [s], node, fx, fy, fz [N]   support reaction on the body at each
                         bottom node (fy > 0 when the body presses down on the support)
  nodes.parquet          node, x, y, z [m] initial coordinates; ux, uy, uz [m] at the end
  displacements.parquet  t [s], node, ux, uy, uz [m]
  run.json               resolved scene, effects simulated, integrator, dt, steps, wall time, versions
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..errors import InputError
from .records import SIGNATURE, record_files, signature, versions

if TYPE_CHECKING:
    import pandas as pd
    import pyarrow as pa

FORCE_COLUMNS = ("t", "node", "fx", "fy", "fz")
NODE_COLUMNS = ("node", "x", "y", "z", "ux", "uy", "uz")
DISP_COLUMNS = ("t", "node", "ux", "uy", "uz")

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
    ids = _ids(node_ids, int(np.max(result.support_nodes)) + 1)[result.support_nodes]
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
    meta = {SIGNATURE: signature("simulation"), "scene": scene.to_dict(), **result.meta(), "versions": versions(),
            "files": record_files(folder)}  # run.json last: the record of everything written before it
    (folder / "run.json").write_text(json.dumps(meta, indent=2, sort_keys=True))




# ------------------------------------------------------------------ reading an output back
def _damaged(path: Path, e: Exception) -> InputError:
    first = str(e).splitlines()[0][:120] if str(e) else ""
    return InputError("DIR", f"{path} cannot be read ({type(e).__name__}{': ' + first if first else ''}); it is "
                      "damaged or cut short: simulate again")


def read_run_json(folder: Path) -> dict:
    """A simulate folder's run.json; a damaged one is one InputError naming it."""
    path = Path(folder) / "run.json"
    try:
        meta = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise _damaged(path, e) from None
    if not isinstance(meta, dict) or not isinstance(meta.get("scene"), dict):
        raise InputError("DIR", f"{path} holds no scene; it is not a simulate folder's run.json")
    return meta


def read_output_table(path: Path) -> pd.DataFrame:
    """A Parquet table rheobatch wrote (forces, nodes, displacements); a damaged one is one
    InputError naming it."""
    import pandas as pd
    try:
        return pd.read_parquet(path)
    except FileNotFoundError:
        raise InputError("DIR", f"{path} not found") from None
    except Exception as e:  # pyarrow raises many types for a damaged file
        raise _damaged(Path(path), e) from None
