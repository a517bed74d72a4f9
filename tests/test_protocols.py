"""Measured protocols (rheobatch.protocols): displacement and force tables, the plan's phases,
the closed forms against independent 1D formulas, every solver path against the closed form
and the reference integrator, the unilateral plate, and the frictionless support."""
import numpy as np
import pytest

import rheobatch as rb
from rheobatch.errors import InputError
from rheobatch.plan import constrained_mask, prepare
from rheobatch.protocols import closed, path
from rheobatch.protocols.table import Table
from rheobatch.records.synthetic import sls_force
from rheobatch.runner import run

from .conftest import rel_err

QS = {"inertia": False, "release": False}
E0, E1, C = 30.0, 50.0, 200.0  # a standard linear solid: spring E0 + Maxwell (E1, C)
SLS = {"branches": [{"kind": "spring", "E": E0}, {"kind": "maxwell", "E": E1, "c": C}], "poisson": 0.3}
FREE = {"plate_lateral": "free", "support_lateral": "free"}
A, H = 0.02 * 0.02, 0.02  # the homogeneous box's section [m^2] and height [m]
DOUBLE = [[0, 0], [2, 4e-4], [12, 4e-4], [14, 1e-4], [20, 5e-4], [30, 5e-4]]  # ramp, hold, back, second push


def scene(protocol, boundary=None, material=None, effects=None, nodes=(3, 3, 3), **over):
    d = {"mesh": {"nodes": list(nodes), "spacing": [0.01] * 3}, "effects": {**QS, **(effects or {})},
         "material": material or SLS, "protocol": protocol, "boundary": boundary or {},
         "output": {"dt": 0.5}, "integrator": {"dt": 0.1}}
    for k, v in over.items():
        d.setdefault(k, {}).update(v)
    return rb.from_dict(d)


def total(res):
    return res.normal[0].sum(axis=1)


def plate_w(res, sc):
    """The plate's displacement into the body [m] (push along -y)."""
    return -res.displacements[0][:, sc.boundary.plate[0], 1]


# ------------------------------------------------------------------ reading tables
def test_table_forms_agree(tmp_path):
    rows = [[0, 0], [2, 4e-4], [12, 4e-4]]
    csv = tmp_path / "plate.csv"
    csv.write_text("t [s];d [mm]\n0;0\n2;0,4\n12;0,4\n")
    tabs = [scene({"displacement": rows}).protocol.table,
            scene({"displacement": {"t": [0, 2, 12], "d": [0, 4e-4, 4e-4]}}).protocol.table,
            rb.from_dict({"mesh": {"nodes": [3, 3, 3]}, "protocol": {"displacement": "plate.csv"}},
                         base_dir=tmp_path).protocol.table]
    for tab in tabs:
        assert np.allclose(tab.t, [0, 2, 12]) and np.allclose(tab.end, [4e-4, 4e-4]) and tab.control == ("d", "d")
        assert tab.names == ("advancing", "held")
    assert tabs[2].source == str(csv.resolve())


