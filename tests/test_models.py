import numpy as np
import pytest
from scipy.integrate import solve_ivp

from rheobatch.models import COEF_NAMES, lame, step_coefficients
from rheobatch.models.exact import one_minus_phi1

A1, A2, OMX, CR, KAP, ETA = range(len(COEF_NAMES))


def test_eq1_lame_constants():
    lam, mu = lame(300.0, 0.35)
    np.testing.assert_allclose(lam, 300 * 0.35 / (1.35 * 0.3))
    np.testing.assert_allclose(mu, 300 / 2.7)


@pytest.mark.parametrize("dt", [1e-3, 0.1, 2.0, 50.0])
def test_exact_update_matches_ode(dt):
    """e_D update and mean stress over a step with linear strain, against solve_ivp."""
    k, k1, k2 = 3.0, 2.0, 5.0
    e0, eD0, r = 0.3, 0.1, -0.02
    alpha, beta = k / (k1 + k2), k1 / (k1 + k2)
    sol = solve_ivp(lambda t, y: [alpha * (e0 + r * t - y[0]) + beta * r], (0, dt), [eD0],
                    rtol=1e-12, atol=1e-14, dense_output=True)
    eD1 = sol.y[0, -1]
    c = step_coefficients(np.array([k]), np.array([k1]), np.array([k2]), dt)[:, 0]
    np.testing.assert_allclose(eD0 + c[OMX] * (e0 - eD0) + c[CR] * r, eD1, rtol=1e-10)
    # the mean stress is k2 (eD1 - eD0) / dt, and is the time average of s = k2 de_D/dt
    s_bar = c[A1] * (e0 - eD0) + c[A2] * r
    np.testing.assert_allclose(s_bar, k2 * (eD1 - eD0) / dt, rtol=1e-10)
    # instantaneous stress at the step end
    s_end = c[KAP] * (e0 + r * dt - eD1) + c[ETA] * r
    np.testing.assert_allclose(s_end, k2 * (alpha * (e0 + r * dt - eD1) + beta * r), rtol=1e-10)


def test_small_step_limits_are_continuous():
    k, k1, k2 = np.array([3.0]), np.array([2.0]), np.array([5.0])
    c = step_coefficients(k, k1, k2, 1e-9)[:, 0]
    np.testing.assert_allclose(c[A1], c[KAP], rtol=1e-8)
    np.testing.assert_allclose(c[A2], c[ETA], rtol=1e-8)
    # the series branch agrees with the direct formula where both are accurate
    x = np.array([0.9e-3, 0.99e-3])
    direct = 1 + np.expm1(-x) / x
    np.testing.assert_allclose(one_minus_phi1(x), direct, rtol=1e-11)


def test_kelvin_voigt_limit():
    """c2 -> infinity: the three-element coefficients tend to the Kelvin-Voigt ones."""
    k, k1, dt = np.array([3.0]), np.array([2.0]), 0.1
    kv = step_coefficients(k, k1, np.array([np.inf]), dt)[:, 0]
    big = step_coefficients(k, k1, np.array([1e9]), dt)[:, 0]
    for i in (A1, A2, KAP, ETA):
        np.testing.assert_allclose(big[i], kv[i], rtol=1e-7)


def test_backward_euler_rate_bias():
    """Backward Euler relaxes at ln(1 + alpha dt)/dt instead of alpha: bias ~ alpha dt / 2."""
    k, k1, k2 = np.array([3.0]), np.array([2.0]), np.array([5.0])
    alpha = 3.0 / 7.0
    for dt in (0.05, 0.01):
        c = step_coefficients(k, k1, k2, dt, iv_update="backward-euler")[:, 0]
        rate = -np.log(1 - c[OMX]) / dt
        np.testing.assert_allclose((alpha - rate) / alpha, alpha * dt / 2, rtol=0.05)


def test_branch_kinds_map_to_the_generic_element():
    from rheobatch.effects import Effects
    from rheobatch.models import Branch
    inf = np.inf
    cases = {("three-element", (8.0, 5.0, 40.0)): (8.0, 5.0, 40.0), ("spring", (2.0,)): (2.0, 0.0, inf),
             ("dashpot", (3.0,)): (0.0, 3.0, inf), ("voigt", (2.0, 3.0)): (2.0, 3.0, inf),
             ("maxwell", (2.0, 3.0)): (2.0, 0.0, 3.0)}
    for (kind, vals), moduli in cases.items():
        b = Branch(kind, vals, 0.3)
        assert b.moduli() == moduli
        assert b.has_state() == np.isfinite(moduli[2])
    te = Branch.three_element(8.0, 5.0, 40.0, 0.3)
    assert te.moduli(Effects(voigt_viscosity=False)) == (8.0, 0.0, 40.0)
    assert te.moduli(Effects(plastic_flow=False)) == (8.0, 5.0, inf)
    assert te.replace(E=2.0, poisson=0.1) == Branch.three_element(2.0, 5.0, 40.0, 0.1)
    with pytest.raises(ValueError, match="unknown branch kind"):
        Branch("spring-dashpot", (1.0,), 0.3)


