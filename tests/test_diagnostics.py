"""The fit's diagnostics (rheobatch.updating.diagnostics) on synthetic Jacobians and residuals:
covariance against a direct inverse, the identifiability verdict on constructed flat
directions, the misfit test on white noise and on a smooth curve, the information criteria
against their formulas.  Milliseconds each: no forward run."""
import math
from types import SimpleNamespace

import numpy as np
import pytest

from rheobatch.models.parameters import Parameter
from rheobatch.updating.diagnostics import _covariance, _identifiability, information, misfit_verdict

E = Parameter("E", 0, 0, "E", "Pa")
C1 = Parameter("c1", 0, 0, "c1", "Pa*s")
C2 = Parameter("c2", 0, 0, "c2", "Pa*s")
NU = Parameter("gamma", 0, None, "poisson", "-")
FREE = [E, C1, C2, NU]
VALS = {"E": 300.0, "c1": 200.0, "c2": 500.0, "gamma": 0.35}


def test_covariance_is_the_inverse_of_jtj_in_the_parameters_units():
    J = np.random.default_rng(0).standard_normal((50, 4))
    se, corr = _covariance(J, FREE, VALS)
    cov = np.linalg.inv(J.T @ J)
    se_x = np.sqrt(np.diag(cov))
    # log coordinates for moduli (se = value * se_x), units of 0.1 for the Poisson ratio
    assert se == pytest.approx([300.0 * se_x[0], 200.0 * se_x[1], 500.0 * se_x[2], 0.1 * se_x[3]], rel=1e-10)
    assert corr == pytest.approx(cov / np.outer(se_x, se_x), abs=1e-12)
    assert np.diag(corr) == pytest.approx(np.ones(4))


def test_a_direction_the_data_do_not_see_has_an_infinite_standard_error_without_a_warning():
    J = np.random.default_rng(1).standard_normal((30, 4))
    J[:, 3] = 0.0  # nothing depends on the Poisson ratio
    with np.errstate(all="raise"):  # no RuntimeWarning (issue 21: none may reach stderr)
        se, corr = _covariance(J, FREE, VALS)
    assert np.isinf(se[3]) and np.all(np.isfinite(se[:3]))
    cov = np.linalg.inv(J[:, :3].T @ J[:, :3])  # the others as if gamma were held
    assert se[:3] == pytest.approx(np.array([300.0, 200.0, 500.0]) * np.sqrt(np.diag(cov)), rel=1e-10)
    assert np.all(np.isfinite(corr))


def test_identifiability_names_the_parameters_of_a_flat_direction_and_what_they_trade_against():
    rng = np.random.default_rng(2)
    J = rng.standard_normal((40, 4))
    J[:, 1] = -J[:, 0] + 1e-8 * rng.standard_normal(40)  # log E + log c1 is all the data see of the two
    ident, dirs, sv = _identifiability(J, FREE)
    assert ident == {"E": False, "c1": False, "c2": True, "gamma": True}
    assert len(dirs) == 1
    d = dirs[0]
    assert set(d.params) == {"E", "c1"} and d.reason == "flat"
    assert abs(d.components["E"]) == pytest.approx(1 / math.sqrt(2), abs=1e-3)
    assert d.components["E"] == pytest.approx(d.components["c1"], abs=1e-3)  # the direction (1, 1)/sqrt 2
    assert d.singular_value == pytest.approx(sv[-1]) and d.singular_value < 1e-5
    assert sv[0] == 1.0 and np.all(np.diff(sv) <= 0)
    assert str(d).startswith(f"{d.who} not identifiable from these data (direction ")


