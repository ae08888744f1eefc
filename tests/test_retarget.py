"""Joint-name mapping and retargeting: synthetic characters built from clips (exact answers),
rest-pose alignment (T-pose clip on an A-pose character), and the real-data acceptance test."""

from __future__ import annotations

import numpy as np
import pytest

from datagen.assets.bvh import chain_fk, parse_bvh, read_bvh
from datagen.assets.character import Character
from datagen.assets.motion import Motion
from datagen.assets.retarget import (character_rests, clip_rest, is_degenerate_rest, map_joints, motion_rests,
                                     retarget, size_ratio)
from datagen.assets.skeleton_maps import CONVENTIONS, detect_convention
from datagen.errors import ConfigError, RetargetError
from datagen.geometry.transforms import axis_angle_to_quat, matrix_to_trs, quat_to_matrix, trs_to_matrix
from datagen.joint_names import normalize_joint_name
from tests.conftest import realdata_file
from tests.test_bvh import SMALL

# A small humanoid: T-pose at zero rotation (arms along +-X), 4 frames of motion.
HUMAN = """HIERARCHY
ROOT Hips
{
  OFFSET 0 100 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Spine
  {
    OFFSET 0 15 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT Chest
    {
      OFFSET 0 15 1
      CHANNELS 3 Zrotation Xrotation Yrotation
      JOINT Neck
      {
        OFFSET 0 20 0
        CHANNELS 3 Zrotation Xrotation Yrotation
        JOINT Head
        {
          OFFSET 0 10 2
          CHANNELS 3 Zrotation Xrotation Yrotation
          End Site
          {
            OFFSET 0 15 0
          }
        }
      }
      JOINT LeftShoulder
      {
        OFFSET 3 18 0
        CHANNELS 3 Zrotation Xrotation Yrotation
        JOINT LeftArm
        {
          OFFSET 12 0 0
          CHANNELS 3 Zrotation Xrotation Yrotation
          JOINT LeftForeArm
          {
            OFFSET 28 0 0
            CHANNELS 3 Zrotation Xrotation Yrotation
            JOINT LeftHand
            {
              OFFSET 25 0 0
              CHANNELS 3 Zrotation Xrotation Yrotation
              End Site
              {
                OFFSET 10 0 0
              }
            }
          }
        }
      }
      JOINT RightShoulder
      {
        OFFSET -3 18 0
        CHANNELS 3 Zrotation Xrotation Yrotation
        JOINT RightArm
        {
          OFFSET -12 0 0
          CHANNELS 3 Zrotation Xrotation Yrotation
          JOINT RightForeArm
          {
            OFFSET -28 0 0
            CHANNELS 3 Zrotation Xrotation Yrotation
            JOINT RightHand
            {
              OFFSET -25 0 0
              CHANNELS 3 Zrotation Xrotation Yrotation
              End Site
              {
                OFFSET -10 0 0
              }
            }
          }
        }
      }
    }
  }
  JOINT LeftUpLeg
  {
    OFFSET 9 -5 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT LeftLeg
    {
      OFFSET 0 -45 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      JOINT LeftFoot
      {
        OFFSET 0 -45 0
        CHANNELS 3 Zrotation Xrotation Yrotation
        End Site
        {
          OFFSET 0 -5 12
        }
      }
    }
  }
  JOINT RightUpLeg
  {
    OFFSET -9 -5 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT RightLeg
    {
      OFFSET 0 -45 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      JOINT RightFoot
      {
        OFFSET 0 -45 0
        CHANNELS 3 Zrotation Xrotation Yrotation
        End Site
        {
          OFFSET 0 -5 12
        }
      }
    }
  }
}
MOTION
Frames: 4
Frame Time: 0.0333333
"""


def _human(n_frames: int = 4, seed: int = 0) -> Motion:
    """HUMAN with random frames (root moving, every joint rotating up to +-50 degrees)."""
    rng = np.random.default_rng(seed)
    n_ch = 6 + 3 * 18
    values = rng.uniform(-50, 50, size=(n_frames, n_ch))
    values[:, :3] = [0, 100, 0] + rng.uniform(-20, 20, size=(n_frames, 3))
    values[0] = 0.0  # frame 0: T-pose at the OFFSETs
    values[0, 1] = 100.0
    body = "\n".join(" ".join(f"{v:.6f}" for v in row) for row in values)
    return parse_bvh(HUMAN.replace("Frames: 4", f"Frames: {n_frames}") + body + "\n", "human.bvh")


