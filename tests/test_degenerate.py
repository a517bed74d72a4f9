"""Degenerate effects (model notes section 2): each limit is a tested path with the right behaviour."""
import numpy as np
import pytest

from rheobatch.errors import InputError
from rheobatch.identify import identify
from rheobatch.simulate import simulate

from .conftest import rel_err, small_scene

QS = {"inertia": False}


def top_uy(sc, res):
    return res.u_final[sc.mesh.top_nodes, 1].mean()


@pytest.mark.kernels
def test_maxwell_body_c1_zero():
    sc = small_scene(effects={**QS, "voigt_viscosity": False})
    qs, cf = simulate(sc, "quasi-static"), simulate(sc, "closed-form")
    assert rel_err(qs.total_fy, cf.total_fy) < 1e-9
    # no Voigt viscosity: no instantaneous viscous jump; the push force builds up as 1 - exp(-alpha t)
    np.testing.assert_allclose(qs.total_fy[1] / qs.total_fy[16], (1 - np.exp(-0.3)) / (1 - np.exp(-4.8)), rtol=1e-9)
    # on release the elastic part recovers at once, the plastic part stays
    E, c2 = 300.0, 500.0
    a = E / c2
    V, tp, tk, d = 0.01 / 8, 8.0, 6.0, 0.01
    s_p = V * tp - (V / a) * (1 - np.exp(-a * tp))
    s_r = d - (d - s_p) * np.exp(-a * tk)
    # the step that spans the instantaneous recovery lets e_D creep for one step (8.5e-5 here)
    np.testing.assert_allclose(-top_uy(sc, qs), s_r, rtol=3e-4)


@pytest.mark.kernels
def test_kelvin_voigt_body_recovers_fully():
    sc = small_scene(effects={**QS, "plastic_flow": False}, protocol={"t_release": 2.0})
    qs = simulate(sc, "quasi-static")
    # no flow: the keep force does not relax and the body creeps back after release
    keep = (qs.times > 9.0) & (qs.times <= 14.0)
    assert np.ptp(qs.total_fy[keep]) < 1e-9 * qs.total_fy.max()
    # trapezoidal Kelvin-Voigt step: second-order error, 1.4e-3 after 40 steps of x = 0.075
    np.testing.assert_allclose(-top_uy(sc, qs), 0.01 * np.exp(-(300.0 / 200.0) * 2.0), rtol=3e-3)


@pytest.mark.kernels
def test_elastic_body():
    sc = small_scene(effects={**QS, "plastic_flow": False, "voigt_viscosity": False})
    qs, cf = simulate(sc, "quasi-static"), simulate(sc, "closed-form")
    pk = qs.times <= 14.0
    assert rel_err(qs.total_fy[pk], cf.total_fy[pk]) < 1e-9
    # force follows the displacement exactly: linear ramp, constant hold
    ramp = qs.times <= 8.0
    np.testing.assert_allclose(qs.total_fy[ramp], cf.total_fy[ramp][-1] * qs.times[ramp] / 8.0, rtol=1e-9, atol=1e-15)
    assert np.max(np.abs(qs.u_final)) < 1e-12  # back to the initial shape


@pytest.mark.kernels
def test_zero_length_keep():
    sc = small_scene(effects=QS, protocol={"t_keep": 0.0})
    res = simulate(sc, "quasi-static")
    assert [p["name"] for p in res.phases] == ["push", "release"]
    cf = simulate(sc, "closed-form")
    assert rel_err(res.total_fy[res.times <= 8.0], cf.total_fy[cf.times <= 8.0]) < 1e-9
    with pytest.raises(InputError, match=r"protocol.t_keep: the estimator needs a keep phase"):
        identify(res.times, res.normal, res.u_final, sc.mesh, 8.0, 0.0)


def test_no_release_ends_after_keep():
    sc = small_scene(effects={**QS, "release": False})
    res = simulate(sc)
    assert res.times[-1] == 14.0
    np.testing.assert_allclose(top_uy(sc, res), -0.01)
