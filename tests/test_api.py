"""The public API: every name in rheobatch.__all__ resolves and is documented, with units
where it takes or returns physical quantities; the README's library example runs."""
import dataclasses
import inspect
import re
import subprocess
import sys
from pathlib import Path

import pytest

import rheobatch

README = Path(__file__).resolve().parents[1] / "README.md"

# a bracketed SI unit, as the docstrings write them: [s], [m], [N], [Pa], [Pa*s], [kg/m^3], ...
UNIT = re.compile(r"\[(?:Pa\*s|Pa|N|m|s|kg/m\^3|m\^3|1/m|1/s)\]")

# exported names that take or return physical quantities: their docstrings must state units.
# Names listed here that are not (yet) exported are ignored; an exported name in neither set fails
# test_every_export_is_classified, so a new export is documented before it ships.
PHYSICAL = {
    "BatchResult", "Branch", "Material", "Mesh", "RegionMaterial", "RunPlan", "Scene", "SimResult",
    "box3d", "rect2d", "read_mesh", "from_dict", "load", "preset", "prepare", "run", "simulate", "simulate_batch",
    # expected exports (identification, model updating, sweeps)
    "estimate", "identify", "identify_observations", "Estimate", "Settings", "fit", "FitOptions", "FitResult", "Data",
    "Measurements",
    "summarize",
}
# exported names with no physical quantity of their own (errors, spec files, ...)
UNITLESS = {"InputError", "SimulationError", "EstimateError", "NotIdentifiable", "ImplausibleEstimate",
            "Interrupted", "load_spec", "spec_from_dict", "run_sweep", "read_results", "Spec"}

# public members (of exported classes) that return physical quantities
MEMBER_UNITS = {
    "SimResult": ("normal", "total_normal", "total_fy"), "BatchResult": ("normal", "total_normal"),
    "Mesh": ("extent", "height", "grads", "vol"), "Scene": ("height",),
    "Branch": ("three_element", "moduli", "retardation_time"),
    "Material": ("three_element", "density", "retardation_times", "coefficients"),
    "RegionMaterial": (),
}


def _exports():
    return [(name, getattr(rheobatch, name)) for name in rheobatch.__all__]


def _own_doc(obj) -> str:
    """The object's own docstring (not a base class's, not the one @dataclass generates)."""
    doc = obj.__doc__ if isinstance(obj.__doc__, str) else ""
    if inspect.isclass(obj) and dataclasses.is_dataclass(obj):
        try:
            generated = obj.__name__ + str(inspect.signature(obj)).replace(" -> None", "")
        except (TypeError, ValueError):
            generated = None
        if doc == generated:
            return ""
    return inspect.cleandoc(doc) if doc else ""


def _members(cls):
    """Public functions, class methods and properties defined in the class itself or a
    private base of rheobatch's (a mixin such as result._SupportForces)."""
    own = {}
    for base in reversed(cls.__mro__):
        if base is cls or (base.__name__.startswith("_") and base.__module__.startswith("rheobatch")):
            own.update(vars(base))
    for name, v in own.items():
        if name.startswith("_"):
            continue
        if isinstance(v, property):
            yield name, v.fget
        elif isinstance(v, (classmethod, staticmethod)):
            yield name, v.__func__
        elif inspect.isfunction(v):
            yield name, v


