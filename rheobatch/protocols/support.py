"""boundary.support_lateral = "free": a frictionless support (issue 21, section 2, "both faces").

The support's nodes are held along the push axis only.  Whatever rigid-body motion the other
constraints (a bonded plate's lateral DOFs, mesh.hold_z, a quarter model's symmetry planes) do
not remove is removed by holding as few lateral support DOFs as remove it: a lateral
translation by the lateral DOFs of the support node nearest the support's centroid, a rotation
about the push axis by one lateral DOF of the node farthest from it (the component the rotation
moves most).  Greedy over those candidates, then every other support node, each DOF taken only
if it removes a rigid mode that is still free.

Why the forces do not depend on this choice: the held DOFs are a statically determinate set
against the rigid modes (as many as the modes they remove, independent), and every load on the
body other than them is the support's and the plate's axial forces, which have no lateral
resultant and no moment about the push axis (the plate, when free, carries no lateral force).
Equilibrium of the whole body then leaves each held DOF a zero reaction, so holding it changes
no stress: another choice moves the body by a rigid motion and nothing else.  Quasi-static this
is exact; with inertia a rigid motion costs its mass times its acceleration, which is zero when
the held node does not move in the exact solution, as the centroid's node of a symmetric
specimen does not (tested: two choices give the same forces; the held reactions are zero).
"""
from __future__ import annotations

import numpy as np


def rigid_modes(coords: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """(n_nodes, dim, n_modes) rigid-body modes: translations, then rotations about the centre."""
    n, d = coords.shape
    r = coords - centre
    modes = [np.zeros((n, d)) for _ in range(d)]
    for a in range(d):
        modes[a][:, a] = 1.0
    if d == 2:
        rot = np.zeros((n, 2))
        rot[:, 0], rot[:, 1] = -r[:, 1], r[:, 0]
        modes.append(rot)
    else:
        for a in range(3):
            e = np.zeros(3)
            e[a] = 1.0
            modes.append(np.cross(e, r))
    return np.stack(modes, axis=-1)


def _free_modes(R: np.ndarray, held: np.ndarray, scale: float) -> np.ndarray:
    """Basis (n_modes, k) of the rigid modes the held DOFs leave free."""
    A = R[held]
    if A.size == 0:
        return np.eye(R.shape[1])
    _, s, Vt = np.linalg.svd(A, full_matrices=True)
    rank = int(np.sum(s > 1e-9 * scale))
    return Vt[rank:].T


def rigid_holds(coords: np.ndarray, support: np.ndarray, axis: int, mask: np.ndarray) -> list[tuple[int, int]]:
    """[(node, axis)] of the lateral support DOFs to hold, given the (n_nodes, dim) mask of the
    DOFs the other constraints hold."""
    d = coords.shape[1]
    centre = coords[support].mean(axis=0)
    scale = float(np.ptp(coords, axis=0).max()) or 1.0
    R = rigid_modes(coords, centre).reshape(-1, d + (1 if d == 2 else 3))
    R[:, d:] /= scale  # rotations in units of the body's size: comparable with translations
    held = np.flatnonzero(mask.ravel())
    N = _free_modes(R, held, 1.0)
    if N.shape[1] == 0:
        return []
    lateral = [a for a in range(d) if a != axis and not mask[:, a].all()]
    dist = np.linalg.norm((coords[support] - centre)[:, lateral], axis=1) if lateral else np.zeros(len(support))
    near, far = support[np.argmin(dist)], support[np.argmax(dist)]
    order = [near, far] + [int(n) for n in support[np.argsort(dist)] if n not in (near, far)]
    out = []
    for node in order:
        # the components the free modes move most at this node first
        comps = sorted(lateral, key=lambda a: -float(np.abs(R[node * d + a] @ N).max()))
        for a in comps:
            if mask[node, a]:
                continue
            if float(np.abs(R[node * d + a] @ N).max()) <= 1e-6:
                continue
            out.append((int(node), int(a)))
            held = np.append(held, node * d + a)
            N = _free_modes(R, held, 1.0)
            if N.shape[1] == 0:
                return out
    return out  # pragma: no cover - every support node's lateral DOFs remove every free mode
