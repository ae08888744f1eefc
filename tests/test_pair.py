"""Pair synthesis invariants, exact by construction (issue: pose-pair synthesis)."""

from __future__ import annotations

import numpy as np
import pytest

from datagen.assets.motion import Pose
from datagen.assets.procedural import generate_character
from datagen.geometry.correspond import MeshQuery
from datagen.geometry.transforms import apply, axis_angle_to_quat
from datagen.pair import PairParams, Skinner, make_pair, make_source
from datagen.poses import identity_pose

from conftest import realdata_file

SMALL = dict(n_points=4096, n_anchors=512, n_completion=128)


def raised_arms(c) -> Pose:
    pose = identity_pose(c.n_joints)
    for side, sign in (("Left", 1.0), ("Right", -1.0)):
        j = c.joint_index(f"mixamorig:{side}Arm")
        pose.rotations[0, j] = axis_angle_to_quat([0, 0, 1.0], np.radians(sign * 100))
    j = c.joint_index("mixamorig:Spine1")
    pose.rotations[0, j] = axis_angle_to_quat([0, 1.0, 0], np.radians(30))
    return pose


def ids(pid="p"):
    return dict(pair_id=pid, split="train", character="c", source_motion="rest", source_frame=-1,
                target_motion="m", target_frame=0)


def build(c, src_pose, tgt_pose, seed=0, **kw):
    params = PairParams(**{**SMALL, **kw})
    sk = Skinner(c, params.skinning)
    rng = np.random.default_rng(seed)
    src = make_source(sk, src_pose, params, rng)
    rec = make_pair(sk, src, tgt_pose, params, np.random.default_rng(seed + 1), ids())
    tgt_vertices = sk.vertices(sk.globals(tgt_pose))[0]
    return sk, src, rec, tgt_vertices


def diag(v):
    return float(np.linalg.norm(v.max(0) - v.min(0)))


@pytest.fixture(scope="module")
def character():
    return generate_character(5)


@pytest.fixture(scope="module", params=["lbs", "dqs"])
def pair(request, character):
    return build(character, identity_pose(character.n_joints), raised_arms(character), skinning=request.param)


def test_shapes_and_dtypes(pair, character):
    _, _, rec, _ = pair
    n, a, c, k = SMALL["n_points"], SMALL["n_anchors"], SMALL["n_completion"], character.n_joints
    assert rec.source_points.shape == (n, 6) and rec.source_points.dtype == np.float32
    assert rec.target_points.shape == (n, 6) and rec.source_proj.shape == (n, 3)
    assert rec.anchor_idx.shape == (a,) and rec.anchor_idx.dtype == np.int32
    assert rec.target_anchors.shape == (a, 3) and rec.completion_anchors.shape == (c, 3)
    assert rec.bone_rigid.shape == (k, 4, 4) and rec.source_bones.shape == (k, 6)
    assert rec.to_asset.shape == (4, 4) and rec.to_asset.dtype == np.float64
    for name in ("source_points", "target_points", "source_proj", "target_proj", "target_anchors"):
        assert np.abs(getattr(rec, name)[:, :3]).max() <= 1.0 + 1e-6, name


def test_points_on_their_surfaces(pair):
    _, src, rec, tgt_v = pair
    c = pair[0].character
    to_asset = rec.to_asset
    s_pts = apply(to_asset, rec.source_points[:, :3].astype(np.float64))
    t_pts = apply(to_asset, rec.target_points[:, :3].astype(np.float64))
    d = diag(src.vertices)
    # float32 storage: 1e-6 of the normalized extent is what the format can hold
    assert MeshQuery(src.wrap_vertices, src.wrap_faces).closest(s_pts)[3].max() <= 1e-6 * d
    assert MeshQuery(tgt_v, c.faces).closest(t_pts)[3].max() <= 1e-6 * d


def test_normals_unit_and_outward(pair):
    import igl

    _, src, rec, tgt_v = pair
    c = pair[0].character
    for pts6, (v, f) in ((rec.source_points, (src.wrap_vertices, src.wrap_faces)), (rec.target_points, (tgt_v, c.faces))):
        n = pts6[:, 3:].astype(np.float64)
        assert np.allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-6)
        p = apply(rec.to_asset, pts6[:, :3].astype(np.float64))
        nn = n @ (rec.to_asset[:3, :3] / np.cbrt(np.linalg.det(rec.to_asset[:3, :3]))).T
        eps = 1e-3 * diag(v)
        w_out = igl.winding_number(v, np.asarray(f, np.int64), p + eps * nn)
        w_in = igl.winding_number(v, np.asarray(f, np.int64), p - eps * nn)
        assert np.mean(w_out < 0.5) > 0.98 and np.mean(w_in > 0.5) > 0.98


def test_fps_cover_and_separation(pair):
    from scipy.spatial import cKDTree

    _, _, rec, _ = pair
    pts = rec.source_points[:, :3].astype(np.float64)
    anchors = pts[rec.anchor_idx]
    assert len(np.unique(rec.anchor_idx)) == len(rec.anchor_idx)
    cover = cKDTree(anchors).query(pts)[0].max()
    separation = cKDTree(anchors).query(anchors, k=2)[0][:, 1].min()
    assert cover <= separation * (1 + 1e-5)


