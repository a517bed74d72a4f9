"""kernels.fused: the tetrahedra's serial pass (_range3, scalars) gives the bits of the generic
pass (_range, scratch arrays) on every branch layout, recorded or not."""
import numpy as np
import pytest

from rheobatch.kernels import fused
from rheobatch.plan import prepare

from .conftest import small_scene


@pytest.mark.slow  # loads both passes as kernels of their own (~2 s from numba's cache)
@pytest.mark.parametrize("rec, nxt", [(True, True), (False, True), (True, False)])
def test_the_tetrahedra_pass_gives_the_generic_pass_bits(rec, nxt):
    """Three branches, one without internal variables (slot -1), two regions, random state and
    coefficients, support and constrained-DOF elements mixed: both passes leave the same
    dashpot strains, strains, support rates and assembled forces, bit for bit."""
    mesh = prepare(small_scene()).mesh
    ne, nd = mesh.n_elem, mesh.n_dof
    rng = np.random.default_rng(3)
    coef = rng.uniform(0.1, 2.0, (2, 3, 2, 6))
    region = rng.integers(0, 2, ne).astype(np.int64)
    slot = np.array([[0, -1, 1], [1, 0, -1]], np.int64)
    sup_e = np.flatnonzero(rng.random(ne) < 0.3).astype(np.int64)
    sup_of = np.full(ne, -1, np.int64)
    sup_of[sup_e] = np.arange(len(sup_e))
    touch = rng.random(ne) < 0.4
    vnew, vt = rng.normal(size=nd), rng.normal(size=nd) * touch.any()
    ns = len(sup_e)

    def state():
        r = np.random.default_rng(5)
        return dict(th=r.normal(size=ne), ep=r.normal(size=(ne, 6)), thD=r.normal(size=(ne, 2)),
                    epD=r.normal(size=(ne, 2, 6)), rth=r.normal(size=ns), rep=r.normal(size=(ns, 6)),
                    rth_p=np.zeros(ns), rep_p=np.zeros((ns, 6)), F=np.zeros(nd), Fr=np.zeros(nd))

    a, b = state(), state()
    fused._range(0, ne, True, mesh.conn, mesh.grads, mesh.vol, coef, region, slot, a["th"], a["ep"], a["thD"],
                 a["epD"], vnew, vt, 0.5, rec, 0.3, nxt, touch, sup_of, a["rth"], a["rep"], a["rth_p"], a["rep_p"],
                 np.empty((ne, 12)), np.empty((max(ns, 1), 12)), np.empty(7), np.empty(6), a["F"], a["Fr"])
    fused._range3(0, ne, mesh.conn, mesh.grads, mesh.vol, coef, region, slot, b["th"], b["ep"], b["thD"], b["epD"],
                  vnew, vt, 0.5, rec, 0.3, nxt, touch, sup_of, b["rth"], b["rep"], b["rth_p"], b["rep_p"],
                  np.empty((max(ns, 1), 12)), np.empty(6), b["F"], b["Fr"])
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert np.abs(a["F"]).max() > 0 if nxt else np.abs(a["Fr"]).max() > 0
