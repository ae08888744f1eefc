"""FBX reader (ufbx in a child process): Mixamo Y Bot counts and bind semantics, and bad files."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import realdata_file
from datagen.assets.fbx import fan_triangulate, load_fbx, looks_like_fbx
from datagen.assets.loader import load_character
from datagen.errors import AssetError, AssetFormatError
from datagen.geometry.transforms import trs_to_matrix


def lbs(c, joint_world):
    """v' = sum_j w_j (G_j @ inverse_bind_j) v. joint_world : (k, 4, 4) -> (v, 3)."""
    m = np.einsum("vn,vnij->vij", c.skin_weights, (joint_world @ c.inverse_bind)[c.skin_joints])
    return np.einsum("vij,vj->vi", m[:, :3, :3], c.vertices) + m[:, :3, 3]


def scene_rest(c):
    """base @ TRS chain (FBX: base is the scene parent's node_to_world)."""
    local = trs_to_matrix(c.rest_translation, c.rest_rotation, c.rest_scale)
    g = np.zeros_like(local)
    for j, p in enumerate(c.parents):
        g[j] = c.base[j] @ local[j] if p < 0 else g[p] @ np.linalg.solve(g[p], c.base[j]) @ local[j]
    return g


@pytest.fixture(scope="module")
def ybot():
    return load_character(realdata_file("Y_Bot.fbx"))


def test_ybot_counts_units_and_names(ybot):
    # SOURCES.md: 27850 vertices / 55320 tris, 65 bones (52 skin clusters), FBX unit cm, Y up
    assert ybot.vertices.shape == (27850, 3) and ybot.faces.shape == (55320, 3) and ybot.n_joints == 65
    assert ybot.report["file_unit_meters"] == pytest.approx(0.01) and ybot.unit_meters == 1.0
    assert ybot.report["naming"] == "mixamo" and ybot.joint_names[0] == "mixamorig:Hips"
    assert ybot.report["weights_unweighted_joints"] == 65 - 52
    assert 1.7 < np.ptp(ybot.vertices[:, 1]) < 1.9  # meters, Y up: a 1.8 m figure
    assert set(ybot.report["anim_stacks"]) == {"Take 001", "mixamo.com"}


def test_ybot_bind_lbs_reproduces_rest_mesh(ybot):
    d = float(np.linalg.norm(np.ptp(ybot.vertices, axis=0)))
    assert np.abs(lbs(ybot, ybot.bind_global) - ybot.vertices).max() <= 1e-9 * d
    # the scene-graph rest (node_to_world) differs from the cluster binds by ~1e-6 only
    assert np.abs(lbs(ybot, scene_rest(ybot)) - ybot.vertices).max() <= 1e-6 * d
    assert np.all(ybot.parents[1:] < np.arange(1, ybot.n_joints)) and ybot.parents[0] == -1


def test_samba_loads():
    c = load_character(realdata_file("Samba_Dancing.fbx"))
    assert c.vertices.shape == (27850, 3) and c.faces.shape == (55320, 3) and c.n_joints == 67


def test_not_fbx_and_truncated_fbx(tmp_path):
    bad = tmp_path / "a.fbx"
    bad.write_bytes(b"this is not an fbx file\n" * 10)
    with pytest.raises(AssetFormatError, match="not an FBX") as e:
        load_fbx(bad)
    assert str(bad) in str(e.value)
    data = realdata_file("Y_Bot.fbx").read_bytes()
    cut = tmp_path / "cut.fbx"
    cut.write_bytes(data[:5000])
    with pytest.raises(AssetError) as e:
        load_character(cut)
    assert isinstance(e.value, AssetFormatError) and str(cut) in str(e.value) and "FBX" in str(e.value)


def test_fbx_magic_and_fan_triangulation():
    assert looks_like_fbx(b"Kaydara FBX Binary  \x00\x1a\x00")
    assert looks_like_fbx(b"; FBX 7.4.0 project file\n")
    assert not looks_like_fbx(b"glTF....")
    faces = np.array([[0, 4], [4, 3], [7, 2], [9, 5]])  # quad, triangle, a 2-corner face, pentagon
    vidx = np.arange(14) + 100
    tri, skipped = fan_triangulate(faces, vidx)
    assert skipped == 1
    assert tri.tolist() == [[100, 101, 102], [100, 102, 103], [104, 105, 106],
                            [109, 110, 111], [109, 111, 112], [109, 112, 113]]
    with pytest.raises(ValueError):
        fan_triangulate(np.array([[0, 4]]), vidx[:3])
