"""Named sets of a mesh file: gmsh physical groups, Abaqus node and element sets, VTU/VTK
physical tags and Medit references, gathered from meshio's raw mesh and turned into cell sets
(element indices, in the order the reader keeps the elements) and node sets (file node
indices).  Used by rheobatch.mesh.read; its docstring lists the conventions.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

CELL_DIM = {"vertex": 0, "line": 1, "triangle": 2, "tetra": 3}
LABEL_ARRAYS = ("gmsh:physical", "medit:ref")


def file_sets(raw, fmt: str, path: Path, dim: int, vol_type: str, set_types, offsets: dict,
              elem_map: np.ndarray) -> tuple[dict, dict, list]:
    """(node sets in file node indices, cell sets in kept-element indices, names of the empty
    sets).  offsets: the first volume-cell index of each volume block; elem_map: the kept
    element of every volume cell of the file (duplicates merged)."""
    node_sets, cell_sets, empty = {}, {}, []
    for gname, (blocks, pnodes, declared_dim) in groups(raw, fmt, path, dim).items():
        cells_in = []
        nodes_in = [] if pnodes is None else [np.asarray(pnodes, np.int64)]
        for b, idx in blocks:
            block = raw.cells[b]
            if block.type == vol_type:
                cells_in.append(elem_map[offsets[b] + idx])
            elif block.type in set_types:
                nodes_in.append(np.asarray(block.data, np.int64)[idx].ravel())
        if sum(map(len, cells_in + nodes_in)) == 0:
            empty.append(gname)
            (cell_sets if declared_dim == dim else node_sets)[gname] = np.zeros(0, np.int64)
            continue
        if cells_in:
            cell_sets[gname] = np.unique(np.concatenate(cells_in))
        if any(len(x) for x in nodes_in):
            node_sets[gname] = np.unique(np.concatenate(nodes_in))
    return node_sets, cell_sets, empty


def groups(raw, fmt: str, path: Path, dim: int) -> dict:
    """name -> ([(block index, cell indices)], node indices or None, declared dim or None)."""
    out: dict = {}

    def add(name, b=None, idx=None, nodes=None, ddim=None):
        cells, pn, dd = out.get(name, ([], None, None))
        if b is not None and len(idx):
            cells.append((b, np.asarray(idx, np.int64)))
        if nodes is not None:
            pn = np.asarray(nodes, np.int64) if pn is None else np.union1d(pn, nodes)
        out[name] = (cells, pn, dd if ddim is None else ddim)

    n_blocks = len(raw.cells)
    field_data = {k: np.asarray(v).ravel() for k, v in (raw.field_data or {}).items()}
    for name, per_block in (raw.cell_sets or {}).items():
        if name.startswith("gmsh:"):
            continue
        ddim = int(field_data[name][1]) if name in field_data and len(field_data[name]) > 1 else None
        add(name, ddim=ddim)
        for b, idx in enumerate(list(per_block)[:n_blocks]):
            if idx is not None:
                add(name, b, np.asarray(idx).ravel())
    for name, nodes in (raw.point_sets or {}).items():
        add(name, nodes=np.asarray(nodes).ravel())
    if fmt == "abaqus":
        _abaqus_element_sets(raw, path, out)

    # labels per cell: gmsh physical tags (named by field_data when it has (tag, dim)) and
    # Medit references.  gmsh 4.1 files already gave their named groups as cell_sets (which
    # keep entities in several groups); the labels then only add unnamed groups.
    names = {(int(v[0]), int(v[1])): k for k, v in field_data.items() if len(v) > 1}
    from_sets = set(raw.cell_sets or {})
    for key in LABEL_ARRAYS:
        per_block = (raw.cell_data or {}).get(key)
        if per_block is None:
            continue
        for b, tags in enumerate(per_block):
            tags = np.asarray(tags).ravel()
            cdim = CELL_DIM.get(raw.cells[b].type)
            if cdim is None or len(tags) != len(raw.cells[b].data) or tags.dtype.kind not in "iu":
                continue
            for t in np.unique(tags):
                if t == 0:
                    continue
                name = names.get((int(t), cdim), str(int(t))) if key == "gmsh:physical" else str(int(t))
                if name in from_sets:
                    continue
                add(name, b, np.flatnonzero(tags == t))
    # declared but never used (gmsh $PhysicalNames without elements)
    for name, v in field_data.items() if fmt == "gmsh" else ():
        if len(v) == 2 and name not in out:
            add(name, ddim=int(v[1]))
    return out


def _abaqus_element_sets(raw, path: Path, out: dict) -> None:
    """*ELEMENT, ELSET=name puts the whole block in the set.  meshio pairs those names with
    blocks by position among the named ones, which is wrong as soon as one block has no
    ELSET; the blocks are named here from the file's own headers."""
    try:
        text = path.read_text(errors="replace")
    except OSError:
        return
    headers = [ln for ln in text.splitlines() if ln.lstrip().startswith("*") and not ln.lstrip().startswith("**")]
    block_sets = []
    for ln in headers:
        parts_ = [p.strip() for p in ln.split(",")]
        if parts_[0].replace("*", "").strip().upper() != "ELEMENT":
            continue
        params = dict(p.split("=", 1) if "=" in p else (p, "") for p in parts_[1:])
        params = {k.strip().upper(): v.strip() for k, v in params.items()}
        block_sets.append(params.get("ELSET"))
    if len(block_sets) != len(raw.cells):
        return
    explicit = {ln.split("=", 1)[1].split(",")[0].strip() for ln in headers
                if ln.replace(" ", "").upper().startswith("*ELSET,ELSET=")}
    # meshio may have put a block's set on the wrong block: rebuild those from scratch
    for name in {n for n in block_sets if n is not None and n not in explicit}:
        cells = [(b, np.arange(len(raw.cells[b].data))) for b, n in enumerate(block_sets) if n == name]
        _, pn, dd = out.get(name, ([], None, None))
        out[name] = (cells, pn, dd)
