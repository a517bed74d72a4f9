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
GOAL_PCT = 1e-4  # issue 10: both paper cases, default integrator, default windows, every parameter


def truth_of(sc):
    b = sc.material.regions[0].branches[0]
    return dict(E=b.get("E"), c1=b.get("c1"), c2=b.get("c2"), gamma=b.poisson)


def run_identify(sc, res, **kw):
    return identify(res.times, res.normal, res.u_final, sc.mesh, sc.protocol.t_push, sc.protocol.t_keep, Settings(**kw))


@pytest.fixture(scope="module")
def default_runs():
    return {case: (rb.preset(case), simulate(rb.preset(case))) for case in ("paper-case-1", "paper-case-2")}


@pytest.mark.parametrize("case", ["paper-case-1", "paper-case-2"])
def test_paper_cases_within_1e4_percent(case, default_runs):
    """The default integrator (semi-implicit, inertia) and the lag-aware default windows."""
    sc, res = default_runs[case]
    est = run_identify(sc, res)
    err = est.errors_pct(truth_of(sc))
    for k in PARAMS:
        assert abs(err[k]) < GOAL_PCT, (k, err[k])
        assert abs(err[k]) < TABLE2[case][k], (k, err[k])
    d = est.diagnostics
    tau_v = truth_of(sc)["c1"] / truth_of(sc)["E"]
    alpha = est.values["alpha"]
    lag = min(8 * tau_v, 1 / alpha)  # the documented rule, with the true c1/E
    assert d["lag_s"] == pytest.approx(lag, rel=0.01)
    assert d["t1"] >= d["lag_s"] - 1e-9 and d["t1"] - d["lag_s"] < 0.5  # the first sample at or after it
    assert d["t2"] - sc.protocol.t_push >= d["lag_s"] - 1e-9
    assert "c1/E" in d["windows"]


def test_case1_window_start_was_the_c1_error(default_runs):
    """The 0.021 % c1 error that case 1 showed with the plain windows (first sample after 0 and
    after t_p) came from fitting inside the transient that decays over c1/E; the lag-aware
    windows remove it.  The transient is inertia's: a light body has none to remove."""
    sc, res = default_runs["paper-case-1"]
    plain = run_identify(sc, res, lag_multiple=0).errors_pct(truth_of(sc))
    assert 0.015 < plain["c1"] < 0.03
    light = sc.replace(material={"density": 1.0})
    err = run_identify(light, simulate(light), lag_multiple=0).errors_pct(truth_of(sc))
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


def _coverage(case, force_rel, disp_sd, sigma_disp, n=200, seed=20261213):
    sc = rb.preset(case)
    res = simulate(sc, "closed-form")
    truth = truth_of(sc)
    rng = np.random.default_rng(seed)
    hits = dict.fromkeys(PARAMS, 0)
    st = Settings(sigma_disp=sigma_disp)
    for _ in range(n):
        f = res.normal * (1 + force_rel * rng.standard_normal(res.normal.shape))
        u = res.u_final + disp_sd * rng.standard_normal(res.u_final.shape)
        est = identify(res.times, f, u, sc.mesh, sc.protocol.t_push, sc.protocol.t_keep, st)
        for k in PARAMS:
            hits[k] += abs(est.values[k] - truth[k]) <= 1.96 * est.stderr[k]
    return {k: v / n for k, v in hits.items()}, est


@pytest.mark.slow  # the slow tier (budget): coverage over replicates
@pytest.mark.stats
@pytest.mark.parametrize("case", ["paper-case-1", "paper-case-2"])
def test_standard_errors_cover_the_truth(case):
    """200 replicates with 1 % Gaussian relative force noise: 95 % intervals cover 90-99 %."""
    cover, _ = _coverage(case, 0.01, 0.0, 0.0)
    assert all(0.90 <= c <= 0.99 for c in cover.values()), cover


@pytest.mark.stats
@pytest.mark.slow  # the slow tier (budget): coverage over replicates; test_standard_errors_cover_the_truth stays
@pytest.mark.parametrize("case", ["paper-case-1", "paper-case-2"])
def test_standard_errors_include_position_noise(case):
    """1 % force noise and 2 um position noise, --sigma-disp set to the truth: 90-99 % for every
    parameter.  Left out (sigma_disp = 0), the same intervals are far too narrow."""
    cover, est = _coverage(case, 0.01, 2e-6, 2e-6)
    assert all(0.90 <= c <= 0.99 for c in cover.values()), cover
    assert "position noise sigma_disp = 2e-06 m (given)" in est.diagnostics["stderr_includes"]
    narrow, _ = _coverage(case, 0.01, 2e-6, 0.0, n=60)
    assert min(narrow.values()) < 0.8, narrow