def _character_from(motion: Motion, world: np.ndarray, base: np.ndarray | None = None,
                    names: list[str] | None = None) -> Character:
    """A Character on the clip's skeleton whose bind pose is ``world`` (k, 4, 4)."""
    k = motion.n_joints
    base = np.broadcast_to(np.eye(4), (k, 4, 4)).copy() if base is None else base
    parents = motion.parents
    parent_w = np.where((parents >= 0)[:, None, None], world[np.maximum(parents, 0)], base)
    t, q, s = matrix_to_trs(np.linalg.solve(parent_w, world))
    v = world[:, :3, 3].copy()  # one vertex per joint, rigidly bound
    return Character(name="synthetic", vertices=v, faces=np.zeros((0, 3), np.int32),
                     joint_names=list(names or motion.joint_names), parents=parents.copy(),
                     bind_global=world, inverse_bind=np.linalg.inv(world),
                     skin_joints=np.arange(k, dtype=np.int32)[:, None], skin_weights=np.ones((k, 1)),
                     rest_translation=t, rest_rotation=q, rest_scale=s, base=base,
                     joint_nodes=np.arange(k), source="synthetic.glb")


def _fk_world(motion: Motion, frame_slice=slice(0, 1)) -> np.ndarray:
    """Clip world transforms (t, k, 4, 4) of some frames."""
    r, p = chain_fk(motion.parents, motion.rotations[frame_slice], motion.translations[frame_slice])
    out = np.zeros(r.shape[:2] + (4, 4))
    out[..., :3, :3], out[..., :3, 3], out[..., 3, 3] = r, p, 1.0
    return out


def pose_fk(character: Character, pose) -> np.ndarray:
    """Character FK of a pose -> world joint positions (p, k, 3).

    G_j = G_parent @ T(bind_t) R(bind_q) R(delta_q) S(bind_s), roots start from
    T(root_translation) @ base; bind locals are inv(bind_global[parent]) @ bind_global[j].
    """
    parents = character.parents
    parent_w = np.where((parents >= 0)[:, None, None], character.bind_global[np.maximum(parents, 0)],
                        character.base)
    local = np.linalg.solve(parent_w, character.bind_global)  # (k, 4, 4)
    p, k = pose.n_poses, character.n_joints
    out = np.zeros((p, k, 4, 4))
    for j in range(k):
        t, q, s = matrix_to_trs(local[j])
        rs = quat_to_matrix(q) @ quat_to_matrix(pose.rotations[:, j])  # (p, 3, 3)
        lj = np.zeros((p, 4, 4))
        lj[:, :3, :3] = rs * s
        lj[:, :3, 3] = t
        lj[:, 3, 3] = 1
        if parents[j] < 0:
            shift = np.broadcast_to(np.eye(4), (p, 4, 4)).copy()
            shift[:, :3, 3] = pose.root_translation
            out[:, j] = shift @ character.base[j] @ lj
        else:
            out[:, j] = out[:, parents[j]] @ lj
    return out[..., :3, 3]


# --- names -------------------------------------------------------------------------------

@pytest.mark.parametrize("raw, key", [
    ("mixamorig:LeftArm", "leftarm"), ("mixamorig1:LeftArm", "leftarm"), ("mixamorig7:Left_Arm", "leftarm"),
    ("mixamorig_LeftArm", "leftarm"), ("Character1:Hips", "hips"), ("rig|Spine.001", "spine001"),
    ("UpperArm.L", "upperarml"), ("upper-arm L", "upperarml"), ("Skeleton_arm_joint_L__4_", "skeletonarmjointl4"),
    ("HIPS", "hips"), ("mixamorig", "mixamorig"), ("L_armUpper0001_bind_JNT", "larmupper0001"),
    ("C_spine_JNT", "cspine"), ("JNT", "jnt"), ("#12", "#12"),
])
def test_normalize_joint_name(raw, key):
    assert normalize_joint_name(raw) == key
    assert normalize_joint_name(key) == key  # idempotent: raw and normalized names detect alike


