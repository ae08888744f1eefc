"""POSE.json reading, mesh writers and ``datagen pose``."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from datagen.assets.pose_io import parse_pose, read_pose_json, write_mesh
from datagen.cli import main
from datagen.errors import AssetError
from datagen.geometry.sampling import vertex_normals

from conftest import CHARACTERS, MOTIONS, ORACLE
from test_skinning import chain_character, cylinder


def _write(tmp_path, obj, name="pose.json"):
    p = tmp_path / name
    p.write_text(json.dumps(obj) if not isinstance(obj, str) else obj)
    return p


def test_read_pose_names_node_indices_and_root_translation(tmp_path):
    c = chain_character()  # joints j0..j4 on nodes 10..14
    q = [np.cos(0.3), np.sin(0.3), 0.0, 0.0]
    pose = read_pose_json(_write(tmp_path, {"j1": q, "#13": [2.0, 0, 0, 0], "root_translation": [1, 2, 3]}), c)
    assert pose.rotations.shape == (1, 5, 4) and pose.root_translation.shape == (1, 3)
    np.testing.assert_allclose(pose.rotations[0, 1], q)
    np.testing.assert_allclose(pose.rotations[0, 3], [1, 0, 0, 0])  # normalized
    np.testing.assert_allclose(pose.rotations[0, [0, 2, 4]], np.tile([1.0, 0, 0, 0], (3, 1)))
    np.testing.assert_allclose(pose.root_translation[0], [1, 2, 3])


@pytest.mark.parametrize("obj,match", [
    ({"nope": [1, 0, 0, 0]}, "unknown joint 'nope'"),
    ({"#99": [1, 0, 0, 0]}, "unknown joint '#99'"),
    ({"j1": [1, 0, 0]}, "'j1' must be a list of 4 numbers"),
    ({"j1": [0, 0, 0, 0]}, "quaternion of joint 'j1' is zero"),
    ({"j1": [1, 0, 0, "x"]}, "'j1' must be a list of 4 numbers"),
    ({"root_translation": [0, 0]}, "'root_translation' must be a list of 3 numbers"),
    ([1, 2], "must hold a JSON object"),
])
def test_read_pose_errors_name_the_problem(tmp_path, obj, match):
    with pytest.raises(AssetError, match=match):
        read_pose_json(_write(tmp_path, obj), chain_character())


@pytest.mark.parametrize("text", ["{not json", '{"j1": [NaN, 0, 0, 0]}'])
def test_read_pose_rejects_non_json(tmp_path, text):
    with pytest.raises(AssetError, match="not a JSON pose file"):
        read_pose_json(_write(tmp_path, text), chain_character())


def test_parse_pose_matches_file_reader(tmp_path):
    c = chain_character()
    obj = {"j2": [0.5, 0.5, 0.5, 0.5]}
    np.testing.assert_array_equal(parse_pose(obj, c).rotations, read_pose_json(_write(tmp_path, obj), c).rotations)


@pytest.mark.parametrize("ext", [".ply", ".obj", ".glb", ".npz"])
def test_write_mesh_keeps_vertex_order(tmp_path, ext):
    verts, faces = cylinder(rings=5, sections=8)
    normals = vertex_normals(verts, faces)
    path = tmp_path / f"m{ext}"
    write_mesh(path, verts, faces, normals)
    if ext == ".npz":
        d = np.load(path)
        assert d["vertices"].dtype == np.float64 and d["vertices"].shape == verts.shape
        np.testing.assert_array_equal(d["vertices"], verts)
        np.testing.assert_array_equal(d["faces"], faces)
        np.testing.assert_allclose(np.linalg.norm(d["normals"], axis=1), 1.0, atol=1e-12)
        return
    m = trimesh.load(path, process=False, force="mesh")
    np.testing.assert_allclose(m.vertices, verts, atol=1e-6)  # .glb stores float32
    np.testing.assert_array_equal(m.faces, faces)


def test_vertex_normals_point_outward():
    verts, faces = cylinder()
    n = vertex_normals(verts, faces)
    side = np.abs(verts[:, 1] - 1.0) < 0.5  # away from the caps
    radial = verts[side] * [1, 0, 1]
    assert np.all(np.sum(n[side] * radial, axis=1) > 0.99 * np.linalg.norm(radial, axis=1))


# ------------------------------------------------------------------------------------------
# the command
# ------------------------------------------------------------------------------------------
def _oracle_case(name="Fox"):
    if not (ORACLE / "index.json").exists():
        pytest.skip(reason="../shared/oracle is absent (Blender references)")
    for e in json.loads((ORACLE / "index.json").read_text()):
        if e["character"].startswith(name):
            return e
    pytest.skip(reason=f"../shared/oracle/index.json has no {name} case")


@pytest.mark.parametrize("method", ["lbs", "dqs"])
def test_pose_command_matches_blender(tmp_path, method):
    e = _oracle_case()
    out = tmp_path / "posed.npz"
    rc = main(["pose", str(CHARACTERS / e["character"]), "--pose", str(ORACLE / e["pose"]),
               "--skinning", method, "-o", str(out)])
    assert rc == 0
    d, ref = np.load(out), np.load(ORACLE / e["reference"])
    assert d["vertices"].dtype == np.float64 and d["normals"].shape == d["vertices"].shape
    n, valid = len(ref[method]), ref["valid"]
    err = np.abs(d["vertices"][:n][valid] - ref[method][valid]).max() / e["bbox_diagonal"]
    assert err <= 1e-5
    norms = np.linalg.norm(d["normals"][:n][valid], axis=1)
    np.testing.assert_allclose(norms, 1.0, atol=1e-9)


def test_pose_command_writes_ply(tmp_path):
    e = _oracle_case()
    out = tmp_path / "sub" / "posed.ply"
    assert main(["pose", str(CHARACTERS / e["character"]), "--pose", str(ORACLE / e["pose"]), "-o", str(out)]) == 0
    ref = np.load(ORACLE / e["reference"])
    m = trimesh.load(out, process=False)
    valid = ref["valid"]
    err = np.abs(m.vertices[:len(valid)][valid] - ref["lbs"][valid]).max() / e["bbox_diagonal"]
    assert err <= 1e-5


def test_pose_command_errors(tmp_path, capsys):
    e = _oracle_case()
    char = str(CHARACTERS / e["character"])
    assert main(["pose", char, "--pose", str(ORACLE / e["pose"]), "-o", str(tmp_path / "x.stl")]) == 1
    assert "expected a file ending in" in capsys.readouterr().err
    bad = _write(tmp_path, {"no_such_joint": [1, 0, 0, 0]})
    assert main(["pose", char, "--pose", str(bad), "-o", str(tmp_path / "x.npz")]) == 2
    assert "unknown joint 'no_such_joint'" in capsys.readouterr().err
    assert main(["pose", char, "--pose", str(tmp_path / "missing.json"), "-o", str(tmp_path / "x.npz")]) == 2


def test_pose_command_from_motion(tmp_path, capsys):
    char, bvh = CHARACTERS / "delfem2_rig_transfer_from_bvh.glb", MOTIONS / "cmu_walk_delfem2.bvh"
    if not (char.exists() and bvh.exists()):
        pytest.skip(reason="../shared/realdata lacks delfem2_rig_transfer_from_bvh.glb or cmu_walk_delfem2.bvh")
    out = tmp_path / "walk.npz"
    assert main(["pose", str(char), "--motion", str(bvh), "--frame", "40", "--skinning", "dqs", "-o", str(out)]) == 0
    v = np.load(out)["vertices"]
    from datagen.assets.loader import load_character

    rest = load_character(char).vertices
    assert v.shape == rest.shape and np.all(np.isfinite(v))
    assert np.abs(v - rest).max() > 1e-3 * np.linalg.norm(np.ptp(rest, axis=0))  # frame 40 is not the bind pose
    assert main(["pose", str(char), "--motion", str(bvh), "--frame", "100000", "-o", str(out)]) == 1
    assert "--frame 100000" in capsys.readouterr().err


def _anim_entry(file: str, clip: str):
    index = ORACLE / "anim" / "index.json"
    if not index.exists():
        pytest.skip(reason="../shared/oracle/anim is absent (Blender references)")
    for e in json.loads(index.read_text()):
        if e["file"] == file and e["clip"] == clip:
            return e
    pytest.skip(reason=f"../shared/oracle/anim has no {file} {clip}")


@pytest.mark.parametrize("method", ["lbs", "dqs"])
def test_pose_command_own_clip_at_a_time_matches_blender(tmp_path, method):
    e = _anim_entry("Fox.glb", "Walk")
    char = CHARACTERS / "Fox.glb"
    ref = np.load(ORACLE / "anim" / e["npz"])
    out = tmp_path / "fox.npz"
    i = 2
    assert main(["pose", str(char), "--motion", f"{char}#Walk", "--time", repr(e["times"][i]),
                 "--skinning", method, "-o", str(out)]) == 0
    got = np.load(out)["vertices"]
    assert np.abs(got - ref[e["keys"][method]][i]).max() <= 1e-5 * e["bbox_diagonal"][i]
    # the same key as a frame of the clip's own 24 fps, and by index
    assert main(["pose", str(char), "--motion", f"{char}#1", "--frame", str(round(e["frames"][i])),
                 "--skinning", method, "-o", str(tmp_path / "f.npz")]) == 0
    assert np.allclose(np.load(tmp_path / "f.npz")["vertices"], got, atol=1e-6 * e["bbox_diagonal"][i])


def test_pose_command_clip_errors_and_inline_rest_pose(tmp_path, capsys):
    char = CHARACTERS / "Fox.glb"
    if not char.exists():
        pytest.skip(reason="../shared/realdata lacks Fox.glb")
    out = str(tmp_path / "x.npz")
    assert main(["pose", str(char), "--motion", f"{char}#Gallop", "-o", out]) == 2
    assert "no clip 'Gallop'; the file has 3 clip(s): #Survey, #Walk, #Run" in capsys.readouterr().err
    assert main(["pose", str(char), "--motion", f"{char}#Walk", "--time", "5", "-o", out]) == 1
    assert "--time 5: Fox.glb#Walk spans 0..0.708333 s" in capsys.readouterr().err
    assert main(["pose", str(char), "--motion", f"{char}#Walk", "--frame", "18", "-o", out]) == 1
    assert "has frames 0..17 at 24 fps" in capsys.readouterr().err
    assert main(["pose", str(char), "--pose", "{}", "--frame", "3", "-o", out]) == 1
    assert main(["pose", str(char), "--pose", "{}", "-o", out]) == 0
    from datagen.assets.loader import load_character

    c = load_character(char)  # the Fox's scene-graph rest is its bind pose
    assert np.abs(np.load(out)["vertices"] - c.vertices).max() <= 1e-6 * np.linalg.norm(np.ptp(c.vertices, axis=0))


def test_pose_command_bvh_at_a_time_interpolates_frames(tmp_path):
    char, bvh = CHARACTERS / "delfem2_rig_transfer_from_bvh.glb", MOTIONS / "cmu_walk_delfem2.bvh"
    if not (char.exists() and bvh.exists()):
        pytest.skip(reason="../shared/realdata lacks delfem2_rig_transfer_from_bvh.glb or cmu_walk_delfem2.bvh")
    from datagen.assets.bvh import read_bvh

    ft = read_bvh(bvh).frame_time
    a, b, mid = (tmp_path / f"{n}.npz" for n in "abm")
    assert main(["pose", str(char), "--motion", str(bvh), "--frame", "40", "-o", str(a)]) == 0
    assert main(["pose", str(char), "--motion", str(bvh), "--time", repr(40 * ft), "-o", str(b)]) == 0
    assert np.allclose(np.load(a)["vertices"], np.load(b)["vertices"], atol=1e-9)
    assert main(["pose", str(char), "--motion", str(bvh), "--time", repr(40.5 * ft), "-o", str(mid)]) == 0
    va, vm = np.load(a)["vertices"], np.load(mid)["vertices"]
    assert 0 < np.abs(vm - va).max() < 0.05 * np.linalg.norm(np.ptp(va, axis=0))
