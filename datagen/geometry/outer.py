"""The outer surface of a mesh made of overlapping closed parts (the one outer test of the project).

Real characters are many closed parts that overlap: joint shells inside the body, eyes, teeth and
inner mouths inside the head. Surface strictly inside another part is *hidden*: no alpha wrap
keeps it, a signed distance field cannot represent it (it has no zero crossing) and a mesh
extracted from a field has none. A surface point ``p`` with unit normal ``n`` is on the **outer
surface** when the generalized winding number (Jacobson et al. 2013) just outside it,
``w(p + eps * n)``, is at most 0.5: the probe is not inside any part. The winding number is
robust on open, overlapping and self-intersecting meshes; libigl's ``fast_winding_number``
(Barill et al. 2018) evaluates it, ``exact=True`` sums the solid angles of every triangle.

The winding number is a sum over the mesh's parts. On a **closed** part (every edge shared by
two faces that traverse it in opposite directions, once coincident vertices are welded: UV
seams split vertices, not surfaces) it is an integer off the surface, the signed number of
crossings of any ray (:class:`ClosedParts`); :class:`OuterTest` counts those exactly with
``pair_kernels/crossing.cpp`` (a grid of the triangles' projections along one axis, ~10x faster
than the fast winding number) and evaluates only the open parts, if any, with libigl's
hierarchy. Xbot is 95 closed parts, the procedural characters one.

Used by the training targets (hidden faces decided once per character at the bind pose, then
the samples the pose hides dropped: :func:`sample_outer`), the audit (outer surface per pose,
:class:`OuterTest`) and the evaluation ground truth (outer samples per pose).
"""

from __future__ import annotations

import numpy as np

from .. import _pair_kernels, constants


