"""Partial humanoids mapped name-free (``humanoid.find_humanoid``): a rig places the joints it has
(an arm of two joints without a hand, fingers on one side only, no neck, an extra root), shared
clips drive what is placed, and what is not placed keeps its rest rotation and is listed by
``datagen inspect``.

The synthetic robot is the issue's: 18 unnamed joints of rigid blocks, arms of two joints each
(upper arm and forearm), a hand with three finger joints on the left and no hand joint on the
right, no neck, no toe joints, straight knees. Its placed bones are compared with the same clip
retargeted onto the same body with Mixamo names and a right hand (a fully named humanoid)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from datagen.assets.bvh import chain_fk, read_bvh
from datagen.assets.character import Character
from datagen.assets.gltf_write import encode_skinned_glb
from datagen.assets.humanoid import CORE, find_humanoid
from datagen.assets.loader import load_character
from datagen.assets.retarget import (UNMAPPED, build_map, character_rests, humanoid_labels, retarget,
                                     skin_centres)
from datagen.cli import main
from datagen.geometry.skinning import bind_local_matrices, character_pose_globals
from datagen.geometry.transforms import quat_to_matrix
from tests.conftest import realdata_file

# role, parent role, joint position (Y up, facing +Z, left = +X), block (from, to, half width)
_R = (0.72, 1.42, 0.0)  # where the right hand would be: the end of the right forearm block
ROBOT = [
    ("hips", None, (0, 1.00, 0), ((0, 0.94, 0), (0, 1.10, 0), 0.11)),
    ("spine", "hips", (0, 1.12, 0), ((0, 1.12, 0), (0, 1.29, 0), 0.09)),
    ("chest", "spine", (0, 1.30, 0), ((0, 1.30, 0), (0, 1.47, 0), 0.12)),
    ("head", "chest", (0, 1.55, 0), ((0, 1.55, 0), (0, 1.75, 0), 0.08)),
    ("l_thigh", "hips", (0.10, 0.95, 0), ((0.10, 0.95, 0), (0.10, 0.52, 0), 0.05)),
    ("l_shin", "l_thigh", (0.10, 0.52, 0), ((0.10, 0.52, 0), (0.10, 0.09, 0), 0.045)),
    ("l_foot", "l_shin", (0.10, 0.09, 0), ((0.10, 0.05, -0.03), (0.10, 0.05, 0.16), 0.04)),
    ("r_thigh", "hips", (-0.10, 0.95, 0), ((-0.10, 0.95, 0), (-0.10, 0.52, 0), 0.05)),
    ("r_shin", "r_thigh", (-0.10, 0.52, 0), ((-0.10, 0.52, 0), (-0.10, 0.09, 0), 0.045)),
    ("r_foot", "r_shin", (-0.10, 0.09, 0), ((-0.10, 0.05, -0.03), (-0.10, 0.05, 0.16), 0.04)),
    ("l_upperarm", "chest", (0.20, 1.42, 0), ((0.20, 1.42, 0), (0.47, 1.42, 0), 0.04)),
    ("l_forearm", "l_upperarm", (0.47, 1.42, 0), ((0.47, 1.42, 0), (0.72, 1.42, 0), 0.035)),
    ("l_hand", "l_forearm", (0.72, 1.42, 0), ((0.72, 1.42, 0), (0.77, 1.42, 0), 0.03)),
    ("l_thumb1", "l_hand", (0.76, 1.42, 0.05), ((0.76, 1.42, 0.05), (0.785, 1.42, 0.08), 0.01)),
    ("l_index1", "l_hand", (0.80, 1.42, 0.015), ((0.80, 1.42, 0.015), (0.84, 1.42, 0.02), 0.01)),
    ("l_middle1", "l_hand", (0.80, 1.42, -0.02), ((0.80, 1.42, -0.02), (0.84, 1.42, -0.025), 0.01)),
    ("r_upperarm", "chest", (-0.20, 1.42, 0), ((-0.20, 1.42, 0), (-0.47, 1.42, 0), 0.04)),
    ("r_forearm", "r_upperarm", (-0.47, 1.42, 0), ((-0.47, 1.42, 0), (-_R[0], _R[1], 0), 0.035)),
]
RIGHT_HAND = ("r_hand", "r_forearm", (-_R[0], _R[1], 0), ((-_R[0], _R[1], 0), (-0.77, 1.42, 0), 0.03))
EXTRA_ROOT = ("root", None, (0, 0, 0), None)
MIXAMO = {"hips": "Hips", "spine": "Spine", "chest": "Spine2", "head": "Head", "l_thigh": "LeftUpLeg",
          "l_shin": "LeftLeg", "l_foot": "LeftFoot", "l_upperarm": "LeftArm", "l_forearm": "LeftForeArm",
          "l_hand": "LeftHand", "l_thumb1": "LeftHandThumb1", "l_index1": "LeftHandIndex1",
          "l_middle1": "LeftHandMiddle1", "r_hand": "RightHand"}
MIXAMO |= {f"r_{k[2:]}": v.replace("Left", "Right") for k, v in MIXAMO.items() if k.startswith("l_")}
CLIPS = ["cmu_01_01.bvh", "mixamo_test_freebvh.bvh"]


def _box(a, b, r) -> tuple[np.ndarray, np.ndarray]:
    """A box of half width ``r`` around the segment a -> b: vertices (8, 3), faces (12, 3)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    d = (b - a) / np.linalg.norm(b - a)
    e = np.cross(d, [0.0, 0.0, 1.0] if abs(d[2]) < 0.9 else [1.0, 0.0, 0.0])
    e /= np.linalg.norm(e)
    f = np.cross(d, e)
    v = np.array([p + r * (sx * e + sy * f) for p in (a, b) for sx in (-1, 1) for sy in (-1, 1)])
    faces = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                      [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    return v, faces


def robot_glb(path, spec, names) -> tuple[Character, list[str]]:
    """Write the rigid-block robot ``spec`` ([(role, parent role, position, block or None)]) with
    joint ``names`` as a GLB (``gltf_write``), load it back: the character and the role of each
    of its joints (the reader orders joints its own way)."""
    roles = [s[0] for s in spec]
    parents = np.array([-1 if s[1] is None else roles.index(s[1]) for s in spec])
    pos = np.array([s[2] for s in spec], dtype=float)
    verts, faces, joints = [], [], []
    for j, (_, _, _, block) in enumerate(spec):
        if block is None:
            continue
        v, f = _box(*block)
        faces.append(f + sum(len(x) for x in verts))
        verts.append(v)
        joints.append(np.full(len(v), j))
    v, f, sj = np.concatenate(verts), np.concatenate(faces), np.concatenate(joints)
    centre = np.repeat([x.mean(axis=0) for x in verts], 8, axis=0)
    normals = (v - centre) / np.linalg.norm(v - centre, axis=1, keepdims=True)
    bind = np.broadcast_to(np.eye(4), (len(spec), 4, 4)).copy()
    bind[:, :3, 3] = pos
    local_t = pos - np.where((parents >= 0)[:, None], pos[np.maximum(parents, 0)], 0.0)
    path.write_bytes(encode_skinned_glb(
        vertices=v, normals=normals, faces=f, joint_names=names, parents=parents, translations=local_t,
        rotations=np.tile([1.0, 0, 0, 0], (len(spec), 1)), scales=np.ones((len(spec), 3)),
        inverse_bind=np.linalg.inv(bind), skin_joints=np.stack([sj] + [np.zeros_like(sj)] * 3, axis=1),
        skin_weights=np.stack([np.ones(len(sj))] + [np.zeros(len(sj))] * 3, axis=1)))
    ch = load_character(path)
    return ch, [spec[n][0] for n in ch.joint_nodes]


@pytest.fixture(scope="module")
def robots(tmp_path_factory):
    """{"robot": the issue's unnamed 18-joint robot, "rooted": the same under an extra root joint,
    "named": the same body with Mixamo names and a right hand}, and each one's roles."""
    d = tmp_path_factory.mktemp("robots")
    out = {}
    for key, spec, names in (
            ("robot", ROBOT, [f"j{i}" for i in range(len(ROBOT))]),
            ("rooted", [EXTRA_ROOT] + [(r, p or "root", x, b) for r, p, x, b in ROBOT],
             [f"j{i}" for i in range(len(ROBOT) + 1)]),
            ("named", ROBOT + [RIGHT_HAND], [f"mixamorig:{MIXAMO[s[0]]}" for s in ROBOT + [RIGHT_HAND]])):
        out[key] = robot_glb(d / f"{key}.glb", spec, names)
    return out


def _by_shape(ch) -> dict[str, int]:
    lab = humanoid_labels(ch.joint_names, character_rests(ch))
    assert lab.reason is None, lab.reason
    return {c: j for j, c in enumerate(lab.canonical) if c}


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angles (degrees) between vectors a and b (..., 3)."""
    cos = np.sum(a * b, -1) / np.linalg.norm(a, axis=-1) / np.linalg.norm(b, axis=-1)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


# --- the robot ---------------------------------------------------------------------------------

@pytest.mark.parametrize("key", ["robot", "rooted"])
def test_robot_maps_what_it_has(robots, key):
    ch, roles = robots[key]
    assert ch.n_joints == len(ROBOT) + (key == "rooted") and ch.report["naming"] == "other"
    lab = humanoid_labels(ch.joint_names, character_rests(ch))
    got = {c: j for j, c in enumerate(lab.canonical) if c}
    want = {r: roles.index(r) for r in roles if r != "root"}  # every joint but the extra root, as built
    assert lab.reason is None and got == want and set(lab.by) <= {"shape", None}
    assert lab.missing == ("r_hand",)


def test_robot_facing_comes_from_the_feet_mesh(robots):
    """No toe joints, straight knees, nothing on the head: the joints alone cannot tell left from
    right; the foot blocks reaching forward of the ankles can (and mirrored, they swap sides)."""
    ch, roles = robots["robot"]
    rest = character_rests(ch)[0]
    assert "left and right are unknown" in find_humanoid(rest.parents, rest.positions, rest.up, rest.active).reason
    labels = find_humanoid(*rest).labels
    assert labels["l_forearm"] == roles.index("l_forearm") and labels["l_thumb1"] == roles.index("l_thumb1")
    flip = np.array([1.0, 1.0, -1.0])  # the feet reach backward now: it faces -Z, its left is -X
    back = find_humanoid(rest.parents, rest.positions * flip, rest.up, rest.active, rest.skin * flip).labels
    swap = {"l": "r", "r": "l"}
    assert back == {(swap[c[0]] + c[1:] if c[:2] in ("l_", "r_") else c): j for c, j in labels.items()}
    assert np.allclose(skin_centres(ch)[roles.index("l_foot")], [0.10, 0.05, 0.065])


@pytest.mark.parametrize("clip", CLIPS)
def test_shared_clip_drives_the_robot_like_a_named_humanoid(robots, clip):
    """Each placed bone of the robot points where the same bone of the named humanoid points
    under the same clip; the limb bones point exactly where the clip's bones do; the right
    forearm (no hand joint) turns as the clip's forearm; unplaced joints keep their rest."""
    m = read_bvh(realdata_file(clip))
    frames = np.arange(0, m.n_frames, max(1, m.n_frames // 30))
    robot, roles = robots["robot"]
    named, nroles = robots["named"]
    g_r = character_pose_globals(robot, retarget(m, robot, frames=frames))  # (t, k, 4, 4)
    g_n = character_pose_globals(named, retarget(m, named, frames=frames))
    pos_r, pos_n = g_r[..., :3, 3], g_n[..., :3, 3]
    errors = {}
    for j, role in enumerate(roles):
        p = robot.parents[j]
        if p < 0:
            continue
        a, b = nroles.index(roles[p]), nroles.index(role)
        errors[f"{roles[p]}->{role}"] = _angle_deg(pos_r[:, j] - pos_r[:, p], pos_n[:, b] - pos_n[:, a]).max()
    fore = roles.index("r_forearm")
    bone = np.array(_R) * [-1, 1, 1] - robot.bind_global[fore, :3, 3]  # the forearm block's axis at bind
    d_r = g_r[:, fore, :3, :3] @ bone
    d_n = pos_n[:, nroles.index("r_hand")] - pos_n[:, nroles.index("r_forearm")]
    errors["r_forearm->(hand)"] = _angle_deg(d_r, d_n).max()
    worst = max(errors, key=errors.get)
    print(f"\n{clip}: robot bones vs the named humanoid's, max {errors[worst]:.3g} deg at {worst}")
    assert errors[worst] < 1e-3, (clip, worst, errors[worst])

    src = {c: j for j, c in enumerate(humanoid_labels(m.joint_names).canonical) if c}
    _, clip_p = chain_fk(m.parents, m.rotations[frames], m.translations[frames])
    for s in "lr":
        bones = (("upperarm", "forearm"), ("thigh", "shin"), ("shin", "foot")) + ((("forearm", "hand"),) * (s == "l"))
        for a, b in bones:
            d_ch = pos_r[:, roles.index(f"{s}_{b}")] - pos_r[:, roles.index(f"{s}_{a}")]
            d_clip = clip_p[:, src[f"{s}_{b}"]] - clip_p[:, src[f"{s}_{a}"]]
            assert _angle_deg(d_ch, d_clip).max() < 0.01, (clip, s, a, b)
    d_clip = clip_p[:, src["r_hand"]] - clip_p[:, src["r_forearm"]]  # its bone follows the clip's forearm
    assert _angle_deg(d_r, d_clip).max() < 0.01, clip

    rmap = build_map(m, robot)
    unplaced = [roles[j] for j in np.flatnonzero(rmap.mode == UNMAPPED)]
    assert unplaced == (["l_middle1"] if clip.startswith("cmu") else [])  # CMU hands: a thumb and one finger
    for role in unplaced:
        j = roles.index(role)
        rest_local = bind_local_matrices(robot)[j, :3, :3]
        got_local = np.linalg.solve(g_r[:, robot.parents[j], :3, :3], g_r[:, j, :3, :3])
        assert np.allclose(got_local, rest_local, atol=1e-12)


def test_extra_root_stays_at_rest(robots):
    m = read_bvh(realdata_file("cmu_01_01.bvh"))
    ch, roles = robots["rooted"]
    pose = retarget(m, ch, frames=np.arange(0, m.n_frames, 50))
    root = roles.index("root")
    assert np.allclose(pose.rotations[:, root], [1.0, 0, 0, 0])
    assert not np.allclose(pose.rotations[:, roles.index("hips")], [1.0, 0, 0, 0])  # the hips under it move


@pytest.mark.parametrize("clip", ["cmu_walk_delfem2.bvh", "mocapbank_test.bvh", "threejs_pirouette.bvh",
                                  "dme_example_cmuskel.bvh", "bandai1_kick_normal_001.bvh"])
def test_every_shared_humanoid_clip_drives_the_robot(robots, clip):
    """Before: "an arm chain has no joint for the elbow" and no joint of any clip mapped."""
    m = read_bvh(realdata_file(clip))
    ch, roles = robots["robot"]
    rmap = build_map(m, ch)
    core = [r for r in CORE if r in roles]
    assert all(rmap.source[roles.index(r)] >= 0 for r in core), clip
    pose = retarget(m, ch, frames=[0, m.n_frames - 1])
    assert np.isfinite(pose.rotations).all()


def test_inspect_lists_what_stays_unplaced(robots, capsys):
    for key, unlabelled in (("robot", []), ("rooted", ["j0"])):
        ch, roles = robots[key]
        assert main(["inspect", "--json", ch.source]) == 0
        h = json.loads(capsys.readouterr().out)["humanoid"]
        assert h["not_placed"] == ["r_hand"] and h["shape_refused"] is None
        assert h["unlabelled"] == unlabelled
        assert h["joints"]["r_forearm"] == ch.joint_names[roles.index("r_forearm")]
        assert main(["inspect", ch.source]) == 0
        out = capsys.readouterr().out
        assert "not placed: r_hand" in out and "shape refused" not in out
        assert (f"unlabelled (kept at rest): {', '.join(unlabelled)}" in out) == bool(unlabelled)


# --- a real character, names stripped, hands removed -------------------------------------------

def _strip_hands(ch: Character) -> tuple[Character, np.ndarray]:
    """``ch`` with every joint renamed ``j<i>`` and both hand subtrees (the hands and the joints
    below them) deleted, their skin weights moved to the forearms; and the kept joints' indices
    in ``ch``."""
    names = ch.joint_names
    drop = np.zeros(ch.n_joints, dtype=bool)
    to = np.arange(ch.n_joints)
    for side in ("Left", "Right"):
        hand, fore = names.index(f"mixamorig:{side}Hand"), names.index(f"mixamorig:{side}ForeArm")
        for j in range(ch.n_joints):
            a = j
            while a >= 0 and a != hand:
                a = ch.parents[a]
            if a == hand:
                drop[j], to[j] = True, fore
    keep = np.flatnonzero(~drop)
    new = np.full(ch.n_joints, -1)
    new[keep] = np.arange(len(keep))
    sj = new[to[ch.skin_joints]].astype(np.int32)
    parents = np.where(ch.parents[keep] >= 0, new[np.maximum(ch.parents[keep], 0)], -1).astype(np.int32)
    cut = dataclasses.replace(
        ch, joint_names=[f"j{i}" for i in range(len(keep))], parents=parents,
        bind_global=ch.bind_global[keep], inverse_bind=ch.inverse_bind[keep], skin_joints=sj,
        rest_translation=ch.rest_translation[keep], rest_rotation=ch.rest_rotation[keep],
        rest_scale=ch.rest_scale[keep], base=ch.base[keep], joint_nodes=ch.joint_nodes[keep])
    return cut, keep


@pytest.mark.parametrize("clip", CLIPS)
def test_xbot_without_names_and_hands_follows_the_named_original(clip):
    ch = load_character(realdata_file("Xbot.glb"))
    cut, keep = _strip_hands(ch)
    assert ch.n_joints == 67 and cut.n_joints == 25  # 2 x (hand + 5 fingers x 4) gone
    named = _by_shape(ch) | {c: j for j, c in enumerate(humanoid_labels(ch.joint_names).canonical) if c}
    got = _by_shape(cut)
    assert humanoid_labels(cut.joint_names, character_rests(cut)).missing == ("l_hand", "r_hand")
    assert {c: int(keep[j]) for c, j in got.items()} == {c: j for c, j in named.items() if c in got}
    for c in ("hips", "spine", "spine1", "chest", "neck", "head", "l_clavicle", "r_clavicle", "l_upperarm",
              "r_forearm", "l_thigh", "r_shin", "l_foot", "r_toe"):
        assert c in got, c

    m = read_bvh(realdata_file(clip))
    frames = np.arange(0, m.n_frames, max(1, m.n_frames // 30))
    g_o = character_pose_globals(ch, retarget(m, ch, frames=frames))
    pose = retarget(m, cut, frames=frames)
    g_c = character_pose_globals(cut, pose)
    rmap = build_map(m, cut)
    placed = np.flatnonzero(rmap.mode != UNMAPPED)
    unplaced = np.flatnonzero(rmap.mode == UNMAPPED)  # the unweighted ends: head top, eyes, toe ends
    assert sorted(ch.joint_names[keep[j]].split(":")[1] for j in unplaced) == [
        "HeadTop_End", "LeftEye", "LeftToe_End", "RightEye", "RightToe_End"]
    assert np.allclose(pose.rotations[:, unplaced], [1.0, 0, 0, 0])  # at their rest local rotation
    errors = {}
    for j in placed:
        kids = [c for c in np.flatnonzero(cut.parents == j) if c in placed]
        for c in kids:
            d_c = g_c[:, c, :3, 3] - g_c[:, j, :3, 3]
            d_o = g_o[:, keep[c], :3, 3] - g_o[:, keep[j], :3, 3]
            errors[(ch.joint_names[keep[j]], ch.joint_names[keep[c]])] = _angle_deg(d_c, d_o).max()
    for side in ("Left", "Right"):  # the forearms: their bone to where the hand was
        fore, hand = ch.joint_index(f"mixamorig:{side}ForeArm"), ch.joint_index(f"mixamorig:{side}Hand")
        j = int(np.flatnonzero(keep == fore)[0])
        bone = np.linalg.solve(ch.bind_global[fore, :3, :3], ch.bind_global[hand, :3, 3] - ch.bind_global[fore, :3, 3])
        d_c = g_c[:, j, :3, :3] @ bone
        d_o = g_o[:, hand, :3, 3] - g_o[:, fore, :3, 3]
        errors[(f"mixamorig:{side}ForeArm", "(hand)")] = _angle_deg(d_c, d_o).max()
    worst = max(errors, key=errors.get)
    print(f"\n{clip}: {len(placed)} of {cut.n_joints} joints placed; max bone direction error "
          f"{errors[worst]:.3g} deg at {worst}; others <= {sorted(errors.values())[-2]:.3g} deg")
    assert errors[worst] < XBOT_TOLERANCE_DEG, (clip, worst, errors[worst])


XBOT_TOLERANCE_DEG = 0.01


def test_the_robot_gets_pairs_from_shared_bvh_clips(robots, tmp_path, monkeypatch):
    """The issue's acceptance in a build: the unnamed robot and two shared BVH clips (no clip of
    its own) give pairs, none failed, and the shards validate."""
    import pyarrow.parquet as pq

    from datagen.shards.writer import FAILURES_PATH

    monkeypatch.setenv("DATAGEN_CACHE", str(tmp_path / "cache"))
    clips = [realdata_file(c) for c in ("cmu_walk_delfem2.bvh", "mixamo_test_freebvh.bvh")]
    m = tmp_path / "m.toml"
    m.write_text(f"""[dataset]
seed = 3
[characters]
globs = ["{robots["robot"][0].source}"]
[motions]
globs = {json.dumps([str(c) for c in clips])}
[splits.train]
[pairs]
targets_per_source = 2
source_frames = {{ mode = "stride", count = 1, stride = 40, start = 10 }}
[geometry]
n_points = 2048
n_anchors = 256
n_completion = 64
""")
    out = tmp_path / "out"
    assert main(["build", str(m), "--out", str(out), "--quiet"]) == 0
    assert main(["validate", str(out)]) == 0
    ids = [pid for f in out.glob("train/*.parquet") for row in pq.read_table(f, columns=["pair_id"])["pair_id"].to_pylist()
           for pid in row]
    assert len(ids) >= 4 and {pid.split("|")[1].split(":")[0] for pid in ids} >= {c.name for c in clips}
    assert pq.read_table(out / FAILURES_PATH).num_rows == 0
