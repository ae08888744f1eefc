"""manifold3d at one door: a triangle mesh as a ``manifold3d.Manifold``, or None when rejected.

manifold3d up to 3.x returns a Manifold whose ``status()`` names the problem; 4.x raises
``ManifoldError`` from the constructor instead. Callers see one behaviour on every version.
"""

from __future__ import annotations

import numpy as np


def to_manifold(vertices: np.ndarray, faces: np.ndarray):
    """The mesh as a ``manifold3d.Manifold``, or None when manifold3d rejects it.

    vertices : (v, 3) float (stored as float32, manifold3d's precision); faces : (f, 3) int.
    Returns None when the mesh is not a closed, oriented 2-manifold (any manifold3d status
    other than NoError, or its ``ManifoldError``) or is empty.
    """
    import manifold3d

    mesh = manifold3d.Mesh(vert_properties=np.ascontiguousarray(vertices, dtype=np.float32),
                           tri_verts=np.ascontiguousarray(faces, dtype=np.uint32))
    try:
        man = manifold3d.Manifold(mesh)
    except getattr(manifold3d, "ManifoldError", ()):  # manifold3d >= 4
        return None
    if man.status() != manifold3d.Error.NoError or man.is_empty():
        return None
    return man
