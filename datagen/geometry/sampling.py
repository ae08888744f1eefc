"""Area-uniform surface sampling with face normals (pair synthesis, stage 4).

The face is chosen by inverse-CDF lookup on the **float64** cumulative face areas: in float32
the running sum of ~50k areas loses the small faces' share (their slots round to nothing), so
small triangles are under-sampled. The point inside the face uses the folded unit square
(``u + v > 1 -> 1 - u, 1 - v``), which is uniform on the triangle. The uniforms come from the
caller's generator (``rng.random(n)``, then ``rng.random((n, 2))``); the areas, the inverse-CDF
lookup and the points run in the compiled kernels (``pair_kernels/sampling.cpp``), with the
arithmetic of the numpy formulation (same bytes).
"""

from __future__ import annotations

import numpy as np

from .. import _pair_kernels

__all__ = ["face_areas_normals", "area_cdf", "draw_samples", "sample_surface"]


def face_areas_normals(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Areas and unit normals of triangles.

    Parameters
    ----------
    vertices : (v, 3) float
    faces : (f, 3) int, counter-clockwise seen from outside for outward normals.

    Returns
    -------
    areas : (f,) float64
    normals : (f, 3) float64, unit; ``(0, 0, 0)`` for zero-area faces.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # (f, 3)
    twice = np.linalg.norm(cross, axis=1)  # (f,)
    normals = np.zeros_like(cross)
    ok = twice > 0
    normals[ok] = cross[ok] / twice[ok, None]
    return 0.5 * twice, normals


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals. vertices : (v, 3) float, faces : (f, 3) int ->
    (v, 3) float64; vertices no face references get zero normals."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # (f, 3), |fn| = 2 area
    out = np.zeros_like(v)
    for c in range(3):
        np.add.at(out, f[:, c], fn)
    norm = np.linalg.norm(out, axis=1, keepdims=True)
    return out / np.where(norm > 0, norm, 1.0)


def area_cdf(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What :func:`draw_samples` needs of a mesh, computed once for many draws.

    vertices : (v, 3) float, faces : (f, 3) int. Returns vertices (v, 3) float64 and faces
    (f, 3) int64 (contiguous) and cum (f,) float64, the running sum of the face areas.

    Raises ValueError when the arrays have the wrong shape or a face index is out of range.
    """
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"expected vertices (v, 3) and faces (f, 3), got {v.shape} and {f.shape}")
    return v, f, np.asarray(_pair_kernels.cumulative_areas(v, f))


def draw_samples(mesh: tuple[np.ndarray, np.ndarray, np.ndarray], n: int, rng: np.random.Generator
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``n`` area-uniform samples of ``mesh = area_cdf(vertices, faces)``; see :func:`sample_surface`."""
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    v, f, cum = mesh
    total = cum[-1] if len(cum) else 0.0
    if not total > 0:
        raise ValueError(f"mesh has no area to sample (total area {total}, {len(f)} faces)")
    r = rng.random(n)  # (n,) in [0, 1): times the total area, the inverse-CDF lookup
    uv = rng.random((n, 2))  # (n, 2)
    points, normals, face_idx, bary = _pair_kernels.draw_samples(v, f, cum, r, uv)
    return np.asarray(points), np.asarray(normals), np.asarray(face_idx), np.asarray(bary)


def sample_surface(
    vertices: np.ndarray, faces: np.ndarray, n: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Sample ``n`` points uniformly by area on a triangle mesh.

    Parameters
    ----------
    vertices : (v, 3) float
    faces : (f, 3) int
    n : int, number of samples (>= 0)
    rng : np.random.Generator, the only source of randomness (same state -> same bytes).

    Returns
    -------
    points : (n, 3) float64, ``bary @ corners`` of the chosen face.
    normals : (n, 3) float64, unit face normals (right-hand rule on the face's vertex order).
    face_idx : (n,) int64, chosen face of each point; zero-area faces are never chosen.
    bary : (n, 3) float64, barycentric coordinates in the face's vertex order, >= 0, sum 1.

    Raises
    ------
    ValueError
      When ``n`` is negative, the arrays have the wrong shape, or the mesh has no area.
    """
    return draw_samples(area_cdf(vertices, faces), n, rng)
