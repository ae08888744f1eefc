"""Exact farthest-point sampling (start index honoured) and its continuation."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from datagen.geometry.fps import farthest_point_sampling, fps_continue, fps_reference
from datagen.geometry.sampling import sample_surface


def _surface_points(n, seed):
    mesh = trimesh.creation.capsule(height=1.0, radius=0.3)
    return sample_surface(mesh.vertices, mesh.faces, n, np.random.default_rng(seed))[0]


def _cover_and_separation(points, idx):
    chosen = points[idx]
    cover = cKDTree(chosen).query(points)[0].max()
    sep = cKDTree(chosen).query(chosen, k=2)[0][:, 1].min()
    return cover, sep


@pytest.mark.parametrize("start", [0, 1, 4321, 16383])
def test_start_index_honoured_and_equal_to_reference(start):
    pts = _surface_points(16384, seed=1)
    idx = farthest_point_sampling(pts, 1024, start)
    assert idx.dtype == np.int64 and idx.shape == (1024,)
    assert idx[0] == start
    assert len(np.unique(idx)) == 1024
    # squared float32 distances: identical to the float32 greedy loop
    assert np.array_equal(idx, fps_reference(pts, 1024, start, dtype=np.float32))
    cover, sep = _cover_and_separation(pts, idx)
    assert cover <= sep * (1 + 1e-6)


def test_agrees_with_float64_definition_away_from_ties():
    pts = np.random.default_rng(2).random((4096, 3))
    idx = farthest_point_sampling(pts, 256, 77)
    ref = fps_reference(pts, 256, 77, dtype=np.float64)
    assert np.array_equal(idx, ref)


def test_exact_ties_go_to_the_lowest_index_as_the_reference():
    """A lattice (every distance repeats many times): the tree's maxima must break ties as np.argmax."""
    g = np.arange(12, dtype=np.float64)
    pts = np.stack(np.meshgrid(g, g, g[:6], indexing="ij"), axis=-1).reshape(-1, 3)  # 864 points
    pts = pts[np.random.default_rng(8).permutation(len(pts))]
    for start in (0, 17, 863):
        idx = farthest_point_sampling(pts, 300, start)
        assert np.array_equal(idx, fps_reference(pts, 300, start, dtype=np.float32))
    seeds = pts[:40] + 0.5
    idx, dist = fps_continue(pts, seeds, 200)
    d = np.linalg.norm(pts[:, None] - seeds[None], axis=2).min(1)
    for i in range(200):
        j = int(np.argmax(d))
        assert idx[i] == j and dist[i] == d[j]
        d = np.minimum(d, np.linalg.norm(pts - pts[j], axis=1))
        d[j] = -1.0


def test_small_clouds_and_errors():
    pts = np.random.default_rng(0).random((20, 3))
    idx = farthest_point_sampling(pts, 20, 5)
    assert idx[0] == 5 and sorted(idx) == list(range(20))
    with pytest.raises(ValueError, match="start_idx"):
        farthest_point_sampling(pts, 3, 20)
    with pytest.raises(ValueError, match="m must lie"):
        farthest_point_sampling(pts, 21, 0)
    with pytest.raises(ValueError, match="NaN"):
        farthest_point_sampling(np.full((5, 3), np.nan), 2, 0)


def test_continuation_is_farthest_from_seeds_and_previous():
    rng = np.random.default_rng(4)
    pts = _surface_points(3000, seed=5)
    seeds = _surface_points(200, seed=6) + rng.normal(size=(200, 3)) * 1e-3
    idx, dist = fps_continue(pts, seeds, 150)
    assert idx.dtype == np.int64 and dist.shape == (150,)
    assert len(np.unique(idx)) == 150
    assert np.all(np.diff(dist) <= 0)
    # brute force definition in float64
    d = np.linalg.norm(pts[:, None] - seeds[None], axis=2).min(1)
    for i in range(150):
        j = int(np.argmax(d))
        assert idx[i] == j and dist[i] == pytest.approx(d[j], rel=1e-12)
        d = np.minimum(d, np.linalg.norm(pts - pts[j], axis=1))


def test_continuation_on_identical_cloud_starts_tiny_and_exhausts_to_zero():
    pts = _surface_points(500, seed=7)
    idx, dist = fps_continue(pts, pts[:-3], 5)
    assert set(idx[:3]) == {497, 498, 499}
    assert np.all(dist[3:] == 0) and len(np.unique(idx)) == 5
    with pytest.raises(ValueError, match="seeds"):
        fps_continue(pts, np.zeros((0, 3)), 2)
