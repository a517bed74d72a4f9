"""The node-adjacency pattern kernel against the sorted-unique construction (mesh.base, the
small-mesh path), and the assembly kernel against a weighted bincount."""
import numpy as np
import pytest

from rheobatch.kernels.assembly import _pattern
from rheobatch.mesh.base import _sorted_pattern
from rheobatch.mesh.box import box3d, rect2d


@pytest.mark.parametrize("make", [lambda: rect2d(4, 3, 0.01, 0.01), lambda: box3d(3, 4, 5, 0.01, 0.01, 0.01)])
def test_pattern_matches_sorted_unique_construction(make):
    m = make()
    rng = np.random.default_rng(0)
    perm = rng.permutation(m.n_nodes)  # a file's numbering: no locality to lean on
    conn = perm[m.conn]
    conn.flags.writeable = False  # as Mesh.pattern passes it: one numba specialization, not two
    got = _pattern(np.ascontiguousarray(conn, np.int64), m.n_nodes, m.dim)
    dofs = (conn[:, :, None] * m.dim + np.arange(m.dim)[None, None, :]).reshape(len(conn), -1)
    for g, w in zip(got, _sorted_pattern(dofs, m.n_dof)):
        np.testing.assert_array_equal(g, w)


def test_node_without_elements_has_an_empty_row():
    conn = np.array([[0, 1, 3]], np.int64)  # node 2 unreferenced
    conn.flags.writeable = False  # as Mesh.pattern passes it (read-only mesh arrays)
    indptr, indices, emap = _pattern(conn, 4, 2)
    assert indptr[5] - indptr[4] == 0 and indptr[6] - indptr[5] == 0
    assert len(indices) == 36 and sorted(set(emap)) == list(range(36))


def test_assemble_matches_bincount_of_weighted_element_matrices():
    from rheobatch.kernels.assembly import _assemble
    m = box3d(3, 3, 4, 0.01, 0.01, 0.01)
    jl, jm = m.local_operators
    rng = np.random.default_rng(1)
    wl, wm = rng.uniform(0.5, 2.0, m.n_elem), rng.uniform(0.5, 2.0, m.n_elem)
    _, indices, emap = m.pattern
    want = np.bincount(emap, weights=(wl[:, None, None] * jl + wm[:, None, None] * jm).ravel(), minlength=len(indices))
    got = _assemble(emap, jl.reshape(-1), jm.reshape(-1), wl, wm, len(indices))
    np.testing.assert_allclose(got, want, rtol=1e-14, atol=1e-14 * np.abs(want).max())


def test_large_mesh_path_gives_the_small_mesh_numbers(monkeypatch):
    """Meshes past config.KERNEL_ASSEMBLY_MIN_ENTRIES assemble with the kernels: same pattern,
    and the same stiffness to round-off."""
    from rheobatch import config
    small = box3d(4, 3, 4, 0.01, 0.01, 0.01)
    assert not small._kernel_assembly
    K_numpy = small.assemble(2.0, 3.0)
    monkeypatch.setattr(config, "KERNEL_ASSEMBLY_MIN_ENTRIES", 1)
    large = box3d(4, 3, 4, 0.01, 0.01, 0.01)
    assert large._kernel_assembly
    K_kernel = large.assemble(2.0, 3.0)
    for a, b in zip(small.pattern, large.pattern):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(K_kernel.data, K_numpy.data, rtol=0, atol=1e-15 * np.abs(K_numpy.data).max())
