"""Synthetic records in both instrument formats: each fault of issue 21 section 6 alone and all
together recover the known history (time, displacement, force), and the notes state the choices.

Tolerances (stated once, used everywhere):
  contact   within CONTACT_SAMPLES samples of the truth's (the threshold's walk-back leaves about
            sigma_F / stiffness, a sample or two at these rates and noise levels);
  time      the record's own times exactly (to the files' rounding: 1e-4 s in MTS), shifted by the
            contact time; where a later file's clock restarts, the joint is assumed one median
            interval long, so with jitter the times after it are off by up to jitter/2 x dt;
  disp.     the truth's displacement from the detected contact to 5 sd of its noise + rounding;
  force     the truth's force to 6 sd of the load-cell noise, after the drift the tare leaves.
"""
import numpy as np
import pytest
from numpy.testing import assert_allclose

from rheobatch.records import read_record, synthetic as syn

CONTACT_SAMPLES = 5
NOISE_F = 1e-4  # N (the peak is about 17 mN)
NOISE_D = 2e-8  # m
BASE = dict(rate=20.0, t_pre=1.0, t_ramp=2.0, t_hold=8.0, noise_F=NOISE_F, noise_d=NOISE_D, seed=7)
FAULTS = {
    "none": ({}, {}),
    "preamble": ({}, {"preamble": True}),
    "grams-force": ({}, {"force_unit": "gf"}),
    "negative compression": ({}, {"compression": -1, "advance": -1}),
    "tare drift": ({"offset": 4e-3, "drift": 1e-4}, {}),
    "pre-contact with a meniscus dip": ({"t_pre": 3.0, "approach": True, "dip": 1.5e-3, "dip_width": 0.25}, {}),
    "clock jitter": ({"jitter": 0.13}, {}),
    "100 Hz": ({"rate": 100.0}, {}),
    "split, clock restarts": ({}, {"split": True, "restart": True}),
    "split, clock continues": ({}, {"split": True, "restart": False}),
}
ALL = ({"offset": 4e-3, "drift": 1e-4, "t_pre": 3.0, "approach": True, "dip": 1.5e-3, "dip_width": 0.25,
        "jitter": 0.13, "rate": 100.0},
       {"preamble": True, "force_unit": "gf", "compression": -1, "advance": -1, "split": True, "restart": True})
CLEAN = {"preamble": False, "force_unit": "N", "compression": 1, "advance": 1}


def write(fmt, tmp_path, make_kw, write_kw):
    s = syn.make(**{**BASE, **make_kw})
    kw = {**CLEAN, **write_kw}
    if fmt == "bose":
        return s, syn.write_bose(tmp_path / "gel.csv", s, **kw)
    return s, syn.write_mts(tmp_path / "gel.txt", s, **kw)


def recovered(r, s, tare_level=None, t_tol=6e-5):
    """Check r against the truth s; return the contact error in samples."""
    ic = r.contact_index
    err = ic - (s.i_contact - 1)  # the truth's contact sample: the last one at or before t_contact
    assert abs(err) <= CONTACT_SAMPLES, err
    assert_allclose(r.t_record, s.t, atol=t_tol)
    assert_allclose(r.t, s.t[ic:] - s.t[ic], atol=2 * t_tol)
    assert_allclose(r.d, s.d[ic:] - s.d[ic], atol=5 * NOISE_D * np.sqrt(2) + 1e-9)
    v = (s.d[s.i_contact + 5] - s.d[s.i_contact]) / (s.t[s.i_contact + 5] - s.t[s.i_contact])
    assert abs(s.d[ic]) <= v * CONTACT_SAMPLES / BASE["rate"] + 1e-9  # contact displacement: truth's 0
    pre_t = s.t[:ic].mean() if tare_level is None else None
    left = s.drift * (s.t[ic:] - pre_t) if pre_t is not None else 0.0
    assert_allclose(r.F - left, s.F[ic:], atol=6 * NOISE_F)
    assert_allclose(r.F_raw - r.tare_offset, r.F)
    return err


@pytest.mark.parametrize("fmt", ["bose", "mts"])
@pytest.mark.parametrize("fault", list(FAULTS), ids=list(FAULTS))
def test_each_fault_alone(tmp_path, fmt, fault):
    make_kw, write_kw = FAULTS[fault]
    s, paths = write(fmt, tmp_path, make_kw, write_kw)
    r = read_record(paths)
    recovered(r, s)
    notes = "\n".join(r.notes)
    label = "Bose ElectroForce WinTest export" if fmt == "bose" else "MTS TestSuite DAQ export"
    assert notes.startswith(f"format: {label} (matched by its header)")
    want = {"grams-force": "[gf, units row", "negative compression": "compression: negative in the file (auto: ",
            "split, clock restarts": "'s clock restarts (its first time 0 s",
            "split, clock continues": "continues the clock (a gap of", "100 Hz": "(100 Hz)",
            "clock jitter": "uneven: the forward model reports at the record's own times",
            "pre-contact with a meniscus dip": "as a meniscus makes: not contact",
            "tare drift": "tare: the end-of-hold level differs from the pre-contact level by +0.01"}.get(fault)
    if want:
        assert want in notes, notes
    if fault == "none":
        assert "compression: positive in the file (auto: " in notes
        assert "advances as '" in notes and "' grows (auto: the plate's first movement)" in notes
    if fault == "negative compression":
        assert "' falls (auto: the plate's first movement)" in notes
    if fault == "clock jitter":
        assert 0.10 < r.sampling.spread <= 0.13


