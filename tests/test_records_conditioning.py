"""rheobatch.records.conditioning: sampling, phases, contact, tare levels, interpolation bound."""
import numpy as np
import pytest

from rheobatch.records import conditioning as cond, read_record, synthetic as syn


def test_sampling_statistics():
    t = np.cumsum([0.0, 0.1, 0.1, 0.0935, 0.1065, 0.1, 0.0])
    s = cond.sampling(t)
    assert (s.n, s.repeated) == (7, 1)
    assert (s.dt_median, s.dt_min, s.dt_max) == pytest.approx((0.1, 0.0935, 0.1065), rel=1e-12)
    assert s.spread == pytest.approx(0.13)
    assert "spread 13 % of the median" in s.text() and "1 repeated time(s)" in s.text() and "uneven" in s.text()


def _ramp_hold_retract(rate=50.0, noise=0.0, seed=0):
    t = np.arange(0, 10 + 1e-9, 1 / rate)
    d = np.interp(t, [0, 1, 3, 7, 8, 10], [0, 0, 1e-3, 1e-3, 0.5e-3, 0.5e-3])
    return t, d + noise * np.random.default_rng(seed).standard_normal(len(t))


@pytest.mark.parametrize("noise", [0.0, 2e-7])
def test_phases_from_the_displacement(noise):
    t, d = _ramp_hold_retract(noise=noise)
    ph, thr = cond.phases(t, d)
    assert [p.kind for p in ph] == ["held", "advancing", "held", "retracting", "held"]
    for p, (t0, t1) in zip(ph[1:4], [(1, 3), (3, 7), (7, 8)]):
        assert abs(p.t0 - t0) <= 2.5 / 50 and abs(p.t1 - t1) <= 2.5 / 50, (p, t0, t1)
    assert ph[1].speed == pytest.approx(0.5e-3, rel=0.05) and ph[3].speed == pytest.approx(-0.5e-3, rel=0.05)
    assert thr == pytest.approx(0.05 * 0.5e-3, rel=0.05)  # 5 % of the peak speed


# contact on _contact_trace is found within TOL samples of the truth: over 300 seeds the error was
# -4..+3 samples (99 % in -2..+3); the walk-back stops about sigma / slope (one sample) late
TOL = 4


