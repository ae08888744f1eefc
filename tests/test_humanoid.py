"""Retargeting without names: humanoid joints from the skeleton's tree and rest geometry
(``humanoid.find_humanoid``), how they fill in what names leave (``retarget.humanoid_labels``),
refusals of non-humanoids, a clip onto its own skeleton, and ``inspect``'s report."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from datagen.assets.bvh import chain_fk, read_bvh
from datagen.assets.humanoid import CORE, find_humanoid
from datagen.assets.procedural import generate_character
from datagen.assets.retarget import (character_rests, humanoid_labels, map_joints, motion_rests, retarget,
                                     zero_pose)
from datagen.cli import main
from datagen.errors import RetargetError
from datagen.geometry.transforms import axis_angle_to_quat, quat_to_matrix
from tests.conftest import realdata_file
from tests.test_retarget import _character_from, _human, pose_fk

FINGER_WORDS = ("thumb", "index", "middle", "ring", "pinky")
HUMANOIDS = ["CesiumMan.glb", "RiggedFigure.glb", "Soldier.glb", "Xbot.glb", "Y_Bot.fbx", "Samba_Dancing.fbx",
             "delfem2_rig_transfer_from_bvh.glb"]
NOT_HUMANOIDS = {"Fox.glb": "leans 74 degrees", "RiggedSimple.glb": "2 joints", "SimpleSkin.gltf": "2 joints",
                 "RecursiveSkeletons.glb": "no joint has two leg chains"}


def load(name: str):
    from datagen.assets.loader import load_character
    return load_character(realdata_file(name))


def _labels(names, rests=()) -> dict[str, int]:
    lab = humanoid_labels(names, rests)
    return {c: j for j, c in enumerate(lab.canonical) if c}


def _unnamed(character):
    """The character with every joint name replaced by ``#<node>`` (as unnamed glTF nodes read)."""
    return dataclasses.replace(character, joint_names=[f"#{n}" for n in character.joint_nodes])


@pytest.fixture(scope="module")
def procedural():
    return generate_character(0)


# --- the shape alone, on skeletons whose names say the truth --------------------------------

def test_procedural_character_without_names_finds_what_the_names_give(procedural):
    by_names = _labels(procedural.joint_names)
    lab = humanoid_labels(_unnamed(procedural).joint_names, character_rests(procedural))
    by_shape = {c: j for j, c in enumerate(lab.canonical) if c}
    assert lab.reason is None and lab.missing == () and set(lab.by) == {"shape", None}
    assert by_shape == {c: by_names[c] for c in by_shape}  # every shape label is the names' label
    # all but the unweighted end joints (HeadTop_End, Toe_End; the finger ends are kept)
    assert set(by_names) - set(by_shape) == {"head_end", "l_toe_end", "r_toe_end"}
    assert sum(any(w in c for w in FINGER_WORDS) for c in by_shape) == 40


def test_shape_labels_do_not_depend_on_placement_units_or_facing(procedural):
    rest = character_rests(procedural)[0]
    want = find_humanoid(*rest).labels
    rot = quat_to_matrix(axis_angle_to_quat(np.array([0.0, 1.0, 0.0]), np.radians(137.0)))
    moved = rest.positions @ rot.T * 0.01 + [3.0, -2.0, 5.0]  # turned about up, in meters -> cm, moved
    assert find_humanoid(rest.parents, moved, rest.up, rest.active).labels == want
    mirrored = rest.positions * [-1.0, 1.0, 1.0]  # the mirror image: every left joint is now a right one
    swap = {"l": "r", "r": "l"}
    got = find_humanoid(rest.parents, mirrored, rest.up, rest.active).labels
    assert got == {(swap[c[0]] + c[1:] if c[:2] in ("l_", "r_") else c): j for c, j in want.items()}
    z_up = rest.positions[:, [0, 2, 1]] * [1.0, -1.0, 1.0]  # the same body in a Z-up world
    assert find_humanoid(rest.parents, z_up, np.array([0.0, 0.0, 1.0]), rest.active).labels == want


@pytest.mark.parametrize("name", HUMANOIDS)
def test_real_humanoids_without_names_agree_with_their_names(name):
    ch = load(name)
    by_names = _labels(ch.joint_names)
    lab = humanoid_labels(_unnamed(ch).joint_names, character_rests(ch))
    by_shape = {c: j for j, c in enumerate(lab.canonical) if c}
    assert lab.reason is None and lab.missing == ()
    assert {c: by_shape[c] for c in CORE} == {c: by_names[c] for c in CORE}  # every core joint
    assert by_shape == {c: by_names[c] for c in by_shape}, "a shape label differs from the names' label"
    fingers = [c for c in by_names if any(w in c for w in FINGER_WORDS)]
    if name in ("Xbot.glb", "Y_Bot.fbx", "Samba_Dancing.fbx"):  # Mixamo: 2 x 5 fingers x 4 joints
        assert len(fingers) == 40 and all(by_shape.get(c) == by_names[c] for c in fingers)
    m = read_bvh(realdata_file("cmu_walk_delfem2.bvh"))  # and a clip maps onto the same joints
    named = map_joints(m.joint_names, ch.joint_names, None, motion_rests(m), character_rests(ch))
    unnamed = map_joints(m.joint_names, _unnamed(ch).joint_names, None, motion_rests(m), character_rests(ch))
    assert all(unnamed[by_names[c]] == named[by_names[c]] for c in CORE)


