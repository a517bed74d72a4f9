"""Semi-implicit (inertia on) and quasi-static (inertia off) time stepping.

Velocities are implicit: each step solves (M/dt + G_ff) v_f = M v_f^n/dt - F,
G = sum_e (a2_lambda J_lambda^e + a2_mu J_mu^e), with the internal variables
updated exactly (model notes section 3).  The model is linear and each phase
has a fixed step, so the matrix is factored once per phase and step size.
Two solvers compute the same steps: "modal" (uniform bodies, modal.py: one
eigendecomposition diagonalises every step size) and "dense" (any body: element
kernels and a dense inverse per phase and step size; the free-DOF count of the
meshes this tool targets is a few hundred to a few thousand).
"""
from __future__ import annotations

import math
import time

import numpy as np
import scipy.linalg.lapack

from .. import kernels
from ..errors import InputError, SimulationError
from ..material import step_coefficients
from ..mesh import STRAIN_I, STRAIN_J
from ..result import SimResult
from ..scene import Scene
from . import modal
from .plan import Phase, phases, ramped
from .state import allocate, to_result

MAX_DENSE_FREE = 6000


def lumped_mass(scene: Scene, scaling: float = 1.0) -> np.ndarray:
    """(ndof,) lumped nodal masses [kg]: rho * V / nen per element, shared by its nodes."""
    m = scene.mesh
    node = np.zeros(m.n_nodes)
    rho = scene.material.rho * scaling
    np.add.at(node, m.conn.ravel(), np.repeat(rho * m.vol / (m.dim + 1), m.dim + 1))
    return np.repeat(node, m.dim)


def balance_for(scene: Scene, inertia: bool, dt: float) -> str:
    """Impulse ("mean") balance, except for quasi-static bodies whose instantaneous response
    is stiff for the step: where kap dt / eta > 2 the mean balance has a negative
    amplification (it rings after a release), so equilibrium is taken at the step end."""
    if inertia:
        return "mean"
    k, k1, k2 = scene.material.modes(scene.effects)
    c = step_coefficients(k, k1, k2, dt)
    kap, eta = c[4], c[5]
    with np.errstate(divide="ignore", invalid="ignore"):
        x = np.where(kap > 0, kap * dt / eta, 0.0)
    return "end" if np.any(x > 2) else "mean"


def phase_coefficients(scene: Scene, plist: list[Phase], iv_update: str, balance: str = "mean") -> np.ndarray:
    """(n_phase, 2, N_COEF, ne) coefficients for each phase's step (computed per material group)."""
    first, group = scene.material.groups
    k, k1, k2 = (a[:, first] for a in scene.material.modes(scene.effects))
    dts = np.array([p.dt for p in plist])[:, None, None]
    out = step_coefficients(k[None], k1[None], k2[None], dts, iv_update, balance=balance)  # (N_COEF, nph, 2, G)
    return np.ascontiguousarray(np.transpose(out, (1, 2, 0, 3))[..., group])


class DenseOperators:
    """Free-DOF blocks of J_lambda and J_mu per material group, built once per run
    (or once per batch: they depend on the grouping of elements, not on the values).

    Elements with equal parameters share every step coefficient, so the
    system matrix of any step is a short sum over groups (one group for a
    uniform body, one per layer otherwise)."""

    def __init__(self, scene: Scene):
        self.first, self.group = scene.material.groups
        self.mesh = scene.mesh
        self._cache: dict[bytes, list] = {}

    def blocks(self, free: np.ndarray):
        key = free.tobytes()
        if key not in self._cache:
            out = []
            for g in range(len(self.first)):
                w = (self.group == g).astype(float)
                Jl = self.mesh.assemble(w, 0.0)[free][:, free].toarray()
                Jm = self.mesh.assemble(0.0, w)[free][:, free].toarray()
                out.append((Jl, Jm))
            self._cache[key] = out
        return self._cache[key]

    def factor(self, p: Phase, coef: np.ndarray, mass: np.ndarray | None, cache: dict) -> np.ndarray:
        """Inverse of (M/dt + G)_ff for one phase (via its Cholesky factor, which also
        checks that the matrix is positive definite).  `cache` belongs to one material:
        phases with the same free set and step (push and keep) share an inverse."""
        nf = len(p.free)
        if nf > MAX_DENSE_FREE:
            raise SimulationError(f"{nf} free DOFs exceed the dense-solver limit {MAX_DENSE_FREE}; "
                                  "use a coarser mesh")
        key = (p.free.tobytes(), p.dt, mass is not None)
        if key in cache:
            return cache[key]
        S = np.zeros((nf, nf))
        for g, (Jl, Jm) in enumerate(self.blocks(p.free)):
            e = self.first[g]
            S += coef[0, 1, e] * Jl + coef[1, 1, e] * Jm
        if mass is not None:
            S[np.diag_indices(nf)] += mass[p.free] / p.dt
        c, info = scipy.linalg.lapack.dpotrf(S, lower=1)
        if info == 0:
            inv, info = scipy.linalg.lapack.dpotri(c, lower=1)
        if info != 0:
            raise SimulationError(f"phase {p.name}: system matrix is not positive definite "
                                  "(degenerate material)")
        inv = np.tril(inv) + np.tril(inv, -1).T
        cache[key] = inv
        return inv


