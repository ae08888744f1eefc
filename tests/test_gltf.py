"""glTF / GLB reader and weight hygiene: bind-pose semantics on the real characters, an
independent re-derivation of glTF skinning at the scene-graph rest, Blender's LBS on the oracle
poses, and bad or hostile files built from a minimal glTF."""

from __future__ import annotations

import base64
import copy
import json
import struct
import subprocess
import sys

import numpy as np
import pytest

from datagen.assets.gltf import load_gltf
from datagen.assets.loader import load_character
from datagen.assets.skeleton_maps import detect_convention
from datagen.assets.weights import clean_weights
from datagen.constants import MAX_INFLUENCES
from datagen.errors import (AssetError, AssetFormatError, SkinError, UnsafeAssetError,
                            UnsupportedAssetError)
from datagen.geometry.transforms import quat_mul, trs_to_matrix

from conftest import CHARACTERS, ORACLE, realdata_file

GLTF_CHARACTERS = ["RiggedSimple.glb", "RiggedFigure.glb", "CesiumMan.glb", "Fox.glb", "RecursiveSkeletons.glb",
                   "SimpleSkin.gltf", "Soldier.glb", "Xbot.glb", "RobotExpressive.glb", "bitmoji.glb",
                   "delfem2_rig_transfer_from_bvh.glb"]


# --- tiny helpers (independent of the reader) ------------------------------------------------------
def lbs(c, joint_world: np.ndarray) -> np.ndarray:
    """v' = sum_j w_j (G_j @ inverse_bind_j) v. joint_world : (k, 4, 4) -> (v, 3)."""
    skin = joint_world @ c.inverse_bind  # (k, 4, 4)
    m = np.einsum("vn,vnij->vij", c.skin_weights, skin[c.skin_joints])  # (v, 4, 4)
    return np.einsum("vij,vj->vi", m[:, :3, :3], c.vertices) + m[:, :3, 3]


def fk(c, rotations: np.ndarray | None = None, translations: np.ndarray | None = None) -> np.ndarray:
    """Scene-graph FK from base and rest TRS (exact also with non-joint nodes between joints)."""
    t = c.rest_translation if translations is None else translations
    q = c.rest_rotation if rotations is None else rotations
    local = trs_to_matrix(t, q, c.rest_scale)  # (k, 4, 4)
    rest_local = trs_to_matrix(c.rest_translation, c.rest_rotation, c.rest_scale)
    g, g_rest = np.zeros_like(local), np.zeros_like(local)
    for j, p in enumerate(c.parents):
        if p < 0:
            g[j], g_rest[j] = c.base[j] @ local[j], c.base[j] @ rest_local[j]
        else:
            off = np.linalg.solve(g_rest[p], c.base[j])  # non-joint nodes between p and j
            g[j], g_rest[j] = g[p] @ off @ local[j], g_rest[p] @ off @ rest_local[j]
    return g


def diag(v: np.ndarray) -> float:
    return float(np.linalg.norm(np.ptp(v, axis=0)))


def read_glb(path):
    """(json, bin) of a GLB, straight from the bytes."""
    data = path.read_bytes()
    n = struct.unpack_from("<I", data, 12)[0]
    doc = json.loads(data[20:20 + n])
    m = struct.unpack_from("<I", data, 20 + n)[0]
    return doc, data[28 + n: 28 + n + m]


def plain_accessor(doc, binchunk, i):
    """Float32, non-sparse accessors only (what the real skins use for POSITION and IBMs)."""
    a = doc["accessors"][i]
    v = doc["bufferViews"][a["bufferView"]]
    assert a["componentType"] == 5126 and "sparse" not in a
    n = {"VEC3": 3, "MAT4": 16}[a["type"]]
    stride = v.get("byteStride", 4 * n)
    off = v.get("byteOffset", 0) + a.get("byteOffset", 0)
    rows = [np.frombuffer(binchunk, np.float32, n, off + r * stride) for r in range(a["count"])]
    return np.array(rows, dtype=np.float64).reshape(a["count"], n)


