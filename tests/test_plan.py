"""Phase plans: graded starts keep every output time a step end and cover each phase exactly."""
import numpy as np
import pytest

import rheobatch as rb
from rheobatch.integrators import plan
from rheobatch.integrators.semi_implicit import start_grading


@pytest.mark.parametrize("fine_step,fine_time", [(np.inf, 0.0), (0.07, 3.75), (1e-3, 0.05), (0.07, 1e4)])
@pytest.mark.parametrize("dt", [0.5, 0.1])
def test_graded_start_covers_phases_and_keeps_records(dt, fine_step, fine_time):
    sc = rb.preset("paper-case-1").replace(integrator={"dt": dt})
    base = plan.phases(sc)
    pl = plan.ramped(base, 6, fine_step, fine_time)
    for p in base:
        parts = [q for q in pl if q.name == p.name]
        assert sum(q.duration for q in parts) == pytest.approx(p.duration, rel=1e-12)
        assert sum(q.n_out for q in parts) == p.n_out
        assert parts[0].dt == pytest.approx(p.dt / 64)
        # steps never shrink after the first two and never exceed the phase step
        dts = [q.dt for q in parts]
        assert all(b >= a * (1 - 1e-12) for a, b in zip(dts[1:], dts[2:])) and max(dts) <= p.dt * (1 + 1e-12)
        fine = [q for q in parts if q.n_steps > 1 and q.dt < p.dt * (1 - 1e-12)]
        if fine_step < p.dt:
            assert len(fine) == 1 and fine[0].dt <= max(fine_step, p.dt / 64) * (1 + 1e-12)
            assert fine[0].t0 + fine[0].duration >= min(p.t0 + fine_time, p.t0 + p.duration) - 1e-9
    # the kernels record at exactly the planned output times: simulate checks it
    t = []
    for q in pl:
        n = np.arange(1, q.n_steps + 1)
        hit = (n + q.rec_off) % q.rec == 0
        t.extend(q.t0 + n[hit] * q.dt)
    np.testing.assert_allclose(t, plan.output_times(base)[1:], rtol=0, atol=1e-9)


def test_start_grading_follows_the_voigt_retardation_time():
    sc = rb.preset("paper-case-1")
    step, span = start_grading(sc.material, sc.effects)
    assert step == pytest.approx(5.0 / 8.0 / 8) and span == pytest.approx(6 * 5.0 / 8.0)
    maxwell = sc.replace(effects={"voigt_viscosity": False})
    assert start_grading(maxwell.material, maxwell.effects) == (np.inf, 0.0)
