"""Animation clips (assets/clips.py): the glTF decoder against hand-computed values of the spec's
interpolations, hostile animations, the FBX take sampler, and real characters posed by their own
clips against Blender's evaluated animation (../shared/oracle/anim)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from datagen.assets.clips import (ClipInfo, clip_motion, clip_pose, find_clip, key_rate, merge_times, read_clip_file,
                                  sample_clip, split_clip_ref)
from datagen.assets.loader import load_character
from datagen.errors import AssetFormatError, MotionError, RetargetError
from datagen.geometry.skinning import character_pose_globals, dqs, lbs, skin_matrices
from datagen.geometry.transforms import quat_mul, trs_to_matrix

from conftest import ORACLE, realdata_file
from test_gltf import Gltf

ANIM = ORACLE / "anim"


# --- a synthetic animated strip ----------------------------------------------------------------------
def _zrot(deg: float) -> list[float]:
    """glTF xyzw quaternion of a rotation about +Z."""
    h = np.radians(deg) / 2
    return [0.0, 0.0, float(np.sin(h)), float(np.cos(h))]


A0, B0 = np.array([0.1, 0.2, 0.3]), np.array([-0.2, 0.4, 0.1])  # out-tangent of key 0, in-tangent of key 1
V0, V1 = np.array([1.0, 1.0, 1.0]), np.array([2.0, 1.5, 0.5])


def animated(names=("walk", "", "walk", "7")) -> Gltf:
    """The 2-joint strip of test_gltf with animations: the first holds a LINEAR rotation (tip), a
    STEP translation (root), a CUBICSPLINE scale (tip) and a morph-weight channel."""
    g = Gltf()
    f32 = np.float32
    t3 = g.add(np.array([[0.0], [1.0], [2.0]], f32), 5126, "SCALAR")
    t2 = g.add(np.array([[0.0], [2.0]], f32), 5126, "SCALAR")
    rot = g.add(np.array([_zrot(0), _zrot(90), _zrot(180)], f32), 5126, "VEC4")
    step = g.add(np.array([[0, 0, 0], [1, 0, 0]], f32), 5126, "VEC3")
    cubic = g.add(np.array([np.zeros(3), V0, A0, B0, V1, np.zeros(3)], f32), 5126, "VEC3")
    weights = g.add(np.array([[0.0], [1.0]], f32), 5126, "SCALAR")
    t01 = g.add(np.array([[0.0], [1.0]], f32), 5126, "SCALAR")
    first = {"name": names[0],
             "samplers": [{"input": t3, "output": rot}, {"input": t01, "output": step, "interpolation": "STEP"},
                          {"input": t2, "output": cubic, "interpolation": "CUBICSPLINE"},
                          {"input": t2, "output": weights}],
             "channels": [{"sampler": 0, "target": {"node": 2, "path": "rotation"}},
                          {"sampler": 1, "target": {"node": 1, "path": "translation"}},
                          {"sampler": 2, "target": {"node": 2, "path": "scale"}},
                          {"sampler": 3, "target": {"node": 0, "path": "weights"}}]}
    g.doc["animations"] = [first] + [
        {"name": n, "samplers": [{"input": t3, "output": rot}], "channels": [{"sampler": 0, "target": {
            "node": 2, "path": "rotation"}}]} for n in names[1:]]
    for a in g.doc["animations"]:
        if not a["name"]:
            del a["name"]
    return g


def _angle_z(m: np.ndarray) -> float:
    return float(np.degrees(np.arctan2(m[1, 0], m[0, 0])))


def test_gltf_clips_listed_with_ids_keys_and_ignored_channels(tmp_path):
    animated().glb(tmp_path / "a.glb")
    f = read_clip_file(tmp_path / "a.glb")
    assert f.format == "glb" and f.joint_names == ["root", "tip"] and list(f.parents) == [-1, 0]
    assert [c.ident for c in f.clips] == ["0", "1", "2", "3"]  # duplicate, unnamed, duplicate, digits: indices
    c = f.clips[0]
    assert (c.name, c.start, c.end, c.keys, c.joints) == ("walk", 0.0, 2.0, 3, 2)
    assert c.key_rate == 1.0 and c.n_frames() == 3 and c.ignored == {"weights": 1}
    assert c.n_frames(10) == 21 and np.allclose(c.frame_times([0, 5, 20], 10), [0.0, 0.5, 2.0])
    named = animated(("walk", "run", "", "x#y"))
    named.glb(tmp_path / "b.glb")
    clips = read_clip_file(tmp_path / "b.glb").clips
    assert [c.ident for c in clips] == ["walk", "run", "2", "x#y"]
    assert find_clip(clips, "run", "b").index == 1 and find_clip(clips, "2", "b").index == 2
    assert find_clip(clips, "0", "b").index == 0 and find_clip(clips, None, "b").index == 0
    with pytest.raises(MotionError, match="no clip 'jump'; the file has 4 clip"):
        find_clip(clips, "jump", "b")


def test_gltf_interpolation_follows_the_spec(tmp_path):
    animated(("walk", "run", "", "z")).glb(tmp_path / "a.glb")
    s = sample_clip(tmp_path / "a.glb", "walk", times=[-1.0, 0.0, 0.5, 1.0, 1.5, 2.0, 9.0])
    root, tip = s.world[:, 0], s.world[:, 1]  # (t, 4, 4)
    # STEP translation of the root: the earlier key holds until the next one
    assert np.allclose(root[:, 0, 3], [0, 0, 0, 1, 1, 1, 1])
    # LINEAR rotation of the tip: slerp, held outside the key range
    assert np.allclose([_angle_z(m[:3, :3] / np.linalg.norm(m[:3, 0])) for m in tip], [0, 0, 45, 90, 135, 180, 180],
                       atol=1e-5)
    # CUBICSPLINE scale: Hermite on the in/out tangents times the key interval (td = 2); at s = 0.5
    # p = 0.5 v0 + 0.125 td b0 + 0.5 v1 - 0.125 td a1
    mid = sample_clip(tmp_path / "a.glb", "walk", times=[1.0]).world[0, 1]
    expect = 0.5 * V0 + 0.25 * A0 + 0.5 * V1 - 0.25 * B0
    assert np.allclose(np.linalg.norm(mid[:3, :3], axis=0), expect, atol=1e-6)
    ends = sample_clip(tmp_path / "a.glb", "walk", times=[0.0, 2.0]).world[:, 1]
    assert np.allclose(np.linalg.norm(ends[:, :3, :3], axis=1), [V0, V1], atol=1e-6)
    # the joint world transform is the scene graph's, at frame 2 of 2 fps = 1 s: root T(1, 0, 0) @ T(0, 1, 0) R S
    q = np.array([np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)])
    want = trs_to_matrix(np.array([1.0, 0, 0]), np.array([1.0, 0, 0, 0]), np.ones(3)) @ trs_to_matrix(
        np.array([0, 1.0, 0]), q, expect)
    assert np.allclose(sample_clip(tmp_path / "a.glb", "0", frames=[2], fps=2).world[0, 1], want, atol=1e-6)


def test_slerp_takes_the_shorter_arc(tmp_path):
    g = animated(("walk", "run", "b", "c"))
    rot = g.doc["animations"][1]["samplers"][0]
    q = np.array([_zrot(0), [-x for x in _zrot(90)], _zrot(180)], np.float32)  # key 1 written as -q
    rot["output"] = g.add(q, 5126, "VEC4")
    g.glb(tmp_path / "a.glb")
    tip = sample_clip(tmp_path / "a.glb", "run", times=[0.5, 1.5]).world[:, 1]
    assert np.allclose([_angle_z(m[:3, :3]) for m in tip], [45, 135], atol=1e-5)


def test_normalized_integer_rotations_decode(tmp_path):
    g = animated(("walk", "run", "b", "c"))
    q = np.round(np.array([_zrot(0), _zrot(90), _zrot(180)]) * 32767).astype(np.int16)
    g.doc["animations"][1]["samplers"][0]["output"] = g.add(q, 5122, "VEC4", normalized=True)
    g.glb(tmp_path / "a.glb")
    tip = sample_clip(tmp_path / "a.glb", "run", times=[1.0]).world[0, 1]
    assert abs(_angle_z(tip[:3, :3]) - 90) < 1e-3


def _break(tmp_path, edit, *words, cls=AssetFormatError):
    g = animated(("walk", "run", "b", "c"))
    edit(g)
    g.glb(tmp_path / "bad.glb")
    with pytest.raises(cls) as e:
        sample_clip(tmp_path / "bad.glb", "walk", frames=[0])
    for w in words:
        assert w in str(e.value), str(e.value)
    assert "bad.glb" in str(e.value)


def _sampler(g, i=0):
    return g.doc["animations"][0]["samplers"][i]


@pytest.mark.parametrize("edit, words", [
    (lambda g: _sampler(g).update(input=g.add(np.array([[0.0], [2.0], [1.0]], np.float32), 5126, "SCALAR")),
     ["key times decrease at key 2"]),
    (lambda g: _sampler(g).update(input=g.add(np.array([[0.0], [np.nan], [1.0]], np.float32), 5126, "SCALAR")),
     ["NaN or infinite key times"]),
    (lambda g: _sampler(g).update(output=g.add(np.full((3, 4), np.inf, np.float32), 5126, "VEC4")),
     ["NaN or infinite values"]),
    (lambda g: _sampler(g).update(output=g.add(np.zeros((2, 4), np.float32), 5126, "VEC4")),
     ["has 2 outputs", "expected 3 of 4"]),
    (lambda g: _sampler(g).update(output=g.add(np.zeros((3, 4), np.float32), 5126, "VEC4")),
     ["zero rotation quaternion"]),
    (lambda g: _sampler(g, 2).update(input=g.add(np.array([[0.0]], np.float32), 5126, "SCALAR")),
     ["CUBICSPLINE with 1 key"]),
    (lambda g: _sampler(g).update(interpolation="CATMULLROMSPLINE"), ["interpolation is 'CATMULLROMSPLINE'"]),
    (lambda g: _sampler(g).update(input=g.add(np.array([[0], [1], [2]], np.uint8), 5121, "SCALAR")),
     ["FLOAT SCALAR"]),
    (lambda g: _sampler(g).update(output=g.add(np.zeros((3, 4), np.int16), 5122, "VEC4")), ["not normalized"]),
    (lambda g: g.doc["animations"][0]["channels"].append({"sampler": 0, "target": {"node": 2, "path": "rotation"}}),
     ["a second time"]),
    (lambda g: g.doc["animations"][0]["channels"][0]["target"].update(node=9), ["target.node is 9"]),
    (lambda g: g.doc["animations"][0]["channels"][0].update(sampler=7), ["samplers[7]"]),
    (lambda g: g.doc["accessors"][_sampler(g)["input"]].update(count=10**9), ["need", "bufferView has"]),
    (lambda g: g.doc["animations"][0].update(channels={}), ["must be lists"]),
])
def test_hostile_animations_fail_clearly(tmp_path, edit, words):
    _break(tmp_path, edit, *words)


def test_clip_too_long_and_frames_out_of_range(tmp_path):
    g = animated(("walk", "run", "b", "c"))
    g.doc["animations"][1]["samplers"][0]["input"] = g.add(np.array([[0.0], [1.0], [3e7]], np.float32), 5126,
                                                            "SCALAR")
    g.glb(tmp_path / "a.glb")
    with pytest.raises(MotionError, match="more than 10000000 frames"):
        sample_clip(tmp_path / "a.glb", "run", frames=[0])
    with pytest.raises(MotionError, match="has frames 0..2"):
        sample_clip(tmp_path / "a.glb", "walk", frames=[3])


def test_skeleton_only_gltf_is_a_clip_source(tmp_path):
    """No mesh, no skin: the animated nodes and the mesh-less nodes below them are the skeleton."""
    g = animated(("walk", "run", "b", "c"))
    g.doc["nodes"][0] = {"name": "empty"}
    g.doc["nodes"][2]["children"] = [3]
    g.doc["nodes"].append({"name": "end", "translation": [0, 0.5, 0]})
    g.doc["animations"][0]["channels"].pop(3)  # the weights channel targeted the mesh node
    del g.doc["skins"], g.doc["meshes"]
    g.glb(tmp_path / "skel.glb")
    f = read_clip_file(tmp_path / "skel.glb")
    assert f.joint_names == ["root", "tip", "end"] and list(f.parents) == [-1, 0, 1]
    m = clip_motion(sample_clip(tmp_path / "skel.glb", "walk", times=[0.0, 1.0]))
    assert m.joint_names == f.joint_names and m.rotations.shape == (2, 3, 4)
    from datagen.assets.inspect import describe

    d = describe(str(tmp_path / "skel.glb"))
    assert d["kind"] == "motion" and [c["id"] for c in d["clips"]] == ["walk", "run", "b", "c"]
    assert "no skinned mesh" in d["not_a_character"]


def test_clip_motion_reproduces_world_positions(tmp_path):
    """The retargeting view of a clip: zero pose = scene-graph rest, FK = the sampled positions."""
    from datagen.assets.bvh import global_transforms, zero_pose_positions

    animated(("walk", "run", "b", "c")).glb(tmp_path / "a.glb")
    s = sample_clip(tmp_path / "a.glb", "walk", times=[0.0, 0.5, 1.2, 2.0])
    m = clip_motion(s)
    assert np.allclose(zero_pose_positions(m), s.file.rest[:, :3, 3])
    g = global_transforms(m)  # (t, k, 4, 4)
    assert np.allclose(g[..., :3, 3], s.world[..., :3, 3], atol=1e-12)
    # world rotations are the clip's, relative to the rest's
    r = s.world[..., :3, :3] / np.linalg.norm(s.world[..., :3, :3], axis=-2, keepdims=True)
    assert np.allclose(g[..., :3, :3] @ s.file.rest[:, :3, :3], r, atol=1e-6)


def test_key_rate_and_merged_times():
    assert key_rate(np.arange(48) / 24 + 1 / 24) == 24.0
    assert key_rate(np.arange(10, dtype=np.float32) / np.float32(30)) == 30.0
    assert key_rate([0.0, 1.0, 2.5]) is None and key_rate([0.5]) is None
    assert len(merge_times([0.0, 1e-9, 0.5, 0.5 + 5e-5, 1.0])) == 3
    info = ClipInfo(0, "x", "x", 0.0, 3.3333332538604736, 81, 1, 24.0)  # float32 end of an 81-key 24 Hz clip
    assert info.n_frames() == 81 and info.frame_times([80])[0] == info.end


def test_split_clip_ref(tmp_path):
    (tmp_path / "a#b.glb").write_bytes(b"")
    assert split_clip_ref(str(tmp_path / "a#b.glb")) == (str(tmp_path / "a#b.glb"), None)
    assert split_clip_ref(str(tmp_path / "a#b.glb#run#1")) == (str(tmp_path / "a#b.glb"), "run#1")
    assert split_clip_ref(str(tmp_path / "none.glb#x")) == (str(tmp_path / "none.glb#x"), None)


def test_own_clip_pose_skins_the_clip_and_rejects_other_files(tmp_path):
    animated(("walk", "run", "b", "c")).glb(tmp_path / "a.glb")
    c = load_character(tmp_path / "a.glb")
    s = sample_clip(tmp_path / "a.glb", "walk", times=[0.0, 1.0, 1.5])
    pose = clip_pose(c, s)
    g = character_pose_globals(c, pose)
    assert np.allclose(g, s.world, atol=1e-12)
    dropped = character_pose_globals(c, clip_pose(c, s, root="drop"))
    assert np.allclose(dropped[:, 0, :3, 3], c.bind_global[0, :3, 3])  # the root held at its bind position
    other = animated(("walk", "run", "b", "d"))
    other.glb(tmp_path / "b.glb")
    with pytest.raises(RetargetError, match="another file"):
        clip_pose(load_character(tmp_path / "b.glb"), s)


# --- real characters against Blender ----------------------------------------------------------------
def _anim_entries(kind: str):
    if not (ANIM / "index.json").exists():
        return [pytest.param(None, marks=pytest.mark.skip(reason="../shared/oracle/anim is absent (Blender "
                                                                   "reference tests need it)"))]
    entries = [e for e in json.loads((ANIM / "index.json").read_text()) if e["kind"] == kind]
    return [pytest.param(e, id=f"{e['file']}#{e['clip']}") for e in entries]


def _errors(c, samples, ref, entry, similarity=None, order=None) -> list[float]:
    mats = skin_matrices(character_pose_globals(c, clip_pose(c, samples)), c.inverse_bind)  # (t, k, 4, 4)
    out = []
    for ti in range(len(entry["times"])):
        for method, skin in (("lbs", lbs), ("dqs", dqs)):
            v = skin(c.vertices, c.skin_joints, c.skin_weights, mats[ti])
            if similarity is not None:
                s, r, t = similarity
                v = s * v @ r.T + t
            want = ref[entry["keys"][method]][ti]
            want = want[order] if order is not None else want
            out.append(float(np.abs(v[:len(want)] - want).max() / entry["bbox_diagonal"][ti]))
    return out


@pytest.mark.parametrize("entry", _anim_entries("gltf"))
def test_gltf_own_clips_match_blender(entry):
    """Every glTF entry posed by its own clip at each keyframe time: LBS and DQS within 1e-5 of the
    bbox diagonal of Blender's evaluated animation."""
    c = load_character(realdata_file(entry["file"]))
    ref = np.load(ANIM / entry["npz"])
    s = sample_clip(c.source, str(entry["gltf_animation_index"]), times=entry["times"])
    assert s.clip.name in (entry["clip"], "")
    errs = _errors(c, s, ref, entry)
    assert max(errs) <= 1e-5, errs