def test_bitmoji_maya_names_are_placed_by_shape():
    ch = load("bitmoji.glb")
    lab = humanoid_labels(ch.joint_names, character_rests(ch))
    assert lab.convention is None and lab.missing == () and set(lab.by) <= {"shape", None}
    got = {c: ch.joint_names[j] for j, c in enumerate(lab.canonical) if c}
    want = {"hips": "C_spine0001", "spine": "C_spine0002", "chest": "C_spine0006", "neck": "C_neck0001",
            "head": "C_head0001"}
    for s, side in (("l", "L"), ("r", "R")):
        want |= {f"{s}_clavicle": f"{side}_clavicle", f"{s}_upperarm": f"{side}_armUpper0001",
                 f"{s}_forearm": f"{side}_armLower0001", f"{s}_hand": f"{side}_hand0001",
                 f"{s}_thigh": f"{side}_legUpper0001", f"{s}_shin": f"{side}_legLower0001",
                 f"{s}_foot": f"{side}_foot0001", f"{s}_toe": f"{side}_foot0002",
                 f"{s}_thumb1": f"{side}_handThumb0001", f"{s}_index1": f"{side}_handPointer0002",
                 f"{s}_middle1": f"{side}_handMiddle0002", f"{s}_ring1": f"{side}_handRing0002",
                 f"{s}_pinky1": f"{side}_handPinky0002", f"{s}_pinky3": f"{side}_handPinky0004"}
    assert {c: got.get(c, "").removesuffix("_bind_JNT") for c in want} == want


