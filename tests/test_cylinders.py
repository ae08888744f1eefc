"""Bones, cylinder projections and bone-wise rigid motion."""

from __future__ import annotations

import numpy as np
import pytest

from datagen.geometry.cylinders import (
    LONE_ROOT_FRACTION,
    bone_radius,
    bone_rigid,
    bone_tails,
    bones,
    cylinder_axes,
    project_to_cylinders,
    transform_bones,
)
from datagen.geometry.transforms import apply, axis_angle_to_quat, quat_to_matrix, trs_to_matrix

#        0 root
#       /  \
#      1    4         joint 1 has 2 descendants, joint 4 has 3: 0's tail is 4's head
#      |    |
#      2    5
#      |    | \
#      3    6  7
PARENTS = np.array([-1, 0, 1, 2, 0, 4, 5, 5])
OFFSETS = np.array([[0, 1, 0], [0.2, 0, 0], [0, -0.5, 0], [0, -0.4, 0.1], [0, 0.3, 0],
                    [0, 0.4, 0], [0.1, 0.2, 0], [-0.1, 0.2, 0]], dtype=np.float64)


def _fk(quats, root_t=(0.0, 0.0, 0.0), base_scale=1.0):
    """World transforms of the test skeleton: base (uniform scale, as Xbot's 0.01 armature)."""
    base = np.diag([base_scale, base_scale, base_scale, 1.0])
    g = np.zeros((len(PARENTS), 4, 4))
    for j, p in enumerate(PARENTS):
        t = OFFSETS[j] + (np.asarray(root_t) if p < 0 else 0.0)
        local = trs_to_matrix(t, quats[j], np.ones(3))
        g[j] = (base if p < 0 else g[p]) @ local
    return g


def _random_quats(rng, k):
    return axis_angle_to_quat(rng.normal(size=(k, 3)), rng.uniform(-2, 2, k))


def test_tail_rule():
    heads = _fk(np.tile([1.0, 0, 0, 0], (8, 1)))[:, :3, 3]
    tails = bone_tails(heads, PARENTS)
    assert np.allclose(tails[0], heads[4])  # child with most descendants
    assert np.allclose(tails[5], heads[6])  # tie 6 vs 7 (no descendants): lowest index
    assert np.allclose(tails[2], heads[3])
    assert np.allclose(tails[3], heads[3] + 0.5 * (heads[3] - heads[2]))  # leaf: half parent bone
    assert np.allclose(tails[7], heads[7] + 0.5 * (tails[5] - heads[5]))
    lone = bone_tails(np.array([[1.0, 2, 3], [1.0, 2, 3], [4.0, 6, 3]]), np.array([-1, -1, 0]))
    diag = 5.0
    assert np.allclose(lone[1], [1.0, 2 + LONE_ROOT_FRACTION * diag, 3])
    with pytest.raises(ValueError, match="topologically"):
        bone_tails(heads, np.array([-1, 2, 0, 2, 0, 4, 5, 5]))


@pytest.mark.parametrize("scale", [1.0, 0.01])
def test_bone_rigid_is_rigid_and_maps_heads_and_tails(scale):
    rng = np.random.default_rng(int(scale * 100))
    rest = _fk(np.tile([1.0, 0, 0, 0], (8, 1)), base_scale=scale)
    src = _fk(_random_quats(rng, 8), root_t=(0.3, -0.2, 0.5), base_scale=scale)
    tgt = _fk(_random_quats(rng, 8), root_t=(-1.0, 0.4, 0.0), base_scale=scale)
    m = bone_rigid(src, tgt)
    rot = m[:, :3, :3]
    assert np.allclose(rot @ np.swapaxes(rot, 1, 2), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(rot), 1.0)
    assert np.allclose(m[:, 3], [0, 0, 0, 1])
    bs, bt = bones(src, PARENTS, rest_globals=rest), bones(tgt, PARENTS, rest_globals=rest)
    mapped = transform_bones(m, bs)
    size = np.abs(bt).max()
    assert np.allclose(mapped, bt, atol=1e-12 * size)  # heads and tails, leaves included
    # with uniform scale in both poses target @ inv(source) is itself rigid and equal to M
    assert np.allclose(m, tgt @ np.linalg.inv(src), atol=1e-10)


def test_bone_rigid_drops_scale_difference_keeps_heads():
    rng = np.random.default_rng(9)
    src = _fk(_random_quats(rng, 8), base_scale=1.0)
    tgt = _fk(_random_quats(rng, 8), base_scale=2.0)
    m = bone_rigid(src, tgt)
    assert np.allclose(m[:, :3, :3] @ np.swapaxes(m[:, :3, :3], 1, 2), np.eye(3), atol=1e-12)
    assert np.allclose(apply(m, src[:, :3, 3]), tgt[:, :3, 3], atol=1e-12)