def test_material_tables_slots_and_null_branches():
    from rheobatch.effects import Effects
    from rheobatch.models import Branch, Material, RegionMaterial
    r0 = RegionMaterial((Branch.three_element(8.0, 5.0, 40.0, 0.3), Branch("spring", (2.0,), 0.3)), 1000.0)
    r1 = RegionMaterial((Branch("maxwell", (4.0, 9.0), 0.2),), 900.0)
    mat = Material((r0, r1))
    slot, n = mat.slots(Effects())
    np.testing.assert_array_equal(slot, [[0, -1], [0, -1]])
    assert n == 1 and not mat.uniform and mat.poisson() is None
    c = mat.coefficients(Effects(), [0.1, 0.5])
    assert c.shape == (2, 2, 2, 2, len(COEF_NAMES))
    # a missing branch (region 1 has one) carries no stress
    assert np.all(c[:, 1, 1] == 0)
    # each entry is the generic element's coefficients of that branch and mode
    k, k1, k2 = lame(4.0, 0.2)[1], 0.0, lame(9.0, 0.2)[1]
    np.testing.assert_array_equal(c[1, 1, 0, 1],
                                  step_coefficients(np.array([k]), np.array([k1]), np.array([k2]), 0.5)[:, 0])


def test_state_in_state_out_update_matches_the_tables():
    from rheobatch.models.exact import update
    k, k1, k2, dt = 3.0, 2.0, 5.0, 0.2
    c = step_coefficients(np.array([k]), np.array([k1]), np.array([k2]), dt)[:, 0]
    eD, s_bar = update(0.1, 0.3, -0.02, c)
    assert eD == pytest.approx(0.1 + c[OMX] * 0.2 + c[CR] * -0.02)
    assert s_bar == pytest.approx(k2 * (eD - 0.1) / dt)


def test_peak_nominal_strain_in_closed_form_equals_the_eigenvalues():
    """models.finite takes the principal stretches in closed form (every small-strain run checks
    its phase ends): the same peak as numpy's eigvalsh, in 2D and 3D, at rest, under a rigid
    rotation (none), a uniform stretch (exact) and random fields."""
    import rheobatch as rb
    from rheobatch.models import finite

    def by_eigvalsh(mesh, u):
        d = mesh.dim
        F = np.einsum("eai,eaj->eij", u.reshape(-1, d)[mesh.conn], mesh.grads) + np.eye(d)
        lam = np.sqrt(np.clip(np.linalg.eigvalsh(np.einsum("eki,ekj->eij", F, F)), 0.0, None))
        return float(np.max(np.abs(lam - 1.0)))

    rng = np.random.default_rng(4)
    for mesh in (rb.mesh.box3d(3, 4, 3, 0.01, 0.01, 0.01), rb.mesh.rect2d(4, 3, 0.01, 0.01)):
        x, d = mesh.coords, mesh.dim
        R = np.eye(d)
        R[:2, :2] = [[np.cos(0.4), -np.sin(0.4)], [np.sin(0.4), np.cos(0.4)]]
        assert finite.peak_nominal_strain(mesh, np.zeros(mesh.n_dof)) == 0.0
        assert abs(finite.peak_nominal_strain(mesh, (x @ R.T - x).ravel())) < 1e-13
        assert abs(finite.peak_nominal_strain(mesh, (0.1 * x).ravel()) - 0.1) < 1e-13
        fields = [rng.normal(size=mesh.n_dof) * s for s in (1e-6, 1e-3, 1e-2, 0.1)]
        for u in fields:
            assert abs(finite.peak_nominal_strain(mesh, u) - by_eigvalsh(mesh, u)) < 1e-13
        assert finite.peak_nominal_strain(mesh, *fields) == max(finite.peak_nominal_strain(mesh, u) for u in fields)


def test_the_strain_warning_says_its_strain_is_an_element_s_not_depth_over_height():
    """simulate's strain (paper case 1: 20.5 %) is an element's, identify's and fit's is the push's
    depth / height (15 %): the warning names which, or the two numbers look contradictory."""
    from rheobatch.models import finite

    assert finite.strain_warning(0.05) is None
    assert finite.strain_warning(0.205) == (
        "peak nominal strain 20.5 % (the largest |principal stretch - 1| of any element) > 5 %: the model is "
        "small-strain and its forces are off by the order of the strain; effects.large_strain = true simulates "
        "it (neo-Hookean base, Simo branches)")
