"""VRM avatars and VRMA clips, made here from a real Mixamo GLB: Xbot with every node renamed
``j<index>`` (so its names say nothing) and the VRM extension (0.x or 1.0) added, whose humanoid
map must give the labels and the poses the Mixamo names give on the original file; a VRMA made
from Xbot's own glTF animation (names stripped too) must pose characters as that animation does."""

from __future__ import annotations

import copy
import json
import shutil
import struct
from pathlib import Path

import numpy as np
import pytest

from datagen.assets.bvh import read_bvh
from datagen.assets.clips import clip_motion, read_clip_file, sample_clip
from datagen.assets.gltf import load_gltf
from datagen.assets.inspect import asset_statements, describe
from datagen.assets.loader import load_character
from datagen.assets.pose_io import motion_pose
from datagen.assets.retarget import character_rests, humanoid_labels, map_joints, motion_rests, retarget
from datagen.assets.skeleton_maps import detect_convention
from datagen.assets.vrm import canonical_roles
from datagen.cli import main as cli
from datagen.errors import AssetFormatError, UnsupportedAssetError
from datagen.geometry.normalize import canonical_frame
from datagen.geometry.skinning import character_pose_globals

from conftest import realdata_file
from test_gltf import Gltf


# --- files made here ---------------------------------------------------------------------------------
def read_glb(path: Path) -> tuple[dict, bytes]:
    data = Path(path).read_bytes()
    n = struct.unpack_from("<I", data, 12)[0]
    m = struct.unpack_from("<I", data, 20 + n)[0]
    return json.loads(data[20:20 + n]), data[28 + n: 28 + n + m]


def write_glb(path: Path, doc: dict, binchunk: bytes) -> Path:
    js = json.dumps(doc).encode()
    js += b" " * (-len(js) % 4)
    bn = binchunk + b"\0" * (-len(binchunk) % 4)
    body = struct.pack("<II", len(js), 0x4E4F534A) + js + struct.pack("<II", len(bn), 0x004E4942) + bn
    path.write_bytes(struct.pack("<III", 0x46546C67, 2, 12 + len(body)) + body)
    return path


# Mixamo joint (without "mixamorig:") -> VRM humanoid bone, written out here (not the reader's table)
_TRUNK = {"Hips": "hips", "Spine": "spine", "Spine1": "chest", "Spine2": "upperChest", "Neck": "neck", "Head": "head"}
_LIMBS = {"Shoulder": "Shoulder", "Arm": "UpperArm", "ForeArm": "LowerArm", "Hand": "Hand", "UpLeg": "UpperLeg",
          "Leg": "LowerLeg", "Foot": "Foot", "ToeBase": "Toes", "Eye": "Eye"}
_FINGERS = {"Index": "Index", "Middle": "Middle", "Ring": "Ring", "Pinky": "Little"}
_THUMBS = {"0.x": ("Proximal", "Intermediate", "Distal"), "1.0": ("Metacarpal", "Proximal", "Distal")}


def vrm_bone(mixamo: str, spec: str) -> str | None:
    n = mixamo.split(":")[-1]
    if n in _TRUNK:
        return _TRUNK[n]
    for side in ("Left", "Right"):
        if not n.startswith(side):
            continue
        rest, s = n[len(side):], side.lower()
        if rest in _LIMBS:
            return s + _LIMBS[rest]
        for finger, vf in {"Thumb": "Thumb", **_FINGERS}.items():
            if rest.startswith("Hand" + finger) and rest[-1] in "123":
                phal = _THUMBS[spec] if finger == "Thumb" else ("Proximal", "Intermediate", "Distal")
                return f"{s}{vf}{phal[int(rest[-1]) - 1]}"
    return None


def strip_names(doc: dict, spec: str) -> dict[str, int]:
    """Rename every node ``j<index>``; -> {VRM bone: node} of the Mixamo joints."""
    bones = {}
    for i, nd in enumerate(doc["nodes"]):
        b = vrm_bone(nd.get("name", ""), spec)
        if b:
            bones[b] = i
        nd["name"] = f"j{i}"
    return bones