RAMP_LEVELS = 6
FINE_PER_RETARDATION = 8  # fine start steps <= c1/E / 8
FINE_RETARDATIONS = 6  # ... for 6 c1/E after each phase start (the lag has decayed to 0.25 %)


def start_grading(material, effects) -> tuple[float, float]:
    """(fine_step, fine_time) [s] of the graded phase start (plan.ramped): resolve the body's
    shortest Voigt retardation time c1/E, cover its longest."""
    if not effects.voigt_viscosity:
        return math.inf, 0.0
    tau = material.c1 / material.E
    return float(tau.min()) / FINE_PER_RETARDATION, FINE_RETARDATIONS * float(tau.max())


def run(scene: Scene, inertia: bool, extrapolate: bool = True, ramp: int | None = None) -> SimResult:
    t_start = time.perf_counter()
    m = scene.mesh
    base = phases(scene)
    ramp = (RAMP_LEVELS if inertia else 0) if ramp is None else ramp
    fine_step, fine_time = start_grading(scene.material, scene.effects)
    plist = ramped(base, ramp, fine_step, fine_time)
    iv = scene.integrator.iv_update
    balance = balance_for(scene, inertia, min(p.dt for p in base))
    coef = phase_coefficients(scene, plist, iv, balance)
    solver = resolve_solver(scene, base)
    a = allocate(scene, plist)
    if solver == "modal":
        modal.run(scene, base, plist, coef, inertia, extrapolate, a)
    else:
        mass = lumped_mass(scene) if inertia else None
        ops = DenseOperators(scene)
        cache: dict = {}
        Ls = [ops.factor(p, coef[i], mass, cache) for i, p in enumerate(plist)]
        args = pack(scene, plist, coef, Ls)
        kernels._run_implicit(m.conn, m.grads, m.vol, STRAIN_I[m.dim], STRAIN_J[m.dim],
                              mass if inertia else np.zeros(0), scene.effects.plastic_flow, *args, extrapolate,
                              a.bdofs, *a.kernel_tail())
    if not np.all(np.isfinite(a.f_out)):
        raise SimulationError("non-finite force in the semi-implicit run")
    start = f"start ramp levels={ramp}, fine steps <= {fine_step:.3g} s for {fine_time:.3g} s" if ramp else \
        "no graded start"
    return to_result(scene, a, base, "semi-implicit" if inertia else "quasi-static", sum(p.n_steps for p in plist),
                     time.perf_counter() - t_start,
                     [f"solver={solver}", f"iv_update={iv}", start, f"balance={balance}"])


def resolve_solver(scene: Scene, base: list[Phase]) -> str:
    """'modal' or 'dense' for this scene (integrator.solver; 'auto' takes modal where it applies)."""
    want = scene.integrator.solver
    if want == "dense":
        return "dense"
    why = modal.eligible(scene, base)
    if why is None:
        return "modal"
    if want == "modal":
        raise InputError("integrator.solver", f"'modal' needs a uniform body ({why}); use 'dense' or 'auto'")
    return "dense"


def pack(scene: Scene, plist: list[Phase], coef: np.ndarray, Ls: list[np.ndarray] | None):
    """Phase arrays in the order the kernels take them (after mass, flow)."""
    ph_nsteps = np.array([p.n_steps for p in plist], np.int64)
    ph_dt = np.array([p.dt for p in plist])
    ph_rec = np.array([p.rec for p in plist], np.int64)
    ph_recoff = np.array([p.rec_off for p in plist], np.int64)
    ph_cont = np.array([p.cont for p in plist], np.bool_)
    ph_free_ptr = np.cumsum([0] + [len(p.free) for p in plist]).astype(np.int64)
    ph_free = np.concatenate([p.free for p in plist]).astype(np.int64)
    ph_vc = np.stack([p.vc for p in plist])
    ph_gc0 = np.stack([p.gc0 for p in plist])
    ph_omega = np.full(len(plist), scene.effects.omega if scene.effects.constraints == "lagrange" else 0.0)
    if Ls is None:
        return ph_nsteps, ph_dt, ph_rec, ph_recoff, ph_cont, coef, ph_free_ptr, ph_free, ph_vc, ph_gc0, ph_omega
    ph_L, ph_Lidx = stack_factors(Ls)
    return (ph_nsteps, ph_dt, ph_rec, ph_recoff, ph_cont, coef, ph_free_ptr, ph_free, ph_L, ph_Lidx,
            ph_vc, ph_gc0, ph_omega)


def stack_factors(Ls: list[np.ndarray]):
    """Zero-padded stack (n_unique, nmax, nmax) of the distinct per-phase inverses and the
    index of each phase's.  Phases that share a step and a free set share one matrix
    (DenseOperators returns the same array), which keeps a chunk's memory down."""
    uniq, idx, seen = [], [], {}
    for L in Ls:
        if id(L) not in seen:
            seen[id(L)] = len(uniq)
            uniq.append(L)
        idx.append(seen[id(L)])
    nmax = max(L.shape[0] for L in uniq)
    out = np.zeros((len(uniq), nmax, nmax))
    for i, L in enumerate(uniq):
        n = L.shape[0]
        out[i, :n, :n] = L
    return out, np.array(idx, np.int64)
