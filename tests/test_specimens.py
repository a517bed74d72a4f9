"""Built-in specimens from a mesh section (rheobatch.mesh.specimens): the cylinder's keys and
their one-line errors, and the next finer mesh of a built-in box or cylinder."""
import numpy as np
import pytest

from rheobatch.errors import InputError
from rheobatch.mesh import specimens as sp

CYL = {"shape": "cylinder", "diameter": 0.02, "height": 0.02}


def test_defaults_and_size():
    assert sp.check_cylinder(CYL) == ({"diameter": 0.02, "height": 0.02, "resolution": 2, "symmetry": "full"}, [])
    # size: the longest edge along a radius (0.01 / (2 n) <= size)
    assert sp.check_cylinder({**CYL, "size": 0.0025})[0]["resolution"] == 2
    assert sp.check_cylinder({**CYL, "size": 0.002})[0]["resolution"] == 3
    m, w = sp.build({**CYL, "resolution": 1, "symmetry": "quarter"})
    assert m.n_elem == 54 and w == [] and set(m.node_sets) >= {"symmetry_x", "symmetry_z"}
    holds = sp.symmetry_holds(m, {**CYL, "symmetry": "quarter"})
    assert [a for _, a in holds] == [0, 2] and all(np.all(m.coords[n, a] == 0.0) for n, a in holds)
    assert sp.symmetry_holds(m, CYL) == () and sp.symmetry_holds(m, {"nodes": [3, 3, 3]}) == ()
    assert sp.whole_specimen_factor({**CYL, "symmetry": "quarter"}) == 4.0 and sp.whole_specimen_factor(CYL) == 1.0


@pytest.mark.parametrize("extra,message", [
    ({"shape": "disc"}, "mesh.shape: must be one of cylinder (got 'disc'); a disc is a cylinder with a small height"),
    ({"height": None}, "mesh.height: is required with mesh.shape = 'cylinder' (the specimen's height, m)"),
    ({"diameter": -0.01}, "mesh.diameter: must be a number > 0 [m] (got -0.01)"),
    ({"diameter": "20 mm"}, "mesh.diameter: must be a number > 0 [m] (got '20 mm')"),
    ({"resolution": 2, "size": 0.001}, "mesh.size: give mesh.resolution or mesh.size, not both"),
    ({"resolution": 0}, "mesh.resolution: must be an integer >= 1 (2 x resolution element edges along a radius; "
                        "got 0)"),
    ({"resolution": 2.5}, "mesh.resolution: must be an integer >= 1 (2 x resolution element edges along a radius; "
                          "got 2.5)"),
    ({"symmetry": "half"}, "mesh.symmetry: must be one of 'full', 'quarter' (got 'half')"),
])
def test_bad_keys(extra, message):
    with pytest.raises(InputError) as e:
        sp.check_cylinder({**CYL, **extra})
    assert str(e.value) == message


def test_too_big_is_refused_before_building(monkeypatch):
    monkeypatch.setenv("RHEOBATCH_MAX_MEMORY_GB", "1")
    with pytest.raises(InputError, match=r"^mesh.resolution: 1,728,000 elements and 297,741 nodes need about 45.3 GiB"):
        sp.check_cylinder({**CYL, "resolution": 20})
    with pytest.raises(InputError, match=r"^mesh.size: "):
        sp.check_cylinder({**CYL, "size": 0.00025})


def test_large_specimen_warns():
    assert sp.check_cylinder({**CYL, "diameter": 20.0, "height": 10.0, "resolution": 1})[1] == [
        "the cylinder is 20 m across: lengths are in metres (a 20 mm diameter is diameter = 0.02)"]


def test_finer_sections():
    assert sp.finer_section({**CYL, "resolution": 3})["resolution"] == 6
    assert sp.finer_section({**CYL, "size": 0.0025}) == {**CYL, "resolution": 4, "size": None}
    assert sp.finer_section({**CYL, "resolution": 4}, 1.5)["resolution"] == 6
    box = {"dim": 3, "nodes": [5, 3, 5], "spacing": [0.01, 0.02, 0.01]}
    fine = sp.finer_section(box)
    assert fine["nodes"] == [9, 5, 9] and fine["spacing"] == [0.005, 0.01, 0.005]
    assert sp.finer_section({"dim": 2, "nodes": [4, 3], "spacing": [0.01, 0.01]}, 1.5)["nodes"] == [6, 4]
    with pytest.raises(InputError, match=r"^mesh.file: a mesh file cannot be refined by rheobatch"):
        sp.finer_section({"file": "c.msh"})
    with pytest.raises(InputError, match=r"^ratio: must be > 1 \(got 1\)"):
        sp.finer_section(box, 1)