def node_world(doc):
    nodes = doc["nodes"]
    parent = {c: i for i, nd in enumerate(nodes) for c in nd.get("children", [])}

    def local(nd):
        if "matrix" in nd:
            return np.array(nd["matrix"], float).reshape(4, 4).T
        x, y, z, w = nd.get("rotation", [0, 0, 0, 1])
        q = np.array([w, x, y, z], float)
        return trs_to_matrix(np.array(nd.get("translation", [0, 0, 0]), float), q / np.linalg.norm(q),
                             np.array(nd.get("scale", [1, 1, 1]), float))

    def world(i):
        return local(nodes[i]) if i not in parent else world(parent[i]) @ local(nodes[i])
    return [world(i) for i in range(len(nodes))]


# --- real characters ------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", GLTF_CHARACTERS)
def test_real_character_bind_pose_returns_rest(name):
    c = load_character(realdata_file(name))
    k, v = c.n_joints, len(c.vertices)
    assert c.vertices.shape == (v, 3) and c.faces.shape[1] == 3 and c.faces.max() < v and c.faces.min() >= 0
    assert c.bind_global.shape == c.inverse_bind.shape == c.base.shape == (k, 4, 4)
    assert np.allclose(c.bind_global @ c.inverse_bind, np.eye(4), atol=1e-9)
    assert all(c.parents[j] < j for j in range(k)), "parents must come before children"
    assert len(set(c.joint_names)) == k
    assert c.skin_joints.shape == c.skin_weights.shape and c.skin_weights.shape[1] <= MAX_INFLUENCES
    assert np.allclose(c.skin_weights.sum(axis=1), 1.0, atol=1e-12)
    assert np.abs(lbs(c, c.bind_global) - c.vertices).max() <= 1e-9 * diag(c.vertices)
    assert c.unit_meters == 1.0 and c.up_axis == "+Y" and len(c.sha256) == 64


@pytest.mark.parametrize("name", ["RiggedSimple.glb", "CesiumMan.glb", "Xbot.glb", "Soldier.glb", "bitmoji.glb",
                                  "RecursiveSkeletons.glb", "delfem2_rig_transfer_from_bvh.glb"])
def test_scene_rest_skinning_matches_gltf(name):
    """G_rest @ inverse_bind @ vertices == G_rest @ IBM @ raw, with G_rest, IBM, raw decoded here."""
    path = realdata_file(name)
    c = load_character(path)
    doc, binchunk = read_glb(path)
    world = node_world(doc)
    g = fk(c)
    # float32 tolerance: matrix nodes (bitmoji) are decomposed into TRS, and their float32 matrices
    # are orthogonal only to ~1e-7
    assert np.allclose(g, np.stack([world[n] for n in c.joint_nodes]), rtol=0, atol=1e-6 * (1 + np.abs(g).max()))
    # the production scene-mode FK agrees (including non-joint nodes between joints: bitmoji)
    from datagen.geometry.skinning import character_pose_globals
    from datagen.poses import identity_pose
    g_prod = character_pose_globals(c, identity_pose(c.n_joints), rest="scene")[0]
    assert np.allclose(g_prod, g, rtol=0, atol=1e-6 * (1 + np.abs(g).max()))
    expected, start = [], 0
    skinned = [i for i, nd in enumerate(doc["nodes"]) if "mesh" in nd and "skin" in nd]
    for ni in skinned:
        skin = doc["skins"][doc["nodes"][ni]["skin"]]
        ibm = plain_accessor(doc, binchunk, skin["inverseBindMatrices"]).reshape(-1, 4, 4).transpose(0, 2, 1)
        col = {int(np.flatnonzero(c.joint_nodes == n)[0]): a for a, n in enumerate(skin["joints"])}
        for prim in doc["meshes"][doc["nodes"][ni]["mesh"]]["primitives"]:
            raw = plain_accessor(doc, binchunk, prim["attributes"]["POSITION"])
            sl = slice(start, start + len(raw))
            js, ws = c.skin_joints[sl], c.skin_weights[sl]
            mats = np.stack([world[skin["joints"][col[j]]] @ ibm[col[j]] if j in col else np.full((4, 4), np.nan)
                             for j in range(c.n_joints)])  # (k, 4, 4) glTF skin matrices at rest
            m = np.einsum("vn,vnij->vij", ws, np.nan_to_num(mats)[js])
            expected.append(np.einsum("vij,vj->vi", m[:, :3, :3], raw) + m[:, :3, 3])
            start += len(raw)
    got = lbs(c, g)[:start]
    assert np.abs(got - np.concatenate(expected)).max() <= 1e-6 * diag(c.vertices)