def _umeyama(src: np.ndarray, dst: np.ndarray):
    """Similarity (s, R, t) with s R src + t ~ dst (least squares)."""
    ms, md = src.mean(0), dst.mean(0)
    u, d, vt = np.linalg.svd((dst - md).T @ (src - ms) / len(src))
    e = np.eye(3)
    e[2, 2] = np.sign(np.linalg.det(u @ vt))
    r = u @ e @ vt
    s = np.trace(np.diag(d) @ e) / ((src - ms) ** 2).sum(1).mean()
    return s, r, md - s * r @ ms


@pytest.mark.parametrize("entry", _anim_entries("fbx"))
def test_fbx_take_matches_blender_after_one_similarity(entry):
    """Samba_Dancing.fbx's take: ours is meters +Y up, Blender's Z up; one similarity fitted on the
    rest vertices, mesh blocks matched by name order (Blender lists Alpha_Joints first)."""
    c = load_character(realdata_file(entry["file"]))
    ref = np.load(ANIM / entry["npz"])
    blocks = [np.flatnonzero(ref["vert_object"] == i) for i in range(len(ref["mesh_names"]))]
    best = None
    for order in (np.concatenate(blocks), np.concatenate(blocks[::-1])):
        if len(order) != len(c.vertices):
            continue
        sim = _umeyama(c.vertices, ref["rest"][order].astype(np.float64))
        s, r, t = sim
        res = np.abs(s * c.vertices @ r.T + t - ref["rest"][order]).max()
        if best is None or res < best[0]:
            best = (res, sim, order)
    res, sim, order = best
    assert res <= 1e-5 * np.linalg.norm(np.ptp(ref["rest"], axis=0))
    s = sample_clip(c.source, entry["clip"], times=entry["times"])
    errs = _errors(c, s, ref, entry, similarity=sim, order=order)
    assert max(errs) <= 1e-5, errs


