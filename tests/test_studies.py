"""Each study on a tiny spec, with one pinned number checked against an independent value."""
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import rheobatch as rb
from rheobatch.identify import identify
from rheobatch.simulate import simulate
from rheobatch.studies import (
    bias_summary,
    cheapest_at,
    load_study,
    noise_at_one_percent,
    noise_summary,
    pareto_front,
    run_accuracy,
    sensitivity,
)
from rheobatch.sweep import read_results, run_sweep, spec_from_dict

from . import scenes
from .cli_helpers import run_cli

SPECS = Path(__file__).parent / "specs"
TINY_BASE = {"mesh": scenes.BODY_MESH, "material": {**scenes.CASE2, "poisson": 0.35},
             "protocol": {"depth": 0.01, "t_push": 80.0, "t_keep": 60.0, "t_release": 10.0},
             "effects": {"inertia": False}, "output": {"dt": 0.5, "displacements": False}}


@pytest.mark.kernels
def test_accuracy_study_pins_backward_euler_bias(tmp_path):
    df = run_accuracy(load_study(SPECS / "accuracy-tiny.toml"), tmp_path / "acc")
    assert (df.status == "ok").all()
    be = df[df.scheme == "quasi-static BE iv"].iloc[0]
    alpha = 300.0 / 700.0
    x = alpha * 0.05
    # backward Euler relaxes at ln(1 + x) / dt instead of alpha: -alpha dt / 2 to first order
    expected = math.log1p(x) / x - 1
    np.testing.assert_allclose(be.alpha_hat / alpha - 1, expected, rtol=0.02)
    assert abs(expected + x / 2) < 0.02 * x  # ... which is about -alpha dt / 2
    cf = df[df.scheme == "closed-form"].iloc[0]
    # closed form: identification at round-off; its force error is the reference's own (rtol 1e-9)
    assert cf.id_error < 1e-8 and cf.force_error < 1e-7
    front = pd.read_parquet(tmp_path / "acc" / "pareto.parquet")
    assert len(front) >= 1 and front.wall_s.is_monotonic_increasing
    assert front.force_error.is_monotonic_decreasing
    assert set(cheapest_at(df, 1e-6).scheme) >= {"closed-form"}


def test_pareto_front_keeps_only_undominated():
    df = pd.DataFrame(dict(status="ok", wall_s=[1.0, 2.0, 3.0, 0.5], force_error=[1e-3, 1e-2, 1e-5, 1e-1]))
    front = pareto_front(df)
    assert list(front.wall_s) == [0.5, 1.0, 3.0]


def test_bias_from_short_push_matches_closed_form_prediction():
    """With alpha t_p small the push force has not reached its plateau and Eq. 14's ratio is
    biased; the closed form (model notes section 5) predicts the identified ratio exactly:
    r_hat = [1 - (1 - a c1/E) e^{-a tp}] / [(1 - a c1/E)(1 - e^{-a tp})]."""
    E, c1, c2 = 300.0, 200.0, 500.0
    a = E / (c1 + c2)
    tp = 1.0 / a
    sc = rb.from_dict({**TINY_BASE, "protocol": {**TINY_BASE["protocol"], "t_push": tp}})
    res = simulate(sc)
    est = identify(res.times, res.normal, res.u_final, sc.mesh, tp, 60.0)
    q = 1 - a * c1 / E
    r_pred = (1 - q * math.exp(-a * tp)) / (q * (1 - math.exp(-a * tp)))
    np.testing.assert_allclose(est.values["r"], r_pred, rtol=1e-8)
    assert abs(est.values["c1"] / c1 - 1) > 0.1  # a large bias, correctly predicted


@pytest.mark.e2e
def test_bias_summary_flags_the_short_keep_region(tmp_path):
    spec = spec_from_dict({"study": {"name": "b", "chunk": 8}, "base": TINY_BASE,
                           "grid": {"axes": {"t_push": [8.0, 80.0], "t_keep": [4.0, 60.0]}}})
    run_sweep(spec, tmp_path / "b")
    s = bias_summary(read_results(tmp_path / "b"), threshold=1e-3)
    long_ = s[(s.tp == 80.0) & (s.tk == 60.0)]
    assert not long_.over_threshold.any() and (long_.worst_abs_err < 1e-8).all()
    assert s[s.tp == 8.0].over_threshold.all()  # alpha t_p = 3.4: the push is not at its plateau


