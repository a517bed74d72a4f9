"""Many forward runs of one scene with different uniform materials, through the batched kernel.

All parameter sets share the mesh, protocol, effects, integrator and output sampling; each
has its own E, c1, c2, Poisson ratio and density.  Systems are set up per set in numpy (the
modal bases, one per distinct Poisson ratio, in a thread pool), then one parallel call
(prange over the sets) runs every time loop, or on one thread a loop of the serial kernel.
Each set runs on one thread from start to end, so the numbers do not depend on the thread
count, and they equal single runs bit for bit.
"""
from __future__ import annotations

import contextlib
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace

import numba
import numpy as np

from . import kernels, modal_kernels
from ._cache import one_blas_thread
from .errors import InputError
from .integrators import modal
from .integrators import semi_implicit as si
from .integrators.plan import NEVER, checked_times, output_times, phases, ramped, top_y_dofs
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
    B = len(params)
    mats = [_material_for(scene, p) for p in params]
    scenes = [replace(scene, material=mat) for mat in mats]
    nt = 1 + sum(p.n_out for p in base)
    bdofs = (m.bottom_nodes[:, None] * m.dim + np.arange(m.dim)).ravel()
    plans = [ramped(base, si.RAMP_LEVELS if inertia else 0, *si.start_grading(mat, scene.effects)) for mat in mats]
    coefs = [si.phase_coefficients(sc, pl, scene.integrator.iv_update,
                                   si.balance_for(sc, inertia, min(ph.dt for ph in base)))
             for sc, pl in zip(scenes, plans)]
    t_out = np.zeros((B, nt))
    f_out = np.zeros((B, nt, len(bdofs)))
    # threads = 1 never touches numba's thread pool (even asking its size starts it), so a
    # sweep worker that runs batches one thread each can be forked safely
    nthreads = 1 if threads == 1 else max(1, min(threads or numba.get_num_threads(), numba.config.NUMBA_NUM_THREADS))
    with _numba_threads(nthreads):
        if si.resolve_solver(scene, base) == "modal":
            u = _modal_batch(scenes, base, plans, coefs, inertia, bdofs, t_out, f_out, nthreads)
        else:
            u = _dense_batch(scenes, plans, coefs, inertia, bdofs, t_out, f_out, nthreads)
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


@contextlib.contextmanager
def _numba_threads(n: int):
    if n <= 1:
        yield
        return
    old = numba.get_num_threads()
    numba.set_num_threads(n)
    try:
        yield
    finally:
        numba.set_num_threads(old)


def _modal_batch(scenes, base, plans, coefs, inertia, bdofs, t_out, f_out, nthreads) -> np.ndarray:
    """Every set through modal_kernels._run_modal_batch; returns u_final (B, ndof)."""
    B = len(scenes)
    sc0 = scenes[0]
    # eigendecompositions release the GIL: one per distinct Poisson ratio, spread over the
    # threads.  BLAS is pinned around the pool: the limit is process-wide, so per-thread
    # contexts alone would undo each other.
    with one_blas_thread(), ThreadPoolExecutor(max_workers=nthreads) as pool:
        uniq = {float(sc.material.nu[0]): sc for sc in scenes}
        done = dict(zip(uniq, pool.map(lambda sc: modal.basis(sc, base[0].free, top_y_dofs(sc), bdofs),
                                       uniq.values())))
    bases = [done[float(sc.material.nu[0])] for sc in scenes]
    rho = np.array([float(sc.material.rho[0]) if inertia else 0.0 for sc in scenes])
    per = [modal.phase_arrays(sc, pl, modal.scalar_coefficients(sc, c), b, r)
           for sc, pl, c, b, r in zip(scenes, plans, coefs, bases, rho)]
    stacked = [_pad_stack([a[i] for a in per], fill) for i, fill in enumerate(_PHASE_FILL)]
    b0 = bases[0]
    nI, nT = len(b0.I), len(b0.T)
    nt = t_out.shape[1]
    z = np.zeros
    q, p, om = z((B, nI)), z((B, nI)), z((B, nI))
    uT, vT, wT = z((B, nT)), z((B, nT)), z((B, nT))
    sig, sigT = np.empty((B, nt, nI)), np.empty((B, nt, nT))
    args = (np.stack([b.lam for b in bases]), np.stack([b.BTt for b in bases]), np.stack([b.KTT for b in bases]),
            b0.mT, rho, sc0.effects.plastic_flow, *stacked, True, q, p, om, uT, vT, wT, t_out, sig, sigT,
            z((B, 0, nI)), z((B, 0, nT)))
    if nthreads > 1:
        modal_kernels._run_modal_batch(*args)
    else:
        # one thread (sweep workers): the serial kernel set by set gives the same bits, and a
        # fresh worker process then never loads the parallel kernel or starts numba's pool
        shared = {3, 5, 6 + len(stacked)}  # mT, flow, extrap: the rest has the set on axis 0
        for i in range(B):
            modal_kernels._run_modal(*(a if k in shared else a[i] for k, a in enumerate(args)))
    u = np.zeros((B, sc0.mesh.n_dof))
    with one_blas_thread():
        for i, b in enumerate(bases):
            f_out[i] = b.forces(sig[i], sigT[i])
            b.nodal(q[i:i + 1], u[i:i + 1])
            u[i, b.T] = uT[i]
    return u