def _oracle_cases():
    if not (ORACLE / "index.json").exists():
        return []
    return [e["pose"] for e in json.loads((ORACLE / "index.json").read_text())]


@pytest.mark.parametrize("pose", _oracle_cases() or [pytest.param("none", marks=pytest.mark.skip(
    reason="../shared/oracle is absent (Blender reference tests need it)"))])
def test_oracle_pose_lbs_matches_blender(pose):
    """Reader + scene-graph FK + a 3-line LBS reproduce Blender's armature modifier (1e-5 of bbox)."""
    entry = next(e for e in json.loads((ORACLE / "index.json").read_text()) if e["pose"] == pose)
    c = load_character(realdata_file(entry["character"]))
    spec = json.loads((ORACLE / pose).read_text())
    ref = np.load(ORACLE / entry["reference"])
    q, t = c.rest_rotation.copy(), c.rest_translation.copy()
    for name, val in spec.get("rotations", spec).items():
        if name in c.joint_names:
            j = c.joint_index(name)
            q[j] = quat_mul(q[j], np.asarray(val, float))
    if "root_translation" in spec:
        t[c.parents < 0] += np.asarray(spec["root_translation"], float)
    got = lbs(c, fk(c, q, t))[: len(ref["lbs"])]
    ok = ref["valid"]
    assert np.abs(got[ok] - ref["lbs"][ok]).max() <= 1e-5 * entry["bbox_diagonal"]


def test_robot_rigid_parts_and_unnormalized_weights_counted():
    c = load_character(realdata_file("RobotExpressive.glb"))
    r = c.report
    assert r["rigid_meshes"] == 12 and r["skins"] == 2
    assert r["weights_rows_off_1pct"] > 0 and r["weights_weight_sum_max"] > 1.7
    assert r["bind_vs_scene_rest"] > 0.1  # arms down in the scene graph, T-pose bind
    with pytest.raises(SkinError, match="strict"):
        load_character(realdata_file("RobotExpressive.glb"), strict=True)


def test_naming_is_the_retargeting_convention():
    """The reader's ``naming`` is ``skeleton_maps.detect_convention``, the one the retargeter uses."""
    if not CHARACTERS.is_dir():
        pytest.skip(reason=f"real characters not present at {CHARACTERS} (real-data tests run only beside a shared/ checkout)")
    want = {"Xbot.glb": "mixamo", "delfem2_rig_transfer_from_bvh.glb": "cmu", "RobotExpressive.glb": "blender",
            "CesiumMan.glb": "cesium_man", "bitmoji.glb": "other", "Fox.glb": "other"}
    for name, conv in want.items():
        c = load_character(realdata_file(name))
        assert c.report["naming"] == conv == (detect_convention(c.joint_names) or "other"), name


