"""The simplified wrap input of dense meshes (``wrap.simplified_input``, pair_kernels/simplify.cpp)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh

from datagen.assets.procedural import generate_character
from datagen.geometry.correspond import MeshQuery
from datagen.geometry.sampling import sample_surface
from datagen.pair import PairParams, Skinner, make_source
from datagen.poses import identity_pose
from datagen.wrap import simplified_input


def _hausdorff(v, f, v2, f2, rng, n=50_000) -> float:
    """Two-sided distance of two meshes: every vertex of the first's faces to the second (exact),
    ``n`` area samples of the second to the first."""
    d1 = MeshQuery(v2, f2).closest(v[np.unique(f)])[3].max()
    d2 = MeshQuery(v, f).closest(sample_surface(v2, f2, n, rng)[0])[3].max()
    return float(max(d1, d2))


def _rigid(n: int) -> tuple[np.ndarray, np.ndarray]:
    return np.zeros((n, 1), np.int32), np.ones((n, 1))


def _closed_and_oriented(f: np.ndarray) -> bool:
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])  # directed edges
    fwd = {tuple(x) for x in e}
    return len(fwd) == len(e) and all((b, a) in fwd for a, b in e)


def test_a_subdivided_mesh_collapses_back_to_its_faces():
    base = trimesh.creation.icosphere(1)
    v, f = trimesh.remesh.subdivide(base.vertices, base.faces)
    v, f = trimesh.remesh.subdivide(v, f)  # 1280 faces, flat within each of the 80
    v, f = np.asarray(v), np.asarray(f, np.int64)
    kept, fs = simplified_input(v, f, *_rigid(len(v)))
    assert len(fs) == len(base.faces)
    assert np.array_equal(kept, np.unique(kept)) and kept.max() < len(v)
    assert _closed_and_oriented(fs)
    assert _hausdorff(v, f, v[kept], fs, np.random.default_rng(0)) < 1e-12


@pytest.mark.parametrize("error", [5.0, 20.0])
def test_the_error_bound_holds_on_a_curved_surface(error):
    s = trimesh.creation.icosphere(4)
    v, f = np.asarray(s.vertices), np.asarray(s.faces, np.int64)
    kept, fs = simplified_input(v, f, *_rigid(len(v)), offset=0.001, error=error)
    bound = error * 0.001 * np.linalg.norm(v.max(0) - v.min(0))
    assert len(fs) < len(f) // 2  # the bound allows most collapses on a unit sphere
    assert _closed_and_oriented(fs)
    assert _hausdorff(v, f, v[kept], fs, np.random.default_rng(1)) <= bound


def test_borders_stay_and_a_zero_bound_only_removes_flat_vertices():
    n = 9  # an n x n grid of vertices in the plane z = 0: a flat open sheet
    x, y = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    v = np.stack([x.ravel(), y.ravel(), np.zeros(n * n)], axis=1)
    i = (np.arange(n - 1)[:, None] * n + np.arange(n - 1)[None]).ravel()  # lower-left corners
    sheet = np.concatenate([np.stack([i, i + 1, i + n + 1], 1), np.stack([i, i + n + 1, i + n], 1)]).astype(np.int64)
    kept, fs = simplified_input(v, sheet, *_rigid(len(v)), error=1e3)
    edges = np.sort(np.concatenate([sheet[:, [0, 1]], sheet[:, [1, 2]], sheet[:, [2, 0]]]), axis=1)
    uniq, count = np.unique(edges, axis=0, return_counts=True)
    border = np.unique(uniq[count == 1])
    assert set(border) <= set(kept)  # every border vertex stays
    assert len(fs) < len(sheet)  # the flat interior collapses
    assert _hausdorff(v, sheet, v[kept], fs, np.random.default_rng(3)) < 1e-12  # flat: exact
    s = trimesh.creation.icosphere(3)
    kept0, fs0 = simplified_input(s.vertices, s.faces, *_rigid(len(s.vertices)), error=0.0)
    assert len(kept0) == len(s.vertices) and len(fs0) == len(s.faces)  # no two faces coplanar


def _two_bone_tube():
    """A tube along x, rigid to bone 0 for x < -0.2, to bone 1 for x > 0.2, blended between."""
    tube = trimesh.creation.cylinder(radius=0.1, height=2.0, sections=32)
    tube.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    tube = tube.subdivide().subdivide().subdivide()
    v, f = np.asarray(tube.vertices), np.asarray(tube.faces, np.int64)
    t = np.clip((v[:, 0] + 0.2) / 0.4, 0, 1)  # 0 .. 1 across the blend
    return v, f, np.tile([0, 1], (len(v), 1)).astype(np.int32), np.stack([1 - t, t], axis=1)


def test_blended_skin_stays_and_a_pose_keeps_the_bound():
    v, f, j, w = _two_bone_tube()
    kept, fs = simplified_input(v, f, j, w, offset=0.001, error=2.0)
    blend = np.flatnonzero((w[:, 1] > 0) & (w[:, 1] < 1))
    assert set(blend) <= set(kept)
    assert len(fs) < len(f) // 4
    # bone 1 turns 70 degrees about the tube's middle: linear blend skinning of both meshes
    rot = trimesh.transformations.rotation_matrix(np.radians(70), [0, 0, 1])[:3, :3]
    posed = w[:, :1] * v + w[:, 1:] * (v @ rot.T)  # (v, 3)
    diag = np.linalg.norm(v.max(0) - v.min(0))
    bound = 2.0 * 0.001 * diag
    assert _hausdorff(posed, f, posed[kept], fs, np.random.default_rng(2)) <= 1.01 * bound


def test_a_character_whose_faces_reach_the_threshold_is_wrapped_simplified():
    c = generate_character(0)
    skinner = Skinner(c, "lbs")
    assert skinner.wrap_input(len(c.faces) + 1, 0.001) is None and skinner.wrap_input(0, 0.001) is None
    kept, fs = skinner.wrap_input(len(c.faces), 0.001)
    assert kept.max() < len(c.vertices) and fs.max() < len(kept)
    pose = identity_pose(c.n_joints)
    params = PairParams(wrap_simplify_faces=len(c.faces))
    a = make_source(skinner, pose, params, np.random.default_rng(0))
    b = make_source(skinner, pose, params, np.random.default_rng(0))
    assert np.array_equal(a.points, b.points) and len(a.wrap_faces) > 0
    full = make_source(Skinner(c, "lbs"), pose, dataclasses.replace(params, wrap_simplify_faces=0),
                       np.random.default_rng(0))
    if len(fs) == len(c.faces):  # nothing to simplify (blended skin everywhere): the same wrap
        assert np.array_equal(a.wrap_vertices, full.wrap_vertices)
