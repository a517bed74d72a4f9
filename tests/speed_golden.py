"""Force and displacement histories of the code before issue 24's speed work (commit 519a917),
on every time-stepping path, so the faster code is checked against them (tests/test_solvers.py:
within 1e-12 of the peak at the same steps).

Regenerate from a worktree of that commit (it writes tests/data/speed_base.npz of the tree it is
run from, so point PYTHONPATH at the old tree and --out at this one):

    git worktree add /tmp/speed-base 519a917
    PYTHONPATH=/tmp/speed-base python tests/speed_golden.py --out tests/data/speed_base.npz
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

DATA = Path(__file__).parent / "data"
FILE = DATA / "speed_base.npz"
SMALL = {"mesh": {"nodes": [3, 3, 3], "spacing": [0.02] * 3}, "protocol": {"depth": 0.01, "t_push": 8.0, "t_keep": 6.0,
                                                                           "t_release": 6.0},
         "output": {"dt": 0.5}}
BRANCHES = [{"kind": "maxwell", "E": 2.0, "c": 3.0}, {"kind": "voigt", "E": 1.0, "c": 4.0},
            {"kind": "spring", "E": 0.5}]
LAYERS = [{"E": 200.0, "c1": 100.0, "y_top": 0.02}, {"c2": 900.0, "poisson": 0.3, "y_top": 0.04}]
STRIDE = 4  # every 4th record's support forces are stored (the file stays small)
DISP_STRIDE = 60  # and every 60th record's displacements
BIAS = [dict(E=5.3, c1=3.1, c2=410.0, poisson=0.47), dict(E=14.2, c1=17.0, c2=25.0, poisson=0.33)]


def cases() -> dict:
    """{name: (scene dict, method, forced backend or None)}: cheap runs of every time-stepping
    path (modal numba loop, sparse LDL^T, PARDISO and SuperLU stepped loops) and model kind."""
    import rheobatch as rb
    p1, p2 = rb.scene.preset_dict("paper-case-1"), rb.scene.preset_dict("paper-case-2")

    def over(d, **sections):
        d = {k: (dict(v) if isinstance(v, dict) else v) for k, v in d.items()}
        for k, v in sections.items():
            if k == "material" and ("branches" in v or "layers" in v):
                d[k] = dict(v)  # a body of branches or layers replaces the preset's material
            else:
                d.setdefault(k, {}).update(v)
        return d
    small = over(rb.scene.preset_dict("paper-case-1"), **SMALL)
    out = {
        "p1-modal-dt05": (over(p1, integrator={"dt": 0.5, "solver": "modal"}), None, None),
        "p1-modal-auto": (over(p1, integrator={"dt": "auto", "solver": "modal"}), None, None),
        "p2-modal-auto": (over(p2, integrator={"dt": "auto", "solver": "modal"}), None, None),
        "p1-qs-modal": (over(p1, integrator={"dt": 0.5, "solver": "modal"}, effects={"inertia": False}),
                        "quasi-static", None),
        "p1-sparse-ldl-dt05": (over(p1, integrator={"dt": 0.5, "solver": "sparse"}), None, "ldl"),
        "p2-sparse-pardiso-dt05": (over(p2, integrator={"dt": 0.5, "solver": "sparse"}), None, "pardiso"),
        "p2-sparse-superlu-dt1": (over(p2, integrator={"dt": 1.0, "solver": "sparse"}), None, "superlu"),
        "small-lagrange-modal": (over(small, integrator={"dt": 0.1, "solver": "modal"},
                                      effects={"constraints": "lagrange", "omega": 20.0}), None, None),
        "small-lagrange-pardiso": (over(small, integrator={"dt": 0.1, "solver": "sparse"},
                                        effects={"constraints": "lagrange", "omega": 20.0}), None, "pardiso"),
        "small-branches-modal": (over(small, material={"poisson": 0.3, "density": 1000.0, "branches": BRANCHES},
                                      integrator={"dt": 0.1, "solver": "modal"}), None, None),
        "small-branches-pardiso": (over(small, material={"poisson": 0.3, "density": 1000.0, "branches": BRANCHES},
                                        integrator={"dt": 0.1, "solver": "sparse"}), None, "pardiso"),
        "small-layers-auto-ldl": (over(small, material={"layers": LAYERS}, integrator={"dt": "auto"}), None, "ldl"),
        "small-layers-qs-pardiso": (over(small, material={"layers": LAYERS}, integrator={"dt": 0.25},
                                         effects={"inertia": False}), "quasi-static", "pardiso"),
        "small-layers-superlu": (over(small, material={"layers": LAYERS}, integrator={"dt": 0.25}), None, "superlu"),
    }
    for i, b in enumerate(BIAS):
        out[f"bias{i}-modal-auto"] = (over(p1, material=b, integrator={"dt": "auto", "solver": "modal"}), None, None)
    return out


def forced(backend):
    """A context that forces the sparse backend (as benchmarks/bench_scaling.py does)."""
    import contextlib

    from rheobatch import config
    from rheobatch.solvers import pardiso

    @contextlib.contextmanager
    def ctx():
        old_max, old_av, old_sl = config.LDL_MAX_FREE, pardiso.available, config.LDL_MAX_FREE_WITHOUT_PARDISO
        if backend == "ldl":
            config.LDL_MAX_FREE = 10**12
        elif backend in ("pardiso", "superlu"):
            config.LDL_MAX_FREE = -1
            if backend == "superlu":
                pardiso.available = lambda: False
                config.LDL_MAX_FREE_WITHOUT_PARDISO = -1
        try:
            yield
        finally:
            config.LDL_MAX_FREE, pardiso.available, config.LDL_MAX_FREE_WITHOUT_PARDISO = old_max, old_av, old_sl
    return ctx()


def run_case(name: str):
    import rheobatch as rb
    from rheobatch.simulate import simulate
    d, method, backend = cases()[name]
    with forced(backend):
        return simulate(rb.from_dict(d), method)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=str(FILE))
    a = ap.parse_args()
    arrays = {}
    for name in cases():
        r = run_case(name)
        arrays[f"{name}/t"] = r.times
        arrays[f"{name}/f"] = r.forces[::STRIDE]
        arrays[f"{name}/u"] = r.u_final
        if r.displacements is not None:
            arrays[f"{name}/disp"] = r.displacements[::DISP_STRIDE]
        arrays[f"{name}/steps"] = np.array(r.steps)
        print(name, r.solver, r.steps, flush=True)
    np.savez_compressed(a.out, **arrays)


if __name__ == "__main__":
    main()
