"""Bones, bone cylinders, cylinder projections and bone-wise rigid motion (stages 7, 8).

A joint's **bone** runs from its head (the joint's global translation) to its tail:

* a joint with children: the head of the child with the most descendants (ties: the child whose
  head is farthest from the joint, e.g. a hand's middle finger, then the lowest index);
* a leaf: its head plus half its parent's bone vector (parent tail - parent head), so finger tips
  and head ends continue their parent's direction. With ``rest_globals`` (see :func:`bones`) that
  offset is taken at rest and carried by the leaf's own rigid motion, so that leaf tails move
  with the leaf (and :func:`bone_rigid` maps them exactly);
* a root without children (a lone joint): head plus 10 % of the skeleton's head bounding-box
  diagonal along +Y (``LONE_ROOT_FRACTION``); a skeleton whose heads all coincide gets a
  zero-length bone there.

A bone shorter than ``EPS_LENGTH`` times the skeleton's diagonal is **zero-length**: its cylinder
degenerates to the circle of its radius around the head in the plane normal to the bone frame's
Y axis (the bone axis convention of Blender and glTF exporters).
"""

from __future__ import annotations

import numpy as np

from datagen import _pair_kernels
from datagen.constants import CYLINDER_RADIUS_RATIO, EPS_LENGTH
from datagen.geometry.skinning import joint_depths

__all__ = [
    "bone_tails",
    "bones",
    "bone_radius",
    "project_to_cylinders",
    "bone_rigid",
    "transform_bones",
    "carry_projections",
    "cylinder_axes",
]

LONE_ROOT_FRACTION = 0.1  # lone root's bone: this fraction of the heads' bbox diagonal, along +Y


def _check_parents(parents: np.ndarray, k: int) -> np.ndarray:
    par = np.asarray(parents, dtype=np.int64)
    if par.shape != (k,):
        raise ValueError(f"parents must be ({k},), got {par.shape}")
    joint_depths(par)  # raises on a parent that does not come before its child
    return par


def _descendants(par: np.ndarray) -> np.ndarray:
    """(k,) number of descendants of each joint (parents before children)."""
    count = np.zeros(len(par), dtype=np.int64)
    for j in range(len(par) - 1, -1, -1):
        if par[j] >= 0:
            count[par[j]] += count[j] + 1
    return count


def _main_child(par: np.ndarray, heads: np.ndarray | None = None) -> np.ndarray:
    """(k,) child with the most descendants, -1 for leaves. Ties: the child whose head is farthest
    from the joint (a hand's middle finger rather than its thumb), then the lowest index."""
    desc = _descendants(par)
    reach = np.zeros(len(par)) if heads is None else np.linalg.norm(heads - heads[np.maximum(par, 0)], axis=1)
    child = np.full(len(par), -1, dtype=np.int64)
    for j in range(len(par)):  # increasing j: the first of equal keys wins
        p = par[j]
        if p >= 0 and (child[p] < 0 or (desc[j], reach[j]) > (desc[child[p]], reach[child[p]])):
            child[p] = j
    return child


def bone_tails(heads: np.ndarray, parents: np.ndarray, ref_heads: np.ndarray | None = None) -> np.ndarray:
    """Tails of all bones from their heads (rule in the module docstring).

    heads : (k, 3) float, parents : (k,) int (-1 for roots, parents before children).
    ref_heads : (k, 3) float or None, heads of a reference pose (the rest pose) on which the
      main-child ties are broken, so every pose of one skeleton picks the same children.
    Returns (k, 3) float64.
    """
    h = np.asarray(heads, dtype=np.float64)
    if h.ndim != 2 or h.shape[1] != 3:
        raise ValueError(f"heads must be (k, 3), got {h.shape}")
    par = _check_parents(parents, len(h))
    child = _main_child(par, h if ref_heads is None else np.asarray(ref_heads, dtype=np.float64))
    tails = h.copy()
    inner = child >= 0
    tails[inner] = h[child[inner]]
    diag = float(np.linalg.norm(h.max(axis=0) - h.min(axis=0))) if len(h) else 0.0
    for j in np.flatnonzero(~inner):  # leaves, parents' tails already final (inner or earlier)
        p = par[j]
        if p >= 0:
            tails[j] = h[j] + 0.5 * (tails[p] - h[p])
        else:
            tails[j] = h[j] + np.array([0.0, LONE_ROOT_FRACTION * diag, 0.0])
    return tails


