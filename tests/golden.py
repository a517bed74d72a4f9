"""Golden reference solutions the tests compare against, stored in tests/data/ so the suite
does not rerun slow integrators.

Regenerate (about 40 s):  python -m tests.golden
The slow test tests/test_golden.py::test_stored_references_regenerate recomputes them and
checks them against the stored copies.

- paper_reference.npz: both paper cases (inertia on, rho = 1000 kg/m^3) by the reference
  integrator (Radau, rtol 1e-7): times [s], total normal support force [N], per-node normal
  force [N] and final displacements [m].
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
        out[f"{case}/fy"] = res.fy
        out[f"{case}/u_final"] = res.u_final
    return out


def load_paper_reference() -> dict:
    z = np.load(PAPER_REFERENCE)
    return {case: {k: z[f"{case}/{k}"] for k in ("t", "total_fy", "fy", "u_final")} for case in CASES}


if __name__ == "__main__":
    DATA.mkdir(exist_ok=True)
    np.savez_compressed(PAPER_REFERENCE, **compute_paper_reference())
    print(f"wrote {PAPER_REFERENCE}")
