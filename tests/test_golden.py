"""Stored reference solutions: the run-plan refactor reproduces the code it replaced, also with
kernels compiled at the shipped optimisation level (slow), and the stored Radau references
regenerate (slow)."""
import json
import os
import subprocess
import sys
from pathlib import Path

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


SHIPPED_CASES = ("paper-case-1-dt05", "paper-case-1-dense")  # the modal and the sparse LDL^T numba loops


@pytest.mark.slow
@pytest.mark.procs
def test_the_shipped_optimisation_level_reproduces_the_previous_code(pre, tmp_path):
    """The suite compiles its kernels at NUMBA_OPT=1 into a cache of its own (conftest); users run
    numba's default -O3 from the package's cache.  A fresh interpreter at NUMBA_OPT=3, with that
    cache, steps two golden cases through the numba loops (modal, and sparse LDL^T, whose solves
    numba may vectorise differently at -O3) and must reproduce them as the suite's do (.ci/run
    runs this; about 20 s of CPU on a cold cache)."""
    root = str(Path(rb.__file__).resolve().parents[1])
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "NUMBA_OPT")}
    env.update(NUMBA_OPT="3", PYTHONPATH=os.pathsep.join(filter(None, [root, os.environ.get("PYTHONPATH")])))
    code = f"""
import json, numpy as np, rheobatch as rb
from numba.core import config
from rheobatch.simulate import simulate
assert config.OPT == 3, config.OPT
meta = json.loads({json.dumps(json.dumps({k: META[k] for k in SHIPPED_CASES}))})
out = {{}}
for name, m in meta.items():
    d = m["scene"]
    if d.get("integrator", {{}}).get("solver") == "dense":
        d["integrator"]["solver"] = "sparse"
    r = simulate(rb.from_dict(d), m["method"], loop="numba")
    out[name + "/f"], out[name + "/u"], out[name + "/t"] = r.forces[::4], r.u_final, r.times[::4]
    out[name + "/solver"] = np.array(r.solver)
np.savez({str(tmp_path / "o3.npz")!r}, **out)
"""
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, r.stderr
    got = np.load(tmp_path / "o3.npz")
    assert [str(got[f"{n}/solver"]) for n in SHIPPED_CASES] == ["modal", "sparse (ldl)"]
    for name in SHIPPED_CASES:
        f_old, u_old = pre[f"{name}/f"], pre[f"{name}/u"]
        np.testing.assert_array_equal(got[f"{name}/t"], pre[f"{name}/t"])
        assert np.abs(got[f"{name}/f"] - f_old).max() <= 1e-12 * np.abs(f_old).max()
        assert np.abs(got[f"{name}/u"] - u_old).max() <= 1e-12 * np.abs(u_old).max()


@pytest.mark.slow
def test_stored_references_regenerate():
    fresh = compute_paper_reference()
    stored = load_paper_reference()
    for key, a in fresh.items():
        case, what = key.split("/")
        b = stored[case][what]
        assert np.abs(a - b).max() <= 1e-9 * max(np.abs(b).max(), 1e-300), key


@pytest.mark.slow
def test_stored_dense_reference_regenerates():
    from .golden import compute_dense_reference, load_dense_reference
    fresh, stored = compute_dense_reference(), load_dense_reference()
    np.testing.assert_array_equal(fresh["t"], stored["t"])
    b = stored["total_fy"]
    assert np.abs(fresh["total_fy"] - b).max() <= 1e-9 * np.abs(b).max()