# --- minimal glTF builder ------------------------------------------------------------------------------
class Gltf:
    """A 2-joint skinned strip (like SimpleSkin) that tests edit before writing."""

    def __init__(self):
        self.bin = bytearray()
        self.doc = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0, 1]}], "buffers": [],
                    "bufferViews": [], "accessors": [], "meshes": [], "skins": []}
        pos = np.array([[x, y, 0.0] for y in (0.0, 1.0, 2.0) for x in (-0.5, 0.5)], np.float32)  # (6, 3)
        idx = np.array([0, 1, 3, 0, 3, 2, 2, 3, 5, 2, 5, 4], np.uint16)
        joints = np.zeros((6, 4), np.uint8)
        joints[:, 1] = 1
        w1 = pos[:, 1] / 2.0
        weights = np.stack([1 - w1, w1, 0 * w1, 0 * w1], axis=1).astype(np.float32)
        ibm = np.stack([np.eye(4), np.linalg.inv(trs_to_matrix(np.array([0, 1.0, 0]), np.array([1.0, 0, 0, 0]),
                                                               np.ones(3)))]).astype(np.float32)
        self.doc["meshes"].append({"primitives": [{"attributes": {
            "POSITION": self.add(pos, 5126, "VEC3"), "JOINTS_0": self.add(joints, 5121, "VEC4"),
            "WEIGHTS_0": self.add(weights, 5126, "VEC4")}, "indices": self.add(idx, 5123, "SCALAR")}]})
        self.doc["skins"].append({"joints": [1, 2], "inverseBindMatrices": self.add(
            ibm.transpose(0, 2, 1).reshape(2, 16), 5126, "MAT4")})
        self.doc["nodes"] = [{"mesh": 0, "skin": 0, "name": "body"}, {"name": "root", "children": [2]},
                             {"name": "tip", "translation": [0, 1, 0]}]

    def add(self, arr: np.ndarray, ctype: int, atype: str, normalized: bool = False) -> int:
        while len(self.bin) % 4:
            self.bin.append(0)
        self.doc["bufferViews"].append({"buffer": 0, "byteOffset": len(self.bin), "byteLength": arr.nbytes})
        self.bin += arr.tobytes()
        acc = {"bufferView": len(self.doc["bufferViews"]) - 1, "componentType": ctype, "type": atype, "count": len(arr)}
        if normalized:
            acc["normalized"] = True
        self.doc["accessors"].append(acc)
        return len(self.doc["accessors"]) - 1

    def glb(self, path) -> bytes:
        doc = copy.deepcopy(self.doc)
        binchunk = bytes(self.bin) + b"\0" * (-len(self.bin) % 4)
        doc["buffers"] = [{"byteLength": len(self.bin)}]
        js = json.dumps(doc).encode()
        js += b" " * (-len(js) % 4)
        data = (struct.pack("<III", 0x46546C67, 2, 12 + 8 + len(js) + 8 + len(binchunk))
                + struct.pack("<II", len(js), 0x4E4F534A) + js + struct.pack("<II", len(binchunk), 0x004E4942) + binchunk)
        path.write_bytes(data)
        return data

    def gltf(self, path, uri: str | None = None):
        doc = copy.deepcopy(self.doc)
        if uri is None:
            uri = "data:application/gltf-buffer;base64," + base64.b64encode(bytes(self.bin)).decode()
        doc["buffers"] = [{"byteLength": len(self.bin), "uri": uri}]
        path.write_text(json.dumps(doc))


def test_minimal_glb_loads_and_bends(tmp_path):
    g = Gltf()
    g.glb(tmp_path / "m.glb")
    c = load_gltf(tmp_path / "m.glb")
    assert c.vertices.shape == (6, 3) and c.faces.shape == (4, 3) and c.joint_names == ["root", "tip"]
    assert list(c.parents) == [-1, 0]
    assert np.allclose(c.bind_global[1][:3, 3], [0, 1, 0])
    g2 = fk(c, rotations=np.array([[1.0, 0, 0, 0], [np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)]]))
    bent = lbs(c, g2)
    assert np.allclose(bent[[0, 1]], c.vertices[[0, 1]])  # weight 1 on the root
    assert np.allclose(bent[5], [0 - 1.0, 1 + 0.5, 0])  # top right corner rotated 90 deg about the tip joint


def test_gltf_data_uri_and_external_buffer(tmp_path):
    g = Gltf()
    g.gltf(tmp_path / "a.gltf")
    assert load_character(tmp_path / "a.gltf").vertices.shape == (6, 3)
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "b.bin").write_bytes(bytes(g.bin))
    g.gltf(tmp_path / "b.gltf", uri="sub/b.bin")
    assert load_character(tmp_path / "b.gltf").faces.shape == (4, 3)


def _fails(path, cls, *words):
    with pytest.raises(cls) as e:
        load_character(path)
    assert isinstance(e.value, AssetError) and str(path) in str(e.value)
    for w in words:
        assert w in str(e.value)


@pytest.mark.parametrize("uri", ["../x.bin", "/etc/passwd", "sub/../../x.bin", "file:///etc/passwd",
                                 "http://example.com/x.bin", "..%2Fx.bin"])
def test_buffer_uri_outside_folder_is_unsafe(tmp_path, uri):
    g = Gltf()
    (tmp_path / "x.bin").write_bytes(bytes(g.bin))
    (tmp_path / "in").mkdir()
    g.gltf(tmp_path / "in" / "a.gltf", uri=uri)
    _fails(tmp_path / "in" / "a.gltf", UnsafeAssetError, "outside")


def test_truncated_glb(tmp_path):
    data = Gltf().glb(tmp_path / "m.glb")
    (tmp_path / "t.glb").write_bytes(data[: len(data) - 40])
    _fails(tmp_path / "t.glb", AssetFormatError, "truncated")
    (tmp_path / "h.glb").write_bytes(data[:10])
    _fails(tmp_path / "h.glb", AssetFormatError, "truncated")


