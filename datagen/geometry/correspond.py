"""Exact closest points on a triangle mesh and barycentric transfer (pair synthesis, stages 5, 9).

Closest points come from a bounding-volume hierarchy over the triangles (``pair_kernels/
mesh_query.cpp``): exact point-triangle distances (Ericson's Voronoi-region walk), the lowest
face index among exact ties, so the answer does not depend on the traversal. The hierarchy is
built once per mesh connectivity and refitted to each pose (:meth:`MeshQuery.refit`: a
character's posed sources reuse the tree built at its bind pose); its structure (without the
bounds, which a refit recomputes) is a pair of arrays (:meth:`MeshQuery.structure`) from which
another process makes the same tree (``MeshQuery(vertices, faces, structure)``).
``trimesh.proximity.closest_point`` is not used: it is ~10x slower and ties candidates within an absolute 1e-8, which picks a wrong
triangle for ~9 % of the queries on a small-unit mesh such as Xbot as trimesh loads it (1.8 cm
tall).

Barycentric coordinates are computed here (``pair_kernels``, not ``igl.barycentric_coordinates``)
so that degenerate (zero-area) triangles get finite coordinates: the closest point of such a
triangle lies on its longest edge, and the coordinates put it there.
"""

from __future__ import annotations

import numpy as np

from .. import _pair_kernels

__all__ = [
    "MeshQuery",
    "closest_points",
    "barycentric",
    "interpolate",
    "blend_skin",
    "dominant_joint",
]

# Two blended weights closer than this count as a tie (dominant_joint picks the lowest joint).
WEIGHT_TIE_TOLERANCE = 1e-12


def _as_mesh(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"expected vertices (v, 3) and faces (f, 3), got {v.shape} and {f.shape}")
    if len(f) == 0:
        raise ValueError("mesh has no faces to query")
    if f.min() < 0 or f.max() >= len(v):
        raise ValueError(f"face indices must lie in [0, {len(v)}), got [{f.min()}, {f.max()}]")
    return v, f


