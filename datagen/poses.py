"""Poses for pair synthesis: frame selection, rest-pose draws, finger and twist augmentation.

Every function takes an explicit ``np.random.Generator``; the caller derives it from (manifest
seed, pair identity), so a pose never depends on worker order.

Finger augmentation (``finger_pose``) draws anatomically plausible finger poses. Ranges, in
degrees (flexion toward the palm only; abduction about the palm normal at the first joint):

=========  =======================  ==================  ==================  ==============
finger     joint 1 (MCP / CMC)      joint 2 (PIP / MCP)  joint 3 (DIP / IP)  abduction (j1)
=========  =======================  ==================  ==================  ==============
index..    0 .. 90                  0 .. 100            2/3 of joint 2 +-5   -15 .. 15
thumb      0 .. 40                  0 .. 50             0 .. 70              -10 .. 10
=========  =======================  ==================  ==================  ==============

A per-finger curl ``c ~ U(0, 1)`` drives all its joints (joint angle = c x max + jitter, clipped
to the range) so fingers curl coherently; DIP is coupled at about 2/3 of PIP (clipped at 0).
The flexion axis comes from the hand's own bind geometry: ``d`` = the finger's first bone
direction, ``u`` = index1 -> pinky1 across the knuckles, palm normal ``n = chirality * (d x u)``
(chirality -1 for a left hand, +1 for a right hand: the anatomical handedness of d x u), and
flexion rotates ``d`` toward ``n`` about ``a = d x n``. Every joint of one finger uses the same
axis (a planar finger), which is why flexion composes exactly down the chain. Hands whose
fingers are not named in the Mixamo style (``LeftHandIndex1``...) get no finger augmentation.
"""

from __future__ import annotations

import re

import numpy as np

from .assets.character import Character
from .assets.motion import Pose
from .geometry.cylinders import bone_tails
from .geometry.transforms import axis_angle_to_quat, quat_mul
from .joint_names import normalize_joint_name

FINGERS = ("thumb", "index", "middle", "ring", "pinky")
#: (min, max) flexion degrees per joint of a finger, and abduction range of its first joint
FLEX_RANGES = {
    "thumb": ((0.0, 40.0), (0.0, 50.0), (0.0, 70.0)),
    "other": ((0.0, 90.0), (0.0, 100.0), (0.0, 100.0 * 2 / 3)),
}
ABDUCTION = {"thumb": 10.0, "other": 15.0}
DIP_COUPLING = 2.0 / 3.0
JITTER_DEG = 5.0

_FINGER_RE = re.compile(r"(left|right)hand(thumb|index|middle|ring|pinky)([1-3])$")
_TWIST_RE = re.compile(r"(left|right)(forearm|hand)$")


def identity_pose(n_joints: int, n_poses: int = 1) -> Pose:
    """The bind pose: identity rotations (p, k, 4) and zero root translation (p, 3)."""
    rot = np.zeros((n_poses, n_joints, 4))
    rot[..., 0] = 1.0
    return Pose(rot, np.zeros((n_poses, 3)))


def hand_chains(joint_names: list[str]) -> dict[str, dict[str, list[int]]]:
    """Mixamo-style finger chains: {"left"|"right": {finger: [joint1, joint2, joint3]}} (complete chains only)."""
    found: dict[tuple[str, str], dict[int, int]] = {}
    for j, name in enumerate(joint_names):
        m = _FINGER_RE.search(normalize_joint_name(name))
        if m:
            found.setdefault((m.group(1), m.group(2)), {})[int(m.group(3))] = j
    out: dict[str, dict[str, list[int]]] = {}
    for (side, finger), seg in found.items():
        if set(seg) == {1, 2, 3}:
            out.setdefault(side, {})[finger] = [seg[1], seg[2], seg[3]]
    return out


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n == 0, 1.0, n)


def _bind_rotations(character: Character) -> np.ndarray:
    """(k, 3, 3) rotation part of the bind globals (scale removed column-wise)."""
    r = character.bind_global[:, :3, :3]
    return r / np.linalg.norm(r, axis=1, keepdims=True)


def hand_frames(character: Character) -> dict[str, dict]:
    """Per hand: palm normal ``n`` (3,), and per finger its flexion axis (3,) in world at bind.

    See the module docstring for the rule. Hands without index and pinky chains are skipped.
    """
    pos = character.bind_global[:, :3, 3]
    frames = {}
    for side, chains in hand_chains(character.joint_names).items():
        if "index" not in chains or "pinky" not in chains or "middle" not in chains:
            continue
        d = _unit(pos[chains["middle"][1]] - pos[chains["middle"][0]])
        u = _unit(pos[chains["pinky"][0]] - pos[chains["index"][0]])
        chirality = -1.0 if side == "left" else 1.0
        n = _unit(chirality * np.cross(d, u))
        axes = {}
        for finger, chain in chains.items():
            fd = _unit(pos[chain[1]] - pos[chain[0]])
            fd = _unit(fd - np.dot(fd, n) * n) if finger != "thumb" else fd
            axes[finger] = _unit(np.cross(fd, n))
        frames[side] = {"normal": n, "axes": axes, "chains": chains}
    return frames