def test_glb_without_skin(tmp_path):
    g = Gltf()
    del g.doc["nodes"][0]["skin"]
    g.glb(tmp_path / "m.glb")
    _fails(tmp_path / "m.glb", SkinError, "no skinned mesh")


def test_nan_and_negative_weights(tmp_path):
    """Dropped and the row renormalized (``tests/test_weight_repair.py``); refused when strict."""
    for bad, word in ((np.nan, "NaN"), (-0.5, "negative")):
        g = Gltf()
        w = np.full((6, 4), 0.25, np.float32)
        w[3, 0] = bad
        g.doc["meshes"][0]["primitives"][0]["attributes"]["WEIGHTS_0"] = g.add(w, 5126, "VEC4")
        g.glb(tmp_path / "m.glb")
        c = load_character(tmp_path / "m.glb")
        assert c.weight_repairs == {"entries_dropped": 1, "rows_renormalized": 1, "rows_filled": 0}
        assert np.allclose(c.skin_weights.sum(axis=1), 1.0)
        with pytest.raises(SkinError, match=f"strict: 1 skin weights are NaN, inf or negative .*{word}"):
            load_character(tmp_path / "m.glb", strict=True)


def test_accessor_past_its_buffer_view(tmp_path):
    g = Gltf()
    g.doc["accessors"][0]["count"] = 7  # 7 * 12 bytes > the 72-byte view
    g.glb(tmp_path / "m.glb")
    _fails(tmp_path / "m.glb", AssetFormatError, "need", "bufferView")
    g = Gltf()
    g.doc["bufferViews"][0]["byteStride"] = 16  # 5 * 16 + 12 > 72
    g.glb(tmp_path / "s.glb")
    _fails(tmp_path / "s.glb", AssetFormatError, "stride")
    g = Gltf()
    g.doc["bufferViews"][0]["byteLength"] = 10 ** 9  # view claims more than the buffer
    g.glb(tmp_path / "v.glb")
    _fails(tmp_path / "v.glb", AssetFormatError, "inside the buffer")


def test_required_extension_unsupported(tmp_path):
    g = Gltf()
    g.doc["extensionsRequired"] = ["KHR_mesh_quantization", "EXT_mesh_gpu_instancing"]  # Draco: test_gltf_compressed
    g.glb(tmp_path / "m.glb")
    _fails(tmp_path / "m.glb", UnsupportedAssetError, "EXT_mesh_gpu_instancing")
    g.doc["extensionsRequired"] = ["KHR_mesh_quantization", "KHR_materials_emissive_strength"]
    g.glb(tmp_path / "ok.glb")
    assert load_character(tmp_path / "ok.glb").n_joints == 2


def test_other_extension_and_bad_json(tmp_path):
    (tmp_path / "a.obj").write_text("v 0 0 0\n")
    _fails(tmp_path / "a.obj", UnsupportedAssetError, ".obj")
    (tmp_path / "b.gltf").write_text("{not json")
    _fails(tmp_path / "b.gltf", AssetFormatError, "JSON")


def test_node_cycle_two_parents_and_bad_child(tmp_path):
    g = Gltf()
    g.doc["nodes"][2]["children"] = [1]  # the tip holds its parent
    g.glb(tmp_path / "c.glb")
    _fails(tmp_path / "c.glb", AssetFormatError,
           "cycle: nodes[2] ('tip').children holds nodes[1] ('root'), an ancestor of nodes[2]")
    g = Gltf()  # a cycle away from the scene's tree, through an unnamed node
    g.doc["nodes"] += [{"name": "a", "children": [4]}, {"children": [5]}, {"name": "c", "children": [3]}]
    g.glb(tmp_path / "c3.glb")
    _fails(tmp_path / "c3.glb", AssetFormatError, "nodes[3] -> nodes[4] -> nodes[5] -> nodes[3]")
    g = Gltf()
    g.doc["nodes"][2]["children"] = [2]
    g.glb(tmp_path / "self.glb")
    _fails(tmp_path / "self.glb", AssetFormatError, "nodes[2] ('tip') lists itself as a child")
    g = Gltf()
    g.doc["nodes"][0]["children"] = [2]  # the tip under the mesh node and under the root
    g.glb(tmp_path / "two.glb")
    _fails(tmp_path / "two.glb", AssetFormatError,
           "nodes[2] ('tip') has two parents, nodes[0] ('body') and nodes[1] ('root')")
    g = Gltf()
    g.doc["nodes"][1]["children"] = [99]
    g.glb(tmp_path / "d.glb")
    _fails(tmp_path / "d.glb", AssetFormatError, "99")


