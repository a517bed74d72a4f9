"""The sparse solver's steps with a rigid plate: force control and a unilateral plate.

The plate is rigid: all its axial DOFs T share one displacement w along the push direction n,
u_T = n w, while its lateral DOFs are held (bonded) or free.  Each step of the semi-implicit /
quasi-static scheme (kernels.implicit) is taken over the free DOFs of the release set
L = I + T with v_T = n v_w, and condensed onto I (the plate's DOFs held) and the one unknown
v_w, so the factorisation of the push phase's matrix S_II serves every step:

    S_II v_I + g_I v_w = r_I,   g_I^T v_I + g_TT v_w = n^T r_T + F
    (g = S_LL e, e = n on T, 0 on I: g_I = S_IT n, g_TT = n^T S_TT n)

so with S_II x1 = r_I and S_II x2 = g_I (once per step size), v_w = (n^T r_T + F - g_I^T x1) /
(g_TT - g_I^T x2) and v_I = x1 - x2 v_w.  F is the force the plate applies on the body, over the
step as the scheme's balance takes it (its mean, or its end value).

Displacement control sets v_w = (d(t_n+1) - w_n) / dt (the position is tracked exactly) and the
plate's force follows from the same equations, F = g_I^T v_I + g_TT v_w - n^T r_T.  A unilateral
plate lifts off when that force would be a pull (below -TENSION_TOL of the largest force so
far): the step is retaken at F = 0, and the plate stays off (the body recovers free under a
massless plate at zero force, its face kept flat) until the body's free position would pass
the plate's path, when the step is taken under displacement control again.  Contact is thus
resolved to one step.

Stepped from Python around the factor's solve (LDL^T, PARDISO or SuperLU as the sparse solver
chooses), calling the same compiled _begin / _end as the standard loop.
"""
from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from ..kernels import implicit as ki
from ..kernels import ldl
from ..solvers import common, sparse
from ..solvers.base import SetOutput, SetStats

TENSION_TOL = 1e-9


class _Factor:
    """S_II of one step size, with the condensation vectors of the rigid plate."""

    def __init__(self, plan, coef, mass, dt, backend, posI, posT, direction):
        fsI = sparse.free_system(plan, 0)
        fsL = sparse.free_system(plan, 1)
        a2 = sparse.mode_a2(coef)
        self.fs = fsI
        dataI = fsI.data(a2, None if mass is None else mass[fsI.free] / dt)
        self.pat = None
        if backend == "ldl":
            self.Li, self.Lx, self.Dinv = sparse.ldl_factor(fsI, dataI, "rigid plate")
            self.y = np.empty(fsI.n)
        elif backend == "pardiso":
            from ..solvers import pardiso
            self.pat = pardiso.PardisoPattern(fsI.indptr, fsI.indices, "rigid plate")
            self.pat.factor("S", dataI)
        else:
            self.lib = sparse._LibraryFactor(fsI.csr(dataI), "superlu", "rigid plate")
        self.backend = backend
        SL = fsL.csr(fsL.data(a2, None if mass is None else mass[fsL.free] / dt))
        e = np.zeros(fsL.n)
        e[posT] = direction
        g = SL @ e
        self.gI = np.ascontiguousarray(g[posI])
        self.gTT = float(e @ g)
        self.x2 = np.empty(fsI.n)
        self.solve(self.gI, self.x2)
        self.denom = self.gTT - float(self.gI @ self.x2)

    def solve(self, b, x):
        if self.backend == "ldl":
            sy = self.fs.ldl
            ldl._solve(sy.Lp, self.Li, self.Lx, self.Dinv, sy.perm, b, x, self.y)
        elif self.pat is not None:
            self.pat.solve("S", b, x)
        else:
            self.lib.solve(b, x)

    def close(self):
        if self.pat is not None:
            self.pat.close()


def _controls(plan, segs):
    """Per segment: (control, a, rate) with the plate position (displacement control, [m]) or
    its force (force control, [N]) at the segment start, and its rate."""
    out = []
    direction = plan.scene.boundary.direction
    pd0 = plan.plate_dofs[0]
    for s in segs:
        p = next(p for p in plan.phases if p.t0 - 1e-12 * max(1.0, p.t0) <= s.t0 < p.t0 + p.duration)
        if p.control == "force":
            F0, Fr = p.force
            out.append(("force", F0 + Fr * (s.t0 - p.t0), Fr))
        else:
            out.append(("displacement", direction * s.gc0[pd0], direction * s.vc[pd0]))
    return out