def test_map_same_convention_is_exact():
    src = ["mixamorig:Hips", "mixamorig:Spine", "mixamorig:Spine1", "mixamorig:Spine2", "mixamorig:LeftArm"]
    tgt = ["mixamorig7:Spine2", "mixamorig7:Hips", "mixamorig7:Spine1", "mixamorig7:Spine", "Extra"]
    assert map_joints(src, tgt) == {0: 3, 1: 0, 2: 2, 3: 1}


def test_map_cmu_onto_mixamo_goes_through_canonical_names():
    cmu = ["Hips", "LHipJoint", "LeftUpLeg", "LowerBack", "Spine", "Spine1", "Neck", "Neck1", "Head",
           "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand", "LThumb"]
    mix = ["mixamorig:Hips", "mixamorig:Spine", "mixamorig:Spine1", "mixamorig:Spine2", "mixamorig:Neck",
           "mixamorig:Head", "mixamorig:LeftShoulder", "mixamorig:LeftArm", "mixamorig:LeftHandThumb1",
           "mixamorig:LeftUpLeg", "mixamorig:LeftForeArm", "mixamorig:LeftHand"]
    m = {mix[t]: cmu[s] for t, s in map_joints(cmu, mix).items()}
    assert m["mixamorig:Spine"] == "LowerBack"  # not CMU "Spine", although the words match
    assert m["mixamorig:Spine1"] == "Spine"
    assert m["mixamorig:Spine2"] == "Spine1"  # CMU Spine1 is the chest
    assert m["mixamorig:LeftHandThumb1"] == "LThumb"
    assert m["mixamorig:LeftShoulder"] == "LeftShoulder" and m["mixamorig:LeftUpLeg"] == "LeftUpLeg"


def test_map_mocapbank_shoulder_is_the_upper_arm():
    mb = ["Hips", "Chest", "Chest2", "LeftCollar", "LeftShoulder", "LeftElbow", "LeftWrist", "Neck", "Head",
          "LeftHip", "LeftKnee", "LeftAnkle"]
    mix = ["mixamorig:Hips", "mixamorig:LeftShoulder", "mixamorig:LeftArm", "mixamorig:LeftForeArm",
           "mixamorig:LeftUpLeg", "mixamorig:LeftLeg", "mixamorig:Spine2"]
    m = {mix[t]: mb[s] for t, s in map_joints(mb, mix).items()}
    assert m == {"mixamorig:Hips": "Hips", "mixamorig:LeftShoulder": "LeftCollar",
                 "mixamorig:LeftArm": "LeftShoulder", "mixamorig:LeftForeArm": "LeftElbow",
                 "mixamorig:LeftUpLeg": "LeftHip", "mixamorig:LeftLeg": "LeftKnee", "mixamorig:Spine2": "Chest2"}


def test_map_blender_and_bandai_and_poser():
    robot = ["Hips", "Abdomen", "Torso", "Neck", "Head", "Shoulder.L", "UpperArm.L", "LowerArm.L",
             "UpperLeg.L", "LowerLeg.L", "Shoulder.R", "UpperArm.R"]
    bandai = ["joint_Root", "Hips", "Spine", "Chest", "Neck", "Head", "Shoulder_L", "UpperArm_L", "LowerArm_L",
              "Hand_L", "UpperLeg_L", "LowerLeg_L", "Foot_L", "Toes_L", "Shoulder_R", "UpperArm_R"]
    poser = ["hip", "abdomen", "chest", "neck", "head", "lCollar", "lShldr", "lForeArm", "lHand", "lThigh",
             "lShin", "rCollar", "rShldr"]
    assert detect_convention([normalize_joint_name(n) for n in robot]) == "blender"
    m = {robot[t]: bandai[s] for t, s in map_joints(bandai, robot).items()}
    assert m["Abdomen"] == "Spine" and m["Torso"] == "Chest" and m["UpperArm.L"] == "UpperArm_L"
    m = {robot[t]: poser[s] for t, s in map_joints(poser, robot).items()}
    assert m["Hips"] == "hip" and m["Torso"] == "chest" and m["UpperArm.L"] == "lShldr"
    assert m["Shoulder.R"] == "rCollar" and m["LowerLeg.L"] == "lShin"