def test_bitmoji_takes_bvh_clips_by_the_name_free_mapping():
    """Each limb bone of the retargeted bitmoji points where the clip's bone points."""
    ch = load("bitmoji.glb")
    for clip in ("cmu_walk_delfem2.bvh", "mixamo_test_freebvh.bvh", "bandai1_kick_normal_001.bvh"):
        m = read_bvh(realdata_file(clip))
        mapping = map_joints(m.joint_names, ch.joint_names, None, motion_rests(m), character_rests(ch))
        src, tgt = _labels(m.joint_names), _labels(ch.joint_names, character_rests(ch))
        assert all(mapping[tgt[c]] == src[c] for c in CORE), clip  # the core joints, by canonical label
        frames = np.arange(0, m.n_frames, max(1, m.n_frames // 25))
        got = pose_fk(ch, retarget(m, ch, frames=frames))
        _, clip_p = chain_fk(m.parents, m.rotations[frames], m.translations[frames])
        for s in "lr":
            for a, b in (("upperarm", "forearm"), ("forearm", "hand"), ("thigh", "shin"), ("shin", "foot")):
                d_ch = got[:, tgt[f"{s}_{b}"]] - got[:, tgt[f"{s}_{a}"]]
                d_clip = clip_p[:, src[f"{s}_{b}"]] - clip_p[:, src[f"{s}_{a}"]]
                cos = np.sum(d_ch * d_clip, -1) / np.linalg.norm(d_ch, axis=-1) / np.linalg.norm(d_clip, axis=-1)
                assert cos.min() > np.cos(np.radians(0.01)), (clip, s, a, b)


# --- refusals ---------------------------------------------------------------------------------

@pytest.mark.parametrize("name", sorted(NOT_HUMANOIDS))
def test_non_humanoids_are_refused_with_a_reason(name):
    ch = _unnamed(load(name))
    lab = humanoid_labels(ch.joint_names, character_rests(ch))
    assert NOT_HUMANOIDS[name] in lab.reason and not any(lab.canonical) and lab.missing == CORE
    m = read_bvh(realdata_file("cmu_walk_delfem2.bvh"))
    with pytest.raises(RetargetError, match="no joint of clip 'cmu_walk_delfem2' maps") as e:
        retarget(m, ch, frames=[0])
    assert f"its skeleton is not a humanoid ({lab.reason})" in str(e.value)


def test_robot_names_stay_when_its_shape_is_refused():
    ch = load("RobotExpressive.glb")  # feet are IK targets under the armature root: no legs by shape
    lab = humanoid_labels(ch.joint_names, character_rests(ch))
    assert lab.convention == "blender" and "leg chains" in lab.reason
    assert set(lab.by) == {"names", None} and set(lab.missing) == {"l_hand", "r_hand", "l_foot", "r_foot"}


def test_synthetic_refusals():
    m = _human(2)  # no toes, no joints on the head, straight knees
    _, rest = zero_pose(m)
    h = find_humanoid(m.parents, rest)
    assert "left and right are unknown" in h.reason and h.labels == {} and h.missing == CORE
    assert "it has 3 joints" in find_humanoid([-1, 0, 1], np.eye(3)).reason
    flat = find_humanoid(m.parents, rest * [1.0, 0.0, 1.0])
    assert "no height" in flat.reason
    lying = find_humanoid(m.parents, rest[:, [1, 0, 2]])  # the body along X, up still Y
    assert lying.reason and not lying.labels
    with pytest.raises(ValueError, match="topologically"):
        find_humanoid([1, -1, 0], np.zeros((3, 3)))


def test_a_limb_whose_names_disagree_with_its_shape_keeps_the_names(procedural):
    names = list(procedural.joint_names)
    j = names.index("mixamorig:LeftForeArm")
    names[j] = "mixamorig:LeftHand"  # the names call the forearm a hand (and then have two hands)
    names[names.index("mixamorig:LeftHand", j + 1)] = "Gizmo"
    lab = humanoid_labels(names, character_rests(procedural))
    got = {c: j for j, c in enumerate(lab.canonical) if c}
    assert got["l_hand"] == j and "l_forearm" not in got  # the left arm's shape labels disagree: dropped
    assert got["r_forearm"] == procedural.joint_names.index("mixamorig:RightForeArm")


# --- a clip onto the skeleton it came from ------------------------------------------------------

@pytest.mark.parametrize("clip", ["cmu_01_01.bvh", "mixamo_test_freebvh.bvh", "mocapbank_test.bvh",
                                  "threejs_pirouette.bvh"])
@pytest.mark.parametrize("named", [True, False])
def test_clip_onto_its_own_skeleton_is_the_identity(clip, named):
    """Character = the clip's skeleton at its zero pose (names kept or stripped): the retargeted
    joints are where the clip's are. (Bandai clips animate every joint's offset: no rigid rig
    can follow them exactly.)"""
    m = read_bvh(realdata_file(clip))
    r, p = zero_pose(m)
    world = np.zeros((m.n_joints, 4, 4))
    world[:, :3, :3], world[:, :3, 3], world[:, 3, 3] = r, p, 1.0
    ch = _character_from(m, world, names=None if named else [f"#{j}" for j in range(m.n_joints)])
    frames = np.arange(0, m.n_frames, max(1, m.n_frames // 40))
    got = pose_fk(ch, retarget(m, ch, frames=frames, root="keep"))
    _, want = chain_fk(m.parents, m.rotations[frames], m.translations[frames])
    want += p[0] - want[:1, :1]  # root "keep": the displacement since frame 0, from the bind root
    assert np.abs(got - want).max() <= 1e-6 * np.ptp(p[:, 1])


# --- inspect ------------------------------------------------------------------------------------

def test_inspect_prints_the_mapping_and_what_it_could_not_place(capsys):
    assert main(["inspect", "--json", str(realdata_file("bitmoji.glb"))]) == 0
    h = json.loads(capsys.readouterr().out)["humanoid"]
    assert h["joints"]["l_forearm"] == "L_armLower0001_bind_JNT" and h["not_placed"] == []
    assert set(h["by_shape"]) == set(h["joints"]) and h["shape_refused"] is None
    assert main(["inspect", str(realdata_file("RobotExpressive.glb"))]) == 0
    out = capsys.readouterr().out
    assert "not placed: l_hand, l_foot, r_hand, r_foot" in out and "shape refused: no joint has two leg" in out
    assert "l_arm: clavicle=Shoulder.L upperarm=UpperArm.L forearm=LowerArm.L" in out
    assert main(["inspect", str(realdata_file("mocapbank_test.bvh"))]) == 0
    assert "trunk: hips=Hips spine=Chest chest=Chest2 neck=Neck head=Head" in capsys.readouterr().out


def test_a_build_over_bitmoji_and_bvh_clips_yields_pairs(tmp_path):
    """The issue's measurement: bitmoji yielded nothing ("no joint of clip ... maps onto")."""
    import pyarrow.parquet as pq

    clips = [realdata_file(n) for n in ("cmu_walk_delfem2.bvh", "mocapbank_test.bvh", "bandai1_bow_normal_001.bvh")]
    m = tmp_path / "bitmoji.toml"
    m.write_text(f"""
[dataset]
seed = 3
[characters]
globs = ["{realdata_file('bitmoji.glb')}"]
[motions]
globs = {json.dumps([str(c) for c in clips])}
[splits.train]
characters = "rest"
motions = "rest"
[pairs]
targets_per_source = 1
source_frames = {{ mode = "stride", count = 1, stride = 10, start = 5 }}
rest_source_prob = 0.0
rest_target_prob = 0.0
[geometry]
n_points = 2048
n_anchors = 256
n_completion = 64
[shards]
pairs_per_shard = 8
""")
    out = tmp_path / "out"
    assert main(["build", str(m), "--out", str(out), "--jobs", "1", "--quiet"]) == 0  # 0: no pair failed
    assert sum(pq.read_metadata(p).num_rows for p in out.rglob("shard-*.parquet")) == len(clips)
    assert main(["validate", str(out)]) == 0
