"""The paper's metrics (after 3DShape2VecSet's ``eval.py``), between a predicted mesh and the
ground truth of one pair (``truth.py``), all in the pair's normalized frame:

- **CD**: mean over ground-truth surface points of the Euclidean distance to the nearest
  predicted point, plus the mean over predicted points of the distance to the nearest ground-truth
  point (unsquared, the two means added). Predicted points: ``constants.EVAL_PRED_SAMPLES``
  area samples of the predicted mesh, seeded, taken on its outer surface when the ground truth
  is (``surface_mode = "outer"``: a mesh of overlapping parts is compared by what can be seen;
  a mesh extracted from a field loses nothing).
- **F-score** at ``tau`` (strict ``<``) from the same two distance sets: precision = predicted
  points within ``tau`` of the ground truth, recall = ground-truth points within ``tau`` of the
  prediction (3DShape2VecSet names them the other way round; F is symmetric).
- **IoU** on ``eval_volume``: ``|GT inside AND pred inside| / |GT inside OR pred inside|``, the
  prediction's inside by the ground truth's rule (winding number > 0.5).
- **SDF-RMSE** on ``eval_volume``: RMS of the predicted mesh's signed distance (``truth.
  signed_distance``) minus ``eval_sdf``.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .. import constants
from ..geometry.correspond import morton_order
from . import truth


def nearest_distance(points: np.ndarray, queries: np.ndarray) -> np.ndarray:
    """Euclidean distance of each query to its nearest point. points : (p, 3) float, queries :
    (q, 3) float -> (q,) float64. A sliding-midpoint KD-tree queried in Morton order: half the
    time of scipy's default tree on 50k surface samples, the same distances."""
    q = np.asarray(queries, dtype=np.float64)
    order = morton_order(q)
    d = np.empty(len(q))
    tree = cKDTree(np.asarray(points, dtype=np.float64), balanced_tree=False, compact_nodes=False)
    d[order] = tree.query(q[order])[0]
    return d


def chamfer_f_score(gt_points: np.ndarray, pred_points: np.ndarray, tau: float = constants.EVAL_TAU) -> dict:
    """CD, F-score, precision and recall of two point sets (see the module docstring).

    gt_points : (s, 3) float, pred_points : (p, 3) float, both non-empty; tau : float > 0.
    Returns {cd, f_score, precision, recall} (python floats).
    """
    gt = np.asarray(gt_points, dtype=np.float64)
    pred = np.asarray(pred_points, dtype=np.float64)
    if len(gt) == 0 or len(pred) == 0:
        raise ValueError(f"chamfer of empty point sets ({len(gt)} ground-truth, {len(pred)} predicted points)")
    d_gt = nearest_distance(pred, gt)  # (s,) ground truth -> prediction
    d_pred = nearest_distance(gt, pred)  # (p,) prediction -> ground truth
    precision, recall = float(np.mean(d_pred < tau)), float(np.mean(d_gt < tau))
    f = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    return {"cd": float(d_gt.mean() + d_pred.mean()), "f_score": f, "precision": precision, "recall": recall}


def iou(gt_inside: np.ndarray, pred_inside: np.ndarray) -> float:
    """Volumetric IoU of two inside flags over the same points. gt_inside, pred_inside : (u,) bool.
    1.0 when both are empty (nothing to disagree on)."""
    a, b = np.asarray(gt_inside, dtype=bool), np.asarray(pred_inside, dtype=bool)
    union = int(np.count_nonzero(a | b))
    return float(np.count_nonzero(a & b)) / union if union else 1.0


def sdf_rmse(gt_sdf: np.ndarray, pred_sdf: np.ndarray) -> float:
    """Root mean square of ``pred_sdf - gt_sdf``. gt_sdf, pred_sdf : (u,) float."""
    d = np.asarray(pred_sdf, dtype=np.float64) - np.asarray(gt_sdf, dtype=np.float64)
    return float(np.sqrt(np.mean(d * d)))


def score_mesh(vertices: np.ndarray, faces: np.ndarray, gt: dict, rng: np.random.Generator,
               tau: float = constants.EVAL_TAU, n_samples: int = constants.EVAL_PRED_SAMPLES,
               surface_mode: str = "outer") -> dict:
    """Every metric of a predicted mesh against one pair's ground truth.

    vertices : (v, 3) float, faces : (f, 3) int: the prediction, in the pair's normalized frame.
    gt : the pair's ground-truth arrays (``eval_surface`` (s, 6); ``eval_volume`` (u, 3),
      ``eval_sdf`` (u,), ``eval_inside`` (u,)); a set that is absent leaves its metrics NaN.
    rng : draws the predicted surface samples; surface_mode : the ground truth's.
    Returns {cd, f_score, precision, recall, iou, sdf_rmse} (python floats). Raises ValueError
    on a mesh without (outer) area.
    """
    out = dict.fromkeys(("cd", "f_score", "precision", "recall", "iou", "sdf_rmse"), float("nan"))
    vol = gt.get("eval_volume")
    if "eval_surface" in gt:
        pred_pts, _, w_vol = truth.surface_samples(vertices, faces, n_samples, rng, surface_mode, vol,
                                                   constants.EVAL_PRED_OVERSAMPLE)
        out.update(chamfer_f_score(np.asarray(gt["eval_surface"])[:, :3], pred_pts, tau))
    else:
        w_vol = None
    if vol is not None:
        pred_sdf = truth.signed_distance(vertices, faces, vol, winding=w_vol)  # (u,)
        out["iou"] = iou(gt["eval_inside"], pred_sdf < 0)
        out["sdf_rmse"] = sdf_rmse(gt["eval_sdf"], pred_sdf)
    return out
