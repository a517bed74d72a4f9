"""Run plans: segments cover each phase exactly and end on every output time; output intervals
that do not divide a phase are honoured; what the plan changes is recorded; boundary sets
become constrained DOFs."""
import dataclasses

import numpy as np
import pytest

import rheobatch as rb
from rheobatch import plan, steps
from rheobatch.errors import InputError

from .conftest import small_scene


@pytest.mark.kernels
def test_output_interval_that_does_not_divide_a_phase_is_honoured_and_said():
    sc = rb.preset("paper-case-2").replace(output={"dt": 0.7}, integrator={"dt": 0.3})
    p = plan.prepare(sc)
    push = p.phases[0]
    # every 0.7 s from the phase start, then the phase end (80 s = 114 x 0.7 s + 0.2 s)
    np.testing.assert_allclose(push.out_times[:3], [0.7, 1.4, 2.1])
    assert push.out_times[-1] == 80.0 and push.out_times[-2] == pytest.approx(114 * 0.7)
    np.testing.assert_allclose(steps.record_times(p.base), p.times, rtol=0, atol=1e-9)
    assert any(n.startswith("output: output.dt = 0.7 s does not divide every phase") for n in p.notes)
    assert any(n.startswith("step shortened: integrator.dt = 0.3 s does not divide") for n in p.notes)
    res = rb.simulate(sc)
    np.testing.assert_array_equal(res.times, p.times)


def test_capped_step_and_dropped_inertia_are_said():
    sc = rb.preset("paper-case-2")
    p = plan.prepare(sc, dt=1000.0)
    assert p.notes == ("step capped: integrator.dt = 1000 s exceeds an output interval; steps end on every output "
                       "time, so the step is the output interval there",)
    assert all(s.dt == pytest.approx(0.5) for s in p.base)
    q = plan.prepare(sc, "closed-form")
    assert not q.inertia and q.notes[0].startswith("dropped effect: inertia (closed-form is inertia-free")
    assert plan.prepare(sc, dt=0.5).notes == ()
    auto = plan.prepare(sc)  # the presets' dt = "auto" says what it chose
    assert auto.tolerance == 1e-4 and auto.notes[0].startswith("step: dt = auto for tolerance 0.0001: coarse steps")
    assert p.effects == sc.effects and p.effects.inertia


@pytest.mark.kernels
@pytest.mark.parametrize("method", ["closed-form", "quasi-static"])
def test_the_plan_effects_are_the_effects_that_run(method):
    """One source of truth: an inertia-free method's plan, and its result, say inertia = false."""
    sc = small_scene()
    q = plan.prepare(sc, method)
    assert q.effects == dataclasses.replace(sc.effects, inertia=False) and not q.inertia
    assert rb.simulate(sc, method).effects == q.effects.as_dict()
    assert plan.resolve_method(sc, method)[:2] == (method, q.effects)


def test_boundary_sets_become_constrained_dofs():
    sc = small_scene()
    m, b = sc.mesh, sc.boundary
    assert b.axis == 1 and b.direction == -1 and b.lateral == "bonded"
    held, loose = plan.prepare(sc).free_sets
    mask = np.zeros((m.n_nodes, 3), bool)
    mask[b.support] = True
    mask[b.plate] = True
    np.testing.assert_array_equal(held, np.flatnonzero(~mask.ravel()))
    mask[b.plate, 1] = False
    np.testing.assert_array_equal(loose, np.flatnonzero(~mask.ravel()))
    free = sc.replace(boundary={"plate_lateral": "free"})
    held_f = plan.prepare(free).free_sets[0]
    assert len(held_f) == len(held) + 2 * len(b.plate)


def test_rules_name_sets_by_geometry():
    sc = small_scene(boundary={"support": {"axis": "y", "side": "min"}, "plate": {"axis": "y", "side": "max"}})
    ref = small_scene()
    np.testing.assert_array_equal(sc.boundary.support, ref.boundary.support)
    np.testing.assert_array_equal(sc.boundary.plate, ref.boundary.plate)
    # pushing along x from the x = max face onto the x = min face
    side = small_scene(boundary={"support": {"axis": "x", "side": "min"}, "plate": {"axis": "x", "side": "max"}})
    assert side.boundary.axis == 0 and side.boundary.direction == -1
    r = rb.simulate(side, "closed-form")
    assert r.axis == 0 and r.normal.max() > 0  # compression along the push axis is positive
    with pytest.raises(InputError,
                       match=r"^boundary.support: the mesh has no node set 'floor' \(it has: bottom, top\)"):
        small_scene(boundary={"support": "floor"})


def test_release_frees_only_the_plate_axial_dofs():
    p = plan.prepare(small_scene())
    held, loose = p.free_sets
    np.testing.assert_array_equal(np.setdiff1d(loose, held), np.sort(p.plate_dofs))


@pytest.mark.kernels
def test_the_step_reported_per_phase_is_the_one_covering_most_of_it():
    """run.json's dt per phase: with dt = auto the graded start can hold more (and much shorter)
    steps than the rest of the phase; the step reported is the one most of the phase ran at."""
    import rheobatch as rb
    # the gel of examples/cylinder on a 3 x 3 x 3 box: 0.5 s steps, 0.0078 s after each phase
    # start, where the fine segment holds more steps than the rest of the phase
    r = rb.simulate(rb.from_dict({"mesh": {"nodes": [3, 3, 3], "spacing": [0.01, 0.01, 0.01]},
                                  "material": {"E": 300.0, "c1": 200.0, "c2": 500.0, "poisson": 0.35},
                                  "protocol": {"depth": 0.002, "t_push": 80.0, "t_keep": 60.0, "t_release": 60.0}}))
    g = r.extra["graded_start"]
    assert r.dt == [g["coarse_step_s"]] * 3 and g["coarse_step_s"] > 10 * g["fine_step_s"]


def test_a_scene_plan_is_kept_only_for_that_unchanged_scene():
    """plan_for keeps the plan of a scene for its next run; another scene (even an equal one),
    another method or dt, or a scene whose boundary arrays could change gets its own."""
    from dataclasses import replace

    from rheobatch.plan import plan_for
    sc = small_scene()
    p = plan_for(sc)
    assert plan_for(sc) is p and p.scene is sc
    assert plan_for(sc, dt=0.1) is not p and plan_for(sc, dt=0.1).dt_requested == 0.1
    assert plan_for(sc, "quasi-static").method == "quasi-static"
    assert plan_for(small_scene()) is not p
    support = sc.boundary.support.copy()  # writeable: such a scene is never kept
    loose = replace(sc, boundary=replace(sc.boundary, support=support))
    assert plan_for(loose) is not plan_for(loose)
    with pytest.raises(InputError, match="integrator.dt"):
        plan_for(sc, dt=-1.0)


def test_a_kept_plan_follows_the_step_limit_it_was_checked_against():
    from rheobatch import config
    from rheobatch.errors import SimulationError
    from rheobatch.plan import plan_for
    sc = small_scene()
    plan_for(sc)
    try:
        config.MAX_RUN_STEPS = 10
        with pytest.raises(SimulationError, match="more than any run can take"):
            plan_for(sc)
    finally:
        config.reset()
    assert plan_for(sc).scene is sc