def test_user_map_overrides_and_blocks():
    src, tgt = ["Hips", "Spine", "Chest"], ["Hips", "Spine", "Torso"]
    assert map_joints(src, tgt) == {0: 0, 1: 1}
    assert map_joints(src, tgt, {"Torso": "Chest", "Spine": None}) == {0: 0, 2: 2}
    assert map_joints(src, tgt, {"torso": "chest"}) == {0: 0, 1: 1, 2: 2}  # normalized names work too
    with pytest.raises(ConfigError, match="'Pelvis' does not exist"):
        map_joints(src, tgt, {"Pelvis": "Hips"})
    with pytest.raises(ConfigError, match="'Tail' does not exist"):
        map_joints(src, tgt, {"Torso": "Tail"})


def test_each_source_drives_one_target():
    m = map_joints(["Hips", "hips"], ["HIPS", "Hips", "mixamorig:Hips"])
    assert len(set(m.values())) == len(m)


def test_tables_have_unique_canonical_names_per_convention():
    synonyms = {("cmu", "l_index1"), ("cmu", "r_index1")}  # LFingers / LeftHandIndex1 variants
    for conv, table in CONVENTIONS.items():
        seen: dict[str, str] = {}
        for key, canon in table.items():
            if canon in seen and (conv, canon) not in synonyms:
                pytest.fail(f"{conv}: {key!r} and {seen[canon]!r} both map to {canon!r}")
            seen[canon] = key


@pytest.mark.parametrize("name, conv", [("mixamo_test_freebvh.bvh", "mixamo"), ("cmu_01_01.bvh", "cmu"),
                                        ("threejs_pirouette.bvh", "poser"), ("mocapbank_test.bvh", "mocapbank"),
                                        ("bandai1_bow_normal_001.bvh", "bandai")])
def test_detect_convention_of_real_clips(name, conv):
    m = read_bvh(realdata_file(name))
    assert detect_convention([normalize_joint_name(n) for n in m.joint_names]) == conv


# --- retargeting, synthetic ----------------------------------------------------------------

def test_identity_retarget_reproduces_the_clip():
    """Character = the clip's skeleton with its bind pose at frame 2 (non-trivial rotations)."""
    m = _human(6)
    ch = _character_from(m, _fk_world(m, slice(2, 3))[0])
    pose = retarget(m, ch, root="keep")
    got = pose_fk(ch, pose)
    _, want = chain_fk(m.parents, m.rotations, m.translations)
    # root "keep" moves the bind root (at frame 2's place) by the displacement since frame 0
    want = want - want[0, 0] + _fk_world(m, slice(2, 3))[0, 0, :3, 3]
    np.testing.assert_allclose(got, want, atol=1e-9)
    assert size_ratio(m, ch) == pytest.approx(1.0)


def test_t_pose_clip_drives_a_pose_character():
    """Bind arms 45 degrees down: the retargeted bones point where the clip's bones point."""
    m = _human(5, seed=1)
    world = _fk_world(m)[0].copy()  # T-pose
    for side, sign in (("Left", -1.0), ("Right", 1.0)):
        i = m.joint_names.index(f"{side}Arm")
        pivot = world[i, :3, 3].copy()
        rot = np.eye(4)
        rot[:3, :3] = quat_to_matrix(axis_angle_to_quat(np.array([0, 0, 1.0]), np.radians(45 * sign)))
        about = np.eye(4)
        about[:3, 3] = pivot
        sub = [i] + [j for j in range(m.n_joints) if _is_below(m.parents, j, i)]
        world[sub] = about @ rot @ np.linalg.inv(about) @ world[sub]
    hand = m.joint_names.index("LeftHand")
    assert world[hand, 1, 3] < world[m.joint_names.index("LeftArm"), 1, 3] - 30  # arms really down
    ch = _character_from(m, world)
    pose = retarget(m, ch)
    got = pose_fk(ch, pose)
    _, clip = chain_fk(m.parents, m.rotations, m.translations)
    for j, p in enumerate(m.parents):
        if p < 0:
            continue
        a = got[:, j] - got[:, p]
        b = clip[:, j] - clip[:, p]
        np.testing.assert_allclose(a, b, atol=1e-9, err_msg=m.joint_names[j])
    # frame 0 (T-pose) puts the A-pose character's arms horizontal
    assert abs(got[0, hand, 1] - got[0, m.joint_names.index("LeftArm"), 1]) < 1e-9