def test_projections_on_cylinders_and_rigid_transfer(pair):
    _, _, rec, _ = pair
    b = rec.source_bones.astype(np.float64)
    head, tail = b[rec.source_bone, :3], b[rec.source_bone, 3:]
    axis = tail - head
    length = np.linalg.norm(axis, axis=1)
    ok = length > 1e-9
    p = rec.source_proj.astype(np.float64)
    t = np.einsum("ni,ni->n", p - head, axis) / np.where(ok, length**2, 1.0)
    radial = np.linalg.norm(p - head - t[:, None] * axis, axis=1)
    assert (t[ok] >= -1e-5).all() and (t[ok] <= 1 + 1e-5).all()
    assert np.allclose(radial[ok], rec.bone_radius[rec.source_bone][ok], atol=1e-5)
    r = rec.bone_rigid.astype(np.float64)
    rot = r[:, :3, :3]
    assert np.allclose(np.einsum("kji,kjl->kil", rot, rot), np.eye(3), atol=1e-5)
    assert np.allclose(np.linalg.det(rot), 1.0, atol=1e-5)
    assert np.allclose(apply(r[rec.source_bone], p), rec.target_proj, atol=1e-5)
    moved = np.concatenate([apply(r, b[:, :3]), apply(r, b[:, 3:])], axis=1)
    assert np.allclose(moved, rec.target_bones, atol=1e-5)
    assert (np.diff(rec.completion_dist) <= 1e-7).all() and (rec.completion_dist >= 0).all()


def test_line_projections_lie_on_their_segments(character):
    """``projection = "line"``: every source projection on its bone's segment (<= 1e-5 in the
    stored frame), carried to the target by the same bone rigid motions; the points, anchors and
    targets are those of the cylinder build."""
    _, _, cyl, _ = build(character, identity_pose(character.n_joints), raised_arms(character))
    _, _, rec, _ = build(character, identity_pose(character.n_joints), raised_arms(character), projection="line")
    b = rec.source_bones.astype(np.float64)
    head, vec = b[rec.source_bone, :3], b[rec.source_bone, 3:] - b[rec.source_bone, :3]
    p = rec.source_proj.astype(np.float64)
    sq = np.einsum("ni,ni->n", vec, vec)
    t = np.clip(np.einsum("ni,ni->n", p - head, vec) / np.where(sq > 0, sq, 1.0), 0, 1)
    assert np.linalg.norm(p - head - t[:, None] * vec, axis=1).max() <= 1e-5
    assert np.allclose(apply(rec.bone_rigid[rec.source_bone].astype(np.float64), p), rec.target_proj, atol=1e-5)
    for name in ("source_points", "anchor_idx", "target_points", "target_anchors", "completion_anchors"):
        np.testing.assert_array_equal(getattr(rec, name), getattr(cyl, name), err_msg=name)


def test_same_pose_without_wrap_is_identity(character):
    pose = raised_arms(character)
    _, src, rec, _ = build(character, pose, pose, wrap=False)
    anchors = rec.source_points[rec.anchor_idx, :3]
    np.testing.assert_allclose(rec.target_anchors, anchors, atol=1e-6)
    np.testing.assert_allclose(rec.target_proj, rec.source_proj, atol=1e-6)
    assert np.allclose(rec.bone_rigid, np.eye(4), atol=1e-6)
    # completion: nothing new to find, only the anchors' own spacing
    from scipy.spatial import cKDTree
    spacing = np.median(cKDTree(anchors).query(anchors, k=2)[0][:, 1])
    assert rec.completion_dist[0] < 3 * spacing
    assert rec.wrap_faces == 0


def test_pure_root_rotation_keeps_anchors_on_target(character):
    src_pose = identity_pose(character.n_joints)
    tgt_pose = identity_pose(character.n_joints)
    root = int(np.flatnonzero(character.parents < 0)[0])
    tgt_pose.rotations[0, root] = axis_angle_to_quat([0.3, 1.0, 0.2], 1.1)
    sk, src, rec, tgt_v = build(character, src_pose, tgt_pose, wrap=False)
    pts = apply(rec.to_asset, rec.target_anchors.astype(np.float64))
    assert MeshQuery(tgt_v, character.faces).closest(pts)[3].max() <= 1e-6 * diag(tgt_v)


def test_same_seed_same_bytes(character):
    a = build(character, identity_pose(character.n_joints), raised_arms(character), seed=3)[2]
    b = build(character, identity_pose(character.n_joints), raised_arms(character), seed=3)[2]
    c = build(character, identity_pose(character.n_joints), raised_arms(character), seed=4)[2]
    for name, value in a.as_dict().items():
        if isinstance(value, np.ndarray):
            assert value.tobytes() == getattr(b, name).tobytes(), name
    assert a.source_points.tobytes() != c.source_points.tobytes()


