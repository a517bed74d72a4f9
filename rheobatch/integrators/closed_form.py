"""Closed form for uniform, quasi-static scenes (model notes section 5).

For a uniform material the deformation pattern is the elastic one, phi (the
solution for a unit downward top displacement), scaled in time.  With s(t) the
dashpot amplitude, the nodal force is F(t) = (c2/E) ds/dt K phi.  During
release the body is stress free: s is frozen and the Voigt part recovers at
rate E/c1.  Kelvin-Voigt (no flow): F = (d + (c1/E) d') K phi.
"""
from __future__ import annotations

import time

import numpy as np
import scipy.linalg.lapack
from scipy.sparse.linalg import spsolve

from .._cache import LRU, mesh_key, one_blas_thread
from ..errors import InputError, SimulationError
from ..result import SimResult
from ..scene import Scene
from . import modal
from .plan import free_dofs, output_times, phases, top_y_dofs

DENSE_MAX = 3000  # free DOFs up to which a dense Cholesky beats the sparse LU here
PATTERN_CACHE = LRU(16)


def unit_pattern(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """(phi (ndof,), K1 phi (ndof,)): quasi-static elastic displacement for a unit downward top
    displacement, and its nodal force for E = 1 Pa.  Both depend only on the mesh and the
    Poisson ratio, so they are cached per process."""
    with one_blas_thread():
        return PATTERN_CACHE.get((mesh_key(scene), float(scene.material.nu[0])), lambda: _unit_pattern(scene))


def _unit_pattern(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    m = scene.mesh
    lam, mu = _lame_unit(scene)
    free = free_dofs(scene, top_y=True)
    ty = top_y_dofs(scene)
    phi = np.zeros(m.n_dof)
    phi[ty] = -1.0
    if len(free) <= DENSE_MAX:
        K = m.assemble_dense(lam, mu)
        Kf = K[free]
        rhs = Kf[:, ty].sum(axis=1)  # -K_fc phi_c with phi_c = -1 on the top face, 0 elsewhere
        phi[free] = _spd_solve(Kf[:, free], rhs, _even_basis(scene, free, ty))
    else:
        K = unit_stiffness(scene)
        rhs = -K[free][:, ty] @ phi[ty]
        phi[free] = spsolve(K[free][:, free].tocsc(), rhs)
    phi.flags.writeable = False
    Kphi = K @ phi
    Kphi.flags.writeable = False
    return phi, Kphi


def _even_basis(scene: Scene, free: np.ndarray, ty: np.ndarray):
    """(fixed, pair, image) positions in `free` of the x <-> z mirror of square boxes, or
    None; the pattern is even under it (its load is symmetric).  See modal._mirror."""
    perm = modal.MIRROR_CACHE.get((mesh_key(scene), free.tobytes(), ty.tobytes()),
                                  lambda: modal._mirror(scene.mesh, modal.unit_mass(scene), free, ty))
    return None if perm is None else modal.mirror_split(perm)


def _spd_solve(A: np.ndarray, b: np.ndarray, even) -> np.ndarray:
    """A x = b by Cholesky; on the even subspace (see modal.even_block) when there is one, a
    half-size solve and a quarter of the work."""
    if even is None:
        return _cholesky_solve(A, b)
    fixed, pair, image = even
    Ae, i1, i2, c = modal.even_block(A, fixed, pair, image)
    y = _cholesky_solve(Ae, c * (b[i1] + b[i2]))
    x = np.empty_like(b)
    x[i1] = c * y  # pairs: y / sqrt 2 at both ends
    x[i2] = c * y
    x[fixed] = y[:len(fixed)]  # fixed points: i1 = i2 and c = 1/2, so set them whole
    return x


def _cholesky_solve(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    c, info = scipy.linalg.lapack.dpotrf(A, lower=1)
    if info == 0:
        x, info = scipy.linalg.lapack.dpotrs(c, b, lower=1)
    if info != 0:
        raise SimulationError("the elastic stiffness is not positive definite (degenerate mesh or material)")
    return x


def unit_stiffness(scene: Scene):
    """K for E = 1 Pa: lambda(1, nu) J_lambda + mu(1, nu) J_mu (the mesh caches both)."""
    lam, mu = _lame_unit(scene)
    return (lam * scene.mesh.J_lambda + mu * scene.mesh.J_mu).tocsr()


def _lame_unit(scene: Scene):
    nu = float(scene.material.nu[0])
    return nu / ((1 + nu) * (1 - 2 * nu)), 1 / (2 * (1 + nu))


def amplitude(scene: Scene, t: np.ndarray):
    """(d(t), s(t), s'(t), w(t)): top displacement, dashpot amplitude, its rate, and the
    displacement amplitude of the pattern (all in m or m/s), at times t [s]."""
    mat, eff, pr = scene.material, scene.effects, scene.protocol
    E = mat.E[0]
    c1 = mat.c1[0] if eff.voigt_viscosity else 0.0
    V, tp, tk, d = pr.speed, pr.t_push, pr.t_keep, pr.depth
    t = np.asarray(t, float)
    push = t <= tp
    keep = (t > tp) & (t <= tp + tk)
    rel = t > tp + tk
    dd = np.where(push, V * t, d)
    w = dd.copy()
    if eff.plastic_flow:
        c2 = mat.c2[0]
        a = E / (c1 + c2)
        s_p = V * tp - (V / a) * (1 - a * c1 / E) * (-np.expm1(-a * tp))
        s = np.where(push, V * t - (V / a) * (1 - a * c1 / E) * (-np.expm1(-a * t)), 0.0)
        ds = np.where(push, V + (a * c1 * V / E - V) * np.exp(-a * t), 0.0)
        tau = t - tp
        s = np.where(keep | rel, d - (d - s_p) * np.exp(-a * np.minimum(tau, tk)), s)
        ds = np.where(keep, a * (d - s_p) * np.exp(-a * tau), ds)
        s_r = d - (d - s_p) * np.exp(-a * tk)
    else:
        s = np.zeros_like(t)
        ds = np.zeros_like(t)
        s_r = 0.0
    tr = t - tp - tk
    if c1 > 0:
        w = np.where(rel, s_r + (d - s_r) * np.exp(-(E / c1) * tr), w)
    else:
        w = np.where(rel, s_r, w)
    return dd, s, ds, w


def run(scene: Scene) -> SimResult:
    mat, eff = scene.material, scene.effects
    if not mat.uniform:
        raise InputError("integrator.method", "closed-form needs a uniform material (no layers)")
    if eff.constraints != "exact":
        raise InputError("integrator.method", "closed-form needs effects.constraints = 'exact'")
    t0 = time.perf_counter()
    m = scene.mesh
    plist = phases(scene)
    times = output_times(plist)
    phi, K1phi = unit_pattern(scene)
    E = mat.E[0]
    bd = (m.bottom_nodes[:, None] * m.dim + np.arange(m.dim)).ravel()
    Kb = K1phi[bd] * E  # K(E) phi at the bottom
    dd, s, ds, w = amplitude(scene, times)
    pr = scene.protocol
    # at a phase boundary the recorded value is the left limit (end of the phase)
    if eff.plastic_flow:
        amp = (mat.c2[0] / E) * ds
    else:
        c1 = mat.c1[0] if eff.voigt_viscosity else 0.0
        rate = np.where(times <= pr.t_push, pr.speed, 0.0)
        amp = np.where(times <= pr.t_push + pr.t_keep, dd + (c1 / E) * rate, 0.0)
    amp = np.where(times > pr.t_push + pr.t_keep, 0.0, amp)
    amp[0] = 0.0  # initial state at rest
    forces = amp[:, None] * Kb[None, :]
    disp = w[:, None] * phi[None, :]
    nt = len(times)
    return SimResult(
        times=times, bottom_nodes=m.bottom_nodes, forces=forces.reshape(nt, -1, m.dim),
        u_final=disp[-1].reshape(-1, m.dim),
        displacements=disp.reshape(nt, -1, m.dim) if scene.output.displacements else None,
        method="closed-form", effects=eff.as_dict(), dt=[], steps=0, wall_time=time.perf_counter() - t0,
        phases=[dict(name=p.name, t0=p.t0, duration=p.duration, n_steps=0) for p in plist],
        notes=["one elastic solve; exact for uniform quasi-static scenes"])
