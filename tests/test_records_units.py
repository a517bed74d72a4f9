"""rheobatch.records.units: the unit tables and where a column's unit is written."""
import pytest

from rheobatch.errors import InputError
from rheobatch.records.formats import parse_pairs
from rheobatch.records.units import G0, LBF, factor, split_header

CASES = [
    ("force", "N", 1.0), ("force", "mN", 1e-3), ("force", "kN", 1e3), ("force", "KN", 1e3), ("force", "gf", 9.80665e-3),
    ("force", "g", 9.80665e-3), ("force", "kgf", 9.80665), ("force", "lbf", 4.4482216152605), ("force", "lb", LBF),
    ("force", "kip", 1e3 * LBF),
    ("displacement", "m", 1.0), ("displacement", "mm", 1e-3), ("displacement", "µm", 1e-6),
    ("displacement", "\u03bcm", 1e-6), ("displacement", "um", 1e-6), ("displacement", "micron", 1e-6),
    ("displacement", "in", 0.0254), ("displacement", "(mm)", 1e-3),
    ("time", "s", 1.0), ("time", "Sec", 1.0), ("time", "sec ", 1.0), ("time", "ms", 1e-3), ("time", "min", 60.0),
    ("time", "h", 3600.0),
]


@pytest.mark.parametrize("role,unit,si", CASES, ids=[f"{c[0]}-{c[1]}" for c in CASES])
def test_factor_to_si(role, unit, si):
    assert factor(unit, role, "c", "given")[1] == pytest.approx(si, rel=1e-15)


def test_gram_force_is_standard_gravity():
    assert G0 == 9.80665 and LBF == pytest.approx(0.45359237 * G0, rel=1e-15)


@pytest.mark.parametrize("head,name,unit", [
    ("Load (N)", "Load", "N"), ("Load [N]", "Load", "N"), ("Disp [mm]", "Disp", "mm"), ("Load N", "Load", "N"),
    ("Load_N", "Load", "N"), ("Kraft / N", "Kraft", "N"), ("Zeit [s]", "Zeit", "s"),
    ("Elapsed Time", "Elapsed Time", None),
    ("Load 1", "Load 1", None), ("Crosshead ", "Crosshead", None), ("Position (um)", "Position", "um"),
])
def test_split_header(head, name, unit):
    assert split_header(head) == (name, unit)


def test_an_unknown_unit_names_the_column_and_the_allowed():
    with pytest.raises(InputError) as e:
        factor("furlong", "displacement", "Disp", "units row of r.csv")
    assert str(e.value) == ("record.units.displacement: unknown displacement unit 'furlong' of column 'Disp' (units "
                            "row of r.csv); allowed: m, mm, µm (or um, micron), cm, in")


def test_g_is_a_force_not_a_displacement():
    with pytest.raises(InputError, match="unknown displacement unit 'g'"):
        factor("g", "displacement", "Disp", "given")


def test_parse_pairs():
    assert parse_pairs("time=Elapsed Time, force = Load N,displacement=2", "columns") == {
        "time": "Elapsed Time", "force": "Load N", "displacement": 2}
    with pytest.raises(InputError, match=r"^columns: expected role=value pairs"):
        parse_pairs("time", "columns")
    with pytest.raises(InputError, match=r"^columns\.load: unknown column role 'load' \(allowed: time, "):
        parse_pairs("load=F", "columns")
