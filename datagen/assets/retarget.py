"""Retargeting BVH clips onto rigged characters: joint-name mapping and per-bone rest alignment.

Mapping (``map_joints``): a humanoid map the file itself carries comes first (a VRM avatar's
``humanBones``, ``vrm.py``: the character's ``report["humanoid_declared"]``; a .vrm / .vrma clip,
whose joints the clip reader names by their VRM bone): those joints get their canonical label
from it (``HumanoidRest.declared``, by "file"). Then names are normalized (``datagen.joint_names``:
namespace prefixes such as ``mixamorig7:``, case and ``_ - . space`` removed); each skeleton's
naming convention is detected (``skeleton_maps``) and gives each joint its canonical label
(``humanoid_labels``), where the file's map left it and the label free.
When the names leave a core humanoid joint unlabelled (Maya-style ``L_armUpper0001_bind_JNT``,
unnamed glTF nodes), the skeleton's tree and rest geometry label the rest
(``humanoid.find_humanoid``): names win where they label a joint, and the shape's labels of a
limb (or of the trunk) are used only where they agree with every name label of that limb.
Joints are matched by exact normalized name and through the canonical labels. When both
skeletons use the same convention (or neither is recognised) exact names go first; when they
differ, or a file's map labelled either, the canonical labels go first, because the same word
can name different joints (CMU ``Spine1`` is the chest, Mixamo ``Spine1`` the mid spine). A user
map overrides both.

Motion transfer (``retarget``), in world space (clip and character are both Y up):

- Clip FK gives world rotations ``Q_t`` and positions per frame; a **rest reference** gives
  ``Q_r`` and rest positions. Default: the clip's zero-rotation pose (its OFFSETs), unless that
  pose is degenerate (the mapped joints nearly on one line, as in the Bandai clips whose
  OFFSETs all point along +X), then frame 0.
- Each mapped character joint ``j`` aims at its nearest mapped descendants (through
  unmapped joints; a descendant at zero distance is looked through). Its world rotation at
  frame ``t`` is ``W_t = Delta_t @ R_bind``, with
  * one aim: ``A = rotation_between(character bind bone, clip rest bone)``,
    ``Delta_t = S_t @ D_t @ A``, ``D_t = Q_t @ Q_r^T`` of the source joint and ``S_t`` the
    swing that puts the bone exactly on the clip's bone at ``t`` (identity when the clip bone
    is rigid with its joint); so a T-pose clip drives an A-pose character correctly;
  * several non-collinear aims (hips, chest): ``Delta_t`` is the least-squares rotation
    (Kabsch) taking the character's bind bone directions onto the clip's at ``t``;
  * no aim (hands without mapped fingers, head): ``Delta_t = D_t @ A`` with ``A`` inherited
    from the nearest mapped ancestor, so the end keeps its rest pose relative to its bone;
  * a leaf the rig ends its limb at (a forearm without a hand joint, a shin without a foot)
    whose clip joint goes on to one core joint (the clip's hand, foot): one aim, at that clip
    joint, along the leaf's own bone as its mesh shows it (``leaf_bone``: its parent bone
    continued when the mesh lies within ``LEAF_STRAIGHT_DEG`` of that, else towards the mesh's
    centre), so the rig's forearm follows the clip's forearm, not the clip's rest elbow bend.
- Unmapped joints keep their bind-pose local rotation (identity delta); mapped joints below
  them still get the world rotation above, because every local delta is solved against the
  parent's actual posed world rotation.
- Root translation: ``"drop"`` gives zeros; ``"keep"`` gives the displacement of the topmost
  mapped joint's source from clip frame 0, times the size ratio (summed mapped bone lengths,
  character bind / clip rest; the height ratio for proportional skeletons, independent of
  the rest pose).

Rotations of scaled joints are taken from the polar part of ``bind_global`` (uniform scales,
as in Mixamo's 0.01 armatures, are exact).

Everything above that depends on the two skeletons alone (the mapping, the labels, the rest
reference, the aims, the alignments ``A``, the size ratio) is a ``RetargetMap``
(``build_map``); ``apply_map`` does the per-frame part. ``retarget_map`` caches maps per
(character skeleton, clip skeleton): in the process (``MEMO_MAPS`` of them) and in the machine's
cache (``datagen.cache``, kind ``"retarget"``), keyed by the two skeletons' names, parents and
rest transforms, the joint map, the rest frame and the code (``map_key``). A map that read clip
frame 0 (a degenerate zero pose, a zero pose the shape labels refused) or the character's skin
(shape labels) is keyed by those too (``RetargetMap.frames_read``, ``active_read``). Retargeted
poses are bit-identical with and without the cache: the cached arrays are the ones computed.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from datagen import cache
from datagen.assets.bvh import chain_fk
from datagen.assets.character import Character
from datagen.assets.humanoid import CORE, GROUPS, Skeleton, find_humanoid
from datagen.assets.motion import Motion, Pose
from datagen.assets.skeleton_maps import detect_convention, to_canonical
from datagen.constants import EPS_LENGTH
from datagen.errors import ConfigError, RetargetError
from datagen.geometry.skinning import bind_local_matrices, joint_depths
from datagen.geometry.transforms import kabsch, matrix_to_quat, matrix_to_trs, quat_to_matrix, rotation_between
from datagen.joint_names import normalize_joint_name

# Rest-pose degeneracy: the zero pose counts as degenerate when the second singular value of
# its centred mapped joint positions is below this fraction of the first (a line, not a body).
DEGENERATE_REST_RATIO = 0.1
# Aim sets whose directions span less than this (second/first singular value) count as one aim.
COLLINEAR_AIM_RATIO = 0.05
# A leaf's mesh within this angle of its parent bone continued: the leaf's bone is that (straight).
LEAF_STRAIGHT_DEG = 5.0
# Two rests are one skeleton when their joint positions agree within this fraction of the extent
# (after a translation and a uniform scale; float32 files round at about 1e-7).
SAME_SKELETON_TOL = 1e-5
# retarget maps kept in the process (the oldest is dropped first)
MEMO_MAPS = 1024
MAP_KIND = "retarget"
MAP_MODULES = ("datagen.assets.retarget", "datagen.assets.humanoid", "datagen.assets.skeleton_maps",
               "datagen.assets.vrm", "datagen.joint_names", "datagen.assets.bvh", "datagen.geometry.transforms",
               "datagen.geometry.skinning")
# RetargetMap.mode of a character joint
UNMAPPED, KABSCH, SWING, END = 0, 1, 2, 3

_AXES = {"x": 0, "y": 1, "z": 2}


class HumanoidRest(Skeleton):
    """A ``humanoid.Skeleton`` (the arguments of ``find_humanoid``, which it unpacks to) with the
    canonical labels its file declares: ``declared``, k entries of a canonical name or None (a
    VRM's humanoid map, ``vrm.py``), () for none. ``HumanoidRest(*skeleton_fields, declared=...)``."""

    declared: tuple = ()

    def __new__(cls, *fields_, declared=(), **named):
        self = super().__new__(cls, *fields_, **named)
        self.declared = tuple(declared)
        return self


def declared_of(rests: Sequence) -> tuple:
    """The labels the first of ``rests`` that declares any declares (``HumanoidRest.declared``), or ()."""
    for rest in rests:
        d = tuple(getattr(rest, "declared", ()) or ())
        if any(d):
            return d
    return ()


@dataclass
class Labels:
    """Canonical labels of a skeleton's joints (``humanoid_labels``).

    canonical : per joint, its canonical name (``skeleton_maps`` vocabulary) or None.
    by : per joint, "file" (its file's humanoid map), "names" or "shape" (who placed it), or None.
    convention : the naming convention detected, or None.
    missing : ``humanoid.CORE`` names that neither the file's map, names nor shape placed.
    reason : why the shape could not help (the skeleton is not a humanoid), when it was asked.
    rests_read : how many of the rests ``find_humanoid`` looked at (0: the names were enough).
    """

    canonical: list[str | None]
    by: list[str | None]
    convention: str | None
    missing: tuple[str, ...]
    reason: str | None = None
    rests_read: int = 0


def humanoid_labels(names: Sequence[str], rests: Sequence[Skeleton | HumanoidRest] = ()) -> Labels:
    """Label joints by the humanoid map their file declares (``declared_of(rests)``), then by their
    names, then, when a core humanoid joint is left, by the shape of the first of ``rests`` that
    ``find_humanoid`` accepts (a character's bind pose; a clip's zero pose, then its frame 0).
    The file's map wins over names (a name label goes only to a joint the map left unlabelled,
    and only when the map did not place that label), names win over the shape: a shape label
    only goes to a joint left unlabelled, and a limb's (or the trunk's) shape labels are dropped
    when one of them disagrees with a label already placed.
    """
    convention = detect_convention(names)
    named = to_canonical([normalize_joint_name(n) for n in names], convention)
    declared = declared_of(rests)
    if declared and len(declared) != len(names):
        raise ValueError(f"declared labels: {len(declared)} for {len(names)} joints")
    canonical: list[str | None] = [None] * len(names)
    by: list[str | None] = [None] * len(names)
    placed: dict[str, int] = {}
    for j, c in enumerate(declared):
        if c and c not in placed:
            canonical[j], by[j], placed[c] = c, "file", j
    by_file = set(placed)
    for j, c in enumerate(named):
        if c and canonical[j] is None and c not in by_file:
            canonical[j], by[j] = c, "names"
            placed.setdefault(c, j)
    reason, read = None, 0
    if rests and any(c not in placed for c in CORE):
        for rest in rests:
            found = find_humanoid(*rest, names=list(names))
            read += 1
            if found.reason is None:
                break
        reason = found.reason
        for members in GROUPS.values():
            shape = {c: found.labels[c] for c in members if c in found.labels}
            if any(placed.get(c, j) != j or canonical[j] not in (None, c) for c, j in shape.items()):
                continue  # the names read this limb differently: trust them
            for c, j in shape.items():
                if c not in placed:
                    canonical[j], by[j], placed[c] = c, "shape", j
    return Labels(canonical, by, convention, tuple(c for c in CORE if c not in placed), reason, read)


def character_rests(character: Character) -> list[Skeleton]:
    """The character's bind pose as the one rest ``humanoid_labels`` reads; joints that deform
    nothing (no weight on them or below them) do not count as chain ends; the centre of the mesh
    each joint moves (``skin_centres``) shows the facing of feet without toe joints. The labels
    the character's file declares (``character_declared``) ride on it (``HumanoidRest``)."""
    axis = character.up_axis.lstrip("+-").lower()
    up = np.zeros(3)
    up[_AXES.get(axis, 1)] = -1.0 if character.up_axis.startswith("-") else 1.0
    return [HumanoidRest(np.asarray(character.parents), character.bind_global[:, :3, 3], up, active_joints(character),
                         skin_centres(character), declared=character_declared(character))]


def character_declared(character: Character) -> tuple:
    """Per joint, the canonical label the character's file declares for it (a VRM's humanoid map:
    ``report["humanoid_declared"]`` {joint name: label}, ``vrm.vrm_character``), or None; () when
    the file declares none."""
    table = character.report.get("humanoid_declared") if isinstance(character.report, dict) else None
    if not table:
        return ()
    return tuple(table.get(n) for n in character.joint_names)


def motion_declared(motion: Motion) -> tuple:
    """Per joint, the canonical label of a clip read from a .vrm / .vrma file (the clip reader
    names its humanoid joints by their VRM bone, ``clips.py``), or None; () for other clips."""
    from datagen.assets import vrm

    if Path(motion.source or "").suffix.lower() not in (vrm.VRM_CHARACTER_EXTENSION, vrm.VRM_ANIMATION_EXTENSION):
        return ()
    return tuple(vrm.labels_from_bone_names(motion.joint_names))


def active_joints(character: Character) -> np.ndarray:
    """(k,) bool: the joints some vertex has a positive weight on."""
    active = np.zeros(character.n_joints, dtype=bool)
    active[character.skin_joints[character.skin_weights > 0]] = True
    return active


def skin_centres(character: Character) -> np.ndarray:
    """(k, 3) float64: the skin-weighted mean of the bind-pose vertices of each joint (NaN for a
    joint no vertex is weighted to)."""
    k = character.n_joints
    j = np.asarray(character.skin_joints).reshape(-1)  # (v * n,)
    w = np.asarray(character.skin_weights, dtype=np.float64).reshape(-1)  # (v * n,)
    v = np.repeat(np.asarray(character.vertices, dtype=np.float64), character.skin_weights.shape[1], axis=0)
    total = np.bincount(j, weights=w, minlength=k)[:k]  # (k,)
    sums = np.stack([np.bincount(j, weights=w * v[:, a], minlength=k)[:k] for a in range(3)], axis=1)  # (k, 3)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(total[:, None] > 0, sums / total[:, None], np.nan)


def motion_rests(motion: Motion) -> list[Skeleton]:
    """A clip's zero pose, then its frame 0 (for clips whose zero pose is no body, as Bandai's
    OFFSETs all along +X), Y up; with the labels its file declares (``motion_declared``)."""
    declared = motion_declared(motion)
    out = [HumanoidRest(np.asarray(motion.parents), zero_pose(motion)[1], declared=declared)]
    if motion.n_frames:
        _, p = chain_fk(motion.parents, motion.rotations[:1], motion.translations[:1])
        out.append(HumanoidRest(np.asarray(motion.parents), p[0], declared=declared))
    return out


def map_joints(source_names: Sequence[str], target_names: Sequence[str],
               user_map: Mapping[str, str | None] | None = None,
               source_rests: Sequence[Skeleton] = (), target_rests: Sequence[Skeleton] = ()) -> dict[int, int]:
    """Match target (character) joints to source (clip) joints.

    source_names, target_names : joint names as in their files.
    user_map : {target joint name: source joint name, or None to leave it unmapped}; names are
      matched exactly, then after normalization. Unknown names raise ``ConfigError``.
    source_rests, target_rests : rest skeletons (``motion_rests``, ``character_rests``) whose
      shape labels the humanoid joints the names leave unlabelled; empty: names only. When the
      first rests are one skeleton (same tree, same rest shape up to scale) and every joint
      matched so far is matched to itself, the joints left over are matched to themselves too.
    Returns {target index: source index}; each source joint drives at most one target.
    """
    return _map(source_names, target_names, user_map, source_rests, target_rests)[0]


def same_skeleton(a: Skeleton, b: Skeleton) -> bool:
    """True when ``a`` and ``b`` have the same parents and the same rest joint positions up to a
    translation and a uniform scale (within ``SAME_SKELETON_TOL`` of b's extent)."""
    if len(a.parents) != len(b.parents) or not np.array_equal(a.parents, b.parents) or not len(a.parents):
        return False
    pa, pb = a.positions - a.positions[0], b.positions - b.positions[0]  # (k, 3) each
    na, nb = float(np.linalg.norm(pa)), float(np.linalg.norm(pb))
    if na <= EPS_LENGTH or nb <= EPS_LENGTH:
        return na <= EPS_LENGTH and nb <= EPS_LENGTH
    extent = float(np.ptp(b.positions, axis=0).max())
    return bool(np.abs(pb - pa * (nb / na)).max() <= SAME_SKELETON_TOL * extent)


def _map(source_names: Sequence[str], target_names: Sequence[str], user_map: Mapping[str, str | None] | None,
         source_rests: Sequence[Skeleton], target_rests: Sequence[Skeleton]) -> tuple[dict[int, int], Labels, Labels]:
    """``map_joints``, with the two skeletons' labels."""
    src, tgt = humanoid_labels(source_names, source_rests), humanoid_labels(target_names, target_rests)
    same = bool(source_rests and target_rests) and same_skeleton(source_rests[0], target_rests[0])
    src_norm = [normalize_joint_name(n) for n in source_names]
    tgt_norm = [normalize_joint_name(n) for n in target_names]
    result: dict[int, int] = {}
    used: set[int] = set()
    blocked: set[int] = set()
    for t_name, s_name in (user_map or {}).items():
        ti = _find_name(t_name, target_names, tgt_norm, "target (character)")
        if s_name is None:
            blocked.add(ti)
            continue
        si = _find_name(s_name, source_names, src_norm, "source (clip)")
        if si in used:
            raise ConfigError(f"joint map: source joint {s_name!r} is mapped twice")
        result[ti] = si
        used.add(si)
    exact = (src_norm, tgt_norm)
    canon = (src.canonical, tgt.canonical)
    by_file = "file" in src.by or "file" in tgt.by
    passes = [exact, canon] if src.convention == tgt.convention and not by_file else [canon, exact]
    for s_keys, t_keys in passes:
        first: dict[str, int] = {}
        for si, key in enumerate(s_keys):
            if key and si not in used:
                first.setdefault(key, si)
        for ti, key in enumerate(t_keys):
            if ti in result or ti in blocked or not key:
                continue
            si = first.get(key)
            if si is not None and si not in used:
                result[ti] = si
                used.add(si)
    if same and all(t == s for t, s in result.items()):
        result |= {j: j for j in range(len(target_names)) if j not in blocked and j not in used}
    return dict(sorted(result.items())), src, tgt


def _mapping(motion: Motion, character: Character, joint_map: Mapping[str, str | None] | None
             ) -> tuple[dict[int, int], Labels, Labels]:
    """``map_joints`` of a clip onto a character with both rests, and the two skeletons' labels;
    a ``RetargetError`` that says what is missing when nothing maps."""
    mapping, src, tgt = _map(motion.joint_names, character.joint_names, joint_map, motion_rests(motion),
                             character_rests(character))
    if not mapping:
        why = [_unlabelled(f"clip {motion.name!r}", motion.joint_names, src),
               _unlabelled("character", character.joint_names, tgt)]
        raise RetargetError(character.source or character.name,
                            f"no joint of clip {motion.name!r} maps onto the character: "
                            f"{'; '.join(w for w in why if w) or 'the two skeletons share no labelled joint'}; "
                            f"pass a joint map")
    return mapping, src, tgt


def _unlabelled(what: str, names: Sequence[str], labels: Labels) -> str:
    """Why a skeleton's humanoid joints are not labelled ("" when they all are)."""
    if not labels.missing:
        return ""
    if labels.convention:
        named = f"the {what}'s {labels.convention} names leave {', '.join(labels.missing)} unlabelled"
    else:
        named = (f"the {what}'s joint names ({', '.join(map(str, names[:4]))}{', ...' if len(names) > 4 else ''}) "
                 f"follow no known convention")
    shape = f"its skeleton is not a humanoid ({labels.reason})" if labels.reason else "its shape does not place them"
    return f"{named} and {shape}"


def _find_name(name: str, names: Sequence[str], normalized: list[str], what: str) -> int:
    if name in names:
        return list(names).index(name)
    key = normalize_joint_name(name)
    if key in normalized:
        return normalized.index(key)
    raise ConfigError(f"joint map: {what} joint {name!r} does not exist (known: {', '.join(names[:8])}"
                      f"{', ...' if len(names) > 8 else ''})")


# ------------------------------------------------------------------------------------------
# rest references and skeleton geometry
# ------------------------------------------------------------------------------------------

def zero_pose(motion: Motion) -> tuple[np.ndarray, np.ndarray]:
    """World rotations (k, 3, 3) and positions (k, 3) of the clip's zero-rotation pose."""
    rot = np.zeros((1, motion.n_joints, 4))
    rot[..., 0] = 1.0
    r, p = chain_fk(motion.parents, rot, motion.offsets[None])
    return r[0], p[0]


def is_degenerate_rest(positions: np.ndarray) -> bool:
    """positions : (m, 3) float64 joint positions -> True when they lie nearly on one line."""
    if len(positions) < 3:
        return True
    s = np.linalg.svd(positions - positions.mean(axis=0), compute_uv=False)  # (3,)
    return bool(s[0] <= EPS_LENGTH or s[1] < DEGENERATE_REST_RATIO * s[0])


def clip_rest(motion: Motion, mapped_sources: Sequence[int], rest_frame: int | str | None = None
              ) -> tuple[np.ndarray, np.ndarray, str]:
    """The clip's rest reference for alignment -> (rotations (k, 3, 3), positions (k, 3), rule).

    rest_frame : None (auto: the zero pose unless the mapped joints lie nearly on a line, then
      frame 0), "zero" (the zero pose), or a frame index.
    """
    if rest_frame is None or rest_frame == "zero":
        r, p = zero_pose(motion)
        if rest_frame == "zero" or not is_degenerate_rest(p[list(mapped_sources)]):
            return r, p, "zero pose"
        rest_frame, rule = 0, "frame 0 (zero pose degenerate)"
    else:
        rule = f"frame {rest_frame}"
    if not isinstance(rest_frame, (int, np.integer)) or not 0 <= rest_frame < motion.n_frames:
        raise ConfigError(f"rest_frame must be None, 'zero' or a frame in 0..{motion.n_frames - 1}, "
                          f"got {rest_frame!r}")
    r, p = chain_fk(motion.parents, motion.rotations[rest_frame:rest_frame + 1],
                    motion.translations[rest_frame:rest_frame + 1])
    return r[0], p[0], rule


def _children(parents: np.ndarray) -> list[list[int]]:
    kids: list[list[int]] = [[] for _ in range(len(parents))]
    for j, p in enumerate(parents):
        if p >= 0:
            kids[p].append(j)
    return kids


def _aims(j: int, kids: list[list[int]], mapped: dict[int, int], ok) -> list[int]:
    """Nearest mapped descendants of ``j`` (through unmapped joints) for which ``ok(j, a)``;
    a mapped descendant that fails ``ok`` (zero-length bone) is looked through."""
    out, stack = [], list(reversed(kids[j]))
    while stack:
        c = stack.pop()
        if c in mapped and ok(j, c):
            out.append(c)
        else:
            stack.extend(reversed(kids[c]))
    return out


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), EPS_LENGTH)


