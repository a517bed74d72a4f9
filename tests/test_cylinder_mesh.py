"""The built-in cylinder (rheobatch.mesh.cylinder): exact polygon volume and areas that
converge to the circle's, a conforming mesh without inverted or sliver elements, node sets
that are exactly its faces, and an exactly mirror-symmetric full model."""
import math

import numpy as np
import pytest

from rheobatch.mesh import cylinder as cyl
from rheobatch.mesh.geometry import scaled_jacobian

D, H = 0.02, 0.02


@pytest.fixture(scope="module")
def meshes():
    return {(n, s): cyl.cylinder(D, H, n, s) for n in (1, 2, 3) for s in ("full", "quarter")}


def faces_of(conn):
    """(unique faces (sorted nodes), how many elements share each)."""
    f = np.sort(np.concatenate([np.delete(conn, k, axis=1) for k in range(4)]), axis=1)
    return np.unique(f, axis=0, return_counts=True)


def tri_area(coords, tri):
    x = coords[tri]
    return 0.5 * np.linalg.norm(np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]), axis=1)


def polygon_area(r, n):
    """The section is the regular 8n-gon inscribed in the circle (rim nodes at equal angles)."""
    k = 8 * n
    return 0.5 * k * r * r * math.sin(2 * math.pi / k)


def polygon_perimeter(r, n):
    k = 8 * n
    return 2 * k * r * math.sin(math.pi / k)


@pytest.mark.parametrize("sym", ["full", "quarter"])
@pytest.mark.parametrize("n", [1, 2, 3])
def test_volume_and_face_areas_are_the_polygon_prism(meshes, n, sym):
    m = meshes[n, sym]
    share = 4 if sym == "quarter" else 1
    r = D / 2
    assert m.vol.min() > 0
    assert m.vol.sum() * share == pytest.approx(polygon_area(r, n) * H, rel=1e-12)
    faces, count = faces_of(m.conn)
    bnd = faces[count == 1]
    assert count.max() == 2  # conforming: no face is shared by three elements
    inside = {k: np.isin(bnd, m.node_sets[k]).all(axis=1) for k in m.node_sets}
    a = tri_area(m.coords, bnd)
    assert a[inside["bottom"]].sum() * share == pytest.approx(polygon_area(r, n), rel=1e-12)
    assert a[inside["top"]].sum() * share == pytest.approx(polygon_area(r, n), rel=1e-12)
    side = inside["side"] & ~inside["bottom"] & ~inside["top"]
    assert a[side].sum() * share == pytest.approx(polygon_perimeter(r, n) * H, rel=1e-12)
    if sym == "quarter":
        for k in ("symmetry_x", "symmetry_z"):  # each plane is the rectangle r x H
            assert a[inside[k]].sum() == pytest.approx(r * H, rel=1e-12)
    # a closed surface: the outward area vectors of the boundary faces sum to zero
    x = m.coords[bnd]
    normal = np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0])
    centre = m.coords.mean(axis=0)
    normal *= np.sign(np.sum(normal * (x.mean(axis=1) - centre), axis=1))[:, None]
    if sym == "full":
        assert np.abs(normal.sum(axis=0)).max() <= 1e-12 * np.abs(normal).sum()


def test_volume_and_areas_converge_to_the_circle():
    """The inscribed polygon's errors fall as 1/n^2: by 4x per halving of the edges."""
    r = D / 2
    errs = []
    for n in (1, 2, 4, 8):
        errs.append([1 - polygon_area(r, n) / (math.pi * r * r), 1 - polygon_perimeter(r, n) / (2 * math.pi * r)])
    errs = np.array(errs)
    assert np.all(errs > 0)
    ratio = errs[:-1] / errs[1:]
    assert np.all((ratio > 3.9) & (ratio < 4.1))
    assert errs[-1, 0] < 2e-3  # n = 8: volume 0.16 % below pi r^2 h


