"""Area sampling: points on the surface, unit outward normals, area-uniform face choice."""

from __future__ import annotations

import igl
import manifold3d as m3
import numpy as np
import pytest
import trimesh
from scipy import stats

from datagen.geometry.sampling import face_areas_normals, sample_surface


def _manifold_mesh(man) -> tuple[np.ndarray, np.ndarray]:
    mesh = man.to_mesh()
    return np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3], np.asarray(mesh.tri_verts, dtype=np.int64)


def _shapes():
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.7)
    blob = m3.Manifold.cube((1.0, 1.0, 1.0), True) + m3.Manifold.sphere(0.6, 40).translate((0.6, 0.2, 0.1))
    ring = m3.Manifold.cylinder(0.5, 1.0, 0.0, 48) - m3.Manifold.cylinder(0.6, 0.4, 0.0, 48).translate((0, 0, -0.05))
    return {
        "icosphere": (np.asarray(sphere.vertices), np.asarray(sphere.faces, dtype=np.int64)),
        "cube+sphere": _manifold_mesh(blob),
        "tube (non-convex)": _manifold_mesh(ring),
    }


@pytest.mark.parametrize("name", list(_shapes()))
def test_points_on_surface_and_normals_unit_outward(name):
    v, f = _shapes()[name]
    pts, nrm, fi, bary = sample_surface(v, f, 4000, np.random.default_rng(3))
    diag = np.linalg.norm(v.max(0) - v.min(0))
    sq, _, _ = igl.point_mesh_squared_distance(pts, v, f)
    assert np.sqrt(sq).max() <= 1e-9 * diag
    assert np.allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=1e-12)
    assert np.all(bary >= 0) and np.allclose(bary.sum(1), 1.0, atol=1e-12)
    assert np.allclose(np.einsum("nc,ncd->nd", bary, v[f[fi]]), pts, atol=1e-12 * diag)
    # outward: a small step along the normal leaves the solid, a step against it enters
    eps = 1e-4 * diag
    w_out = igl.winding_number(v, f, pts + eps * nrm)
    w_in = igl.winding_number(v, f, pts - eps * nrm)
    assert np.mean(np.abs(w_out) < 0.5) > 0.995, name
    assert np.mean(np.abs(w_in - 1.0) < 0.5) > 0.995, name


def test_area_uniform_chi_square_on_unequal_triangles():
    # a fan whose triangle areas span four orders of magnitude
    rng = np.random.default_rng(0)
    k = 60
    widths = np.geomspace(1e-4, 1.0, k)
    rng.shuffle(widths)
    x = np.concatenate([[0.0], np.cumsum(widths)])
    v = np.concatenate([np.stack([x, np.zeros_like(x), np.zeros_like(x)], 1), [[0.0, 1.0, 0.0]]])
    apex = len(v) - 1
    f = np.stack([np.arange(k), np.arange(1, k + 1), np.full(k, apex)], 1)
    areas, _ = face_areas_normals(v, f)
    n = 200_000
    _, _, fi, _ = sample_surface(v, f, n, np.random.default_rng(1))
    counts = np.bincount(fi, minlength=k)
    expected = n * areas / areas.sum()
    big = expected >= 5  # chi-square needs expected counts >= 5: pool the rest
    obs = np.r_[counts[big], counts[~big].sum()]
    exp = np.r_[expected[big], expected[~big].sum()]
    assert stats.chisquare(obs, exp).pvalue > 1e-3


def test_float64_cumulative_areas_keep_tiny_faces():
    # one unit face followed by 50k faces of area 1e-9: a float32 running sum stops growing
    # after the big face (1 + 1e-9 == 1 in float32), so the tiny faces would get no samples.
    m = 50_000
    big = np.array([[0, 0, 0], [2, 0, 0], [0, 1, 0]], dtype=np.float64)
    base = np.arange(m, dtype=np.float64)[:, None] * np.array([0.0, 0.0, 1.0]) + 5.0
    tiny = np.stack([base, base + [2e-4, 0, 0], base + [0, 1e-5, 0]], 1).reshape(-1, 3)
    v = np.concatenate([big, tiny])
    f = np.arange(len(v)).reshape(-1, 3)
    areas, _ = face_areas_normals(v, f)
    n = 1_000_000
    _, _, fi, _ = sample_surface(v, f, n, np.random.default_rng(7))
    expected = n * areas[1:].sum() / areas.sum()  # ~50
    got = np.count_nonzero(fi > 0)
    assert abs(got - expected) < 5 * np.sqrt(expected), (got, expected)


def test_zero_area_faces_never_chosen_and_same_seed_same_bytes():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 2, 2]], dtype=np.float64)
    f = np.array([[0, 1, 3], [0, 0, 1], [0, 1, 2], [3, 3, 3]])  # faces 1 and 3 have no area
    a = sample_surface(v, f, 5000, np.random.default_rng(11))
    b = sample_surface(v, f, 5000, np.random.default_rng(11))
    assert set(np.unique(a[2])) == {0, 2}
    for x, y in zip(a, b):
        assert x.tobytes() == y.tobytes()
    assert a[0].dtype == np.float64 and a[2].dtype == np.int64


def test_errors_name_the_problem():
    v = np.zeros((3, 3))
    f = np.array([[0, 1, 2]])
    with pytest.raises(ValueError, match="no area"):
        sample_surface(v, f, 10, np.random.default_rng(0))
    with pytest.raises(ValueError, match="n must be >= 0"):
        sample_surface(np.eye(3), f, -1, np.random.default_rng(0))
    with pytest.raises(ValueError, match="Generator"):
        sample_surface(np.eye(3), f, 1, 0)
