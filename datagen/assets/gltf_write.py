"""A minimal, correct GLB (binary glTF 2.0) writer for one skinned mesh.

Layout of the written file: nodes ``0 .. k-1`` are the joints (name, TRS, children) in the
order given, node ``k`` is the mesh node (identity transform, ``mesh 0``, ``skin 0``); the scene
lists the root joints and the mesh node. One skin (``joints = [0 .. k-1]``, inverse bind
matrices, ``skeleton`` = the first root), one mesh with one triangle primitive: ``POSITION``
and ``NORMAL`` (float32 VEC3), ``JOINTS_0`` (uint8 VEC4 when k <= 256, else uint16),
``WEIGHTS_0`` (float32 VEC4) and uint32 indices. Every buffer view starts on a 4-byte boundary,
``POSITION`` carries min/max, the JSON chunk is padded with spaces and the BIN chunk with zeros
to 4 bytes (spec 2.0, section 4.4). Output bytes depend only on the inputs (deterministic).
"""

from __future__ import annotations

import json
import struct

import numpy as np

from .gltf import CHUNK_BIN, CHUNK_JSON, GLB_MAGIC

_ARRAY_BUFFER = 34962
_ELEMENT_ARRAY_BUFFER = 34963
_FLOAT, _UBYTE, _USHORT, _UINT = 5126, 5121, 5123, 5125


def _check(name: str, a: np.ndarray, shape: tuple) -> np.ndarray:
    a = np.asarray(a)
    if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape)):
        raise ValueError(f"{name}: expected shape {shape}, got {a.shape}")
    return a


def encode_skinned_glb(*, vertices: np.ndarray, normals: np.ndarray, faces: np.ndarray,
                       joint_names: list[str], parents: np.ndarray, translations: np.ndarray,
                       rotations: np.ndarray, scales: np.ndarray, inverse_bind: np.ndarray,
                       skin_joints: np.ndarray, skin_weights: np.ndarray, mesh_name: str = "Body",
                       generator: str = "datagen gltf_write") -> bytes:
    """GLB bytes of one skinned mesh.

    vertices, normals : (v, 3) float (written as float32)
    faces : (f, 3) int, indices into vertices (written as uint32)
    joint_names : list[str] (k,); parents : (k,) int, -1 for roots, parents before children
    translations : (k, 3), rotations : (k, 4) w first, scales : (k, 3) float64 local joint TRS
    inverse_bind : (k, 4, 4) float64 (written as float32, column-major)
    skin_joints : (v, 4) int in [0, k); skin_weights : (v, 4) float (written as float32)
    """
    v = _check("vertices", vertices, (None, 3)).astype(np.float32)
    n = len(v)
    nrm = _check("normals", normals, (n, 3)).astype(np.float32)
    f = _check("faces", faces, (None, 3))
    if f.size and (f.min() < 0 or f.max() >= n):
        raise ValueError(f"faces: indices must lie in [0, {n}), got [{f.min()}, {f.max()}]")
    k = len(joint_names)
    par = _check("parents", parents, (k,)).astype(np.int64)
    if np.any((par >= np.arange(k)) | (par < -1)):
        raise ValueError("parents: each parent must precede its joint (or be -1)")
    t = _check("translations", translations, (k, 3)).astype(np.float64)
    q = _check("rotations", rotations, (k, 4)).astype(np.float64)
    s = _check("scales", scales, (k, 3)).astype(np.float64)
    ibm = _check("inverse_bind", inverse_bind, (k, 4, 4)).astype(np.float64)
    sj = _check("skin_joints", skin_joints, (n, 4))
    sw = _check("skin_weights", skin_weights, (n, 4)).astype(np.float32)
    if sj.size and (sj.min() < 0 or sj.max() >= k):
        raise ValueError(f"skin_joints: indices must lie in [0, {k}), got [{sj.min()}, {sj.max()}]")
    sj = sj.astype(np.uint8 if k <= 256 else np.uint16)

    blobs: list[bytes] = []
    views: list[dict] = []
    accessors: list[dict] = []
    offset = 0

    def add(arr: np.ndarray, ctype: int, atype: str, target: int | None, **extra) -> int:
        nonlocal offset
        data = np.ascontiguousarray(arr).tobytes()
        view = {"buffer": 0, "byteOffset": offset, "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        views.append(view)
        pad = (-len(data)) % 4
        blobs.append(data + b"\0" * pad)
        offset += len(data) + pad
        accessors.append({"bufferView": len(views) - 1, "componentType": ctype,
                          "count": int(arr.shape[0]), "type": atype, **extra})
        return len(accessors) - 1

    a_pos = add(v, _FLOAT, "VEC3", _ARRAY_BUFFER, min=[float(x) for x in v.min(axis=0)],
                max=[float(x) for x in v.max(axis=0)])
    a_nrm = add(nrm, _FLOAT, "VEC3", _ARRAY_BUFFER)
    a_jnt = add(sj, _UBYTE if sj.dtype == np.uint8 else _USHORT, "VEC4", _ARRAY_BUFFER)
    a_wgt = add(sw, _FLOAT, "VEC4", _ARRAY_BUFFER)
    a_idx = add(f.astype(np.uint32).reshape(-1), _UINT, "SCALAR", _ELEMENT_ARRAY_BUFFER)
    # glTF matrices are column-major: write each matrix transposed
    a_ibm = add(np.transpose(ibm, (0, 2, 1)).astype(np.float32).reshape(k, 16), _FLOAT, "MAT4", None)

    nodes = []
    for j in range(k):
        node = {"name": joint_names[j]}
        if np.any(t[j] != 0):
            node["translation"] = [float(x) for x in t[j]]
        if np.any(q[j] != np.array([1.0, 0.0, 0.0, 0.0])):
            node["rotation"] = [float(q[j, 1]), float(q[j, 2]), float(q[j, 3]), float(q[j, 0])]  # xyzw
        if np.any(s[j] != 1):
            node["scale"] = [float(x) for x in s[j]]
        children = [int(c) for c in np.flatnonzero(par == j)]
        if children:
            node["children"] = children
        nodes.append(node)
    nodes.append({"name": mesh_name, "mesh": 0, "skin": 0})
    roots = [int(r) for r in np.flatnonzero(par == -1)]

    doc = {
        "asset": {"version": "2.0", "generator": generator},
        "scene": 0,
        "scenes": [{"nodes": roots + [k]}],
        "nodes": nodes,
        "meshes": [{"name": mesh_name, "primitives": [{
            "attributes": {"POSITION": a_pos, "NORMAL": a_nrm, "JOINTS_0": a_jnt, "WEIGHTS_0": a_wgt},
            "indices": a_idx, "mode": 4}]}],
        "skins": [{"joints": list(range(k)), "inverseBindMatrices": a_ibm, "skeleton": roots[0]}],
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [{"byteLength": offset}],
    }
    js = json.dumps(doc, separators=(",", ":"), sort_keys=False).encode("utf-8")
    js += b" " * ((-len(js)) % 4)
    bin_ = b"".join(blobs)
    total = 12 + 8 + len(js) + 8 + len(bin_)
    return (struct.pack("<III", GLB_MAGIC, 2, total) + struct.pack("<II", len(js), CHUNK_JSON) + js
            + struct.pack("<II", len(bin_), CHUNK_BIN) + bin_)
