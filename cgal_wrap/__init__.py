"""Alpha wrapping of triangle soups with CGAL's 3D Alpha Wrapping (CGAL >= 6).

``alpha_wrap(vertices, faces, alpha=0.02, offset=0.001, relative=True)`` returns a closed,
2-manifold, outward-oriented triangle mesh that encloses the input. ``CGAL_VERSION`` is the CGAL
version the extension was compiled against (wraps differ slightly between versions).
"""

from __future__ import annotations

import numpy as np

from ._cgal_wrap import CGAL_VERSION, _alpha_wrap

__all__ = ["CGAL_VERSION", "alpha_wrap", "oracle_agreement"]

_FLOATS = (np.float32, np.float64)
_INTS = (np.int32, np.int64, np.uint32, np.uint64)


def alpha_wrap(vertices, faces, alpha: float = 0.02, offset: float = 0.001,
               relative: bool = True, oracle: str = "bvh", hierarchy: dict | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
    """Alpha-wrap a triangle soup.

    Parameters
    ----------
    vertices : (n, 3) float32 or float64
      Input positions. Soups, non-manifold and self-intersecting input are all valid.
    faces : (m, 3) any integer dtype
      Triangles as indices into ``vertices``.
    alpha : float
      Size of the carving ball: features thinner than about ``alpha`` are closed over.
    offset : float
      Distance of the wrap from the input.
    relative : bool
      If True, ``alpha`` and ``offset`` are fractions of the input's bounding-box diagonal
      (MeshLab's convention; the paper uses 0.02 and 0.001). If False they are absolute.
    oracle : "bvh", "aabb" or "checked"
      What answers the wrap's queries about the input. "bvh": the project's triangle hierarchy,
      pruned by conservative floating-point tests, with CGAL's exact predicates deciding every
      triangle left, so the same intersection answers as CGAL's own oracle at a fraction of its
      cost. "aabb": CGAL's Triangle_soup_oracle (its AABB tree), the reference. "checked":
      aabb's answers, each query also put to bvh (see ``oracle_agreement``).
    hierarchy : None, or {"order": (m,) int32, "nodes": (k, 2) int32}
      The structure of a triangle hierarchy built on these faces in any pose (what
      ``datagen.geometry.correspond.MeshQuery.structure()`` gives): the bvh oracle fits it to
      ``vertices`` in linear time instead of building its own. The wrap is the same either way.

    Returns
    -------
    vertices : (k, 3) float64
    faces : (l, 3) int32
      A closed, 2-manifold, outward-oriented surface that encloses the input.

    Raises
    ------
    ValueError
      On wrong shapes or dtypes, NaN/inf coordinates, face indices out of range, empty input,
      ``alpha``/``offset`` <= 0, or a ``hierarchy`` that is no structure of these faces.
    """
    v = np.asarray(vertices)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"vertices must have shape (n, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"faces must have shape (m, 3), got {f.shape}")
    if v.dtype not in _FLOATS:
        if not (np.issubdtype(v.dtype, np.floating) or np.issubdtype(v.dtype, np.integer)):
            raise ValueError(f"vertices must be a float array, got dtype {v.dtype}")
        v = v.astype(np.float64)
    if f.dtype not in _INTS:
        if f.dtype == np.bool_ or not np.issubdtype(f.dtype, np.integer):
            raise ValueError(f"faces must be an integer array, got dtype {f.dtype}")
        f = f.astype(np.int64)
    if len(v) == 0 or len(f) == 0:
        raise ValueError(f"empty input: {len(v)} vertices, {len(f)} faces "
                         "(expected at least one triangle)")
    alpha, offset = float(alpha), float(offset)
    if not alpha > 0 or not np.isfinite(alpha):
        raise ValueError(f"alpha must be a finite value > 0, got {alpha}")
    if not offset > 0 or not np.isfinite(offset):
        raise ValueError(f"offset must be a finite value > 0, got {offset}")
    # Only a non-contiguous view is copied; matching dtypes pass through without a copy.
    order = nodes = None
    if hierarchy is not None:
        order = np.ascontiguousarray(hierarchy["order"], dtype=np.int32)
        nodes = np.ascontiguousarray(hierarchy["nodes"], dtype=np.int32).reshape(-1, 2)
    wv, wf, _ = _alpha_wrap(np.ascontiguousarray(v), np.ascontiguousarray(f), alpha, offset,
                            bool(relative), oracle, order, nodes)
    return wv, wf


def oracle_agreement(vertices, faces, alpha: float = 0.02, offset: float = 0.001,
                     relative: bool = True) -> dict:
    """Wrap with CGAL's own oracle, putting each of its queries to the "bvh" oracle too.

    Returns the counts of cell and ball intersection queries and of those the two answered
    differently (``cells``, ``cells_differ``, ``balls``, ``balls_differ``: the differing counts
    are 0 when bvh's pruning is sound), the number of closest-point queries (``closest``) and
    the largest difference of their distances (``closest_gap``: rounding, as exact ties may
    pick different points), and whether the input's bounding boxes differ (``bbox_differ``).
    """
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    return _alpha_wrap(v, f, float(alpha), float(offset), bool(relative), "checked")[2]
