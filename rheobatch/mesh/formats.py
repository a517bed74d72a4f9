"""Mesh files through meshio: which reader a file needs, the raw meshio mesh, and the node
numbers of the file's own connectivity (meshio renumbers nodes 0..n-1 and drops gmsh's and
Abaqus' numbers, so they are read again from the file's node section and cross-checked
against meshio's coordinates).  Used by rheobatch.mesh.read.
"""
from __future__ import annotations

import contextlib
import io
from pathlib import Path

import numpy as np

from ..errors import InputError

FIELD = "mesh.file"
MAIN_FORMATS = {".msh": "gmsh", ".vtu": "vtu", ".vtk": "vtk", ".inp": "abaqus", ".mesh": "medit",
                ".meshb": "medit"}
MAIN_LABEL = ".msh (gmsh 2.2, 4.1), .vtu, .vtk, .inp (Abaqus), .mesh/.meshb (Medit)"
ONE_BASED = {"gmsh", "abaqus", "medit"}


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


def read_raw(path: Path, warnings: list):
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
    head = gmsh_header(path)
    if head is None:
        return "gmsh"
    version, ascii_, _ = head
    return f"gmsh {version} {'ascii' if ascii_ else 'binary'}"


# ---------------------------------------------------------------------- node ids
def node_ids(path: Path, fmt: str, raw, warnings: list) -> tuple[np.ndarray, str]:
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


def gmsh_header(path: Path):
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
