"""Which column is time, displacement and force: the named instrument formats and generic CSV.

A column mapping is a plain dict {role: column}, role one of time, displacement, force, and
column a header name (matched without regard to case, blanks or a unit in the name: "load",
"Load (N)" and "LOAD" all name "Load (N)") or a 0-based column number.  Units are a plain dict
{role: unit}.  The command line ("time=Elapsed Time,force=Load N") and a scene table
(`columns = { force = "Load N" }`) both feed these dicts; `parse_pairs` reads the first.

Named formats (docs/records.md says what their layouts are based on):
  bose-wintest   Bose / TA ElectroForce WinTest export: comma-separated, quoted cells, every line
                 ending in a comma, a file-name line (NUL-terminated) and a preamble, a header
                 such as "Points","Elapsed Time","Scan Time","Disp","Load N","NetDisp" and a units
                 row "Sec","mm","g" ...; matched by "Elapsed Time" and "Disp" and a "Load..." column.
                 Displacement is "Disp" (the actuator); "NetDisp" is kept among the raw columns.
  mts-testsuite  MTS TestSuite (TW) DAQ export, "DAQ- Crosshead, ... - (Timed).txt": UTF-8 with a
                 byte-order mark, tab-separated, a few description lines, a header "Crosshead",
                 "Load", "Time" (cells with trailing blanks) and a units row "mm", "N", "sec";
                 matched by a Crosshead / Axial Displacement, a Load / Axial Force and a Time /
                 Running Time column.
  csv            anything else: columns from the mapping, or guessed from common names
                 (time, t, elapsed time / displacement, disp, position, crosshead, extension,
                 stroke / force, load, f ...).  A guess that finds two candidates is an error that
                 asks for the mapping.
"""
from __future__ import annotations

from dataclasses import dataclass

from ..errors import InputError
from .units import ROLES, check_role, split_header


@dataclass(frozen=True)
class Format:
    name: str
    label: str
    roles: dict  # role -> tuple of accepted bare names (lower case); "load*" = a prefix


BOSE = Format("bose-wintest", "Bose ElectroForce WinTest export",
              {"time": ("elapsed time",), "displacement": ("disp",), "force": ("load*",)})
MTS = Format("mts-testsuite", "MTS TestSuite DAQ export",
             {"time": ("time", "running time"), "displacement": ("crosshead", "axial displacement"),
              "force": ("load", "axial force")})
GENERIC = Format("csv", "generic CSV",
                 {"time": ("time", "t", "elapsed time", "running time", "zeit", "temps", "tiempo"),
                  "displacement": ("displacement", "disp", "d", "position", "pos", "crosshead", "extension", "stroke",
                                   "deformation", "weg", "deplacement", "déplacement", "u"),
                  "force": ("force", "load", "f", "kraft", "charge", "fuerza")})
FORMATS = {f.name: f for f in (BOSE, MTS, GENERIC)}
FORMAT_NAMES = ("auto",) + tuple(FORMATS)


def bare(name: str) -> str:
    return " ".join(split_header(name)[0].lower().split())


def _matches(fmt: Format, role: str, names: list[str]) -> list[int]:
    out = []
    for k, n in enumerate(names):
        b = bare(n)
        for c in fmt.roles[role]:
            if (c.endswith("*") and b.startswith(c[:-1])) or b == c:
                out.append(k)
                break
    return out


def detect(names: list[str], fmt: str, file: str) -> Format:
    """The format of a file with header `names`: the one asked for (checked), or under "auto"
    the first named format whose header matches, else generic CSV."""
    if fmt not in FORMAT_NAMES:
        raise InputError("record.format", f"must be one of {', '.join(FORMAT_NAMES)} (got {fmt!r})")
    if fmt == "csv":
        return GENERIC
    for f in (BOSE, MTS) if fmt == "auto" else (FORMATS[fmt],):
        if all(_matches(f, r, names) for r in ROLES):
            return f
        if fmt != "auto":
            def alts(r):
                return " or ".join(repr(c[:-1] + "...") if c.endswith("*") else repr(c) for c in f.roles[r])
            need = "; ".join(f"{r}: {alts(r)}" for r in ROLES if not _matches(f, r, names))
            an = "an" if f.label[0] in "AEIMO" else "a"
            raise InputError("record.format", f"{file} is not {an} {f.label}: its header ({', '.join(names)}) has no "
                                              f"column for {need}")
    return GENERIC


def resolve(names: list[str], fmt: Format, columns: dict | None, file: str) -> dict[str, int]:
    """{role: column index} for the three roles: the caller's mapping first, then the format's."""
    columns = dict(columns or {})
    out = {}
    for role, want in columns.items():
        check_role(role, f"record.columns.{role}")
        out[role] = _find(names, want, role, file)
    for role in ROLES:
        if role in out:
            continue
        hits = [k for k in _matches(fmt, role, names) if k not in out.values()]
        if fmt is BOSE and role == "force":
            hits = hits[:1]  # "Load 1", "Load 2": the first load cell
        if len(hits) == 1:
            out[role] = hits[0]
        elif not hits:
            raise InputError(f"record.columns.{role}", f"{file} has no {role} column that rheobatch recognises "
                                                       f"(columns: {', '.join(names)}); name it, e.g. columns = "
                                                       f"{{{role} = \"...\"}}")
        else:
            raise InputError(f"record.columns.{role}", f"{len(hits)} columns of {file} could be the {role} "
                                                       f"({', '.join(names[k] for k in hits)}); name one, e.g. "
                                                       f"columns = {{{role} = \"{names[hits[0]]}\"}}")
    return out


def _find(names, want, role, file) -> int:
    if isinstance(want, bool) or not isinstance(want, (int, str)):
        raise InputError(f"record.columns.{role}", f"must be a column name or a 0-based column number "
                                                   f"(got {type(want).__name__} {want!r})")
    if isinstance(want, int):
        if not 0 <= want < len(names):
            raise InputError(f"record.columns.{role}", f"column number {want} is outside 0..{len(names) - 1} "
                                                       f"({file} has {len(names)} columns)")
        return want
    w = " ".join(want.lower().split())
    for test in (lambda n: " ".join(n.lower().split()) == w, lambda n: bare(n) == bare(want)):
        hits = [k for k, n in enumerate(names) if test(n)]
        if hits:
            return hits[0]
    raise InputError(f"record.columns.{role}", f"no column {want!r} in {file} (columns: {', '.join(names)})")


def parse_pairs(text: str, field: str) -> dict:
    """{"time": "Elapsed Time", "force": "Load N"} from "time=Elapsed Time,force=Load N" (the
    command line's --columns / --units); a number names a 0-based column."""
    out = {}
    for part in filter(None, (p.strip() for p in str(text).split(","))):
        key, eq, val = part.partition("=")
        key, val = key.strip(), val.strip()
        if not eq or not key or not val:
            raise InputError(field, f"expected role=value pairs separated by ',' (got {part!r})")
        check_role(key, f"{field}.{key}")
        out[key] = int(val) if val.isdigit() else val
    return out
