"""Helpers the character readers (``gltf.py``, ``fbx.py``) share: reading an asset's bytes
under the size limit, the joint above a scene node, binds for joints without an inverse bind,
and how far a file's scene-graph rest is from its bind pose.

``loader.py`` dispatches to the readers and the readers import this module, so no reader
imports the dispatcher.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np

from ..constants import MAX_ASSET_BYTES
from ..errors import AssetFormatError


def read_asset(path: str | os.PathLike) -> tuple[bytes, str]:
    """Bytes and sha256 hex digest of an asset file, refusing files over ``MAX_ASSET_BYTES``."""
    p = Path(path)
    size = p.stat().st_size  # FileNotFoundError propagates (the CLI reports it)
    if size > MAX_ASSET_BYTES:
        raise AssetFormatError(path, f"file is {size} bytes, more than the {MAX_ASSET_BYTES} allowed")
    data = p.read_bytes()
    return data, hashlib.sha256(data).hexdigest()


def joint_at_or_above(node: int, node_parent, jindex: dict) -> tuple[int, int]:
    """The nearest joint node at or above ``node`` in the node tree (-1 when there is none) and
    the number of non-joint nodes passed on the way. node_parent : (n,) int, -1 for roots;
    jindex : joint node -> joint index."""
    a, hops = int(node), 0
    while a >= 0 and a not in jindex:
        a, hops = int(node_parent[a]), hops + 1
    return a, hops


def fill_unbound_binds(parents: np.ndarray, rest_global: np.ndarray, bind_global: np.ndarray,
                       bound: np.ndarray) -> np.ndarray:
    """Give joints without an inverse bind a bind transform that follows their parent rigidly.

    parents : (k,) int32 topologically ordered; rest_global : (k, 4, 4) float64 scene-graph rest
    world transforms; bind_global : (k, 4, 4) float64 (rows of unbound joints ignored);
    bound : (k,) bool. An unbound joint keeps its scene-graph offset from its parent:
    ``bind[j] = bind[p] @ inv(rest[p]) @ rest[j]``; an unbound root keeps ``rest[j]``.
    Returns (k, 4, 4) float64.
    """
    out = bind_global.copy()
    for j in range(len(parents)):
        if bound[j]:
            continue
        p = parents[j]
        out[j] = rest_global[j] if p < 0 else out[p] @ np.linalg.solve(rest_global[p], rest_global[j])
    return out


def bind_vs_rest(rest_global: np.ndarray, inverse_bind: np.ndarray, vertices: np.ndarray) -> float:
    """How far the scene-graph rest is from the bind pose, unitless.

    rest_global, inverse_bind : (k, 4, 4) float64; vertices : (v, 3) float64.
    It is the largest entry of ``|rest_global[j] @ inverse_bind[j] - I|`` over all joints (the
    skin matrix at scene-graph rest; identity when rest == bind), with the translation column
    divided by the mesh's bbox diagonal. 0 means the file's rest is its bind pose.
    """
    if len(rest_global) == 0:
        return 0.0
    skin = rest_global @ inverse_bind - np.eye(4)  # (k, 4, 4)
    diag = float(np.linalg.norm(np.ptp(vertices, axis=0))) if len(vertices) else 1.0
    lin = np.abs(skin[:, :3, :3]).max()
    trans = np.abs(skin[:, :3, 3]).max() / max(diag, 1e-300)
    return float(max(lin, trans))
