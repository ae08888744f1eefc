"""The compiled kernels of pair synthesis (pair_kernels/) against their definitions."""

from __future__ import annotations

import igl
import numpy as np
import pytest
import trimesh

from datagen import _pair_kernels as K
from datagen.geometry import outer
from datagen.geometry.correspond import MeshQuery
from datagen.geometry.sampling import area_cdf, sample_surface
from datagen.geometry.transforms import kabsch


def _closed_parts(seed: int) -> trimesh.Trimesh:
    """Overlapping closed parts: boxes (faces parallel to the axes: edges along every ray axis)
    and spheres, randomly rotated and placed."""
    rng = np.random.default_rng(seed)
    parts = []
    for i in range(6):
        m = trimesh.creation.box(rng.uniform(0.3, 1.0, 3)) if i % 2 else trimesh.creation.icosphere(2, rng.uniform(0.2, 0.6))
        if i > 1:
            m.apply_transform(trimesh.transformations.random_rotation_matrix(rng.random(3)))
        m.apply_translation(rng.uniform(-0.5, 0.5, 3))
        parts.append(m)
    return trimesh.util.concatenate(parts)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_crossings_are_the_exact_winding_number(seed):
    m = _closed_parts(seed)
    v, f = np.asarray(m.vertices), np.asarray(m.faces, np.int64)
    rng = np.random.default_rng(seed + 10)
    q = rng.uniform(v.min(0) - 0.1, v.max(0) + 0.1, (3000, 3))
    # queries whose ray runs exactly through vertices and along edges (ties for every axis)
    ties = v[rng.choice(len(v), 600)] + rng.choice([-1, 1], (600, 1)) * np.eye(3)[rng.integers(0, 3, 600)] * 0.05
    q = np.concatenate([q, ties])
    q = q[np.sqrt(igl.point_mesh_squared_distance(q, v, f)[0]) > 1e-9]  # off the surface (a box's own edges)
    w = K.CrossingGrid(v, f).winding(q)
    exact = igl.winding_number(v, f, q)
    assert np.array_equal(w, np.rint(exact).astype(np.int32))
    assert np.abs(exact - np.rint(exact)).max() < 1e-6  # closed parts: integers off the surface


def test_crossings_of_an_empty_mesh_and_far_queries_are_zero():
    g = K.CrossingGrid(np.zeros((0, 3)), np.zeros((0, 3), np.int64))
    assert not g.winding(np.ones((4, 3))).any()
    box = trimesh.creation.box()
    g = K.CrossingGrid(np.asarray(box.vertices), np.asarray(box.faces, np.int64))
    assert list(g.winding(np.array([[9.0, 0, 0], [0, 0, 0], [0, 9.0, 0]]))) == [0, 1, 0]


def test_a_rebuilt_grid_answers_as_a_new_one():
    """``build`` reuses the grid's buffers: after a larger mesh, an empty one and a smaller one,
    each answer equals that of a grid made for the mesh alone."""
    meshes = [_closed_parts(3), _closed_parts(4), trimesh.creation.box()]
    meshes[1] = trimesh.util.concatenate([meshes[1], _closed_parts(5)])  # more faces than the first
    g = K.CrossingGrid(np.zeros((0, 3)), np.zeros((0, 3), np.int64))
    rng = np.random.default_rng(7)
    for m in [meshes[1], meshes[0], None, meshes[2], meshes[1]]:
        if m is None:
            g.build(np.zeros((0, 3)), np.zeros((0, 3), np.int64))
            assert not g.winding(np.ones((4, 3))).any()
            continue
        v, f = np.asarray(m.vertices), np.asarray(m.faces, np.int64)
        g.build(v, f)
        q = rng.uniform(v.min(0) - 0.1, v.max(0) + 0.1, (2000, 3))
        assert np.array_equal(g.winding(q), K.CrossingGrid(v, f).winding(q))
        assert (g.cells, g.entries, g.axis) == (K.CrossingGrid(v, f).cells, K.CrossingGrid(v, f).entries,
                                                K.CrossingGrid(v, f).axis)
        coarse = K.CrossingGrid(np.zeros((0, 3)), np.zeros((0, 3), np.int64))
        coarse.build(v, f, queries=2)  # told of few queries: a few cells, the same answers
        assert coarse.cells <= 8 and (coarse.cells < g.cells or g.cells <= 8)
        assert np.array_equal(coarse.winding(q), g.winding(q))