def make_vrm(src: Path, out: Path, spec: str) -> dict[str, int]:
    """Xbot as a VRM of ``spec``, names stripped; a 0.x avatar is turned to face -Z (as 0.x
    avatars do) by half a turn about +Y on its scene roots. -> {bone: node}."""
    doc, binchunk = read_glb(src)
    doc = copy.deepcopy(doc)
    bones = strip_names(doc, spec)
    if spec == "0.x":
        doc["extensions"] = {"VRM": {"specVersion": "0.0", "meta": {
            "title": "X Bot", "author": "Mixamo", "licenseName": "Redistribution_Prohibited"},
            "humanoid": {"humanBones": [{"bone": b, "node": i, "useDefaultValues": True} for b, i in bones.items()]}}}
        doc["extensionsUsed"] = ["VRM"]
        for r in doc["scenes"][0]["nodes"]:
            nd = doc["nodes"][r]
            assert "rotation" not in nd and "matrix" not in nd
            nd["rotation"] = [0.0, 1.0, 0.0, 0.0]  # xyzw: half a turn about +Y
            if "translation" in nd:
                x, y, z = nd["translation"]
                nd["translation"] = [-x, y, -z]
    else:
        doc["extensions"] = {"VRMC_vrm": {"specVersion": "1.0", "meta": {
            "name": "X Bot", "authors": ["Mixamo"], "licenseUrl": "https://vrm.dev/licenses/1.0/",
            "commercialUsage": "personalNonProfit"},
            "humanoid": {"humanBones": {b: {"node": i} for b, i in bones.items()}}}}
        doc["extensionsUsed"] = ["VRMC_vrm"]
        doc["extensionsRequired"] = ["VRMC_vrm"]
    write_glb(out, doc, binchunk)
    return bones


def make_vrma(src: Path, out: Path) -> dict[str, int]:
    """Xbot's skeleton and glTF animations as a VRMA (meshes and skins dropped, names stripped,
    ``VRMC_vrm_animation`` humanBones). -> {bone: node}."""
    doc, binchunk = read_glb(src)
    doc = copy.deepcopy(doc)
    bones = strip_names(doc, "1.0")
    for nd in doc["nodes"]:
        nd.pop("mesh", None)
        nd.pop("skin", None)
    for key in ("meshes", "skins", "materials", "textures", "images", "samplers"):
        doc.pop(key, None)
    doc["extensionsUsed"] = ["VRMC_vrm_animation"]
    doc["extensions"] = {"VRMC_vrm_animation": {"specVersion": "1.0", "humanoid": {
        "humanBones": {b: {"node": i} for b, i in bones.items()}}}}
    write_glb(out, doc, binchunk)
    return bones


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    xbot = realdata_file("Xbot.glb")
    tmp = tmp_path_factory.mktemp("vrm")
    bones = {spec: make_vrm(xbot, tmp / f"xbot_{spec}.vrm", spec) for spec in ("0.x", "1.0")}
    vrma_bones = make_vrma(xbot, tmp / "xbot_clips.vrma")
    return {"xbot": xbot, "dir": tmp, "bones": bones, "vrma": tmp / "xbot_clips.vrma", "vrma_bones": vrma_bones}


@pytest.fixture(scope="module")
def original(files):
    return load_character(files["xbot"])


def positions(c, pose) -> np.ndarray:
    return character_pose_globals(c, pose)[..., :3, 3]  # (p, k, 3)