def test_fbx_takes_listed_and_bad_selectors_named():
    path = realdata_file("Samba_Dancing.fbx")
    f = read_clip_file(path)
    assert [c.name for c in f.clips] == ["Take 001", "mixamo.com"] and f.clips[0].keys == 0
    take = f.clips[1]
    assert take.joints == 52 and take.key_rate == 30.0 and take.n_frames() == 547 and len(f.joint_names) == 67
    with pytest.raises(MotionError, match="no clip 'dance'; the file has 2 clip"):
        sample_clip(path, "dance", frames=[0])
    with pytest.raises(MotionError, match="has frames 0..546"):
        sample_clip(path, "1", frames=[547])
    s = sample_clip(path, None, frames=[0, 300])  # the first clip with keys
    assert s.clip.name == "mixamo.com" and s.world.shape == (2, 67, 4, 4) and np.allclose(s.times, [0.0, 10.0])


def test_retargeting_an_own_clip_reproduces_it():
    """clip_motion + retarget onto the skeleton the clip came from gives the clip's own pose back
    (both with the root held at its bind position), within 1e-6 of the bbox diagonal."""
    from datagen.assets.retarget import retarget

    c = load_character(realdata_file("Xbot.glb"))
    s = sample_clip(c.source, "walk", frames=[0, 7, 15])
    direct = character_pose_globals(c, clip_pose(c, s, root="drop"))
    via = character_pose_globals(c, retarget(clip_motion(s), c, frames=[0, 1, 2], root="drop"))
    mats_d, mats_v = skin_matrices(direct, c.inverse_bind), skin_matrices(via, c.inverse_bind)
    err = max(np.abs(lbs(c.vertices, c.skin_joints, c.skin_weights, mats_d[i])
                     - lbs(c.vertices, c.skin_joints, c.skin_weights, mats_v[i])).max() for i in range(3))
    assert err <= 1e-6 * np.linalg.norm(np.ptp(c.vertices, axis=0)), err