@pytest.mark.parametrize("protocol, field, message", [
    ({"displacement": [[0, 0]]}, "protocol.displacement",
     "needs at least 2 rows [t (s), d (m)] (got 1)"),
    ({"displacement": [[0, 0], [2, 1e-4], [1, 2e-4]]}, "protocol.displacement",
     "time goes backwards at row 2 (t = 1 s after 2 s); times must increase"),
    ({"displacement": [[0.5, 0], [2, 1e-4]]}, "protocol.displacement",
     "must start at t = 0 s (times are from contact) (got t = 0.5 s)"),
    ({"displacement": [[0, 1e-4], [2, 1e-4]]}, "protocol.displacement",
     "must start at d = 0 m, the contact (got 0.0001 m)"),
    ({"displacement": [[0, 0], [2, -1e-4]]}, "protocol.displacement",
     "never presses on the body (d <= 0 throughout): no contact, nothing to simulate"),
    ({"displacement": [[0, 0], [2, 0.03]]}, "protocol.displacement",
     "reaches 0.03 m at t = 2 s, not below the body height 0.02 m; a deeper push inverts elements"),
    ({"displacement": [[0, 0], ["a", 1]]}, "protocol.displacement[1]",
     "must be two numbers [t (s), d (m)] (got ['a', 1])"),
    ({"displacement": {"t": [0, 1]}}, "protocol.displacement",
     "a table of columns needs exactly t [s] and d [m] (got t)"),
    ({"force": [[0, 0], [2, -1e-3]]}, "protocol.force",
     "must be >= 0 N (compression; a plate cannot pull): -0.001 N at t = 2 s"),
    ({"displacement": [[0, 0], [2, 1e-4]], "force": [[1, 0], [3, 1e-3]]}, "protocol.force",
     "must start at t = 2 s, where the displacement table ends (got t = 1 s)"),
    ({"displacement": [[0, 0], [2, 1e-4]], "depth": 0.001}, "protocol.depth",
     "describes push / keep / release; it cannot be combined with protocol.displacement"),
    ({"contact": "bilateral"}, "protocol.contact", "applies to a protocol.displacement or protocol.force table"),
])
def test_bad_tables(protocol, field, message):
    with pytest.raises(InputError) as e:
        scene(protocol)
    assert (e.value.field, e.value.message) == (field, message)


def test_phase_names_of_a_double_compression():
    tab = scene({"displacement": DOUBLE}).protocol.table
    assert tab.names == ("advancing 1", "held 1", "retracting", "advancing 2", "held 2")
    assert "advancing 1 0..2 s (0 -> 0.4 mm)" in tab.summary()
    ft = scene({"force": [[0, 0], [1, 1e-4], [5, 1e-4], [6, 0], [9, 0]]}).protocol.table
    assert ft.names == ("loading", "creep 1", "unloading", "creep 2") and ft.control == ("F",) * 4


def test_simplify_a_noisy_record_path():
    rng = np.random.default_rng(1)
    t = np.sort(np.arange(0, 12.0, 0.01) + rng.uniform(-2e-3, 2e-3, 1200))
    t[0] = 0.0
    truth = np.interp(t, [0, 2, 12], [0, 2e-4, 2e-4])
    d = truth + 2e-8 * rng.standard_normal(len(t))
    d[0] = 0.0
    tol = path._tolerance("auto", d, "x")
    keep, dv = path.simplify(t, d, tol)
    assert 8e-8 < tol < 1.5e-7
    assert len(keep) <= 8, len(keep)  # a ramp and a hold: a handful of pieces, not 1,200
    assert np.max(np.abs(np.interp(t, t[keep], dv) - d)) <= tol * (1 + 1e-9)
    assert np.max(np.abs(np.interp(t, t[keep], dv) - truth)) < 2 * tol
    assert np.array_equal(path.simplify(t[:5], d[:5], 0.0)[0], np.arange(5))  # tolerance 0: every row


@pytest.mark.kernels
def test_table_equal_to_push_keep_gives_the_same_run():
    a = scene({"depth": 4e-4, "t_push": 2.0, "t_keep": 10.0}, material={"E": 300.0, "c1": 200.0, "c2": 500.0})
    b = scene({"displacement": [[0, 0], [2, 4e-4], [12, 4e-4]]}, material={"E": 300.0, "c1": 200.0, "c2": 500.0})
    pa, pb = prepare(a, "quasi-static"), prepare(b, "quasi-static")
    assert np.array_equal(pa.times, pb.times) and [p.name for p in pb.phases] == ["advancing", "held"]
    assert rel_err(run(pb).forces, run(pa).forces) < 1e-13


# ------------------------------------------------------------------ closed forms, independently
def test_superposition_is_the_standard_linear_solid():
    """Frictionless on both faces the box is homogeneous: its force is A sigma(d / h) of the 1D
    model, here the SLS closed form of records.synthetic (a different formula)."""
    sc = scene({"displacement": DOUBLE, "contact": "bilateral"}, boundary=FREE)
    res = run(prepare(sc, "closed-form"))
    ref = sls_force(res.times, [r[0] for r in DOUBLE], [r[1] for r in DOUBLE], E0 * A / H, E1 * A / H, C / E1)
    assert rel_err(total(res), ref) < 1e-12


