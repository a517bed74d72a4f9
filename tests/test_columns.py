"""rheobatch.columns: one relative error, one sign convention, in every table that has one."""
import math

import pandas as pd
import pytest

from rheobatch.columns import relative_error

from .cli_helpers import run_cli
from .scenes import small

# a negative Poisson ratio (an auxetic foam): the case where dividing by the signed truth and
# by its absolute value give opposite signs
SCENE = small("\n", material={"poisson": -0.3},
              protocol={"depth": 0.01, "t_push": 30.0, "t_keep": 20.0, "t_release": 5.0},
              effects={"inertia": False}, integrator={"method": "quasi-static", "dt": 1.0},
              output={"dt": 1.0, "displacements": False})
GAMMA = -0.3


def test_relative_error_has_the_sign_of_hat_minus_truth():
    assert relative_error(-0.2, -0.3) == pytest.approx(1 / 3)  # too high: positive
    assert relative_error(-0.4, -0.3) == pytest.approx(-1 / 3)
    assert relative_error(330.0, 300.0) == pytest.approx(0.1)
    assert math.isnan(relative_error(0.1, 0.0)) and math.isnan(relative_error(1.0, None))
    assert math.isnan(relative_error(1.0, float("nan")))


def _check(err: float, hat: float) -> None:
    """err_gamma of a table: a nonzero fraction with the sign of hat - truth."""
    assert math.isfinite(err) and err != 0 and hat != GAMMA, (err, hat)
    assert math.copysign(1.0, err) == math.copysign(1.0, hat - GAMMA)
    assert err == pytest.approx((hat - GAMMA) / abs(GAMMA), rel=1e-9)


@pytest.mark.kernels
def test_err_gamma_has_one_sign_in_identify_fit_sweep_and_study_tables(tmp_path, capsys, monkeypatch):
    """The same case written through identify --out, fit --out, a sweep and an accuracy study:
    every err_gamma is (gamma_hat - gamma) / |gamma|, so its sign is that of gamma_hat - gamma.
    Before columns.relative_error the fit and the study divided by the signed truth, and for
    this negative Poisson ratio their err_gamma had the opposite sign.  The study's table has
    no gamma_hat: its estimate is read where the study computes it."""
    (tmp_path / "scene.toml").write_text(SCENE)
    sim = tmp_path / "sim"
    assert run_cli(capsys, "simulate", tmp_path / "scene.toml", "--out", sim, "--quiet")[0] == 0
    assert run_cli(capsys, "identify", sim, "--out", tmp_path / "est.parquet")[0] == 0
    est = pd.read_parquet(tmp_path / "est.parquet").iloc[0]
    _check(est["err_gamma"], est["gamma_hat"])

    code, _, err = run_cli(capsys, "fit", sim, "--out", tmp_path / "fit.parquet", "--fix", "E=300", "--fix", "c1=200",
                          "--fix", "c2=500")
    assert code == 0, err
    fit = pd.read_parquet(tmp_path / "fit.parquet").iloc[0]
    _check(fit["err_gamma"], fit["gamma_hat"])

    import tomllib
    base = tomllib.loads(SCENE)
    from rheobatch.sweep import read_results, run_sweep, spec_from_dict
    run_sweep(spec_from_dict({"study": {"name": "neg"}, "base": base}), tmp_path / "sweep")
    row = read_results(tmp_path / "sweep").iloc[0]
    assert row["status"] == "ok"
    _check(row["err_gamma"], row["gamma_hat"])

    from rheobatch import studies
    seen = []

    def identify(*a, **k):
        e = real(*a, **k)
        seen.append(e.values["gamma"])
        return e
    real = studies.identify
    monkeypatch.setattr(studies, "identify", identify)
    study = {"study": {"kind": "accuracy", "reference_rtol": 1e-6}, "base": base,
             "schemes": [{"method": "quasi-static", "dt": [1.0]}]}
    df = studies.run_accuracy(study, tmp_path / "study")
    assert df.status.tolist() == ["ok"] and len(seen) == 1
    _check(df.err_gamma.iloc[0], seen[0])