def test_finger_augmentation_on_an_own_clip_starts_from_the_bind_fingers():
    """ShardInputs: an own clip's pose with finger augmentation keeps the clip elsewhere."""
    from datagen.inputs import ShardInputs
    from datagen.plan import PoseRef, SourceSpec

    path = realdata_file("Xbot.glb")
    ref = PoseRef("Xbot.glb#walk", 7)
    src = SourceSpec("train", "Xbot.glb", ref, [])
    inputs = ShardInputs([src], {"Xbot.glb": str(path)}, {"Xbot.glb#walk": f"{path}#walk"},
                         {"finger_prob": 1.0, "twist_deg": 0.0},
                         {"joint_map": {}, "root_translation": "keep", "fps": None})
    pose = inputs.pose("Xbot.glb", ref, np.random.default_rng(0))
    c = inputs.character("Xbot.glb")
    clip = sample_clip(path, "walk", frames=[7])
    g, want = character_pose_globals(c, pose)[0], clip.world[0]
    hips = c.joint_index("mixamorig:Hips")
    index1 = c.joint_index("mixamorig:LeftHandIndex1")
    assert np.allclose(g[hips], want[hips], atol=1e-9)
    assert not np.allclose(g[index1], want[index1], atol=1e-6)  # the finger pose replaced the clip's
    hand = c.joint_index("mixamorig:LeftHand")
    assert np.allclose(g[hand], want[hand], atol=1e-9)