def test_sigma_disp_auto_is_estimated_from_held_coordinates():
    sc = rb.preset("paper-case-2")
    res = simulate(sc, "closed-form")
    rng = np.random.default_rng(3)
    u = res.u_final + 2e-6 * rng.standard_normal(res.u_final.shape)
    d = run_identify(sc, res.__class__(**{**res.__dict__, "u_final": u})).diagnostics
    assert d["sigma_disp"] == pytest.approx(2e-6, rel=0.15)
    assert d["sigma_disp_source"] == "estimated from the 125 coordinates the protocol holds at zero"
    clean = run_identify(sc, res).diagnostics
    assert clean["sigma_disp"] == 0.0 and "exactly zero" in clean["stderr_includes"]


def test_position_sensitivity_matches_finite_differences():
    """d(lambda2, mu2, r)/d(a, b) of the delta method against refits (weights held fixed:
    uniform), so the position-noise errors rest on the right derivative."""
    from rheobatch.identify import closed_form as cf
    from rheobatch.identify import uncertainty as un
    from rheobatch.identify import windows
    sc = rb.preset("paper-case-1")
    res = simulate(sc, "closed-form")
    fy = res.normal * (1 + 0.01 * np.random.default_rng(1).standard_normal(res.normal.shape))
    st = Settings(t1=3.0, t2=123.0, weights="uniform")
    a, b = cf.geometry_vectors(sc.mesh, res.u_final, 120.0, sc.mesh.bottom_nodes)
    win = windows.choose(res.times, fy, 120.0, 120.0, st)
    f = cf.fit(res.times, fy, a, b, 120.0, win, st)
    res2 = (f.y2 - cf.push_model(f.alpha, f.tau2, f.theta2, a, b)).ravel()
    g_r = un._ratio_grad(f.alpha, f.A, f.theta2, a, b, 120.0, win.t1, win.t2, f.r)
    S = un._ab_sensitivity(f, a, b, res2, np.linalg.inv(f.H2), g_r, 120.0)
    nb = len(a)
    h = 1e-6 * np.abs(np.r_[a, b]).max()

    def q(da):
        ff = cf.fit(res.times, fy, a + da[:nb], b + da[nb:], 120.0, win, st)
        return np.array([ff.values[k] for k in ("alpha", "lambda2", "mu2", "r")])
    num = np.stack([(q(h * e) - q(-h * e)) / (2 * h) for e in np.eye(2 * nb)], axis=1)
    np.testing.assert_allclose(num[1:], S[1:], rtol=1e-5, atol=1e-7 * np.abs(S[1:]).max())
    assert np.all(S[0] == 0)  # alpha does not depend on the positions


@pytest.mark.parametrize("q", [(0.4, 0.0, 200.0, 1.4), (0.4, 300.0, 200.0, 1.0), (0.4, 300.0, 200.0, 1.4)])
def test_back_transform_jacobian_is_analytic(q):
    """d(E, c1, c2, gamma)/d(alpha, lambda2, mu2, r) by central differences with an absolute
    step: the old step 1e-6 |q| was 0 where lambda2 = 0 (nu = 0) or r - 1 = 0."""
    from rheobatch.identify.closed_form import params_jacobian, to_params
    J = params_jacobian(*q)
    num = np.zeros((4, 4))
    for k in range(4):
        dq = np.zeros(4)
        dq[k] = 1e-6
        fp, fm = to_params(*(np.array(q) + dq)), to_params(*(np.array(q) - dq))
        num[:, k] = [(fp[p] - fm[p]) / 2e-6 for p in PARAMS]
    assert np.all(np.isfinite(J))
    np.testing.assert_allclose(J, num, rtol=1e-6, atol=1e-8)


def test_relative_error_of_a_true_zero_is_undefined():
    from rheobatch.identify import Estimate
    e = Estimate(values=dict(E=1.0, c1=1.0, c2=1.0, gamma=0.01), stderr={})
    err = e.errors_pct(dict(E=2.0, c1=1.0, c2=1.0, gamma=0.0))
    assert err["E"] == -50.0 and err["gamma"] is None


def test_windows_are_reported_and_settable():
    sc = rb.preset("paper-case-2")
    res = simulate(sc, "closed-form")
    est = run_identify(sc, res, t1=2.0, t2=81.0, keep_end=100.0)
    d = est.diagnostics
    assert (d["t1"], d["t2"], d["keep_end"]) == (2.0, 81.0, 100.0)
    assert d["windows"] == "t1 given; t2 given; keep_end given" and d["lag_s"] == 0.0
    assert d["n_keep"] == 39 and d["n_push"] == 157
    assert d["cond_split"] > 1


