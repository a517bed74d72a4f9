"""Property-based tests (hypothesis) of the kernels and the material update."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from rheobatch import kernels
from rheobatch.mesh import STRAIN_W, box3d, rect2d
from rheobatch.models import step_coefficients

MESHES = {3: box3d(3, 3, 2, 0.01, 0.02, 0.015), 2: rect2d(4, 3, 0.01, 0.02, thickness=0.3)}
finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)


@st.composite
def stresses(draw, dim):
    m = MESHES[dim]
    sl = draw(arrays(np.float64, m.n_elem, elements=finite))
    sm = draw(arrays(np.float64, (m.n_elem, len(STRAIN_W[dim])), elements=finite))
    return sl, sm


@pytest.mark.kernels
@settings(max_examples=60, deadline=None)
@given(dim=st.sampled_from([2, 3]), data=st.data())
def test_zero_net_force_and_moment(dim, data):
    m = MESHES[dim]
    sl, sm = data.draw(stresses(dim))
    f = kernels.element_force(m.conn, m.grads, m.vol, sl, sm, m.n_dof).reshape(-1, dim)
    scale = max(1.0, np.abs(sl).max(), np.abs(sm).max()) * m.vol.max() * np.abs(m.grads).max() * 10
    np.testing.assert_allclose(f.sum(axis=0), 0.0, atol=1e-12 * scale)
    x = m.coords
    M = np.cross(x, f).sum(axis=0) if dim == 3 else (x[:, 0] * f[:, 1] - x[:, 1] * f[:, 0]).sum()
    np.testing.assert_allclose(M, 0.0, atol=1e-12 * scale * x.max())


@pytest.mark.kernels
@settings(max_examples=60, deadline=None)
@given(dim=st.sampled_from([2, 3]), w=arrays(np.float64, 3, elements=st.floats(-5, 5)),
       shift=arrays(np.float64, 3, elements=st.floats(-1, 1)))
def test_rigid_motion_gives_no_strain(dim, w, shift):
    m = MESHES[dim]
    if dim == 3:
        W = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    else:
        W = np.array([[0, -w[0]], [w[0], 0]])
    u = (m.coords @ W.T + shift[:dim]).ravel()
    th, ep = kernels.element_strain(u, m.conn, m.grads)
    assert np.abs(th).max() < 1e-10 and np.abs(ep).max() < 1e-10


@settings(max_examples=40, deadline=None)
@given(dim=st.sampled_from([2, 3]), lam=st.floats(0, 1e6), mu=st.floats(1e-6, 1e6))
def test_assembled_operators_symmetric_psd(dim, lam, mu):
    m = MESHES[dim]
    K = m.assemble(lam, mu).toarray()
    np.testing.assert_allclose(K, K.T, rtol=0, atol=1e-12 * np.abs(K).max())
    ev = np.linalg.eigvalsh(K)
    assert ev.min() >= -1e-9 * ev.max()  # positive semi-definite (rigid modes are the null space)


@settings(max_examples=200, deadline=None)
@given(k=st.floats(1e-3, 1e6), k1=st.floats(0, 1e6), k2=st.floats(1e-3, 1e8), dt=st.floats(1e-5, 1e3),
       e0=st.floats(-1, 1), eD0=st.floats(-1, 1), r=st.floats(-10, 10))
def test_step_dissipation_is_never_negative(k, k1, k2, dt, e0, eD0, r):
    """Over any step: work in - change of stored spring energy = dashpot dissipation >= 0.

    Work in = s_bar * (r dt) is exact for linear strain; the spring stores k (e - e_D)^2 / 2
    (the Voigt strain is e - e_D).  Holds for both internal-variable updates."""
    for iv in ("exact", "backward-euler"):
        c = step_coefficients(np.array([k]), np.array([k1]), np.array([k2]), dt, iv_update=iv)[:, 0]
        z0 = e0 - eD0
        s_bar = c[0] * z0 + c[1] * r
        # z1 from the increments: e0 + r dt - eD1 would cancel when e0 ~ eD0 ~ 1 and the step
        # is tiny (hypothesis found k = k2 = 1, dt = 1e-5, r = 4e-7: z1 lost 5 digits there)
        z1 = z0 + r * dt - (c[2] * z0 + c[3] * r)
        work = s_bar * r * dt
        dpsi = 0.5 * k * (z1**2 - z0**2)
        scale = abs(work) + 0.5 * k * (z0**2 + z1**2) + 1e-300  # round-off of the energy terms
        # backward Euler is dissipative too: it only adds numerical damping
        assert work - dpsi >= -1e-12 * scale, iv
