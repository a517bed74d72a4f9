"""Start-up guard (issue 13): what the command line imports, checked in fresh interpreters.

`rheobatch --help` imports none of the numerical stack; a `simulate` of the paper preset
writes its Parquet tables with pyarrow alone (no pandas), checks the body's parts without
scipy.sparse.csgraph, and a small modal run needs neither scipy.sparse nor numba (it steps in
numpy: solvers/modal_numpy.py).  No timing asserts: benchmarks/bench_cli.py measures the time."""
import json
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

import rheobatch
import rheobatch.cli
from rheobatch import io

PACKAGE_ROOT = str(Path(rheobatch.__file__).resolve().parents[1])


def run_py(code: str, cwd: Path) -> dict:
    """Run code in a fresh interpreter importing this copy of rheobatch; it prints one JSON line last."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([PACKAGE_ROOT, *filter(None, [os.environ.get("PYTHONPATH")])])}
    r = subprocess.run([sys.executable, "-c", code], cwd=cwd, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


LOADED = "{m: m in sys.modules for m in %r}"  # an expression the child evaluates


@pytest.mark.procs
def test_import_cli_loads_no_numerical_stack(tmp_path):
    mods = ["numpy", "numba", "scipy", "pandas", "pyarrow"]
    got = run_py(f"import json, sys\nimport rheobatch.cli\nprint(json.dumps({LOADED % mods}))", tmp_path)
    assert not any(got.values()), got


@pytest.mark.procs
def test_simulate_paper_preset_imports_neither_pandas_nor_csgraph(tmp_path):
    mods = ["pandas", "scipy.sparse.csgraph", "scipy.sparse.linalg", "rheobatch.mesh.read", "scipy.sparse",
            "pyarrow", "numba"]
    code = ("import json, sys\nfrom rheobatch.cli import main\n"
            f"rc = main(['simulate', '--preset', 'paper-case-1', '--out', {str(tmp_path / 'o')!r}, '--quiet'])\n"
            "assert rc == 0, rc\n"
            f"print(json.dumps({LOADED % mods}))")
    got = run_py(code, tmp_path)
    assert got["pyarrow"]  # the probe works: the run did write
    assert not got["numba"], "a small single run loaded numba (its start-up is longer than the run)"
    assert not got["pandas"], "simulate imported pandas (io must write its tables with pyarrow alone)"
    assert not got["scipy.sparse.csgraph"] and not got["scipy.sparse.linalg"] and not got["rheobatch.mesh.read"], \
        "a generated box's parts check imported mesh.read / scipy.sparse.csgraph"
    assert not got["scipy.sparse"], "a modal run of a small box imported scipy.sparse (import it where it is used)"
    # the tables keep their schema
    out = tmp_path / "o"
    for name, cols in [("forces", io.FORCE_COLUMNS), ("nodes", io.NODE_COLUMNS), ("displacements", io.DISP_COLUMNS)]:
        schema = pq.read_schema(out / f"{name}.parquet")
        assert tuple(schema.names) == cols
        assert [str(t) for t in schema.types] == ["int64" if c == "node" else "double" for c in cols]
    run = json.loads((out / "run.json").read_text())
    assert set(run["versions"]) == {"rheobatch", "python", "numpy", "scipy", "numba", "pandas", "pyarrow"}
    assert all(run["versions"].values())
    assert run["solver"] == "modal" and run["time_loop"] == "numpy"


@pytest.mark.procs
def test_identify_of_the_paper_cube_loads_no_numba(tmp_path):
    """The estimator needs the mesh's operators, not its kernels: a small mesh assembles with
    numpy (config.KERNEL_ASSEMBLY_MIN_ENTRIES), so identify does not pay numba's import."""
    out = tmp_path / "o"
    assert rheobatch.cli.main(["simulate", "--preset", "paper-case-1", "--out", str(out), "--quiet"]) == 0
    code = ("import json, sys\nfrom rheobatch.cli import main\n"
            f"rc = main(['identify', {str(out)!r}, '--json'])\n"
            "assert rc == 0, rc\n"
            f"print(json.dumps({LOADED % ['numba', 'rheobatch.kernels']}))")
    got = run_py(code, tmp_path)
    assert not any(got.values()), got


@pytest.mark.procs
def test_versions_import_nothing(tmp_path):
    mods = ["scipy", "numba", "pandas", "pyarrow"]
    v, loaded = run_py(f"import json, sys\nfrom rheobatch import io\nv = io.versions()\n"
                       f"print(json.dumps([v, {LOADED % mods}]))", tmp_path)
    assert not any(loaded.values()), loaded
    import numba
    import pandas
    import scipy
    assert v == dict(rheobatch=rheobatch.__version__, python=v["python"], numpy=np.__version__,
                     scipy=scipy.__version__, numba=numba.__version__, pandas=pandas.__version__,
                     pyarrow=pa.__version__)


def test_arrow_tables_match_what_pandas_wrote():
    """io.arrow_table == pa.Table.from_pandas(DataFrame(columns)) but for pandas' schema metadata."""
    import pandas as pd
    rng = np.random.default_rng(3)
    nodes = np.array([0, 2, 5])  # under both names: io may read either while it moves to support_nodes
    res = SimpleNamespace(times=np.linspace(0, 1, 4), forces=rng.normal(size=(4, 3, 2)),
                          bottom_nodes=nodes, support_nodes=nodes, displacements=rng.normal(size=(4, 6, 3)))
    ids = np.array([10, 11, 12, 13, 14, 15])
    for cols in (io.forces_columns(res, ids), io.forces_columns(res), io.displacements_columns(res, ids),
                 io.nodes_columns(rng.normal(size=(6, 2)), rng.normal(size=(6, 2)), ids)):
        ours = io.arrow_table(cols)
        theirs = pa.Table.from_pandas(pd.DataFrame(cols), preserve_index=False).replace_schema_metadata(None)
        assert ours.schema == theirs.schema and ours.equals(theirs)
    # a strided, big-endian or float32 column keeps its values and its type
    odd = {"a": np.arange(10.0)[::3], "b": np.arange(4, dtype=">i8"), "c": np.arange(4, dtype=np.float32)}
    t = io.arrow_table(odd)
    assert [str(x) for x in t.schema.types] == ["double", "int64", "float"]
    for k, v in odd.items():
        np.testing.assert_array_equal(t.column(k).to_numpy(), v)