def test_scene_roots_are_roots(tmp_path):
    """glTF 2.0: a scene lists root nodes; listing a node that is another's child is malformed."""
    from datagen.assets.clips import read_clip_file

    g = Gltf()
    g.doc["scenes"][0]["nodes"] = [0, 1, 2]  # the tip is the root's child
    g.glb(tmp_path / "r.glb")
    _fails(tmp_path / "r.glb", AssetFormatError, "scenes[0].nodes lists nodes[2] ('tip'), a child of nodes[1] ('root')")
    with pytest.raises(AssetFormatError, match=r"scenes\[0\]\.nodes lists nodes\[2\]"):
        read_clip_file(tmp_path / "r.glb")  # the clip reader checks its file the same way
    g = Gltf()
    g.doc["scenes"].append({"nodes": [2]})  # a scene other than the one read
    g.glb(tmp_path / "s.glb")
    _fails(tmp_path / "s.glb", AssetFormatError, "scenes[1].nodes lists nodes[2] ('tip'), a child of nodes[1]")
    g = Gltf()
    g.doc["nodes"][2].pop("name")
    g.doc["scenes"][0]["nodes"] = [2, 0, 1]
    g.glb(tmp_path / "u.glb")
    _fails(tmp_path / "u.glb", AssetFormatError, "scenes[0].nodes lists nodes[2], a child of nodes[1] ('root')")
    g = Gltf()  # roots only: fine
    g.doc["scenes"].append({"nodes": [1]})
    g.glb(tmp_path / "ok.glb")
    assert load_character(tmp_path / "ok.glb").n_joints == 2


def test_quantized_sparse_strip_rigid_and_second_weight_set(tmp_path):
    g = Gltf()
    prim = g.doc["meshes"][0]["primitives"][0]
    # normalized uint16 weights, plus an empty second JOINTS/WEIGHTS set
    w = np.zeros((6, 4), np.uint16)
    w[:, 0] = 65535
    prim["attributes"]["WEIGHTS_0"] = g.add(w, 5123, "VEC4", normalized=True)
    prim["attributes"]["JOINTS_1"] = g.add(np.ones((6, 4), np.uint8), 5121, "VEC4")
    prim["attributes"]["WEIGHTS_1"] = g.add(np.zeros((6, 4), np.uint8), 5121, "VEC4", normalized=True)
    # sparse: vertex 4 moved to x = -3
    pa = g.doc["accessors"][prim["attributes"]["POSITION"]]
    si = g.add(np.array([4], np.uint16), 5123, "SCALAR")
    sv = g.add(np.array([[-3.0, 2.0, 0.0]], np.float32), 5126, "VEC3")
    pa["sparse"] = {"count": 1, "indices": {"bufferView": g.doc["accessors"][si]["bufferView"], "componentType": 5123},
                    "values": {"bufferView": g.doc["accessors"][sv]["bufferView"]}}
    # a second primitive as a triangle strip, and a lines primitive (skipped)
    strip = g.add(np.array([0, 1, 2, 3], np.uint16), 5123, "SCALAR")
    prim2 = {"attributes": dict(prim["attributes"]), "indices": strip, "mode": 5}
    prim2["attributes"].pop("JOINTS_1"), prim2["attributes"].pop("WEIGHTS_1")
    g.doc["meshes"][0]["primitives"] += [prim2, {"attributes": {"POSITION": prim["attributes"]["POSITION"]}, "mode": 1}]
    # a rigid box under the tip joint
    g.doc["meshes"].append({"primitives": [{"attributes": {"POSITION": g.add(
        np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32), 5126, "VEC3")}}]})
    g.doc["nodes"][2]["children"] = [3]
    g.doc["nodes"].append({"mesh": 1, "translation": [0, 0, 1]})
    g.glb(tmp_path / "m.glb")
    c = load_character(tmp_path / "m.glb")
    assert c.vertices.shape == (6 + 6 + 3, 3)
    assert np.allclose(c.vertices[4], [-3, 2, 0])
    assert np.allclose(c.vertices[12:], [[0, 1, 1], [1, 1, 1], [0, 2, 1]])  # tip at y=1, node z+1
    assert c.faces.shape == (4 + 2 + 1, 3)
    assert c.faces[4].tolist() == [6, 7, 8] and c.faces[5].tolist() == [7, 9, 8]  # strip keeps the winding
    assert np.all(c.skin_joints[12:, 0] == 1) and np.allclose(c.skin_weights[12:, 0], 1.0)
    assert np.allclose(c.skin_weights[:12, 0], 1.0) and np.all(c.skin_joints[:12, 0] == 0)
    assert c.report["skipped_primitives"] == 1 and c.report["rigid_meshes"] == 1
    assert c.report["weights_influence_slots_in_file"] == 8
    g2 = fk(c, rotations=np.array([[1.0, 0, 0, 0], [0.0, 0, 1, 0]]))  # tip turned 180 deg about y
    assert np.allclose(lbs(c, g2)[12:], [[0, 1, -1], [-1, 1, -1], [0, 2, -1]])  # the box follows rigidly


