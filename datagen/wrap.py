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
              offset: float = constants.WRAP_OFFSET, relative: bool = True) -> WrapResult:
    """Alpha-wrap a posed mesh.

    Parameters
    ----------
    vertices : (v, 3) float32 or float64
    faces : (f, 3) integer
    alpha, offset : float
      Fractions of the bounding-box diagonal when ``relative`` (paper: 0.02, 0.001).
    """
    from cgal_wrap import alpha_wrap  # the native extension; imported on use

    t0 = time.perf_counter()
    v, f = alpha_wrap(vertices, faces, alpha=alpha, offset=offset, relative=relative)
    return WrapResult(v, f, time.perf_counter() - t0)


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
