"""Meshes from files, through meshio: linear tetrahedra (3D) or triangles (2D) with their named
sets, checked for the defects that would otherwise surface later as wrong or singular results.

`read_mesh(path, scale=1.0, dim=None)` -> ReadResult(mesh, warnings, format, stats).

Formats: the file extension picks the reader.  Tested: gmsh .msh 2.2 and 4.1 (ASCII and
binary), VTU (.vtu), legacy VTK (.vtk), Abaqus (.inp), Medit (.mesh, .meshb).  Every other
extension meshio registers is passed to meshio as well (.msh always means gmsh).

Cells: the volume cells are `tetra` (3D) or `triangle` (2D); `dim=None` takes 3 when the file
has tetrahedra, else 2.  In 3D, triangle, line and vertex cells only define node sets; in 2D,
line and vertex cells.  Any other cell type (tetra10, hexahedron, quad, wedge, ...) is an error
naming it: rheobatch's elements are linear simplices, and silently dropping a cell type would
leave holes in the body.  A 2D mesh may come with three coordinates; z must then be constant
and is dropped.

Named sets (names kept as in the file):
- gmsh physical groups (field_data name -> (tag, dim), cell data "gmsh:physical"); a group
  without a name in $PhysicalNames is named by its tag ("3");
- Abaqus *NSET (node sets) and *ELSET / *ELEMENT, ELSET= (element sets);
- VTU/VTK: the integer cell data "gmsh:physical" (as meshio writes a converted gmsh mesh;
  VTU stores no names, so the sets are named by tag unless the file has field data);
- Medit: the cell references ("medit:ref"), named by their number.
Label 0 means "no group" (gmsh and Medit) and makes no set.  A group of volume cells becomes
a cell set (element indices); a group of lower-dimensional cells, or of nodes, becomes a node
set (the union of their nodes).  A group defined by name but holding no cells is kept as an
empty set (with a warning), so that the scene's set check can name it.

node_ids: the numbers the file's own connectivity uses for its nodes, so results join back
to the file: gmsh node tags (2.2 and 4.1; possibly sparse and unordered), Abaqus node
numbers, Medit 1..n, VTK/VTU 0..n-1 (the point index).  meshio renumbers nodes to 0..n-1 and
drops the gmsh and Abaqus numbers, so they are read again here from the file's node
section; when that fails (or for gmsh 4.0 and the other formats) node_ids are the file
positions (1-based for gmsh and Abaqus, 0-based otherwise) and a warning says so.  Dropped
(unreferenced) nodes leave gaps: node_ids always name the file's nodes.

Defects.  Errors raise InputError("mesh.file", one line); warnings are one line each in
ReadResult.warnings:
- error: file not found, unknown extension, unreadable file, unsupported cell types, no
  volume cells, non-planar 2D mesh, non-finite coordinates, an element with zero volume
  (|V| <= ZERO_VOLUME x the mean |V|), a flat element (quality < QUALITY_ERROR);
- warning (and repaired): inverted elements (two vertices swapped), duplicate elements
  (merged, e.g. gmsh 2.2 repeats an element once per physical group), unreferenced nodes
  (dropped);
- warning: slivers (quality < QUALITY_WARN, naming the worst), disconnected parts,
  non-manifold nodes (parts touching at an edge or a vertex only), coincident nodes (a
  non-conforming seam), empty sets, set nodes that lie on no element.

Disconnected parts are a warning, not an error: several specimens between the same plates
are a legitimate body as long as every part touches the support, which only the scene
knows.  `topology.parts(mesh)` gives each element's part so the scene can check that (a part
with no supported node makes the stiffness singular).  Parts that touch only at an edge or a
vertex (a non-manifold joint) are a warning naming the nodes (topology.non_manifold).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from . import formats, geometry, groups, topology
from .base import Mesh
from .formats import FIELD
from .groups import CELL_DIM

#: element quality (geometry.quality: 1 = regular simplex, 0 = flat) below which a warning
#: names the worst element.  Good tetrahedral meshers keep every element above ~0.1; 0.05 is
#: where a tetrahedron's stiffness is ~20x that of a regular one of the same size, which
#: starts to cost explicit step size and conditioning.
QUALITY_WARN = 0.05
#: quality below which the mesh is refused: the element is flat in all but rounding; its
#: stiffness (~1/q times a regular element's) would swamp the body and shrink the stable
#: explicit step by the same factor.
QUALITY_ERROR = 1e-6
#: |V_e| / mean |V| at or below which an element counts as having zero volume.  Tiny
#: but well-shaped elements of a graded mesh stay far above it (1e-12 is a size ratio of 1e4).
ZERO_VOLUME = 1e-12
#: nodes closer than this times the bounding-box diagonal count as coincident.
DUPLICATE_TOL = 1e-9

VOLUME_CELL = {3: "tetra", 2: "triangle"}
SET_CELLS = {3: ("triangle", "line", "vertex"), 2: ("line", "vertex")}
QUADRATIC = {"tetra10", "triangle6", "line3", "tetra20", "triangle10"}


@dataclass(frozen=True)
class ReadResult:
    """mesh: the Mesh (metres, positively oriented, unreferenced nodes dropped);
    warnings: one line each; format: the reader used (e.g. "gmsh 4.1 binary");
    stats: n_flipped, n_dropped_nodes, n_duplicate_elements, n_parts, quality_min,
    quality_mean, node_ids ("file" or "position")."""

    mesh: Mesh
    warnings: list = field(default_factory=list)
    format: str = ""
    stats: dict = field(default_factory=dict)


def read_mesh(path, scale: float = 1.0, dim: int | None = None, thickness: float = 1.0) -> ReadResult:
    """Read a linear simplex mesh with its named sets; coordinates times `scale` are metres.

    dim: 3 (tetrahedra), 2 (triangles) or None (3 if the file has tetrahedra, else 2).
    thickness [m]: the plane-strain thickness of a 2D mesh (not scaled)."""
    if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not (0 < scale < np.inf):
        raise InputError("mesh.scale", f"must be a number > 0 (file length unit -> m; got {scale!r})")
    if dim not in (None, 2, 3):
        raise InputError("mesh.dim", f"must be 2, 3 or absent (got {dim!r})")
    if isinstance(thickness, bool) or not isinstance(thickness, (int, float)) or not (0 < thickness < np.inf):
        raise InputError("mesh.thickness", f"must be a number > 0 [m] (got {thickness!r})")
    path = Path(path)
    warnings: list[str] = []
    raw, fmt, fmt_label = formats.read_raw(path, warnings)
    name = path.name

    # ------------------------------------------------------------ cell types and dimension
    counts: dict[str, int] = {}
    for block in raw.cells:
        counts[block.type] = counts.get(block.type, 0) + len(block.data)
    have = ", ".join(f"{t} x {n}" for t, n in counts.items()) or "no cells"
    bad = [t for t in counts if t not in CELL_DIM]
    if bad:
        raise InputError(FIELD, f"{name}: unsupported cell type(s) {', '.join(f'{t} x {counts[t]}' for t in bad)}; "
                         "rheobatch reads linear tetrahedra (3D) or triangles (2D), with triangle, line and "
                         "vertex cells for sets only" +
                         ("; mesh with linear elements (gmsh: Mesh.ElementOrder = 1)"
                          if any(t in QUADRATIC for t in bad) else ""))
    hint = ("; gmsh saves only the elements of physical groups when there are any: add a physical "
            "volume (or surface in 2D), or set Mesh.SaveAll = 1") if fmt == "gmsh" else ""
    asked = dim
    if dim is None:
        dim = 3 if counts.get("tetra") else 2 if counts.get("triangle") else 0
    if dim == 2 and counts.get("tetra"):
        raise InputError(FIELD, f"{name} has tetrahedra but dim = 2 was asked for (triangles)")
    if dim == 3 and not counts.get("tetra") and counts.get("triangle") and _planar(raw.points):
        raise InputError(FIELD, f"{name} is a 2D mesh (triangle x {counts['triangle']} in a plane, no tetrahedra), "
                         "but mesh.dim = 3 asks for a 3D body of tetrahedra; set mesh.dim = 2 to read it as a "
                         "plane-strain slab mesh.thickness thick, or mesh the volume")
    if dim == 0 or not counts.get(VOLUME_CELL[dim]):
        what = {0: "tetrahedra or triangles", 3: "tetrahedra (dim = 3)", 2: "triangles (dim = 2)"}[dim]
        raise InputError(FIELD, f"{name} has no {what} (it has: {have}){hint}")
    vol_type, set_types = VOLUME_CELL[dim], SET_CELLS[dim]

    # ------------------------------------------------------------ coordinates
    pts = np.asarray(raw.points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] not in (2, 3) or pts.shape[0] == 0:
        raise InputError(FIELD, f"{name}: expected 2 or 3 coordinates per node (got array of shape {pts.shape})")
    if dim == 3 and pts.shape[1] != 3:
        raise InputError(FIELD, f"{name} has tetrahedra but only {pts.shape[1]} coordinates per node")
    file_ids, id_source = formats.node_ids(path, fmt, raw, warnings)
    if not np.all(np.isfinite(pts)):
        bad_node = int(np.flatnonzero(~np.isfinite(pts).all(axis=1))[0])
        where = "" if id_source == "file" else f" ({int(file_ids[0])}-based, in file order)"
        raise InputError(FIELD, f"{name}: node {int(file_ids[bad_node])}{where} has a non-finite coordinate")
    if dim == 2 and pts.shape[1] == 3:
        z = pts[:, 2]
        if not _planar(pts):
            if asked is None:  # most likely a 3D surface mesh whose volume was not saved
                raise InputError(FIELD, f"{name} has no tetrahedra (it has: {have}), and its triangles do not lie "
                                 f"in a plane z = constant, so it is no 2D mesh either{hint}")
            raise InputError(FIELD, f"{name}: a 2D mesh must lie in a plane z = constant (z ranges from "
                             f"{z.min():.6g} to {z.max():.6g})")
        pts = pts[:, :2]
    if dim == 2 and asked is None:
        warnings.append(flat_warning(name, thickness))
    coords = pts * float(scale)
    n_file = len(coords)

    # ------------------------------------------------------------ volume cells
    vol_blocks, offsets, n_vol = [], {}, 0
    for b, block in enumerate(raw.cells):
        if block.type == vol_type:
            offsets[b] = n_vol
            vol_blocks.append(np.asarray(block.data, dtype=np.int64))
            n_vol += len(block.data)
    conn = np.concatenate(vol_blocks).reshape(-1, dim + 1)
    if conn.min() < 0 or conn.max() >= n_file:
        raise InputError(FIELD, f"{name}: an element refers to a node that is not in the file")

    # gmsh 2.2 writes an element once per physical group it belongs to; doubled elements
    # would double the stiffness, so they are merged and their set memberships united.
    file_index, elem_map = _merge_duplicates(conn)
    n_dup = len(conn) - len(file_index)
    conn = conn[file_index]
    if n_dup:
        warnings.append(f"{n_dup} duplicate element(s) (same nodes) merged into one each" +
                        ("; gmsh 2.2 files repeat an element for every physical group it belongs to"
                         if fmt == "gmsh" else ""))

    # ------------------------------------------------------------ sets (in file node indices)
    node_sets_f, cell_sets, empty = groups.file_sets(raw, fmt, path, dim, vol_type, set_types, offsets, elem_map)
    for gname in empty:
        warnings.append(f"set {gname!r} has no cells or nodes in {name} (kept as an empty set)")

    # ------------------------------------------------------------ unreferenced nodes
    used = np.zeros(n_file, bool)
    used[conn.ravel()] = True
    new_index = np.full(n_file, -1, np.int64)
    new_index[used] = np.arange(int(used.sum()))
    n_dropped = n_file - int(used.sum())
    if n_dropped:
        warnings.append(f"{n_dropped} node(s) not used by any {'tetrahedron' if dim == 3 else 'triangle'} were "
                        "dropped; node_ids keep the file's numbering")
    coords = coords[used]
    node_ids = file_ids[used]
    conn = new_index[conn]
    node_sets = {}
    for gname, nodes in node_sets_f.items():
        mapped = new_index[nodes]
        off = int((mapped < 0).sum())
        if off and gname not in empty:
            warnings.append(f"set {gname!r}: {off} of its {len(nodes)} nodes lie on no element (dropped from the set)")
        node_sets[gname] = mapped[mapped >= 0]

    # ------------------------------------------------------------ volumes and orientation
    def nodes_of(e):
        # file formats number elements differently (gmsh tags count every cell type), so an
        # element is named by its place among the file's volume cells and by its nodes' ids
        return (f"element {int(file_index[e])} (counted from 0 among the file's {vol_type} cells; nodes "
                + " ".join(str(int(i)) for i in node_ids[conn[e]]) + ")")

    sv = geometry.signed_volumes(coords, conn)
    av = np.abs(sv)
    mean = float(av.mean())
    if not mean > 0:
        raise InputError(FIELD, f"{name}: every element has zero volume (is the mesh flat in {dim}D?)")
    zero = np.flatnonzero(av <= ZERO_VOLUME * mean)
    if len(zero):
        e = int(zero[0])
        raise InputError(FIELD, f"{name}: {nodes_of(e)} has zero volume "
                         f"({av[e] / mean:.1e} x the mean element volume); {len(zero)} such element(s)")
    neg = sv < 0
    n_flipped = int(neg.sum())
    if n_flipped:
        conn[neg, 1], conn[neg, 2] = conn[neg, 2].copy(), conn[neg, 1].copy()
        warnings.append(f"{n_flipped} of {len(conn)} elements were inverted (negative volume) and have been "
                        "reoriented (two vertices swapped)")

    q = geometry.quality(coords, conn)
    worst = int(np.argmin(q))
    if q[worst] < QUALITY_ERROR:
        raise InputError(FIELD, f"{name}: {nodes_of(worst)} is flat: quality "
                         f"{q[worst]:.1e} < {QUALITY_ERROR:g} (1 = regular, 0 = flat); remesh")
    n_sliver = int((q < QUALITY_WARN).sum())
    if n_sliver:
        warnings.append(f"{n_sliver} element(s) have quality < {QUALITY_WARN:g} (1 = regular, 0 = flat); worst: "
                        f"{nodes_of(worst)} at {q[worst]:.3g}")

    # ------------------------------------------------------------ connectivity and seams
    n_parts, labels = topology.parts_of(len(coords), conn)
    if n_parts > 1:
        sizes = np.bincount(labels, minlength=n_parts)
        sizes = sorted(sizes.tolist(), reverse=True)
        shown = ", ".join(map(str, sizes[:6])) + (", ..." if n_parts > 6 else "")
        warnings.append(f"the body has {n_parts} disconnected parts ({shown} elements); each part needs its own "
                        "support")
    mesh = Mesh(coords, conn, thickness if dim == 2 else 1.0, node_sets, cell_sets, node_ids, str(path))
    joint = topology.non_manifold_warning(mesh)
    if joint:
        warnings.append(joint)
    diag = float(np.linalg.norm(np.ptp(coords, axis=0)))
    pairs = _coincident(coords, DUPLICATE_TOL * diag)
    if len(pairs):
        a, b = (int(i) for i in pairs[0])
        where = ", ".join(f"{c:.6g}" for c in coords[a])
        warnings.append(f"{len(pairs)} pair(s) of distinct nodes share coordinates (within {DUPLICATE_TOL:g} x the "
                        f"body's size), e.g. nodes {node_ids[a]} and {node_ids[b]} at ({where}) m: the mesh is not "
                        "conforming there; merge duplicate nodes in the mesher")

    stats = {"n_flipped": n_flipped, "n_dropped_nodes": n_dropped, "n_duplicate_elements": n_dup,
             "n_parts": n_parts, "quality_min": float(q.min()), "quality_mean": float(q.mean()),
             "node_ids": id_source}
    return ReadResult(mesh, warnings, fmt_label, stats)


# ---------------------------------------------------------------------- helpers
def flat_warning(name: str, thickness: float) -> str:
    """The warning for a 2D file read without dim = 2."""
    return (f"{name} is a 2D mesh (triangles, no tetrahedra): it is read as a plane-strain slab {thickness:g} m "
            "thick (mesh.thickness); set mesh.dim = 2 to say so, or mesh the volume for a 3D body")


def _merge_duplicates(conn: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(kept, elem_map): the file positions of the first occurrence of each distinct element
    (same node set), ascending, and for every file element the index of its kept element.

    np.unique's inverse is each element's rank in *sorted* order, not its place in the file:
    it is mapped through the rank of the first occurrences, with or without duplicates, so
    the sets index the elements in the order they are kept."""
    _, first, inverse = np.unique(np.sort(conn, axis=1), axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return first[order], rank[inverse.ravel()]


def _planar(points) -> bool:
    """Whether nodes given with 2 coordinates, or 3 with z constant (to rounding), lie in a plane
    z = constant."""
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3:
        return True
    z = pts[:, 2]
    if not np.all(np.isfinite(pts)):
        return False
    span = float(np.ptp(pts[:, :2], axis=0).max()) if len(pts) else 0.0
    return bool(np.ptp(z) <= 1e-12 * max(span, np.abs(z).max(), 1e-300)) if len(pts) else True


def _coincident(coords: np.ndarray, tol: float) -> np.ndarray:
    """(k, 2) index pairs of distinct nodes within tol of each other."""
    from scipy.spatial import cKDTree
    if not tol > 0 or len(coords) < 2:
        return np.zeros((0, 2), np.int64)
    pairs = np.sort(cKDTree(coords).query_pairs(tol, output_type="ndarray").reshape(-1, 2), axis=1)
    return pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]