def _is_below(parents, j, anc) -> bool:
    while parents[j] >= 0:
        j = parents[j]
        if j == anc:
            return True
    return False


def test_unmapped_joints_keep_rest_and_children_stay_right():
    m = _human(4, seed=2)
    names = list(m.joint_names)
    names[names.index("LeftForeArm")] = "Gizmo"  # unknown to every table
    ch = _character_from(m, _fk_world(m)[0], names=names)
    gi = names.index("Gizmo")
    # the clip's own skeleton: the joint no name matches is matched to itself, unless blocked
    assert map_joints(m.joint_names, names, None, motion_rests(m), character_rests(ch))[gi] == gi
    pose = retarget(m, ch, joint_map={"Gizmo": None})
    np.testing.assert_allclose(np.abs(pose.rotations[:, gi, 0]), 1.0, atol=1e-12)  # identity delta
    got = pose_fk(ch, pose)
    _, clip = chain_fk(m.parents, m.rotations, m.translations)
    arm, hand = names.index("LeftArm"), names.index("LeftHand")
    # arm -> hand spans the unmapped (rigid) forearm: it points along the clip's arm -> hand line,
    # and the bones below the hand are the clip's
    d_clip = clip[:, hand] - clip[:, arm]
    d_got = got[:, hand] - got[:, arm]
    cos = np.sum(d_clip * d_got, -1) / np.linalg.norm(d_clip, axis=-1) / np.linalg.norm(d_got, axis=-1)
    np.testing.assert_allclose(cos, 1.0, atol=1e-9)
    for j in range(m.n_joints):
        if m.parents[j] == hand:
            np.testing.assert_allclose(got[:, j] - got[:, hand], clip[:, j] - clip[:, hand], atol=1e-9)


def test_scaled_armature_and_root_policies():
    """Mixamo-style 0.01 armature scale in ``base``; root 'keep' scales the displacement."""
    m = _human(5, seed=3)
    k = m.n_joints
    base = np.broadcast_to(trs_to_matrix(np.zeros(3), np.array([1.0, 0, 0, 0]), np.full(3, 0.01)), (k, 4, 4)).copy()
    world = base[0] @ _fk_world(m)[0]  # bind in meters
    ch = _character_from(m, world, base=base)
    drop = retarget(m, ch)
    np.testing.assert_array_equal(drop.root_translation, 0.0)
    keep = retarget(m, ch, root="keep", frames=[0, 3, 4])
    assert size_ratio(m, ch) == pytest.approx(0.01)
    _, clip = chain_fk(m.parents, m.rotations, m.translations)
    np.testing.assert_allclose(keep.root_translation, 0.01 * (clip[[0, 3, 4], 0] - clip[0, 0]), atol=1e-12)
    got = pose_fk(ch, keep)
    want = 0.01 * (clip[[0, 3, 4]] - clip[0, 0]) + world[0, :3, 3]
    np.testing.assert_allclose(got, want, atol=1e-9)


def test_degenerate_zero_pose_uses_frame_0():
    m = _human(3, seed=4)
    line = m.offsets.copy()
    line[1:] = np.abs(m.offsets[1:]).sum(axis=1, keepdims=True) * [1.0, 0.0, 0.0]  # every bone along +X
    bandai_like = Motion(name="line", joint_names=m.joint_names, parents=m.parents, offsets=line,
                         rotations=m.rotations, translations=m.translations, frame_time=m.frame_time)
    _, _, rule = clip_rest(bandai_like, range(m.n_joints))
    assert rule.startswith("frame 0")
    _, _, rule = clip_rest(m, range(m.n_joints))
    assert rule == "zero pose"
    assert is_degenerate_rest(np.array([[0, 0, 0], [1, 0, 0], [2, 1e-3, 0], [3, 0, 0]], float))
    assert not is_degenerate_rest(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float))


def test_bandai_clip_rest_rule():
    m = read_bvh(realdata_file("bandai1_bow_normal_001.bvh"))
    assert clip_rest(m, range(1, m.n_joints))[2].startswith("frame 0")
    cmu = read_bvh(realdata_file("cmu_walk_delfem2.bvh"))
    assert clip_rest(cmu, range(cmu.n_joints))[2] == "zero pose"


