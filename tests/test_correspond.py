"""Exact closest points, barycentric transfer and skin-weight blending."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from datagen.geometry.correspond import (
    MeshQuery,
    barycentric,
    blend_skin,
    closest_points,
    dominant_joint,
    interpolate,
)
from datagen.geometry.sampling import sample_surface
from tests.conftest import realdata_file


def _closest_on_triangle(p, a, b, c):
    """Ericson, Real-Time Collision Detection 5.1.5: scalar reference, independent of libigl."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = ab @ ap, ac @ ap
    if d1 <= 0 and d2 <= 0:
        return a
    bp = p - b
    d3, d4 = ab @ bp, ac @ bp
    if d3 >= 0 and d4 <= d3:
        return b
    vc = d1 * d4 - d3 * d2
    if vc <= 0 and d1 >= 0 and d3 <= 0:
        return a + d1 / (d1 - d3) * ab
    cp = p - c
    d5, d6 = ab @ cp, ac @ cp
    if d6 >= 0 and d5 <= d6:
        return c
    vb = d5 * d2 - d1 * d6
    if vb <= 0 and d2 >= 0 and d6 <= 0:
        return a + d2 / (d2 - d6) * ac
    va = d3 * d6 - d5 * d4
    if va <= 0 and (d4 - d3) >= 0 and (d5 - d6) >= 0:
        return b + (d4 - d3) / ((d4 - d3) + (d5 - d6)) * (c - b)
    denom = 1.0 / (va + vb + vc)
    return a + ab * (vb * denom) + ac * (vc * denom)


