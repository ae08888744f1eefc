"""Finger and twist augmentation: flexion toward the palm only, within the documented ranges."""

from __future__ import annotations

import numpy as np
import pytest

from datagen.assets.procedural import generate_character, hand_frame
from datagen.geometry.cylinders import bone_tails
from datagen.geometry.skinning import character_pose_globals
from datagen.poses import (FLEX_RANGES, apply_finger_pose, apply_twist, finger_pose, flexion_angles, hand_chains,
                           hand_frames, identity_pose, twist_pose)


@pytest.fixture(scope="module")
def character():
    return generate_character(3)


def test_palm_normal_from_geometry_matches_generator(character):
    frames = hand_frames(character)
    assert set(frames) == {"left", "right"}
    for side in ("left", "right"):
        _, _, n_true = hand_frame(character, side.capitalize())
        assert frames[side]["normal"] @ n_true > 0.99, side
        assert set(frames[side]["chains"]) == {"thumb", "index", "middle", "ring", "pinky"}


def test_fingers_never_bend_backwards_or_through_the_palm(character):
    frames = hand_frames(character)
    rng = np.random.default_rng(0)
    bind_angles = flexion_angles(character, character.bind_global)
    pos0 = character.bind_global[:, :3, 3]
    size = np.linalg.norm(pos0.max(0) - pos0.min(0))
    for _ in range(40):
        pose = identity_pose(character.n_joints)
        apply_finger_pose(pose, finger_pose(character, rng, frames))
        g = character_pose_globals(character, pose)[0]
        angles = flexion_angles(character, g)
        for (side, finger), a in angles.items():
            kind = "thumb" if finger == "thumb" else "other"
            hi = np.array([r[1] for r in FLEX_RANGES[kind]])
            delta = a - bind_angles[(side, finger)]
            # the chain's joints: the thumb has no hand bone before its first joint
            joint_hi = hi[-len(delta):] if kind == "thumb" else hi[:len(delta)]
            assert (delta >= -1e-3).all(), f"{side} {finger} bent backwards: {delta}"
            assert (delta <= joint_hi + 0.01).all(), f"{side} {finger} beyond range: {delta}"  # deg; abduction tilts the axis
        # fingertips end on the palm side of the hand plane
        for side, hand in frames.items():
            hand_j = int(character.parents[hand["chains"]["middle"][0]])
            r = g[hand_j, :3, :3] / np.linalg.norm(g[hand_j, :3, :3], axis=0)
            r0 = character.bind_global[hand_j, :3, :3] / np.linalg.norm(character.bind_global[hand_j, :3, :3], axis=0)
            n = r @ (r0.T @ hand["normal"])  # palm normal carried by the hand
            for finger, chain in hand["chains"].items():
                tip = g[chain[2], :3, 3]
                assert (tip - g[hand_j, :3, 3]) @ n >= -1e-6 * size, f"{side} {finger} tip behind the palm"


def test_finger_pose_is_seeded(character):
    a = finger_pose(character, np.random.default_rng(5))
    b = finger_pose(character, np.random.default_rng(5))
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    assert len(a) == 30  # 2 hands x 5 fingers x 3 joints


def test_twist_about_bone_axis_keeps_child_position(character):
    tw = twist_pose(character, np.random.default_rng(1), 120.0)
    names = {character.joint_names[j].split(":")[-1] for j in tw}
    assert names == {"LeftForeArm", "LeftHand", "RightForeArm", "RightHand"}
    g0 = character.bind_global
    tails0 = bone_tails(g0[:, :3, 3], character.parents)
    for j, q in tw.items():  # a twist about the bone axis leaves the bone's tail in place
        pose = identity_pose(character.n_joints)
        apply_twist(pose, {j: q})
        g = character_pose_globals(character, pose)[0]
        assert np.allclose(bone_tails(g[:, :3, 3], character.parents)[j], tails0[j], atol=1e-9)
        assert not np.allclose(g[j], g0[j]), "the twist must rotate the joint"


def test_hand_chains_need_mixamo_style_names():
    assert hand_chains(["Hips", "LThumb", "LeftHandIndex1"]) == {}
    names = [f"mixamorig7:LeftHand{f}{i}" for f in ("Index", "Pinky") for i in (1, 2, 3)]
    assert hand_chains(names) == {"left": {"index": [0, 1, 2], "pinky": [3, 4, 5]}}

