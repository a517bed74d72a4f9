"""config: the run path reads its crossovers when it runs, and reset() restores the defaults."""
import math

from rheobatch import config
from rheobatch.plan import prepare
from rheobatch.runner import solver_for
from rheobatch.simulate import simulate

from .conftest import small_scene


def test_crossovers_are_read_when_a_run_is_planned_and_reset_restores_them():
    sc = small_scene()
    p = prepare(sc)
    assert solver_for(p, [sc.material]).NAME == "modal"
    config.MAX_MODAL_FREE = 0
    assert solver_for(p, [sc.material]).NAME == "sparse"
    config.LOCKING_POISSON = 0.3
    assert any(w.startswith("Poisson ratio 0.35 > 0.3:") for w in simulate(sc, "closed-form").warnings)
    config.reset()
    assert config.MAX_MODAL_FREE == 1500 and config.LOCKING_POISSON == 0.49
    assert solver_for(p, [sc.material]).NAME == "modal"
    assert not any(w.startswith("Poisson ratio") for w in simulate(sc, "closed-form").warnings)


def test_every_default_is_a_positive_number_or_a_table_of_them():
    for name, v in config._DEFAULTS.items():
        vals = v.values() if isinstance(v, dict) else [v]
        assert all(isinstance(x, (int, float)) and math.isfinite(x) and x > 0 for x in vals), name
