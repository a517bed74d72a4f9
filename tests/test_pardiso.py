"""solvers.pardiso: the factor's bits do not depend on MKL's thread count (the analysis runs
on one thread outside CNR mode, the factorization in CNR mode), and its solve is exact."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import rheobatch as rb

CODE = r"""
import json, sys, numpy as np, scipy.sparse as sp
from rheobatch.solvers import pardiso
# a 3D Laplacian on 18^3 points, shifted: big enough for MKL to split the work on 2 threads
# (outside CNR mode on 2 threads this analysis gives other bits than on one)
m = 18
T = sp.diags([-np.ones(m - 1), 2.0 * np.ones(m), -np.ones(m - 1)], [-1, 0, 1])
I = sp.eye(m)
A = (sp.kron(sp.kron(T, I), I) + sp.kron(sp.kron(I, T), I) + sp.kron(sp.kron(I, I), T) + 0.1 * sp.eye(m**3)).tocsr()
A.sort_indices()
n = m**3
rng = np.random.default_rng(1)
p = pardiso.PardisoPattern(A.indptr.astype(np.int64), A.indices.astype(np.int64))
p.factor("k", A.data.copy())
b = rng.standard_normal(n)
x = np.empty(n)
p.solve("k", b, x)
r = float(np.abs(A @ x - b).max() / np.abs(b).max())
p.close()
print("@@" + json.dumps({"x": x.tobytes().hex(), "residual": r}))
"""


def _solve(threads: int) -> dict:
    root = str(Path(rb.__file__).resolve().parents[1])
    env = {**os.environ, "MKL_NUM_THREADS": str(threads),
           "PYTHONPATH": os.pathsep.join(filter(None, [root, os.environ.get("PYTHONPATH")]))}
    r = subprocess.run([sys.executable, "-c", CODE], env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return json.loads([x for x in r.stdout.splitlines() if x.startswith("@@")][-1][2:])


@pytest.mark.slow
@pytest.mark.procs
def test_the_factor_gives_the_same_bits_on_one_and_two_mkl_threads():
    from rheobatch.solvers import pardiso
    if not pardiso.available():
        pytest.skip("MKL is not installed (the pardiso extra)")
    one, two = _solve(1), _solve(2)
    assert one["x"] == two["x"]
    assert one["residual"] < 1e-13
