"""Scene files and presets: TOML reading (malformed, unreadable or absurdly nested files are
one input error naming the file), scene files, and the paper's built-in scenes."""
from __future__ import annotations

import copy
import tomllib
from importlib import resources
from pathlib import Path

from ..catalog import PRESETS
from ..errors import InputError
from .schema import resolve

# tables and arrays inside each other: a scene or a study spec needs 5 levels
# (material.regions[n].branches[m].E); far deeper is not a scene, and a file nested thousands
# of levels deep would exhaust the parser's recursion
MAX_TOML_DEPTH = 32


def read_toml(path, what: str = "scene file") -> dict:
    """A TOML file as a dict; malformed or unreadable files are input errors naming the file."""
    too_deep = InputError(str(path), f"malformed TOML (tables and arrays nested more than {MAX_TOML_DEPTH} "
                          f"levels deep; a {what} needs a few)")
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise InputError(str(path), f"malformed TOML ({e})") from None
    except RecursionError:
        raise too_deep from None
    except OSError as e:
        raise InputError(str(path), f"cannot read {what} ({e.strerror})") from None
    if _depth(data) > MAX_TOML_DEPTH:
        raise too_deep
    return data


def _depth(data) -> int:
    """How deep tables and arrays nest in `data` (iteratively: no recursion to exhaust)."""
    deepest = 0
    stack = [(data, 1)]
    while stack:
        v, d = stack.pop()
        deepest = max(deepest, d)
        if d > MAX_TOML_DEPTH:
            break
        items = v.values() if isinstance(v, dict) else v
        stack.extend((x, d + 1) for x in items if isinstance(x, (dict, list)))
    return deepest


def load(path):
    """Read and validate a scene TOML file (a relative mesh.file is relative to its folder).
    Values are SI: lengths [m], times [s], moduli [Pa], viscosities [Pa*s], density [kg/m^3]."""
    from . import from_dict
    return from_dict(read_toml(path), base_dir=Path(path).parent)


def with_preset(base: dict, field: str = "base.preset") -> dict:
    """A scene dict that may name `preset = ...` (a study spec's [base]): the preset with the
    other keys laid over it, resolved (checked, defaults filled).  field names the key in
    errors."""
    base = copy.deepcopy(base)
    name = base.pop("preset", None)
    if name is not None:
        try:
            b = preset_dict(name)
        except InputError as e:
            raise InputError(field, e.message) from None
        for sec, vals in base.items():
            b.setdefault(sec, {}).update(vals)
        base = b
    return resolve(base)


def preset_dict(name: str) -> dict:
    if name not in PRESETS:
        raise InputError("--preset", f"unknown preset {name!r} (allowed: {', '.join(PRESETS)})")
    text = resources.files("rheobatch").joinpath("presets", f"{name}.toml").read_text()
    return tomllib.loads(text)


def preset(name: str):
    """The paper's Table 1 cases, "paper-case-1" and "paper-case-2" (t_r = t_k, density
    1000 [kg/m^3], inertia on); case 1: E = 8 [Pa], c1 = 5 [Pa*s], c2 = 40 [Pa*s]."""
    from . import from_dict
    return from_dict(preset_dict(name))
