"""Step plans (rheobatch.steps): graded starts cover each phase and keep its records; the record
rule, its count and the record times agree; halving keeps the records."""
import numpy as np
import pytest

import rheobatch as rb
from rheobatch import plan, steps


@pytest.mark.parametrize("fine_step,fine_time", [(np.inf, 0.0), (0.07, 3.75), (1e-3, 0.05), (0.07, 1e4)])
@pytest.mark.parametrize("dt", [0.5, 0.1])
def test_graded_start_covers_phases_and_keeps_records(dt, fine_step, fine_time):
    sc = rb.preset("paper-case-1").replace(integrator={"dt": dt})
    p = plan.prepare(sc)
    pl = steps.ramped(list(p.base), 6, fine_step, fine_time)
    for ph in p.phases:
        parts = [q for q in pl if q.name == ph.name]
        main = [q for q in p.base if q.name == ph.name][0]
        assert sum(q.duration for q in parts) == pytest.approx(ph.duration, rel=1e-12)
        assert sum(q.n_out for q in parts) == len(ph.out_times)
        assert parts[0].dt == pytest.approx(main.dt / 64)
        # steps never shrink after the first two and never exceed the phase step
        dts = [q.dt for q in parts]
        assert all(b >= a * (1 - 1e-12) for a, b in zip(dts[1:], dts[2:])) and max(dts) <= main.dt * (1 + 1e-12)
        fine = [q for q in parts if q.n_steps > 1 and q.dt < main.dt * (1 - 1e-12)]
        if fine_step < main.dt:
            assert len(fine) == 1 and fine[0].dt <= max(fine_step, main.dt / 64) * (1 + 1e-12)
            assert fine[0].t0 + fine[0].duration >= min(ph.t0 + fine_time, ph.t0 + ph.duration) - 1e-9
    np.testing.assert_allclose(steps.record_times(pl), p.times, rtol=0, atol=1e-9)


def test_start_grading_follows_the_voigt_retardation_time():
    sc = rb.preset("paper-case-1")
    step, span = steps.start_grading(sc.material, sc.effects)
    assert step == pytest.approx(5.0 / 8.0 / 8) and span == pytest.approx(6 * 5.0 / 8.0)
    maxwell = sc.replace(effects={"voigt_viscosity": False})
    assert steps.start_grading(maxwell.material, maxwell.effects) == (np.inf, 0.0)


@pytest.mark.parametrize("rec,rec_off", [(1, 0), (4, 0), (4, 3), (8, 1), (steps.NEVER, 0)])
def test_record_rule_its_count_and_halving_agree(rec, rec_off):
    n = np.arange(37)
    hit = steps.is_record(n, rec, rec_off)
    assert hit.sum() == steps.n_records(37, rec, rec_off)
    assert all(bool(steps.is_record(int(k), rec, rec_off)) == bool(h) for k, h in zip(n, hit))
    sc = rb.preset("paper-case-1").replace(integrator={"dt": 0.5})
    p = plan.prepare(sc)
    segs = steps.for_material(p, sc.material)
    twice = steps.halved(segs, 2)
    assert [s.n_steps for s in twice] == [4 * s.n_steps for s in segs]
    np.testing.assert_allclose(steps.record_times(twice), steps.record_times(segs), rtol=0, atol=1e-9)
    np.testing.assert_allclose(steps.record_times(segs), p.times, rtol=0, atol=1e-9)


def test_a_step_plan_no_run_could_take_is_refused():
    """A body this stiff under dt = auto with inertia asks for ~1e31 steps: one line, not an
    OverflowError from the step count."""
    from rheobatch.errors import SimulationError
    sc = rb.preset("paper-case-1").replace(material={"E": 1e30})
    with pytest.raises(SimulationError, match=r"^a step of 4.1\de-29 s needs 8.\d+e\+30 steps over the run, more than "
                                              r"any run can take \(at most 1e\+12\)"):
        plan.prepare(sc)
    assert plan.prepare(sc, dt=0.5).base  # a given step is taken as asked


