"""Issue 24 §2: what a sparse tangent step costs against the primal step, per part, on one
mesh, in one process: the solve of p right-hand sides one at a time against one multi-RHS
solve on the step's factor (PARDISO nrhs = p; the numba LDL^T and SuperLU-LU sweeps), and the
tangents' element passes against the primal fused pass.

    python benchmarks/bench_tangent.py [--nodes 13] [--p 4] [--steps 200] [--backends pardiso ldl superlu]

CPU time (one thread), each loop compiled and warmed first, best of 3.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numba
import numpy as np
from threadpoolctl import threadpool_limits

sys.path.insert(0, str(Path(__file__).parent))
CLOCK = time.process_time


def _scene(nodes: int):
    import rheobatch as rb
    cube = rb.scene.preset_dict("paper-case-1")
    cube["integrator"] = {"dt": 0.5, "solver": "sparse"}
    cube["mesh"] = {"nodes": [nodes] * 3, "spacing": [0.04 / (nodes - 1)] * 3}
    return rb.from_dict(cube)


def _best(f, reps=3):
    tb = float("inf")
    for _ in range(reps):
        t = CLOCK()
        f()
        tb = min(tb, CLOCK() - t)
    return tb


def _solvers():
    from rheobatch.kernels import implicit as ki
    fac_solve, lu_solve, pds = ki._factor_solve, ki._lu_solve, ki._pardiso_solve
    multi = ki._tangent_solve

    @numba.njit
    def flush(junk):
        """Stream an array larger than the last-level cache: the factor leaves it, as it does
        between the solves of a run (the element passes stream the state)."""
        s = 0.0
        for i in range(junk.shape[0]):
            junk[i] += 1.0
            s += junk[i]
        return s

    @numba.njit
    def one(sol, fn, b, x, y, n, p, k, junk):
        for _ in range(k):
            flush(junk)
            for j in range(p):
                bj = b[j * n:(j + 1) * n]
                xj = x[j * n:(j + 1) * n]
                if sol.kind == ki.LDL:
                    fac_solve(sol.ldl, 0, bj, xj, y)
                elif sol.kind == ki.LU:
                    lu_solve(sol.lu, 0, bj, xj, y)
                else:
                    pds(sol.pds, fn, 0, bj, xj, n, 1)

    @numba.njit
    def many(sol, fn, b, x, y, n, p, k, junk):
        for _ in range(k):
            flush(junk)
            multi(sol, fn, 0, b, x, y, n, p)

    @numba.njit
    def only_flush(k, junk):
        for _ in range(k):
            flush(junk)
    return one, many, only_flush


def solves(plan, backend: str, p: int, k: int, flush_mb: float = 0.0) -> dict:
    from _shares import _system
    from rheobatch.solvers import factors, sparse
    fs, data = _system(plan)
    n = fs.n
    rng = np.random.default_rng(0)
    b = rng.standard_normal(p * n)
    x1, x2, y = np.empty(p * n), np.empty(p * n), np.empty(p * n)
    key = (0, 1.0)
    store = None
    if backend == "ldl":
        fac, seg = _ldl(fs, data)
        sol, fn = factors.ldl_solve(fac, seg)
    else:
        if backend == "pardiso":
            store = factors.PardisoStore(plan, [key], lambda fid: sparse._pardiso_pattern(fs))
        else:
            store = factors.LuStore([key], lambda kk, v: fs.csr(v))
        store.ensure(0, lambda: data, set())
        sol, fn = store.tables([key], 1, 0)
    one, many, only_flush = _solvers()
    junk = np.zeros(max(1, int(flush_mb * 2**20 / 8)))
    one(sol, fn, b, x1, y, n, p, 1, junk)
    many(sol, fn, b, x2, y, n, p, 1, junk)
    only_flush(1, junk)
    err = float(np.abs(x1 - x2).max() / np.abs(x1).max())
    t0 = _best(lambda: only_flush(k, junk)) if flush_mb > 0 else 0.0
    t1 = _best(lambda: one(sol, fn, b, x1, y, n, 1, k, junk)) - t0
    tp = _best(lambda: one(sol, fn, b, x1, y, n, p, k, junk)) - t0
    tm = _best(lambda: many(sol, fn, b, x2, y, n, p, k, junk)) - t0
    if store is not None:
        store.close()
    return dict(n=n, one=t1 / k, separate=tp / k, multi=tm / k, diff=err)


def _ldl(fs, data):
    from rheobatch.kernels import implicit as ki
    from rheobatch.solvers import sparse
    Li, Lx, Dinv = sparse.ldl_factor(fs, data, "bench")
    sy = fs.ldl
    n = np.array([fs.n], np.int64)
    fac = ki.Factors(n=n, perm_ptr=np.array([0, fs.n], np.int64), perm=sy.perm,
                     Lp_ptr=np.array([0, fs.n + 1], np.int64),
                     Lp=sy.Lp, L_ptr=np.array([0, len(Li)], np.int64), Li=Li, Lx=Lx, Dinv=Dinv)
    return fac, np.zeros(1, np.int64)


def _pass_loops():
    from rheobatch.kernels import fused
    from rheobatch.kernels import tangent as kt
    primal, rhs, upd = fused._pass_serial, kt._tangent_rhs, kt._tangent_update

    @numba.njit
    def prim(geo, coef, region, slot, w, st, v, touch, ax, k):
        for _ in range(k):
            primal(geo, coef, region, slot, w.th, w.ep, st.thD, st.epD, v, v, 0.5, True, 0.5, True, touch, ax, w.F,
                   w.Fr)

    @numba.njit
    def tang(geo, coef, dc, region, slot, w, st, v, ax, tg, k):
        for _ in range(k):
            rhs(geo, coef, dc, region, slot, w.th, w.ep, st.thD, st.epD, v, tg)
            upd(geo, coef, dc, region, slot, w.th, w.ep, st.thD, st.epD, v, 0.5, ax.sup_of, tg)
    return prim, tang


def passes(plan, p: int, k: int) -> dict:
    """The primal fused pass against the tangents' passes (right-hand sides and update) of p
    parameters, per step, on random states (the work does not depend on the values)."""
    from rheobatch.kernels import implicit as ki
    from rheobatch.kernels import tangent as kt
    from rheobatch.solvers import common, sparse
    from rheobatch.solvers.tangent import fixed_steps, table_derivative
    mat = plan.scene.material
    plan, segs = fixed_steps(plan, mat)
    bal = common.balance(plan, mat)
    coef = common.coefficient_table(plan, mat, segs, bal)
    from rheobatch.forward import ForwardModel, Observed
    params = ForwardModel(plan.scene, Observed()).params[:p]
    dcoef = np.ascontiguousarray(table_derivative(plan, mat, params, segs, bal))
    m = plan.mesh
    slot, n_slot = mat.slots(plan.effects)
    st = common.state(plan, mat)
    w = ki.work(m.n_elem, m.n_dof, m.dim, max(len(f) for f in plan.free_sets))
    ax = sparse._aux(plan)
    n_sup = len(ax.sup_e)
    tg = kt.tan(dcoef, m.n_elem, m.n_dof, m.n_strain, n_slot, n_sup, max(len(f) for f in plan.free_sets), 2, 1, 1)
    rng = np.random.default_rng(1)
    for a in (w.th, w.ep, st.thD, st.epD, w.F, w.Fr, tg.du, tg.dth, tg.dep, tg.dthD, tg.depD, tg.dvn):
        a[...] = 1e-3 * rng.standard_normal(a.shape)
    v = 1e-3 * rng.standard_normal(m.n_dof)
    geo = common.geometry(m)
    s = max(range(len(segs)), key=lambda i: segs[i].n_steps)
    c, dc = coef[s], tg.dcoef[s]
    prim, tang = _pass_loops()
    touch = ax.touch[segs[s].free_id]
    prim(geo, c, plan.elem_region, slot, w, st, v, touch, ax, 1)
    tang(geo, c, dc, plan.elem_region, slot, w, st, v, ax, tg, 1)
    t_p = _best(lambda: prim(geo, c, plan.elem_region, slot, w, st, v, touch, ax, k))
    t_t = _best(lambda: tang(geo, c, dc, plan.elem_region, slot, w, st, v, ax, tg, k))
    return dict(ne=m.n_elem, primal=t_p / k, tangent=t_t / k)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--nodes", type=int, default=13)
    ap.add_argument("--p", type=int, default=4)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--flush-mb", type=float, default=0.0,
                    help="stream this many MB before each step's solves (0: the factor stays in cache)")
    ap.add_argument("--backends", nargs="*", default=["pardiso", "ldl", "superlu"])
    a = ap.parse_args()
    numba.set_num_threads(1)
    from rheobatch.forward import ForwardModel, Observed
    load = " ".join(f"{v:.2f}" for v in os.getloadavg())
    print(f"# bench_tangent: {a.nodes}^3 cube, p = {a.p}, CPU per step, best of 3, {a.flush_mb:g} MB streamed "
          f"before each step's solves (its time subtracted); load average {load}")
    print("| backend | free DOFs | one solve [ms] | p solves one by one [ms] | one multi-RHS solve [ms] | "
          "multi / one | multi / (p one) | max rel. difference |")
    print("|---|---|---|---|---|---|---|---|")
    with threadpool_limits(1):
        plan = ForwardModel(_scene(a.nodes), Observed()).plan
        for be in a.backends:
            r = solves(plan, be, a.p, a.steps, a.flush_mb)
            print(f"| {be} | {r['n']} | {1e3 * r['one']:.3f} | {1e3 * r['separate']:.3f} | {1e3 * r['multi']:.3f} | "
                  f"{r['multi'] / r['one']:.2f} | {r['multi'] / r['separate']:.2f} | {r['diff']:.1e} |", flush=True)
        r = passes(plan, a.p, a.steps)
        print(f"\n| elements | primal fused pass [ms] | tangents' passes, p = {a.p} [ms] | ratio |\n|---|---|---|---|\n"
              f"| {r['ne']} | {1e3 * r['primal']:.3f} | {1e3 * r['tangent']:.3f} | {r['tangent'] / r['primal']:.2f} |")


if __name__ == "__main__":
    main()