# padding of each phase array of modal.phase_arrays: zero-step phases that never record
_PHASE_FILL = (0, 1.0, NEVER, 0, False, 0.0, False, 0.0, 0, 0.0, 0.0, 0.0)


def _pad_stack(arrays: list[np.ndarray], fill) -> np.ndarray:
    """Stack along a new axis 0, padding axis 0 of each to the longest with `fill`."""
    n = max(a.shape[0] for a in arrays)
    out = np.full((len(arrays), n) + arrays[0].shape[1:], fill, dtype=arrays[0].dtype)
    for i, a in enumerate(arrays):
        out[i, :a.shape[0]] = a
    return out


def _dense_batch(scenes, plans, coefs, inertia, bdofs, t_out, f_out, nthreads) -> np.ndarray:
    """Sets grouped by their step plan (the graded start depends on c1/E), each group through
    kernels._run_implicit_batch; returns u_final (B, ndof)."""
    sc0 = scenes[0]
    m = sc0.mesh
    flow = sc0.effects.plastic_flow
    ne, ns, ndof = m.n_elem, m.n_strain, m.n_dof
    u = np.zeros((len(scenes), ndof))
    ops = si.DenseOperators(sc0)  # one uniform group for every set: blocks are shared
    groups: dict = {}
    for i, pl in enumerate(plans):
        groups.setdefault(tuple((ph.n_steps, ph.duration) for ph in pl), []).append(i)
    for idx in groups.values():
        plist = plans[idx[0]]
        masses, invs, fidx = [], [], None
        for i in idx:
            mass = si.lumped_mass(scenes[i]) if inertia else None
            masses.append(mass if inertia else np.zeros(0))
            cache: dict = {}
            inv, fidx = si.stack_factors([ops.factor(ph, coefs[i][k], mass, cache) for k, ph in enumerate(plist)])
            invs.append(inv)
        args = si.pack(sc0, plist, coefs[idx[0]], [np.zeros((1, 1))])
        ph_nsteps, ph_dt, ph_rec, ph_recoff, ph_cont, _, ph_free_ptr, ph_free, _, _, ph_vc, ph_gc0, ph_omega = args
        G = len(idx)
        ug = np.zeros((G, ndof))
        tg = np.zeros((G,) + t_out.shape[1:])
        fg = np.zeros((G,) + f_out.shape[1:])
        args = (m.conn, m.grads, m.vol, STRAIN_I[m.dim], STRAIN_J[m.dim], np.stack(masses), flow, ph_nsteps, ph_dt,
                ph_rec, ph_recoff, ph_cont, np.stack([coefs[i] for i in idx]), ph_free_ptr, ph_free, np.stack(invs),
                fidx, ph_vc, ph_gc0, ph_omega, True, bdofs, ug, np.zeros((G, ndof)),
                np.zeros((G, ne if flow else 0)), np.zeros((G, ne if flow else 0, ns)), tg, fg, np.zeros((G, 0, ndof)))
        if nthreads > 1:
            kernels._run_implicit_batch(*args)
        else:
            per_set = {5, 12, 15} | set(range(22, len(args)))  # mass, coef, inverses, state and outputs
            for g in range(G):
                kernels._run_implicit(*(a[g] if k in per_set else a for k, a in enumerate(args)))
        u[idx], t_out[idx], f_out[idx] = ug, tg, fg
    return u
