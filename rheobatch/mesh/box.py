"""Structured box meshes: the paper's cube (every cell cut into 6 tetrahedra along its main
diagonal, a conforming split) and the 2D plane-strain rectangle.

3D node (i, j, k) has id i + nx * (j + ny * k); 2D node (i, j) has id i + nx * j.  y (axis 1)
is vertical.  Both define the node sets "bottom" (y = 0) and "top" (y = H).
"""
from __future__ import annotations

from itertools import permutations

import numpy as np

from .base import Mesh, oriented


def _sides(coords: np.ndarray) -> dict:
    y = coords[:, 1]
    tol = 1e-12 * max(1.0, float(y.max() - y.min()))
    return {"bottom": np.flatnonzero(np.abs(y - y.min()) <= tol), "top": np.flatnonzero(np.abs(y - y.max()) <= tol)}


def box3d(nx: int, ny: int, nz: int, hx: float, hy: float, hz: float) -> Mesh:
    """nx x ny x nz nodes at spacing (hx, hy, hz) [m], every cube cut into 6 tetrahedra."""
    i, j, k = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    nid = lambda a, b, c: a + nx * (b + ny * c)  # noqa: E731
    coords = np.zeros((nx * ny * nz, 3))
    ids = nid(i, j, k).ravel()
    coords[ids, 0] = i.ravel() * hx
    coords[ids, 1] = j.ravel() * hy
    coords[ids, 2] = k.ravel() * hz
    ci, cj, ck = np.meshgrid(np.arange(nx - 1), np.arange(ny - 1), np.arange(nz - 1), indexing="ij")
    ci, cj, ck = ci.ravel(), cj.ravel(), ck.ravel()
    tets = []
    eye = np.eye(3, dtype=int)
    for p in permutations(range(3)):
        path = [np.zeros(3, int), eye[p[0]], eye[p[0]] + eye[p[1]], np.ones(3, int)]
        tets.append(np.stack([nid(ci + o[0], cj + o[1], ck + o[2]) for o in path], axis=1))
    # cube-major order so that elements of one cube are neighbours in memory
    conn = np.stack(tets, axis=1).reshape(-1, 4)
    conn, _ = oriented(coords, conn)
    return Mesh(coords, conn, 1.0, _sides(coords), source=f"box {nx}x{ny}x{nz}")


def rect2d(nx: int, ny: int, hx: float, hy: float, diagonal: str = "up", thickness: float = 1.0) -> Mesh:
    """nx x ny nodes at spacing (hx, hy) [m], every square cut into 2 triangles (diagonal 'up' =
    (0,0)-(1,1), 'down' = (1,0)-(0,1)); thickness [m] for plane strain."""
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    coords = np.zeros((nx * ny, 2))
    ids = (i + nx * j).ravel()
    coords[ids, 0] = i.ravel() * hx
    coords[ids, 1] = j.ravel() * hy
    ci, cj = np.meshgrid(np.arange(nx - 1), np.arange(ny - 1), indexing="ij")
    ci, cj = ci.ravel(), cj.ravel()
    n00, n10, n01, n11 = ci + nx * cj, ci + 1 + nx * cj, ci + nx * (cj + 1), ci + 1 + nx * (cj + 1)
    if diagonal == "up":
        tris = [np.stack([n00, n10, n11], 1), np.stack([n00, n11, n01], 1)]
    elif diagonal == "down":
        tris = [np.stack([n00, n10, n01], 1), np.stack([n10, n11, n01], 1)]
    else:
        raise ValueError("mesh.diagonal: must be 'up' or 'down'")
    conn = np.stack(tris, axis=1).reshape(-1, 3)
    conn, _ = oriented(coords, conn)
    return Mesh(coords, conn, thickness, _sides(coords), source=f"rectangle {nx}x{ny}")
