"""Models that fit real gels (issue 21 §4): the generalized Maxwell (Prony) body as a named
candidate, branches numbered by relaxation time, a parameter the fit never moved not called
identifiable, adequacy in numbers, the strain-level note, and no stray RuntimeWarning."""
import warnings

import numpy as np
import pytest

import rheobatch as rb
from rheobatch.data import Measurements
from rheobatch.updating import CANDIDATES, FitOptions, candidate, expand, fit
from rheobatch.updating.labels import renaming

BODY = {"poisson": 0.35, "branches": [{"kind": "spring", "E": 60.0}, {"kind": "maxwell", "E": 200.0, "c": 400.0},
                                      {"kind": "maxwell", "E": 100.0, "c": 3000.0}]}
PROTO = dict(mesh={"nodes": [3, 3, 3], "spacing": [0.02] * 3},
             protocol={"depth": 0.004, "t_push": 20.0, "t_keep": 60.0, "t_release": 20.0},
             effects={"inertia": False}, output={"dt": 1.0})
TRUTH = {"b0.E": 60.0, "b1.E": 200.0, "b1.c": 400.0, "b2.E": 100.0, "b2.c": 3000.0, "gamma": 0.35}


@pytest.fixture(scope="module")
def gel():
    """A spring and two Maxwell branches (relaxation times 2 s and 30 s), simulated; the
    three-element scene the candidates are built on."""
    r = rb.simulate(rb.from_dict({"material": BODY, **PROTO}))
    base = rb.from_dict({"material": {"E": 300.0, "c1": 200.0, "c2": 500.0, "poisson": 0.35}, **PROTO})
    return r, base


def test_prony_models_are_candidates_with_relaxation_times_spread_over_the_record(gel):
    _, base = gel
    assert CANDIDATES[-4:] == ("prony-1", "prony-2", "prony-3", "prony-4")
    assert expand(["three-element", "prony"]) == ["three-element", "prony-1", "prony-2", "prony-3", "prony-4"]
    m = candidate("prony-3", base)
    kinds = [b.kind for b in m.regions[0].branches]
    assert kinds == ["spring", "maxwell", "maxwell", "maxwell"]
    taus = [b.get("c") / b.get("E") for b in m.regions[0].branches[1:]]
    assert taus == pytest.approx([0.8, 8.0, 80.0])  # a factor 100 ending at push + keep (80 s)


@pytest.mark.e2e
def test_a_prony_body_is_recovered_with_branches_numbered_by_relaxation_time(gel):
    """Started with its branches the wrong way round (b1 slow, b2 fast), the fit finds the
    truth and numbers the branches fastest first, with the standard errors and the
    identifiability following their parameters."""
    r, base = gel
    sc = base.with_material(candidate("prony-2", base))
    start = {"b0.E": 50.0, "b1.E": 120.0, "b1.c": 2500.0, "b2.E": 250.0, "b2.c": 600.0, "gamma": 0.3}
    data = Measurements(times=r.times, forces=r.total_normal[:, None], u_final=r.u_final)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # issue 21: none may reach stderr
        res = fit(sc, data, FitOptions(forces="total", start=start))
    assert res.ok and set(res.values) == set(TRUTH)
    assert max(abs(res.values[k] / v - 1) for k, v in TRUTH.items()) < 1e-6
    assert list(res.values) == ["b0.E", "b1.E", "b1.c", "b2.E", "b2.c", "gamma"]
    assert res.values["b1.c"] / res.values["b1.E"] < res.values["b2.c"] / res.values["b2.E"]
    assert res.start["b2.c"] == 2500.0  # the start of the branch now called b2 (the slow one)
    assert set(res.names) == set(TRUTH) and res.units["b2.c"] == "Pa*s"
    assert res.adequacy["verdict"].startswith("the model follows the data to their noise")


def test_renaming_orders_a_kind_by_relaxation_time_and_keeps_named_groups():
    m = candidate("prony-2", rb.from_dict({"material": {"E": 300.0, "c1": 200.0, "c2": 500.0}, **PROTO}))
    vals = {"b0.E": 1.0, "b1.E": 1.0, "b1.c": 50.0, "b2.E": 1.0, "b2.c": 5.0, "gamma": 0.3}
    assert renaming(m, ["body"], vals, set()) == {"b1.E": "b2.E", "b1.c": "b2.c", "b2.E": "b1.E", "b2.c": "b1.c"}
    assert renaming(m, ["body"], vals, {"b1.E"}) == {}  # the user named b1.E (--fix): its labels stay
    assert renaming(m, ["body"], {**vals, "b1.c": 1.0}, set()) == {}


@pytest.mark.slow
def test_a_parameter_the_fit_never_moved_is_not_identifiable(gel):
    """Issue 21: one stayed exactly at its start value and was reported identifiable (standard
    error 7.2).  From one load cell a four-branch body is poorly determined: every parameter
    reported identifiable moved from its start, and the fit says which did not."""
    r, base = gel
    sc = base.with_material(candidate("prony-4", base))
    sf = 0.0075 * float(np.abs(r.total_normal).max())
    f = r.total_normal + sf * np.random.default_rng(0).standard_normal(len(r.times))
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        res = fit(sc, Measurements(times=r.times, forces=f[:, None]),
                  FitOptions(forces="total", displacements="none", fix={"gamma": 0.35}))
    for k, ok in res.identifiable.items():
        if ok and k not in res.fixed:
            assert res.values[k] != res.start[k], k
    for d in res.unidentified:
        if d.reason == "stuck":
            assert str(d).endswith(f"(it stayed exactly at its start value {d.value:.4g} {d.unit})")


@pytest.mark.e2e
def test_adequacy_names_where_a_model_fails(gel):
    """Issue 21: the three-element body relaxes to zero force, this gel keeps a residual one;
    the verdict names the phase it misses, the correlation and the peak misfit in %, and the
    strain is named."""
    r, base = gel
    sf = 0.005 * float(np.abs(r.total_normal).max())
    f = r.total_normal + sf * np.random.default_rng(1).standard_normal(len(r.times))
    res = fit(base, Measurements(times=r.times, forces=f[:, None], u_final=r.u_final), FitOptions(forces="total"))
    a = res.adequacy
    assert res.misfit and a["lag1"] > 0.5 and a["worst_phase"] in ("push", "keep")
    assert a["verdict"].startswith("the model misses the ") and "residuals correlated (" in a["verdict"]
    assert f"peak {100 * abs(a['peak_misfit']):.2g} % " in a["verdict"] and "--compare prony" in a["verdict"]
    assert "or effects.large_strain = true" in a["verdict"]  # at 10 % strain
    assert a["strain"].startswith("10 % strain (push depth / body height): the small-strain model's stiffness "
                                  "error at this strain is about 12 %")
    row = res.as_row()
    assert row["verdict"] == a["verdict"] and row["peak_misfit"] == a["peak_misfit"] and row["strain_note"]
