"""Many forward runs of one scene with different uniform materials, through the batched kernel.

All parameter sets share the mesh, protocol, effects, integrator and output sampling; each
has its own E, c1, c2, Poisson ratio and density.  Systems are set up per set in numpy, then
one parallel call (prange over the sets) runs every time loop.  Each set runs on one thread
from start to end, so the numbers do not depend on the thread count.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numba
import numpy as np

from . import kernels
from .errors import InputError
from .integrators import semi_implicit as si
from .integrators.plan import checked_times, output_times, phases, ramped
from .material import ElementMaterial
from .mesh import STRAIN_I, STRAIN_J, worst_volume_ratio
from .scene import Scene
from .simulate import resolve_method

MATERIAL_KEYS = ("E", "c1", "c2", "poisson", "density")


@dataclass
class BatchResult:
    times: np.ndarray  # (nt,) [s]
    bottom_nodes: np.ndarray  # (nb,)
    forces: np.ndarray  # (B, nt, nb, dim) [N]
    u_final: np.ndarray  # (B, n_nodes, dim) [m]
    method: str
    wall_time: float  # whole batch [s]
    ok: np.ndarray  # (B,) bool: finite results, no inverted element at the end
    errors: list  # (B,) reason when not ok, else None


def _material_for(scene: Scene, p: dict) -> ElementMaterial:
    ne = scene.mesh.n_elem
    base = scene.raw["material"]
    vals = {k: float(p.get(k, base[k])) for k in MATERIAL_KEYS}
    return ElementMaterial(E=np.full(ne, vals["E"]), c1=np.full(ne, vals["c1"]), c2=np.full(ne, vals["c2"]),
                           nu=np.full(ne, vals["poisson"]), rho=np.full(ne, vals["density"]))


def simulate_batch(scene: Scene, params: list[dict], threads: int | None = None) -> BatchResult:
    """Run `scene` once per dict of material values (keys from MATERIAL_KEYS)."""
    if not params:
        raise InputError("params", "need at least one parameter set")
    if scene.raw["material"]["layers"]:
        raise InputError("material.layers", "batched runs vary a uniform material; layers are not supported")
    scene, method = resolve_method(scene)
    if method not in ("semi-implicit", "quasi-static", "closed-form"):
        raise InputError("integrator.method", f"batched runs support semi-implicit and quasi-static (got {method})")
    inertia = scene.effects.inertia
    if method == "closed-form":
        method = "quasi-static"  # the batched kernel; exact for uniform bodies as well
    t0 = time.perf_counter()
    m = scene.mesh
    base = phases(scene)
    plist = ramped(base, si.RAMP_LEVELS if inertia else 0)
    B = len(params)
    coefs, masses, invs, idx = [], [], [], None
    ops = si.DenseOperators(scene)  # one uniform group for every set: blocks are shared
    for p in params:
        sc = replace(scene, material=_material_for(scene, p))
        coef = si.phase_coefficients(sc, plist, scene.integrator.iv_update, si.balance_for(sc, inertia, min(ph.dt for ph in base)))
        mass = si.lumped_mass(sc) if inertia else None
        coefs.append(coef)
        masses.append(mass if inertia else np.zeros(0))
        cache: dict = {}
        inv, idx = si.stack_factors([ops.factor(ph, coef[i], mass, cache) for i, ph in enumerate(plist)])
        invs.append(inv)
    args = si.pack(scene, plist, coefs[0], [np.zeros((1, 1))])
    ph_nsteps, ph_dt, ph_rec, ph_recoff, ph_cont, _, ph_free_ptr, ph_free, _, _, ph_vc, ph_gc0, ph_omega = args
    flow = scene.effects.plastic_flow
    ne, ns, ndof = m.n_elem, m.n_strain, m.n_dof
    nt = 1 + sum(p.n_out for p in plist)
    bdofs = (m.bottom_nodes[:, None] * m.dim + np.arange(m.dim)).ravel()
    u = np.zeros((B, ndof))
    v = np.zeros((B, ndof))
    thD = np.zeros((B, ne if flow else 0))
    epD = np.zeros((B, ne if flow else 0, ns))
    t_out = np.zeros((B, nt))
    f_out = np.zeros((B, nt, len(bdofs)))
    u_out = np.zeros((B, 0, ndof))
    old = numba.get_num_threads()
    if threads is not None:
        numba.set_num_threads(max(1, min(threads, numba.config.NUMBA_NUM_THREADS)))
    try:
        kernels._run_implicit_batch(m.conn, m.grads, m.vol, STRAIN_I[m.dim], STRAIN_J[m.dim],
                                    np.stack(masses), flow, ph_nsteps, ph_dt, ph_rec, ph_recoff, ph_cont,
                                    np.stack(coefs), ph_free_ptr, ph_free, np.stack(invs), idx,
                                    ph_vc, ph_gc0, ph_omega, True, bdofs, u, v, thD, epD, t_out, f_out, u_out)
    finally:
        numba.set_num_threads(old)
    times = checked_times(t_out[0], output_times(base))
    ok = np.all(np.isfinite(f_out), axis=(1, 2)) & np.all(np.isfinite(u), axis=1)
    errors = [None if o else "non-finite result (unstable run)" for o in ok]
    for b in np.flatnonzero(ok):
        e, det = worst_volume_ratio(m, u[b])
        if det <= 0:
            ok[b] = False
            errors[b] = f"element {e} inverted at t = {times[-1]:g} s (det(I + grad u) = {det:.3g})"
    return BatchResult(times=times, bottom_nodes=m.bottom_nodes, forces=f_out.reshape(B, nt, -1, m.dim),
                       u_final=u.reshape(B, -1, m.dim), method=method, wall_time=time.perf_counter() - t0, ok=ok,
                       errors=errors)