def test_own_clip_rotation_is_a_delta_on_the_clip():
    """Pose.local with a rotation delta: the joint turns on top of the clip's pose."""
    path = realdata_file("Fox.glb")
    c = load_character(path)
    s = sample_clip(path, "Walk", frames=[3])
    pose = clip_pose(c, s)
    j = int(np.flatnonzero(c.parents >= 0)[3])
    q = np.array([np.cos(0.3), np.sin(0.3), 0.0, 0.0])
    pose.rotations[0, j] = quat_mul(pose.rotations[0, j], q)
    g = character_pose_globals(c, pose)[0]
    col = {int(n): i for i, n in enumerate(s.file.node_ids)}
    local = np.linalg.solve(g[c.parents[j]], g[j])
    clip_world = s.world[0, [col[int(n)] for n in c.joint_nodes]]  # (k, 4, 4) in the character's joint order
    clip_local = np.linalg.solve(clip_world[c.parents[j]], clip_world[j])
    assert np.allclose(local[:3, 3], clip_local[:3, 3], atol=1e-9)  # same bone, turned in place
    assert not np.allclose(local[:3, :3], clip_local[:3, :3], atol=1e-3)


def test_characters_listed_with_clips_in_inspect():
    from datagen.assets.inspect import describe

    d = describe(str(realdata_file("Fox.glb")))
    assert d["kind"] == "character" and [c["id"] for c in d["clips"]] == ["Survey", "Walk", "Run"]
    assert d["clips"][0]["keys"] == 83 and d["clips"][0]["key_rate"] == 24.0 and d["clips"][0]["joints"] == 20
    assert describe(str(realdata_file("bitmoji.glb")))["clips"] == []


