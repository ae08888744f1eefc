"""VRM avatars (``.vrm``) and VRM animations (``.vrma``): what their glTF extensions say.

A ``.vrm`` file is a glTF binary character with a humanoid map of its own: VRM 0.x
``extensions.VRM.humanoid.humanBones`` (a list of ``{"bone": name, "node": index}``), VRM 1.0
``extensions.VRMC_vrm.humanoid.humanBones`` (an object ``name -> {"node": index}``). A ``.vrma``
file is a glTF binary whose ``extensions.VRMC_vrm_animation.humanoid.humanBones`` (as VRM 1.0)
names the nodes its animations move. The bone names map onto the canonical labels of
``skeleton_maps`` (``canonical_roles``); those labels go before the joint names and the shape
when joints are labelled (``retarget.humanoid_labels``).

Forward: VRM 1.0 avatars and VRMA clips face +Z, VRM 0.x avatars face -Z. A 0.x avatar is
turned half a turn about +Y when it is read (``TURN_0X``, ``turn_character``), as three-vrm's
``rotateVRM0`` does, so that every character the readers give faces +Z in its world: the clip
readers turn a 0.x file's own animation the same way, so its own clips still apply as they are.

Licences: ``meta`` (VRM 0.x ``extensions.VRM.meta``, VRM 1.0 ``extensions.VRMC_vrm.meta``) and
``asset.copyright`` are what the file states about itself (``licence_statements``).

Everything here is a small pure function on the parsed JSON document (``gltf.parse_container``)
or on a ``Character``; errors are ``AssetFormatError`` naming the file, the JSON path, the bad
value and what was expected.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np

from ..errors import AssetFormatError
from .character import Character

VRM_CHARACTER_EXTENSION = ".vrm"
VRM_ANIMATION_EXTENSION = ".vrma"
#: glTF extensions of VRM (required or used): 0.x, 1.0, the animation extension
EXTENSION_0X, EXTENSION_1, EXTENSION_ANIMATION = "VRM", "VRMC_vrm", "VRMC_vrm_animation"

_SIDES = (("left", "l"), ("right", "r"))
# VRM limb bone (without its side) -> canonical label (without its side), both specs
_LIMBS = {"UpperLeg": "thigh", "LowerLeg": "shin", "Foot": "foot", "Toes": "toe", "Shoulder": "clavicle",
          "UpperArm": "upperarm", "LowerArm": "forearm", "Hand": "hand", "Eye": "eye"}
_FINGERS = {"Index": "index", "Middle": "middle", "Ring": "ring", "Little": "pinky"}
_PHALANGES = ("Proximal", "Intermediate", "Distal")
# the thumb's three bones, first (at the hand) to last: they are named differently in the specs
_THUMB = {"0.x": ("ThumbProximal", "ThumbIntermediate", "ThumbDistal"),
          "1.0": ("ThumbMetacarpal", "ThumbProximal", "ThumbDistal")}


def _bones(spec: str) -> dict[str, str]:
    """Every humanoid bone of ``spec`` ("0.x" / "1.0") -> its canonical label, the chest bones
    as when the file has all three of spine, chest, upperChest (``canonical_roles`` adjusts)."""
    out = {"hips": "hips", "spine": "spine", "chest": "spine1", "upperChest": "chest", "neck": "neck",
           "head": "head", "jaw": "jaw"}
    for long, short in _SIDES:
        out |= {f"{long}{bone}": f"{short}_{canon}" for bone, canon in _LIMBS.items()}
        out |= {f"{long}{bone}": f"{short}_thumb{i}" for i, bone in enumerate(_THUMB[spec], start=1)}
        for finger, canon in _FINGERS.items():
            out |= {f"{long}{finger}{ph}": f"{short}_{canon}{i}" for i, ph in enumerate(_PHALANGES, start=1)}
    return out


#: spec -> {humanoid bone name: canonical label}
HUMAN_BONES = {"0.x": _bones("0.x"), "1.0": _bones("1.0")}


def spec_of(doc: Mapping) -> str | None:
    """"1.0" when the document has the ``VRMC_vrm`` extension, "0.x" for ``VRM``, else None."""
    ext = doc.get("extensions")
    if not isinstance(ext, Mapping):
        return None
    if EXTENSION_1 in ext:
        return "1.0"
    return "0.x" if EXTENSION_0X in ext else None


def forward_of(spec: str) -> str:
    """The axis a VRM avatar of ``spec`` faces in its file: "-Z" for 0.x, "+Z" for 1.0."""
    return "-Z" if spec == "0.x" else "+Z"


def canonical_roles(bones: Iterable[str], spec: str = "1.0") -> dict[str, str]:
    """{bone: canonical label} of the humanoid bones a file names (``HUMAN_BONES[spec]``).

    The chest labels depend on which chest bones there are (the canonical ``chest`` is the
    one the neck and the shoulders hang from): spine, chest and upperChest are ``spine``,
    ``spine1``, ``chest``; spine and chest are ``spine``, ``chest``; spine alone is ``chest``.
    Names that are no bone of ``spec`` are left out.
    """
    table = HUMAN_BONES[spec]
    bones = [b for b in bones if b in table]
    out = {b: table[b] for b in bones}
    present = set(bones)
    if "upperChest" not in present:
        if "chest" in present:
            out["chest"] = "chest"
        elif "spine" in present:
            out["spine"] = "chest"
    return out


def _node_index(value, n_nodes: int, path: str, where: str) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or not 0 <= value < n_nodes:
        raise AssetFormatError(path, f"{where} is {value!r}; expected a node index < {n_nodes}")
    return value


def _check_bone(bone, spec: str, path: str, where: str) -> str:
    if bone not in HUMAN_BONES[spec]:
        known = ", ".join(list(HUMAN_BONES[spec])[:8])
        raise AssetFormatError(path, f"{where} names bone {bone!r}; expected a VRM {spec} humanoid bone "
                                     f"({known}, ...)")
    return bone


def _human_bones_object(bones, n_nodes: int, spec: str, path: str, where: str) -> dict[str, int]:
    """VRM 1.0 / VRMA ``humanBones``: {bone: {"node": i}} -> {bone: node}."""
    if not isinstance(bones, Mapping):
        raise AssetFormatError(path, f"{where} is a {type(bones).__name__}; expected an object bone -> {{node}}")
    out = {}
    for bone, entry in bones.items():
        _check_bone(bone, spec, path, f"{where}")
        if not isinstance(entry, Mapping) or "node" not in entry:
            raise AssetFormatError(path, f"{where}[{bone!r}] is {entry!r}; expected an object with a 'node'")
        out[bone] = _node_index(entry["node"], n_nodes, path, f"{where}[{bone!r}].node")
    return out


def _human_bones_list(bones, n_nodes: int, path: str, where: str) -> dict[str, int]:
    """VRM 0.x ``humanBones``: [{"bone": name, "node": i}, ...] -> {bone: node}."""
    if not isinstance(bones, list):
        raise AssetFormatError(path, f"{where} is a {type(bones).__name__}; expected a list of {{bone, node}}")
    out = {}
    for i, entry in enumerate(bones):
        if not isinstance(entry, Mapping) or "bone" not in entry or "node" not in entry:
            raise AssetFormatError(path, f"{where}[{i}] is {entry!r}; expected an object with 'bone' and 'node'")
        bone = _check_bone(entry["bone"], "0.x", path, f"{where}[{i}]")
        if bone in out:
            raise AssetFormatError(path, f"{where}[{i}] names bone {bone!r} a second time; a bone maps to one node")
        out[bone] = _node_index(entry["node"], n_nodes, path, f"{where}[{i}].node")
    return out


def _one_node_per_bone(bones: dict[str, int], path: str, where: str) -> dict[str, int]:
    seen: dict[int, str] = {}
    for bone, node in bones.items():
        if node in seen:
            raise AssetFormatError(path, f"{where} maps bones {seen[node]!r} and {bone!r} to one node, nodes[{node}]; "
                                         "expected a node per bone")
        seen[node] = bone
    return bones


def _ext(doc: Mapping, name: str, path: str) -> Mapping:
    ext = doc.get("extensions", {}).get(name)
    if not isinstance(ext, Mapping):
        raise AssetFormatError(path, f"extensions.{name} is {type(ext).__name__}; expected an object")
    return ext


def _humanoid(ext: Mapping, path: str, where: str) -> Mapping:
    hum = ext.get("humanoid")
    if not isinstance(hum, Mapping):
        raise AssetFormatError(path, f"{where}.humanoid is {hum!r}; expected an object with 'humanBones'")
    return hum


def human_bones(doc: Mapping, path: str) -> tuple[str, dict[str, int]]:
    """(spec, {bone: node index}) of a VRM document: its humanoid map, checked (known bones, node
    indices in range, one node per bone). A document with neither VRM extension is an
    ``AssetFormatError``."""
    spec = spec_of(doc)
    n = len(doc.get("nodes", []) or [])
    if spec is None:
        raise AssetFormatError(path, f"no VRM extension: a .vrm file has extensions.{EXTENSION_1} (VRM 1.0) or "
                                     f"extensions.{EXTENSION_0X} (VRM 0.x)")
    name = EXTENSION_1 if spec == "1.0" else EXTENSION_0X
    where = f"extensions.{name}.humanoid.humanBones"
    hum = _humanoid(_ext(doc, name, path), path, f"extensions.{name}")
    if spec == "1.0":
        bones = _human_bones_object(hum.get("humanBones"), n, "1.0", path, where)
    else:
        bones = _human_bones_list(hum.get("humanBones"), n, path, where)
    return spec, _one_node_per_bone(bones, path, where)


def animation_bones(doc: Mapping, path: str) -> dict[str, int]:
    """{bone: node index} of a VRMA document (``extensions.VRMC_vrm_animation.humanoid.humanBones``,
    VRM 1.0 bone names), checked as ``human_bones`` checks a VRM's."""
    where = f"extensions.{EXTENSION_ANIMATION}"
    if EXTENSION_ANIMATION not in (doc.get("extensions") or {}):
        raise AssetFormatError(path, f"no {where}: a .vrma file is a glTF binary with that extension")
    hum = _humanoid(_ext(doc, EXTENSION_ANIMATION, path), path, where)
    bones = _human_bones_object(hum.get("humanBones"), len(doc.get("nodes", []) or []), "1.0", path,
                                f"{where}.humanoid.humanBones")
    return _one_node_per_bone(bones, path, f"{where}.humanoid.humanBones")