def winding_number(vertices: np.ndarray, faces: np.ndarray, queries: np.ndarray, exact: bool = False
                   ) -> np.ndarray:
    """Generalized winding number of a triangle mesh at query points.

    Parameters
    ----------
    vertices : (v, 3) float
    faces : (f, 3) int
    queries : (q, 3) float
    exact : bool, sum every triangle's solid angle (``igl.winding_number``, O(q f)) instead of
        the hierarchical approximation (``igl.fast_winding_number``).

    Returns
    -------
    (q,) float64: 1 inside a closed outward-oriented part, 0 outside, the sum over parts where
    parts overlap, about 0.5 on an open sheet's surface.
    """
    import igl

    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    q = np.ascontiguousarray(queries, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != 3:
        raise ValueError(f"queries must be (q, 3), got {q.shape}")
    if len(q) == 0 or len(f) == 0:
        return np.zeros(len(q))
    fn = igl.winding_number if exact else igl.fast_winding_number
    return np.asarray(fn(v, f, q), dtype=np.float64)


def winding_number_decided(vertices: np.ndarray, faces: np.ndarray, queries: np.ndarray,
                           margin: float = constants.WINDING_EXACT_MARGIN) -> np.ndarray:
    """Winding numbers on the exact side of 0.5: :meth:`OuterTest.winding` (exact integers from
    the closed parts' crossing counts, libigl's fast approximation of the open faces' share at its
    default accuracy),
    recomputed exactly over every face where the value lies within ``margin`` of 0.5.

    The fast share errs by ~5e-3 just off a character's surface (measured on Xbot), so every
    ``w > 0.5`` decision equals the exact one; an ambiguous query (near an open boundary, on an
    open sheet's back) costs one exact sum over all faces.

    vertices : (v, 3) float, faces : (f, 3) int, queries : (q, 3) float -> (q,) float64.
    """
    q = np.ascontiguousarray(queries, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != 3:
        raise ValueError(f"queries must be (q, 3), got {q.shape}")
    if len(q) == 0 or len(faces) == 0:
        return np.zeros(len(q))
    w = OuterTest(vertices, faces, accuracy=2.0).winding(q)  # libigl's default accuracy: error << margin
    near = np.flatnonzero(np.abs(w - 0.5) < margin)
    if len(near):
        w[near] = winding_number(vertices, faces, q[near], exact=True)
    return w


def _diagonal(vertices: np.ndarray) -> float:
    """Bounding-box diagonal of vertices (v, 3) float."""
    lo, hi = _pair_kernels.transformed_bounds(np.eye(4), np.ascontiguousarray(vertices, dtype=np.float64))
    return float(np.linalg.norm(hi - lo))


def probe_eps(vertices: np.ndarray) -> float:
    """Default probe offset: ``constants.OUTER_PROBE_EPS`` of the bounding-box diagonal.
    vertices : (v, 3) float."""
    return constants.OUTER_PROBE_EPS * _diagonal(vertices)


def contact_eps(vertices: np.ndarray) -> float:
    """Probe offset where parts touch: ``constants.OUTER_CONTACT_EPS`` of the bounding-box
    diagonal (surface within ``probe_eps`` of another part, not inside it, stays outer; the
    bind-pose decision, :func:`bind_hidden_faces`). vertices : (v, 3) float."""
    return constants.OUTER_CONTACT_EPS * _diagonal(vertices)


def outer_mask(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray, normals: np.ndarray,
               eps: float | None = None, exact: bool = False) -> np.ndarray:
    """Which surface points lie on the outer surface, by libigl's winding number of the whole mesh
    (the reference that :class:`OuterTest` is checked against).

    Parameters
    ----------
    vertices : (v, 3) float, faces : (f, 3) int: the mesh the points lie on.
    points : (n, 3) float, points on the mesh; normals : (n, 3) float, their unit normals.
    eps : probe offset in mesh units (default ``probe_eps(vertices)``).
    exact : see ``winding_number``.

    Returns
    -------
    (n,) bool: True where ``winding_number(points + eps * normals) <= 0.5``.
    """
    eps = probe_eps(vertices) if eps is None else float(eps)
    probes = np.asarray(points, dtype=np.float64) + eps * np.asarray(normals, dtype=np.float64)  # (n, 3)
    return winding_number(vertices, faces, probes, exact) <= 0.5


def hidden_faces(vertices: np.ndarray, faces: np.ndarray, eps: float | None = None, exact: bool = False,
                 parts: "ClosedParts | None" = None) -> np.ndarray:
    """Faces whose centroid is on hidden surface (the outer test at each face's centroid, probing
    along the face normal). Degenerate faces (no normal) count as outer.

    vertices : (v, 3) float, faces : (f, 3) int; eps : see ``outer_mask``; exact : libigl's
    exact winding number, else :class:`OuterTest` (``parts``: the mesh's :class:`ClosedParts`,
    found there when None). Returns (f,) bool, True for hidden faces.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    tri = v[f]  # (f, 3, 3)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # (f, 3), length = 2 area
    length = np.linalg.norm(n, axis=1)
    ok = length > constants.EPS_LENGTH
    n[ok] /= length[ok, None]
    hidden = np.zeros(len(f), dtype=bool)
    centroids = tri[ok].mean(axis=1)
    if exact:
        hidden[ok] = ~outer_mask(v, f, centroids, n[ok], eps, exact=True)
    else:
        hidden[ok] = ~OuterTest(v, f, eps, parts=parts)(centroids, n[ok])
    return hidden


def bind_hidden_faces(vertices: np.ndarray, faces: np.ndarray, parts: "ClosedParts | None" = None) -> np.ndarray:
    """Faces of a character at its bind pose inside other parts: :func:`hidden_faces` probing at
    :func:`contact_eps`, so surface that only touches another part stays outer (the training
    targets' decision, ``pair.Skinner.hidden_faces``; ``datagen inspect`` reports its area).
    vertices : (v, 3) float, faces : (f, 3) int; parts : their :class:`ClosedParts` (found here
    when None) -> (f,) bool."""
    return hidden_faces(vertices, faces, contact_eps(vertices), parts=parts)


def hidden_area_fraction(vertices: np.ndarray, faces: np.ndarray, hidden: np.ndarray) -> float:
    """Fraction of the surface area on hidden faces. vertices (v, 3), faces (f, 3), hidden (f,) bool."""
    tri = np.asarray(vertices, dtype=np.float64)[np.asarray(faces, dtype=np.int64)]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)  # (f,)
    total = float(area.sum())
    return float(area[np.asarray(hidden, dtype=bool)].sum()) / total if total > 0 else 0.0


class ClosedParts:
    """The closed parts of a mesh, found once for its connectivity (a character's bind pose).

    Vertices at exactly the same position are welded (``rep``: each vertex's representative, the
    first of its position); a connected set of faces (sharing welded edges) is **closed** when
    each of its edges is traversed once in each direction by exactly two of its faces, and
    **open** otherwise (borders, non-manifold or inconsistently oriented edges).

    vertices : (v, 3) float, faces : (f, 3) int.

    Attributes: ``rep`` (v,) int64; ``closed`` (c,) int64 indices of the faces in closed parts,
    ``closed_faces`` (c, 3) int64 those faces on the representatives, ``part`` (c,) int64 the
    closed part of each; ``open`` (o,) int64 the other faces. :meth:`arrays` and
    :meth:`from_arrays` carry them through a cache entry.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

        v = np.asarray(vertices, dtype=np.float64)
        f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        _, first, inverse = np.unique(v, axis=0, return_index=True, return_inverse=True)
        rep = first[inverse.ravel()].astype(np.int64)  # (v,)
        wf = rep[f]  # (f, 3) welded faces
        m = len(f)
        if m == 0:
            self._set(f, rep, np.zeros(0, np.int64), np.zeros(0, np.int64))
            return
        a, b = wf.ravel(), wf[:, [1, 2, 0]].ravel()  # (3f,) directed edges a -> b, face = i // 3
        face = np.repeat(np.arange(m), 3)
        key = np.minimum(a, b) * len(v) + np.maximum(a, b)  # undirected edge id
        order = np.argsort(key, kind="stable")
        key, fwd, face = key[order], (a < b)[order], face[order]
        start = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])  # (e,) first use of each edge
        uses = np.diff(np.r_[start, len(key)])  # (e,)
        forward = np.add.reduceat(fwd.astype(np.int64), start)
        good = (uses == 2) & (forward == 1) & (key[start] // len(v) != key[start] % len(v))
        bad_faces = face[~np.repeat(good, uses)]  # faces on a border, non-manifold or flipped edge
        # faces sharing an edge are connected (one edge of each pair of consecutive uses)
        same = np.flatnonzero(key[1:] == key[:-1])
        graph = coo_matrix((np.ones(len(same)), (face[same], face[same + 1])), shape=(m, m))
        _, comp = connected_components(graph, directed=False)
        closed_comp = np.ones(comp.max() + 1, dtype=bool)
        closed_comp[comp[bad_faces]] = False
        closed = np.flatnonzero(closed_comp[comp]).astype(np.int64)
        self._set(f, rep, closed, comp[closed].astype(np.int64))

    def _set(self, faces: np.ndarray, rep: np.ndarray, closed: np.ndarray, part: np.ndarray) -> None:
        """The attributes from faces (f, 3) int64, rep (v,), closed (c,) and part (c,) int64."""
        self.n_vertices = len(rep)
        self.rep, self.closed, self.part = rep, closed, part
        self._dup = np.flatnonzero(rep != np.arange(len(rep)))  # welded-away vertices
        is_closed = np.zeros(len(faces), dtype=bool)
        is_closed[closed] = True
        self.open = np.flatnonzero(~is_closed)
        self.closed_faces = np.ascontiguousarray(rep[faces[closed]])

    def arrays(self) -> dict[str, np.ndarray]:
        """What the parts are made from: ``rep`` (v,), ``closed`` (c,), ``part`` (c,) int64."""
        return {"rep": self.rep, "closed": self.closed, "part": self.part}

    @classmethod
    def from_arrays(cls, faces: np.ndarray, arrays: dict[str, np.ndarray]) -> "ClosedParts":
        """The parts of the mesh with ``faces`` (f, 3) int whose :meth:`arrays` these are (a cache
        entry): the same attributes as ``ClosedParts(vertices, faces)``."""
        parts = cls.__new__(cls)
        parts._set(np.asarray(faces, dtype=np.int64).reshape(-1, 3), arrays["rep"], arrays["closed"], arrays["part"])
        return parts

    def split(self, vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The closed and open faces for ``vertices`` (v, 3) in a pose: a closed part whose welded
        vertices no longer coincide (skinned apart) is open in that pose. Returns closed faces
        (c', 3) int64 on the representatives and the open face indices (o',) int64."""
        v = np.asarray(vertices)
        if len(v) != self.n_vertices:
            raise ValueError(f"vertices: {len(v)} rows, the mesh has {self.n_vertices}")
        apart = self._dup[np.any(v[self._dup] != v[self.rep[self._dup]], axis=1)]
        if not len(apart):
            return self.closed_faces, self.open
        broken = np.unique(self.part[np.isin(self.closed_faces, self.rep[apart]).any(axis=1)])
        keep = ~np.isin(self.part, broken)
        return self.closed_faces[keep], np.sort(np.r_[self.open, self.closed[~keep]])


class OuterTest:
    """The outer test (as :func:`outer_mask`) against one mesh, built once for many query sets:
    exact crossing counts on its closed parts (``pair_kernels.CrossingGrid``) plus, for the open
    faces if any, libigl's ``FastWindingNumberBVH`` (order 2) at Barnes-Hut ``accuracy``
    (default ``constants.OUTER_FAST_ACCURACY``; libigl's ``fast_winding_number`` uses 2).

    vertices : (v, 3) float, faces : (f, 3) int; eps : probe offset in mesh units (default
    ``probe_eps(vertices)``); parts : the mesh's :class:`ClosedParts` (found here when None; a
    character passes the ones of its bind pose); grid : a ``pair_kernels.CrossingGrid`` to rebuild
    for this mesh, reusing its buffers (a character's, pose after pose; None: a new one); queries :
    about how many queries will follow, if known (a dense mesh then gets a coarser grid).
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, eps: float | None = None,
                 accuracy: float = constants.OUTER_FAST_ACCURACY, parts: ClosedParts | None = None,
                 grid: "_pair_kernels.CrossingGrid | None" = None, queries: int = 0):
        v = np.ascontiguousarray(vertices, dtype=np.float64)
        self.eps = probe_eps(v) if eps is None else float(eps)
        self.accuracy = float(accuracy)
        closed, open_ = (parts or ClosedParts(v, faces)).split(v)
        if grid is None:
            grid = _pair_kernels.CrossingGrid(np.zeros((0, 3)), np.zeros((0, 3), np.int64))
        grid.build(v, closed, queries)
        self._grid = grid
        self._bvh = None
        if len(open_):
            import igl

            self._bvh = igl.FastWindingNumberBVH()
            self._bvh.init(v, np.ascontiguousarray(np.asarray(faces)[open_], dtype=np.int64), 2)

    def winding(self, queries: np.ndarray) -> np.ndarray:
        """queries : (q, 3) float -> (q,) float64 winding numbers (integers on closed parts)."""
        q = np.ascontiguousarray(queries, dtype=np.float64)
        w = np.asarray(self._grid.winding(q), dtype=np.float64)
        if self._bvh is not None and len(q):
            w += np.asarray(self._bvh.winding_number(q, self.accuracy))
        return w

    def __call__(self, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        """points, normals : (n, 3) float (points on the mesh, unit normals) -> (n,) bool, True
        where ``w(points + eps * normals) <= 0.5``."""
        probes = np.asarray(points, dtype=np.float64) + self.eps * np.asarray(normals, dtype=np.float64)  # (n, 3)
        return self.winding(probes) <= 0.5


def sample_outer(vertices: np.ndarray, faces: np.ndarray, n: int, rng: np.random.Generator,
                 sample_faces: np.ndarray | None = None, eps: float | None = None,
                 accuracy: float = constants.OUTER_FAST_ACCURACY, parts: ClosedParts | None = None,
                 grid: "_pair_kernels.CrossingGrid | None" = None) -> tuple[np.ndarray, np.ndarray]:
    """``n`` area-uniform samples on the outer surface of the mesh (rejection sampling).

    Samples are drawn area-uniformly on ``sample_faces`` (``sampling.draw_samples``) in rounds
    and kept, in draw order, where :class:`OuterTest` of the whole mesh says outer: the first
    ``n`` kept are area-uniform on the outer part of ``sample_faces``. A round draws what is
    still missing divided by the fraction kept so far (0.9 before the first round, at least
    1/16), plus 5 %.

    Parameters
    ----------
    vertices : (v, 3) float, faces : (f, 3) int: the whole mesh (what hides).
    n : int >= 0; rng : np.random.Generator, the only randomness.
    sample_faces : (s, 3) int, the faces to draw on (default ``faces``), e.g. those not hidden
      at the bind pose.
    eps, accuracy, parts, grid : see :class:`OuterTest`.

    Returns
    -------
    points, normals : (n, 3) float64, unit face normals.

    Raises
    ------
    ValueError when ``SAMPLE_OUTER_MAX_ROUNDS`` rounds keep fewer than ``n`` samples (nothing of
    ``sample_faces`` is outer).
    """
    from .sampling import area_cdf, draw_samples

    def round_size(kept: int, drawn: int) -> int:  # what is missing over the fraction kept so far
        frac = kept / drawn if drawn else 0.9
        return int(np.ceil((n - kept) / max(frac, 1 / 16) * 1.05))

    sample_faces = faces if sample_faces is None else sample_faces
    test = OuterTest(vertices, faces, eps, accuracy, parts, grid, queries=round_size(0, 0))
    mesh = area_cdf(vertices, sample_faces)
    pts, nrm = [np.zeros((0, 3))], [np.zeros((0, 3))]
    drawn = kept = 0
    for _ in range(constants.SAMPLE_OUTER_MAX_ROUNDS):
        if kept >= n:
            break
        m = round_size(kept, drawn)
        p, q, _, _ = draw_samples(mesh, m, rng)  # (m, 3) each
        ok = test(p, q)
        pts.append(p[ok])
        nrm.append(q[ok])
        drawn, kept = drawn + m, kept + int(ok.sum())
    if kept < n:
        raise ValueError(f"sample_outer: {kept} of {drawn} samples on outer surface after "
                         f"{constants.SAMPLE_OUTER_MAX_ROUNDS} rounds, {n} wanted: the sampled faces are hidden")
    return np.concatenate(pts)[:n], np.concatenate(nrm)[:n]