def test_wrap_fuses_arms_into_the_target_completion(character):
    """Arms resting on the torso in the source, raised in the target: the completion anchors find
    surface the wrap had swallowed (armpits), far from every carried anchor."""
    _, _, wrapped, _ = build(character, identity_pose(character.n_joints), raised_arms(character))
    _, _, clean, _ = build(character, identity_pose(character.n_joints), raised_arms(character), wrap=False)
    assert wrapped.completion_dist[0] > clean.completion_dist[0]


def test_real_character_invariants():
    from datagen.assets.bvh import read_bvh
    from datagen.assets.loader import load_character
    from datagen.assets.retarget import retarget

    c = load_character(realdata_file("Xbot.glb"))
    motion = read_bvh(realdata_file("mixamo_test_freebvh.bvh"))
    poses = retarget(motion, c, frames=[10, 40])
    src_pose = Pose(poses.rotations[:1], poses.root_translation[:1])
    tgt_pose = Pose(poses.rotations[1:], poses.root_translation[1:])
    sk, src, rec, tgt_v = build(c, src_pose, tgt_pose)
    d = diag(src.vertices)
    s_pts = apply(rec.to_asset, rec.source_points[:, :3].astype(np.float64))
    assert MeshQuery(src.wrap_vertices, src.wrap_faces).closest(s_pts)[3].max() <= 1e-6 * d
    t_pts = apply(rec.to_asset, rec.target_points[:, :3].astype(np.float64))
    assert MeshQuery(tgt_v, c.faces).closest(t_pts)[3].max() <= 1e-6 * d
    r = rec.bone_rigid.astype(np.float64)
    assert np.allclose(apply(r[rec.source_bone], rec.source_proj.astype(np.float64)), rec.target_proj, atol=1e-5)
    # canonical frame: the hips frame puts the character upright (+Y) and facing +Z
    assert np.abs(rec.source_points[:, 1]).max() > np.abs(rec.source_points[:, 0]).max()


@pytest.mark.parametrize("name", ["CesiumMan.glb", "bitmoji.glb"])
def test_hips_frame_from_humanoid_labels_when_names_say_nothing(name):
    """Joint names of no known convention (COLLADA-style, Maya): the canonical frame still puts
    the hips at the origin and the character's up on +Y (the labels retargeting finds)."""
    from datagen.assets.loader import load_character
    from datagen.geometry import normalize

    c = load_character(realdata_file(name))
    sk = Skinner(c, "lbs")
    hips, left, right = sk.frame_joints()
    assert None not in (hips, left, right) and len({hips, left, right}) == 3
    g = sk.globals(identity_pose(c.n_joints))[0]
    frame = normalize.canonical_frame(g[:, :3, 3], c.joint_names, hips, left, right)
    assert np.allclose(apply(frame, g[hips, :3, 3][None]), 0, atol=1e-9)
    up = np.zeros(3)
    up["XYZ".index(c.up_axis.lstrip("+-").upper())] = -1.0 if c.up_axis.startswith("-") else 1.0
    assert frame[1, :3] @ up > np.cos(np.radians(30))  # +Y of the frame is the character's up
    assert frame[0, :3] @ (g[left, :3, 3] - g[right, :3, 3]) > 0  # +X from right to left


@pytest.mark.parametrize("assign", ["weights", "smoothed"])
def test_skeleton_noise_moves_the_bones_not_the_points(character, assign):
    """``bone_noise = s``: the stored source joints move by ~s x bone length per axis (mean
    |offset| = s L sqrt(2 / pi)), the target bones are them moved by the exact bone motions, and
    the points, anchors, clean targets and completion anchors are those of the noise-free build."""
    pose_s, pose_t = identity_pose(character.n_joints), raised_arms(character)
    _, _, ref, _ = build(character, pose_s, pose_t)
    _, _, rec, _ = build(character, pose_s, pose_t, bone_noise=0.05, bone_assign=assign)
    for name in ("source_points", "anchor_idx", "target_points", "target_anchors", "completion_anchors",
                 "completion_dist", "bone_rigid", "to_asset"):
        np.testing.assert_array_equal(getattr(rec, name), getattr(ref, name), err_msg=name)
    b0, b1 = ref.source_bones.astype(np.float64), rec.source_bones.astype(np.float64)
    length = np.linalg.norm(b0[:, 3:] - b0[:, :3], axis=1)
    ok = length > 1e-6
    ratio = np.abs(b1[ok, :3] - b0[ok, :3]) / (0.05 * length[ok, None])
    assert 0.6 < ratio.mean() < 1.0, ratio.mean()  # sqrt(2 / pi) = 0.80
    r = rec.bone_rigid.astype(np.float64)
    moved = np.concatenate([apply(r, b1[:, :3]), apply(r, b1[:, 3:])], axis=1)
    assert np.allclose(moved, rec.target_bones, atol=1e-5)
    assert np.allclose(apply(r[rec.source_bone], rec.source_proj.astype(np.float64)), rec.target_proj, atol=1e-5)
    if assign == "smoothed":
        assert (rec.source_bone != ref.source_bone).any()
    else:
        np.testing.assert_array_equal(rec.source_bone, ref.source_bone)
