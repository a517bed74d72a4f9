"""Built-in cylinders (and discs: a disc is a cylinder whose height is small against its
diameter; the mesh is the same) meshed without gmsh, as a swept structured tetrahedral mesh.

The axis is y (rheobatch's push axis), the support face at y = 0 and the plate face at
y = height; the cross-section is the disc x^2 + z^2 <= r^2 centred on the axis.

Cross-section: an O-grid ("butterfly").  A square of half-width SQUARE x r, cut into square
cells, sits at the centre, so no element is degenerate on the axis; a ring of structured
quads runs from the square's edges out to the circle, one radial grid line per square edge
node.  Each quad is cut into two triangles along its shorter diagonal.  The section is swept
along y in layers of prisms, and each prism is cut into three tetrahedra along the face
diagonals that pass through each face's lowest-numbered node: neighbouring prisms then cut
their shared face alike, so the mesh is conforming (Dompierre et al. 1999, "How to subdivide
pyramids, prisms and hexahedra into tetrahedra").

Symmetry.  The quarter x >= 0, z >= 0 is meshed first; the full cylinder is that quarter
reflected in x = 0 and in z = 0.  The full mesh is therefore exactly mirror-symmetric, and a
quarter model with its symmetry planes held normally is the same discrete problem as a
quarter of the full model: its reaction forces are a quarter of the full model's (to
round-off), not only to discretisation accuracy.

Resolution.  `resolution` = n >= 1: n element edges across the half-square and n across the
ring (2 n along a radius, 8 n around the rim), and max(2, round(LAYER n height / r))
layers along the axis, so elements stay near regular.  The quarter model has 54 n^3
tetrahedra (for height = diameter), the full cylinder 216 n^3.  A disc (height << diameter)
gets at least two layers; its elements are then short along y unless n is large enough
(n >= 2 r / (LAYER height) for a layer as thick as the in-plane edges).
`size_to_resolution(r, size)` turns a target edge length along a radius into n; `finer`
gives the next resolution of a refinement study.

Node sets: "bottom" (y = 0, the default support), "top" (y = height, the default plate),
"side" (on the circle r), and on a quarter model "symmetry_x" (the plane x = 0: hold u_x)
and "symmetry_z" (the plane z = 0: hold u_z).  SYMMETRY_SETS maps each to its axis.  The
cell set "body" holds every element.
"""
from __future__ import annotations

import math

import numpy as np

from .base import Mesh, oriented

#: half-width of the central square / radius, and element layers along the axis per
#: (resolution / radius).  Chosen by the smallest scaled Jacobian over resolutions 1-8
#: (0.3329 at SQUARE = 0.4, LAYER = 1.5; 0.26 at SQUARE = 0.5; 0.18 at LAYER = 1): the
#: ring's radial edge at the square's corner is short and its tangential edge at the rim
#: long, and the layers follow the mean in-plane edge (0.67 r / resolution).
SQUARE = 0.4
LAYER = 1.5
MIN_RESOLUTION = 1
SYMMETRY_SETS = {"symmetry_x": 0, "symmetry_z": 2}
SYMMETRIES = ("full", "quarter")


def size_to_resolution(radius: float, size: float) -> int:
    """The resolution whose edges along a radius are at most `size` [m] long."""
    return max(MIN_RESOLUTION, int(math.ceil(radius / (2.0 * size) - 1e-9)))


def layers(radius: float, height: float, resolution: int) -> int:
    """Number of element layers along the axis for a resolution."""
    return max(2, int(round(LAYER * height * resolution / radius)))