def bone_rigid(source_globals: np.ndarray, target_globals: np.ndarray) -> np.ndarray:
    """Rigid motion of each bone from the source pose to the target pose.

    Parameters
    ----------
    source_globals, target_globals : (k, 4, 4) float, joint world transforms (may carry
      scale, e.g. Xbot's 0.01 armature scale).

    Returns
    -------
    (k, 4, 4) float64 rigid transforms ``M`` with ``M[j] @ head_s[j] = head_t[j]`` exactly
    (heads = the globals' translations). The rotation is the polar (nearest-rotation, SVD)
    factor of the linear part of ``target @ inv(source)``; when both poses carry the same scale
    (animation changes rotations only) that linear part is already a rotation and ``M`` equals
    ``target @ inv(source)``, so it maps every point fixed in the joint's frame (children heads,
    hence tails) exactly. Scale/shear differences between the poses are dropped.
    """
    s = np.asarray(source_globals, dtype=np.float64)
    t = np.asarray(target_globals, dtype=np.float64)
    if s.shape != t.shape or s.ndim != 3 or s.shape[1:] != (4, 4):
        raise ValueError(f"globals must both be (k, 4, 4), got {s.shape} and {t.shape}")
    lin = t[:, :3, :3] @ np.linalg.inv(s[:, :3, :3])  # (k, 3, 3)
    u, _, vt = np.linalg.svd(lin)
    flip = np.linalg.det(u @ vt) < 0  # reflection -> nearest proper rotation
    u[flip, :, 2] *= -1
    rot = u @ vt  # (k, 3, 3)
    out = np.zeros_like(s)
    out[:, :3, :3] = rot
    out[:, :3, 3] = t[:, :3, 3] - np.einsum("kij,kj->ki", rot, s[:, :3, 3])
    out[:, 3, 3] = 1.0
    return out


def transform_bones(rigid: np.ndarray, bone_array: np.ndarray) -> np.ndarray:
    """Apply per-bone transforms to bones.

    rigid : (k, 4, 4) float, bone_array : (k, 6) float (head xyz, tail xyz).
    Returns (k, 6) float64 with ``rigid[j]`` applied to bone j's head and tail.
    """
    r = np.asarray(rigid, dtype=np.float64)
    b = np.asarray(bone_array, dtype=np.float64).reshape(-1, 2, 3)  # (k, 2, 3)
    out = np.einsum("kij,kpj->kpi", r[:, :3, :3], b) + r[:, None, :3, 3]
    return out.reshape(-1, 6)


def carry_projections(source_proj: np.ndarray, rigid: np.ndarray, source_bone: np.ndarray,
                      dtype=np.float32) -> np.ndarray:
    """``target_proj``: each projection moved by its bone's rigid motion, from the **stored** arrays.

    source_proj : (n, 3) float16/32/64; rigid : (k, 4, 4) float (``bone_rigid``); source_bone :
    (n,) int in [0, k). Returns (n, 3) of ``dtype``: ``rigid[b] @ p`` summed in float64 in a fixed
    order (``pair_kernels`` transform), then rounded once. The builder stores nothing of it and the
    readers call this same function on the same stored values, so a shard's ``target_proj`` is the
    same bits wherever it is read.
    """
    r = np.ascontiguousarray(rigid, dtype=np.float64)
    fast = np.dtype(dtype) == np.float32 and np.asarray(source_proj).dtype == np.float32 and \
        np.asarray(source_bone).dtype == np.int32  # the stored dtypes: widened inside, exactly
    p = np.ascontiguousarray(source_proj, dtype=np.float32 if fast else np.float64).reshape(-1, 3)
    b = np.ascontiguousarray(source_bone, dtype=np.int32 if fast else np.int64).reshape(-1)
    if r.ndim != 3 or r.shape[1:] != (4, 4) or len(b) != len(p):
        raise ValueError(f"carry_projections: source_proj {p.shape}, rigid {r.shape}, source_bone {b.shape}: "
                         "expected (n, 3), (k, 4, 4), (n,)")
    if fast:
        return np.asarray(_pair_kernels.transform_f32(r, p, b))
    out = _pair_kernels.transform(r, p, b, float32=np.dtype(dtype) != np.float64)
    return np.asarray(out).astype(dtype, copy=False)


