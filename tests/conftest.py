import os
from pathlib import Path

# Before anything imports numba: the suite compiles its kernels at LLVM -O1 into a cache of
# its own.  Measured on a fresh clone (2 cores): the cold suite 45 s at numba's default -O3,
# 41 s at -O1, the warm suite 35 s at both (its runs are short; -O0 makes them 4x slower).
# The separate cache keeps -O1 kernels out of the package's own __pycache__, which the
# command line and benchmarks load.  NUMBA_OPT=3 in the environment tests the shipped level.
os.environ.setdefault("NUMBA_OPT", "1")
os.environ.setdefault("NUMBA_CACHE_DIR", str(Path(__file__).resolve().parents[1] / ".pytest_cache" / "numba"))

import numpy as np  # noqa: E402
import pytest  # noqa: E402

import rheobatch as rb  # noqa: E402


@pytest.fixture(autouse=True)
def _config_defaults():
    """Every test starts from config's defaults, whatever an earlier one changed."""
    yield
    from rheobatch import config
    config.reset()


@pytest.fixture(scope="session")
def paper_refs():
    """Reference (Radau, rtol 1e-7) runs of both paper cases, stored in tests/data
    (regenerate: python -m tests.golden)."""
    from types import SimpleNamespace

    from .golden import load_paper_reference
    return {case: SimpleNamespace(times=d["t"], total_fy=d["total_fy"], fy=d["fy"], u_final=d["u_final"])
            for case, d in load_paper_reference().items()}


def small_scene(**over):
    """A 3 x 3 x 3 node body with case-2 parameters and short phases (fast to run)."""
    d = {
        "mesh": {"nodes": [3, 3, 3], "spacing": [0.02, 0.02, 0.02]},
        "material": {"E": 300.0, "c1": 200.0, "c2": 500.0, "poisson": 0.35, "density": 1000.0},
        "protocol": {"depth": 0.01, "t_push": 8.0, "t_keep": 6.0, "t_release": 6.0},
        "integrator": {"dt": 0.05},
        "output": {"dt": 0.5},
    }
    for sec, vals in over.items():
        d.setdefault(sec, {}).update(vals)
    return rb.from_dict(d)


def rel_err(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


@pytest.fixture(scope="session")
def case2_dir(tmp_path_factory):
    """A `rheobatch simulate` folder of paper case 2 (closed form), made once per session.
    Tests that change files copy it first."""
    from rheobatch.cli import main
    out = tmp_path_factory.mktemp("sim") / "case2"
    assert main(["simulate", "--preset", "paper-case-2", "--integrator", "closed-form", "--out", str(out)]) == 0
    return out


@pytest.hookimpl(hookwrapper=True, tryfirst=True)
def pytest_runtestloop(session):
    """Under pytest-xdist, each worker first compiles its own share of the numba kernels
    (tests/_warmup.py), so a cold cache is compiled once instead of once per worker."""
    wi = getattr(session.config, "workerinput", None)
    if wi is not None and not session.config.option.collectonly:
        from . import _warmup
        worker, n = int(wi["workerid"].lstrip("gw")), int(wi["workercount"])
        _warmup.run(worker, n, wi["testrunuid"])
        yield
        _warmup.cleanup(worker, n, wi["testrunuid"])
        return
    yield
