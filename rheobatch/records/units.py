"""Units of a test record's columns: the tables, and where a column's unit is written.

Three quantities are read, each with its own table (a unit is only accepted for the quantity
it measures, so "g" in a force column is grams-force and in a displacement column an error).
Units match without regard to case ("Sec", "SEC", "KN"): an instrument writes the case it
likes, and no soft-matter test records meganewtons, so "MN" reads as mN.

A column's unit is taken from, in this order (the first that has one wins):
  1. the caller (`units = {"force": "gf"}`, from the command line or a scene table);
  2. the units row under the header (what the instrument's export writes for the channel);
  3. the header itself: "Load (N)", "Load [N]", "Load {N}", "Kraft / N", "Load N", "Load_N".
A units row that disagrees with a unit word in the header name ("Load N" over a units row
"g", as a Bose WinTest channel can be labelled) is read by the units row, and the record's
notes say so: the units row is the instrument's own statement of the channel's scale.
"""
from __future__ import annotations

import re

from ..errors import InputError

G0 = 9.80665  # standard gravity [m/s^2]: 1 gf = 1e-3 kg x G0
LBF = 4.4482216152605  # N (avoirdupois pound-force)

# canonical name -> factor to SI; aliases below map onto a canonical name
FORCE = {"N": 1.0, "mN": 1e-3, "kN": 1e3, "gf": 1e-3 * G0, "kgf": G0, "lbf": LBF, "kip": 1e3 * LBF}
DISPLACEMENT = {"m": 1.0, "mm": 1e-3, "µm": 1e-6, "cm": 1e-2, "in": 0.0254}
TIME = {"s": 1.0, "ms": 1e-3, "min": 60.0, "h": 3600.0}

_ALIASES = {
    "force": {"n": "N", "newton": "N", "newtons": "N", "mn": "mN", "kn": "kN", "gf": "gf", "g": "gf",
              "gram": "gf", "grams": "gf", "gram-force": "gf", "grams-force": "gf", "kgf": "kgf", "kg": "kgf",
              "kp": "kgf", "lbf": "lbf", "lb": "lbf", "lbs": "lbf", "kip": "kip", "kips": "kip"},
    "displacement": {"m": "m", "mm": "mm", "µm": "µm", "μm": "µm", "um": "µm", "micron": "µm", "microns": "µm",
                     "micrometre": "µm", "micrometer": "µm", "cm": "cm", "in": "in", "inch": "in", "inches": "in"},
    "time": {"s": "s", "sec": "s", "secs": "s", "second": "s", "seconds": "s", "ms": "ms", "msec": "ms",
             "min": "min", "mins": "min", "minute": "min", "minutes": "min", "h": "h", "hr": "h", "hrs": "h",
             "hour": "h", "hours": "h"},
}
_TABLES = {"force": FORCE, "displacement": DISPLACEMENT, "time": TIME}
# what an error names as allowed, per quantity (the aliases are in docs/records.md)
ALLOWED = {"force": "N, mN, kN, gf (or g), kgf, lbf, kip", "displacement": "m, mm, µm (or um, micron), cm, in",
           "time": "s (or sec), ms, min, h"}
ROLES = ("time", "displacement", "force")


def canonical(unit: str, role: str) -> str | None:
    """The canonical spelling of `unit` for quantity `role` ("force", ...), or None."""
    u = _clean(unit)
    return _ALIASES[role].get(u.lower()) if u else None


def factor(unit: str, role: str, column: str, source: str) -> tuple[str, float]:
    """(canonical unit, factor to SI) of a column; an unknown unit is one InputError line
    naming the column, where the unit came from and the units allowed."""
    c = canonical(unit, role)
    if c is None:
        raise InputError(f"record.units.{role}", f"unknown {role} unit {unit.strip()!r} of column {column!r} "
                                                 f"({source}); allowed: {ALLOWED[role]}")
    return c, _TABLES[role][c]


def is_unit_word(token: str) -> bool:
    """True if `token` is a unit of any of the three quantities (units-row detection)."""
    t = _clean(token).lower()
    return bool(t) and any(t in a for a in _ALIASES.values())


_BRACKET = re.compile(r"^(.*?)\s*[\(\[\{<]\s*([^\)\]\}>]*?)\s*[\)\]\}>]\s*$")
_SLASH = re.compile(r"^(.+?)\s*/\s*(\S+)$")
_LAST = re.compile(r"^(.+?)[\s_]+(\S+)$")


def split_header(name: str) -> tuple[str, str | None]:
    """("Load", "N") from "Load (N)", "Load [N]", "Kraft / N", "Load N" or "Load_N"; (name, None)
    where the header names no unit.  A bare last word counts only if it is a unit of some
    quantity ("Elapsed Time" keeps its name whole)."""
    name = name.strip()
    m = _BRACKET.match(name)
    if m and m.group(1):
        return m.group(1).strip(), m.group(2).strip() or None
    m = _SLASH.match(name)
    if m and is_unit_word(m.group(2)):
        return m.group(1).strip(), m.group(2)
    m = _LAST.match(name)
    if m and is_unit_word(m.group(2)) and not m.group(2).isdigit():
        return m.group(1).strip(), m.group(2)
    return name, None


def _clean(unit: str) -> str:
    u = str(unit).strip().strip('"').strip()
    if len(u) >= 2 and u[0] in "([{<" and u[-1] in ")]}>":
        u = u[1:-1].strip()
    return u


def check_role(role: str, field: str) -> str:
    if role not in ROLES:
        raise InputError(field, f"unknown column role {role!r} (allowed: {', '.join(ROLES)})")
    return role
