"""A spec's [grid]: axes (lists, linspace, logspace; lhs ranges), their names (aliases or
scene keys) and types, counted before they are built (a grid of 1e9 points is refused
before its values exist) and then built into points ({"section.key": value})."""
from __future__ import annotations

import math

import numpy as np

from ..columns import ALIASES
from ..errors import InputError

_TYPE_WORDS = {int: "integers", float: "numbers", str: "strings", bool: "booleans (true/false)", list: "lists"}


def is_number(v) -> bool:
    return not isinstance(v, bool) and isinstance(v, (int, float))


def _axis_form(name, ax):
    """(kind, payload) of an axis, checked without building it."""
    field = f"grid.axes.{name}"
    if isinstance(ax, dict) and len(ax) == 1 and isinstance(ax.get("values"), list):
        ax = ax["values"]
    if isinstance(ax, list):
        if not ax:  # a grid with no point: the sweep would write nothing and call it complete
            raise InputError(field, "is empty: give at least one value")
        return "values", ax
    if isinstance(ax, dict) and len(ax) == 1:
        (kind, v), = ax.items()
        if kind in ("linspace", "logspace") and isinstance(v, list) and len(v) == 3:
            lo, hi, n = v
            if not (is_number(lo) and is_number(hi) and math.isfinite(lo) and math.isfinite(hi)):
                raise InputError(field, f"{kind} needs numbers lo, hi in [lo, hi, n] (got {lo!r}, {hi!r})")
            if not isinstance(n, int) or isinstance(n, bool) or n < 1:
                raise InputError(field, f"{kind} needs [lo, hi, n] with integer n >= 1")
            return kind, v
        if kind in ("range", "logrange") and isinstance(v, list) and len(v) == 2:
            lo, hi = v
            if not (is_number(lo) and is_number(hi) and math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
                raise InputError(field, f"{kind} needs numbers [lo, hi] with lo <= hi (got {v!r})")
            if kind == "logrange" and lo <= 0:
                raise InputError(field, f"logrange needs lo > 0 (got {lo!r})")
            return kind, v
    raise InputError(field, "must be a list, {values = [...]}, {linspace = [lo, hi, n]} "
                     "or {logspace = [lo, hi, n]} (lhs: {range = [lo, hi]} or {logrange = [lo, hi]})")


def _axis_len(name, ax) -> int:
    kind, v = _axis_form(name, ax)
    if kind in ("range", "logrange"):
        raise InputError(f"grid.axes.{name}", f"{{{kind} = ...}} is for mode = 'lhs' only")
    return len(v) if kind == "values" else v[2]


def _axis_values(name, ax):
    kind, v = _axis_form(name, ax)
    if kind == "values":
        return v
    if kind in ("range", "logrange"):
        raise InputError(f"grid.axes.{name}", f"{{{kind} = ...}} is for mode = 'lhs' only")
    lo, hi, n = v
    return (np.linspace if kind == "linspace" else np.logspace)(lo, hi, n).tolist()


def _lhs(axes: dict, n: int, seed: int):
    rng = np.random.default_rng(seed)
    cols = {}
    for name, ax in axes.items():
        kind, (lo, hi) = _axis_form(name, ax)
        if kind not in ("range", "logrange"):
            raise InputError(f"grid.axes.{name}", "lhs axes must be {range = [lo, hi]} or {logrange = [lo, hi]}")
        u = (rng.permutation(n) + rng.random(n)) / n
        if kind == "range":
            cols[name] = lo + (hi - lo) * u
        else:
            cols[name] = 10 ** (math.log10(lo) + (math.log10(hi) - math.log10(lo)) * u)
    return [{k: float(cols[k][i]) for k in axes} for i in range(n)]


def dotted(name: str) -> str:
    """An axis name (alias or "section.key") -> the scene key it varies, checked."""
    from ..scene import SCHEMA
    full = ALIASES.get(name, name)
    if full.count(".") != 1:
        raise InputError(f"grid.axes.{name}", f"unknown axis (use section.key or one of {', '.join(ALIASES)})")
    sec, key = full.split(".")
    if sec in SCHEMA and key not in SCHEMA[sec]:
        raise InputError(f"grid.axes.{name}", f"unknown scene key {full} (allowed in [{sec}]: "
                         f"{', '.join(SCHEMA[sec])})")
    if sec not in SCHEMA:
        raise InputError(f"grid.axes.{name}", f"unknown scene section in {full} (allowed: {', '.join(SCHEMA)})")
    return full


def _check_axis_types(name: str, full: str, values: list) -> None:
    """Every value of an axis must have its scene key's type, so that a typo ("100" for 100.0)
    is one line before anything runs, not a column of mixed types that cannot be stored."""
    from ..scene import SCHEMA
    sec, key = full.split(".")
    entry = SCHEMA.get(sec, {}).get(key)
    if entry is None:
        return
    types = entry.types
    numeric = int in types or float in types
    for i, v in enumerate(values):
        ok = (is_number(v) if numeric else isinstance(v, types) and not (bool not in types and isinstance(v, bool)))
        if ok and isinstance(v, list):
            ok = all(is_number(x) for x in v)
        if not ok:
            want = "numbers" if numeric else " or ".join(dict.fromkeys(_TYPE_WORDS[t] for t in types
                                                                         if t in _TYPE_WORDS))
            raise InputError(f"grid.axes.{name}", f"must hold {want} (got {type(v).__name__} {v!r} at position {i})")


def parse_grid(grid: dict) -> tuple[str, dict, dict]:
    """(mode, axes, {axis name: scene key}) of a [grid] table, checked."""
    for k in grid:
        if k not in ("mode", "axes", "n"):
            raise InputError(f"grid.{k}", "unknown key (allowed: mode, axes, n)")
    mode = grid.get("mode", "product")
    axes = grid.get("axes", {})
    if not isinstance(axes, dict):
        raise InputError("grid.axes", "must be a table of axes")
    return mode, axes, {n: dotted(n) for n in axes}


def count_points(grid: dict, mode: str, axes: dict) -> int:
    """The number of grid points, counted before any is built."""
    if mode == "product":
        return math.prod(_axis_len(n, ax) for n, ax in axes.items())
    if mode == "zip":
        lens = {_axis_len(n, ax) for n, ax in axes.items()}
        if len(lens) > 1:
            raise InputError("grid.axes", f"zip needs axes of equal length (got {sorted(lens)})")
        return max(1, lens.pop()) if lens else 1
    if mode == "lhs":
        n = grid.get("n")
        if not isinstance(n, int) or isinstance(n, bool) or n < 1:
            raise InputError("grid.n", f"lhs needs an integer number of samples n >= 1 (got {n!r})")
        return n
    raise InputError("grid.mode", f"must be product, zip or lhs (got {mode!r})")


def build_points(mode: str, axes: dict, names: dict, n_points: int, seed: int) -> list[dict]:
    """The grid points, each {"section.key": value}, with every axis's values type-checked."""
    if mode == "product":
        pts = [{}]
        for n, ax in axes.items():
            vals = _axis_values(n, ax)
            _check_axis_types(n, names[n], vals)
            pts = [{**p, names[n]: v} for p in pts for v in vals]
        return pts
    if mode == "zip":
        cols = {n: _axis_values(n, ax) for n, ax in axes.items()}
        for n, vals in cols.items():
            _check_axis_types(n, names[n], vals)
        length = len(next(iter(cols.values()))) if cols else 0
        return [{names[n]: cols[n][i] for n in cols} for i in range(length)] or [{}]
    for n in axes:
        _check_axis_types(n, names[n], [0.5])  # lhs values are floats: the key must take numbers
    return [{names[k]: v for k, v in p.items()} for p in _lhs(axes, n_points, seed)]
