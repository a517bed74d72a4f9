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