def _spread(dirs: np.ndarray) -> float:
    """dirs : (n, 3) unit -> second / first singular value of the direction set (0 = collinear)."""
    if len(dirs) < 2:
        return 0.0
    s = np.linalg.svd(dirs, compute_uv=False)
    return float(s[1] / max(s[0], EPS_LENGTH))


def bind_locals(character: Character) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bind-pose local TRS of each joint: ``L_j = inv(bind_global[parent]) @ bind_global[j]``,
    roots ``inv(base[j]) @ bind_global[j]`` -> t (k, 3), q (k, 4) w first, s (k, 3)."""
    with np.errstate(divide="ignore", invalid="ignore"):  # matrix_to_quat's unused branches
        return matrix_to_trs(bind_local_matrices(character))


def _polar_rotation(m: np.ndarray) -> np.ndarray:
    """Rotation part of affine transforms (..., 4, 4) (scale removed) -> (..., 3, 3)."""
    with np.errstate(divide="ignore", invalid="ignore"):  # matrix_to_quat's unused branches
        return quat_to_matrix(matrix_to_trs(m)[1])


# ------------------------------------------------------------------------------------------
# retargeting
# ------------------------------------------------------------------------------------------

def retarget(motion: Motion, character: Character, frames: Sequence[int] | np.ndarray | None = None,
             joint_map: Mapping[str, str | None] | None = None, root: str = "drop",
             rest_frame: int | str | None = None) -> Pose:
    """Transfer clip frames onto ``character`` (see the module docstring for the method).

    frames : clip frame indices (default all).
    joint_map : user map {character joint: clip joint or None}, overriding the built-in maps.
    root : "drop" (root_translation zeros) or "keep" (clip root displacement from frame 0,
      scaled to the character).
    rest_frame : the clip's rest reference (None = auto, "zero", or a frame index).
    Returns ``Pose`` with rotations (p, k, 4) local deltas on the character's bind pose and
    root_translation (p, 3) in the character's world. The map comes from ``retarget_map``.
    """
    if root not in ("drop", "keep"):
        raise ConfigError(f"root must be 'drop' or 'keep', got {root!r}")
    idx = np.arange(motion.n_frames) if frames is None else np.asarray(frames).reshape(-1)
    if idx.size == 0:
        idx = idx.astype(np.int64)
    if idx.size and (not np.issubdtype(idx.dtype, np.integer) or idx.min() < 0 or idx.max() >= motion.n_frames):
        raise RetargetError(motion.source or motion.name,
                            f"frames must be integers in 0..{motion.n_frames - 1}, got {idx[:8].tolist()}")
    return apply_map(retarget_map(motion, character, joint_map, rest_frame), motion, idx, root)


@dataclass(slots=True, eq=False)
class RetargetMap:
    """What ``retarget`` derives from a character skeleton (k joints) and a clip skeleton (kc
    joints) alone (``build_map``); ``apply_map`` adds the clip frames.

    Attributes
    ----------
    parents : (k,) int64
      The character's parents.
    source : (k,) int64
      The clip joint driving each character joint, -1 when unmapped.
    mode : (k,) int8
      ``UNMAPPED``; ``KABSCH`` (several non-collinear aims); ``SWING`` (one aim, or collinear
      ones: the bone follows aim ``main``); ``END`` (no aim: the source's rotation delta).
    aim_start : (k + 1,) int64
      Joint ``j``'s aims are rows ``aim_start[j]:aim_start[j + 1]`` of the three arrays below.
    aim_source : (m,) int64
      Clip joint of each aim.
    aim_dir : (m, 3) float64
      Unit character bind bone towards each aim.
    aim_weight : (m,) float64
      Squared bind bone length (the Kabsch weights).
    main : (k,) int64
      A ``SWING`` joint's aim, counted from ``aim_start[j]`` (0 elsewhere).
    align : (k, 3, 3) float64
      Rest alignment ``A`` of ``SWING`` and ``END`` joints (identity elsewhere).
    rest_r : (kc, 3, 3) float64
      World rotations of the clip's rest reference.
    base_r, bind_r, local_r : (k, 3, 3) float64
      Polar rotations of ``character.base`` and ``bind_global``; bind local rotations.
    top_source : int
      Clip joint of the topmost mapped character joint (``root="keep"``).
    ratio : float
      Character / clip size (``size_ratio``).
    frames_read : (f,) int64
      Clip frames the map depends on (the rest reference's, or frame 0 when the shape labels
      looked at it); empty when only the clip's skeleton matters.
    active_read : bool
      Whether the character's skin (``active_joints`` and ``skin_centres``, for its shape
      labels) mattered.
    """

    parents: np.ndarray
    source: np.ndarray
    mode: np.ndarray
    aim_start: np.ndarray
    aim_source: np.ndarray
    aim_dir: np.ndarray
    aim_weight: np.ndarray
    main: np.ndarray
    align: np.ndarray
    rest_r: np.ndarray
    base_r: np.ndarray
    bind_r: np.ndarray
    local_r: np.ndarray
    top_source: int
    ratio: float
    frames_read: np.ndarray
    active_read: bool

    @property
    def mapping(self) -> dict[int, int]:
        """{character joint: clip joint} of the mapped joints."""
        return {j: s for j, s in enumerate(self.source.tolist()) if s >= 0}

    def arrays(self) -> dict[str, np.ndarray]:
        """The map as named arrays (a cache entry)."""
        return {f.name: np.asarray(getattr(self, f.name)) for f in fields(self)}

    @classmethod
    def from_arrays(cls, a: dict[str, np.ndarray]) -> "RetargetMap":
        return cls(**{**a, "top_source": int(a["top_source"]), "ratio": float(a["ratio"]),
                      "active_read": bool(a["active_read"])})


_MAP_SPEC = {"parents": ("i", (None,)), "source": ("i", (None,)), "mode": ("i", (None,)),
             "aim_start": ("i", (None,)), "aim_source": ("i", (None,)), "aim_dir": ("f", (None, 3)),
             "aim_weight": ("f", (None,)), "main": ("i", (None,)), "align": ("f", (None, 3, 3)),
             "rest_r": ("f", (None, 3, 3)), "base_r": ("f", (None, 3, 3)), "bind_r": ("f", (None, 3, 3)),
             "local_r": ("f", (None, 3, 3)), "top_source": ("i", ()), "ratio": ("f", ()),
             "frames_read": ("i", (None,)), "active_read": ("b", ())}
_DEPS_SPEC = {"frames_read": ("i", (None,)), "active_read": ("b", ())}


def build_map(motion: Motion, character: Character, joint_map: Mapping[str, str | None] | None = None,
              rest_frame: int | str | None = None) -> RetargetMap:
    """The ``RetargetMap`` of ``motion``'s skeleton onto ``character``'s (no cache). Raises
    ``RetargetError`` when no joint maps, ``ConfigError`` for a bad joint map or rest frame."""
    mapping, src_labels, tgt_labels = _mapping(motion, character, joint_map)
    k = character.n_joints
    parents = np.asarray(character.parents)
    depth = joint_depths(parents)  # (k,); validates the order
    kids = _children(parents)
    rest_r, rest_p, rule = clip_rest(motion, list(mapping.values()), rest_frame)
    bind_p = character.bind_global[:, :3, 3]  # (k, 3)
    _, bind_q, _ = bind_locals(character)
    ok = _bone_test(bind_p, rest_p, mapping)

    source = np.full(k, -1, dtype=np.int64)
    mode = np.full(k, UNMAPPED, dtype=np.int8)
    main = np.zeros(k, dtype=np.int64)
    align = np.broadcast_to(np.eye(3), (k, 3, 3)).copy()
    aim_start, aim_source, aim_dir, aim_weight = [0], [], [], []
    aligned: set[int] = set()
    len_c = len_s = 0.0
    leaves = _leaf_continuations(motion, mapping, src_labels, kids, rest_p)  # {character leaf: clip joint}
    centres = skin_centres(character) if leaves else None
    for j in range(k):
        if j in mapping:
            s = source[j] = mapping[j]
            aims = _aims(j, kids, mapping, ok)
            if aims:
                src = [mapping[a] for a in aims]
                db = _unit(bind_p[aims] - bind_p[j])  # (n, 3) character bind bones
                dr = _unit(rest_p[src] - rest_p[s])  # (n, 3) clip rest bones
                len_c += float(np.linalg.norm(bind_p[aims] - bind_p[j], axis=-1).sum())
                len_s += float(np.linalg.norm(rest_p[src] - rest_p[s], axis=-1).sum())
                # weights: squared character bone lengths, so the fit minimizes position error
                w = np.sum((bind_p[aims] - bind_p[j]) ** 2, axis=-1)  # (n,)
                if len(aims) > 1 and min(_spread(db), _spread(dr)) > COLLINEAR_AIM_RATIO:
                    mode[j] = KABSCH
                    align[j] = kabsch(db, dr, w)
                else:
                    mode[j] = SWING
                    main[j] = int(np.argmax([_subtree_size(a, kids) for a in aims]))
                    align[j] = quat_to_matrix(rotation_between(db[main[j]], dr[main[j]]))
                aim_source += src
                aim_dir.append(db)
                aim_weight.append(w)
            elif j in leaves and (bone := leaf_bone(j, parents, bind_p, centres)) is not None:
                c_s = leaves[j]  # the clip's next core joint: the bone the leaf follows
                mode[j], main[j] = SWING, 0
                align[j] = quat_to_matrix(rotation_between(bone, _unit(rest_p[c_s] - rest_p[s])))
                aim_source.append(c_s)
                aim_dir.append(bone[None])
                aim_weight.append(np.ones(1))
            else:
                mode[j] = END
                anc = parents[j]
                while anc >= 0 and anc not in aligned:
                    anc = parents[anc]
                align[j] = align[anc] if anc >= 0 else np.eye(3)
            aligned.add(j)
        aim_start.append(len(aim_source))
    top = min(mapping, key=lambda j: (depth[j], j))
    frames_read = {0 if rest_frame is None else int(rest_frame)} if rule != "zero pose" else set()
    if src_labels.rests_read > 1 or (src_labels.rests_read and src_labels.reason):  # zero pose refused: frame 0
        frames_read.add(0)
    return RetargetMap(
        parents=parents.astype(np.int64), source=source, mode=mode, aim_start=np.asarray(aim_start, dtype=np.int64),
        aim_source=np.asarray(aim_source, dtype=np.int64),
        aim_dir=np.concatenate(aim_dir) if aim_dir else np.zeros((0, 3)),
        aim_weight=np.concatenate(aim_weight) if aim_weight else np.zeros(0), main=main, align=align,
        rest_r=rest_r, base_r=_polar_rotation(character.base), bind_r=_polar_rotation(character.bind_global),
        local_r=quat_to_matrix(bind_q), top_source=int(mapping[top]), ratio=_ratio(len_c, len_s, bind_p, rest_p),
        frames_read=np.asarray(sorted(frames_read), dtype=np.int64),
        active_read=tgt_labels.rests_read > 0 or centres is not None)


def _leaf_continuations(motion: Motion, mapping: dict[int, int], src_labels: Labels, kids: list[list[int]],
                        rest_p: np.ndarray) -> dict[int, int]:
    """{character joint: clip joint} for the mapped character leaves (no child joint) whose clip
    joint has exactly one child with a ``humanoid.CORE`` label that drives nothing on the
    character and has a length in the clip rest (a forearm's hand, a shin's foot)."""
    clip_kids = _children(np.asarray(motion.parents))
    driven = set(mapping.values())
    scale = max(float(np.ptp(rest_p, axis=0).max()), EPS_LENGTH)
    out = {}
    for j, s in mapping.items():
        if kids[j]:
            continue
        nxt = [c for c in clip_kids[s] if src_labels.canonical[c] in CORE and c not in driven
               and np.linalg.norm(rest_p[c] - rest_p[s]) > 1e-6 * scale]
        if len(nxt) == 1:
            out[j] = nxt[0]
    return out


def leaf_bone(j: int, parents: np.ndarray, bind_p: np.ndarray, centres: np.ndarray) -> np.ndarray | None:
    """Unit bind-pose direction of leaf joint ``j``'s bone, which no child joint shows: its parent
    bone continued when the centre of the mesh it moves (``centres`` (k, 3), ``skin_centres``)
    lies within ``LEAF_STRAIGHT_DEG`` of that (the usual straight elbow or knee; the mesh's centre
    is a degree or two off the bone), else towards that centre; None when it moves no mesh."""
    scale = max(float(np.ptp(bind_p, axis=0).max()), EPS_LENGTH)
    to_mesh = centres[j] - bind_p[j]
    if not np.isfinite(to_mesh).all() or np.linalg.norm(to_mesh) <= 1e-6 * scale:
        return None
    to_mesh = to_mesh / np.linalg.norm(to_mesh)
    a = int(parents[j])
    while a >= 0 and np.linalg.norm(bind_p[j] - bind_p[a]) <= 1e-6 * scale:
        a = int(parents[a])
    if a < 0:
        return to_mesh
    straight = _unit(bind_p[j] - bind_p[a])
    return straight if float(straight @ to_mesh) >= np.cos(np.radians(LEAF_STRAIGHT_DEG)) else to_mesh


def apply_map(rmap: RetargetMap, motion: Motion, idx: np.ndarray, root: str = "drop") -> Pose:
    """The poses of clip frames ``idx`` (t,) int (checked by the caller) on the map's character:
    rotations (t, k, 4), root_translation (t, 3) (``retarget``).

    The swings of all ``SWING`` joints are solved in one batch (``rotation_between`` and
    ``quat_to_matrix`` work element by element, so batching changes no bit); an unmapped joint's
    posed rotation is composed only when a mapped joint below it reads it."""
    clip_r, clip_p = chain_fk(motion.parents, motion.rotations[idx], motion.translations[idx])  # (t, kc, ...)
    rest_r, align, aim_dir, aim_weight = rmap.rest_r, rmap.align, rmap.aim_dir, rmap.aim_weight
    base_r, bind_r, local_r = rmap.base_r, rmap.bind_r, rmap.local_r
    starts, aim_source = rmap.aim_start.tolist(), rmap.aim_source
    parents, source, modes, mains = (a.tolist() for a in (rmap.parents, rmap.source, rmap.mode, rmap.main))
    t, k = len(idx), len(parents)
    pre, bone, clip_bone = {}, [], []  # SWING joints: D_t @ A, and the bone directions to swing between
    for j in (j for j in range(k) if modes[j] == SWING):
        s, a0, a1 = source[j], starts[j], starts[j + 1]
        d_t = clip_r[:, s] @ rest_r[s].T  # (t, 3, 3) world delta of the source joint since rest
        dc = _unit(clip_p[:, aim_source[a0:a1]] - clip_p[:, s, None])  # (t, n, 3) clip bones per frame
        pre[j] = d_t @ align[j]  # (t, 3, 3)
        bone.append(pre[j] @ aim_dir[a0 + mains[j]])
        clip_bone.append(dc[:, mains[j]])
    swings = dict(zip(pre, quat_to_matrix(rotation_between(np.array(bone), np.array(clip_bone))))) if pre else {}
    feeds = _feeds(parents, modes)
    world = np.empty((t, k, 3, 3))  # posed world rotations of the character (where read)
    delta = np.empty((t, k, 3, 3))
    delta[:, [j for j in range(k) if modes[j] == UNMAPPED]] = np.eye(3)
    for j, (p, s, mode) in enumerate(zip(parents, source, modes)):
        if mode == UNMAPPED and not feeds[j]:
            continue
        parent_world = world[:, p] if p >= 0 else np.broadcast_to(base_r[j], (t, 3, 3))
        if mode == UNMAPPED:
            world[:, j] = parent_world @ local_r[j]
            continue
        if mode == KABSCH:
            a0, a1 = starts[j], starts[j + 1]
            dc = _unit(clip_p[:, aim_source[a0:a1]] - clip_p[:, s, None])  # (t, n, 3) clip bones per frame
            target = kabsch(np.broadcast_to(aim_dir[a0:a1], dc.shape), dc, aim_weight[a0:a1])  # (t, 3, 3)
        elif mode == SWING:
            target = swings[j] @ pre[j]
        else:
            target = clip_r[:, s] @ rest_r[s].T @ align[j]  # D_t @ A
        world[:, j] = target @ bind_r[j]
        # local delta: world_j = parent_world @ local_j @ delta_j
        delta[:, j] = local_r[j].T @ np.swapaxes(parent_world, -1, -2) @ world[:, j]

    root_t = np.zeros((t, 3))
    if root == "keep":
        s = rmap.top_source
        _, p0 = chain_fk(motion.parents, motion.rotations[:1], motion.translations[:1])
        root_t = (clip_p[:, s] - p0[0, s]) * rmap.ratio  # (t, 3) clip world axes == character world axes
    with np.errstate(divide="ignore", invalid="ignore"):  # matrix_to_quat's unused branches
        rotations = matrix_to_quat(delta)
    return Pose(rotations=rotations, root_translation=root_t)


def _feeds(parents: list[int], modes: list[int]) -> list[bool]:
    """Per joint: whether a mapped joint lies below it (its posed rotation is read)."""
    below = [False] * len(parents)
    for j in range(len(parents) - 1, -1, -1):
        if parents[j] >= 0 and (below[j] or modes[j] != UNMAPPED):
            below[parents[j]] = True
    return below


_MAPS: dict[str, RetargetMap | dict] = {}  # key -> map, or {frames_read, active_read} (map_key)


def retarget_map(motion: Motion, character: Character, joint_map: Mapping[str, str | None] | None = None,
                 rest_frame: int | str | None = None) -> RetargetMap:
    """``build_map``, cached: in this process, then in the machine's cache, else built and stored.

    The first key (``map_key``) names the skeletons; a map that depends on clip frames or the
    character's skin is stored under a second key that adds them, and the first key's entry
    then holds only what it depends on (``frames_read``, ``active_read``)."""
    key = map_key(motion, character, joint_map, rest_frame)
    got = _lookup(key, _DEPS_SPEC)
    if got is None:
        rmap = build_map(motion, character, joint_map, rest_frame)
        if rmap.frames_read.size and int(rmap.frames_read.max()) >= motion.n_frames:
            return rmap  # a clip without the frame the skeleton's map needs: nothing to key it by
        deps = {"frames_read": rmap.frames_read, "active_read": np.bool_(rmap.active_read)}
        if rmap.frames_read.size or rmap.active_read:
            _keep(key, deps, deps)
            key = _dependent_key(key, motion, character, rmap.frames_read, rmap.active_read)
        _keep(key, rmap, rmap.arrays())
        return rmap
    if isinstance(got, RetargetMap):
        return got
    frames = got["frames_read"]
    if frames.size and int(frames.max()) >= motion.n_frames:  # this clip lacks the frame: build_map says so
        return build_map(motion, character, joint_map, rest_frame)
    key2 = _dependent_key(key, motion, character, frames, bool(got["active_read"]))
    rmap = _lookup(key2, _MAP_SPEC)
    if not isinstance(rmap, RetargetMap):
        rmap = build_map(motion, character, joint_map, rest_frame)
        _keep(key2, rmap, rmap.arrays())
    return rmap


def map_key(motion: Motion, character: Character, joint_map: Mapping[str, str | None] | None = None,
            rest_frame: int | str | None = None) -> str:
    """Cache key of the map of ``motion``'s skeleton (joint names, parents, OFFSETs) onto
    ``character``'s (joint names, parents, bind and base transforms, up axis), the labels both
    files declare (``motion_declared``, ``character_declared``), with the joint map, the rest
    frame and the code (``map_code``)."""
    user = sorted((str(t), s) for t, s in (joint_map or {}).items())
    return cache.make_key("retarget-map", map_code(), list(motion.joint_names),
                          cache.array_digest(np.asarray(motion.parents, dtype=np.int64), motion.offsets),
                          list(character.joint_names),
                          cache.array_digest(np.asarray(character.parents, dtype=np.int64),
                                             character.bind_global, character.base),
                          character.up_axis, user, rest_frame,
                          list(motion_declared(motion)), list(character_declared(character)))


@functools.lru_cache(maxsize=None)
def map_code() -> str:
    """Key part naming the code of ``build_map``: its modules' sources, numpy's version, the
    constants it reads."""
    from datagen.fingerprint import fingerprint

    return cache.make_key(fingerprint(*MAP_MODULES), np.__version__, EPS_LENGTH)


def _dependent_key(key: str, motion: Motion, character: Character, frames: np.ndarray, active: bool) -> str:
    """``key`` with the clip frames and the character skin a map read."""
    f = frames.tolist()
    return cache.make_key(key, f, cache.array_digest(motion.rotations[f], motion.translations[f]) if f else None,
                          cache.array_digest(active_joints(character), skin_centres(character)) if active else None)


def _lookup(key: str, spec: dict) -> RetargetMap | dict | None:
    """What ``_keep`` kept under ``key``: from the process, else from the machine's cache (a map
    when the entry conforms to ``_MAP_SPEC``, else the dependencies when it conforms to ``spec``)."""
    if key in _MAPS:
        return _MAPS[key]
    got = cache.load(MAP_KIND, key)
    if got is None:
        return None
    if cache.conforms(got, _MAP_SPEC):
        value = RetargetMap.from_arrays(got)
    elif cache.conforms(got, spec):
        value = got
    else:
        return None
    _remember(key, value)
    return value


def _keep(key: str, value, arrays: dict[str, np.ndarray]) -> None:
    _remember(key, value)
    cache.store(MAP_KIND, key, arrays)


def _remember(key: str, value) -> None:
    while len(_MAPS) >= MEMO_MAPS:
        _MAPS.pop(next(iter(_MAPS)))
    _MAPS[key] = value


def size_ratio(motion: Motion, character: Character, joint_map: Mapping[str, str | None] | None = None,
               rest_frame: int | str | None = None) -> float:
    """Character / clip size as ``retarget(root="keep")`` scales the root: summed lengths of the
    mapped bones (character bind over clip rest reference)."""
    return retarget_map(motion, character, joint_map, rest_frame).ratio


def _ratio(len_c: float, len_s: float, bind_p: np.ndarray, rest_p: np.ndarray) -> float:
    if len_s > 0:
        return len_c / len_s
    return max(float(np.ptp(bind_p, axis=0).max()), EPS_LENGTH) / max(float(np.ptp(rest_p, axis=0).max()), EPS_LENGTH)


def _bone_test(bind_p: np.ndarray, rest_p: np.ndarray, mapping: dict[int, int]):
    """``ok(j, a)``: the bone j -> a has a length in the character bind pose and in the clip rest
    (more than 1e-6 of each skeleton's extent). bind_p : (k, 3), rest_p : (kc, 3)."""
    scale_c = max(float(np.ptp(bind_p, axis=0).max()), EPS_LENGTH)
    scale_s = max(float(np.ptp(rest_p, axis=0).max()), EPS_LENGTH)

    def ok(j: int, a: int) -> bool:
        return (np.linalg.norm(bind_p[a] - bind_p[j]) > 1e-6 * scale_c and
                np.linalg.norm(rest_p[mapping[a]] - rest_p[mapping[j]]) > 1e-6 * scale_s)
    return ok


def _subtree_size(j: int, kids: list[list[int]]) -> int:
    n, stack = 0, [j]
    while stack:
        n += 1
        stack.extend(kids[stack.pop()])
    return n
