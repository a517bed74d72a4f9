"""The forward map of model updating (rheobatch.forward): the closed-form shortcut a fit takes
on a uniform quasi-static body gives the runner's observables."""
import numpy as np
import pytest

import rheobatch as rb
from rheobatch.forward import ForwardModel, Observed


@pytest.mark.parametrize("forces,disp", [("nodes", "final"), ("total", "surface"), ("total", "none")])
def test_closed_form_observables_equal_the_runners(forces, disp):
    """Per-node and total forces, final and surface displacements, tracks with a lost sample's
    rows: the direct evaluation (the elastic pattern scaled by the 1D response at the sample
    times) against the full run, for a three-element body and a generalized Maxwell one."""
    sc = rb.from_dict({"mesh": {"nodes": [3, 3, 3], "spacing": [0.02] * 3},
                       "material": {"poisson": 0.3, "branches": [{"kind": "spring", "E": 50.0},
                                                                {"kind": "maxwell", "E": 200.0, "c": 400.0},
                                                                {"kind": "maxwell", "E": 100.0, "c": 3000.0}]},
                       "protocol": {"depth": 0.004, "t_push": 20.0, "t_keep": 30.0, "t_release": 10.0},
                       "effects": {"inertia": False}, "output": {"dt": 1.0}})
    ob = Observed(forces=forces, disp=disp, disp_nodes=None if disp == "none" else np.arange(27),
                  disp_rows=None if disp == "none" else np.arange(27), track_nodes=np.array([5, 14, 23]))
    fm = ForwardModel(sc, ob)
    assert fm.plan.method == "closed-form"
    fm.observed = Observed(**{**ob.__dict__, "t_index": np.arange(3, 50, 2), "track_index": np.arange(0, 61, 5)})
    for v in (fm.start(), {**fm.start(), "b1.E": 300.0, "gamma": 0.42}):
        fast = fm.predict([v])[0]
        full = fm.observables(fm.simulate([v]), 0)
        assert set(fast) == set(full)
        for k in full:
            scale = np.abs(full[k]).max()
            np.testing.assert_allclose(fast[k], full[k], rtol=0, atol=1e-12 * scale, err_msg=k)
    assert fm.n_runs == 4


def test_closed_form_observables_of_a_measured_protocol_at_a_records_own_times():
    """A plate that follows a displacement table (rheobatch.protocols), sampled at times that are
    not output times (the model interpolated onto them): the shortcut's 1D history equals the
    runner's observables."""
    rows = [[0.0, 0.0], [2.0, 4e-4], [12.0, 4e-4], [14.0, 2e-4], [20.0, 2e-4]]
    sc = rb.from_dict({"mesh": {"nodes": [3, 3, 3], "spacing": [0.02] * 3},
                       "material": {"poisson": 0.3, "branches": [{"kind": "spring", "E": 50.0},
                                                                {"kind": "maxwell", "E": 200.0, "c": 400.0}]},
                       "protocol": {"displacement": rows}, "effects": {"inertia": False}, "output": {"dt": 0.5}})
    fm = ForwardModel(sc, Observed(forces="total", disp="none"))
    assert fm.plan.method == "closed-form" and sc.protocol.table is not None
    times = np.linspace(0.13, 19.7, 57)
    fm.observed = Observed(forces="total", disp="none", t_index=fm.record_index(times, "forces"))
    assert "forces" in fm.interp  # the record's own times
    v = {**fm.start(), "b1.c": 900.0}
    fast, full = fm.predict([v])[0]["forces"], fm.observables(fm.simulate([v]), 0)["forces"]
    np.testing.assert_allclose(fast, full, rtol=0, atol=1e-12 * np.abs(full).max())


def test_predictions_are_kept_per_plan_and_observed_layout():
    """A parameter set asked for again (a fit's passes, its identifiability test and its final
    Jacobian come back to the same points) is not run again: the kept observables are those of
    a fresh forward model, read-only; a new step plan or observed layout starts afresh."""
    sc = rb.from_dict({"mesh": {"nodes": [3, 3, 3], "spacing": [0.02] * 3},
                       "material": {"E": 50.0, "c1": 40.0, "c2": 400.0, "poisson": 0.3},
                       "protocol": {"depth": 0.004, "t_push": 20.0, "t_keep": 30.0, "t_release": 10.0},
                       "effects": {"inertia": False}, "output": {"dt": 1.0}})
    ob = Observed(forces="total", disp="final", disp_nodes=np.arange(27), disp_rows=np.arange(27),
                  t_index=np.arange(0, 61, 3))
    fm = ForwardModel(sc, ob)
    a, b = fm.start(), {**fm.start(), "E": 60.0}
    first = fm.predict([a, b])
    again = fm.predict([b, {**a, "gamma": np.float64(a["gamma"])}])  # the same values, another float type
    assert fm.n_runs == 2 and again[0] is first[1] and again[1] is first[0]
    fresh = ForwardModel(sc, ob).predict([b])[0]
    for k in fresh:
        np.testing.assert_array_equal(again[0][k], fresh[k])
        assert not again[0][k].flags.writeable
    fm.observed = Observed(**{**ob.__dict__, "disp": "none"})
    fm.predict([a])
    assert fm.n_runs == 3


def test_kept_predictions_stay_within_their_byte_budget(monkeypatch):
    """The oldest kept sets go first once the arrays pass MEMO_BYTES (the newest stays)."""
    import rheobatch.forward as fwd
    sc = rb.from_dict({"mesh": {"nodes": [3, 3, 3], "spacing": [0.02] * 3},
                       "material": {"E": 50.0, "c1": 40.0, "c2": 400.0, "poisson": 0.3},
                       "protocol": {"depth": 0.004, "t_push": 20.0, "t_keep": 30.0, "t_release": 10.0},
                       "effects": {"inertia": False}, "output": {"dt": 1.0}})
    fm = ForwardModel(sc, Observed(forces="total", disp="none", t_index=np.arange(0, 61, 3)))
    one = fm.predict([fm.start()])[0]["forces"].nbytes
    monkeypatch.setattr(fwd, "MEMO_BYTES", 2.5 * one)
    sets = [{**fm.start(), "E": 50.0 + k} for k in range(4)]
    fm.predict(sets)
    assert [fm.kept(v) for v in sets] == [False, False, True, True] and not fm.kept(fm.start())
