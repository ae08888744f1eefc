"""Canonical hips frame and the shared similarity normalization."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from datagen.geometry.normalize import (
    canonical_frame,
    find_joint,
    normalization,
    similarity_inverse,
    LEFT_UP_LEG_NAMES,
)
from datagen.geometry.transforms import apply, axis_angle_to_quat, quat_to_matrix
from datagen.joint_names import normalize_joint_name

# an upright character in its own frame: +Y up, facing +Z, its left on +X
CANON = {"Hips": [0, 1.0, 0], "LeftUpLeg": [0.1, 0.9, 0.0], "RightUpLeg": [-0.1, 0.9, 0.0],
         "Spine": [0, 1.2, 0], "Head": [0, 1.7, 0.05], "LeftFoot": [0.12, 0.05, 0]}


def _posed(names, rng):
    """The canonical skeleton under a random rigid motion (returns positions and that motion)."""
    rot = quat_to_matrix(axis_angle_to_quat(rng.normal(size=3), rng.uniform(0, np.pi)))
    t = rng.normal(size=3) * 5
    pos = np.array(list(CANON.values())) @ rot.T + t
    return pos, rot, t


@pytest.mark.parametrize("style", [
    {"Hips": "mixamorig:Hips", "LeftUpLeg": "mixamorig:LeftUpLeg", "RightUpLeg": "mixamorig:RightUpLeg"},
    {"Hips": "hip", "LeftUpLeg": "lThigh", "RightUpLeg": "rThigh"},          # Poser / DAZ
    {"Hips": "Hips", "LeftUpLeg": "UpperLeg_L", "RightUpLeg": "UpperLeg_R"},  # Bandai
    {"Hips": "Hips", "LeftUpLeg": "UpperLeg.L", "RightUpLeg": "UpperLeg.R"},  # RobotExpressive
    {"Hips": "Hips", "LeftUpLeg": "LeftHip", "RightUpLeg": "RightHip"},      # MocapBank
])
def test_canonical_frame_recovers_hips_frame(style):
    names = [style.get(n, n) for n in CANON]
    pos, rot, t = _posed(names, np.random.default_rng(len(names[1])))
    f = canonical_frame(pos, names)
    assert np.allclose(f[:3, :3] @ f[:3, :3].T, np.eye(3), atol=1e-12)
    assert np.isclose(np.linalg.det(f[:3, :3]), 1.0)
    local = apply(f, pos)
    assert np.allclose(local[0], 0, atol=1e-12)  # origin at hips
    lr = local[1] - local[2]
    assert np.allclose(lr / np.linalg.norm(lr), [1, 0, 0], atol=1e-12)  # right -> left on +X
    assert local[4][1] > 0.6  # head up (+Y)
    # the character's own +Z (forward) maps to +Z
    assert np.allclose(f[:3, :3] @ rot @ [0, 0, 1], [0, 0, 1], atol=1e-12)


def test_identity_when_joints_missing_or_degenerate():
    pos = np.random.default_rng(0).normal(size=(4, 3))
    fox = ["_rootJoint", "b_Hip_01", "b_LeftLeg01_015", "b_RightLeg01_019"]
    assert np.array_equal(canonical_frame(pos, fox), np.eye(4))
    collinear = np.array([[0, 0, 0], [1.0, 0, 0], [-1.0, 0, 0]])
    assert np.array_equal(canonical_frame(collinear, ["Hips", "LeftUpLeg", "RightUpLeg"]), np.eye(4))


def test_explicit_indices_and_names():
    names = ["a", "b", "c", "Spine", "Head", "LeftFoot"]
    pos, rot, t = _posed(names, np.random.default_rng(3))
    f = canonical_frame(pos, names, hips=0, left_up_leg="b", right_up_leg=2)
    assert np.allclose(apply(f, pos[0]), 0, atol=1e-12)
    assert np.allclose(f[:3, :3] @ rot @ [0, 0, 1], [0, 0, 1], atol=1e-12)
    with pytest.raises(ValueError, match="joint index"):
        canonical_frame(pos, names, hips=9)


def test_name_normalization_prefers_up_leg_over_hip_joint():
    assert normalize_joint_name("mixamorig:LeftUpLeg") == "leftupleg"
    assert normalize_joint_name("L_legUpper0001_bind_JNT") == "llegupper0001"  # digits tell segments apart
    cmu = ["Hips", "LHipJoint", "LeftUpLeg", "RHipJoint", "RightUpLeg"]
    assert find_joint(cmu, LEFT_UP_LEG_NAMES) == 2
    assert find_joint(["C_pelvis_JNT", "L_legUpper_bind_JNT"], LEFT_UP_LEG_NAMES) == 1


def test_normalization_bounds_and_inverse():
    rng = np.random.default_rng(5)
    src = rng.normal(size=(500, 3)) * [0.3, 1.0, 0.2] + 7
    tgt = rng.normal(size=(400, 3)) * [1.0, 0.5, 0.2] + 6
    names = list(CANON)
    pos, _, _ = _posed(names, rng)
    rigid = canonical_frame(pos, names)
    n = normalization(rigid, [src, tgt], extent=0.95)
    both = np.concatenate([apply(n, src), apply(n, tgt)])
    assert np.all(np.abs(both) <= 0.95 + 1e-12)
    assert np.isclose(np.abs(both).max(), 0.95)
    lo, hi = both.min(0), both.max(0)
    assert np.allclose((lo + hi) / 2, 0, atol=1e-12)  # centred
    lin = n[:3, :3]
    s = np.linalg.norm(lin[:, 0])
    assert np.allclose(lin.T @ lin, s * s * np.eye(3))  # uniform scale, no shear
    to_asset = similarity_inverse(n)
    assert np.allclose(to_asset @ n, np.eye(4), atol=1e-12)
    assert np.allclose(apply(to_asset, apply(n, src)), src, atol=1e-12)
    with pytest.raises(ValueError, match="too small"):
        normalization(np.eye(4), [np.ones((3, 3))])
    with pytest.raises(ValueError, match="no"):
        normalization(np.eye(4), [np.zeros((0, 3))])


def test_geometry_does_not_import_assets():
    """The layers import downwards: the shared name normalizer sits at the package root."""
    code = "import sys, datagen.geometry.normalize; print(any(m.startswith('datagen.assets') for m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"