@pytest.mark.parametrize("fmt", ["bose", "mts"])
def test_all_faults_together(tmp_path, fmt):
    s, paths = write(fmt, tmp_path, *ALL)
    r = read_record(paths)
    recovered(r, s, t_tol=ALL[0]["jitter"] / 2 / ALL[0]["rate"] + 6e-5)
    notes = "\n".join(r.notes)
    for want in ("[gf, units row", "compression: negative in the file (auto", "' falls (auto", "clock restarts",
                 "a meniscus makes", "drift by +", "uneven"):
        assert want in notes, (want, notes)
    assert len(paths) == 2 and r.tare == "pre" and r.sampling.dt_median == pytest.approx(0.01, rel=0.01)
    # tare = "fit" carries the raw force (offset + drift + truth + noise) and the starting offset
    f = read_record(paths, tare="fit", tare_drift=True)
    ic = f.contact_index
    assert f.tare_offset == 0.0 and f.tare_drift
    assert_allclose(f.F, s.offset + s.drift * s.t[ic:] + s.F[ic:], atol=6 * NOISE_F)
    kept = np.ones(ic, bool)
    kept[slice(*f.contact.dip[2])] = False  # the dip's samples, which the tare leaves out
    assert f.contact.dip[2][0] < np.argmin(s.F_dip) < f.contact.dip[2][1]
    truth = np.mean((s.offset + s.drift * s.t + s.F_dip)[:ic][kept])
    assert f.tare_pre == pytest.approx(truth, abs=4 * NOISE_F / np.sqrt(kept.sum()))
    fit_note = "the fit makes the offset and a linear drift nuisance parameter(s), starting from +0.004"
    assert fit_note in "\n".join(f.notes)


@pytest.mark.parametrize("fmt", ["bose", "mts"])
def test_end_tare_reads_the_end_of_the_hold(tmp_path, fmt):
    s, paths = write(fmt, tmp_path, {"offset": 4e-3, "drift": 1e-4}, {})
    r = read_record(paths, tare="end")
    hold_end = s.t_ramp_end + BASE["t_hold"]
    tail = (s.t > hold_end - 0.05 * BASE["t_hold"] - 1e-9) & (s.t <= hold_end + 1e-9)
    truth = np.mean(s.F[tail] + s.offset + s.drift * s.t[tail])
    assert r.tare_end == pytest.approx(truth, abs=4 * NOISE_F / np.sqrt(tail.sum()) + 1e-6)
    assert r.tare_offset == r.tare_end
    assert "this assumes the body relaxes fully" in "\n".join(r.notes)


@pytest.mark.slow
@pytest.mark.parametrize("fmt", ["bose", "mts"])
def test_all_faults_together_over_seeds(tmp_path, fmt):
    """The all-faults record recovers the truth within the stated tolerances for 40 seeds."""
    errs = []
    for seed in range(40):
        s = syn.make(**{**BASE, **ALL[0], "seed": seed})
        kw = {**CLEAN, **ALL[1]}
        paths = (syn.write_bose if fmt == "bose" else syn.write_mts)(tmp_path / f"g{seed}.txt", s, **kw)
        errs.append(recovered(read_record(paths), s, t_tol=ALL[0]["jitter"] / 2 / ALL[0]["rate"] + 6e-5))
    assert max(map(abs, errs)) <= CONTACT_SAMPLES


def test_the_closed_form_is_the_convolution():
    """The synthetic truth is the standard linear solid: its closed form equals a direct
    numerical convolution of the relaxation modulus with the displacement rate."""
    kt, kd = [0.0, 2.0, 6.0, 8.0], [0.0, 1e-3, 1e-3, 0.4e-3]
    t = np.linspace(0, 10, 20001)
    F = syn.sls_force(t, kt, kd, 40.0, 60.0, 1.5)
    v = np.gradient(np.interp(t, kt, kd), t)
    for ti in (1.0, 2.0, 4.0, 7.0, 10.0):
        m = t <= ti
        G = 40.0 + 60.0 * np.exp(-(ti - t[m]) / 1.5)
        ref = np.trapezoid(G * v[m], t[m])
        assert F[np.searchsorted(t, ti)] == pytest.approx(ref, rel=2e-3)
