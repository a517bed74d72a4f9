"""The contact to a part of a sample (rheobatch.records.refine): the hinge against the true
contact of synthetic records, and the record re-based there."""
import numpy as np
import pytest

from rheobatch.records import read_record
from rheobatch.records import synthetic as syn
from rheobatch.records.refine import contact_hinge, refined


def _record(tmp_path, seed, rate=10.0, **kw):
    s = syn.make(rate=rate, t_pre=1.5, depth=5e-5, t_ramp=2.0, t_hold=4.0, noise_F=2e-4, noise_d=2e-8, seed=seed,
                 K_inf=400.0, K1=600.0, tau=5.0, **kw)
    path = tmp_path / f"r{seed}.csv"
    syn.write_csv(path, s)
    return s, read_record(path)


def test_hinge_finds_contact_between_samples(tmp_path):
    """At 10 Hz the records' walk-back is good to a few samples; the hinge to a small part of
    one, within its stated error."""
    z, err_hinge, err_walk = [], [], []
    for seed in range(6):
        s, rec = _record(tmp_path, seed, jitter=0.13)
        tc, se = contact_hinge(rec)
        z.append((tc - s.t_contact) / se)
        err_hinge.append(abs(tc - s.t_contact))
        err_walk.append(abs(rec.t_contact - s.t_contact))
    assert max(abs(v) for v in z) < 3.5, z
    assert max(err_hinge) < 0.2 * 0.1 and np.mean(err_hinge) < 0.5 * np.mean(err_walk) + 1e-3


def test_refined_record_starts_at_the_contact(tmp_path):
    s, rec = _record(tmp_path, 11)
    r = refined(rec)
    assert r.t[0] > 0 and r.t_contact == pytest.approx(rec.t_record[r.contact_index] - r.t[0])
    # displacements from the plate's position at the contact: the ramp's line through (0, 0)
    v = 5e-5 / 2.0
    sel = r.t < 1.5
    assert np.max(np.abs(r.d[sel] - v * (r.t[sel] + r.t_contact - s.t_contact))) < 6e-8
    assert r._unrefined is rec and r._contact_se > 0 and "contact: refined to" in r.notes[-1]
    assert contact_hinge(read_record(tmp_path / "r11.csv", contact="start", tare="none")) is None  # none before it


@pytest.mark.slow
def test_hinge_error_is_honest_over_seeds(tmp_path):
    """Over 60 seeds (10 and 100 Hz, jittered) the hinge's stated error covers its error: about
    95 % within 2 standard errors."""
    z = []
    for seed in range(30):
        for rate in (10.0, 100.0):
            s, rec = _record(tmp_path, seed, rate=rate, jitter=0.13)
            tc, se = contact_hinge(rec)
            z.append((tc - s.t_contact) / se)
    z = np.abs(np.array(z))
    assert np.mean(z < 2) > 0.85 and np.max(z) < 4, sorted(z)[-5:]
