"""rheobatch.kernels.checks and solvers.common.phase_end_checks: the compiled phase-end checks
give the numpy forms' numbers (the inverted element, its det(I + grad u), the peak nominal
strain), on 3D and 2D meshes, with and without an inverted element."""
import numpy as np
import pytest

from rheobatch import config
from rheobatch.kernels.checks import _phase_end_checks
from rheobatch.mesh import worst_volume_ratio
from rheobatch.models import finite
from rheobatch.plan import prepare
from rheobatch.solvers import common

from .conftest import small_scene


def fields(mesh, seed):
    """Three fields: a smooth stretch with noise, a deeper one, and one that folds elements."""
    rng = np.random.default_rng(seed)
    x = mesh.coords - mesh.coords.mean(axis=0)
    h = mesh.extent(1)
    return np.stack([(s * x + a * h * rng.standard_normal(x.shape)).ravel()
                     for s, a in ((0.05, 0.01), (-0.3, 0.05), (0.2, 0.8))])


@pytest.mark.parametrize("dim", [3, 2])
def test_compiled_checks_equal_the_numpy_forms(dim):
    over = {} if dim == 3 else {"mesh": {"dim": 2, "nodes": [4, 3], "spacing": [0.02, 0.02]}}
    sc = small_scene(**over)
    m = sc.mesh
    U = fields(m, dim)
    at, det, lo, hi = _phase_end_checks(U, m.conn, m.grads, True)
    peak = max(np.sqrt(max(hi, 0.0)) - 1.0, 1.0 - np.sqrt(max(lo, 0.0)))
    assert abs(peak - finite.peak_nominal_strain(m, *U)) <= 1e-14 * max(1.0, peak)
    for k, u in enumerate(U):
        e, d = worst_volume_ratio(m, u)
        assert at[k] == e and abs(det[k] - d) <= 1e-14
    assert det[2] < 0 < det[0]  # the third field folds an element, the first does not
    assert _phase_end_checks(U, m.conn, m.grads, False)[2:] == (1.0, 1.0)


def test_phase_end_checks_compiled_and_numpy_agree(monkeypatch):
    sc = small_scene()
    plan = prepare(sc)
    n = len(common.phase_end_indices(plan))
    U = fields(sc.mesh, 5)[[0, 1, 2, 0][:n]]
    compiled = common.phase_end_checks(plan, U, True, kernel=True)
    monkeypatch.setattr(config, "numba_started", lambda: False)
    plain = common.phase_end_checks(plan, U, True, kernel=False)
    assert compiled[0] == plain[0] and compiled[0].startswith("element ")
    assert abs(compiled[1] - plain[1]) <= 1e-14 * plain[1]
    ok = common.phase_end_checks(plan, U[:1].repeat(n, axis=0), False)
    assert ok == (None, 0.0)