def bones(globals_: np.ndarray, parents: np.ndarray, rest_globals: np.ndarray | None = None) -> np.ndarray:
    """Bones (head, tail) of a posed skeleton.

    Parameters
    ----------
    globals_ : (k, 4, 4) float, joint world transforms of the pose.
    parents : (k,) int
    rest_globals : (k, 4, 4) float or None
      None: tails by :func:`bone_tails` on the posed heads. Given (e.g. ``bind_global``): inner
      tails as before; leaf tails = the rest-pose leaf tail carried by the leaf's rigid motion
      ``bone_rigid(rest, pose)``, so a leaf's bone turns with the leaf itself.

    Returns
    -------
    (k, 6) float64: head xyz, tail xyz.
    """
    g = np.asarray(globals_, dtype=np.float64)
    heads = g[:, :3, 3]
    rest = None if rest_globals is None else np.asarray(rest_globals, dtype=np.float64)
    if rest is not None and rest.shape != g.shape:
        raise ValueError(f"rest_globals must be {g.shape}, got {rest.shape}")
    tails = bone_tails(heads, parents, None if rest is None else rest[:, :3, 3])
    if rest is not None:
        par = _check_parents(parents, len(g))
        leaf = np.ones(len(g), dtype=bool)
        leaf[par[par >= 0]] = False  # (k,) joints without children
        rest_bones = np.concatenate([rest[:, :3, 3], bone_tails(rest[:, :3, 3], parents)], axis=1)
        moved = transform_bones(bone_rigid(rest, g), rest_bones)  # (k, 6)
        tails[leaf] = moved[leaf, 3:]
    return np.concatenate([heads, tails], axis=1)


def jitter_bones(bone_array: np.ndarray, parents: np.ndarray, sigma: float, rng: np.random.Generator,
                 ref_heads: np.ndarray | None = None) -> np.ndarray:
    """A skeleton as a skeleton extractor would give it: each joint off by N(0, (sigma L)^2) per
    axis, ``L`` the length of the joint's bone, the bones still connected.

    bone_array : (k, 6) float (head, tail), as :func:`bones` makes them with ``ref_heads`` (k, 3)
    breaking the main-child ties; parents : (k,) int; rng : one (k, 3) normal draw.
    Returns (k, 6) float64: heads moved; an inner bone's tail is its main child's moved head, a
    leaf's tail moves with its head.
    """
    b = np.asarray(bone_array, dtype=np.float64)
    if b.ndim != 2 or b.shape[1] != 6 or not sigma >= 0:
        raise ValueError(f"expected bones (k, 6) and sigma >= 0, got {b.shape} and {sigma!r}")
    par = _check_parents(parents, len(b))
    length = np.linalg.norm(b[:, 3:] - b[:, :3], axis=1)
    eps = rng.standard_normal((len(b), 3)) * (sigma * length)[:, None]
    heads, tails = b[:, :3] + eps, b[:, 3:] + eps
    child = _main_child(par, b[:, :3] if ref_heads is None else np.asarray(ref_heads, dtype=np.float64))
    inner = child >= 0
    tails[inner] = heads[child[inner]]
    return np.concatenate([heads, tails], axis=1)


