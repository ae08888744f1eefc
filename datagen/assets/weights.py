"""Skin-weight hygiene shared by every character reader.

Rules (each fix is counted in the returned report; ``strict=True`` turns a fix into a
``SkinError`` instead):

- NaN, inf and negative weights are dropped (set to 0): ``entries_dropped`` (``entries_nonfinite``
  + ``entries_negative``) counts them, ``rows_repaired`` the rows that had one. A repaired row
  that keeps a positive weight is renormalized from what is left (``rows_renormalized``); one
  left empty is filled like a zero row below (``rows_emptied``, also in ``rows_zero_filled``).
  ``strict=True`` refuses any of them, naming the count (a file's ``strict_weights``).
- A positive weight on a joint index outside ``[0, n_joints)`` fails the asset (always).
- Slots naming the same joint twice in one row are merged (weights summed; lossless, not a fix).
- The ``n`` largest influences are kept, ``n = min(MAX_INFLUENCES, m)``; rows that lose a
  positive weight are counted as ``rows_truncated`` (a fix).
- Rows with a positive sum are normalized to sum 1 (Blender and three.js do the same); rows
  whose sum was off by more than ``WEIGHT_SUM_TOLERANCE`` are counted as ``rows_off_1pct``
  (a fix; a repaired row is counted in ``rows_repaired`` instead). Rows off by less
  (quantization, float rounding) are normalized silently.
- Rows summing to zero take the weights of the nearest weighted vertex (``rows_zero_filled``,
  a fix). A skin with no weighted vertex at all fails.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..constants import EPS_WEIGHT, MAX_INFLUENCES, WEIGHT_SUM_TOLERANCE
from ..errors import SkinError


def merge_duplicate_slots(joints: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, int]:
    """Sum the weights of slots that name the same joint within a row.

    joints : (v, m) int64; weights : (v, m) float64 (modified copy returned).
    Returns (weights (v, m) float64 with merged slots zeroed, number of slots merged).
    """
    w = weights.copy()
    m = joints.shape[1]
    merged = 0
    for k in range(1, m):
        for i in range(k):
            # a slot already folded into an earlier one has weight 0 and is skipped
            same = (joints[:, i] == joints[:, k]) & (w[:, k] > 0)  # (v,)
            if not same.any():
                continue
            w[same, i] += w[same, k]
            w[same, k] = 0.0
            merged += int(same.sum())
    return w, merged


def top_n(joints: np.ndarray, weights: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Keep the ``n`` largest weights per row, largest first.

    joints : (v, m) int64; weights : (v, m) float64 -> ((v, n) int64, (v, n) float64).
    """
    order = np.argsort(-weights, axis=1, kind="stable")[:, :n]  # (v, n)
    return np.take_along_axis(joints, order, axis=1), np.take_along_axis(weights, order, axis=1)


