"""scene.materials: the fast check of a three-element body's values (a batch builds a material
per parameter set) accepts and refuses exactly what the schema's bounds do, with their
messages."""
import math

import pytest

import rheobatch as rb
from rheobatch.errors import InputError
from rheobatch.scene import materials
from rheobatch.scene.schema import SCHEMA, _bound_holds

VALUES = [-math.inf, -1.0, -0.5, -1e-300, 0.0, 1e-300, 0.25, 0.4999999, 0.5, 1.0, 1e308, math.inf, math.nan]


def test_the_limits_hold_where_the_bounds_do():
    eff = rb.preset("paper-case-2").effects
    bounds = {materials._bound(k, eff) for k in ("E", "c1", "c2", "density")}
    bounds |= {SCHEMA["material"]["poisson"].bound, "> 0", ">= 0", "(0, 1]", "[0, 1)", "(-1, 0.5)"}
    for b in bounds:
        for v in VALUES:
            assert materials._within(v, materials._limits(b)) == _bound_holds(v, b), (b, v)


@pytest.mark.parametrize("key, value, message", [
    ("E", 0.0, "material.E: must be > 0 (got 0.0)"),
    ("c2", -1.0, "material.c2: must be > 0 (got -1.0)"),
    ("poisson", 0.5, "material.poisson: must be in (-1, 0.5) (got 0.5)"),
    ("density", -2.0, "material.density: must be > 0 (got -2.0)"),
])
def test_a_value_out_of_bounds_is_refused_with_the_schemas_message(key, value, message):
    sc = rb.preset("paper-case-2")
    with pytest.raises(InputError) as e:
        sc.material_with({key: value})
    assert str(e.value) == message
    assert sc.material_with({key: 0.3 if key == "poisson" else 7.0}).regions[0].branches[0] is not None
