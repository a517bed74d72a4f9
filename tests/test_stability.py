"""Hard cases stay stable: a stability matrix over material ratios, Poisson ratio, density,
step size, dimension and integrator.  The CI subset varies one axis at a time from a base
point (every value of every axis appears); the full product is marked slow."""
import itertools

import numpy as np
import pytest

import rheobatch as rb
from rheobatch.errors import SimulationError
from rheobatch.simulate import simulate

POISSON = [0.0, 0.3, 0.45, 0.49, 0.499, 0.4999]
# (E [Pa], c1 [Pa s], c2 [Pa s]): ratios between the three from 1e-6 to 1e6 and beyond
MATERIALS = [(8.0, 5.0, 40.0), (1e-2, 1e-3, 1e8), (1e7, 1e8, 1e-3), (1e7, 1e-3, 1e-3), (1e-2, 1e8, 1e8),
             (1e7, 1e8, 1e8)]
DENSITY = [1e-6, 1e3, 1e6]
DT = [1e-4, 1e-2, 1.0, 100.0]
DIMS = [2, 3]
METHODS = ["semi-implicit", "quasi-static", "explicit"]
BASE = dict(poisson=0.3, material=(8.0, 5.0, 40.0), density=1e3, dt=1e-2, dim=3, method="semi-implicit")


def scene(poisson, material, density, dt, dim):
    E, c1, c2 = material
    t = 2.0 if dt < 1 else 200.0  # the phases cover a few steps even at dt = 100 s
    mesh = ({"dim": 3, "nodes": [3, 3, 3], "spacing": [0.02] * 3} if dim == 3 else
            {"dim": 2, "nodes": [3, 3], "spacing": [0.02] * 2})
    return rb.from_dict({"mesh": mesh,
                         "material": {"E": E, "c1": c1, "c2": c2, "poisson": poisson, "density": density},
                         "protocol": {"depth": 0.004, "t_push": t, "t_keep": t, "t_release": t},
                         "integrator": {"dt": dt, "max_steps": 200_000},
                         "output": {"dt": max(dt, t / 20), "displacements": False}})


def force_bound(sc, res):
    """Physical bound on the total bottom force: constrained-modulus response to the imposed
    strain and strain rate (x20 for stress concentration), plus the momentum of the pushed
    mass delivered within the shortest step."""
    c = sc.material.coefficients(sc.effects, [1.0])[0, 0, 0]  # (2 modes, N_COEF) of the one branch
    kap = c[0, 4] + 2 * c[1, 4]
    eta = c[0, 5] + 2 * c[1, 5]
    m = sc.mesh
    H = m.height
    area = m.vol.sum() / H
    d, V = sc.protocol.depth, sc.protocol.speed
    inertia = 0.0
    if res.effects["inertia"]:
        mass = float(np.sum(sc.material.density()[sc.elem_region] * m.vol))
        inertia = mass * V / (min(res.dt) / 64)
    return 20 * area * (kap * d / H + eta * V / H) + inertia


def check(poisson, material, density, dt, dim, method):
    sc = scene(poisson, material, density, dt, dim)
    try:
        res = simulate(sc, method)
    except SimulationError as e:
        # only the explicit integrator may refuse, and it must name its limit
        assert method == "explicit", str(e)
        assert "critical step" in str(e) and "max_steps" in str(e)
        return None
    assert np.all(np.isfinite(res.forces)) and np.all(np.isfinite(res.u_final))
    assert np.max(np.abs(res.total_fy)) <= force_bound(sc, res)
    if poisson > 0.49:
        assert any("lock volumetrically" in n for n in res.warnings)
    return res


def one_at_a_time():
    cases = {tuple(BASE.values())}
    for axis, values in (("poisson", POISSON), ("material", MATERIALS), ("density", DENSITY), ("dt", DT),
                         ("dim", DIMS), ("method", METHODS)):
        for v in values:
            cases.add(tuple({**BASE, axis: v}.values()))
    # every integrator at the extremes of step and density
    for method, dt, rho in itertools.product(METHODS, (1e-4, 100.0), (1e-6, 1e6)):
        cases.add(tuple({**BASE, "method": method, "dt": dt, "density": rho}.values()))
    for method, mat in itertools.product(METHODS, MATERIALS[1:]):
        cases.add(tuple({**BASE, "method": method, "material": mat}.values()))
    return sorted(cases, key=str)


@pytest.mark.parametrize("poisson,material,density,dt,dim,method", one_at_a_time())
def test_stability_subset(poisson, material, density, dt, dim, method):
    check(poisson, material, density, dt, dim, method)


@pytest.mark.slow
@pytest.mark.parametrize("poisson,material,density,dt,dim,method",
                         list(itertools.product(POISSON, MATERIALS, DENSITY, DT, DIMS, METHODS)))
def test_stability_full(poisson, material, density, dt, dim, method):
    check(poisson, material, density, dt, dim, method)


def test_explicit_above_its_limit_substeps():
    sc = scene(0.3, (1e7, 1e8, 1e8), 1e3, 1.0, 3)
    with pytest.raises(SimulationError, match=r"explicit: critical step .* s \(mass scaling 1\) needs \d+ steps, "
                                              r"over integrator.max_steps = 200000"):
        simulate(sc, "explicit")
    res = simulate(scene(0.3, (8.0, 5.0, 40.0), 1e6, 100.0, 3), "explicit")
    dtc = res.dt_crit
    assert max(res.dt) <= 0.9 * dtc * (1 + 1e-9) < 100.0
    assert np.all(np.isfinite(res.forces))


@pytest.mark.parametrize("poisson", [0.3, 0.499])
def test_near_incompressible_drift_from_refined_mesh(poisson, record_property):
    """Linear tetrahedra lock as nu -> 0.5: the peak force of the paper mesh drifts from that
    of a refined mesh far more at nu = 0.499 than at 0.3.  The drift is recorded."""
    def peak(n):
        sc = rb.preset("paper-case-2").replace(mesh={"nodes": [n, n, n], "spacing": [0.04 / (n - 1)] * 3},
                                               material={"poisson": poisson}, effects={"inertia": False})
        return np.max(simulate(sc).total_fy)
    drift = peak(5) / peak(9) - 1
    record_property("drift", float(drift))
    print(f"nu = {poisson}: peak force drift 5^3 vs 9^3 nodes = {drift:.3%}")
    assert drift > 0  # coarse linear elements are too stiff
    assert drift < (0.05 if poisson < 0.49 else 2.0)
