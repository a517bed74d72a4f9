"""Golden reference solutions the tests compare against, stored in tests/data/ so the suite
does not rerun slow integrators.

Regenerate (about 40 s for the paper cases, 10 min for the bias points on a quiet machine):
    python -m tests.golden [paper] [bias] [layered] [dense]
The slow test tests/test_golden.py::test_stored_references_regenerate recomputes them and
checks them against the stored copies.

- paper_reference.npz: both paper cases (inertia on, rho = 1000 kg/m^3) by the reference
  integrator (Radau, rtol 1e-7): times [s], total normal support force [N], per-node normal
  force [N] and final displacements [m].
- bias_points_reference.npz: 20 random points of the bias grid (bias_points()), same
  integrator: times [s] and total normal support force [N]; they validate integrator.dt = "auto".
- layered_reference.npz: two two-layer bodies (LAYERS) of the small test body, with and without
  inertia, Radau rtol 1e-10: times [s] and total normal support force [N].
- dense_reference.npz: the heavy small body (small test body, rho = 1e5 kg/m^3, inertia on),
  Radau rtol 1e-10: times [s] and total normal support force [N] (the explicit and the
  semi-implicit convergence tests with inertia).
- golden_pre_refactor.npz/.json: outputs of the code before the run-plan refactor (commit
  5055b50, made by a script run against that commit), kept to show the refactor reproduces them.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

DATA = Path(__file__).parent / "data"
PAPER_REFERENCE = DATA / "paper_reference.npz"
CASES = ("paper-case-1", "paper-case-2")
RTOL = 1e-7


def compute_paper_reference() -> dict:
    import rheobatch as rb
    from rheobatch.simulate import simulate
    out = {}
    for case in CASES:
        res = simulate(rb.preset(case).replace(integrator={"rtol": RTOL}), "reference")
        out[f"{case}/t"] = res.times
        out[f"{case}/total_fy"] = res.total_fy
        out[f"{case}/fy"] = res.normal
        out[f"{case}/u_final"] = res.u_final
    return out


BIAS_POINTS = DATA / "bias_points_reference.npz"
N_BIAS_POINTS = 20


def bias_points(n: int = N_BIAS_POINTS, seed: int = 2026) -> list[dict]:
    """n random points of the bias study's grid (studies/bias.toml ranges; inertia on, samples
    every 1 s), as material and protocol values."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        out.append(dict(E=float(10 ** rng.uniform(np.log10(4), np.log10(16))),
                        c1=float(10 ** rng.uniform(np.log10(2), np.log10(20))),
                        c2=float(10 ** rng.uniform(np.log10(20), np.log10(640))),
                        poisson=float(rng.uniform(0.3, 0.49)),
                        t_push=float(rng.choice([30.0, 60.0, 120.0])),
                        t_keep=float(rng.choice([15.0, 30.0, 60.0, 120.0]))))
    return out


def bias_point_scene(p: dict):
    import rheobatch as rb
    return rb.preset("paper-case-1").replace(
        material=dict(E=p["E"], c1=p["c1"], c2=p["c2"], poisson=p["poisson"]),
        protocol=dict(t_push=p["t_push"], t_keep=p["t_keep"], t_release=p["t_keep"]), output={"dt": 1.0})


def compute_bias_points_reference() -> dict:
    from rheobatch.simulate import simulate
    out = {}
    for i, p in enumerate(bias_points()):
        res = simulate(bias_point_scene(p).replace(integrator={"rtol": RTOL}), "reference")
        out[f"{i}/t"] = res.times
        out[f"{i}/total_fy"] = res.total_fy
    return out


def load_bias_points_reference() -> list[dict]:
    z = np.load(BIAS_POINTS)
    return [dict(point=p, t=z[f"{i}/t"], total_fy=z[f"{i}/total_fy"]) for i, p in enumerate(bias_points())]


LAYERED = DATA / "layered_reference.npz"
LAYERS = {"A": [{"E": 200.0, "c1": 100.0, "y_top": 0.02}, {"c2": 900.0, "poisson": 0.3, "y_top": 0.04}],
          "B": [{"E": 30.0, "c1": 100.0, "y_top": 0.02}, {"E": 600.0, "c1": 50.0, "poisson": 0.45, "y_top": 0.04}]}
LAYERED_RTOL = 1e-10


def layered_scene(body: str, inertia: bool):
    from .conftest import small_scene
    return small_scene(material={"layers": LAYERS[body]}, effects={"inertia": inertia})


def compute_layered_reference() -> dict:
    from rheobatch.simulate import simulate
    out = {}
    for body in sorted(LAYERS):
        for inertia in (True, False):
            res = simulate(layered_scene(body, inertia).replace(integrator={"rtol": LAYERED_RTOL}), "reference")
            out[f"{body}/{int(inertia)}/t"] = res.times
            out[f"{body}/{int(inertia)}/total_fy"] = res.total_fy
    return out


def load_layered_reference(body: str, inertia: bool) -> tuple:
    z = np.load(LAYERED)
    return z[f"{body}/{int(inertia)}/t"], z[f"{body}/{int(inertia)}/total_fy"]


DENSE = DATA / "dense_reference.npz"


def dense_scene():
    from .conftest import small_scene
    return small_scene(material={"density": 1e5}, integrator={"rtol": LAYERED_RTOL})


def compute_dense_reference() -> dict:
    from rheobatch.simulate import simulate
    res = simulate(dense_scene(), "reference")
    return {"t": res.times, "total_fy": res.total_fy}


def load_dense_reference() -> dict:
    z = np.load(DENSE)
    return {"t": z["t"], "total_fy": z["total_fy"]}


def load_paper_reference() -> dict:
    z = np.load(PAPER_REFERENCE)
    return {case: {k: z[f"{case}/{k}"] for k in ("t", "total_fy", "fy", "u_final")} for case in CASES}


if __name__ == "__main__":
    import sys
    DATA.mkdir(exist_ok=True)
    which = sys.argv[1:] or ["paper", "bias", "layered", "dense"]
    if "paper" in which:
        np.savez_compressed(PAPER_REFERENCE, **compute_paper_reference())
        print(f"wrote {PAPER_REFERENCE}")
    if "layered" in which:
        np.savez_compressed(LAYERED, **compute_layered_reference())
        print(f"wrote {LAYERED}")
    if "dense" in which:
        np.savez_compressed(DENSE, **compute_dense_reference())
        print(f"wrote {DENSE}")
    if "bias" in which:
        np.savez_compressed(BIAS_POINTS, **compute_bias_points_reference())
        print(f"wrote {BIAS_POINTS}")