def _contact_trace(rate=100.0, n_pre=300, noise=1e-4, slope=1e-2, seed=0):
    """Flat noise, then a force rising at `slope` [N/s] from sample n_pre (the truth's contact;
    1e-2 N/s is one noise sd per sample, as in a 100 Hz gel record)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n_pre + 200) / rate
    F = noise * rng.standard_normal(len(t)) + slope * np.maximum(t - t[n_pre], 0.0)
    d = np.maximum(t - t[0], 0) * 1e-4  # the plate advances the whole time
    ph, _ = cond.phases(t, d)
    return t, F, ph, n_pre


def test_contact_is_where_the_rise_starts():
    t, F, ph, n = _contact_trace()
    c = cond.find_contact(t, F, ph)
    assert abs(c.index - n) <= TOL and c.threshold_index > c.index
    assert c.noise == pytest.approx(1e-4, rel=0.15) and c.dip is None and c.k == 5.0


def test_the_walk_back_removes_the_threshold_lag():
    t, F, ph, n = _contact_trace()
    c5, c10 = cond.find_contact(t, F, ph, k=5.0), cond.find_contact(t, F, ph, k=10.0)
    assert c10.threshold_index > c5.threshold_index + 2  # a higher k crosses later ...
    assert abs(c10.index - c5.index) <= 1  # ... but finds the same contact


def test_a_meniscus_dip_is_not_contact():
    t, F, ph, n = _contact_trace()
    F = F - 3e-3 * np.exp(-(((t - t[n - 40]) / 0.1) ** 2))  # 30 sd deep, 0.4 s before contact
    c = cond.find_contact(t, F, ph)
    assert abs(c.index - n) <= TOL
    depth, at, (a, b) = c.dip
    assert depth == pytest.approx(3e-3, rel=0.15) and at == pytest.approx(t[n - 40], abs=0.02) and a < n - 40 < b < n


def test_a_spike_needs_sustain():
    t, F, ph, n = _contact_trace()
    F[100] += 2e-3  # one 20-sd spike in the pre-contact segment
    assert abs(cond.find_contact(t, F, ph).index - n) <= TOL
    assert cond.find_contact(t, F, ph, sustain=1).index == 99  # a single sample would have triggered


@pytest.mark.slow
def test_contact_error_over_many_seeds():
    """The spread that TOL and docs/records.md state: 300 seeds, errors in -4..+3 samples and
    at least 99 % in -2..+3."""
    err = np.array([cond.find_contact(*_contact_trace(seed=s)[:3]).index - 300 for s in range(300)])
    assert err.min() >= -TOL and err.max() <= 3 and np.mean((err >= -2) & (err <= 3)) >= 0.99


def test_a_drifting_load_cell_is_followed():
    t, F, ph, n = _contact_trace()
    F = F + 4e-4 * t  # 12 sd over the pre-contact segment
    c = cond.find_contact(t, F, ph)
    assert abs(c.index - n) <= TOL and c.slope == pytest.approx(4e-4, rel=0.2)


def test_theil_sen_ignores_a_dip_that_least_squares_follows():
    x = np.linspace(0, 3, 300)
    y = 1e-4 * x - 2e-3 * np.exp(-(((x - 2.6) / 0.15) ** 2))
    b, m = cond.theil_sen(x, y)
    assert m == pytest.approx(1e-4, rel=0.3) and abs(np.polyfit(x, y, 1)[0] - 1e-4) > 2e-4


def test_interpolation_bound_holds_and_is_tight():
    rng = np.random.default_rng(4)
    t = np.cumsum(np.r_[0.0, 0.05 * (1 + rng.uniform(-0.065, 0.065, 400))])
    y = np.sin(2 * t)
    bound = cond.interpolation_bound(t, y)
    fine = np.linspace(t[0], t[-1], 40001)
    actual = np.max(np.abs(np.interp(fine, t, y) - np.sin(2 * fine)))
    assert actual <= bound <= 1.6 * actual


def test_uniform_grid_error_is_within_the_stated_bound(tmp_path):
    s = syn.make(rate=20.0, t_pre=1.0, t_hold=6.0, noise_F=0.0, noise_d=0.0, jitter=0.13, seed=5)
    r = read_record(syn.write_mts(tmp_path / "m.txt", s), tare="none")
    u = r.uniform(0.05)
    tt = u.t + r.t_contact
    kt, kd = [s.t_contact, s.t_ramp_end, s.t_ramp_end + 6.0], [0.0, 0.195e-3, 0.195e-3]
    truth_F = syn.sls_force(tt, kt, kd, 40.0, 60.0, 5.0)
    truth_d = np.interp(tt, kt, kd) - np.interp(r.t_contact, kt, kd)
    rounding = 1e-7 + 40.0 * 1e-9  # the file's digits (1e-7 N, 1e-9 m)
    assert np.max(np.abs(u.F - truth_F)) <= u.err_F + rounding
    assert np.max(np.abs(u.d - truth_d)) <= u.err_d + 1e-9
    assert u.err_F < 1e-2 * r.peak_force  # a kink at the ramp's ends: h v / 8, small at 20 Hz


def test_end_of_hold_is_the_hold_before_the_retraction():
    t, d = _ramp_hold_retract()
    ph, _ = cond.phases(t, d)
    h = cond.end_of_hold(ph, 60)
    assert h.kind == "held" and 2.9 < h.t0 < 3.1 and 6.9 < h.t1 < 7.1
    a, b = cond.hold_tail(h)
    assert b == h.i1 + 1 and b - a == max(10, (h.i1 - h.i0 + 1) // 20)
