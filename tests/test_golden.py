"""Stored reference solutions: the run-plan refactor reproduces the code it replaced, and the
stored Radau references regenerate (slow)."""
import json

import numpy as np
import pytest

import rheobatch as rb
from rheobatch.simulate import simulate

from .golden import DATA, compute_paper_reference, load_paper_reference

META = json.loads((DATA / "golden_pre_refactor.json").read_text())


@pytest.fixture(scope="module")
def pre():
    return np.load(DATA / "golden_pre_refactor.npz")


@pytest.mark.parametrize("name", sorted(META))
def test_refactor_reproduces_the_previous_code(pre, name):
    """Issue 11: the defaults reproduce the paper and the previous results within 1e-12 (the
    previous 'dense' solver is now the sparse one; the scheme is the same)."""
    m = META[name]
    d = m["scene"]
    if d.get("integrator", {}).get("solver") == "dense":
        d["integrator"]["solver"] = "sparse"
    r = simulate(rb.from_dict(d), m["method"])
    assert r.method == m["ran"]
    f_old, u_old = pre[f"{name}/f"], pre[f"{name}/u"]
    np.testing.assert_array_equal(r.times[::4], pre[f"{name}/t"])
    assert np.abs(r.forces[::4] - f_old).max() <= 1e-12 * np.abs(f_old).max()
    assert np.abs(r.u_final - u_old).max() <= 1e-12 * np.abs(u_old).max()


@pytest.mark.slow
def test_stored_references_regenerate():
    fresh = compute_paper_reference()
    stored = load_paper_reference()
    for key, a in fresh.items():
        case, what = key.split("/")
        b = stored[case][what]
        assert np.abs(a - b).max() <= 1e-9 * max(np.abs(b).max(), 1e-300), key
