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

import contextlib
import io
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from . import geometry, topology
from .base import Mesh

FIELD = "mesh.file"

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
CELL_DIM = {"vertex": 0, "line": 1, "triangle": 2, "tetra": 3}
LABEL_ARRAYS = ("gmsh:physical", "medit:ref")
MAIN_FORMATS = {".msh": "gmsh", ".vtu": "vtu", ".vtk": "vtk", ".inp": "abaqus", ".mesh": "medit",
                ".meshb": "medit"}
MAIN_LABEL = ".msh (gmsh 2.2, 4.1), .vtu, .vtk, .inp (Abaqus), .mesh/.meshb (Medit)"
ONE_BASED = {"gmsh", "abaqus", "medit"}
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
    raw, fmt, fmt_label = _read_raw(path, warnings)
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
    file_ids, id_source = _node_ids(path, fmt, raw, warnings)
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
        warnings.append(f"{name} is a 2D mesh (triangles, no tetrahedra): it is read as a plane-strain slab "
                        f"{thickness:g} m thick (mesh.thickness); set mesh.dim = 2 to say so, or mesh the volume "
                        "for a 3D body")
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
    groups = _groups(raw, fmt, path, dim)
    node_sets_f, cell_sets, empty = {}, {}, []
    for gname, (parts_, pnodes, declared_dim) in groups.items():
        cells_in = []
        nodes_in = [] if pnodes is None else [np.asarray(pnodes, np.int64)]
        for b, idx in parts_:
            block = raw.cells[b]
            if block.type == vol_type:
                cells_in.append(elem_map[offsets[b] + idx])
            elif block.type in set_types:
                nodes_in.append(np.asarray(block.data, np.int64)[idx].ravel())
        if sum(map(len, cells_in + nodes_in)) == 0:
            empty.append(gname)
            (cell_sets if declared_dim == dim else node_sets_f)[gname] = np.zeros(0, np.int64)
            continue
        if cells_in:
            cell_sets[gname] = np.unique(np.concatenate(cells_in))
        if any(len(x) for x in nodes_in):
            node_sets_f[gname] = np.unique(np.concatenate(nodes_in))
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


# ====================================================================== helpers
def supported_extensions() -> list[str]:
    import meshio
    return sorted(set(meshio.extension_to_filetypes) | set(MAIN_FORMATS))


def _formats_for(path: Path) -> list[str]:
    import meshio
    suffixes = [s.lower() for s in path.suffixes]
    for k in range(len(suffixes)):  # longest compound suffix first, as meshio does (".vol.gz")
        ext = "".join(suffixes[k:])
        if ext in MAIN_FORMATS:
            # meshio writes ANSYS .msh unless told file_format="gmsh": a .msh that does not
            # start as gmsh files do is read as ANSYS
            if ext == ".msh" and not _starts_as_gmsh(path):
                return ["ansys"]
            return [MAIN_FORMATS[ext]]
        if ext in meshio.extension_to_filetypes:
            return list(meshio.extension_to_filetypes[ext])
    others = ", ".join(e for e in supported_extensions() if e not in MAIN_FORMATS)
    ext = path.suffix or "(none)"
    raise InputError(FIELD, f"unknown mesh format {ext!r} of {path.name} (supported: {MAIN_LABEL}; also read "
                     f"through meshio: {others})")


def _starts_as_gmsh(path: Path) -> bool:
    try:
        with open(path, "rb") as f:
            return f.read(64).lstrip().startswith(b"$MeshFormat")
    except OSError:
        return True  # the gmsh reader reports it


def _reader(fmt: str):
    import meshio
    return getattr(meshio, fmt.split("-")[0]).read


def _read_raw(path: Path, warnings: list):
    if not path.exists():
        raise InputError(FIELD, f"file not found: {path}")
    if not path.is_file():
        raise InputError(FIELD, f"{path} is not a file")
    try:
        import meshio  # noqa: F401
    except ImportError:
        raise InputError(FIELD, "reading mesh files needs meshio (pip install meshio)") from None
    fmts = _formats_for(path)
    errors = []
    for fmt in fmts:
        # meshio reports some problems on stderr (rich) and some failures on stdout; keep
        # them as warnings (or in the error) instead of letting them interleave with ours
        err = io.StringIO()
        try:
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(err):
                raw = _reader(fmt)(str(path))
        except Exception as exc:  # meshio raises anything from ReadError to IndexError on bad input
            errors.append(f"{fmt}: {_one_line(exc)}")
            continue
        # rich wraps long messages over several lines: one warning per "Warning:" instead
        for text in " ".join(err.getvalue().split()).split("Warning:"):
            if text.strip():
                warnings.append(f"meshio: {text.strip()}")
        return raw, fmt, _format_label(path, fmt)
    raise InputError(FIELD, f"cannot read {path.name} as {' or '.join(fmts)} ({'; '.join(errors)})")