def test_creep_of_a_standard_linear_solid():
    """A step force on the homogeneous box: eps = s (1/E0 - (1/E0 - 1/(E0 + E1)) e^(-t/tc)),
    tc = (C / E1) (E0 + E1) / E0."""
    F0 = 1e-4
    sc = scene({"force": [[0, F0], [30, F0]]}, boundary=FREE)
    res = run(prepare(sc, "closed-form"))
    t = res.times[1:]
    tc = C / E1 * (E0 + E1) / E0
    eps = F0 / A * (1 / E0 - (1 / E0 - 1 / (E0 + E1)) * np.exp(-t / tc))
    assert rel_err(plate_w(res, sc)[1:], eps * H) < 1e-12
    assert rel_err(total(res)[1:], np.full(len(t), F0)) < 1e-12


def test_creep_with_instantaneous_viscosity_against_integration():
    """A three-element body under a force ramp and hold: the closed form's w(t) against a
    direct numerical integration of the 1D model (scipy solve_ivp)."""
    from scipy.integrate import solve_ivp
    E, c1, c2 = 300.0, 200.0, 500.0
    body = closed.Body([(E, c1, c2)])
    f = lambda t: min(t, 1.0) * 2.0  # noqa: E731  sigma [Pa]: ramp to 2 Pa in 1 s, then held
    s_ = c1 + c2
    kap, eta, alpha, beta = E * c2 / s_, c1 * c2 / s_, E / s_, c1 / s_

    def rhs(t, x):
        w, g = x
        wd = (f(t) - kap * g) / eta
        return [wd, (1 - beta) * wd - alpha * g]
    t = np.linspace(0, 6, 61)
    ref = solve_ivp(rhs, (0, 6), [0, 0], t_eval=t, rtol=1e-11, atol=1e-15, max_step=0.05).y[0]

    tab = Table(t=np.array([0.0, 1.0, 6.0]), control=("F", "F"), start=np.array([0.0, 2.0]),
                end=np.array([2.0, 2.0]), names=("loading", "creep"), samples=t)
    sig, w, _ = closed.history(body, tab, t, 1.0)
    assert rel_err(w, ref) < 1e-9 and rel_err(sig[1:], [f(x) for x in t[1:]]) < 1e-14


# ------------------------------------------------------------------ solvers against the closed form
@pytest.mark.kernels
@pytest.mark.parametrize("method", ["quasi-static", "reference"])
def test_displacement_table_on_every_solver(method):
    sc = scene({"displacement": DOUBLE, "contact": "bilateral"}, material={"E": 300.0, "c1": 200.0, "c2": 500.0})
    ref = run(prepare(sc, "closed-form"))
    res = run(prepare(sc, method))
    assert rel_err(res.forces, ref.forces) < (1e-12 if method == "quasi-static" else 1e-7)
    if method == "quasi-static":
        sp = run(prepare(sc.replace(integrator={"solver": "sparse"}), method))
        assert sp.solver == "sparse (ldl)" and rel_err(sp.forces, ref.forces) < 1e-12


@pytest.mark.slow  # the slow tier (budget: the default suite stays under a minute)
def test_force_table_on_the_rigid_plate():
    """Creep under a force ramp, hold and unload: the sparse solver's rigid plate (second order
    in the step) and the reference against the closed form."""
    sc = scene({"force": [[0, 0], [1, 1e-4], [10, 1e-4], [11, 0], [20, 0]]},
               material={"E": 300.0, "c1": 200.0, "c2": 500.0})
    ref = run(prepare(sc, "closed-form"))
    fe = run(prepare(sc, "quasi-static"))
    assert fe.solver == "sparse (ldl, rigid plate)"
    assert rel_err(plate_w(fe, sc), plate_w(ref, sc)) < 2e-4
    half = run(prepare(sc.replace(integrator={"dt": 0.05}), "quasi-static"))
    e1, e2 = rel_err(plate_w(fe, sc), plate_w(ref, sc)), rel_err(plate_w(half, sc), plate_w(ref, sc))
    assert 3.0 < e1 / e2 < 5.0  # second order
    assert rel_err(total(fe)[1:], total(ref)[1:]) < 3e-3  # the recorded force: rates extrapolated to the step end


