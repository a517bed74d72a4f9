"""The body of a scene: its mesh (built-in box or cylinder, or a file, shared by every scene
with the same mesh section) and its boundary sets (support, plate, push axis and direction,
a quarter model's symmetry planes)."""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import config
from .._cache import LRU
from ..errors import InputError
from ..mesh import Mesh, box3d, rect2d, specimens
from ..mesh.sets import AXES, select
from ..mesh.topology import parts
from .schema import SHAPE_KEYS

# a soft-tissue or food specimen larger than this is more likely a file in mm read as metres
LARGE_SPECIMEN_M = 1.0
# bytes held while a mesh file is read, per byte of the file (meshio's text, its arrays and
# ours): a file is refused before reading when this exceeds the memory limit
READ_BYTES_PER_FILE_BYTE = 3

_MESHES = LRU(8)


@dataclass(frozen=True, eq=False)
class Boundary:
    """Resolved boundary sets: support nodes (fixed in every axis), plate nodes (pushed along
    `axis` in `direction` (+1/-1); lateral motion fixed when bonded), hold_z."""

    support: np.ndarray
    plate: np.ndarray
    axis: int
    direction: int
    lateral: str  # "bonded" | "free"
    hold_z: bool = False
    held: tuple = ()  # ((node indices, axis), ...) held along the axis: a quarter model's symmetry planes
    support_lateral: str = "bonded"  # "bonded" | "free"

    def key(self) -> str:
        """Identifies the boundary conditions for caches kept with the mesh."""
        return json.dumps([self.support.tolist(), self.plate.tolist(), self.axis, self.direction, self.lateral,
                           self.hold_z, [[n.tolist(), a] for n, a in self.held], self.support_lateral])


def mesh_of(ms: dict, base_dir) -> tuple[Mesh, list[str]]:
    """The mesh of a resolved mesh section, shared by every scene with the same section (meshes
    are immutable), so its cached geometry, operators and factorizations are built once: a
    sweep builds thousands of scenes on one mesh.  A file's cache key includes its size and
    modification time."""
    if ms["shape"] is not None:
        key = json.dumps({k: ms[k] for k in ("shape", *SHAPE_KEYS)}, sort_keys=True)
        return _MESHES.get(key, lambda: specimens.build(ms))
    if ms["file"] is None:
        key = json.dumps({k: ms[k] for k in ("dim", "nodes", "spacing", "diagonal", "thickness")}, sort_keys=True)

        def make():
            if ms["dim"] == 3:
                return box3d(*ms["nodes"], *ms["spacing"]), []
            return rect2d(*ms["nodes"], *ms["spacing"], diagonal=ms["diagonal"], thickness=ms["thickness"]), []
        return _MESHES.get(key, make)
    path = mesh_path(ms["file"], base_dir)
    try:
        st = path.stat()
    except OSError:
        raise InputError("mesh.file", f"{path} not found") from None
    key = json.dumps([str(path.resolve()), st.st_size, st.st_mtime_ns, ms["scale"], ms["thickness"]])

    def read(dim=None):
        from ..mesh.read import read_mesh
        _check_file_size(path, st.st_size)
        res = read_mesh(path, scale=ms["scale"], dim=dim, thickness=ms["thickness"])
        return res.mesh, list(res.warnings)
    mesh, warnings = _MESHES.get(key, read)
    if ms["dim"] is not None and mesh.dim != ms["dim"]:
        read(ms["dim"])  # the reader says why the file is not a dim-D mesh
    if ms["dim"] == 2:  # said so: no warning that a 2D file becomes a plane-strain slab
        from ..mesh.read import flat_warning
        warnings = [w for w in warnings if w != flat_warning(path.name, ms["thickness"])]
    size = max(mesh.extent(k) for k in range(mesh.dim))
    if size > LARGE_SPECIMEN_M:
        warnings = [*warnings, f"the body is {size:g} m across after mesh.scale = {ms['scale']:g}: if the file's "
                    f"lengths are in mm, set mesh.scale = 0.001"]
    return mesh, warnings


def _check_file_size(path: Path, size: int) -> None:
    """Refuse a mesh file whose reading would pass the memory limit, before reading it."""
    need = READ_BYTES_PER_FILE_BYTE * size
    limit = config.max_memory()
    if need > limit:
        raise InputError("mesh.file", f"{path} is {size / 2**30:.3g} GiB; reading it needs about "
                         f"{need / 2**30:.3g} GiB, over the limit of {limit / 2**30:.3g} GiB (set "
                         "RHEOBATCH_MAX_MEMORY_GB to change it)")


def mesh_path(file: str, base_dir) -> Path:
    path = Path(file).expanduser()
    return path if path.is_absolute() else Path(base_dir or ".") / path


def boundary_of(mesh: Mesh, bd: dict, hold_z: bool, held: tuple = ()) -> Boundary:
    support, s_axis, s_side = select(mesh, bd["support"], "boundary.support")
    plate, p_axis, p_side = select(mesh, bd["plate"], "boundary.plate")
    axis = p_axis if p_axis is not None else (s_axis if s_axis is not None else AXES["y"])
    both = np.intersect1d(support, plate)
    if len(both):
        raise InputError("boundary.plate", f"shares {len(both)} node(s) with boundary.support (first: node "
                         f"{int(mesh.node_ids[both[0]])}); the plate and the support must be apart")
    _check_parts_supported(mesh, support)
    c = mesh.coords[:, axis]
    gap = float(c[support].mean() - c[plate].mean())
    if gap == 0.0:
        raise InputError("boundary.plate", "lies level with the support along the push axis; the plate must face it")
    direction = 1 if gap > 0 else -1
    if p_side is not None and (p_side == "max") != (direction < 0):
        raise InputError("boundary.plate", f"side = {p_side!r} moves the plate away from the support")
    return Boundary(support=support, plate=plate, axis=axis, direction=direction, lateral=bd["plate_lateral"],
                    hold_z=hold_z, held=held, support_lateral=bd["support_lateral"])


def _check_parts_supported(mesh: Mesh, support: np.ndarray):
    """A part of the body that no support node holds floats: its stiffness is singular."""
    n, label = mesh.cached(("parts",), lambda: parts(mesh))
    if n <= 1:
        return
    node_part = np.full(mesh.n_nodes, -1)
    node_part[mesh.conn.ravel()] = np.repeat(label, mesh.conn.shape[1])
    held = set(np.unique(node_part[support]).tolist())
    for k in range(n):
        if k not in held:
            ne = int(np.sum(label == k))
            first = int(mesh.node_ids[int(np.flatnonzero(node_part == k)[0])])  # the file's own node number
            raise InputError("boundary.support", f"part {k + 1} of {n} of the body ({ne} elements, among them the "
                             f"ones of node {first}) touches no support node; every part needs its own support")