def bone_radius(bone_array: np.ndarray, ratio: float = CYLINDER_RADIUS_RATIO) -> np.ndarray:
    """Cylinder radius of each bone: ``ratio`` times its length.

    bone_array : (k, 6) float. Returns (k,) float64.
    """
    b = np.asarray(bone_array, dtype=np.float64)
    if b.ndim != 2 or b.shape[1] != 6:
        raise ValueError(f"bones must be (k, 6), got {b.shape}")
    if not ratio >= 0:
        raise ValueError(f"ratio must be >= 0, got {ratio}")
    return ratio * np.linalg.norm(b[:, 3:] - b[:, :3], axis=1)


def _unit_columns(frames: np.ndarray | None, k: int) -> np.ndarray:
    if frames is None:
        return np.broadcast_to(np.eye(3), (k, 3, 3)).copy()
    f = np.asarray(frames, dtype=np.float64)
    if f.shape[-2:] == (4, 4):
        f = f[..., :3, :3]
    if f.shape != (k, 3, 3):
        raise ValueError(f"frames must be ({k}, 3, 3) (or (k, 4, 4)), got {f.shape}")
    norm = np.linalg.norm(f, axis=1, keepdims=True)  # (k, 1, 3) column lengths
    return f / np.where(norm > 0, norm, 1.0)


