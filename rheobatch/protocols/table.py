"""A measured protocol as data: the plate's displacement or force history (issue 21, section 2).

The scene gives it as `protocol.displacement` (the plate's displacement into the body [m]) and
/ or `protocol.force` (the total force of the plate on the body [N], compression positive), each
  - an inline table of rows [t, value]: `[[0, 0], [2, 2e-4], [62, 2e-4]]`,
  - a table of columns: `{ t = [0, 2, 62], d = [0, 2e-4, 2e-4] }` (force: `F = [...]`),
  - a CSV file (path relative to the scene file): two columns, time and value, in SI units
    or in the units its header names ("t [s]", "d [mm]"; the reading rules of rheobatch.records),
  - "record" (displacement only): the displacement channel of the scene's [record].
Between rows the history is linear.  Times are from contact (t = 0, displacement 0).  A force
table may follow a displacement table (loading by displacement, then creep under force): it
then starts where the displacement ends.

Table (this module) holds the history as pieces (t0, t1, control, value at each end), the
times the table or record was sampled at, and what was chosen (the simplification of a
noisy record, the phase names), one note per choice.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError

CONTACT = ("unilateral", "bilateral")
CONTROLS = {"displacement": "d", "force": "F"}
UNITS = {"displacement": "m", "force": "N"}


@dataclass(frozen=True, eq=False)
class Table:
    """The protocol as linear pieces, SI units, compression positive.

    t (n + 1,) [s] piece ends, t[0] = 0; control (n,) "d" (the plate's displacement follows
    the table) or "F" (its total force does); start, end (n,) the controlled value at each
    piece's ends [m] or [N]; names (n,) the phase each piece belongs to; samples [s] the
    table's or record's own times; contact "unilateral" (the plate only pushes) or
    "bilateral" (it holds on to the body); notes: one line per choice."""

    t: np.ndarray
    control: tuple
    start: np.ndarray
    end: np.ndarray
    names: tuple
    samples: np.ndarray
    contact: str = "unilateral"
    source: str = "inline"
    exact: bool = True  # the pieces pass through every row (a record's path is simplified)
    notes: tuple = field(default=())
    record: object = field(default=None, repr=False)  # the rheobatch.records.Record it came from

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    @property
    def n(self) -> int:
        return len(self.control)

    def rate(self, k: int) -> float:
        """The controlled value's rate on piece k [m/s] or [N/s]."""
        return float((self.end[k] - self.start[k]) / (self.t[k + 1] - self.t[k]))

    @property
    def has_force(self) -> bool:
        return "F" in self.control

    @property
    def depth(self) -> float:
        """The largest displacement the table prescribes [m] (0 for a force table)."""
        d = [max(self.start[k], self.end[k]) for k in range(self.n) if self.control[k] == "d"]
        return float(max(d, default=0.0))

    @property
    def speed(self) -> float:
        """The largest plate speed the table prescribes [m/s] (0 for a force table)."""
        return float(max((abs(self.rate(k)) for k in range(self.n) if self.control[k] == "d"), default=0.0))

    @property
    def retracts(self) -> bool:
        """Whether the plate ever moves back (where a unilateral plate can lose contact)."""
        return any(self.control[k] == "d" and self.rate(k) < 0 for k in range(self.n))

    def value_at(self, t: np.ndarray, k: int) -> np.ndarray:
        """The controlled value of piece k at times t [s]."""
        return self.start[k] + self.rate(k) * (np.asarray(t, float) - self.t[k])

    def displacement(self, t) -> np.ndarray:
        """The prescribed plate displacement [m] at times t within displacement pieces (NaN in
        force pieces)."""
        t = np.atleast_1d(np.asarray(t, float))
        k = np.clip(np.searchsorted(self.t, t, side="left") - 1, 0, self.n - 1)
        out = np.full(len(t), np.nan)
        for j in np.unique(k):
            if self.control[j] == "d":
                sel = k == j
                out[sel] = self.value_at(t[sel], j)
        return out

    def summary(self) -> str:
        """One line: the phases, in order, with their spans."""
        parts = []
        for name in dict.fromkeys(self.names):
            ks = [k for k in range(self.n) if self.names[k] == name]
            a, b = self.t[ks[0]], self.t[ks[-1] + 1]
            kind = self.control[ks[0]]
            lo, hi = self.start[ks[0]], self.end[ks[-1]]
            val = f"{1e3 * lo:.4g} -> {1e3 * hi:.4g} mm" if kind == "d" else f"{lo:.4g} -> {hi:.4g} N"
            parts.append(f"{name} {a:.4g}..{b:.4g} s ({val})")
        pieces = f"{self.n} linear piece{'s' if self.n != 1 else ''}"
        return f"protocol ({self.source}, {pieces}, {self.contact} contact): " + ", ".join(parts)