def test_closed_parts_of_no_faces_and_outer_test_without_faces():
    parts = outer.ClosedParts(np.zeros((0, 3)), np.zeros((0, 3), np.int64))
    assert len(parts.closed) == len(parts.open) == 0
    assert outer.OuterTest(np.zeros((3, 3)), np.zeros((0, 3), np.int64), eps=0.1)(np.ones((2, 3)), np.ones((2, 3))).all()


def test_closed_parts_weld_seams_and_open_what_is_open():
    box = trimesh.creation.box()
    v, f = np.asarray(box.vertices), np.asarray(box.faces)
    # split the box's vertices along a seam: the first two faces get their own copies
    dup = np.unique(f[:2])
    v2 = np.concatenate([v, v[dup]])
    f2 = f.copy()
    f2[:2] = len(v) + np.searchsorted(dup, f[:2])
    sheet = trimesh.creation.box()
    sheet.apply_translation([3.0, 0, 0])
    sheet.update_faces(np.arange(len(sheet.faces)) > 1)  # two faces removed: open
    m_v = np.concatenate([v2, sheet.vertices])
    m_f = np.concatenate([f2, sheet.faces + len(v2)])
    parts = outer.ClosedParts(m_v, m_f)
    assert list(parts.closed) == list(range(12)) and list(parts.open) == list(range(12, 22))
    closed, open_ = parts.split(m_v)
    assert len(closed) == 12 and len(open_) == 10
    moved = m_v.copy()
    moved[len(v):len(v2)] += 1e-3  # the seam skinned apart: the box is open in this pose
    closed, open_ = parts.split(moved)
    assert len(closed) == 0 and len(open_) == 22
    # the outer test matches libigl's on both (inside the box, near the open sheet)
    q = np.random.default_rng(0).uniform(-1, 4, (2000, 3))
    n = np.zeros_like(q)
    for verts in (m_v, moved):
        ours = outer.OuterTest(verts, m_f, eps=0.0, parts=parts)(q, n)
        ref = outer.outer_mask(verts, m_f, q, n, eps=0.0, exact=True)
        assert (ours != ref).mean() < 0.005  # the open sheet: libigl's fast approximation near its surface


def test_closest_points_lowest_face_on_ties_and_refit_equals_build():
    fan = trimesh.creation.icosphere(1)
    v, f = np.asarray(fan.vertices), np.asarray(fan.faces, np.int64)
    q = v * 1.5  # above every vertex: equally close to each face around it
    query = MeshQuery(v, f)
    _, face, _, dist = query.closest(q)
    for i in range(len(q)):
        around = np.flatnonzero((f == i).any(axis=1))
        assert face[i] == around.min(), i
    assert np.allclose(dist, 0.5)
    rng = np.random.default_rng(1)
    posed = v * rng.uniform(0.8, 1.2, 3) + rng.normal(size=v.shape) * 0.01
    queries = rng.normal(size=(500, 3))
    a = MeshQuery(v, f).refit(posed).closest(queries)
    b = MeshQuery(posed, f).closest(queries)
    for x, y in zip(a, b):
        assert np.array_equal(x, y)


