"""Built-in joint-name maps: each naming convention's joints onto one canonical vocabulary.

Keys are **normalized** names (``datagen.joint_names.normalize_joint_name``: namespace prefix
such as ``mixamorig7:`` removed, lower case, no ``_ - . space``). The same normalized name can
mean different joints in different conventions -- CMU ``Spine1`` is the chest, Mixamo ``Spine1``
the middle of the spine; mocapbank ``LeftShoulder`` is the upper arm, Mixamo ``LeftShoulder`` the
clavicle -- so a skeleton's convention is detected first (``detect_convention``, the one
detector: retargeting uses it, and the readers report it as ``naming``) and its own table is
used. Skeletons whose names follow none of these are labelled from their shape
(``humanoid.find_humanoid``).

Canonical names: ``hips``, ``spine`` (lowest spine joint), ``spine1`` (middle), ``chest`` (the
one the neck and clavicles hang from), ``neck``, ``neck1``, ``head``, ``head_end``, ``jaw``,
``{l,r}_eye``, ``{l,r}_clavicle``, ``{l,r}_upperarm``, ``{l,r}_forearm``, ``{l,r}_hand``,
``{l,r}_hand_base`` (CMU finger base), ``{l,r}_{thumb,index,middle,ring,pinky}{1..4}``,
``{l,r}_hip`` (a pelvis-to-thigh bone: CMU ``LHipJoint``, Poser ``lButtock``), ``{l,r}_thigh``,
``{l,r}_shin``, ``{l,r}_foot``, ``{l,r}_toe``, ``{l,r}_toe_end``.
"""

from __future__ import annotations

from collections.abc import Sequence

from ..joint_names import normalize_joint_name

_SIDES = {"l": ("left", "l"), "r": ("right", "r")}
_FINGERS = {"thumb": "thumb", "index": "index", "middle": "middle", "ring": "ring", "pinky": "pinky"}


def _sided(pairs: dict[str, str], fmt) -> dict[str, str]:
    """Expand {key pattern: canonical} for both sides; ``fmt(side_long, side_short, key)``."""
    out = {}
    for s, (long, short) in _SIDES.items():
        for key, canon in pairs.items():
            out[fmt(long, short, key)] = f"{s}_{canon}"
    return out


def _mixamo() -> dict[str, str]:
    t = {"hips": "hips", "spine": "spine", "spine1": "spine1", "spine2": "chest", "neck": "neck",
         "head": "head", "headtopend": "head_end", "lefteye": "l_eye", "righteye": "r_eye", "jaw": "jaw"}
    limbs = {"shoulder": "clavicle", "arm": "upperarm", "forearm": "forearm", "hand": "hand",
             "upleg": "thigh", "leg": "shin", "foot": "foot", "toebase": "toe", "toeend": "toe_end"}
    t |= _sided(limbs, lambda long, short, k: f"{long}{k}")
    for f in _FINGERS:
        for i in range(1, 5):
            t |= _sided({f"{f}{i}": f"{f}{i}"}, lambda long, short, k: f"{long}hand{k}")
    return t


def _cmu() -> dict[str, str]:
    t = {"hips": "hips", "lowerback": "spine", "spine": "spine1", "spine1": "chest", "neck": "neck",
         "neck1": "neck1", "head": "head"}
    limbs = {"shoulder": "clavicle", "arm": "upperarm", "forearm": "forearm", "hand": "hand",
             "fingerbase": "hand_base", "handindex1": "index1", "upleg": "thigh", "leg": "shin",
             "foot": "foot", "toebase": "toe"}
    t |= _sided(limbs, lambda long, short, k: f"{long}{k}")
    t |= _sided({"hipjoint": "hip", "thumb": "thumb1", "fingers": "index1"}, lambda long, short, k: f"{short}{k}")
    return t


def _bandai() -> dict[str, str]:
    t = {"hips": "hips", "spine": "spine", "chest": "chest", "neck": "neck", "head": "head"}
    limbs = {"shoulder": "clavicle", "upperarm": "upperarm", "lowerarm": "forearm", "hand": "hand",
             "upperleg": "thigh", "lowerleg": "shin", "foot": "foot", "toes": "toe"}
    return t | _sided(limbs, lambda long, short, k: f"{k}{short}")


def _poser() -> dict[str, str]:
    """Poser / DAZ (three.js pirouette): hip, abdomen, chest, lCollar, lShldr, lButtock ..."""
    t = {"hip": "hips", "abdomen": "spine", "chest": "chest", "neck": "neck", "head": "head",
         "lefteye": "l_eye", "righteye": "r_eye"}
    limbs = {"collar": "clavicle", "shldr": "upperarm", "forearm": "forearm", "hand": "hand",
             "buttock": "hip", "thigh": "thigh", "shin": "shin", "foot": "foot", "toe": "toe"}
    t |= _sided(limbs, lambda long, short, k: f"{short}{k}")
    names = {"thumb": "thumb", "index": "index", "mid": "middle", "ring": "ring", "pinky": "pinky"}
    for f, canon in names.items():
        for i in range(1, 4):
            t |= _sided({f"{f}{i}": f"{canon}{i}"}, lambda long, short, k: f"{short}{k}")
    return t