def barycentric(points: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Barycentric coordinates of points in (or projected onto the plane of) triangles.

    Parameters
    ----------
    points, a, b, c : (q, 3) float64, query points and the corners of their triangles.

    Returns
    -------
    bary : (q, 3) float64, rows sum to 1. For a point on its triangle (a closest point) the
      coordinates are clipped to >= 0 and renormalized, which moves the point by rounding
      error only. Degenerate triangles (area below 1e-14 of the squared longest edge) use the
      projection onto their longest edge (the third coordinate 0); a triangle collapsed to a
      point gives ``(1, 0, 0)``.
    """
    def arr(x):
        return np.ascontiguousarray(x, dtype=np.float64)

    return np.asarray(_pair_kernels.barycentric(arr(points), arr(a), arr(b), arr(c)))


class MeshQuery:
    """Closest-point queries on one triangle mesh; the hierarchy is built once.

    Parameters
    ----------
    vertices : (v, 3) float
    faces : (f, 3) int
    structure : the hierarchy to use (:meth:`structure` of a ``MeshQuery`` of these faces, built
      on any positions), fitted to ``vertices``: the answers are those of that query refitted to
      them (ValueError when it is not a structure over these faces). None: built here.

    One posed source mesh is queried several times (surface samples, anchors): build one
    ``MeshQuery`` and call :meth:`closest` for each query set; for the same faces in another
    pose, :meth:`refit` the vertices instead of building anew.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, structure: dict[str, np.ndarray] | None = None):
        self.vertices, self.faces = _as_mesh(vertices, faces)
        if structure is None:
            self._tree = _pair_kernels.TriangleBVH(self.vertices, self.faces)
        else:
            order, nodes = (np.ascontiguousarray(structure[k], dtype=np.int32) for k in ("order", "nodes"))
            self._tree = _pair_kernels.TriangleBVH(self.vertices, self.faces, order, nodes)

    def structure(self) -> dict[str, np.ndarray]:
        """The hierarchy without its bounds: ``order`` (f,) int32 (slot -> face), ``nodes`` (n, 2)
        int32 (depth-first; per node its right child and 0, or for a leaf its first slot and count)."""
        order, nodes = self._tree.structure()
        return {"order": np.asarray(order), "nodes": np.asarray(nodes)}

    def refit(self, vertices: np.ndarray) -> "MeshQuery":
        """New positions (v, 3) float of the same vertices (a pose): the hierarchy is kept, its
        bounds recomputed. Returns self."""
        v = np.ascontiguousarray(vertices, dtype=np.float64)
        if v.shape != self.vertices.shape:
            raise ValueError(f"refit: vertices {v.shape}, the mesh has {self.vertices.shape}")
        self._tree.refit(v)
        self.vertices = v
        return self

    def closest(self, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Exact closest points of ``queries`` on the mesh.

        Parameters
        ----------
        queries : (q, 3) float

        Returns
        -------
        points : (q, 3) float64, closest points on the mesh.
        face_idx : (q,) int64, the face each closest point lies on (the lowest index on a tie).
        bary : (q, 3) float64, coordinates of ``points`` in that face (>= 0, sum 1).
        dist : (q,) float64, Euclidean distance query -> closest point.
        """
        q = np.ascontiguousarray(queries, dtype=np.float64)
        if q.ndim != 2 or q.shape[1] != 3:
            raise ValueError(f"queries must be (q, 3), got {q.shape}")
        if not np.all(np.isfinite(q)):
            raise ValueError("queries contain NaN or inf")
        face_idx, points, sq, bary = (np.asarray(a) for a in self._tree.closest(q))  # bary as barycentric()
        return points, face_idx, bary, np.sqrt(sq)


def closest_points(
    vertices: np.ndarray, faces: np.ndarray, queries: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One-shot :meth:`MeshQuery.closest` (builds the tree, queries once).

    vertices : (v, 3) float, faces : (f, 3) int, queries : (q, 3) float.
    Returns points (q, 3) float64, face_idx (q,) int64, bary (q, 3) float64, dist (q,) float64.
    """
    return MeshQuery(vertices, faces).closest(queries)


def interpolate(values: np.ndarray, faces: np.ndarray, face_idx: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """Barycentric blend of per-vertex values.

    Parameters
    ----------
    values : (v, ...) float, per-vertex values (positions, colours, dense weights...).
    faces : (f, 3) int
    face_idx : (q,) int, face of each query.
    bary : (q, 3) float, coordinates in that face's vertex order.

    Returns
    -------
    (q, ...) float64: ``sum_c bary[:, c] * values[faces[face_idx, c]]``.
    """
    vals = np.asarray(values, dtype=np.float64)
    corner = np.asarray(faces)[np.asarray(face_idx)]  # (q, 3)
    b = np.asarray(bary, dtype=np.float64)
    extra = (None,) * (vals.ndim - 1)
    out = b[(slice(None), 0) + extra] * vals[corner[:, 0]]
    out += b[(slice(None), 1) + extra] * vals[corner[:, 1]]
    out += b[(slice(None), 2) + extra] * vals[corner[:, 2]]
    return out


def _skin_segments(joint_idx, weights, faces, face_idx, bary, n_joints):
    """Per-query sums of blended weights, one segment per (query, joint) present.

    Returns seg_row (s,) int64, seg_joint (s,) int64, seg_sum (s,) float64, sorted by
    (row, joint); every query row has at least one segment.
    """
    j = np.asarray(joint_idx, dtype=np.int64)
    w = np.asarray(weights, dtype=np.float64)
    if j.shape != w.shape or j.ndim != 2:
        raise ValueError(f"joint_idx and weights must both be (v, n), got {j.shape} and {w.shape}")
    if n_joints < 1 or (j.size and (j.min() < 0 or j.max() >= n_joints)):
        raise ValueError(f"joint indices must lie in [0, n_joints={n_joints}), got [{j.min()}, {j.max()}]")
    corner = np.asarray(faces, dtype=np.int64)[np.asarray(face_idx, dtype=np.int64)]  # (q, 3)
    q, n = len(corner), j.shape[1]
    if q == 0 or n == 0:
        raise ValueError(f"need at least one query and one influence per vertex, got q={q}, n={n}")
    cj = j[corner].reshape(q, 3 * n)  # (q, 3n) joint of each corner influence
    cw = (w[corner] * np.asarray(bary, dtype=np.float64)[:, :, None]).reshape(q, 3 * n)  # (q, 3n)
    keys = np.arange(q, dtype=np.int64)[:, None] * n_joints + cj  # (q, 3n), row-major order
    order = np.argsort(keys, axis=1, kind="stable")
    keys = np.take_along_axis(keys, order, axis=1).ravel()  # globally sorted
    cw = np.take_along_axis(cw, order, axis=1).ravel()
    starts = np.flatnonzero(np.r_[True, keys[1:] != keys[:-1]])  # (s,)
    seg_sum = np.add.reduceat(cw, starts)  # (s,)
    seg_key = keys[starts]
    return seg_key // n_joints, seg_key % n_joints, seg_sum


def blend_skin(
    joint_idx: np.ndarray,
    weights: np.ndarray,
    faces: np.ndarray,
    face_idx: np.ndarray,
    bary: np.ndarray,
    n_joints: int,
    top: int | None = None,
):
    """Barycentric blend of sparse per-vertex skin weights at query points.

    Parameters
    ----------
    joint_idx : (v, n) int, top-n influences per vertex (``Character.skin_joints``).
    weights : (v, n) float, their weights (``Character.skin_weights``).
    faces : (f, 3) int
    face_idx : (q,) int, bary : (q, 3) float, from :meth:`MeshQuery.closest`.
    n_joints : int, k.
    top : int or None
      None: return the dense ``(q, k) float32`` weights (k * q * 4 bytes: 8.8 MB for 32k
      queries and 67 joints; use ``top`` for skeletons with hundreds of joints).
      An int: return the ``top`` largest per query as ``(joints (q, top) int32,
      weights (q, top) float32)``, descending, ties (equal to ~1e-11) by lower joint index,
      padded with joint 0 and weight 0.

    Rows sum to the blend of the vertex rows' sums (1 for normalized skins).
    """
    rows, joints, sums = _skin_segments(joint_idx, weights, faces, face_idx, bary, n_joints)
    q = len(np.asarray(face_idx))
    if top is None:
        dense = np.zeros((q, n_joints), dtype=np.float32)
        dense[rows, joints] = sums
        return dense
    if top < 1:
        raise ValueError(f"top must be >= 1 or None, got {top}")
    # by row, then weight descending; the stable sort keeps (row, joint) order on ties. Rows are
    # spaced 4 apart so weights in [0, 1] (+ rounding) never cross rows.
    order = np.argsort(rows * 4.0 + (2.0 - sums), kind="stable")
    rows, joints, sums = rows[order], joints[order], sums[order]
    first = np.searchsorted(rows, np.arange(q))  # (q,) first segment of each row
    rank = np.arange(len(rows)) - first[rows]  # (s,) rank within its row
    keep = rank < top
    out_j = np.zeros((q, top), dtype=np.int32)
    out_w = np.zeros((q, top), dtype=np.float32)
    out_j[rows[keep], rank[keep]] = joints[keep]
    out_w[rows[keep], rank[keep]] = sums[keep]
    return out_j, out_w


def dominant_joint(
    joint_idx: np.ndarray,
    weights: np.ndarray,
    faces: np.ndarray,
    face_idx: np.ndarray,
    bary: np.ndarray,
    n_joints: int,
) -> np.ndarray:
    """Joint with the largest blended weight at each query.

    Arguments as :func:`blend_skin`. Returns (q,) int32. Sums are exact float64 per
    (query, joint); weights within ``WEIGHT_TIE_TOLERANCE`` of the row maximum tie, and a tie
    goes to the **lowest joint index**.
    """
    j = np.ascontiguousarray(joint_idx, dtype=np.int64)
    w = np.ascontiguousarray(weights, dtype=np.float64)
    if j.shape != w.shape or j.ndim != 2:
        raise ValueError(f"joint_idx and weights must both be (v, n), got {j.shape} and {w.shape}")
    f = np.ascontiguousarray(faces, dtype=np.int64)
    fi = np.ascontiguousarray(face_idx, dtype=np.int64)
    b = np.ascontiguousarray(bary, dtype=np.float64)
    if len(fi) == 0 or j.shape[1] == 0:
        raise ValueError(f"need at least one query and one influence per vertex, got q={len(fi)}, n={j.shape[1]}")
    if n_joints < 1:
        raise ValueError(f"n_joints must be >= 1, got {n_joints}")
    return np.asarray(_pair_kernels.dominant_joint(j, w, f, fi, b, int(n_joints), WEIGHT_TIE_TOLERANCE))


def morton_order(points: np.ndarray, bits: int = 10) -> np.ndarray:
    """Permutation sorting ``points`` (q, 3) along a Z-order (Morton) curve of their bounding box,
    ``bits`` per axis (spatially coherent queries walk a tree faster). Returns (q,) int64. Each
    query's result does not depend on the order."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    cell = ((points - lo) / np.maximum(hi - lo, 1e-300) * (2**bits - 1)).astype(np.uint64)  # (q, 3)
    code = np.zeros(len(points), dtype=np.uint64)
    for b in range(bits):
        for axis in range(3):
            code |= ((cell[:, axis] >> np.uint64(b)) & np.uint64(1)) << np.uint64(3 * b + axis)
    return np.argsort(code, kind="stable")