@pytest.mark.slow  # the slow tier (budget): the Python-stepped rigid plate compiles its own passes (~4 s)
def test_unilateral_plate_lifts_off_and_lands():
    """A retraction faster than the body recovers: the closed form finds lift-off at the start
    of the retraction and contact again during the second push; the sparse rigid plate finds
    them to one step."""
    sc = scene({"displacement": DOUBLE}, material={"E": 300.0, "c1": 200.0, "c2": 500.0})
    ref = run(prepare(sc, "closed-form"))
    ev = ref.extra[0]["contact_events"]
    assert [e[1] for e in ev] == ["lift-off", "contact"] and ev[0][0] == 12.0 and 14 < ev[1][0] < 20
    fe = run(prepare(sc, "quasi-static"))
    fev = fe.extra[0]["contact_events"]
    assert [e[1] for e in fev] == ["lift-off", "contact"]
    assert abs(fev[0][0] - 12.0) < 1e-12 and abs(fev[1][0] - ev[1][0]) <= 0.1
    off = (ref.times > ev[0][0]) & (ref.times < ev[1][0])
    # lifted off: no force (the recorded one carries the rates extrapolated to the step end)
    assert np.all(total(ref)[off] == 0) and np.max(np.abs(total(fe)[off])) < 1e-4 * total(ref).max()
    far = np.abs(ref.times - ev[1][0]) > 0.6
    assert rel_err(total(fe)[far], total(ref)[far]) < 1e-4
    bil = run(prepare(sc.replace(protocol={"contact": "bilateral"}), "closed-form"))
    assert total(bil)[off].min() < 0  # held on, the plate would pull


def test_solvers_that_cannot_refuse_in_one_line():
    sc = scene({"force": [[0, 0], [1, 1e-4]]}, material={"E": 300.0, "c1": 200.0, "c2": 500.0},
               integrator={"solver": "modal"})
    with pytest.raises(InputError) as e:
        run(prepare(sc, "quasi-static"))
    assert e.value.message == ("'modal' cannot prescribe the plate's force (protocol.force); use 'sparse' or 'auto'")
    uni = scene({"displacement": DOUBLE}, material={"E": 300.0, "c1": 200.0, "c2": 500.0},
                integrator={"solver": "modal"})
    with pytest.raises(InputError, match="cannot model a unilateral plate on a path that retracts"):
        run(prepare(uni, "quasi-static"))


# ------------------------------------------------------------------ the frictionless support
def held_lateral(sc):
    mask = constrained_mask(sc, False).reshape(-1, 3)
    return [(int(n), a) for n in sc.boundary.support for a in (0, 2) if mask[n, a]]


@pytest.mark.kernels
def test_free_support_forces_do_not_depend_on_the_held_nodes(monkeypatch):
    """A frictionless support holds only what removes rigid motion (plan.support_pins): those
    DOFs carry no load, so another choice gives the same forces."""
    import rheobatch.plan as plan_mod
    mat = {"E": 300.0, "c1": 200.0, "c2": 500.0, "poisson": 0.3}
    prot = {"displacement": [[0, 0], [2, 2e-4], [6, 2e-4]]}
    sc = scene(prot, boundary=FREE, material=mat, nodes=(4, 3, 5))
    first = held_lateral(sc)
    assert len(first) == 3  # two translations and the spin about the push axis
    res = run(prepare(sc, "quasi-static"))
    assert np.max(np.abs(res.forces[0][:, :, [0, 2]])) < 1e-12 * np.max(np.abs(res.normal))
    sup = sc.boundary.support
    x = sc.mesh.coords[sup]
    a, b = int(np.argmin(x[:, 0] + x[:, 2])), int(np.argmax(x[:, 0] - x[:, 2]))  # two corners instead
    monkeypatch.setattr(plan_mod, "support_pins", lambda mesh, bd: (np.array([sup[a], sup[a], sup[b]]),
                                                                    np.array([0, 2, 2])))
    # another mesh object (a new spacing): the patterns cached with the first mesh are its pins'
    sc2 = scene(prot, boundary=FREE, material=mat, nodes=(4, 3, 5), mesh={"spacing": [0.01, 0.01, 0.0100000001]})
    assert held_lateral(sc2) != first
    assert rel_err(run(prepare(sc2, "quasi-static")).normal, res.normal) < 1e-7  # the spacing moved it by 1e-8