def file_bones(doc: Mapping, path: str) -> tuple[str, dict[str, int]]:
    """(spec, {bone: node}) of a .vrm or .vrma document, by the file's extension: a .vrma's spec is
    "1.0" (its bone names and its +Z forward are VRM 1.0's)."""
    if Path(path).suffix.lower() == VRM_ANIMATION_EXTENSION:
        return "1.0", animation_bones(doc, path)
    return human_bones(doc, path)


def declared_labels(joint_nodes: Iterable[int], bones: Mapping[str, int], spec: str) -> list[str | None]:
    """Per joint (glTF node index of each, (k,) ints), the canonical label its node has in the
    humanoid map ``bones`` ({bone: node}), or None."""
    roles = canonical_roles(bones, spec)
    by_node = {node: roles[bone] for bone, node in bones.items() if bone in roles}
    return [by_node.get(int(n)) for n in joint_nodes]


def labels_from_bone_names(names: Iterable[str], spec: str = "1.0") -> list[str | None]:
    """Per joint name, its canonical label when the name is a humanoid bone of ``spec`` (the
    joints of a clip read from a .vrm / .vrma file are named by their VRM 1.0 bone, ``bone_1_0``),
    else None."""
    names = list(names)
    roles = canonical_roles(names, spec)
    return [roles.get(n) for n in names]