# --- weight hygiene -----------------------------------------------------------------------------------
def test_clean_weights_normalizes_merges_fills_and_truncates():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(5, 3))
    j = np.array([[0, 1, 1, 2], [2, 0, 0, 0], [0, 0, 0, 0], [3, 2, 1, 0], [1, 0, 0, 0]])
    w = np.array([[0.2, 0.3, 0.3, 0.2], [0.5, 0, 0, 0], [0, 0, 0, 0], [0.1, 0.2, 0.3, 0.4], [1.0, 0, 0, 0]])
    v[2] = v[4] + 1e-3  # the zero row's nearest weighted vertex is 4
    tj, tw, rep = clean_weights(j, w, v, n_joints=4, strict=False, path="x")
    assert tj.dtype == np.int32 and tw.shape == (5, 4)
    assert np.allclose(tw.sum(axis=1), 1)
    assert tj[0, 0] == 1 and np.isclose(tw[0, 0], 0.6)  # merged 0.3 + 0.3
    assert tj[1, 0] == 2 and np.isclose(tw[1, 0], 1.0)  # 0.5 -> 1
    assert tj[2, 0] == 1 and np.isclose(tw[2, 0], 1.0)  # filled from vertex 4
    assert tj[3].tolist() == [0, 1, 2, 3]  # sorted by weight
    assert rep["slots_merged"] == 1 and rep["rows_off_1pct"] == 1 and rep["rows_zero_filled"] == 1
    wide_j = np.tile(np.arange(10), (2, 1))
    wide_w = np.tile(np.linspace(1, 0.1, 10), (2, 1))
    tj, tw, rep = clean_weights(wide_j, wide_w, v[:2], n_joints=10)
    assert tw.shape == (2, MAX_INFLUENCES) and rep["rows_truncated"] == 2 and tj[0, 0] == 0
    with pytest.raises(SkinError, match="strict"):
        clean_weights(j, w, v, n_joints=4, strict=True, path="x")
    with pytest.raises(SkinError, match="joint index 7"):
        clean_weights(np.array([[7]]), np.array([[1.0]]), v[:1], n_joints=4, path="x")
    with pytest.raises(SkinError, match="inf"):
        clean_weights(np.array([[0]]), np.array([[np.inf]]), v[:1], n_joints=4, strict=True, path="x")
    with pytest.raises(SkinError, match="no vertex"):
        clean_weights(np.zeros((2, 1)), np.zeros((2, 1)), v[:2], n_joints=4, path="x")


def test_malformed_document_types(tmp_path):
    g = Gltf()
    g.doc["meshes"][0]["primitives"][0]["attributes"] = ["POSITION"]  # a list, not an object
    g.glb(tmp_path / "m.glb")
    _fails(tmp_path / "m.glb", AssetFormatError, "malformed")
    g = Gltf()
    g.doc["skins"][0]["joints"] = [1, 5]
    g.glb(tmp_path / "j.glb")
    _fails(tmp_path / "j.glb", AssetFormatError, "joints")


def test_readers_do_not_import_the_loader():
    """loader.py dispatches to gltf.py and fbx.py; they share readers.py, never import loader."""
    code = ("import sys, datagen.assets.gltf, datagen.assets.fbx; "
            "print('datagen.assets.loader' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"
