"""Exact greedy farthest-point sampling and its continuation (pair synthesis, stages 6, 10).

``farthest_point_sampling`` runs fpsample's bucket FPS (QuickFPS, ``bucket_fps_kdline_sampling``),
which is exact greedy FPS on float32 coordinates, in ~15 ms for 4096 of 32768 points. Its
``start_idx`` is not honoured as documented: the wrapper builds the kd-tree by partitioning the
point array **in place** and then starts from ``points[start_idx]`` of the *reordered* array.
The tree build is deterministic (split on the widest bounding-box axis at the float32 mean,
Hoare-style swaps, recursion to depth ``h``), so :func:`_kdline_slot` replays only the
partitions on the path of the requested point (about 2n element moves) to find the slot it
ends in, and that slot is passed as ``start_idx``. The result's first index is checked; if a
different fpsample build ever reorders differently, an exact numpy loop is used instead (same
result, ~10x slower), so the start is always honoured.

``fps_continue`` continues an FPS from seed points that are not part of the cloud: initial
distances from a cKDTree over the seeds, then each step updates only the points within the
current cover radius of the new point (all others cannot get closer), found with a cKDTree
over the cloud.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["farthest_point_sampling", "fps_continue", "fps_reference"]

KDLINE_HEIGHT = 7  # bucket tree height for fpsample (2**7 leaves), as QuickFPS suggests for ~32k


def _check_points(points: np.ndarray, m: int) -> np.ndarray:
    p = np.asarray(points)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must be (n, 3), got {p.shape}")
    if not 1 <= m <= len(p):
        raise ValueError(f"m must lie in [1, n={len(p)}], got {m}")
    if not np.all(np.isfinite(p)):
        raise ValueError("points contain NaN or inf")
    return p


def fps_reference(points: np.ndarray, m: int, start_idx: int, dtype=np.float64) -> np.ndarray:
    """Plain greedy FPS loop (the definition; O(n m)).

    points : (n, 3) float, m : int, start_idx : int in [0, n), dtype : float32 or float64.
    Returns (m,) int64; ties go to the lowest index (``np.argmax``).
    """
    p = _check_points(points, m).astype(dtype)
    if not 0 <= start_idx < len(p):
        raise ValueError(f"start_idx must lie in [0, {len(p)}), got {start_idx}")
    x, y, z = (np.ascontiguousarray(p[:, c]) for c in range(3))  # (n,) each: faster passes
    out = np.empty(m, dtype=np.int64)
    out[0] = start_idx
    d = np.full(len(p), np.inf, dtype=dtype)  # (n,) squared distance to the chosen set
    t = np.empty_like(d)
    u = np.empty_like(d)
    j = int(start_idx)
    for i in range(m):
        if i:
            j = int(np.argmax(d))
            out[i] = j
        np.subtract(x, x[j], out=t)
        np.multiply(t, t, out=u)
        np.subtract(y, y[j], out=t)
        u += t * t
        np.subtract(z, z[j], out=t)
        u += t * t
        np.minimum(d, u, out=d)
    return out


def _kdline_slot(p32: np.ndarray, target: int, height: int) -> int:
    """Slot of point ``target`` in fpsample's kd-line tree array after ``buildKDtree``.

    p32 : (n, 3) float32 (the array fpsample sees). Replays ``KDTreeBase::divideTree`` /
    ``planeSplit`` / ``qSelectMedian`` on the ranges that contain ``target``.
    """
    order = np.arange(len(p32))  # current arrangement of the range, as original indices
    offset = 0
    for _ in range(height):
        count = len(order)
        if count == 1:
            break
        sub = p32[order]  # (c, 3)
        span = sub.max(axis=0) - sub.min(axis=0)  # float32, as computeBoundingBox
        dim = int(np.argmax(span))  # first widest axis (strict '>' in findSplitDim)
        vals = sub[:, dim]
        # float32 running sum (std::accumulate through a float lambda), float32 division
        split = np.float32(np.cumsum(vals, dtype=np.float32)[-1] / np.float32(count))
        less = vals < split
        lo_bad = np.flatnonzero(~less)  # left-to-right scan stops here
        hi_bad = np.flatnonzero(less)[::-1]  # right-to-left scan stops here
        k = min(len(lo_bad), len(hi_bad))
        n_swap = int(np.count_nonzero(lo_bad[:k] < hi_bad[:k]))  # swaps happen while they cross
        a, b = lo_bad[:n_swap], hi_bad[:n_swap]
        new = order.copy()
        new[a], new[b] = order[b], order[a]
        n_less = int(np.count_nonzero(less))
        lim = 1 if n_less == 0 else (count - 1 if n_less == count else n_less)
        pos = int(np.flatnonzero(new == target)[0])
        if pos < lim:
            order = new[:lim]
        else:
            order = new[lim:]
            offset += lim
    return offset + int(np.flatnonzero(order == target)[0])


def farthest_point_sampling(points: np.ndarray, m: int, start_idx: int) -> np.ndarray:
    """Exact greedy farthest-point sampling starting at ``start_idx``.

    Parameters
    ----------
    points : (n, 3) float (compared in float32, as fpsample does)
    m : int, number of samples, 1 <= m <= n
    start_idx : int, index of the first sample (honoured exactly)

    Returns
    -------
    (m,) int64 indices into ``points``: ``out[0] == start_idx`` and each next index is the point
    farthest from those before it. Hence the cover radius of the samples (max distance of any
    point to its nearest sample) is <= their minimum pairwise separation. Exact ties may be
    broken differently from :func:`fps_reference`.
    """
    p = _check_points(points, m)
    n = len(p)
    if not 0 <= start_idx < n:
        raise ValueError(f"start_idx must lie in [0, {n}), got {start_idx}")
    p32 = np.ascontiguousarray(p, dtype=np.float32)
    if n >= 2**KDLINE_HEIGHT and m > 1:
        import fpsample

        slot = _kdline_slot(p32, int(start_idx), KDLINE_HEIGHT)
        out = np.asarray(fpsample.bucket_fps_kdline_sampling(p32, m, KDLINE_HEIGHT, start_idx=slot))
        if out[0] == start_idx and len(out) == m:
            return out.astype(np.int64)
    return fps_reference(p32, m, int(start_idx), dtype=np.float32)


def fps_continue(points: np.ndarray, seeds: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
    """Continue a farthest-point sampling over ``points`` from fixed ``seeds``.

    Parameters
    ----------
    points : (n, 3) float, the cloud to pick from.
    seeds : (s, 3) float, s >= 1, the already chosen set (need not be points of the cloud).
    m : int, number of new points, 1 <= m <= n.

    Returns
    -------
    idx : (m,) int64, indices into ``points``, distinct; each is the point farthest (float64
      Euclidean) from all seeds and previously chosen points (ties: lowest index).
    dist : (m,) float64, that distance at selection; non-increasing. Once the cloud is
      exhausted (every point at distance 0) the remaining picks have distance 0.
    """
    p = np.ascontiguousarray(_check_points(points, m), dtype=np.float64)
    s = np.asarray(seeds, dtype=np.float64)
    if s.ndim != 2 or s.shape[1] != 3 or len(s) < 1:
        raise ValueError(f"seeds must be (s, 3) with s >= 1, got {s.shape}")
    d, _ = cKDTree(s).query(p)  # (n,) distance to the nearest seed
    d = np.asarray(d, dtype=np.float64)
    tree = cKDTree(p)
    idx = np.empty(m, dtype=np.int64)
    dist = np.empty(m)
    for i in range(m):
        j = int(np.argmax(d))
        r = d[j]
        idx[i], dist[i] = j, max(r, 0.0)
        d[j] = -1.0  # chosen: never again (distances are >= 0)
        if r <= 0.0:
            continue
        # only points closer to p[j] than the cover radius r >= d can get closer; pad the radius
        # so that kd-tree rounding never drops a point, then use the exact numpy distance
        near = np.asarray(tree.query_ball_point(p[j], r * (1.0 + 1e-9) + 1e-300), dtype=np.int64)
        near = near[d[near] > 0.0]
        diff = p[near] - p[j]  # (b, 3)
        dn = np.sqrt(np.einsum("ij,ij->i", diff, diff))
        d[near] = np.minimum(d[near], dn)
    return idx, dist