def bone_1_0(bone: str, spec: str) -> str:
    """The VRM 1.0 name of humanoid bone ``bone`` of ``spec`` (0.x thumbs are renamed:
    ``ThumbProximal`` -> ``ThumbMetacarpal``, ``ThumbIntermediate`` -> ``ThumbProximal``)."""
    if spec == "0.x":
        for old, new in zip(_THUMB["0.x"], _THUMB["1.0"]):
            if bone.endswith(old):
                return bone[: -len(old)] + new
    return bone


# --- the forward direction ---------------------------------------------------------------------------
#: half a turn about +Y: (x, y, z) -> (-x, y, -z), what turns a VRM 0.x avatar to face +Z
TURN_0X = np.diag([-1.0, 1.0, -1.0, 1.0])


def turn_transforms(m: np.ndarray, turn: np.ndarray = TURN_0X) -> np.ndarray:
    """World transforms (..., 4, 4) seen from the turned world: ``turn @ m``."""
    return turn @ np.asarray(m, dtype=np.float64)


def turn_character(c: Character, turn: np.ndarray = TURN_0X) -> Character:
    """The character with its whole world turned by the rigid ``turn`` (4, 4): vertices,
    ``bind_global``, ``base`` (so every posed joint) and ``inverse_bind``; the joints' local TRS,
    weights and names stay. ``turn`` is orthogonal, so ``inverse_bind @ turn^T`` is the exact
    inverse of the turned binds."""
    r = np.asarray(turn, dtype=np.float64)
    return dataclasses.replace(
        c, vertices=c.vertices @ r[:3, :3].T + r[:3, 3], bind_global=r @ c.bind_global,
        inverse_bind=c.inverse_bind @ np.linalg.inv(r), base=r @ c.base)