def _mocapbank() -> dict[str, str]:
    t = {"hips": "hips", "chest": "spine", "chest2": "chest", "neck": "neck", "head": "head"}
    limbs = {"collar": "clavicle", "shoulder": "upperarm", "elbow": "forearm", "wrist": "hand",
             "hip": "thigh", "knee": "shin", "ankle": "foot", "toe": "toe"}
    return t | _sided(limbs, lambda long, short, k: f"{long}{k}")


def _gltf_figure() -> dict[str, str]:
    """Khronos RiggedFigure (COLLADA-style torso_joint_N / arm_joint_L_N / leg_joint_R_N)."""
    t = {"torsojoint1": "hips", "torsojoint2": "spine", "torsojoint3": "chest", "neckjoint1": "neck",
         "neckjoint2": "head"}
    limbs = {"armjoint{}1": "upperarm", "armjoint{}2": "forearm", "armjoint{}3": "hand",
             "legjoint{}1": "thigh", "legjoint{}2": "shin", "legjoint{}3": "foot", "legjoint{}5": "toe"}
    return t | _sided(limbs, lambda long, short, k: k.format(short))


def _cesium_man() -> dict[str, str]:
    """Khronos CesiumMan: RiggedFigure's skeleton, partly ``Skeleton_``-prefixed, arm joints
    renumbered (``arm_joint_L__4_`` is the upper arm, ``arm_joint_R`` the right upper arm)."""
    t = {"skeletontorsojoint1": "hips", "skeletontorsojoint2": "spine", "torsojoint3": "chest",
         "skeletonneckjoint1": "neck", "skeletonneckjoint2": "head",
         "skeletonarmjointl4": "l_upperarm", "skeletonarmjointl3": "l_forearm", "skeletonarmjointl2": "l_hand",
         "skeletonarmjointr": "r_upperarm", "skeletonarmjointr2": "r_forearm", "skeletonarmjointr3": "r_hand"}
    legs = {"legjoint{}1": "thigh", "legjoint{}2": "shin", "legjoint{}3": "foot", "legjoint{}5": "toe"}
    return t | _sided(legs, lambda long, short, k: k.format(short))


def _blender() -> dict[str, str]:
    """Blender ``.L``/``.R`` rigs such as RobotExpressive (Hips, Abdomen, Torso, UpperArm.L,
    LowerLeg.R ...). Its ``Foot.L`` hangs from the armature root as an IK target, not from the
    shin, so feet are left unmapped."""
    t = {"hips": "hips", "abdomen": "spine", "torso": "chest", "neck": "neck", "head": "head"}
    limbs = {"shoulder": "clavicle", "upperarm": "upperarm", "lowerarm": "forearm",
             "upperleg": "thigh", "lowerleg": "shin"}
    return t | _sided(limbs, lambda long, short, k: f"{k}{short}")


def _rigify() -> dict[str, str]:
    """Blender's Rigify metarig: ``spine`` is the pelvis, ``spine.001`` .. ``spine.006`` go up
    to the head; limbs ``upper_arm.L``, ``forearm.L``, ``thigh.L``, ``shin.L`` ..."""
    t = {"spine": "hips", "spine001": "spine", "spine002": "spine1", "spine003": "chest",
         "spine004": "neck", "spine006": "head"}
    limbs = {"shoulder": "clavicle", "upperarm": "upperarm", "forearm": "forearm", "hand": "hand",
             "thigh": "thigh", "shin": "shin", "foot": "foot", "toe": "toe"}
    return t | _sided(limbs, lambda long, short, k: f"{k}{short}")


# Order matters only to break ties in detect_convention.
CONVENTIONS: dict[str, dict[str, str]] = {
    "mixamo": _mixamo(),
    "cmu": _cmu(),
    "blender": _blender(),  # before bandai: RobotExpressive ties with it on the shared limb names
    "bandai": _bandai(),
    "poser": _poser(),
    "mocapbank": _mocapbank(),
    "gltf_figure": _gltf_figure(),
    "cesium_man": _cesium_man(),
    "rigify": _rigify(),
}

MIN_HITS = 3  # a convention needs at least this many of a skeleton's names to be detected


def detect_convention(joint_names: Sequence[str]) -> str | None:
    """The convention whose table holds most of the (normalized) ``joint_names`` (ties: table
    order), or None when none holds ``MIN_HITS``. Raw and normalized names give the same answer."""
    names = {normalize_joint_name(n) for n in joint_names}
    best, hits = None, MIN_HITS - 1
    for conv, table in CONVENTIONS.items():
        n = sum(1 for nm in names if nm in table)
        if n > hits:
            best, hits = conv, n
    return best


def to_canonical(normalized_names: list[str], convention: str | None) -> list[str | None]:
    """Canonical name of each normalized name under ``convention`` (None where it has none)."""
    if convention is None:
        return [None] * len(normalized_names)
    table = CONVENTIONS[convention]
    return [table.get(n) for n in normalized_names]