def test_retarget_errors():
    m = _human(3)
    ch = _character_from(m, _fk_world(m)[0])
    other = parse_bvh(SMALL.replace("Hips", "Pelvis").replace("Spine", "Tail").replace("LeftLeg", "Fin"))
    with pytest.raises(RetargetError, match="no joint of clip"):
        retarget(other, ch)
    with pytest.raises(RetargetError, match="frames must be integers in 0..2"):
        retarget(m, ch, frames=[0, 3])
    with pytest.raises(RetargetError, match="frames must be integers"):
        retarget(m, ch, frames=[0.5])
    with pytest.raises(ConfigError, match="root must be"):
        retarget(m, ch, root="walk")
    with pytest.raises(ConfigError, match="rest_frame"):
        retarget(m, ch, rest_frame=9)
    pose = retarget(m, ch, frames=[])
    assert pose.rotations.shape == (0, ch.n_joints, 4)


def test_pose_fk_helper_matches_skinning():
    skinning = pytest.importorskip("datagen.geometry.skinning", reason="skinning module not present")
    m = _human(3, seed=5)
    ch = _character_from(m, _fk_world(m, slice(1, 2))[0])
    pose = retarget(m, ch, root="keep")
    np.testing.assert_allclose(skinning.character_pose_globals(ch, pose)[..., :3, 3], pose_fk(ch, pose),
                               atol=1e-9)


# --- acceptance on real data -----------------------------------------------------------------

def _reference(ch: Character, mapping: dict[int, int], clip_p: np.ndarray) -> dict[int, np.ndarray]:
    """The clip's FK "scaled to the character": the clip's bone directions along the character's
    mapped tree, each with the character's bind bone length; the topmost mapped joint at 0.
    (Uniform scaling cannot be the reference: delfem2's forearms are 0.7 of the CMU clip's.)"""
    bind_p = ch.bind_global[:, :3, 3]
    out: dict[int, np.ndarray] = {}
    for j in sorted(mapping):
        a = ch.parents[j]
        while a >= 0 and a not in mapping:
            a = ch.parents[a]
        if a < 0:
            out[j] = np.zeros((len(clip_p), 3))
            continue
        d = clip_p[:, mapping[j]] - clip_p[:, mapping[a]]  # (t, 3)
        n = np.linalg.norm(d, axis=-1, keepdims=True)
        out[j] = out[a] + d / np.maximum(n, 1e-12) * np.linalg.norm(bind_p[j] - bind_p[a])
    return out


@pytest.mark.parametrize("character, clip, step", [
    ("Xbot.glb", "mixamo_test_freebvh.bvh", 1), ("Soldier.glb", "mixamo_test_freebvh.bvh", 1),
    ("delfem2_rig_transfer_from_bvh.glb", "cmu_01_01.bvh", 10),
    ("delfem2_rig_transfer_from_bvh.glb", "cmu_walk_delfem2.bvh", 2),
    ("delfem2_rig_transfer_from_bvh.glb", "dme_example_cmuskel.bvh", 2)])
def test_acceptance_joint_positions_within_2_percent(character, clip, step):
    loader = pytest.importorskip("datagen.assets.loader", reason="character loader not present")
    ch = loader.load_character(realdata_file(character))
    m = read_bvh(realdata_file(clip))
    mapping = map_joints(m.joint_names, ch.joint_names)
    assert len(mapping) >= min(ch.n_joints, m.n_joints) - 20
    frames = np.arange(0, m.n_frames, step)
    pose = retarget(m, ch, frames=frames, root="keep")
    got = pose_fk(ch, pose)
    _, clip_p = chain_fk(m.parents, m.rotations[frames], m.translations[frames])
    ref = _reference(ch, mapping, clip_p)
    top = min(ref)
    height = float(np.ptp(ch.vertices[:, 1]))
    err = max(float(np.linalg.norm(got[:, j] - got[:, top] - ref[j], axis=-1).max()) for j in ref)
    assert err <= 0.02 * height, f"{character} <- {clip}: {100 * err / height:.2f} % of the height"
    # root 'keep': the character's pelvis travels like the clip's, scaled
    ratio = size_ratio(m, ch)
    s = mapping[top]
    np.testing.assert_allclose(got[:, top] - got[0, top], (clip_p[:, s] - clip_p[0, s]) * ratio,
                               atol=1e-6 * height)