def test_sensitivity_elasticities_on_exact_data():
    d = {**TINY_BASE, "protocol": {**TINY_BASE["protocol"]}}
    s = sensitivity(rb.from_dict(d).to_dict(), inputs=("E", "c1"))
    e = s.set_index(["input", "estimate"]).elasticity
    np.testing.assert_allclose(e[("E", "E")], 1.0, atol=1e-5)
    np.testing.assert_allclose(e[("c1", "c1")], 1.0, atol=1e-5)
    assert abs(e[("E", "c1")]) < 1e-5 and abs(e[("c1", "gamma")]) < 1e-5
    assert (s.cond_split > 1).all()


@pytest.mark.slow  # the slow tier (budget: the default suite stays under a minute)
@pytest.mark.stats
def test_noise_study_rmse_scales_linearly(tmp_path):
    spec = spec_from_dict({"study": {"name": "n", "seed": 4, "chunk": 1}, "base": TINY_BASE,
                           "noise": {"replicates": 150, "force_rel": [0.0, 0.01, 0.02]}})
    run_sweep(spec, tmp_path / "n")
    s = noise_summary(read_results(tmp_path / "n")).set_index(["noise_force_rel", "param"])
    for p in ("E", "c1", "c2", "gamma"):
        ratio = s.loc[(0.02, p), "rmse"] / s.loc[(0.01, p), "rmse"]
        # first-order error propagation: linear in the noise, so 2; two rmse from 150 independent
        # replicates each make the ratio's standard error 2 / sqrt(150) = 0.16 (measured over
        # seeds 1-8: 1.71-2.53): 4 standard errors either side
        assert 1.35 < ratio < 2.65, (p, ratio)
        assert s.loc[(0.0, p), "rmse"] < 1e-8
    assert 0.85 <= s.loc[(0.01, "E"), "coverage"] <= 1.0
    thresholds = noise_at_one_percent(noise_summary(read_results(tmp_path / "n")))
    assert set(thresholds) == {"E", "c1", "c2", "gamma"}


@pytest.mark.kernels
def test_study_shortcut_and_accuracy_cli(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(Path(__file__).parent)
    code, out, err = run_cli(capsys, "sweep", "specs/accuracy-tiny.toml", "--out", tmp_path / "a")
    assert code == 0, err
    assert out.startswith("accuracy study: 3 runs (3 ok)")
    code, _, err = run_cli(capsys, "study", "nope", "--out", tmp_path / "b")
    assert code == 2 and err.startswith("Error: NAME: no study 'nope': not studies/nope.toml here, nor built in "
                                        "(have: accuracy, bias, bias-discretization, ")


def test_studies_run_outside_the_checkout(tmp_path, monkeypatch):
    """`rheobatch study NAME` finds the packaged spec from any folder; a local studies/NAME.toml
    comes first; the top-level studies/ of the checkout is the packaged folder itself."""
    from rheobatch.cli.sweep import study_path
    root = Path(__file__).resolve().parent.parent
    assert (root / "studies").resolve() == (root / "rheobatch" / "study_specs").resolve()
    monkeypatch.chdir(tmp_path)
    p = study_path("bias")
    assert p.is_file() and p.parent.name == "study_specs"
    (tmp_path / "studies").mkdir()
    (tmp_path / "studies" / "bias.toml").write_text("[study]\nname = 'mine'\n")
    assert study_path("bias") == Path("studies") / "bias.toml"


@pytest.mark.parametrize("name", sorted(p.stem for p in (Path(__file__).resolve().parent.parent / "studies")
                                        .glob("*.toml")))
def test_every_built_in_spec_loads(name):
    """A shipped spec that no longer matches the schema would fail only when someone runs it."""
    from rheobatch.cli.sweep import study_path
    from rheobatch.studies import accuracy_runs, kind_of, load_study
    from rheobatch.sweep import spec_from_dict
    raw = load_study(study_path(name))
    if kind_of(raw) == "sweep":
        assert len(spec_from_dict(raw).points) > 0
    else:
        runs = list(accuracy_runs(raw))
        assert runs and all(rb.from_dict(scene) for _, scene, _, _ in runs)