def finger_pose(character: Character, rng: np.random.Generator, frames: dict | None = None) -> dict[int, np.ndarray]:
    """Random plausible finger poses: {joint index: local delta quaternion (4,) w first}.

    The deltas are expressed in each joint's bind-local frame (what ``Pose.rotations`` holds)
    and replace the motion's finger rotations (see ``apply_finger_pose``).
    """
    frames = hand_frames(character) if frames is None else frames
    rot = _bind_rotations(character)
    out: dict[int, np.ndarray] = {}
    for side in sorted(frames):
        hand = frames[side]
        for finger in FINGERS:
            if finger not in hand["chains"]:
                continue
            kind = "thumb" if finger == "thumb" else "other"
            ranges = FLEX_RANGES[kind]
            curl = rng.uniform(0.0, 1.0)
            jitter = rng.uniform(-JITTER_DEG, JITTER_DEG, size=3)
            angles = [np.clip(curl * ranges[i][1] + jitter[i], *ranges[i]) for i in range(3)]
            if kind == "other":  # DIP coupled to PIP
                angles[2] = float(np.clip(DIP_COUPLING * angles[1] + jitter[2], *ranges[2]))
            abduct = rng.uniform(-ABDUCTION[kind], ABDUCTION[kind])
            axis_w = hand["axes"][finger]  # world flexion axis at bind
            for i, j in enumerate(hand["chains"][finger]):
                axis_local = rot[j].T @ axis_w  # the same axis in the joint's bind frame
                q = axis_angle_to_quat(axis_local, np.radians(angles[i]))
                if i == 0:
                    q = quat_mul(axis_angle_to_quat(rot[j].T @ hand["normal"], np.radians(abduct)), q)
                out[j] = q
    return out


def twist_pose(character: Character, rng: np.random.Generator, max_deg: float) -> dict[int, np.ndarray]:
    """Random twist of forearms and hands about their own bone axis (head -> tail, the cylinder
    stage's rule), |angle| <= ``max_deg``.

    Returns {joint index: local delta quaternion}, to be composed after the motion's rotation.
    """
    pos = character.bind_global[:, :3, 3]
    rot = _bind_rotations(character)
    tails = bone_tails(pos, character.parents)  # the bone axis, as the cylinder stage sees it
    out = {}
    for j, name in enumerate(character.joint_names):
        axis = tails[j] - pos[j]
        if not _TWIST_RE.search(normalize_joint_name(name)) or np.linalg.norm(axis) == 0:
            continue
        out[j] = axis_angle_to_quat(rot[j].T @ axis, np.radians(rng.uniform(-max_deg, max_deg)))
    return out


def apply_finger_pose(pose: Pose, fingers: dict[int, np.ndarray], index: int = 0) -> None:
    """Replace the finger rotations of pose ``index`` in place."""
    for j, q in fingers.items():
        pose.rotations[index, j] = q


def apply_twist(pose: Pose, twist: dict[int, np.ndarray], index: int = 0) -> None:
    """Compose twists after the motion's rotations of pose ``index``, in place."""
    for j, q in twist.items():
        pose.rotations[index, j] = quat_mul(pose.rotations[index, j], q)


def flexion_angles(character: Character, globals_: np.ndarray) -> dict[tuple[str, str], np.ndarray]:
    """Signed flexion angle (degrees) at each finger joint of a posed character.

    globals_ : (k, 4, 4) posed joint transforms. For each finger, the angle between consecutive
    bones measured about the finger's posed flexion axis; positive = toward the palm. Used by
    tests and the audit to check augmentation never hyperextends a finger.
    """
    frames = hand_frames(character)
    rot0 = _bind_rotations(character)
    pos = globals_[:, :3, 3]
    r = globals_[:, :3, :3] / np.linalg.norm(globals_[:, :3, :3], axis=1, keepdims=True)
    children: dict[int, list[int]] = {}
    for j, p in enumerate(character.parents):
        if p >= 0:
            children.setdefault(int(p), []).append(j)
    out = {}
    for side, hand in frames.items():
        hand_joint = int(character.parents[hand["chains"]["middle"][0]])
        for finger, chain in hand["chains"].items():
            tip = children.get(chain[2], [None])[0]
            pts = [pos[hand_joint] if finger != "thumb" else None] + [pos[j] for j in chain]
            pts.append(pos[tip] if tip is not None else None)
            # posed flexion axis: carried by the first finger joint's rotation
            axis = r[chain[0]] @ (rot0[chain[0]].T @ hand["axes"][finger])
            angles = []
            for i in range(1, len(pts) - 1):
                if pts[i - 1] is None or pts[i + 1] is None:
                    continue
                b0, b1 = pts[i] - pts[i - 1], pts[i + 1] - pts[i]
                s = np.dot(np.cross(b0, b1), axis)
                angles.append(np.degrees(np.arctan2(s, np.dot(b0, b1))))
            out[(side, finger)] = np.array(angles)
    return out

