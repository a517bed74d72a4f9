"""The estimator on exact, simulated and noisy data."""
import numpy as np
import pytest

import rheobatch as rb
from rheobatch.errors import InputError
from rheobatch.identify import PARAMS, Settings, identify
from rheobatch.simulate import simulate

# Table 2 of the paper: identification error [%]
TABLE2 = {"paper-case-1": dict(E=0.158, c1=0.172, c2=0.017, gamma=0.023),
          "paper-case-2": dict(E=0.086, c1=0.031, c2=0.063, gamma=0.057)}
# what rheobatch's default integrator + default windows reach (measured; see README)
REACHED = {"paper-case-1": dict(E=1e-3, c1=0.025, c2=1e-3, gamma=1e-4),
           "paper-case-2": dict(E=1e-5, c1=5e-5, c2=1e-6, gamma=1e-6)}


def truth_of(sc):
    m = sc.material
    return dict(E=m.E[0], c1=m.c1[0], c2=m.c2[0], gamma=m.nu[0])


def run_identify(sc, res, **kw):
    return identify(res.times, res.fy, res.u_final, sc.mesh, sc.protocol.t_push, sc.protocol.t_keep, Settings(**kw))


@pytest.mark.parametrize("case", ["paper-case-1", "paper-case-2"])
def test_paper_cases_beat_table2(case):
    sc = rb.preset(case)
    res = simulate(sc)  # default integrator: semi-implicit with inertia
    est = run_identify(sc, res)
    err = est.errors_pct(truth_of(sc))
    for k in PARAMS:
        assert abs(err[k]) < TABLE2[case][k], (k, err[k])
        assert abs(err[k]) < REACHED[case][k], (k, err[k])


def test_case1_c1_bias_is_inertia():
    """The one parameter above 0.01 % (case 1 c1, 0.021 %) is biased by inertia, which the
    estimator ignores: with a light body the same run identifies c1 to < 1e-5 %."""
    sc = rb.preset("paper-case-1").replace(material={"density": 1.0})
    err = run_identify(sc, simulate(sc)).errors_pct(truth_of(sc))
    assert max(abs(v) for v in err.values()) < 1e-4


@pytest.mark.parametrize("case", ["paper-case-1", "paper-case-2"])
def test_exact_on_closed_form_data(case):
    sc = rb.preset(case)
    res = simulate(sc, "closed-form")
    est = run_identify(sc, res)
    truth = truth_of(sc)
    for k in PARAMS:
        assert abs(est.values[k] - truth[k]) <= 1e-8 * abs(truth[k]), k
    # Lame-type values too
    lam2 = truth["c2"] * truth["gamma"] / ((1 + truth["gamma"]) * (1 - 2 * truth["gamma"]))
    np.testing.assert_allclose(est.values["lambda2"], lam2, rtol=1e-8)
    np.testing.assert_allclose(est.values["r"], (truth["c1"] + truth["c2"]) / truth["c2"], rtol=1e-8)


def test_uniform_weights_also_exact():
    sc = rb.preset("paper-case-2")
    res = simulate(sc, "closed-form")
    est = run_identify(sc, res, weights="uniform")
    for k, v in truth_of(sc).items():
        assert abs(est.values[k] - v) <= 1e-8 * abs(v)


@pytest.mark.parametrize("case", ["paper-case-1", "paper-case-2"])
def test_standard_errors_cover_the_truth(case):
    """200 replicates with 1 % Gaussian relative force noise: 95 % intervals cover 90-99 %."""
    sc = rb.preset(case)
    res = simulate(sc, "closed-form")
    truth = truth_of(sc)
    rng = np.random.default_rng(20261213)
    hits = dict.fromkeys(PARAMS, 0)
    n = 200
    for _ in range(n):
        noisy = res.fy * (1 + 0.01 * rng.standard_normal(res.fy.shape))
        est = identify(res.times, noisy, res.u_final, sc.mesh, sc.protocol.t_push, sc.protocol.t_keep)
        for k in PARAMS:
            hits[k] += abs(est.values[k] - truth[k]) <= 1.96 * est.stderr[k]
    cover = {k: v / n for k, v in hits.items()}
    assert all(0.90 <= c <= 0.99 for c in cover.values()), cover


def test_windows_are_reported_and_settable():
    sc = rb.preset("paper-case-2")
    res = simulate(sc, "closed-form")
    est = run_identify(sc, res, t1=2.0, t2=81.0, keep_end=100.0)
    d = est.diagnostics
    assert (d["t1"], d["t2"], d["keep_end"]) == (2.0, 81.0, 100.0)
    assert d["n_keep"] == 39 and d["n_push"] == 157
    assert d["cond_split"] > 1


def test_bad_data_errors():
    sc = rb.preset("paper-case-2")
    res = simulate(sc, "closed-form")
    args = (res.u_final, sc.mesh, 80.0, 60.0)
    with pytest.raises(InputError, match=r"keep window: needs >= 4 samples in \[80.5, 81\] s \(got 2\)"):
        identify(res.times, res.fy, *args, Settings(keep_end=81.0))
    flat = res.fy.copy()
    keep = (res.times > 80) & (res.times <= 140)
    flat[keep] = flat[np.flatnonzero(keep)[0]]
    with pytest.raises(InputError, match=r"forces: do not relax during keep"):
        identify(res.times, flat, *args)
    cut = res.times < 70
    with pytest.raises(InputError, match=r"protocol.t_push: t_p = 80 s lies outside the data \[0, 69.5\] s"):
        identify(res.times[cut], res.fy[cut], *args)
    bad = res.fy.copy()
    bad[3, 2] = np.nan
    with pytest.raises(InputError, match="forces:fy: contains NaN"):
        identify(res.times, bad, *args)