def test_projection_lies_on_lateral_surface():
    rng = np.random.default_rng(1)
    g = _fk(_random_quats(rng, 8), base_scale=0.01)
    b = bones(g, PARENTS)
    rad = bone_radius(b)
    assert np.allclose(rad, 0.25 * np.linalg.norm(b[:, 3:] - b[:, :3], axis=1))
    pts = rng.normal(size=(4000, 3)) * 0.01
    idx = rng.integers(0, 8, 4000)
    proj = project_to_cylinders(pts, b, rad, idx, g[:, :3, :3])
    head, vec = b[idx, :3], b[idx, 3:] - b[idx, :3]
    length2 = np.einsum("ij,ij->i", vec, vec)
    t = np.einsum("ij,ij->i", proj - head, vec) / length2
    radial = proj - head - t[:, None] * vec
    assert np.all((t >= -1e-12) & (t <= 1 + 1e-12))
    assert np.allclose(np.linalg.norm(radial, axis=1), rad[idx], rtol=1e-9, atol=1e-15)
    # radial direction kept
    t0 = np.einsum("ij,ij->i", pts - head, vec) / length2
    r0 = pts - head - t0[:, None] * vec
    cos = np.einsum("ij,ij->i", r0, radial) / (np.linalg.norm(r0, axis=1) * np.linalg.norm(radial, axis=1))
    assert np.allclose(cos, 1.0)
    # a point on the surface already stays put
    assert np.allclose(project_to_cylinders(proj, b, rad, idx, g[:, :3, :3]), proj, atol=1e-15)


def test_on_axis_and_zero_length_bones():
    b = np.array([[0, 0, 0, 0, 2, 0], [1, 1, 1, 1, 1, 1]], dtype=np.float64)  # second: zero length
    frames = np.stack([np.eye(3), np.diag([1.0, 1.0, 1.0]) * 0.01])  # scaled frame is fine
    rad = np.array([0.5, 0.3])
    axis, perp, zero = cylinder_axes(b, frames)
    assert list(zero) == [False, True]
    assert np.allclose(axis[0], [0, 1, 0]) and np.allclose(perp[0], [1, 0, 0])  # X: least aligned
    pts = np.array([[0, 1, 0], [0, 5, 0], [1, 1, 1], [3, 1, 1], [1, 7, 1]], dtype=np.float64)
    proj = project_to_cylinders(pts, b, rad, np.array([0, 0, 1, 1, 1]), frames)
    assert np.allclose(proj[0], [0.5, 1, 0])  # on the axis: the fixed perpendicular
    assert np.allclose(proj[1], [0.5, 2, 0])  # clamped to the tail
    assert np.allclose(proj[2], [1.3, 1, 1])  # zero-length, at the head: frame perpendicular
    assert np.allclose(proj[3], [1.3, 1, 1])  # zero-length: circle around the head
    assert np.allclose(proj[4], [1.3, 1, 1])  # along the frame's Y axis: treated as on-axis
    with pytest.raises(ValueError, match="bone_idx"):
        project_to_cylinders(pts, b, rad, np.array([0, 0, 1, 1, 2]), frames)


def test_segment_projection_is_the_closest_point_of_the_segment():
    from datagen.geometry.cylinders import project_to_segments

    rng = np.random.default_rng(4)
    bones = rng.normal(size=(5, 6))
    bones[4, 3:] = bones[4, :3]  # a zero-length bone: its head
    idx = rng.integers(0, 5, 400)
    pts = rng.normal(size=(400, 3)) * 2
    proj = project_to_segments(pts, bones, idx)
    s = np.linspace(0, 1, 20001)[:, None, None]  # the segments, densely
    dense = bones[idx, :3] + s * (bones[idx, 3:] - bones[idx, :3])  # (m, n, 3)
    best = dense[np.argmin(np.linalg.norm(dense - pts, axis=2), axis=0), np.arange(400)]
    assert np.abs(proj - best).max() < 1e-3  # the dense grid's spacing
    head, vec = bones[idx, :3], bones[idx, 3:] - bones[idx, :3]
    t = np.einsum("ni,ni->n", proj - head, vec) / np.maximum(np.einsum("ni,ni->n", vec, vec), 1e-300)
    off = np.linalg.norm(proj - head - t[:, None] * vec, axis=1)
    assert off.max() <= 1e-12 and (t >= 0).all() and (t <= 1 + 1e-12).all()
    assert np.allclose(proj[idx == 4], bones[4, :3])
    with pytest.raises(ValueError, match="bone_idx must lie in"):
        project_to_segments(pts, bones, idx + 5)
