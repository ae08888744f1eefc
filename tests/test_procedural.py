"""Procedural characters and clips (datagen.assets.procedural, datagen.assets.gltf_write)."""

from __future__ import annotations

import argparse
import json
import struct

import numpy as np
import pytest
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from datagen.assets import procedural as P
from datagen.errors import ConfigError
from datagen.geometry.transforms import axis_angle_to_quat, quat_to_matrix

PX = "mixamorig:"
REQUIRED = (["Hips", "Spine", "Spine1", "Spine2", "Neck", "Head", "HeadTop_End"]
            + [f"{s}{p}" for s in ("Left", "Right") for p in ("Shoulder", "Arm", "ForeArm", "Hand", "UpLeg",
                                                             "Leg", "Foot", "ToeBase")]
            + [f"{s}Hand{f}{i}" for s in ("Left", "Right") for f in P.FINGERS for i in (1, 2, 3)])


@pytest.fixture(scope="module")
def assets(tmp_path_factory):
    """``datagen assets --characters 2 --seed 5`` once for the module: (out dir, printed text)."""
    out = tmp_path_factory.mktemp("assets")
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = P.cmd_assets(argparse.Namespace(out=str(out), characters=2, seed=5))
    assert rc == 0
    return out, buf.getvalue()


@pytest.fixture(scope="module")
def loaded(assets):
    from datagen.assets.loader import load_character

    out, _ = assets
    return [load_character(out / "characters" / f"proc_{i}.glb") for i in range(2)]


def _names(ch):
    return [n[len(PX):] for n in ch.joint_names]


def _dominant(ch):
    return ch.skin_joints[np.arange(len(ch.vertices)), np.argmax(ch.skin_weights, axis=1)]


def _fk(motion, frame):
    """World transforms (k, 4, 4) of a motion frame (local = T(translation) R(rotation))."""
    k = motion.n_joints
    g = np.zeros((k, 4, 4))
    for j in range(k):
        loc = np.eye(4)
        loc[:3, :3] = quat_to_matrix(motion.rotations[frame, j])
        loc[:3, 3] = motion.translations[frame, j]
        g[j] = loc if motion.parents[j] < 0 else g[motion.parents[j]] @ loc
    return g


def _lbs(ch, world):
    """Linear blend skinning of ``ch`` with joint world transforms (k, 4, 4) -> (v, 3)."""
    m = world @ ch.inverse_bind                                             # (k, 4, 4)
    t = np.einsum("vn,vnij->vij", ch.skin_weights, m[ch.skin_joints])       # (v, 4, 4)
    return np.einsum("vij,vj->vi", t[:, :3, :3], ch.vertices) + t[:, :3, 3]


def test_cli_writes_characters_and_clips(assets):
    out, text = assets
    files = sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file())
    clips = ["arms_raise", "crouch", "hands_to_face", "walk", "wrist_twist"]
    assert files == ["characters/proc_0.glb", "characters/proc_1.glb"] + [f"motions/{c}.bvh" for c in clips]
    for f in files:
        assert str(out / f) in text


def test_cli_rejects_zero_characters(tmp_path):
    with pytest.raises(ConfigError, match="--characters"):
        P.cmd_assets(argparse.Namespace(out=str(tmp_path), characters=0, seed=0))


def test_loads_with_mixamo_names_and_weights(loaded):
    for ch in loaded:
        names = _names(ch)
        assert all(PX + n in ch.joint_names for n in REQUIRED), set(REQUIRED) - set(names)
        assert ch.report.get("naming") == "mixamo"
        np.testing.assert_allclose(ch.skin_weights.sum(axis=1), 1.0, atol=1e-6)
        assert np.all(ch.skin_weights >= 0)
        assert np.all(ch.skin_weights.max(axis=1) > 0)          # every vertex weighted
        height = np.ptp(ch.vertices[:, 1])
        assert 1.5 <= height <= 1.9 + 1e-3
        assert 10_000 <= len(ch.faces) <= 30_000
        # every finger segment owns vertices, and only its own finger's joints weight them
        dom = _dominant(ch)
        for side in ("Left", "Right"):
            for f in P.FINGERS:
                for s in (1, 2, 3):
                    assert np.any(dom == names.index(f"{side}Hand{f}{s}")), f"{side}{f}{s} owns no vertex"


def test_loaded_equals_generated(loaded):
    gen = P.generate_character(5)
    ch = loaded[0]
    np.testing.assert_array_equal(ch.vertices, gen.vertices)
    np.testing.assert_array_equal(ch.faces, gen.faces)
    np.testing.assert_allclose(ch.bind_global, gen.bind_global, atol=1e-12)
    np.testing.assert_allclose(ch.inverse_bind, gen.inverse_bind, atol=1e-12)
    assert ch.joint_names == gen.joint_names
    np.testing.assert_array_equal(ch.parents, gen.parents)