def run_set(plan, material, out: SetOutput) -> SetStats:
    """One material with a rigid plate (see solvers.base)."""
    backend = sparse.choose_backend(plan)
    mass = common.lumped_mass(plan, material) if plan.inertia else None
    bal = common.balance(plan, material)

    def segments(segs, coef, f_out, u_out):
        rec = common.Record(plan.record_dofs, np.zeros(len(plan.times)), f_out, u_out, out.rows)
        stats = _run(plan, material, segs, coef, mass, out.extrapolate, rec, backend, bal)
        return rec.t_out, stats

    return common.run_stepped(plan, material, out, segments, label=f"sparse ({backend}, rigid plate)")


def _run(plan, material, segs, coef, mass, extrapolate, rec, backend, bal) -> dict:
    tab = plan.scene.protocol.table
    unilateral = tab.contact == "unilateral"
    mdl = common.Model(coef, plan.elem_region, material.slots(plan.effects)[0])
    controls = _controls(plan, segs)
    L = plan.free_sets[1]
    loose = [replace(s, free=L, free_id=1) for s in segs]  # every step over I + T (u_T = n w)
    steps = common.steps_arrays(plan, loose)
    st = common.state(plan, material)
    mesh = plan.mesh
    w = ki.work(mesh.n_elem, mesh.n_dof, mesh.dim, len(L))
    geo = common.geometry(mesh)
    m = mass if mass is not None else np.zeros(0)
    direction = float(plan.scene.boundary.direction)
    posI = np.searchsorted(L, plan.free_sets[0])
    posT = np.searchsorted(L, plan.plate_dofs)
    pd0 = int(plan.plate_dofs[0])
    stats = dict(backend=backend, factorizations=0, factor_time_s=0.0, contact_events=[])
    facs: dict = {}
    nI = len(posI)
    x1 = np.empty(nI)
    lifted = False
    peak = 0.0
    ki._initial(geo, mdl, st, rec, w)
    t = 0.0
    dt_prev = 1.0
    io = 1
    try:
        for s, seg in enumerate(loose):
            dt = seg.dt
            if dt not in facs:
                t0 = time.perf_counter()
                facs[dt] = _Factor(plan, mdl.coef[s], mass, dt, backend, posI, posT, direction)
                stats["factorizations"] += 1
                stats["factor_time_s"] += time.perf_counter() - t0
            fac = facs[dt]
            kind, a, rate = controls[s]
            rhs, sol = w.rhs[: len(L)], w.sol[: len(L)]
            for n in range(seg.n_steps):
                ki._begin(geo, mdl, steps, m, s, n, st, w)
                rI = rhs[posI]
                rT = direction * float(rhs[posT].sum())
                fac.solve(rI, x1)
                gx1 = float(fac.gI @ x1)
                if kind == "force":
                    tau = (n + 0.5) * dt if bal == "mean" else (n + 1) * dt
                    vw = (rT + a + rate * tau - gx1) / fac.denom
                else:
                    w_n = direction * st.u[pd0]
                    d_end = a + rate * (n + 1) * dt
                    vw = (d_end - w_n) / dt
                    if unilateral:
                        if not lifted:
                            Fp = gx1 - float(fac.gI @ fac.x2) * vw + fac.gTT * vw - rT
                            peak = max(peak, abs(Fp))
                            if Fp < -TENSION_TOL * peak:
                                lifted = True
                                stats["contact_events"].append((t + n * dt, "lift-off"))
                        if lifted:
                            v_free = (rT - gx1) / fac.denom
                            if w_n + dt * v_free <= d_end:  # the plate reaches the body's face
                                lifted = False
                                stats["contact_events"].append((t + (n + 1) * dt, "contact"))
                            else:
                                vw = v_free
                sol[posI] = x1 - fac.x2 * vw
                sol[posT] = direction * vw
                io = ki._end(geo, mdl, steps, s, n, extrapolate, st, rec, w, io, t, dt_prev)
                dt_prev = dt
            t += seg.n_steps * dt
    finally:
        for f in facs.values():
            f.close()
    return stats