# --- clips in manifests -------------------------------------------------------------------------------
def _manifest(tmp_path, body: str):
    p = tmp_path / "m.toml"
    p.write_text(body + "\n[geometry]\nn_points = 512\nn_anchors = 64\nn_completion = 32\n")
    from datagen.manifest import load_manifest
    from datagen.plan import make_plan

    return make_plan(load_manifest(p))


def test_own_clips_belong_to_their_character_and_follow_the_split_rules(tmp_path):
    fox, xbot = realdata_file("Fox.glb"), realdata_file("Xbot.glb")
    bvh = realdata_file("mixamo_test_freebvh.bvh")
    plan = _manifest(tmp_path, f"""
[characters]
globs = ["{fox}", "{xbot}"]
[motions]
globs = ["{bvh}"]
own_clips = true
fps = 10.0
[splits.test]
characters = {{ names = ["Fox.glb"] }}
motions = {{ names = ["Fox.glb#Run", "Xbot.glb#walk"] }}
[splits.train]
characters = "rest"
motions = "rest"
[pairs]
targets_per_source = 3
source_frames = {{ mode = "stride", count = 2, stride = 5 }}
""")
    assert plan.clip_owner["Fox.glb#Survey"] == "Fox.glb" and plan.clip_owner["Xbot.glb#walk"] == "Xbot.glb"
    assert "mixamo_test_freebvh.bvh" in plan.motions and "mixamo_test_freebvh.bvh" not in plan.clip_owner
    assert plan.motions["Fox.glb#Walk"] == f"{fox.resolve()}#Walk"
    assert plan.motion_frames["Fox.glb#Survey"] == 35  # 3.417 s at 10 fps
    assert plan.motion_frames["mixamo_test_freebvh.bvh"] == 69  # BVH clips keep their own frames
    for p in plan.pairs():
        for ref in (p.source, p.target):
            if ref.motion in plan.clip_owner:
                assert plan.clip_owner[ref.motion] == p.character, p.pair_id
            held_out = ref.motion in ("Fox.glb#Run", "Xbot.glb#walk")
            assert held_out == (p.split == "test") or ref.motion == "rest", p.pair_id
        if "rest" not in (p.source.motion, p.target.motion):  # targets come from the source clip's pool
            assert (p.source.motion in plan.clip_owner) == (p.target.motion in plan.clip_owner), p.pair_id
    sources = {(p.split, p.character, p.source.motion) for p in plan.pairs()}
    assert {s for s in sources if s[2] != "rest"} == {("test", "Fox.glb", "Fox.glb#Run")} | {
        ("train", "Xbot.glb", m) for m in plan.motions if m.startswith("Xbot.glb#") and m != "Xbot.glb#walk"} | {
        ("train", "Xbot.glb", "mixamo_test_freebvh.bvh")}


