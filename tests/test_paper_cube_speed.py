"""Issue 24 section 3 (the paper cube's warm run): what the faster modal path must keep.

The force and displacement histories against the code before the speed work (to 1e-12 of the
peak, at the same steps: both paper cases and bias-grid points) are pinned by
tests/test_solvers.py::test_faster_paths_reproduce_the_code_before_them.  Here: the record
buffers a thread reuses between runs (solvers.modal_records._record_buffers) and the step plan kept
with the plan (steps.for_material) leave no trace from one run in the next, and a force-only
run gives the forces of a run that keeps the displacement history.  Cheap: the paper cube at
its own Poisson ratio (the cached basis), the already compiled modal kernel.
"""
from __future__ import annotations

import numpy as np

import rheobatch as rb
from rheobatch.batch import simulate_batch
from rheobatch.simulate import simulate

from .golden import bias_points


def _materials():
    p1 = rb.preset("paper-case-1")
    nu = p1.material.poisson()
    return p1, [dict(E=p["E"], c1=p["c1"], c2=p["c2"], poisson=nu) for p in bias_points(2)]


def test_batch_sets_on_reused_buffers_equal_single_runs_bit_for_bit():
    sc, params = _materials()
    sc = sc.replace(integrator={"dt": "auto"})  # a step-doubling check: two runs per set
    batch = simulate_batch(sc, params)  # one thread: each set reuses the last one's buffers
    assert batch.ok.all()
    for i, p in enumerate(params[::-1]):  # the other order
        i = len(params) - 1 - i
        one = simulate(sc.replace(material=p))
        np.testing.assert_array_equal(batch.forces[i], one.forces)
        np.testing.assert_array_equal(batch.u_final[i], one.u_final)
        assert batch.steps[i] == one.steps
    assert batch.steps[0] != batch.steps[1] or not np.array_equal(batch.forces[0], batch.forces[1])


def test_force_only_run_gives_the_forces_of_a_run_with_the_history():
    sc = rb.preset("paper-case-1").replace(integrator={"dt": 0.5})
    full = simulate(sc.replace(output={"displacements": True}))
    bare = simulate(sc.replace(output={"displacements": False}))
    assert bare.displacements is None and full.displacements is not None
    np.testing.assert_array_equal(bare.forces, full.forces)
    np.testing.assert_array_equal(bare.u_final, full.u_final)
    np.testing.assert_array_equal(full.displacements[-1], full.u_final)
    assert bare.warnings == full.warnings  # the strain check sees the same phase ends
