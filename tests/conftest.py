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


# ---- The tiers (pyproject.toml's markers; docs/benchmarks.md, "The test suite") -----------
# slow, stats and procs say what a test is; kernels and e2e say what it costs.  A test is
# "kernels" when it runs compiled numba kernels (a time-stepping run, a batch, a fit, a sweep,
# or a kernel itself: on a cold cache it waits for their compile), "e2e" when it runs a
# command, sweep, fit, report or export through to its outputs.  A test with none of the five
# is "quick": the inner loop `python -m pytest -m quick -n 0`, a few seconds warm.  Quick tests
# may run the closed form, whose only kernels are the LDL^T factor and solve and the inversion
# check (QUICK_KERNELS: ~1.5 s of CPU to compile on a cold cache); in a session of quick tests
# only, a test that reaches any other kernel fails and names it (_NoKernels below), and the
# xdist warm-up is skipped.  Marked here by module where every test
# of a module is one or the other (the modules of the compiled solvers; of sweeps, reports and
# VTU exports), by the fixtures that run kernels, otherwise by a decorator on the test.
QUICK_KERNELS = frozenset({"rheobatch.kernels.ldl._etree", "rheobatch.kernels.ldl._factor",
                           "rheobatch.kernels.ldl._solve", "rheobatch.kernels.element._worst_volume_ratio",
                           "rheobatch.kernels.checks._phase_end_checks"})
KERNEL_MODULES = frozenset({"test_finite.py", "test_golden.py", "test_kernels_assembly.py", "test_paper_cube_speed.py",
                            "test_stability.py"})
E2E_MODULES = frozenset({"test_chunks.py", "test_driver.py", "test_report.py", "test_vtu.py"})
# fixtures that run kernels outside QUICK_KERNELS ("the defining module::name"): every test
# that uses one needs them
KERNEL_FIXTURES = frozenset({"test_identify.py::default_runs", "test_summary.py::small_sweep"})
HEAVY = ("slow", "stats", "procs", "kernels", "e2e")


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config, items):
    """Before -m selects: the module rules above, then quick for the rest."""
    for item in items:
        if item.path.name in KERNEL_MODULES or _fixture_ids(item) & KERNEL_FIXTURES:
            item.add_marker(pytest.mark.kernels)
        if item.path.name in E2E_MODULES:
            item.add_marker(pytest.mark.e2e)
        if not any(item.get_closest_marker(m) for m in HEAVY):
            item.add_marker(pytest.mark.quick)


def _fixture_ids(item) -> set:
    info = getattr(item, "_fixtureinfo", None)
    if info is None:
        return set()
    return {f"{Path(d.func.__code__.co_filename).name}::{name}"
            for name, defs in info.name2fixturedefs.items() for d in defs}


def _quick_only(session) -> bool:
    """Whether every selected test is quick (the quick tier, or a part of it)."""
    return bool(session.items) and all(item.get_closest_marker("quick") for item in session.items)


class _NoKernels:
    """In a session of quick tests only: a test that reaches numba's compiler for a
    kernel outside QUICK_KERNELS (a compile, or a load from the disk cache: each kernel's first
    call in a process) fails and names the kernel, so the quick tier compiles only those and
    the markers stay true."""

    def __init__(self):
        self.hits: list[str] = []
        self.in_setup = False

    def on_start(self, event):
        import sys
        f = sys._getframe(1)
        while f is not None and not (f.f_code.co_name == "compile" and hasattr(f.f_locals.get("self"), "py_func")):
            f = f.f_back
        if f is not None:  # (numba also takes the lock to set up its target once per process)
            fn = f.f_locals["self"].py_func
            name = f"{fn.__module__}.{fn.__qualname__}"
            if name not in QUICK_KERNELS and fn.__module__.startswith("rheobatch"):  # (not numba's own
                self.hits.append(name)                            # overloads, compiled inside a kernel)

    def on_end(self, event):
        pass


_guard: _NoKernels | None = None


def pytest_collection_finish(session):
    global _guard
    if session.config.option.collectonly or not _quick_only(session):
        return
    from numba.core import event
    _guard = type("NoKernels", (_NoKernels, event.Listener), {})()
    event.register("numba:compiler_lock", _guard)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """A quick test's compiles fail it in its call (or teardown) report; compiles in its set-up
    are its fixtures'."""
    outcome = yield
    if _guard is None:
        return
    rep = outcome.get_result()
    if call.when == "setup":
        _guard.in_setup = bool(_guard.hits)
        if rep.passed:
            return  # reported with the call
    if _guard.hits and rep.passed:
        names = ", ".join(sorted(set(_guard.hits)))
        how = ("a fixture it uses compiles them: add the fixture to KERNEL_FIXTURES" if _guard.in_setup
               else "mark it @pytest.mark.kernels")
        rep.outcome = "failed"
        rep.longrepr = (f"{item.nodeid} runs compiled kernels ({names}) but is not marked kernels: {how} "
                        "(tests/conftest.py, the tiers)")
    _guard.hits.clear()
    _guard.in_setup = False


@pytest.hookimpl(hookwrapper=True, tryfirst=True)
def pytest_runtestloop(session):
    """Under pytest-xdist, each worker first compiles its own share of the numba kernels
    (tests/_warmup.py), so a cold cache is compiled once instead of once per worker; not when
    every selected test is quick."""
    wi = getattr(session.config, "workerinput", None)
    if wi is not None and not session.config.option.collectonly and not _quick_only(session):
        from . import _warmup
        worker, n = int(wi["workerid"].lstrip("gw")), int(wi["workercount"])
        _warmup.run(worker, n, wi["testrunuid"])
        yield
        _warmup.cleanup(worker, n, wi["testrunuid"])
        return
    yield