def test_bad_data_errors():
    sc = rb.preset("paper-case-2")
    res = simulate(sc, "closed-form")
    args = (res.u_final, sc.mesh, 80.0, 60.0)
    with pytest.raises(InputError, match=r"keep window: needs >= 4 samples in \[80.5, 81\] s \(got 2\)"):
        identify(res.times, res.normal, *args, Settings(t2=80.5, keep_end=81.0))
    flat = res.normal.copy()
    keep = (res.times > 80) & (res.times <= 140)
    flat[keep] = flat[np.flatnonzero(keep)[0]]
    with pytest.raises(InputError, match=r"forces: do not relax during keep"):
        identify(res.times, flat, *args)
    cut = res.times < 70
    with pytest.raises(InputError, match=r"protocol.t_push: t_p = 80 s lies outside the data \[0, 69.5\] s"):
        identify(res.times[cut], res.normal[cut], *args)
    bad = res.normal.copy()
    bad[3, 2] = np.nan
    with pytest.raises(InputError, match="forces:fy: contains NaN"):
        identify(res.times, bad, *args)


def test_library_never_raises_linear_algebra_errors():
    """nu = 0 (a, b collinear), zero displacements, a wrong sign: each a named error."""
    from rheobatch.errors import ImplausibleEstimate, NotIdentifiable
    sc = rb.preset("paper-case-2").replace(material={"poisson": 0.0}, effects={"inertia": False})
    res = simulate(sc)
    args = (sc.mesh, 80.0, 60.0)
    with pytest.raises(NotIdentifiable, match=r"gamma: Poisson ratio not identifiable from these forces: cond = "):
        identify(res.times, res.normal, res.u_final, *args)
    with pytest.raises(NotIdentifiable, match=r"cond = inf"):
        identify(res.times, res.normal, 0 * res.u_final, *args)
    sc = rb.preset("paper-case-2")
    res = simulate(sc, "closed-form")
    with pytest.raises(ImplausibleEstimate) as e:
        identify(res.times, res.normal, -res.u_final, *args)
    assert e.value.exit_code == 4 and e.value.values["E"] < 0
    with pytest.raises(InputError, match=r"forces:fy: mostly negative during the push"):
        identify(res.times, -res.normal, res.u_final, *args)


def test_vanished_keep_forces_are_not_identifiable_on_relative_weights_too():
    """Keep forces that vanish leave the keep fit's alpha undefined (0 / 0); with relative
    weights this was a ValueError from scipy's nnls (a defect that stopped a sweep), now it
    is the estimator's own verdict, as with uniform weights."""
    from rheobatch.errors import NotIdentifiable
    sc = rb.preset("paper-case-2")
    res = simulate(sc, "closed-form")
    fy = res.normal.copy()
    fy[res.times > 80.0] = 0.0
    for weights in ("relative", "uniform"):
        with pytest.raises(NotIdentifiable, match=r"^forces: the keep fit \(Eq. 9\) did not converge on "):
            identify(res.times, fy, res.u_final, sc.mesh, 80.0, 60.0, Settings(lag_multiple=0.0, weights=weights))


def test_bias_regime_warning_carries_the_numbers():
    """t_p = 10 s on case 1: alpha t_p = 1.8, c1 far off with a tiny standard error: say so."""
    sc = rb.preset("paper-case-1").replace(protocol={"t_push": 10.0}, effects={"inertia": False})
    est = run_identify(sc, simulate(sc))
    assert abs(est.errors_pct(truth_of(sc))["c1"]) > 10
    assert est.warnings == ["bias regime: alpha t_p = 1.78 < 15: the push force has not reached its plateau, so "
                            "Eq. 14's ratio and with it c1 are biased (the standard errors do not include this)"]
    sc = rb.preset("paper-case-2").replace(protocol={"t_keep": 5.0}, effects={"inertia": False})
    est = run_identify(sc, simulate(sc))
    assert est.warnings == ["bias regime: alpha t_k = 2.14 < 4: the keep force has not relaxed, so E, c1 and c2 are "
                            "biased, by one common factor on exact data (alpha and r are not; the standard errors do "
                            "not include this)"]
    err = est.errors_pct(truth_of(sc))  # what the warning says: one common factor, alpha and r exact
    assert abs(err["E"]) > 0.01 and max(abs(err[k] / err["E"] - 1) for k in ("c1", "c2")) < 1e-6
    assert abs(est.values["alpha"] / (300.0 / 700.0) - 1) < 1e-9 and abs(est.values["r"] / 1.4 - 1) < 1e-9
    sc = rb.preset("paper-case-2")
    assert run_identify(sc, simulate(sc, "closed-form")).warnings == []