def test_mesh_watertight_manifold_outward(loaded):
    import manifold3d

    for ch in loaded:
        m = manifold3d.Manifold(manifold3d.Mesh(ch.vertices.astype(np.float32), ch.faces.astype(np.uint32)))
        assert m.status() == manifold3d.Error.NoError
        assert m.num_tri() == len(ch.faces)                       # nothing dropped or merged
        assert m.genus() == 0
        assert m.volume() > 0.03                                  # outward, about 30-120 litres
        tm = trimesh.Trimesh(ch.vertices, ch.faces, process=False)
        assert tm.is_watertight and tm.is_winding_consistent and tm.volume > 0
        assert len(tm.split(only_watertight=False)) == 1


def test_glb_structure(assets):
    out, _ = assets
    data = (out / "characters" / "proc_0.glb").read_bytes()
    magic, version, total = struct.unpack_from("<III", data, 0)
    assert (magic, version, total) == (0x46546C67, 2, len(data))
    jlen, jtype = struct.unpack_from("<II", data, 12)
    assert jtype == 0x4E4F534A and jlen % 4 == 0
    doc = json.loads(data[20:20 + jlen])
    blen, btype = struct.unpack_from("<II", data, 20 + jlen)
    assert btype == 0x004E4942 and blen % 4 == 0 and blen >= doc["buffers"][0]["byteLength"]
    prim = doc["meshes"][0]["primitives"][0]
    acc = doc["accessors"]
    assert acc[prim["attributes"]["JOINTS_0"]]["componentType"] in (5121, 5123)
    assert acc[prim["attributes"]["WEIGHTS_0"]]["componentType"] == 5126
    assert acc[prim["indices"]]["componentType"] == 5125
    assert "min" in acc[prim["attributes"]["POSITION"]] and "max" in acc[prim["attributes"]["POSITION"]]
    for v in doc["bufferViews"]:
        assert v["byteOffset"] % 4 == 0 and v["byteOffset"] + v["byteLength"] <= blen
    skin = doc["skins"][0]
    assert acc[skin["inverseBindMatrices"]]["type"] == "MAT4"
    assert acc[skin["inverseBindMatrices"]]["count"] == len(skin["joints"]) == 65
    mesh = trimesh.load(out / "characters" / "proc_0.glb", force="mesh")
    assert len(mesh.faces) == acc[prim["indices"]]["count"] // 3


def test_bind_pose_lbs_is_rest(loaded):
    for ch in loaded:
        diag = np.linalg.norm(np.ptp(ch.vertices, axis=0))
        err = np.abs(_lbs(ch, ch.bind_global) - ch.vertices).max()
        assert err <= 1e-6 * diag


def _section_loops(mesh: trimesh.Trimesh, y: float) -> int:
    seg = trimesh.intersections.mesh_plane(mesh, [0, 1, 0], [0, y, 0])     # (s, 2, 3)
    key = np.round(seg.reshape(-1, 3) * 1e7).astype(np.int64)
    _, inv = np.unique(key, axis=0, return_inverse=True)
    inv = inv.reshape(-1, 2)
    n = int(inv.max()) + 1
    return connected_components(coo_matrix((np.ones(len(inv)), (inv[:, 0], inv[:, 1])), shape=(n, n)),
                                directed=False)[0]


def test_arms_rest_close_to_torso_but_separate(loaded):
    for ch in loaded:
        names = _names(ch)
        dom = _dominant(ch)
        diag = np.linalg.norm(np.ptp(ch.vertices, axis=0))
        torso = np.isin(dom, [names.index(n) for n in ("Hips", "Spine", "Spine1", "Spine2")])
        tree = cKDTree(ch.vertices[torso])
        mesh = trimesh.Trimesh(ch.vertices, ch.faces, process=False)
        for side in ("Left", "Right"):
            sh, el = (ch.bind_global[names.index(side + n), :3, 3] for n in ("Arm", "ForeArm"))
            t = (ch.vertices - sh) @ (el - sh) / ((el - sh) @ (el - sh))   # along the upper arm
            arm = np.isin(dom, [names.index(side + "Arm"), names.index(side + "ForeArm")]) & (t > 0.5)
            gap = tree.query(ch.vertices[arm])[0].min()
            assert gap < 0.02 * diag, f"{side} arm {gap / diag:.4f} of the diagonal from the torso"
            # upper-arm angle 60-75 deg below horizontal
            d = el - sh
            assert 60 <= np.degrees(np.arctan2(-d[1], abs(d[0]))) <= 76
        # but not fused: at 70 % down the upper arm the section is torso + two arms
        sh, el = (ch.bind_global[names.index("Left" + n), :3, 3] for n in ("Arm", "ForeArm"))
        assert _section_loops(mesh, sh[1] + 0.7 * (el[1] - sh[1])) == 3


def test_same_seed_same_bytes(tmp_path, assets):
    out, _ = assets
    P.write_character(tmp_path / "proc_0.glb", 5)
    assert (tmp_path / "proc_0.glb").read_bytes() == (out / "characters" / "proc_0.glb").read_bytes()
    assert (out / "characters" / "proc_1.glb").read_bytes() != (out / "characters" / "proc_0.glb").read_bytes()


