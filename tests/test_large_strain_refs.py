"""The large-strain path against an independent static solver (scikit-fem, tests/skfem_reference.py)
on a gmsh cylinder, and its mesh convergence on the built-in cylinder (issue 23 section 2)."""
from pathlib import Path

import numpy as np
import pytest

import rheobatch as rb
from rheobatch.models.exact import lame
from rheobatch.simulate import simulate

COARSE = Path(__file__).resolve().parent / "data" / "cylinder-coarse.msh"  # gmsh, 447 tets, lengths in mm
E, NU = 300.0, 0.35


def elastic_push(mesh: dict, strain: float, steps: int = 10):
    """The elastic limit (one spring branch: viscous effects off), bonded to both plates, pushed
    to `strain` of its 20 mm height in `steps` load steps; quasi-static."""
    return rb.from_dict({
        "mesh": mesh,
        "material": {"branches": [{"kind": "spring", "E": E}], "poisson": NU},
        "protocol": {"depth": strain * 0.02, "t_push": float(steps), "t_keep": 0.0},
        "effects": {"inertia": False, "release": False, "large_strain": True},
        "integrator": {"method": "quasi-static", "dt": 1.0},
        "output": {"dt": 1.0, "displacements": False},
    })


@pytest.mark.slow
def test_elastic_limit_matches_scikit_fem_on_a_gmsh_cylinder():
    """Issue 23: the same mesh, the same compressible neo-Hookean energy, solved by scikit-fem's
    assembly of its own first Piola-Kirchhoff stress and tangent: the reactions at 30 %
    compression agree to 1e-8 (measured 1e-15), and so do the displacements."""
    pytest.importorskip("skfem")
    from .skfem_reference import neo_hookean_reaction
    sc = elastic_push({"file": str(COARSE), "scale": 0.001}, 0.3)
    res = simulate(sc)
    assert res.solver.startswith("large-strain")
    ours = res.forces[-1][:, sc.boundary.axis].sum()
    lam, mu = (float(x) for x in lame(E, NU))
    b = sc.boundary
    theirs, u = neo_hookean_reaction(sc.mesh.coords, sc.mesh.conn, b.support, b.plate, b.axis, 0.3 * 0.02, lam, mu)
    assert abs(ours - theirs) < 1e-8 * abs(theirs), (ours, theirs)
    assert np.max(np.abs(res.u_final - u)) < 1e-8 * np.max(np.abs(u))


@pytest.mark.slow
def test_bonded_cylinder_force_converges_under_refinement():
    """Issue 23: the bonded cylinder's support force at 30 % compression (elastic limit, quarter
    model) on resolutions 2, 4 and 8 (432, 3,456 and 27,648 tetrahedra).  The changes shrink,
    at an observed order of 0.29 (measured): slow, as the small-strain path's on the same meshes
    (order 0.05 from resolutions 2, 4, 8), which points at the bonded rim (a corner singularity
    of the stress) and the inscribed polygon of the section, not at the finite-strain model."""
    forces = []
    for n in (2, 4, 8):
        sc = elastic_push({"shape": "cylinder", "diameter": 0.02, "height": 0.02, "resolution": n,
                           "symmetry": "quarter"}, 0.3)
        forces.append(4 * simulate(sc).forces[-1][:, sc.boundary.axis].sum())
    d1, d2 = abs(forces[1] - forces[0]), abs(forces[2] - forces[1])
    order = np.log(d1 / d2) / np.log(2.0)
    assert d2 < d1 and 0.15 < order < 0.45, (forces, order)
    assert d2 < 0.02 * abs(forces[2])


@pytest.mark.slow
def test_fit_recovers_a_large_strain_body(tmp_path, capsys):
    """`rheobatch fit` on noise-free large-strain data (small cube, 20 % push, quasi-static),
    started 17 % off in E and c1 and at Poisson 0.3: the large-strain forward model recovers
    every parameter (measured: to the printed digits, standard errors below 3e-6 of the values)."""
    import json

    from .cli_helpers import run_cli
    truth = "[mesh]\nnodes = [3, 3, 3]\nspacing = [0.02, 0.02, 0.02]\n[material]\nE = {E}\nc1 = {c1}\nc2 = 500.0\n" \
            "poisson = {nu}\n[protocol]\ndepth = 0.008\nt_push = 8.0\nt_keep = 6.0\n[effects]\ninertia = false\n" \
            "large_strain = true\n[integrator]\ndt = 0.5\n[output]\ndt = 0.5\n"
    (tmp_path / "truth.toml").write_text(truth.format(E=300.0, c1=200.0, nu=0.35))
    (tmp_path / "start.toml").write_text(truth.format(E=250.0, c1=150.0, nu=0.3))
    assert run_cli(capsys, "simulate", tmp_path / "truth.toml", "--out", tmp_path / "data", "--quiet")[0] == 0
    code, out, err = run_cli(capsys, "fit", tmp_path / "data", "--scene", tmp_path / "start.toml", "--json")
    assert code == 0, err
    got = json.loads(out)["values"]
    for k, v in dict(E=300.0, c1=200.0, c2=500.0, gamma=0.35).items():
        assert abs(got[k] / v - 1) < 1e-5, (k, got[k])
