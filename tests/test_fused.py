"""kernels.fused_serial: the serial passes written out per element type (scalars) give the bits
of the generic pass (fused._range, scratch arrays) on every branch layout, recorded or not."""
import numpy as np
import pytest

import rheobatch as rb
from rheobatch.kernels import fused, fused_serial
from rheobatch.plan import prepare

from .conftest import small_scene


@pytest.mark.slow  # loads the passes as kernels of their own (~2 s each from numba's cache)
@pytest.mark.parametrize("dim", [3, 2])
@pytest.mark.parametrize("rec, nxt", [(True, True), (False, True), (True, False)])
def test_the_written_out_passes_give_the_generic_pass_bits(dim, rec, nxt):
    """Three branches, one without internal variables (slot -1), two regions, random state and
    coefficients, support and constrained-DOF elements mixed: both passes leave the same
    dashpot strains, strains, support rates and assembled forces, bit for bit."""
    sc = small_scene() if dim == 3 else rb.from_dict({"mesh": {"dim": 2, "nodes": [5, 5], "spacing": [0.01, 0.01]}})
    mesh = prepare(sc).mesh
    ne, nd, ns, nl = mesh.n_elem, mesh.n_dof, mesh.n_strain, mesh.conn.shape[1] * dim
    rng = np.random.default_rng(3)
    coef = rng.uniform(0.1, 2.0, (2, 3, 2, 6))
    region = rng.integers(0, 2, ne).astype(np.int64)
    slot = np.array([[0, -1, 1], [1, 0, -1]], np.int64)
    sup_e = np.flatnonzero(rng.random(ne) < 0.3).astype(np.int64)
    sup_of = np.full(ne, -1, np.int64)
    sup_of[sup_e] = np.arange(len(sup_e))
    touch = rng.random(ne) < 0.4
    vnew, vt = rng.normal(size=nd), rng.normal(size=nd)
    n_sup = len(sup_e)

    def state():
        r = np.random.default_rng(5)
        return dict(th=r.normal(size=ne), ep=r.normal(size=(ne, ns)), thD=r.normal(size=(ne, 2)),
                    epD=r.normal(size=(ne, 2, ns)), rth=r.normal(size=n_sup), rep=r.normal(size=(n_sup, ns)),
                    rth_p=np.zeros(n_sup), rep_p=np.zeros((n_sup, ns)), F=np.zeros(nd), Fr=np.zeros(nd))

    a, b = state(), state()
    fused._range(0, ne, True, mesh.conn, mesh.grads, mesh.vol, coef, region, slot, a["th"], a["ep"], a["thD"],
                 a["epD"], vnew, vt, 0.5, rec, 0.3, nxt, touch, sup_of, a["rth"], a["rep"], a["rth_p"], a["rep_p"],
                 np.empty((ne, nl)), np.empty((max(n_sup, 1), nl)), np.empty(1 + ns), np.empty(ns), a["F"], a["Fr"])
    run = fused_serial._tets if dim == 3 else fused_serial._tris
    run(0, ne, mesh.conn, mesh.grads, mesh.vol, coef, region, slot, b["th"], b["ep"], b["thD"], b["epD"], vnew, vt,
        0.5, rec, 0.3, nxt, touch, sup_of, b["rth"], b["rep"], b["rth_p"], b["rep_p"], b["F"], b["Fr"])
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert np.abs(a["F"]).max() > 0 if nxt else np.abs(a["Fr"]).max() > 0