def cylinder_axes(bone_array: np.ndarray, frames: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Axis direction, fallback radial direction and zero-length mask of each bone.

    bone_array : (k, 6) float; frames : (k, 3, 3) (or (k, 4, 4)) float bone orientations whose
    columns are the bone's local axes in world space (scale allowed, columns are normalized),
    e.g. ``globals[:, :3, :3]``; None means the world axes.

    Returns
    -------
    axis : (k, 3) float64 unit bone direction; for zero-length bones the frame's Y column.
    perp : (k, 3) float64 unit, perpendicular to ``axis``: the frame column least aligned with
      the axis (first of equals, X before Y before Z), made orthogonal to it. Points on the axis
      project along it.
    zero : (k,) bool, zero-length bones (shorter than ``EPS_LENGTH`` x the bones' bbox
      diagonal, or exactly 0).
    """
    b = np.asarray(bone_array, dtype=np.float64)
    k = len(b)
    cols = _unit_columns(frames, k)  # (k, 3, 3)
    vec = b[:, 3:] - b[:, :3]
    length = np.linalg.norm(vec, axis=1)
    pts = b.reshape(-1, 3)
    scale = float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0))) if k else 0.0
    zero = (length <= EPS_LENGTH * scale) | (length == 0)
    axis = np.where(zero[:, None], cols[:, :, 1], vec / np.where(zero, 1.0, length)[:, None])
    bad_axis = np.linalg.norm(axis, axis=1) == 0  # degenerate frame too: use +Y
    axis[bad_axis] = (0.0, 1.0, 0.0)
    align = np.abs(np.einsum("kc,kcj->kj", axis, cols))  # (k, 3) |cos| with each column
    pick = np.argmin(align, axis=1)
    cand = cols[np.arange(k), :, pick]  # (k, 3)
    perp = cand - np.einsum("ki,ki->k", cand, axis)[:, None] * axis
    pn = np.linalg.norm(perp, axis=1)
    weak = pn < 1e-6  # degenerate frame: fall back to a world axis
    if np.any(weak):
        world = np.eye(3)[np.argmin(np.abs(axis[weak]), axis=1)]
        perp[weak] = world - np.einsum("ki,ki->k", world, axis[weak])[:, None] * axis[weak]
        pn[weak] = np.linalg.norm(perp[weak], axis=1)
    return axis, perp / pn[:, None], zero


def project_to_segments(points: np.ndarray, bone_array: np.ndarray, bone_idx: np.ndarray) -> np.ndarray:
    """Project each point onto its bone's segment (the "line" skeleton of the paper's ablation).

    points : (n, 3) float; bone_array : (k, 6) float, head xyz and tail xyz; bone_idx : (n,) int.
    Returns (n, 3) float64: ``head + t * (tail - head)`` with ``t`` the point's parameter along
    the segment clamped to [0, 1]: the segment's closest point (the head for a zero-length bone).
    """
    p = np.asarray(points, dtype=np.float64)
    b = np.asarray(bone_array, dtype=np.float64)
    j = np.asarray(bone_idx, dtype=np.int64)
    if p.ndim != 2 or p.shape[1] != 3 or j.shape != (len(p),) or b.ndim != 2 or b.shape[1] != 6:
        raise ValueError(f"expected points (n, 3), bone_idx (n,) and bones (k, 6), got {p.shape}, {j.shape}, {b.shape}")
    if len(j) and (j.min() < 0 or j.max() >= len(b)):
        raise ValueError(f"bone_idx must lie in [0, {len(b)}), got [{j.min()}, {j.max()}]")
    head, vec = b[j, :3], b[j, 3:] - b[j, :3]
    sq = np.einsum("ni,ni->n", vec, vec)
    t = np.clip(np.einsum("ni,ni->n", p - head, vec) / np.where(sq > 0, sq, 1.0), 0.0, 1.0) * (sq > 0)
    return head + t[:, None] * vec


def project_to_cylinders(
    points: np.ndarray,
    bone_array: np.ndarray,
    radius: np.ndarray,
    bone_idx: np.ndarray,
    frames: np.ndarray | None = None,
) -> np.ndarray:
    """Project each point onto the lateral surface of its bone's cylinder.

    Parameters
    ----------
    points : (n, 3) float
    bone_array : (k, 6) float, head xyz and tail xyz.
    radius : (k,) float, cylinder radii.
    bone_idx : (n,) int, bone of each point.
    frames : (k, 3, 3) float or None, bone orientations (see :func:`cylinder_axes`).

    Returns
    -------
    (n, 3) float64: ``head + t * (tail - head) + radius * r``, with ``t`` the point's axial
    parameter clamped to [0, 1] and ``r`` the unit radial direction of the point (its offset
    from the axis line). A point on the axis (radial part below 1e-12 of the bone length) uses
    the bone's fixed perpendicular from :func:`cylinder_axes`. A zero-length bone uses
    ``t = 0`` and the frame's Y column as axis (the circle of its radius around the head).
    """
    p = np.asarray(points, dtype=np.float64)
    b = np.asarray(bone_array, dtype=np.float64)
    rad = np.asarray(radius, dtype=np.float64)
    j = np.asarray(bone_idx, dtype=np.int64)
    if p.ndim != 2 or p.shape[1] != 3 or j.shape != (len(p),):
        raise ValueError(f"expected points (n, 3) and bone_idx (n,), got {p.shape} and {j.shape}")
    if b.ndim != 2 or b.shape[1] != 6 or rad.shape != (len(b),):
        raise ValueError(f"expected bones (k, 6) and radius (k,), got {b.shape} and {rad.shape}")
    if len(j) and (j.min() < 0 or j.max() >= len(b)):
        raise ValueError(f"bone_idx must lie in [0, {len(b)}), got [{j.min()}, {j.max()}]")
    axis, perp, zero = cylinder_axes(b, frames)
    head = b[j, :3]  # (n, 3)
    vec = b[j, 3:] - head  # (n, 3)
    length = np.linalg.norm(vec, axis=1)  # (n,)
    length = np.where(zero[j], 0.0, length)
    rel = p - head
    along = np.einsum("ni,ni->n", rel, axis[j])  # (n,) signed distance along the axis
    radial = rel - along[:, None] * axis[j]  # (n, 3)
    rn = np.linalg.norm(radial, axis=1)
    on_axis = rn <= 1e-12 * np.maximum(length, np.abs(along))
    on_axis |= rn == 0
    direction = np.where(on_axis[:, None], perp[j], radial / np.where(on_axis, 1.0, rn)[:, None])
    t = np.clip(along / np.where(length > 0, length, 1.0), 0.0, 1.0) * (length > 0)
    return head + (t * length)[:, None] * axis[j] + rad[j, None] * direction
