"""The small scenes the tests write as TOML files, built in one place.

Most command-line tests run the same 3 x 3 x 3 node body (2 cm cube, case-2 material) with
their own protocol, effects and output; `toml(...)` writes its file text, section by section
in the order given, so each test file states only what it changes."""
from __future__ import annotations

BODY_MESH = {"nodes": [3, 3, 3], "spacing": [0.02, 0.02, 0.02]}
CASE2 = {"E": 300.0, "c1": 200.0, "c2": 500.0}


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    return repr(v)


def toml(lead: str = "", **sections) -> str:
    """TOML text of `sections` ({section: {key: value}}), each a [section] table in the order
    given; `lead` is put first as it is (a leading newline, as some tests' strings have)."""
    lines = []
    for name, keys in sections.items():
        lines.append(f"[{name}]")
        lines += [f"{k} = {_value(v)}" for k, v in keys.items()]
    return lead + "\n".join(lines) + "\n"


def small(lead: str = "", material=None, **sections) -> str:
    """The small body's scene: its mesh, the case-2 material (plus `material`), then `sections`."""
    return toml(lead, mesh=BODY_MESH, material={**CASE2, **(material or {})}, **sections)


def sweep(name: str, seed: int, chunk: int, axes: dict, replicates: int, force_rel=(0.0, 0.01)) -> str:
    """The small body's sweep spec (test_sweep, test_summary): a quick, dynamic push, hold and
    release at dt 0.25 s, the grid `axes` (product) and `replicates` noisy copies per level."""
    return toml("\n", study={"name": name, "seed": seed, "chunk": chunk}, **{
        "base.mesh": BODY_MESH, "base.material": {**CASE2, "poisson": 0.35},
        "base.protocol": {"depth": 0.01, "t_push": 30.0, "t_keep": 20.0, "t_release": 5.0},
        "base.integrator": {"dt": 0.25}, "base.output": {"dt": 0.5},
        "grid": {"mode": "product"}, "grid.axes": axes,
        "noise": {"replicates": replicates, "force_rel": list(force_rel)}})
