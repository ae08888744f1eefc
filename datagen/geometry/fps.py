"""Exact greedy farthest-point sampling and its continuation (pair synthesis, stages 6, 10).

Both run in the compiled kernels (``datagen._pair_kernels``, ``pair_kernels/fps.cpp``): a
kd-tree over the cloud whose nodes keep the largest current distance of their points, so a new
pick only visits the nodes it can bring closer (the bucket idea of QuickFPS), with every distance
computed exactly as the plain loop computes it and ties to the lowest index: the result equals
:func:`fps_reference` (the definition, a numpy loop ~10x slower).

``farthest_point_sampling`` compares squared float32 distances (fpsample's convention, which the
shards have always used); ``fps_continue`` continues from seed points that are not part of the
cloud with float64 Euclidean distances. Its distances to the nearest seed are made exact lazily:
every point starts at an upper bound (its distance to a seed near its tree leaf), and a leaf is
made exact (the seeds within its largest bound are the candidates) only when it holds the
largest value, so the regions the picks never reach skip the search; each pick then updates
only the subtrees it can bring closer.
"""

from __future__ import annotations

import numpy as np

from .. import _pair_kernels

__all__ = ["farthest_point_sampling", "fps_continue", "fps_reference"]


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


def farthest_point_sampling(points: np.ndarray, m: int, start_idx: int) -> np.ndarray:
    """Exact greedy farthest-point sampling starting at ``start_idx``.

    Parameters
    ----------
    points : (n, 3) float (compared in float32: squared float32 distances, as fpsample does)
    m : int, number of samples, 1 <= m <= n
    start_idx : int, index of the first sample (honoured exactly)

    Returns
    -------
    (m,) int64 indices into ``points``: ``out[0] == start_idx`` and each next index is the point
    farthest from those before it (ties: lowest index), as :func:`fps_reference` with float32.
    Hence the cover radius of the samples (max distance of any point to its nearest sample) is
    <= their minimum pairwise separation.
    """
    p = _check_points(points, m)
    n = len(p)
    if not 0 <= start_idx < n:
        raise ValueError(f"start_idx must lie in [0, {n}), got {start_idx}")
    return np.asarray(_pair_kernels.fps(np.ascontiguousarray(p, dtype=np.float32), int(m), int(start_idx)))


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
    s = np.ascontiguousarray(seeds, dtype=np.float64)
    if s.ndim != 2 or s.shape[1] != 3 or len(s) < 1:
        raise ValueError(f"seeds must be (s, 3) with s >= 1, got {s.shape}")
    if not np.all(np.isfinite(s)):
        raise ValueError("seeds contain NaN or inf")
    idx, dist = _pair_kernels.fps_continue(p, s, int(m))
    return np.asarray(idx), np.asarray(dist)