def vrm_character(c: Character, doc: Mapping) -> Character:
    """A character read from a .vrm file (``gltf.load_gltf``) with what its VRM extension says.

    doc : the file's JSON document. A 0.x avatar is turned to face +Z (``turn_character``). The
    report gains ``format`` "vrm", ``humanoid_declared`` {joint name: canonical label} (the
    file's map on the character's joints, ``retarget.character_rests`` reads it) and ``vrm``:
    {"spec", "forward" (in the file), "turned" (bool), "bones" {bone: joint name}, "not_joints"
    (bones whose node is no skin joint)}.
    """
    path = c.source or c.name
    spec, bones = human_bones(doc, path)
    jindex = {int(n): j for j, n in enumerate(np.asarray(c.joint_nodes).tolist())}
    labels = declared_labels(c.joint_nodes, bones, spec)
    turned = spec == "0.x"
    out = turn_character(c) if turned else dataclasses.replace(c)
    out.report = {**c.report, "format": "vrm",
                  "humanoid_declared": {c.joint_names[j]: lab for j, lab in enumerate(labels) if lab},
                  "vrm": {"spec": spec, "forward": forward_of(spec), "turned": turned,
                          "bones": {b: c.joint_names[jindex[n]] for b, n in bones.items() if n in jindex},
                          "not_joints": sorted(b for b, n in bones.items() if n not in jindex)}}
    return out


# --- what the file states about itself -------------------------------------------------------------
_META_0X = (("title", "title"), ("author", "author"), ("licenseName", "licence"),
            ("otherLicenseUrl", "licence url"), ("otherPermissionUrl", "permission url"),
            ("commercialUssageName", "commercial use"), ("allowedUserName", "allowed users"),
            ("reference", "reference"))
_META_1 = (("name", "title"), ("authors", "authors"), ("copyrightInformation", "copyright"),
           ("licenseUrl", "licence"), ("otherLicenseUrl", "other licence"),
           ("commercialUsage", "commercial use"), ("allowRedistribution", "redistribution"),
           ("modification", "modification"), ("creditNotation", "credit"),
           ("thirdPartyLicenses", "third-party licences"))


def vrm_meta(doc: Mapping) -> dict[str, str]:
    """The licence and author fields of a VRM document's ``meta`` -> {label: text}, in a fixed
    order (0.x: title, author, licenseName, otherLicenseUrl, ...; 1.0: name, authors,
    copyrightInformation, licenseUrl, ...); empty and missing fields are left out."""
    spec = spec_of(doc)
    if spec is None:
        return {}
    ext = doc["extensions"].get(EXTENSION_1 if spec == "1.0" else EXTENSION_0X)
    meta = ext.get("meta") if isinstance(ext, Mapping) else None
    if not isinstance(meta, Mapping):
        return {}
    out = {}
    for key, label in (_META_1 if spec == "1.0" else _META_0X):
        v = meta.get(key)
        if isinstance(v, list):
            v = ", ".join(str(x) for x in v if isinstance(x, (str, int, float)) and str(x))
        if isinstance(v, bool):
            v = "yes" if v else "no"
        if isinstance(v, (str, int, float)) and str(v).strip():
            out[label] = str(v).strip()
    return out


def licence_statements(doc: Mapping) -> list[str]:
    """What a glTF / VRM document states about its licence, as lines: ``asset.copyright``, then the
    VRM ``meta`` fields (``vrm_meta``)."""
    out = []
    asset = doc.get("asset")
    copyright_ = asset.get("copyright") if isinstance(asset, Mapping) else None
    if isinstance(copyright_, str) and copyright_.strip():
        out.append(f"copyright: {copyright_.strip()}")
    spec = spec_of(doc)
    meta = vrm_meta(doc)
    if meta:
        out.append(f"VRM {spec} meta: " + "; ".join(f"{k}: {v}" for k, v in meta.items()))
    return out