@pytest.mark.parametrize("fine_step,fine_time", [(np.inf, 0.0), (0.07, 3.75), (1e-3, 0.05), (0.2, 1e4)])
@pytest.mark.parametrize("dt", [0.5, 0.1])
def test_a_uniform_start_refines_the_graded_one_with_one_step_size(dt, fine_step, fine_time):
    """ramped(uniform=True), a large body's start (config.UNIFORM_START_MIN_FREE): the graded
    steps cut into steps of the first one's length, the rest of the plan unchanged."""
    sc = rb.preset("paper-case-1").replace(integrator={"dt": dt})
    p = plan.prepare(sc)
    graded = steps.ramped(list(p.base), 6, fine_step, fine_time)
    uniform = steps.ramped(list(p.base), 6, fine_step, fine_time, uniform=True)
    np.testing.assert_allclose(steps.record_times(uniform), p.times, rtol=0, atol=1e-9)
    for ph in p.phases:
        g = [q for q in graded if q.name == ph.name]
        u = [q for q in uniform if q.name == ph.name]
        h = [q for q in p.base if q.name == ph.name][0].dt
        fine = [q for q in g if q.n_steps > 1 and q.dt < h * (1 - 1e-12)]
        if fine:
            starts = [q for q in g if q.t0 < fine[0].t0 - 1e-12]  # the graded steps (one each)
            assert u[0].n_steps * u[0].dt == pytest.approx(sum(q.dt for q in starts), rel=1e-12)
            assert u[0].dt == pytest.approx(starts[0].dt, rel=1e-12) and u[0].rec >= steps.NEVER and not u[0].cont
            # a refinement: every graded step end is a uniform step end
            ends = u[0].t0 + u[0].dt * np.arange(1, u[0].n_steps + 1)
            assert all(np.min(np.abs(ends - (q.t0 + q.dt))) < 1e-12 for q in starts)
            rest_g, rest_u = g[len(starts):], u[1:]
        else:  # no fine segment (q = 1): the graded start ends on a record, kept as it is
            rest_g, rest_u = g, u
        assert [(q.n_steps, q.rec, q.rec_off, q.cont) for q in rest_g] == \
            [(q.n_steps, q.rec, q.rec_off, q.cont) for q in rest_u]
        # the same times but for the rounding of the graded steps' sum
        np.testing.assert_allclose([(q.t0, q.dt) for q in rest_u], [(q.t0, q.dt) for q in rest_g], rtol=1e-14)


def test_only_bodies_above_the_threshold_start_uniformly(monkeypatch):
    from rheobatch import config
    sc = rb.preset("paper-case-1").replace(integrator={"dt": 0.5})
    assert [s.n_steps for s in plan.prepare(sc).steps_for(sc.material)][:5] == [1, 1, 1, 1, 63]
    monkeypatch.setattr(config, "UNIFORM_START_MIN_FREE", 0)
    segs = plan.prepare(sc).steps_for(sc.material)
    assert [(s.n_steps, s.dt) for s in segs][:3] == [(8, 0.5 / 64), (63, 0.5 / 8), (232, 0.5)]
    assert steps.grading(plan.prepare(sc), sc.material, segs)["fine_step_s"] == 0.5 / 64  # the start's


@pytest.mark.slow
def test_a_uniform_start_keeps_the_accuracy_against_the_reference(monkeypatch):
    """The uniform start (forced here on the paper cube) against the Radau references: within
    the tolerance with dt = auto (paper cases, 20 bias-grid points, layered bodies), and at a
    fixed dt of 0.5 s no farther off than the graded start (or within the references' own
    2e-6).  Measured: paper case 1 at dt 0.5 s 1.63e-6 -> 5.2e-7; bias grid at 1e-4: 9.45e-5 ->
    9.41e-5 (max of 20)."""
    from rheobatch import config
    from rheobatch.simulate import simulate

    from .conftest import rel_err
    from .golden import (LAYERS, bias_point_scene, layered_scene, load_bias_points_reference,
                         load_layered_reference, load_paper_reference)

    def err(sc, t, f):
        r = simulate(sc)
        np.testing.assert_allclose(r.times, t, rtol=0, atol=1e-9)
        return rel_err(r.total_fy, f)

    cases = [(rb.preset(c).replace(integrator={"dt": dt} if tol is None else {"dt": dt, "tolerance": tol}), ref["t"],
              ref["total_fy"], tol) for c, ref in load_paper_reference().items()
             for dt, tol in ((0.5, None), ("auto", 1e-2), ("auto", 1e-3), ("auto", 1e-4))]
    for ref in load_bias_points_reference():
        for dt, tol in ((0.5, None), ("auto", 1e-3), ("auto", 1e-4)):
            integ = {"dt": dt} if tol is None else {"dt": dt, "tolerance": tol}
            cases.append((bias_point_scene(ref["point"]).replace(integrator=integ), ref["t"], ref["total_fy"], tol))
    for body in sorted(LAYERS):
        t, f = load_layered_reference(body, True)
        cases.append((layered_scene(body, True).replace(integrator={"dt": "auto", "tolerance": 1e-4}), t, f, 1e-4))
    changed = 0
    for sc, t, f, tol in cases:
        n_graded = sum(s.n_steps for s in plan.prepare(sc).steps_for(sc.material))
        graded = err(sc, t, f)
        monkeypatch.setattr(config, "UNIFORM_START_MIN_FREE", -1)
        changed += sum(s.n_steps for s in plan.prepare(sc).steps_for(sc.material)) != n_graded
        uniform = err(sc, t, f)
        monkeypatch.setattr(config, "UNIFORM_START_MIN_FREE", 1500)
        if tol is None:
            assert uniform <= max(1.02 * graded, 2e-6), (graded, uniform)
        else:
            assert uniform <= tol, (tol, uniform)
    assert changed >= len(cases) // 2, (changed, len(cases))  # 58 of 70 take other steps