def test_lag_only_where_the_transient_outweighs_the_noise(default_runs):
    """Clean records get the lag; noisy ones keep the plain windows, which are more precise
    there (the lag would drop the largest keep samples), unless lag_max_noise allows it."""
    sc, res = default_runs["paper-case-1"]
    clean = run_identify(sc, res).diagnostics
    assert clean["lag_s"] > 0 and clean["first_pass_noise"] < 1e-5
    noisy = res.normal * (1 + 1e-3 * np.random.default_rng(4).standard_normal(res.normal.shape))
    d = identify(res.times, noisy, res.u_final, sc.mesh, 120.0, 120.0).diagnostics
    assert d["lag_s"] == 0.0 and (d["t1"], d["t2"]) == (0.5, 120.5)
    assert d["windows"].startswith("defaults at the first sample of each phase (no lag: the force noise (residual "
                                   "rms 0.00062 of the peak) outweighs the transient a lag avoids (limit 0.0001))")
    forced = identify(res.times, noisy, res.u_final, sc.mesh, 120.0, 120.0, Settings(lag_max_noise=1.0))
    assert forced.diagnostics["lag_s"] > 0


def test_default_weights_on_per_node_noise_over_five_seeds():
    """Issue 22 §3: per-node sensors with an absolute noise (0.81 % of the peak total force on
    each node, as a 2.7e-4 N sensor under a 0.334 N body) and the default weights.  Relative
    weights (1 / model^2) let the noise of the near-zero readings at the end of keep steer the
    fit: 'do not relax during keep (alpha = 3e-10)' on 4 of these 5 seeds.  The default now
    fits the noise model to the first pass's residuals: an absolute error gives the weights of
    --weights uniform, and every seed is estimated within 4 standard errors."""
    sc = rb.preset("paper-case-2")
    res = simulate(sc, "closed-form")
    sd = 0.0081 * float(np.abs(res.total_normal).max())
    truth = truth_of(sc)
    for seed in range(5):
        rng = np.random.default_rng(seed)
        f = res.normal + sd * rng.standard_normal(res.normal.shape)
        args = (res.times, f, res.u_final, sc.mesh, sc.protocol.t_push, sc.protocol.t_keep)
        est = identify(*args, Settings(sigma_disp=0.0))
        uni = identify(*args, Settings(sigma_disp=0.0, weights="uniform"))
        for k in PARAMS:
            assert abs(est.values[k] - truth[k]) < 4 * est.stderr[k], (seed, k, est.values[k], est.stderr[k])
            assert est.values[k] == pytest.approx(uni.values[k], rel=1e-9)
        assert est.imprecise() == [] and not any("standard error" in w for w in est.warnings)


def test_relative_noise_keeps_relative_weights():
    """The noise model drops a term the residuals do not show: 1 % relative noise gets the
    relative weights 1 / model^2 (an absolute floor only where an absolute error is there)."""
    from rheobatch.identify.closed_form import noise_model
    rng = np.random.default_rng(0)
    m = np.linspace(1e-4, 1.0, 2000)
    s_abs2, s_rel2 = noise_model(m, 0.01 * m * rng.standard_normal(m.size))
    assert s_abs2 == 0.0 and np.sqrt(s_rel2) == pytest.approx(0.01, rel=0.1)
    s_abs2, s_rel2 = noise_model(m, 0.01 * rng.standard_normal(m.size))  # absolute only
    assert s_rel2 == 0.0 and np.sqrt(s_abs2) == pytest.approx(0.01, rel=0.1)
    both = np.sqrt(9e-6 + (0.02 * m) ** 2) * rng.standard_normal(m.size)
    s_abs2, s_rel2 = noise_model(m, both)
    assert np.sqrt(s_abs2) == pytest.approx(3e-3, rel=0.25) and np.sqrt(s_rel2) == pytest.approx(0.02, rel=0.1)


def test_a_standard_error_over_half_the_value_is_a_verdict():
    """Issue 22 §3: c1 = 147,233 +- 4.79e6 was printed with exit 0; such a number is a verdict."""
    from rheobatch.identify import Estimate
    est = Estimate(values=dict(E=300.0, c1=147233.0, c2=500.0, gamma=0.35),
                   stderr=dict(E=3.0, c1=4.79e6, c2=2.0, gamma=1.95))
    assert est.imprecise() == ["c1", "gamma"]
    assert est.imprecise_text("c1") == ("standard error 4.79e+06 Pa*s for c1 = 1.472e+05, over 50 % of the value: "
                                        "these data do not determine it (more samples, less noise, or a longer push "
                                        "and keep)")
    assert "over 0.1:" in est.imprecise_text("gamma")