def _posed_sphere(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """An icosphere (5120 faces) and the same faces in a smooth random "pose": (bind (v, 3),
    faces (f, 3) int64, posed (v, 3))."""
    m = trimesh.creation.icosphere(4)
    v, f = np.asarray(m.vertices), np.asarray(m.faces, np.int64)
    rng = np.random.default_rng(seed)
    posed = v * rng.uniform(0.5, 1.5, 3) + 0.3 * np.sin(3 * v[:, [1, 2, 0]]) + rng.normal(size=v.shape) * 1e-3
    return v, f, posed


def _chain(n_faces: int) -> dict[str, np.ndarray]:
    """A valid but degenerate structure: each inner node's left child a one-face leaf (depth
    n_faces - 1), faces in reverse order."""
    nodes = np.zeros((2 * n_faces - 1, 2), np.int32)
    inner = np.arange(n_faces - 1)
    nodes[2 * inner] = np.c_[2 * inner + 2, np.zeros_like(inner)]  # right child, count 0
    nodes[2 * inner + 1] = np.c_[inner, np.ones_like(inner)]  # a leaf: its slot, one face
    nodes[-1] = (n_faces - 1, 1)
    return {"order": np.arange(n_faces, dtype=np.int32)[::-1].copy(), "nodes": nodes}


@pytest.mark.parametrize("seed", [0, 1])
def test_a_tree_from_its_structure_answers_as_the_built_one(seed):
    """The structure exported at the bind pose, imported at a pose: the answers of the built tree
    refitted to the pose and of a tree built at the pose, bit for bit (and the same structure)."""
    v, f, posed = _posed_sphere(seed)
    built = MeshQuery(v, f)
    structure = built.structure()
    assert structure["order"].dtype == structure["nodes"].dtype == np.int32
    assert np.array_equal(np.sort(structure["order"]), np.arange(len(f)))
    imported = MeshQuery(posed, f, structure)
    for name, a in imported.structure().items():
        assert np.array_equal(a, structure[name]), name
    rng = np.random.default_rng(seed + 5)
    queries = np.concatenate([rng.normal(size=(4000, 3)) * 1.5, posed[rng.choice(len(v), 500)]])  # on vertices: ties
    want = MeshQuery(posed, f).closest(queries)
    for got in (imported.closest(queries), built.refit(posed).closest(queries),
                MeshQuery(v, f, structure).refit(posed).closest(queries)):
        for a, b in zip(got, want):
            assert a.dtype == b.dtype and np.array_equal(a, b)


def test_any_valid_structure_gives_the_exact_answers():
    m = trimesh.creation.icosphere(1)  # 80 faces: a chain of depth 79, the deepest a structure may be
    v, f = np.asarray(m.vertices), np.asarray(m.faces, np.int64)
    queries = np.random.default_rng(3).normal(size=(500, 3))
    for a, b in zip(MeshQuery(v, f, _chain(len(f))).closest(queries), MeshQuery(v, f).closest(queries)):
        assert np.array_equal(a, b)


def _broken(structure: dict[str, np.ndarray], what: str) -> dict[str, np.ndarray]:
    """``structure`` (of a tree of more than one node) damaged as ``what`` says."""
    order, nodes = structure["order"].copy(), structure["nodes"].copy()
    inner = np.flatnonzero(nodes[:, 1] == 0)
    leaf = np.flatnonzero(nodes[:, 1] > 0)
    if what == "duplicate face":
        order[1] = order[0]
    elif what == "face out of range":
        order[0] = len(order)
    elif what == "short order":
        order = order[:-1]
    elif what == "right child out of range":
        nodes[inner[-1], 0] = len(nodes)
    elif what == "right child is the left one":
        nodes[inner[0], 0] = inner[0] + 1
    elif what == "right child a node further":
        nodes[inner[0], 0] += 1
    elif what == "leaf out of slot order":
        nodes[leaf[1], 0] += 1
    elif what == "big leaf":
        nodes[leaf[-1], 1] = 5
    elif what == "negative count":
        nodes[inner[0], 1] = -1
    elif what == "missing node":
        nodes = nodes[:-1]
    elif what == "extra node":
        nodes = np.r_[nodes, [[0, 1]]].astype(np.int32)
    elif what == "no nodes":
        nodes = nodes[:0]
    return {"order": order, "nodes": nodes}


@pytest.mark.parametrize("what", ["duplicate face", "face out of range", "short order", "right child out of range",
                                  "right child is the left one", "right child a node further",
                                  "leaf out of slot order", "big leaf", "negative count", "missing node",
                                  "extra node", "no nodes", "too deep"])
def test_a_structure_that_is_not_a_tree_of_the_faces_is_refused(what):
    m = trimesh.creation.icosphere(2)
    v, f = np.asarray(m.vertices), np.asarray(m.faces, np.int64)
    if what == "too deep":  # a chain over 81 faces: depth 80, deeper than any build (and its traversal stack)
        f = f[:81]
        structure = _chain(len(f))
    else:
        structure = _broken(MeshQuery(v, f).structure(), what)
    with pytest.raises(ValueError):
        MeshQuery(v, f, structure)


def test_draws_are_the_inverse_cdf_of_the_numpy_formulation():
    m = trimesh.creation.icosphere(3)
    v, f = np.asarray(m.vertices) * np.random.default_rng(2).uniform(0.2, 2.0, 3), np.asarray(m.faces)
    face = sample_surface(v, f, 20000, np.random.default_rng(5))[2]
    _, _, cum = area_cdf(v, f)
    area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    assert np.array_equal(cum, np.cumsum(area))
    r = np.random.default_rng(5).random(20000)
    assert np.array_equal(face, np.minimum(np.searchsorted(cum, r * cum[-1], side="right"), len(f) - 1))


def test_triangle_rotations_are_the_kabsch_rotations():
    rng = np.random.default_rng(3)
    src = rng.normal(size=(400, 3, 3))
    rot = np.stack([trimesh.transformations.random_rotation_matrix(rng.random(3))[:3, :3] for _ in range(400)])
    tgt = np.einsum("mij,mkj->mki", rot, src) + rng.normal(size=(400, 1, 3)) + rng.normal(size=src.shape) * 0.05
    src[:5, 2] = src[:5, 0] + 1e-9 * rng.normal(size=(5, 3))  # nearly degenerate

    def frame(tri):
        c = tri - tri.mean(axis=1, keepdims=True)
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        length = np.linalg.norm(n, axis=1, keepdims=True)
        return np.concatenate([c, (n / np.where(length == 0, 1, length) * np.sqrt(length))[:, None]], axis=1)

    ours = K.triangle_rotations(src, tgt)
    ref = kabsch(frame(src), frame(tgt))
    assert np.allclose(np.einsum("mij,mkj->mik", ours, ours), np.eye(3), atol=1e-12)
    assert np.abs(ours - ref)[5:].max() < 1e-9


def test_transforms_and_bounds_are_affine_maps():
    rng = np.random.default_rng(4)
    m, p, idx = rng.normal(size=(5, 4, 4)), rng.normal(size=(100, 3)), rng.integers(0, 5, 100)
    ref = np.einsum("nij,nj->ni", m[idx, :3, :3], p) + m[idx, :3, 3]
    assert np.abs(K.transform(m, p, idx) - ref).max() < 1e-14
    assert K.transform(m[:1], p, float32=True).dtype == np.float32
    lo, hi = K.transformed_bounds(m[0], p)
    one = p @ m[0, :3, :3].T + m[0, :3, 3]
    assert np.abs(lo - one.min(0)).max() < 1e-14 and np.abs(hi - one.max(0)).max() < 1e-14
    with pytest.raises(ValueError, match="idx"):
        K.transform(m, p, np.full(100, 7))


def test_float32_transform_is_the_widened_one():
    """transform_f32 (the reader's target_proj) gives the bits of transform on the widened inputs,
    and carry_projections takes it for the stored dtypes."""
    from datagen.geometry.cylinders import carry_projections

    rng = np.random.default_rng(5)
    m = rng.normal(size=(67, 4, 4)).astype(np.float32)
    p, b = rng.normal(size=(4096, 3)).astype(np.float32), rng.integers(0, 67, 4096).astype(np.int32)
    wide = K.transform(m.astype(np.float64), p.astype(np.float64), b.astype(np.int64), float32=True)
    np.testing.assert_array_equal(K.transform_f32(m.astype(np.float64), p, b), wide)
    np.testing.assert_array_equal(carry_projections(p, m, b), wide)
    np.testing.assert_array_equal(carry_projections(p.astype(np.float16), m, b),
                                  K.transform(m.astype(np.float64), p.astype(np.float16).astype(np.float64),
                                              b.astype(np.int64), float32=True))
    with pytest.raises(ValueError, match="idx"):
        K.transform_f32(m.astype(np.float64), p, np.full(4096, 67, np.int32))