def test_clip_files_in_motion_globs_and_their_errors(tmp_path):
    g = animated(("walk", "run", "b", "c"))
    g.glb(tmp_path / "strip.glb")
    bad = animated(("walk", "run", "b", "c"))
    bad.doc["animations"][0]["samplers"][0]["input"] = bad.add(np.array([[1.0], [0.0], [2.0]], np.float32), 5126,
                                                                "SCALAR")
    bad.glb(tmp_path / "bad.glb")
    still = Gltf()
    still.glb(tmp_path / "still.glb")
    plan = _manifest(tmp_path, f"""
[characters]
globs = ["{realdata_file('Fox.glb')}"]
[motions]
globs = ["{tmp_path}/*.glb"]
""")
    assert {"strip.glb#walk", "strip.glb#run", "strip.glb#b", "strip.glb#c"} <= set(plan.motions)
    assert "key times decrease" in plan.input_errors["bad.glb"] and plan.motion_frames["bad.glb"] == 0
    assert "still.glb" not in plan.motions and "no clip" in plan.input_errors["still.glb"]
    assert not plan.clip_owner


def test_build_with_own_clips_only(tmp_path):
    """A quadruped with no usable shared clip yields pairs from its own clips, posed as the file shows."""
    import pyarrow.parquet as pq

    from datagen.executors.base import build

    fox = realdata_file("Fox.glb")
    plan = _manifest(tmp_path, f"""
[characters]
globs = ["{fox}"]
[motions]
own_clips = true
[splits.train]
motions = {{ names = ["Fox.glb#Walk"] }}
[pairs]
targets_per_source = 1
rest_source_prob = 0.0
rest_target_prob = 0.0
finger_prob = 0.0
source_frames = {{ mode = "stride", count = 2, stride = 9 }}
""")
    assert len(plan.pairs()) == 2
    assert build(plan, tmp_path / "out") == 0
    table = pq.read_table(next((tmp_path / "out" / "train").glob("shard-*.parquet")))
    assert table.num_rows == 2 and set(table.column("source_motion").to_pylist()) == {"Fox.glb#Walk"}