# --- the avatar ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("spec", ["0.x", "1.0"])
def test_vrm_maps_by_its_own_humanoid_map(files, original, spec):
    c = load_character(files["dir"] / f"xbot_{spec}.vrm")
    assert c.report["format"] == "vrm" and c.report["vrm"]["spec"] == spec
    assert c.joint_names == [f"j{n}" for n in c.joint_nodes] and detect_convention(c.joint_names) is None
    assert len(files["bones"][spec]) == 54 and c.report["vrm"]["not_joints"] == []

    labels, named = humanoid_labels(c.joint_names, character_rests(c)), humanoid_labels(original.joint_names)
    declared = {original.joint_names[j] for j, by in enumerate(labels.by) if by == "file"}
    assert len(declared) == 54 and labels.missing == () and labels.rests_read == 0  # the map, not the shape
    # the file's map labels its joints as the Mixamo names label them on the original file
    assert {j: lab for j, lab in enumerate(labels.canonical) if lab} == \
        {j: lab for j, lab in enumerate(named.canonical) if lab and original.joint_names[j] in declared}

    # mapped onto clips as the names map the original (its name-only end joints aside)
    for clip in ("mixamo_test_freebvh.bvh", "cmu_walk_delfem2.bvh", "bandai1_bow_normal_001.bvh"):
        m = read_bvh(realdata_file(clip))
        got = map_joints(m.joint_names, c.joint_names, None, motion_rests(m), character_rests(c))
        want = map_joints(m.joint_names, original.joint_names, None, motion_rests(m), character_rests(original))
        assert got == {j: s for j, s in want.items() if original.joint_names[j] in declared}, clip

    # and a shared BVH clip poses it as it poses the original GLB
    h = float(np.ptp(original.vertices[:, 1]))
    for clip in ("cmu_walk_delfem2.bvh", "bandai1_bow_normal_001.bvh"):
        m = read_bvh(realdata_file(clip))
        frames = list(range(0, m.n_frames, m.n_frames // 5))
        got, want = positions(c, retarget(m, c, frames)), positions(original, retarget(m, original, frames))
        assert np.abs(got - want).max() < 1e-6 * h, clip


def test_vrm_0x_faces_minus_z_and_is_turned(files, original):
    """The 0.x file faces -Z (as a plain glTF it is Xbot turned around); read as a VRM it faces
    +Z again, so the canonical frame of its bind pose is the original's."""
    path = files["dir"] / "xbot_0.x.vrm"
    plain = files["dir"] / "xbot_0x_as.glb"
    shutil.copyfile(path, plain)
    raw, c = load_gltf(plain), load_character(path)
    assert np.allclose(raw.vertices * [-1, 1, -1], original.vertices, atol=1e-6)  # the file: turned around
    assert np.allclose(c.vertices, original.vertices, atol=1e-6) and np.allclose(c.bind_global, original.bind_global,
                                                                                   atol=1e-6)
    assert c.report["vrm"] == {**c.report["vrm"], "forward": "-Z", "turned": True}

    def frame(ch):
        lab = humanoid_labels(ch.joint_names, character_rests(ch)).canonical
        joints = [lab.index(x) for x in ("hips", "l_thigh", "r_thigh")]
        return canonical_frame(ch.bind_global[:, :3, 3], ch.joint_names, *joints)

    assert np.allclose(frame(c), frame(original), atol=1e-6)
    assert frame(original)[2, 2] > 0.95 and frame(raw)[2, 2] < -0.95  # forward: +Z, and -Z in the file
    # without the turn the frame would be half a turn off: the raw file's is
    assert np.allclose(frame(raw)[:3, :3], frame(original)[:3, :3] @ np.diag([-1.0, 1.0, -1.0]), atol=1e-6)
    # the file's own animations are turned with it: its own clip poses it as Xbot's poses Xbot
    for frame_ in (0, 17):
        got, what = motion_pose(c, f"{path}#run", frame=frame_)
        want, _ = motion_pose(original, f"{files['xbot']}#run", frame=frame_)
        assert "own clip" in what
        assert np.abs(positions(c, got) - positions(original, want)).max() < 1e-6


def test_vrm_meta_inspect_and_pose_cli(files, capsys):
    d = describe(str(files["dir"] / "xbot_1.0.vrm"))
    assert d["kind"] == "character" and d["report"]["vrm"]["forward"] == "+Z" and not d["report"]["vrm"]["turned"]
    assert len(d["humanoid"]["by_file"]) == 54 and d["humanoid"]["not_placed"] == []
    assert d["warnings"] == [] and 1.7 < d["height_m"] < 1.9
    assert d["states"] == ["VRM 1.0 meta: title: X Bot; authors: Mixamo; licence: https://vrm.dev/licenses/1.0/; "
                           "commercial use: personalNonProfit"]
    assert asset_statements(files["dir"] / "xbot_0.x.vrm") == [
        "VRM 0.x meta: title: X Bot; author: Mixamo; licence: Redistribution_Prohibited"]
    assert cli(["inspect", str(files["dir"] / "xbot_0.x.vrm")]) == 0
    out = capsys.readouterr().out
    assert "character (vrm)" in out and "VRM 0.x, 54 humanoid bones" in out and "turned to face +Z" in out
    assert "54 by the file's humanoid map" in out
    # the pose command takes the avatar and the VRMA clip
    mesh = files["dir"] / "posed.npz"
    assert cli(["pose", str(files["dir"] / "xbot_1.0.vrm"), "--motion", f"{files['vrma']}#walk", "--frame", "5",
                "-o", str(mesh)]) == 0
    assert np.load(mesh)["vertices"].shape == (28374, 3)


# --- the animation -------------------------------------------------------------------------------------
def test_vrma_clip_reads_by_its_humanoid_map(files, capsys):
    f = read_clip_file(files["vrma"])
    assert f.format == "vrma" and len(f.joint_names) == 54
    assert set(f.joint_names) == set(files["vrma_bones"])  # joints named by their VRM bone
    assert [c.ident for c in f.clips] == ["agree", "headShake", "idle", "run", "sad_pose", "sneak_pose", "walk"]
    d = describe(str(files["vrma"]))
    assert d["kind"] == "motion" and d["format"] == "vrma" and len(d["humanoid"]["by_file"]) == 54
    assert d["humanoid"]["joints"]["chest"] == "upperChest" and d["humanoid"]["joints"]["spine1"] == "chest"
    with pytest.raises(UnsupportedAssetError, match="motion"):
        load_character(files["vrma"])


@pytest.mark.parametrize("name", ["CesiumMan.glb", "bitmoji.glb"])
def test_vrma_drives_another_character_as_its_source_clip_does(files, name):
    """Onto other rigs (names, shape) a VRMA retargets exactly as the glTF animation it was made of,
    its joints labelled by its humanoid map (its stripped names say nothing; the shape is not read)."""
    clip = clip_motion(sample_clip(files["vrma"], "walk", frames=[0, 12]))
    labels = humanoid_labels(clip.joint_names, motion_rests(clip))
    assert labels.by.count("file") == 54 and labels.rests_read == 0 and labels.missing == ()
    c = load_character(realdata_file(name))
    for frame in (0, 12, 25):
        got, what = motion_pose(c, f"{files['vrma']}#walk", frame=frame)
        want, _ = motion_pose(c, f"{files['xbot']}#walk", frame=frame)
        assert "retargeted" in what
        assert np.abs(positions(c, got) - positions(c, want)).max() < 1e-9 * float(np.ptp(c.vertices[:, 1]))


@pytest.mark.parametrize("target", ["Xbot.glb", "xbot_1.0.vrm", "xbot_0.x.vrm"])
def test_vrma_poses_a_character_as_the_clip_does(files, original, target):
    """Xbot's own walk applied to itself (no retargeting) is the truth; the VRMA, through its map
    and the character's (names on Xbot, the VRM's own map on the stripped avatars), poses each
    target to within 1e-5 of its height, relative to the hips (retargeting drops the root)."""
    c = load_character(files["xbot"] if target == "Xbot.glb" else files["dir"] / target)
    hips = original.joint_names.index("mixamorig:Hips")
    h = float(np.ptp(original.vertices[:, 1]))
    for frame in (0, 12, 25):
        got, _ = motion_pose(c, f"{files['vrma']}#walk", frame=frame)
        truth, what = motion_pose(original, f"{files['xbot']}#walk", frame=frame)
        assert "own clip" in what
        g, t = positions(c, got)[0], positions(original, truth)[0]
        assert np.abs((g - g[hips]) - (t - t[hips])).max() < 1e-5 * h


# --- bad files ---------------------------------------------------------------------------------------------
def _vrm(tmp_path, ext: dict, name="m.vrm") -> Path:
    g = Gltf()
    g.doc["extensions"] = ext
    g.glb(tmp_path / name)
    return tmp_path / name


def test_bad_vrm_files_name_the_value_and_what_was_expected(tmp_path):
    with pytest.raises(AssetFormatError, match="no VRM extension"):
        load_character(_vrm(tmp_path, {}))
    with pytest.raises(AssetFormatError, match=r"humanBones\[0\] names bone 'tail'; expected a VRM 0.x humanoid bone"):
        load_character(_vrm(tmp_path, {"VRM": {"humanoid": {"humanBones": [{"bone": "tail", "node": 1}]}}}))
    with pytest.raises(AssetFormatError, match=r"humanBones\['hips'\].node is 7; expected a node index < 3"):
        load_character(_vrm(tmp_path, {"VRMC_vrm": {"humanoid": {"humanBones": {"hips": {"node": 7}}}}}))
    with pytest.raises(AssetFormatError, match="maps bones 'hips' and 'spine' to one node, nodes\\[1\\]"):
        load_character(_vrm(tmp_path, {"VRMC_vrm": {"humanoid": {"humanBones": {"hips": {"node": 1},
                                                                              "spine": {"node": 1}}}}}))
    with pytest.raises(AssetFormatError, match="names bone 'hips' a second time"):
        load_character(_vrm(tmp_path, {"VRM": {"humanoid": {"humanBones": [{"bone": "hips", "node": 1},
                                                                           {"bone": "hips", "node": 2}]}}}))
    with pytest.raises(AssetFormatError, match="expected an object bone -> {node}"):
        load_character(_vrm(tmp_path, {"VRMC_vrm": {"humanoid": {"humanBones": [{"bone": "hips", "node": 1}]}}}))
    with pytest.raises(AssetFormatError, match="no extensions.VRMC_vrm_animation"):
        read_clip_file(_vrm(tmp_path, {}, "a.vrma"))
    # a small valid one: the map's labels on the joints, nothing turned for 1.0
    c = load_character(_vrm(tmp_path, {"VRMC_vrm": {"humanoid": {"humanBones": {"hips": {"node": 1},
                                                                             "spine": {"node": 2}}}}}))
    assert c.report["humanoid_declared"] == {"root": "hips", "tip": "chest"} and not c.report["vrm"]["turned"]


def test_chest_labels_follow_the_chest_bones_present():
    assert canonical_roles(["hips", "spine", "chest", "upperChest"]) == {
        "hips": "hips", "spine": "spine", "chest": "spine1", "upperChest": "chest"}
    assert canonical_roles(["hips", "spine", "chest"]) == {"hips": "hips", "spine": "spine", "chest": "chest"}
    assert canonical_roles(["hips", "spine"]) == {"hips": "hips", "spine": "chest"}
    assert canonical_roles(["leftThumbProximal", "leftThumbIntermediate"], "0.x") == {
        "leftThumbProximal": "l_thumb1", "leftThumbIntermediate": "l_thumb2"}
    assert canonical_roles(["leftThumbMetacarpal", "leftThumbProximal", "rightLittleDistal"], "1.0") == {
        "leftThumbMetacarpal": "l_thumb1", "leftThumbProximal": "l_thumb2", "rightLittleDistal": "r_pinky3"}


# --- collected by the plan -----------------------------------------------------------------------------------
def test_plan_collects_vrm_characters_and_vrma_motions(files, tmp_path, capsys):
    m = tmp_path / "m.toml"
    m.write_text(f"""
[dataset]
name = "vrm"
seed = 0
[characters]
globs = ["{files['dir']}/*.vrm"]
[motions]
globs = ["{files['dir']}/*.vrma"]
[pairs]
targets_per_source = 1
source_frames = {{ mode = "stride", count = 1, stride = 30, start = 0 }}
""")
    from datagen.manifest import load_manifest
    from datagen.plan import collect_inputs

    plan = collect_inputs(load_manifest(m))
    assert sorted(plan.characters) == ["xbot_0.x.vrm", "xbot_1.0.vrm"]
    assert sorted(plan.motions) == [f"xbot_clips.vrma#{c}" for c in
                                    ("agree", "headShake", "idle", "run", "sad_pose", "sneak_pose", "walk")]
    assert not plan.input_errors
    assert cli(["plan", str(m)]) == 0
    out = capsys.readouterr().out
    assert "characters: 2   motions: 7" in out and "warning" not in out