def cylinder(diameter: float, height: float, resolution: int, symmetry: str = "full") -> Mesh:
    """A tetrahedral cylinder, axis y from y = 0 to `height` [m], `diameter` [m], at a
    resolution (2 x resolution element edges along a radius); symmetry "full" or "quarter"
    (the part x >= 0, z >= 0)."""
    if not (diameter > 0 and height > 0 and math.isfinite(diameter) and math.isfinite(height)):
        raise ValueError(f"diameter and height must be > 0 (got {diameter!r}, {height!r})")
    if isinstance(resolution, bool) or int(resolution) != resolution or resolution < MIN_RESOLUTION:
        raise ValueError(f"resolution must be an integer >= {MIN_RESOLUTION} (got {resolution!r})")
    if symmetry not in SYMMETRIES:
        raise ValueError(f"symmetry must be one of {', '.join(SYMMETRIES)} (got {symmetry!r})")
    r = 0.5 * float(diameter)
    n = int(resolution)
    xz, tri = quarter_section(r, n)
    coords, conn = sweep(xz, tri, float(height), layers(r, height, n))
    if symmetry == "full":
        coords, conn = reflect(coords, conn, 0)
        coords, conn = reflect(coords, conn, 2)
    coords, conn = _layer_major(coords, conn)
    conn, _ = oriented(coords, conn)
    sets = _sets(coords, r, float(height), symmetry)
    label = f"cylinder d={diameter:g} m h={height:g} m resolution {n}" + (", quarter" if symmetry == "quarter" else "")
    return Mesh(coords, conn, 1.0, sets, {"body": np.arange(len(conn))}, source=label)


def counts(diameter: float, height: float, resolution: int, symmetry: str = "full") -> tuple[int, int]:
    """(n_nodes, n_elem) of `cylinder(...)` without building it (for the memory check)."""
    n = int(resolution)
    ny = layers(0.5 * diameter, height, n)
    k = (n + 1) ** 2 + n * (2 * n + 1)  # section nodes of the quarter
    if symmetry == "quarter":
        return k * (ny + 1), 18 * n * n * ny
    return (4 * k - 8 * n - 3) * (ny + 1), 72 * n * n * ny


