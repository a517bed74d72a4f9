"""The kept factor's Newton aids (solvers/large_strain_newton.py): the predictor against
polynomial histories, Anderson acceleration against the exact solution of a linear system."""
import numpy as np
import pytest

from rheobatch.solvers import large_strain_newton as nw


@pytest.mark.parametrize("order", [0, 1, 2, 3])
def test_the_predictor_is_exact_for_a_polynomial_of_its_order_plus_one(order):
    dt, n = 0.3, 5
    coef = np.array([0.2, -1.1, 0.7, 0.4, -0.3])[:order + 2]  # degree order + 1

    def u(k):
        return np.array([np.polyval(coef[::-1], k * dt)])

    v = [(u(k) - u(k - 1)) / dt for k in (n, n - 1, n - 2, n - 3)]
    assert abs(nw.predict(u(n), v[0], v[1:], dt, order)[0] - u(n + 1)[0]) < 1e-13
    # one degree more is not exact: the check can fail
    p = order + 2
    w = [x + ((k * dt) ** p - ((k - 1) * dt) ** p) / dt for x, k in zip(v, (n, n - 1, n - 2, n - 3))]
    assert abs(nw.predict(u(n) + (n * dt) ** p, w[0], w[1:], dt, order)[0] - u(n + 1)[0] - ((n + 1) * dt) ** p) > 1e-6


def test_anderson_acceleration_solves_a_linear_system_as_gmres_would():
    """On R(x) = A x - b with a kept factor K0 != A, depth >= n reaches the solution in n + 1
    updates (the Krylov space is full), where the plain kept-factor iteration is still far off;
    the differences carried into a new step (another b) solve it in one update."""
    rng = np.random.default_rng(4)
    n = 4
    A = np.eye(n) * 3 + 0.4 * rng.standard_normal((n, n))
    A = A @ A.T
    K0 = np.diag(np.diag(A)) * 1.3

    def iterate(acc, b, updates):
        acc.new_step()
        x, du = np.zeros(n), np.zeros(n)
        for _ in range(updates):
            acc.update(np.linalg.solve(K0, b - A @ x), du)
            x += du
        xs = np.linalg.solve(A, b)
        return np.max(np.abs(x - xs)) / np.max(np.abs(xs))

    b1, b2 = rng.standard_normal(n), rng.standard_normal(n)
    plain, acc = nw.Anderson(0), nw.Anderson(n)
    assert iterate(plain, b1, n + 1) > 1e-3
    assert iterate(acc, b1, n + 1) < 1e-10
    assert iterate(acc, b2, 1) < 1e-10  # the carried differences: one update
    assert iterate(plain, b2, 1) > 1e-2