def test_identifiability_of_a_well_posed_jacobian_and_the_threshold():
    J = np.diag([1.0, 1e-2, 1e-4, 1e-6]) @ np.eye(4)
    J = np.vstack([J, np.zeros((6, 4))])
    ident, dirs, sv = _identifiability(J, FREE)
    assert ident == {"E": True, "c1": True, "c2": True, "gamma": False} and len(dirs) == 1
    assert dirs[0].params == ("gamma",) and dirs[0].against == () and dirs[0].components == {"gamma": 1.0}
    assert "log gamma" not in str(dirs[0]) and "+1.00 gamma" in str(dirs[0])
    ident, dirs, _ = _identifiability(J, FREE, rcond=1e-3)  # a looser limit takes c2 too
    assert [d.params for d in dirs] == [("c2",), ("gamma",)] and not ident["c2"]


def test_a_small_trade_off_component_is_named_as_what_it_trades_against():
    J = np.eye(4)
    v = np.array([0.97, 0.0, 0.0, 0.2431])  # mostly E, a little gamma: E is not identified, against gamma
    v /= np.linalg.norm(v)
    J = J - np.outer(J @ v, v) * (1 - 1e-7)
    ident, dirs, _ = _identifiability(J, FREE)
    assert dirs[0].params == ("E",) and dirs[0].against == ("gamma",) and ident["gamma"]
    assert ": it trades off against gamma (direction +0.97 log E +0.24 gamma" in str(dirs[0])


def test_misfit_passes_white_noise_and_flags_a_smooth_residual_curve():
    rng = np.random.default_rng(3)
    noise = rng.standard_normal((400, 1))
    v = misfit_verdict(noise, 1e-3 * noise, peak=1.0, noise_given=False)
    assert abs(v["residual_lag1"]) < 3 / math.sqrt(400) and not v["misfit"] and v["warnings"] == []
    t = np.linspace(0, 1, 400)[:, None]
    curve = np.sin(3 * t)
    v = misfit_verdict(curve, 1e-3 * curve, peak=1.0, noise_given=False)
    assert v["residual_lag1"] > 0.9 and v["misfit"]
    assert v["warnings"][0].startswith("the force residuals are correlated in time (lag-1 autocorrelation 1.00")


def test_misfit_with_a_given_noise_level_flags_residuals_larger_than_it():
    noise = np.random.default_rng(4).standard_normal((300, 2))
    assert not misfit_verdict(noise, noise, 10.0, noise_given=True)["misfit"]
    v = misfit_verdict(3 * noise, 3 * noise, 10.0, noise_given=True)
    assert v["misfit"] and v["warnings"][0].startswith("the force residuals during push and keep are 3 x the noise")
    assert not misfit_verdict(3 * noise, 3 * noise, 10.0, noise_given=False)["misfit"]  # estimated: rms is 1
    exact = misfit_verdict(np.sin(np.arange(300.0))[:, None], np.full((300, 1), 1e-9), 10.0, noise_given=True)
    assert not exact["misfit"]  # round-off residuals: no noise to test
    assert misfit_verdict(np.zeros((5, 1)), np.zeros((5, 1)), 1.0, False) == {}


def test_information_criteria_with_given_and_estimated_noise():
    res = SimpleNamespace(names=["E", "c1", "c2"], held={}, n_residuals=120, chi2=130.0)
    assert information(res, {}, known_sigma=True) == pytest.approx((130.0 + 6, 130.0 + 3 * math.log(120)))
    groups = {"forces": (100, 2.5e-4), "disp": (20, 8e-10)}
    m2ll = 100 * math.log(2.5e-4 / 100) + 20 * math.log(8e-10 / 20)  # the profile likelihood per group
    assert information(res, groups, known_sigma=False) == pytest.approx((m2ll + 6, m2ll + 3 * math.log(120)))


def test_held_parameters_count_in_the_information_criteria():
    """A parameter the data did not determine (held at its start) is still the model's: an
    over-parameterised model must not gain from the parameters it could not use."""
    fitted = SimpleNamespace(names=["E", "c1"], held={"c2": 500.0}, n_residuals=120, chi2=130.0)
    assert information(fitted, {}, known_sigma=True) == pytest.approx((130.0 + 6, 130.0 + 3 * math.log(120)))