def quarter_section(r: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(xz (k, 2), triangles (t, 3)) of the quarter disc x, z >= 0 of radius r: the square
    [0, s]^2 in n x n cells and the ring from its edges x = s, z = s to the arc in 2 n
    (around) by n (radial) cells."""
    m = nr = n
    s = SQUARE * r
    g = np.linspace(0.0, s, m + 1)
    X, Z = np.meshgrid(g, g, indexing="ij")  # square node (i, k) -> i * (m + 1) + k
    sq = np.column_stack([X.ravel(), Z.ravel()])
    sq_id = np.arange((m + 1) ** 2).reshape(m + 1, m + 1)
    m2 = 2 * m
    j = np.arange(m2 + 1)
    # the ring's inner edge: up the square's side x = s, then left along its top z = s
    inner_ids = np.where(j <= m, sq_id[m, np.minimum(j, m)], sq_id[np.clip(m2 - j, 0, m), m])
    theta = 0.5 * np.pi * j / m2
    outer = r * np.column_stack([np.cos(theta), np.sin(theta)])
    outer[-1, 0] = 0.0  # exactly on the plane x = 0 (cos(pi/2) is 6e-17)
    t = (np.arange(1, nr + 1) / nr)[:, None, None]
    ring = sq[inner_ids][None] + t * (outer - sq[inner_ids])[None]  # (nr, m2 + 1, 2)
    xz = np.vstack([sq, ring.reshape(-1, 2)])
    ring_id = np.vstack([inner_ids, len(sq) + np.arange(nr * (m2 + 1)).reshape(nr, m2 + 1)])  # (nr + 1, m2 + 1)
    quads = [np.stack([sq_id[:-1, :-1], sq_id[1:, :-1], sq_id[1:, 1:], sq_id[:-1, 1:]], -1).reshape(-1, 4),
             np.stack([ring_id[:-1, :-1], ring_id[:-1, 1:], ring_id[1:, 1:], ring_id[1:, :-1]], -1).reshape(-1, 4)]
    return xz, _split_quads(xz, np.vstack(quads))


def _split_quads(xz: np.ndarray, quads: np.ndarray) -> np.ndarray:
    """Two triangles per quad (a, b, c, d in order around it), along its shorter diagonal
    (a-c on ties: the square cells)."""
    p = xz[quads]
    ac = np.sum((p[:, 2] - p[:, 0]) ** 2, axis=1)
    bd = np.sum((p[:, 3] - p[:, 1]) ** 2, axis=1)
    use_ac = ac <= bd * (1 + 1e-9)
    a, b, c, d = quads.T
    t1 = np.where(use_ac[:, None], np.stack([a, b, c], 1), np.stack([a, b, d], 1))
    t2 = np.where(use_ac[:, None], np.stack([a, c, d], 1), np.stack([b, c, d], 1))
    return np.vstack([t1, t2])


def sweep(xz: np.ndarray, tri: np.ndarray, height: float, ny: int) -> tuple[np.ndarray, np.ndarray]:
    """Sweep a triangulated section (in the x-z plane) along y into ny layers of prisms, each
    cut into three tetrahedra by the lowest-node rule (conforming across every face)."""
    k = len(xz)
    y = np.linspace(0.0, height, ny + 1)
    coords = np.empty(((ny + 1) * k, 3))
    coords[:, 0] = np.tile(xz[:, 0], ny + 1)
    coords[:, 1] = np.repeat(y, k)
    coords[:, 2] = np.tile(xz[:, 1], ny + 1)
    # each triangle rotated (order kept) so that its lowest node comes first
    first = np.argmin(tri, axis=1)
    rows = np.arange(len(tri))[:, None]
    t = tri[rows, (first[:, None] + np.arange(3)) % 3]
    a, b, c = t.T
    tets = []
    for layer in range(ny):
        lo, up = layer * k, (layer + 1) * k
        A, B, C, a0, b0, c0 = a + up, b + up, c + up, a + lo, b + lo, c + lo
        bc = (b < c)[:, None]  # face (b, c, C, B) is cut along b-C if b < c, else c-B
        t1 = np.where(bc, np.stack([a0, b0, c0, C], 1), np.stack([a0, b0, c0, B], 1))
        t2 = np.where(bc, np.stack([a0, b0, C, B], 1), np.stack([a0, c0, B, C], 1))
        t3 = np.stack([a0, B, C, A], 1)
        tets.append(np.stack([t1, t2, t3], 1).reshape(-1, 4))
    return coords, np.vstack(tets)


def reflect(coords: np.ndarray, conn: np.ndarray, axis: int) -> tuple[np.ndarray, np.ndarray]:
    """The mesh together with its mirror image in the plane coords[:, axis] = 0 (the nodes
    on that plane shared).  The mirrored elements are left inverted; orient afterwards."""
    on = coords[:, axis] == 0.0
    new = np.where(on, np.arange(len(coords)), len(coords) + np.cumsum(~on) - 1)
    img = coords[~on].copy()
    img[:, axis] *= -1
    return np.vstack([coords, img]), np.vstack([conn, new[conn]])


def _layer_major(coords: np.ndarray, conn: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nodes numbered by (y, x, z) and elements by their lowest node: neighbours close in
    memory, and the numbering independent of how the mesh was assembled."""
    order = np.lexsort((coords[:, 2], coords[:, 0], coords[:, 1]))
    new = np.empty_like(order)
    new[order] = np.arange(len(order))
    conn = new[conn]
    return coords[order], conn[np.lexsort(np.sort(conn, axis=1).T[::-1])]


def _sets(coords: np.ndarray, r: float, height: float, symmetry: str) -> dict:
    y = coords[:, 1]
    tol = 1e-9 * max(r, height)
    rad = np.hypot(coords[:, 0], coords[:, 2])
    sets = {"bottom": np.flatnonzero(np.abs(y) <= tol), "top": np.flatnonzero(np.abs(y - height) <= tol),
            "side": np.flatnonzero(np.abs(rad - r) <= tol)}
    if symmetry == "quarter":
        for name, axis in SYMMETRY_SETS.items():
            sets[name] = np.flatnonzero(coords[:, axis] == 0.0)
    return sets


def finer(resolution: int, ratio: float = 2.0) -> int:
    """The next resolution of a refinement study: `ratio` times finer edges (rounded up, at
    least one step finer)."""
    if not ratio > 1:
        raise ValueError(f"ratio must be > 1 (got {ratio!r})")
    return max(int(resolution) + 1, int(math.ceil(resolution * ratio - 1e-9)))