def test_sets_are_exactly_the_faces(meshes):
    """Every boundary face lies on exactly one of the named faces (edges shared), and each
    node set is exactly the nodes of its faces; symmetry sets only on the quarter."""
    for (n, sym), m in meshes.items():
        c = m.coords
        faces, count = faces_of(m.conn)
        bnd = faces[count == 1]
        x = c[bnd]
        rad = np.hypot(x[..., 0], x[..., 2])
        geo = {"bottom": np.all(x[..., 1] == 0.0, axis=1), "top": np.all(np.abs(x[..., 1] - H) < 1e-15, axis=1),
               "side": np.all(np.abs(rad - D / 2) < 1e-15, axis=1) & (np.ptp(x[..., 1], axis=1) > 0)}
        if sym == "quarter":
            geo.update(symmetry_x=np.all(x[..., 0] == 0.0, axis=1), symmetry_z=np.all(x[..., 2] == 0.0, axis=1))
        assert set(m.node_sets) == set(geo)
        assert np.array_equal(sum(g.astype(int) for g in geo.values()), np.ones(len(bnd), int)), (n, sym)
        for k, g in geo.items():
            np.testing.assert_array_equal(m.node_sets[k], np.unique(bnd[g]), err_msg=f"{k} {n} {sym}")
        np.testing.assert_array_equal(m.cell_sets["body"], np.arange(m.n_elem))


@pytest.mark.parametrize("d,h,n,floor", [(D, H, 1, 0.3328), (D, H, 2, 0.3328), (D, H, 4, 0.3328),
                                         (0.03, 0.05, 3, 0.3328), (0.01, 0.001, 5, 0.3289), (0.01, 0.001, 2, 0.1758)])
def test_element_quality(d, h, n, floor):
    """Minimum scaled Jacobian (1 = regular; the cube's 6-tet split is 0.577): 0.3329 on the
    cylinder at every resolution; a disc 10 mm x 1 mm is 0.1759 at n = 2 (elements flat along
    the axis) and 0.3290 at n = 5."""
    m = cyl.cylinder(d, h, n, "quarter")
    sj = scaled_jacobian(m.coords, m.conn)
    assert floor <= sj.min() < floor + 0.0002
    assert m.quality().min() > 0.1


def test_full_is_the_quarter_mirrored(meshes):
    """The full mesh is mirror-symmetric in x = 0 and z = 0, and its part x, z >= 0 is the
    quarter model element for element."""
    def keys(coords, conn):
        return {tuple(sorted(map(tuple, np.round(coords[t] / D * 2**40)))) for t in conn}
    for n in (1, 2):
        full, quarter = meshes[n, "full"], meshes[n, "quarter"]
        k = keys(full.coords, full.conn)
        for axis in (0, 2):
            flipped = full.coords.copy()
            flipped[:, axis] *= -1
            assert keys(flipped, full.conn) == k
        centre = full.coords[full.conn].mean(axis=1)
        q = (centre[:, 0] > 0) & (centre[:, 2] > 0)
        assert keys(full.coords, full.conn[q]) == keys(quarter.coords, quarter.conn)
        assert full.n_elem == 4 * quarter.n_elem


def test_counts_sizes_and_refinement():
    for args in ((D, H, 3, "full"), (D, H, 3, "quarter"), (0.01, 0.001, 4, "full")):
        m = cyl.cylinder(*args)
        assert cyl.counts(*args) == (m.n_nodes, m.n_elem)
    assert cyl.counts(D, H, 2, "quarter")[1] == 54 * 2**3 and cyl.counts(D, H, 2, "full")[1] == 216 * 2**3
    assert cyl.layers(D / 2, H, 2) == 6 and cyl.layers(0.005, 0.001, 1) == 2
    assert cyl.size_to_resolution(0.01, 0.0025) == 2 and cyl.size_to_resolution(0.01, 0.0024) == 3
    assert cyl.size_to_resolution(0.01, 1.0) == 1
    assert cyl.finer(1) == 2 and cyl.finer(3) == 6 and cyl.finer(4, 1.5) == 6 and cyl.finer(2, 1.1) == 3
    with pytest.raises(ValueError, match="ratio must be > 1"):
        cyl.finer(2, 1.0)
    for bad in (0, 1.5, True):
        with pytest.raises(ValueError, match="resolution must be an integer >= 1"):
            cyl.cylinder(D, H, bad)
    with pytest.raises(ValueError, match="symmetry must be one of full, quarter"):
        cyl.cylinder(D, H, 1, "half")
