"""Canonical frame and normalization shared by a pair's source and target (stage 2).

``canonical_frame`` puts the origin at the hips, the hips-plane normal (forward) on +Z, the
right-to-left up-leg direction on +X and up on +Y; it is the identity when hips or either
up-leg cannot be found (quadrupeds, props) or they are collinear. ``normalization`` then
centres and uniformly scales so that every given point set fits in ``[-extent, extent]^3``.
The stored frame is ``N @ asset``; ``to_asset = similarity_inverse(N)`` maps it back.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from datagen import _pair_kernels
from datagen.constants import EPS_LENGTH, EXTENT
from datagen.joint_names import normalize_joint_name

__all__ = ["find_joint", "canonical_frame", "frame_bounds", "normalization", "similarity_inverse",
           "HIPS_NAMES", "LEFT_UP_LEG_NAMES", "RIGHT_UP_LEG_NAMES"]

HIPS_NAMES = ("hips", "hip", "pelvis")
_LEG_WORDS = ("upleg", "upperleg", "thigh", "legupper", "hip")  # in order of preference


def _sided(side: str, short: str) -> tuple[str, ...]:
    out = []
    for w in _LEG_WORDS:
        out += [side + w, short + w, w + short, w + side]
    return tuple(out)


# normalized names (``datagen.joint_names.normalize_joint_name``): Mixamo LeftUpLeg, CMU LeftUpLeg,
# Poser lThigh, Bandai UpperLeg_L, RobotExpressive UpperLeg.L, MocapBank LeftHip, Maya L_legUpper_JNT
LEFT_UP_LEG_NAMES = _sided("left", "l")
RIGHT_UP_LEG_NAMES = _sided("right", "r")


def find_joint(joint_names: Sequence[str], candidates: Sequence[str]) -> int | None:
    """Index of the first joint matching the earliest candidate (normalized names), else None."""
    norm = [normalize_joint_name(n) for n in joint_names]
    for c in candidates:
        if c in norm:
            return norm.index(c)
    return None


def _resolve(which, joint_names, candidates, k) -> int | None:
    if which is None:
        return find_joint(joint_names, candidates)
    if isinstance(which, (int, np.integer)):
        if not 0 <= which < k:
            raise ValueError(f"joint index must lie in [0, {k}), got {which}")
        return int(which)
    idx = [i for i, n in enumerate(joint_names) if n == which]
    return idx[0] if idx else None


def canonical_frame(
    joint_positions: np.ndarray,
    joint_names: Sequence[str],
    hips: int | str | None = None,
    left_up_leg: int | str | None = None,
    right_up_leg: int | str | None = None,
) -> np.ndarray:
    """Rigid transform from asset coordinates to the hips frame of a pose.

    Parameters
    ----------
    joint_positions : (k, 3) float, joint world positions of the pose (the source pose).
    joint_names : list of k str.
    hips, left_up_leg, right_up_leg : index, exact name, or None to look the joint up by
      normalized name in ``HIPS_NAMES`` / ``LEFT_UP_LEG_NAMES`` / ``RIGHT_UP_LEG_NAMES``.

    Returns
    -------
    (4, 4) float64 rigid ``F``: ``F @ hips = 0``; +X = unit(left - right) (up-legs); +Z = unit
    normal of the plane through the three joints, ``(left - right) x (hips - mid(left, right))``,
    i.e. forward for an upright character; +Y = Z x X (up). Identity when a joint is missing
    or the three are (nearly) collinear.
    """
    pos = np.asarray(joint_positions, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 3 or len(pos) != len(joint_names):
        raise ValueError(f"joint_positions must be ({len(joint_names)}, 3), got {pos.shape}")
    k = len(pos)
    ih = _resolve(hips, joint_names, HIPS_NAMES, k)
    il = _resolve(left_up_leg, joint_names, LEFT_UP_LEG_NAMES, k)
    ir = _resolve(right_up_leg, joint_names, RIGHT_UP_LEG_NAMES, k)
    if ih is None or il is None or ir is None or len({ih, il, ir}) < 3:
        return np.eye(4)
    h, left, right = pos[ih], pos[il], pos[ir]
    x = left - right
    lx = np.linalg.norm(x)
    up = h - 0.5 * (left + right)
    z = np.cross(x, up)
    lz = np.linalg.norm(z)
    if lx <= EPS_LENGTH or lz <= 1e-6 * lx * np.linalg.norm(up) or lz == 0:
        return np.eye(4)
    x, z = x / lx, z / lz
    y = np.cross(z, x)
    rot = np.stack([x, y, z], axis=0)  # (3, 3) rows = canonical axes in asset coordinates
    frame = np.eye(4)
    frame[:3, :3] = rot
    frame[:3, 3] = -rot @ h
    return frame


def frame_bounds(rigid: np.ndarray, point_sets: Sequence[np.ndarray]) -> np.ndarray:
    """Bounding box of the point sets mapped by ``rigid``: rigid (4, 4) float, point_sets list of
    (n_i, 3) float -> (2, 3) float64 [lo, hi] (inf / -inf when they hold no point). Each mapped
    coordinate is summed in a fixed order (``pair_kernels``), so the box is the same everywhere."""
    r = np.ascontiguousarray(rigid, dtype=np.float64)
    if r.shape != (4, 4):
        raise ValueError(f"rigid must be (4, 4), got {r.shape}")
    box = np.array([[np.inf] * 3, [-np.inf] * 3])
    for p in point_sets:
        b = _pair_kernels.transformed_bounds(r, np.ascontiguousarray(p, dtype=np.float64).reshape(-1, 3))
        box = np.array([np.minimum(box[0], b[0]), np.maximum(box[1], b[1])])
    return box


def normalization(rigid: np.ndarray, point_sets: Sequence[np.ndarray], extent: float = EXTENT,
                  bounds: np.ndarray | None = None) -> np.ndarray:
    """Similarity ``N = S @ rigid`` fitting all point sets in ``[-extent, extent]^3``.

    Parameters
    ----------
    rigid : (4, 4) float, e.g. :func:`canonical_frame` of the source pose.
    point_sets : list of (n_i, 3) float (source and target vertices), at least one point.
    extent : float > 0.
    bounds : (2, 3) float or None, :func:`frame_bounds` of more point sets under the same
      ``rigid`` (computed once for the sets that several pairs share).

    Returns
    -------
    (4, 4) float64: ``N = [[s I, -s c], [0, 1]] @ rigid`` with ``c`` the bounding-box centre of
    the union of the rotated sets and ``s = extent / (largest half side)``; the longest side of
    the union's box spans exactly ``[-extent, extent]``.
    """
    r = np.asarray(rigid, dtype=np.float64)
    if not extent > 0:
        raise ValueError(f"extent must be > 0, got {extent}")
    lo, hi = frame_bounds(r, point_sets)
    if bounds is not None:
        lo, hi = np.minimum(lo, bounds[0]), np.maximum(hi, bounds[1])
    if not np.all(np.isfinite(lo)) or not np.all(np.isfinite(hi)):
        raise ValueError("point_sets hold no (finite) points to normalize")
    half = float(np.max(hi - lo)) / 2.0
    if half <= EPS_LENGTH * max(1.0, float(np.max(np.abs(hi)))):
        raise ValueError(f"points span a box of half size {half}: too small to normalize")
    s = extent / half
    c = 0.5 * (lo + hi)
    scale = np.eye(4)
    scale[:3, :3] *= s
    scale[:3, 3] = -s * c
    return scale @ r


def similarity_inverse(n: np.ndarray) -> np.ndarray:
    """Inverse of a similarity ``[[s R, t], [0, 1]]`` (4, 4) -> (4, 4), without a general solve."""
    m = np.asarray(n, dtype=np.float64)
    lin = m[:3, :3]
    s2 = float(np.mean(np.sum(lin * lin, axis=0)))  # s^2 from the column norms
    if not s2 > 0:
        raise ValueError("matrix has no scale to invert")
    out = np.eye(4)
    out[:3, :3] = lin.T / s2
    out[:3, 3] = -out[:3, :3] @ m[:3, 3]
    return out