@pytest.mark.procs
def test_every_name_in_all_resolves_in_a_fresh_interpreter():
    # the names are imported lazily: `from rheobatch import *` resolves each through __getattr__
    code = ("import rheobatch; from rheobatch import *; "
            "missing = [n for n in rheobatch.__all__ if n not in globals()]; print(missing)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"
    assert rheobatch.__all__ == sorted(set(rheobatch.__all__))
    for name, obj in _exports():
        assert obj is not None, name
        assert getattr(obj, "__name__", name) == name, f"rheobatch.{name} is {obj!r}"


def test_every_export_is_classified():
    unclassified = [n for n in rheobatch.__all__ if n not in PHYSICAL | UNITLESS]
    assert not unclassified, (f"add {unclassified} to PHYSICAL (takes or returns physical quantities) or "
                              "UNITLESS in tests/test_api.py")


@pytest.mark.parametrize("name", rheobatch.__all__)
def test_every_export_has_a_docstring(name):
    doc = _own_doc(getattr(rheobatch, name))
    assert len(doc) >= 20, f"rheobatch.{name} has no docstring of its own"


@pytest.mark.parametrize("name", sorted(PHYSICAL & set(rheobatch.__all__)))
def test_physical_exports_state_units(name):
    doc = _own_doc(getattr(rheobatch, name))
    assert UNIT.search(doc), f"rheobatch.{name}: the docstring gives no unit like [s], [m], [N], [Pa]:\n{doc}"


def test_public_members_of_exported_classes_have_docstrings():
    missing = []
    for name, obj in _exports():
        if not inspect.isclass(obj) or issubclass(obj, BaseException):
            continue
        for member, f in _members(obj):
            if not _own_doc(f):
                missing.append(f"{name}.{member}")
    assert not missing, f"no docstring: {', '.join(missing)}"


def test_members_that_return_physical_quantities_state_units():
    bad = []
    for cls_name, members in MEMBER_UNITS.items():
        if cls_name not in rheobatch.__all__:
            continue
        cls = getattr(rheobatch, cls_name)
        own = dict(_members(cls))
        for m in members:
            assert m in own, f"{cls_name}.{m} is gone: update MEMBER_UNITS"
            if not UNIT.search(_own_doc(own[m])):
                bad.append(f"{cls_name}.{m}")
    assert not bad, f"no unit in the docstring of {', '.join(bad)}"


def test_the_doc_checks_can_fail():
    """The helpers above must see through what Python fills in for a missing docstring."""
    @dataclasses.dataclass
    class Bare:
        x: float

    class Child(ValueError):
        pass

    assert _own_doc(Bare) == "" and _own_doc(Child) == ""
    assert not UNIT.search("a length in metres [mm] or [-]") and UNIT.search("time t [s]")


# ------------------------------------------------------------------ the README's example
def library_example(text: str):
    """(first line number, code) of the first ```python block under the heading "## Library",
    or None when the README has no such section."""
    lines = text.splitlines()
    start = next((i for i, ln in enumerate(lines) if re.fullmatch(r"##\s+Library\b.*", ln.strip())), None)
    if start is None:
        return None
    for i in range(start + 1, len(lines)):
        s = lines[i].strip()
        if s.startswith("## "):
            break
        if re.fullmatch(r"```\s*python\s*", s):
            end = next((j for j in range(i + 1, len(lines)) if lines[j].strip().startswith("```")), None)
            assert end is not None, f"README.md:{i + 1}: the ```python block is not closed"
            return i + 2, "\n".join(lines[i + 1:end])
    raise AssertionError(f'README.md:{start + 1}: "## Library" has no ```python block')


def non_public_uses(code: str, public) -> list[str]:
    """What the code takes from rheobatch that is not in `public` (submodules, private names)."""
    import ast
    tree = ast.parse(code)
    aliases, bad = set(), []
    for n in ast.walk(tree):
        if isinstance(n, ast.Import):
            for a in n.names:
                if a.name == "rheobatch":
                    aliases.add(a.asname or a.name)
                elif a.name.startswith("rheobatch."):
                    bad.append(f"import {a.name}")
        elif isinstance(n, ast.ImportFrom) and n.module and n.module.split(".")[0] == "rheobatch":
            if n.module != "rheobatch":
                bad.append(f"from {n.module} import ...")
            else:
                bad += [f"from rheobatch import {a.name}" for a in n.names if a.name not in public]
    for n in ast.walk(tree):
        if isinstance(n, ast.Attribute) and isinstance(n.value, ast.Name) and n.value.id in aliases \
                and n.attr not in public:
            bad.append(f"{n.value.id}.{n.attr}")
    return bad


def test_non_public_uses_are_found():
    code = ("import rheobatch as rb\nimport rheobatch.sweep\nfrom rheobatch.updating import fit\n"
            "from rheobatch import simulate, _secret\nrb.preset('x'); rb.io.read(); rb.__version__\n")
    assert non_public_uses(code, {"preset", "simulate", "__version__"}) == [
        "import rheobatch.sweep", "from rheobatch.updating import ...", "from rheobatch import _secret", "rb.io"]


def test_library_example_is_found():
    text = "# x\n## Install\n```python\nwrong = 1\n```\n## Library\ntext\n```python\na = 1\nb = 2\n```\n## Next\n"
    assert library_example(text) == (9, "a = 1\nb = 2")
    assert library_example("# x\n## Install\n```python\nx = 1\n```\n") is None
    with pytest.raises(AssertionError, match="has no ```python block"):
        library_example("## Library\nno code here\n## Next\n```python\nx = 1\n```\n")


@pytest.mark.kernels
def test_readme_library_example_runs(tmp_path, monkeypatch):
    found = library_example(README.read_text()) if README.exists() else None
    if found is None:
        pytest.skip('README.md has no "## Library" section with a ```python block yet')
    first, code = found
    bad = non_public_uses(code, {*rheobatch.__all__, "__version__"})
    assert not bad, f"the README's library example uses names outside rheobatch.__all__: {', '.join(bad)}"
    # in an empty folder: the example must be self-contained (presets, its own output folders)
    monkeypatch.chdir(tmp_path)
    # blank lines keep the traceback's line numbers those of README.md
    exec(compile("\n" * (first - 1) + code, str(README), "exec"), {"__name__": "__readme__"})


@pytest.mark.e2e
def test_fit_values_are_plain_floats():
    """Notebook users print and serialise these: no numpy scalars in the public result."""
    import rheobatch as rb
    sc = rb.preset("paper-case-2").replace(effects={"inertia": False})
    f = rb.fit(sc, rb.Measurements.from_result(rb.simulate(sc)))
    assert all(type(v) is float for v in [*f.values.values(), *f.stderr.values()])
