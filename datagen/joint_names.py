"""The one joint-name normalizer: every name lookup (retargeting, the naming conventions of
``assets/skeleton_maps``, the hips frame of ``geometry/normalize``, finger and twist
augmentation) compares names through ``normalize_joint_name``.

It sits at the package root, beside ``constants`` and ``errors``, because ``geometry/`` may not
import ``assets/`` (the layers only import downwards).
"""

from __future__ import annotations

import re

__all__ = ["normalize_joint_name"]

_NAMESPACE = re.compile(r"[:|]")  # "mixamorig:Hips", "rig|Hips", "Character1:Hips"
_SEPARATORS = re.compile(r"[_\-.\s]+")
_MIXAMO = re.compile(r"^mixamorig\d*")  # "mixamorig_LeftArm", "mixamorig7LeftArm"
_MAYA_TAIL = re.compile(r"(bind)?jnt$")  # Maya "L_armUpper0001_bind_JNT", "C_spine_JNT"


def normalize_joint_name(name: str) -> str:
    """Joint name -> matching key.

    The namespace (``mixamorig:``, ``mixamorig1:``, ``rig|``, ``Character1:``) is removed, the
    rest lower-cased, the separators ``_ - . space`` dropped, a leading ``mixamorig<N>`` written
    without a colon removed, and a Maya ``_bind_JNT`` / ``_JNT`` tail removed. Digits stay (they
    tell ``Spine`` from ``Spine1`` and a Maya finger's segments apart); a name that would become
    empty keeps its key before the last two steps. ``"mixamorig7:Left_Arm" -> "leftarm"``,
    ``"UpperArm.L" -> "upperarml"``, ``"L_armUpper0001_bind_JNT" -> "larmupper0001"``.
    """
    key = _SEPARATORS.sub("", _NAMESPACE.split(str(name))[-1].lower())
    stripped = _MAYA_TAIL.sub("", _MIXAMO.sub("", key))
    return stripped or key