def test_homogeneous_box_pattern():
    """Frictionless faces: the unit pattern is uniaxial stress, total force E A / h."""
    from rheobatch.solvers.closed_form import unit_pattern
    sc = scene({"displacement": [[0, 0], [2, 2e-4]]}, boundary=FREE, nodes=(4, 3, 5))
    p = prepare(sc, "closed-form")
    _, K1phi = unit_pattern(p, 0.3)
    m = sc.mesh
    area = m.extent(0) * m.extent(2)
    assert abs(closed.plate_stiffness(K1phi, p) / (area / m.extent(1)) - 1) < 1e-13


# ------------------------------------------------------------------ the reference integrator (slow)
@pytest.mark.slow
def test_reference_rigid_plate_quasi_static():
    """The reference's rigid plate (solve_ivp, its own operators) against the closed form:
    creep under a force history, and the unilateral plate's events and forces."""
    mat = {"E": 300.0, "c1": 200.0, "c2": 500.0}
    sc = scene({"force": [[0, 0], [1, 1e-4], [10, 1e-4], [11, 0], [20, 0]]}, material=mat)
    ref, r = run(prepare(sc, "closed-form")), run(prepare(sc, "reference"))
    assert r.solver.endswith("(rigid plate)") and rel_err(plate_w(r, sc), plate_w(ref, sc)) < 1e-7
    uni = scene({"displacement": DOUBLE}, material=mat)
    ref, r = run(prepare(uni, "closed-form")), run(prepare(uni, "reference"))
    ev, rev = ref.extra[0]["contact_events"], r.extra[0]["contact_events"]
    assert [e[1] for e in rev] == [e[1] for e in ev] and max(abs(a[0] - b[0]) for a, b in zip(ev, rev)) < 1e-6
    far = np.abs(ref.times - ev[1][0]) > 0.01
    assert rel_err(total(r)[far], total(ref)[far]) < 1e-6


@pytest.mark.slow
def test_rigid_plate_with_inertia_against_radau():
    """With inertia there is no closed form: the sparse rigid plate against Radau, for force
    control and for a plate that lifts off, bounces and lands."""
    base = {"effects": {"inertia": True}, "output": {"dt": 0.1}, "integrator": {"dt": 0.005},
            "material": {"E": 800.0, "c1": 50.0, "c2": 4000.0}}
    path_ = [[0, 0], [2, 1e-3], [3, 1e-3], [3.2, 2e-4], [5, 8e-4], [6, 8e-4]]
    for prot in ({"force": [[0, 0], [1, 2e-3], [4, 2e-3], [4.5, 0], [6, 0]]}, {"displacement": path_}):
        sc = rb.from_dict({"mesh": {"nodes": [3, 3, 3]}, "protocol": prot, **base})
        r, fe = run(prepare(sc, "reference")), run(prepare(sc, "semi-implicit"))
        assert fe.solver == "sparse (ldl, rigid plate)"
        assert rel_err(total(fe), total(r)) < 2e-5 and rel_err(plate_w(fe, sc), plate_w(r, sc)) < 2e-4
        ev, fev = r.extra[0]["contact_events"], fe.extra[0]["contact_events"]
        assert [e[1] for e in fev] == [e[1] for e in ev]
        assert all(abs(a[0] - b[0]) <= 0.005 for a, b in zip(ev, fev))
