"""Retargeting BVH clips onto rigged characters: joint-name mapping and per-bone rest alignment.

Mapping (``map_joints``): names are normalized (``datagen.joint_names``: namespace prefixes
such as ``mixamorig7:``, case and ``_ - . space`` removed); each skeleton's naming convention is
detected (``skeleton_maps``) and gives each joint its canonical label (``humanoid_labels``).
When the names leave a core humanoid joint unlabelled (Maya-style ``L_armUpper0001_bind_JNT``,
unnamed glTF nodes), the skeleton's tree and rest geometry label the rest
(``humanoid.find_humanoid``): names win where they label a joint, and the shape's labels of a
limb (or of the trunk) are used only where they agree with every name label of that limb.
Joints are matched by exact normalized name and through the canonical labels. When both
skeletons use the same convention (or neither is recognised) exact names go first; when they
differ the canonical labels go first, because the same word can name different joints (CMU
``Spine1`` is the chest, Mixamo ``Spine1`` the mid spine). A user map overrides both.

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
    from the nearest mapped ancestor, so the end keeps its rest pose relative to its bone.
- Unmapped joints keep their bind-pose local rotation (identity delta); mapped joints below
  them still get the world rotation above, because every local delta is solved against the
  parent's actual posed world rotation.
- Root translation: ``"drop"`` gives zeros; ``"keep"`` gives the displacement of the topmost
  mapped joint's source from clip frame 0, times the size ratio (summed mapped bone lengths,
  character bind / clip rest; the height ratio for proportional skeletons, independent of
  the rest pose).

Rotations of scaled joints are taken from the polar part of ``bind_global`` (uniform scales,
as in Mixamo's 0.01 armatures, are exact).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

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
# Two rests are one skeleton when their joint positions agree within this fraction of the extent
# (after a translation and a uniform scale; float32 files round at about 1e-7).
SAME_SKELETON_TOL = 1e-5

_AXES = {"x": 0, "y": 1, "z": 2}


@dataclass
class Labels:
    """Canonical labels of a skeleton's joints (``humanoid_labels``).

    canonical : per joint, its canonical name (``skeleton_maps`` vocabulary) or None.
    by : per joint, "names" or "shape" (who placed it), or None.
    convention : the naming convention detected, or None.
    missing : ``humanoid.CORE`` names that neither names nor shape placed.
    reason : why the shape could not help (the skeleton is not a humanoid), when it was asked.
    """

    canonical: list[str | None]
    by: list[str | None]
    convention: str | None
    missing: tuple[str, ...]
    reason: str | None = None


def humanoid_labels(names: Sequence[str], rests: Sequence[Skeleton] = ()) -> Labels:
    """Label joints by their names, then, when a core humanoid joint is left, by the shape of
    the first of ``rests`` that ``find_humanoid`` accepts (a character's bind pose; a clip's
    zero pose, then its frame 0). Names win: a shape label only goes to a joint the names left
    unlabelled, and a limb's (or the trunk's) shape labels are dropped when one of them
    disagrees with a name label.
    """
    convention = detect_convention(names)
    canonical = to_canonical([normalize_joint_name(n) for n in names], convention)
    by: list[str | None] = ["names" if c else None for c in canonical]
    placed: dict[str, int] = {}
    for j, c in enumerate(canonical):
        if c:
            placed.setdefault(c, j)
    reason = None
    if rests and any(c not in placed for c in CORE):
        for rest in rests:
            found = find_humanoid(*rest, names=list(names))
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
    return Labels(canonical, by, convention, tuple(c for c in CORE if c not in placed), reason)


def character_rests(character: Character) -> list[Skeleton]:
    """The character's bind pose as the one rest ``humanoid_labels`` reads; joints that deform
    nothing (no weight on them or below them) do not count as chain ends."""
    active = np.zeros(character.n_joints, dtype=bool)
    active[np.unique(character.skin_joints[character.skin_weights > 0])] = True
    axis = character.up_axis.lstrip("+-").lower()
    up = np.zeros(3)
    up[_AXES.get(axis, 1)] = -1.0 if character.up_axis.startswith("-") else 1.0
    return [Skeleton(np.asarray(character.parents), character.bind_global[:, :3, 3], up, active)]


def motion_rests(motion: Motion) -> list[Skeleton]:
    """A clip's zero pose, then its frame 0 (for clips whose zero pose is no body, as Bandai's
    OFFSETs all along +X), Y up."""
    out = [Skeleton(np.asarray(motion.parents), zero_pose(motion)[1])]
    if motion.n_frames:
        _, p = chain_fk(motion.parents, motion.rotations[:1], motion.translations[:1])
        out.append(Skeleton(np.asarray(motion.parents), p[0]))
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
    passes = [exact, canon] if src.convention == tgt.convention else [canon, exact]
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


def _mapping(motion: Motion, character: Character, joint_map: Mapping[str, str | None] | None) -> dict[int, int]:
    """``map_joints`` of a clip onto a character with both rests; a ``RetargetError`` that says
    what is missing when nothing maps."""
    mapping, src, tgt = _map(motion.joint_names, character.joint_names, joint_map, motion_rests(motion),
                             character_rests(character))
    if not mapping:
        why = [_unlabelled(f"clip {motion.name!r}", motion.joint_names, src),
               _unlabelled("character", character.joint_names, tgt)]
        raise RetargetError(character.source or character.name,
                            f"no joint of clip {motion.name!r} maps onto the character: "
                            f"{'; '.join(w for w in why if w) or 'the two skeletons share no labelled joint'}; "
                            f"pass a joint map")
    return mapping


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
    root_translation (p, 3) in the character's world.
    """
    if root not in ("drop", "keep"):
        raise ConfigError(f"root must be 'drop' or 'keep', got {root!r}")
    idx = np.arange(motion.n_frames) if frames is None else np.asarray(frames).reshape(-1)
    if idx.size == 0:
        idx = idx.astype(np.int64)
    if idx.size and (not np.issubdtype(idx.dtype, np.integer) or idx.min() < 0 or idx.max() >= motion.n_frames):
        raise RetargetError(motion.source or motion.name,
                            f"frames must be integers in 0..{motion.n_frames - 1}, got {idx[:8].tolist()}")
    mapping = _mapping(motion, character, joint_map)
    k = character.n_joints
    parents = np.asarray(character.parents)
    depth = joint_depths(parents)  # (k,); validates the order
    kids = _children(parents)

    # clip: posed world frames of the selected frames, and the rest reference
    clip_r, clip_p = chain_fk(motion.parents, motion.rotations[idx], motion.translations[idx])  # (t, kc, ...)
    rest_r, rest_p, _ = clip_rest(motion, list(mapping.values()), rest_frame)
    bind_p = character.bind_global[:, :3, 3]  # (k, 3)
    bind_r = _polar_rotation(character.bind_global)  # (k, 3, 3)
    base_r = _polar_rotation(character.base)  # (k, 3, 3)
    _, bind_q, _ = bind_locals(character)
    local_r = quat_to_matrix(bind_q)  # (k, 3, 3) bind local rotations

    ok = _bone_test(bind_p, rest_p, mapping)

    t = len(idx)
    world = np.empty((t, k, 3, 3))  # posed world rotations of the character
    delta = np.empty((t, k, 3, 3))
    align: dict[int, np.ndarray] = {}  # rest alignment A per mapped joint (3, 3)
    len_c = len_s = 0.0
    for j in range(k):
        p = parents[j]
        parent_world = world[:, p] if p >= 0 else np.broadcast_to(base_r[j], (t, 3, 3))
        if j not in mapping:
            delta[:, j] = np.eye(3)
            world[:, j] = parent_world @ local_r[j]
            continue
        s = mapping[j]
        aims = _aims(j, kids, mapping, ok)
        d_t = clip_r[:, s] @ rest_r[s].T  # (t, 3, 3) world delta of the source joint since rest
        if aims:
            src = [mapping[a] for a in aims]
            db = _unit(bind_p[aims] - bind_p[j])  # (n, 3) character bind bones
            dr = _unit(rest_p[src] - rest_p[s])  # (n, 3) clip rest bones
            dc = _unit(clip_p[:, src] - clip_p[:, s, None])  # (t, n, 3) clip bones per frame
            len_c += float(np.linalg.norm(bind_p[aims] - bind_p[j], axis=-1).sum())
            len_s += float(np.linalg.norm(rest_p[src] - rest_p[s], axis=-1).sum())
            if len(aims) > 1 and min(_spread(db), _spread(dr)) > COLLINEAR_AIM_RATIO:
                # weights: squared character bone lengths, so the fit minimizes position error
                w = np.sum((bind_p[aims] - bind_p[j]) ** 2, axis=-1)  # (n,)
                align[j] = kabsch(db, dr, w)
                target = kabsch(np.broadcast_to(db, dc.shape), dc, w)  # (t, 3, 3)
            else:
                main = int(np.argmax([_subtree_size(a, kids) for a in aims]))
                align[j] = quat_to_matrix(rotation_between(db[main], dr[main]))
                pre = d_t @ align[j]  # (t, 3, 3)
                swing = quat_to_matrix(rotation_between(pre @ db[main], dc[:, main]))  # (t, 3, 3)
                target = swing @ pre
        else:
            anc = p
            while anc >= 0 and anc not in align:
                anc = parents[anc]
            align[j] = align[anc] if anc >= 0 else np.eye(3)
            target = d_t @ align[j]
        world[:, j] = target @ bind_r[j]
        # local delta: world_j = parent_world @ local_j @ delta_j
        delta[:, j] = local_r[j].T @ np.swapaxes(parent_world, -1, -2) @ world[:, j]

    root_t = np.zeros((t, 3))
    if root == "keep":
        top = min(mapping, key=lambda j: (depth[j], j))
        s = mapping[top]
        _, p0 = chain_fk(motion.parents, motion.rotations[:1], motion.translations[:1])
        ratio = _ratio(len_c, len_s, bind_p, rest_p)
        root_t = (clip_p[:, s] - p0[0, s]) * ratio  # (t, 3) clip world axes == character world axes
    with np.errstate(divide="ignore", invalid="ignore"):  # matrix_to_quat's unused branches
        rotations = matrix_to_quat(delta)
    return Pose(rotations=rotations, root_translation=root_t)


def size_ratio(motion: Motion, character: Character, joint_map: Mapping[str, str | None] | None = None,
               rest_frame: int | str | None = None) -> float:
    """Character / clip size as ``retarget(root="keep")`` scales the root: summed lengths of the
    mapped bones (character bind over clip rest reference)."""
    mapping = _mapping(motion, character, joint_map)
    _, rest_p, _ = clip_rest(motion, list(mapping.values()), rest_frame)
    bind_p = character.bind_global[:, :3, 3]
    kids = _children(np.asarray(character.parents))
    ok = _bone_test(bind_p, rest_p, mapping)
    len_c = len_s = 0.0
    for j in mapping:
        aims = _aims(j, kids, mapping, ok)
        len_c += float(np.linalg.norm(bind_p[aims] - bind_p[j], axis=-1).sum())
        len_s += float(np.linalg.norm(rest_p[[mapping[a] for a in aims]] - rest_p[mapping[j]], axis=-1).sum())
    return _ratio(len_c, len_s, bind_p, rest_p)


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