def _random_mesh(rng, n_faces, scale):
    v = rng.normal(size=(n_faces * 3 // 2 + 3, 3)) * scale
    f = np.stack([rng.choice(len(v), 3, replace=False) for _ in range(n_faces)])
    return v, f


@pytest.mark.parametrize("seed,scale", [(0, 1.0), (1, 0.01), (2, 1e-3)])
def test_closest_points_exact_vs_brute_force(seed, scale):
    rng = np.random.default_rng(seed)
    v, f = _random_mesh(rng, 40, scale)
    q = rng.normal(size=(150, 3)) * scale * 1.5
    pts, fi, bary, dist = closest_points(v, f, q)
    tri = v[f]
    brute = np.array([[np.linalg.norm(qi - _closest_on_triangle(qi, *t)) for t in tri] for qi in q])  # (q, f)
    best = brute.min(axis=1)
    tol = 1e-12 * scale
    assert np.allclose(dist, best, atol=tol, rtol=1e-12)
    assert np.allclose(brute[np.arange(len(q)), fi], best, atol=tol, rtol=1e-12)  # an optimal face
    assert np.allclose(np.linalg.norm(q - pts, axis=1), dist, atol=tol)
    assert np.all(bary >= 0) and np.allclose(bary.sum(1), 1.0, atol=1e-12)
    assert np.allclose(np.einsum("qc,qcd->qd", bary, tri[fi]), pts, atol=tol)


def test_mesh_query_reuse_matches_one_shot():
    mesh = trimesh.creation.icosphere(subdivisions=2)
    rng = np.random.default_rng(5)
    mq = MeshQuery(mesh.vertices, mesh.faces)
    for _ in range(2):
        q = rng.normal(size=(300, 3))
        a, b = mq.closest(q), closest_points(mesh.vertices, mesh.faces, q)
        for x, y in zip(a, b):
            assert np.array_equal(x, y)
    empty = mq.closest(np.zeros((0, 3)))
    assert empty[0].shape == (0, 3) and empty[1].shape == (0,)


def test_barycentric_degenerate_triangles_are_finite_and_reproduce():
    a = np.array([[0.0, 0, 0], [1.0, 1, 1], [0, 0, 0]])
    b = np.array([[1.0, 0, 0], [1.0, 1, 1], [2, 0, 0]])
    c = np.array([[2.0, 0, 0], [1.0, 1, 1], [2, 0, 0]])  # collinear, a point, a repeated corner
    p = np.array([[1.5, 0, 0], [1.0, 1, 1], [0.5, 0, 0]])
    bary = barycentric(p, a, b, c)
    assert np.all(np.isfinite(bary)) and np.allclose(bary.sum(1), 1)
    rec = bary[:, :1] * a + bary[:, 1:2] * b + bary[:, 2:] * c
    assert np.allclose(rec, p, atol=1e-12)


def test_interpolate_positions_reproduces_points():
    mesh = trimesh.creation.icosphere(subdivisions=2)
    pts, _, fi, bary = sample_surface(mesh.vertices, mesh.faces, 500, np.random.default_rng(0))
    assert np.allclose(interpolate(mesh.vertices, mesh.faces, fi, bary), pts, atol=1e-14)
    vals = np.random.default_rng(1).random((len(mesh.vertices), 2, 3))
    out = interpolate(vals, mesh.faces, fi, bary)
    assert out.shape == (500, 2, 3)
    assert np.allclose(out[7], sum(bary[7, c] * vals[mesh.faces[fi[7], c]] for c in range(3)))


def _random_skin(rng, nv, k, n):
    j = rng.integers(0, k, (nv, n))
    w = rng.random((nv, n))
    w[:, -1] = 0.0  # an unused slot
    return j, w / w.sum(1, keepdims=True)


def test_blend_skin_dense_top_and_dominant_agree():
    rng = np.random.default_rng(4)
    mesh = trimesh.creation.icosphere(subdivisions=2)
    k = 9
    j, w = _random_skin(rng, len(mesh.vertices), k, 4)
    _, _, fi, bary = sample_surface(mesh.vertices, mesh.faces, 2000, rng)
    dense = blend_skin(j, w, mesh.faces, fi, bary, k)
    # reference: dense per-vertex weights, interpolated
    vdense = np.zeros((len(mesh.vertices), k))
    np.add.at(vdense, (np.arange(len(j))[:, None], j), w)
    ref = interpolate(vdense, mesh.faces, fi, bary)
    assert dense.dtype == np.float32 and dense.shape == (2000, k)
    assert np.allclose(dense, ref, atol=1e-6)
    assert np.allclose(dense.sum(1), 1.0, atol=1e-6)
    tj, tw = blend_skin(j, w, mesh.faces, fi, bary, k, top=3)
    assert np.all(np.diff(tw, axis=1) <= 0)
    assert np.allclose(np.take_along_axis(ref, tj.astype(int), 1), tw, atol=1e-6)
    dom = dominant_joint(j, w, mesh.faces, fi, bary, k)
    assert dom.dtype == np.int32
    assert np.array_equal(dom, np.argmax(ref, axis=1))
    assert np.array_equal(dom, tj[:, 0])


def test_dominant_joint_tie_goes_to_lowest_index():
    faces = np.array([[0, 1, 2]])
    j = np.array([[5, 2], [5, 2], [2, 5]])
    w = np.full((3, 2), 0.5)
    bary = np.array([[0.2, 0.3, 0.5], [1.0, 0.0, 0.0]])
    assert list(dominant_joint(j, w, faces, np.zeros(2, int), bary, 6)) == [2, 2]
    tj, tw = blend_skin(j, w, faces, np.zeros(2, int), bary, 6, top=3)
    assert list(tj[0]) == [2, 5, 0] and tw[0, 2] == 0  # padded with joint 0, weight 0


def test_skin_errors():
    faces = np.array([[0, 1, 2]])
    with pytest.raises(ValueError, match="n_joints"):
        dominant_joint(np.full((3, 1), 7), np.ones((3, 1)), faces, np.zeros(1, int), np.ones((1, 3)) / 3, 4)


def test_xbot_closest_points_never_worse_than_the_sample():
    path = realdata_file("Xbot.glb")
    mesh = trimesh.load(path, force="mesh")
    rng = np.random.default_rng(0)
    on, _, _, _ = sample_surface(mesh.vertices, mesh.faces, 4000, rng)
    q = on + rng.normal(size=on.shape) * 2e-4  # Xbot loads 1.8 cm tall
    pts, fi, bary, dist = closest_points(mesh.vertices, mesh.faces, q)
    diag = np.linalg.norm(mesh.extents)
    assert np.all(dist <= np.linalg.norm(q - on, axis=1) + 1e-12 * diag)  # the sample is a candidate
    tri = np.asarray(mesh.vertices)[np.asarray(mesh.faces)[fi]]
    assert np.allclose(np.einsum("qc,qcd->qd", bary, tri), pts, atol=1e-9 * diag)