def clean_weights(joints: np.ndarray, weights: np.ndarray, vertices: np.ndarray, n_joints: int,
                  strict: bool = False, path: str | None = None) -> tuple[np.ndarray, np.ndarray, dict]:
    """Make raw per-vertex influences a dense, normalized top-n skin.

    Parameters
    ----------
    joints : (v, m) int
      Joint index per influence slot (global joint indices of the character).
    weights : (v, m) float
      Raw weights (already de-quantized).
    vertices : (v, 3) float64
      Rest vertices, used to find the nearest weighted vertex for all-zero rows.
    n_joints : int
      Number of joints; positive weights on indices outside ``[0, n_joints)`` fail.
    strict : bool
      Raise ``SkinError`` on any fix instead of applying it.
    path : str or None
      File named in errors.

    Returns
    -------
    joints : (v, n) int32, weights : (v, n) float64 (rows sum to 1), report : dict of counters
      (``weight_sum_min`` / ``max``: the row sums after dropping bad entries, before normalizing).
    """
    joints = np.asarray(joints)
    weights = np.asarray(weights, dtype=np.float64)
    vertices = np.asarray(vertices, dtype=np.float64)
    if joints.ndim != 2 or joints.shape != weights.shape or len(vertices) != len(joints):
        raise SkinError(path, f"skin arrays disagree: joints {joints.shape}, weights {weights.shape}, "
                              f"vertices {vertices.shape}; expected (v, m), (v, m), (v, 3)")
    v, m = joints.shape
    if v == 0:
        raise SkinError(path, "the skinned mesh has no vertices")
    if m == 0:
        raise SkinError(path, "no skin influences (JOINTS/WEIGHTS) on the skinned mesh")
    nonfinite = ~np.isfinite(weights)  # (v, m)
    negative = np.isfinite(weights) & (weights < 0)  # (v, m)
    dropped = nonfinite | negative
    repaired = dropped.any(axis=1)  # (v,) rows that lose an entry
    n_nonfinite, n_negative, n_repaired = int(nonfinite.sum()), int(negative.sum()), int(repaired.sum())
    if strict and n_repaired:
        r = int(np.flatnonzero(repaired)[0])
        raise SkinError(path, f"strict: {n_nonfinite + n_negative} skin weights are NaN, inf or negative "
                              f"({n_nonfinite} NaN or inf, {n_negative} negative) on {n_repaired} vertices "
                              f"(first at vertex {r}: {weights[r].tolist()}); expected finite weights >= 0")
    weights = np.where(dropped, 0.0, weights)
    joints = joints.astype(np.int64)
    live = weights > 0  # (v, m)
    out_of_range = live & ((joints < 0) | (joints >= n_joints))
    if out_of_range.any():
        r, c = np.argwhere(out_of_range)[0]
        raise SkinError(path, f"vertex {r} has weight on joint index {joints[r, c]}, "
                              f"expected an index in [0, {n_joints})")
    joints = np.where(live, joints, 0)  # dead slots point at joint 0

    weights, merged = merge_duplicate_slots(joints, weights)
    n = min(MAX_INFLUENCES, m)
    total_before = weights.sum(axis=1)  # (v,)
    tj, tw = top_n(joints, weights, n)  # (v, n), (v, n)
    sums = tw.sum(axis=1)  # (v,)
    truncated = int(np.count_nonzero(sums < total_before - EPS_WEIGHT * np.maximum(total_before, 1.0)))

    zero = sums <= EPS_WEIGHT
    positive = ~zero
    off = positive & ~repaired & (np.abs(sums - 1.0) > WEIGHT_SUM_TOLERANCE)  # repaired rows: rows_repaired
    n_zero, n_off = int(zero.sum()), int(off.sum())
    report = {
        "influences": n,
        "influence_slots_in_file": m,
        "slots_merged": merged,
        "rows_truncated": truncated,
        "rows_off_1pct": n_off,
        "rows_zero_filled": n_zero,
        "entries_dropped": n_nonfinite + n_negative,
        "entries_nonfinite": n_nonfinite,
        "entries_negative": n_negative,
        "rows_repaired": n_repaired,
        "rows_renormalized": int((repaired & positive).sum()),
        "rows_emptied": int((repaired & zero).sum()),
        "weight_sum_min": float(sums.min()),
        "weight_sum_max": float(sums.max()),
    }
    if strict and (truncated or n_off or n_zero):
        raise SkinError(path, f"strict: skin needs fixes ({truncated} rows with more than {n} influences, "
                              f"{n_off} rows whose weights sum off 1 by > {WEIGHT_SUM_TOLERANCE:.0%}, "
                              f"{n_zero} rows with no weight)")
    if not positive.any():
        raise SkinError(path, "no vertex carries any skin weight; expected positive weights")

    tw = np.where(positive[:, None], tw / np.where(positive, sums, 1.0)[:, None], 0.0)  # (v, n)
    if n_zero:
        tree = cKDTree(vertices[positive])
        _, near = tree.query(vertices[zero], k=1)  # (z,) index into the weighted vertices
        src = np.flatnonzero(positive)[near]  # (z,)
        tj[zero] = tj[src]
        tw[zero] = tw[src]
    tj = np.where(tw > 0, tj, 0)
    report["unweighted_joints"] = int(n_joints - len(np.unique(tj[tw > 0])))
    return tj.astype(np.int32), tw, report