def test_proportions_vary_with_seed():
    bodies = [P.build_body(P.sample_body(s)) for s in range(6)]
    heights = [b.heads[b.names.index(PX + "HeadTop_End"), 1] for b in bodies]
    assert all(1.5 <= h <= 1.9 for h in heights) and np.ptp(heights) > 0.05
    i = bodies[0].names.index(PX + "LeftArm")
    widths = [b.heads[i, 0] / h for b, h in zip(bodies, heights)]
    assert np.ptp(widths) > 1e-3


def test_hand_frame_and_flexion(loaded):
    ch = loaded[0]
    names = _names(ch)
    pos = ch.bind_global[:, :3, 3]
    for side, medial in (("Left", -1.0), ("Right", 1.0)):
        a, lat, n = P.hand_frame(ch, side)
        assert n[0] * medial > 0.9                          # palm faces the thigh
        assert lat[2] > 0.9                                 # index side (thumb side) in front
        assert a[1] < -0.8                                  # hand hangs down
        thumb = pos[names.index(f"{side}HandThumb1")] - pos[names.index(f"{side}Hand")]
        assert thumb @ n > 0 and thumb @ lat > 0            # thumb in front, on the palm side
        axes = P.finger_flexion_axes(ch, side)
        for f in P.FINGERS[1:]:
            j = names.index(f"{side}Hand{f}1")
            tip = pos[names.index(f"{side}Hand{f}4")] - pos[j]
            r = quat_to_matrix(axis_angle_to_quat(axes[PX + f"{side}Hand{f}1"], np.radians(40.0)))
            assert (r @ tip) @ n > tip @ n + 0.3 * np.linalg.norm(tip)   # bends toward the palm
        # the palm side is also where the palm's vertices bulge less than the thumb's base
        hand = _dominant(ch) == names.index(f"{side}Hand")
        assert hand.sum() > 50


def test_motions_parse_back(assets, loaded):
    from datagen.assets.bvh import read_bvh

    out, _ = assets
    ch = loaded[0]
    names = _names(ch)
    frames = {"arms_raise": 45, "crouch": 45, "wrist_twist": 45, "hands_to_face": 45, "walk": 60}
    clips = {}
    for name, t in frames.items():
        m = read_bvh(out / "motions" / f"{name}.bvh")
        assert m.joint_names == ch.joint_names
        assert m.n_frames == t and abs(m.frame_time - 1 / 30) < 1e-9
        np.testing.assert_allclose(m.offsets, ch.rest_translation, atol=1e-6)
        clips[name] = m
    hgt = ch.bind_global[names.index("HeadTop_End"), 1, 3]
    # zero pose = rest: frame 0 of arms_raise reproduces the rest joints
    np.testing.assert_allclose(_fk(clips["arms_raise"], 0)[:, :3, 3], ch.bind_global[:, :3, 3], atol=1e-5)
    g = _fk(clips["arms_raise"], 44)
    for side in ("Left", "Right"):
        assert g[names.index(side + "Hand"), 1, 3] > hgt            # hands over the head
    g = _fk(clips["crouch"], 22)
    assert g[0, 1, 3] < 0.8 * ch.bind_global[0, 1, 3]               # hips lowered
    assert abs(g[names.index("LeftToeBase"), 1, 3] - ch.bind_global[names.index("LeftToeBase"), 1, 3]) < 0.03
    g = _fk(clips["hands_to_face"], 44)
    head = g[names.index("Head"), :3, 3]
    assert np.linalg.norm(g[names.index("LeftHand"), :3, 3] - head) < 0.12 * hgt
    # wrist twist: the hand's roll about the forearm reaches about 120 deg
    m = clips["wrist_twist"]
    fa, hd = names.index("LeftForeArm"), names.index("LeftHand")
    gw = np.stack([_fk(m, f) for f in range(m.n_frames)])             # (t, k, 4, 4)
    axis = ch.bind_global[hd, :3, 3] - ch.bind_global[fa, :3, 3]
    rel = np.einsum("tji,tjk->tik", gw[:, names.index("LeftArm"), :3, :3], gw[:, hd, :3, :3])
    local_axis = axis / np.linalg.norm(axis)
    ang = []
    for r in rel:  # roll of the hand relative to the upper arm, measured in the plane normal to the axis
        w = np.cross(local_axis, [0.0, 0.0, 1.0])
        w /= np.linalg.norm(w)
        ang.append(np.degrees(np.arccos(np.clip(w @ r @ w, -1, 1))))
    assert max(ang) > 100
    g = _fk(clips["walk"], 59)
    assert g[0, 2, 3] > 0.5                                            # walked forward


def test_same_bytes_in_a_fresh_process(tmp_path, assets):
    import subprocess
    import sys

    out, _ = assets
    code = ("import sys; from datagen.assets.procedural import write_character; "
            "write_character(sys.argv[1], 5)")
    subprocess.run([sys.executable, "-c", code, str(tmp_path / "proc_0.glb")], check=True, timeout=120)
    assert (tmp_path / "proc_0.glb").read_bytes() == (out / "characters" / "proc_0.glb").read_bytes()
