"""The numpy modal loop (solvers/modal_numpy.py) against the numba one (kernels/modal.py): the
same scheme, so they must agree to rounding on every variant the modal solver takes.
(test_modal checks the default single run, which steps in numpy, against the sparse path.)"""
import numpy as np
import pytest

import rheobatch as rb
from rheobatch.plan import prepare
from rheobatch.runner import run
from rheobatch.simulate import simulate
from rheobatch import config

from .conftest import small_scene
from .test_branches import body
from .test_modal import VARIANTS

BRANCH_BODIES = {
    "three-element + spring": (("three-element", (8.0, 5.0, 40.0)), ("spring", (2.0,))),
    "voigt + maxwell + dashpot": (("voigt", (2.0, 3.0)), ("maxwell", (2.0, 3.0)), ("dashpot", (3.0,))),
}


def assert_same_run(plan, **kw):
    a = run(plan, loop="numba", store_u=True, **kw)
    b = run(plan, loop="numpy", store_u=True, **kw)
    assert a.solver == b.solver == "modal"
    assert a.extra[0]["time_loop"] == "numba" and b.extra[0]["time_loop"] == "numpy"
    np.testing.assert_array_equal(a.times, b.times)
    scale = np.abs(a.forces).max()
    assert scale > 0
    assert np.abs(a.forces - b.forces).max() <= 1e-12 * scale
    assert np.abs(a.displacements - b.displacements).max() <= 1e-12 * np.abs(a.displacements).max()


@pytest.mark.kernels
@pytest.mark.parametrize("name", list(VARIANTS))
def test_numpy_loop_equals_numba_loop(name):
    sc = small_scene(**VARIANTS[name])
    assert_same_run(prepare(sc, "quasi-static" if not sc.effects.inertia else "semi-implicit"))


@pytest.mark.kernels
@pytest.mark.parametrize("name", list(BRANCH_BODIES))
@pytest.mark.parametrize("inertia", [False, True])
def test_numpy_loop_equals_numba_loop_on_branch_bodies(name, inertia):
    sc = body(*BRANCH_BODIES[name], effects={"inertia": inertia})
    assert_same_run(prepare(sc, "semi-implicit" if inertia else "quasi-static"))


@pytest.mark.kernels
def test_numpy_loop_without_extrapolation_and_with_auto_steps():
    assert_same_run(prepare(small_scene()), extrapolate=False)
    assert_same_run(prepare(rb.preset("paper-case-2")))  # dt = auto: graded starts, step doubling


@pytest.mark.kernels
def test_the_loop_is_the_callers_choice_never_the_processs(monkeypatch):
    """Determinism: the library's default loop is numba whatever the process imported before;
    "auto" (the command line's single run) takes numpy by the run's size alone."""
    sc = small_scene()
    for started in (True, False):
        monkeypatch.setattr(config, "numba_started", lambda: started)
        assert simulate(sc).extra["time_loop"] == "numba"
        assert simulate(sc, loop="auto").extra["time_loop"] == "numpy"
    assert simulate(sc, loop="numba").extra["time_loop"] == "numba"
    assert rb.simulate_batch(sc, [{}]).extra[0]["time_loop"] == "numba"  # batches: parallel threads
    np.testing.assert_array_equal(simulate(sc).forces, rb.simulate_batch(sc, [{}]).forces[0])
    monkeypatch.setattr(config, "NUMPY_LOOP_MAX_WORK", 10)
    assert simulate(sc, loop="auto").extra["time_loop"] == "numba"


def test_unknown_loop_is_refused():
    with pytest.raises(rb.InputError, match=r"^loop: must be one of auto, numba, numpy \(got 'cuda'\)$"):
        simulate(small_scene(), loop="cuda")