# ------------------------------------------------------------------ reading a table
def rows_of(value, fld: str, what: str, base_dir=None) -> tuple[np.ndarray, np.ndarray, str]:
    """(t [s], value [m or N], source) of one table as the scene gives it (not "record")."""
    col = "d" if what == "displacement" else "F"
    if isinstance(value, str):
        return _csv(value, fld, what, base_dir)
    if isinstance(value, dict):
        keys = set(value)
        if keys != {"t", col}:
            raise InputError(fld, f"a table of columns needs exactly t [s] and {col} [{UNITS[what]}] (got "
                             f"{', '.join(sorted(map(str, keys))) or 'none'})")
        t, v = value["t"], value[col]
        if not isinstance(t, list) or not isinstance(v, list) or len(t) != len(v):
            raise InputError(fld, f"t and {col} must be lists of the same length")
        rows = list(zip(t, v))
    elif isinstance(value, list):
        rows = value
    else:  # pragma: no cover - the schema checks the type
        raise InputError(fld, "must be a table, a list of [t, value] rows or a file name")
    out = np.empty((len(rows), 2))
    for i, row in enumerate(rows):
        if not (isinstance(row, (list, tuple)) and len(row) == 2 and all(_is_number(x) for x in row)):
            raise InputError(f"{fld}[{i}]", f"must be two numbers [t (s), {col} ({UNITS[what]})] (got {row!r})")
        out[i] = [float(row[0]), float(row[1])]
    return out[:, 0], out[:, 1], "inline table"


def _is_number(x) -> bool:
    return not isinstance(x, bool) and isinstance(x, (int, float)) and math.isfinite(x)


def file_path(name: str, base_dir) -> Path:
    """A table file's path: relative to the scene file's folder (base_dir)."""
    path = Path(name).expanduser()
    return path if path.is_absolute() else Path(base_dir or ".") / path


def _csv(name: str, fld: str, what: str, base_dir) -> tuple[np.ndarray, np.ndarray, str]:
    from ..records import parse, units
    path = file_path(name, base_dir)
    try:
        tab = parse.read_table(path)
    except InputError as e:
        raise InputError(fld, e.message) from None
    if tab.data.shape[1] < 2:
        raise InputError(fld, f"{path.name} needs two columns: time and {what}")
    scale = []
    for j, role in ((0, "time"), (1, what)):
        unit = None
        if tab.row_units and j < len(tab.row_units) and tab.row_units[j]:
            unit = tab.row_units[j]
        elif j < len(tab.names):
            unit = units.split_header(tab.names[j])[1]
        if unit is None:
            scale.append(1.0)  # SI, as every value of a scene
            continue
        c = units.canonical(unit, role)
        if c is None:
            raise InputError(fld, f"unknown {role} unit {unit!r} in {path.name} (allowed: {units.ALLOWED[role]})")
        scale.append(units._TABLES[role][c])
    d = tab.data[:, :2]
    bad = ~np.isfinite(d).all(axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputError(fld, f"{path.name} line {tab.line_of_row(i)}: a row without two numbers")
    return d[:, 0] * scale[0], d[:, 1] * scale[1], str(path.resolve())


def check_rows(t: np.ndarray, v: np.ndarray, fld: str, what: str, t0: float = 0.0) -> None:
    """Rows of one table: at least two, time increasing from t0, a displacement from 0, a force >= 0."""
    unit = UNITS[what]
    if len(t) < 2:
        raise InputError(fld, f"needs at least 2 rows [t (s), {'d' if what == 'displacement' else 'F'} ({unit})] "
                         f"(got {len(t)})")
    if abs(t[0] - t0) > 1e-12 * max(1.0, abs(t0)):
        where = "t = 0 s (times are from contact)" if t0 == 0 else f"t = {t0:g} s, where the displacement table ends"
        raise InputError(fld, f"must start at {where} (got t = {t[0]:g} s)")
    back = np.flatnonzero(np.diff(t) <= 0)
    if len(back):
        i = int(back[0]) + 1
        word = "repeats" if t[i] == t[i - 1] else "goes backwards"
        raise InputError(fld, f"time {word} at row {i} (t = {t[i]:g} s after {t[i - 1]:g} s); times must increase")
    if what == "displacement":
        if v[0] != 0.0:
            raise InputError(fld, f"must start at d = 0 m, the contact (got {v[0]:g} m)")
        if not np.any(v > 0):
            raise InputError(fld, "never presses on the body (d <= 0 throughout): no contact, nothing to simulate")
    elif np.any(v < 0):
        i = int(np.flatnonzero(v < 0)[0])
        raise InputError(fld, f"must be >= 0 N (compression; a plate cannot pull): {v[i]:g} N at t = {t[i]:g} s")


def check_depth(tab: Table, height: float) -> None:
    if tab.depth >= height:
        k = int(np.argmax([max(tab.start[j], tab.end[j]) if tab.control[j] == "d" else -1 for j in range(tab.n)]))
        t = tab.t[k + 1] if tab.end[k] >= tab.start[k] else tab.t[k]
        raise InputError("protocol.displacement", f"reaches {tab.depth:g} m at t = {t:g} s, not below the body "
                         f"height {height:g} m; a deeper push inverts elements")