def _one_line(exc: Exception) -> str:
    text = " ".join(str(exc).split())
    if len(text) > 160:
        text = text[:157] + "..."
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _format_label(path: Path, fmt: str) -> str:
    if fmt != "gmsh":
        return fmt
    head = _gmsh_header(path)
    if head is None:
        return "gmsh"
    version, ascii_, _ = head
    return f"gmsh {version} {'ascii' if ascii_ else 'binary'}"


# ---------------------------------------------------------------------- sets
def _groups(raw, fmt: str, path: Path, dim: int) -> dict:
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


# ---------------------------------------------------------------------- node ids
def _node_ids(path: Path, fmt: str, raw, warnings: list) -> tuple[np.ndarray, str]:
    n = len(raw.points)
    ids = None
    if fmt == "gmsh":
        ids = _gmsh_node_tags(path, raw.points)
    elif fmt == "abaqus":
        ids = _abaqus_node_ids(path, raw.points)
    if ids is not None:
        return ids, "file"
    base = 1 if fmt in ONE_BASED else 0
    if fmt in ("gmsh", "abaqus"):
        warnings.append(f"could not recover the node numbers of {path.name}; node_ids are the file positions "
                        f"{base}..{n - 1 + base}")
    return np.arange(base, n + base, dtype=np.int64), "position"


def _gmsh_header(path: Path):
    """(version, is_ascii, size_t bytes) of a gmsh file, or None."""
    try:
        with open(path, "rb") as f:
            for _ in range(10000):
                line = f.readline()
                if not line:
                    return None
                if line.strip() == b"$MeshFormat":
                    p = f.readline().split()
                    return p[0].decode(), p[1] == b"0", int(p[2])
    except (OSError, IndexError, ValueError):
        return None
    return None


def _gmsh_node_tags(path: Path, points) -> np.ndarray | None:
    """The node tags of a gmsh 2.2 / 4.1 file in file order (meshio's point order), or None.
    Cross-checked against meshio's coordinates, so a misread never passes silently."""
    try:
        with open(path, "rb") as f:
            tags, xyz = _scan_gmsh_nodes(f)
    except Exception:
        return None
    if tags is None or len(tags) != len(points) or not np.array_equal(xyz[:, :points.shape[1]], points,
                                                                      equal_nan=True):
        return None
    return tags


def _scan_gmsh_nodes(f):
    version, is_ascii, size = None, True, 8
    while True:
        line = f.readline()
        if not line:
            return None, None
        s = line.strip()
        if s == b"$MeshFormat":
            p = f.readline().split()
            version, is_ascii, size = p[0].decode(), p[1] == b"0", int(p[2])
            if not is_ascii:
                f.read(4)
            _skip_to(f, b"$EndMeshFormat")
        elif s == b"$Nodes":
            break
        elif s.startswith(b"$") and not s.startswith(b"$End"):
            _skip_to(f, b"$End" + s[1:])
    sep = " " if is_ascii else ""
    size_t = {4: np.uint32, 8: np.uint64}[size]
    if version in ("2", "2.2"):
        n = int(f.readline())
        if is_ascii:
            a = np.fromfile(f, count=4 * n, sep=" ").reshape(n, 4)
            return a[:, 0].astype(np.int64), a[:, 1:]
        rec = np.fromfile(f, count=n, dtype=[("tag", np.int32), ("x", np.float64, (3,))])
        return rec["tag"].astype(np.int64), np.ascontiguousarray(rec["x"])
    if version in ("4", "4.1"):
        n_blocks, n, _, _ = np.fromfile(f, size_t, 4, sep=sep)
        tags = np.empty(int(n), np.int64)
        xyz = np.empty((int(n), 3))
        k = 0
        for _ in range(int(n_blocks)):
            _, _, parametric = np.fromfile(f, np.int32, 3, sep=sep)
            m = int(np.fromfile(f, size_t, 1, sep=sep)[0])
            if parametric:
                return None, None
            tags[k:k + m] = np.fromfile(f, size_t, m, sep=sep)
            xyz[k:k + m] = np.fromfile(f, np.float64, 3 * m, sep=sep).reshape(m, 3)
            k += m
        return tags, xyz
    return None, None


def _skip_to(f, end: bytes):
    for line in f:
        if line.strip() == end:
            return


def _abaqus_node_ids(path: Path, points) -> np.ndarray | None:
    """Node numbers of the *NODE block meshio keeps (the last one), or None."""
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError:
        return None
    blocks, cur = [], None
    for ln in lines:
        if ln.startswith("*"):
            cur = None
            if ln.partition(",")[0].strip().replace("*", "").upper() == "NODE":
                cur = []
                blocks.append(cur)
        elif cur is not None and ln.strip():
            cur.append(ln.split(",", 1)[0])
    if not blocks:
        return None
    try:
        ids = np.array([int(x) for x in blocks[-1]], np.int64)
    except ValueError:
        return None
    return ids if len(ids) == len(points) else None


# ---------------------------------------------------------------------- topology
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