def test_broken_fbx_files_are_asset_errors(tmp_path):
    (tmp_path / "text.fbx").write_text("hello")
    with pytest.raises(AssetFormatError, match="not an FBX file"):
        read_clip_file(tmp_path / "text.fbx")
    data = realdata_file("Samba_Dancing.fbx").read_bytes()
    (tmp_path / "cut.fbx").write_bytes(data[: len(data) // 3])
    with pytest.raises(AssetFormatError, match="FBX could not be read"):
        read_clip_file(tmp_path / "cut.fbx")


def test_motion_keys_validate(tmp_path):
    from datagen.errors import ConfigError
    from datagen.manifest import load_manifest

    p = tmp_path / "m.toml"
    p.write_text("[characters]\nprocedural = { count = 1 }\n[motions]\nown_clips = true\nfps = -1.0\n")
    with pytest.raises(ConfigError, match="motions.fps must be > 0"):
        load_manifest(p)
    p.write_text("[characters]\nprocedural = { count = 1 }\n[motions]\nown_clips = true\n")
    assert load_manifest(p).motions["fps"] == 0.0  # own clips alone are a motion source
    p.write_text("[characters]\nprocedural = { count = 1 }\n[motions]\nown_clips = false\n")
    with pytest.raises(ConfigError, match=r"\[motions\] needs globs, procedural = true or own_clips = true"):
        load_manifest(p)


# A skeleton-only ASCII FBX written here (two limb nodes, one take rotating the second about Z
# by 0, 45, 90 degrees at 0, 0.5, 1 s): Mixamo's "without skin" download in miniature.
SKELETON_FBX = """; FBX 7.4.0 project file
FBXHeaderExtension:  {
	FBXHeaderVersion: 1003
	FBXVersion: 7400
}
GlobalSettings:  {
	Version: 1000
	Properties70:  {
		P: "UpAxis", "int", "Integer", "",1
		P: "UpAxisSign", "int", "Integer", "",1
		P: "FrontAxis", "int", "Integer", "",2
		P: "FrontAxisSign", "int", "Integer", "",1
		P: "CoordAxis", "int", "Integer", "",0
		P: "CoordAxisSign", "int", "Integer", "",1
		P: "UnitScaleFactor", "double", "Number", "",100
		P: "TimeMode", "enum", "", "",6
	}
}
Objects:  {
	NodeAttribute: 1001, "NodeAttribute::Hips", "LimbNode" {
		TypeFlags: "Skeleton"
	}
	NodeAttribute: 1002, "NodeAttribute::Spine", "LimbNode" {
		TypeFlags: "Skeleton"
	}
	Model: 2001, "Model::Hips", "LimbNode" {
		Version: 232
		Properties70:  {
			P: "Lcl Translation", "Lcl Translation", "", "A",0,1,0
		}
	}
	Model: 2002, "Model::Spine", "LimbNode" {
		Version: 232
		Properties70:  {
			P: "Lcl Translation", "Lcl Translation", "", "A",0,0.5,0
		}
	}
	AnimationStack: 3001, "AnimStack::wave", "" {
		Properties70:  {
			P: "LocalStop", "KTime", "Time", "",46186158000
		}
	}
	AnimationLayer: 3002, "AnimLayer::Base", "" {
	}
	AnimationCurveNode: 3003, "AnimCurveNode::R", "" {
		Properties70:  {
			P: "d|X", "Number", "", "A",0
			P: "d|Y", "Number", "", "A",0
			P: "d|Z", "Number", "", "A",0
		}
	}
	AnimationCurve: 3004, "AnimCurve::", "" {
		Default: 0
		KeyVer: 4008
		KeyTime: *3 {
			a: 0,23093079000,46186158000
		}
		KeyValueFloat: *3 {
			a: 0,45,90
		}
		KeyAttrFlags: *1 {
			a: 264
		}
		KeyAttrDataFloat: *4 {
			a: 0,0,0,0
		}
		KeyAttrRefCount: *1 {
			a: 3
		}
	}
}
Connections:  {
	C: "OO",2001,0
	C: "OO",2002,2001
	C: "OO",1001,2001
	C: "OO",1002,2002
	C: "OO",3002,3001
	C: "OO",3003,3002
	C: "OP",3003,2002, "Lcl Rotation"
	C: "OP",3004,3003, "d|Z"
}
"""


def test_skeleton_only_fbx_is_a_clip_source(tmp_path):
    from datagen.assets.inspect import describe

    path = tmp_path / "skel.fbx"
    path.write_text(SKELETON_FBX)
    d = describe(str(path))
    assert d["kind"] == "motion" and d["joint_names"] == ["Hips", "Spine"]
    assert [(c["id"], c["keys"], c["frames"], c["key_rate"]) for c in d["clips"]] == [("wave", 3, 3, 2.0)]
    s = sample_clip(path, "wave", times=[0.25, 0.5, 1.0])
    assert np.allclose([_angle_z(m[:3, :3]) for m in s.world[:, 1]], [22.5, 45, 90], atol=1e-4)
    assert np.allclose(s.world[:, 1, :3, 3], [0, 1.5, 0])  # 1 unit = 1 m here, the spine 0.5 above the hips
    m = clip_motion(s)
    assert m.joint_names == ["Hips", "Spine"] and np.allclose(m.offsets[1], [0, 0.5, 0])
