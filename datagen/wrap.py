"""The alpha-wrap stage: a thin call into ``cgal_wrap`` with the pipeline's defaults."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from . import constants


@dataclass(slots=True, eq=False)
class WrapResult:
    """vertices (k, 3) float64, faces (l, 3) int32, seconds spent in CGAL."""

    vertices: np.ndarray
    faces: np.ndarray
    seconds: float


def wrap_mesh(vertices: np.ndarray, faces: np.ndarray, alpha: float = constants.WRAP_ALPHA,
              offset: float = constants.WRAP_OFFSET, relative: bool = True,
              hierarchy: dict | None = None) -> WrapResult:
    """Alpha-wrap a posed mesh.

    Parameters
    ----------
    vertices : (v, 3) float32 or float64
    faces : (f, 3) integer
    alpha, offset : float
      Fractions of the bounding-box diagonal when ``relative`` (paper: 0.02, 0.001).
    hierarchy : the structure of a triangle hierarchy of ``faces`` (``MeshQuery.structure()``),
      which the wrap's oracle refits instead of building its own (the same wrap), or None.
    """
    from cgal_wrap import alpha_wrap  # the native extension; imported on use

    t0 = time.perf_counter()
    v, f = alpha_wrap(vertices, faces, alpha=alpha, offset=offset, relative=relative, hierarchy=hierarchy)
    return WrapResult(v, f, time.perf_counter() - t0)


def simplified_input(vertices: np.ndarray, faces: np.ndarray, skin_joints: np.ndarray, skin_weights: np.ndarray,
                     offset: float = constants.WRAP_OFFSET, error: float = constants.WRAP_SIMPLIFY_ERROR,
                     weight_change: float = constants.WRAP_SIMPLIFY_WEIGHT) -> tuple[np.ndarray, np.ndarray]:
    """The wrap's input for a dense skinned mesh, found once at its bind pose
    (``pair_kernels/simplify.cpp``): half-edge collapses, each kept vertex within ``error``
    offsets of the planes of the faces it absorbed, only where the one-ring is skinned alike
    (weights within ``weight_change``, L1), borders and non-manifold edges kept; vertices at one
    position with one skin (UV seams) are welded first. Measured on Xbot subdivided to 786k faces
    (bench/pair.py): 87k faces, within 0.17 offsets of the posed mesh in the bench's poses.

    Parameters
    ----------
    vertices : (v, 3) float, the bind pose; faces : (f, 3) int
    skin_joints : (v, k) int, skin_weights : (v, k) float
    offset : the wrap's offset, a fraction of the bounding-box diagonal

    Returns
    -------
    kept : (k,) int64, the vertices kept, increasing: ``posed[kept]`` is the simplified mesh in any
      pose (no new skinning); faces : (f', 3) int64 into ``kept``.
    """
    from . import _pair_kernels

    v = np.ascontiguousarray(vertices, dtype=np.float64)
    j = np.ascontiguousarray(skin_joints, dtype=np.int32)
    w = np.ascontiguousarray(skin_weights, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    diag = float(np.linalg.norm(v.max(axis=0) - v.min(axis=0))) if len(v) else 0.0
    # vertices at one position with one skin (UV seams) welded to the first of them, so that seams
    # are no borders: they move as one in every pose
    order = np.argsort(j, axis=1, kind="stable")  # each row's influences by joint
    key = np.concatenate([v, np.take_along_axis(j, order, 1), np.take_along_axis(w, order, 1)], axis=1)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    f = first[inverse.ravel()][f]  # (f, 3) on the representatives
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0])]
    kept, f = _pair_kernels.simplify_bounded(v, np.ascontiguousarray(f), j, w, error * offset * diag, weight_change)
    return np.asarray(kept), np.asarray(f)


def capsule_figure() -> tuple[np.ndarray, np.ndarray]:
    """The embedded test mesh: a triangle soup of overlapping capsules (a stick figure).

    Returns vertices (v, 3) float64 and faces (f, 3) int64; parts intersect and are not merged,
    the kind of input alpha wrapping is for.
    """
    import trimesh

    parts = []
    for (a, b, r) in [((0, 0, 0), (0, 1.0, 0), 0.15),     # torso
                      ((0, 0.9, 0), (0.6, 0.7, 0), 0.06),  # arms
                      ((0, 0.9, 0), (-0.6, 0.7, 0), 0.06),
                      ((0.05, 0, 0), (0.15, -0.9, 0), 0.08),  # legs
                      ((-0.05, 0, 0), (-0.15, -0.9, 0), 0.08)]:
        a, b = np.array(a, float), np.array(b, float)
        c = trimesh.creation.capsule(height=np.linalg.norm(b - a), radius=r, count=[16, 16])
        # trimesh capsules run along +Z centred on the origin: rotate onto a -> b
        T = trimesh.geometry.align_vectors([0, 0, 1], (b - a) / np.linalg.norm(b - a))
        T[:3, 3] = (a + b) / 2
        c.apply_transform(T)
        parts.append(c)
    offsets = np.cumsum([0] + [len(p.vertices) for p in parts[:-1]])
    v = np.concatenate([p.vertices for p in parts])
    f = np.concatenate([p.faces + o for p, o in zip(parts, offsets)])
    return v, f


def cmd_wrap(args) -> int:
    import trimesh

    from .errors import AssetFormatError

    try:
        mesh = trimesh.load(args.mesh, force="mesh", process=False)
    except Exception as e:  # trimesh raises many types for unreadable files
        raise AssetFormatError(args.mesh, f"cannot read mesh ({type(e).__name__}: {e})") from e
    if len(mesh.faces) == 0:
        raise AssetFormatError(args.mesh, "mesh has no faces")
    relative = not args.absolute
    alpha = args.alpha if args.alpha is not None else (constants.WRAP_ALPHA if relative else None)
    offset = args.offset if args.offset is not None else (constants.WRAP_OFFSET if relative else None)
    if alpha is None or offset is None:
        from .errors import ConfigError
        raise ConfigError("--absolute needs both --alpha and --offset (in mesh units)")
    try:
        res = wrap_mesh(mesh.vertices, mesh.faces, alpha, offset, relative)
    except ValueError as e:
        raise AssetFormatError(args.mesh, str(e)) from e
    trimesh.Trimesh(res.vertices, res.faces, process=False).export(args.out)
    print(f"{args.mesh}: {len(mesh.faces)} faces in, {len(res.faces)} faces out, "
          f"{res.seconds:.3f} s -> {args.out}")
    return 0
