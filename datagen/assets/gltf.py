"""glTF 2.0 / GLB character reader: stdlib ``json`` + numpy accessor decoding.

Bind-pose convention (what ``Character`` stores). glTF skins vertex ``raw`` with joint world
transforms ``G_j`` as ``sum_j w_j G_j @ IBM_j @ raw`` (the skinned mesh node's own transform is
ignored). Per skin ``s`` we pick ``K_s = G_rest(j0) @ IBM_s[j0]``, ``j0`` the skin's topmost joint
(or, when the skin shares joints with a skin read before it, the topmost shared joint with its
already fixed bind, ``K_s = bind_global[j0] @ IBM_s[j0]``, so both skins sit in one frame), then

    vertices = K_s @ raw,   bind_global[j] = K_s @ inv(IBM_s[j]),   inverse_bind = inv(bind_global).

So ``G_j @ inverse_bind[j] @ vertices == G_j @ IBM_j @ raw`` exactly and the bind pose returns
``vertices``. A joint shared by two skins with different binds keeps the first (counted:
``skin_bind_conflicts``).

Joints are the union of the skins' joint nodes (nothing else); ``parents`` is the nearest
ancestor node that is a joint, in depth-first scene order. ``rest_*`` are the node's own TRS
(``matrix`` nodes decomposed), ``base[j]`` the scene-graph world transform of the joint node's
parent node at rest. When non-joint nodes sit between a joint and its parent joint (bitmoji's
eye and jaw bases; counted as ``joints_below_nonjoint_nodes``), exact scene-graph FK is
``G[j] = G[p] @ inv(G_rest[p]) @ base[j] @ TRS[j]`` (``= base[j] @ TRS[j]`` for roots).

Meshes that are not skinned but sit below a joint node (RobotExpressive) are appended after
the skinned ones, bound with weight 1 to that joint and placed where the joint's bind puts them:
``vertices = bind_global[J] @ inv(G_rest[J]) @ G_rest(node) @ raw``.

Untrusted input: buffers resolve only to data URIs, the GLB BIN chunk or files inside the
asset's folder; every accessor's offset, stride and count is checked against its buffer view and
buffer before anything is allocated.

Compressed geometry (``gltf_codecs.py``): an ``EXT_meshopt_compression`` bufferView is decoded
(once) where its bytes are read, so every accessor, sparse or animation sampler reads it as a
plain view (its fallback buffer is never read); a ``KHR_draco_mesh_compression`` primitive is
decoded with DracoPy, its accessors checked against the decoded counts; ``KHR_mesh_quantization``
POSITION (byte / short, normalized or not) is dequantized by the node transform or the inverse
bind matrices, as the file's own transforms do.
"""

from __future__ import annotations

import base64
import json
import os
import struct
import urllib.parse
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ..errors import AssetFormatError, SkinError, UnsafeAssetError, UnsupportedAssetError
from ..geometry.transforms import matrix_to_trs, trs_to_matrix
from . import gltf_codecs
from .character import Character
from .readers import bind_vs_rest, fill_unbound_binds, joint_at_or_above, read_asset
from .skeleton_maps import detect_convention
from .weights import clean_weights

# Extensions that leave geometry decoding unchanged (or that we decode: mesh quantization, Draco
# and meshopt compression, ``gltf_codecs.py``).
SUPPORTED_REQUIRED = ("KHR_mesh_quantization", "KHR_draco_mesh_compression", "EXT_meshopt_compression",
                      "KHR_texture_transform", "KHR_texture_basisu",
                      "KHR_lights_punctual", "EXT_texture_webp", "EXT_texture_avif",
                      "VRM")  # VRM 0.x: humanoid map, meta, materials (``vrm.py`` reads the map)
# VRMC_*: VRM 1.0 (VRMC_vrm, VRMC_vrm_animation, spring bones, MToon, node constraints): none
# changes how meshes, skins or animations decode
SUPPORTED_REQUIRED_PREFIXES = ("KHR_materials_", "VRMC_")
# An accessor with no bufferView (zeros, maybe sparse) may describe at most this many bytes
# (it costs nothing in the file, so its count is checked against this instead).
MAX_IMPLICIT_ACCESSOR_BYTES = 256 << 20

GLB_MAGIC = 0x46546C67  # b"glTF"
CHUNK_JSON, CHUNK_BIN = 0x4E4F534A, 0x004E4942
_COMPONENT = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_NORM = {5120: 127.0, 5121: 255.0, 5122: 32767.0, 5123: 65535.0}
_NCOMP = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}
_MODES = {0: "points", 1: "lines", 2: "line_loop", 3: "line_strip", 4: "triangles", 5: "triangle_strip", 6: "triangle_fan"}


# --- container --------------------------------------------------------------------------------
def parse_container(data: bytes, path: str) -> tuple[dict, bytes | None]:
    """Split a .glb/.gltf file into (JSON document, GLB BIN chunk or None)."""
    if data[:4] == b"glTF":
        if len(data) < 20:
            raise AssetFormatError(path, f"truncated GLB: {len(data)} bytes, a header needs 20")
        magic, version, length = struct.unpack_from("<III", data, 0)
        if version != 2:
            raise UnsupportedAssetError(path, f"GLB version {version}; expected 2")
        if length > len(data):
            raise AssetFormatError(path, f"truncated GLB: header says {length} bytes, file has {len(data)}")
        off, doc, binchunk = 12, None, None
        while off + 8 <= length:
            clen, ctype = struct.unpack_from("<II", data, off)
            if off + 8 + clen > length:
                raise AssetFormatError(path, f"truncated GLB: chunk at byte {off} claims {clen} bytes, "
                                             f"only {length - off - 8} remain")
            chunk = data[off + 8: off + 8 + clen]
            if doc is None:
                if ctype != CHUNK_JSON:
                    raise AssetFormatError(path, f"first GLB chunk is type {ctype:#x}; expected JSON")
                doc = _json(chunk, path)
            elif ctype == CHUNK_BIN and binchunk is None:
                binchunk = chunk
            off += 8 + clen
        if doc is None:
            raise AssetFormatError(path, "GLB has no JSON chunk")
        return doc, binchunk
    return _json(data, path), None


def _json(raw: bytes, path: str) -> dict:
    try:
        doc = json.loads(raw.decode("utf-8-sig"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise AssetFormatError(path, f"not a glTF file: JSON does not parse ({e})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("asset"), dict):
        raise AssetFormatError(path, "not a glTF file: no 'asset' object in the JSON")
    version = str(doc["asset"].get("version", ""))
    if not version.startswith("2"):
        raise UnsupportedAssetError(path, f"glTF version {version!r}; expected 2.x")
    return doc


def check_extensions(doc: dict, path: str) -> None:
    """Refuse files whose ``extensionsRequired`` names something that changes decoding."""
    req = doc.get("extensionsRequired", []) or []
    bad = [e for e in req if e not in SUPPORTED_REQUIRED and not str(e).startswith(SUPPORTED_REQUIRED_PREFIXES)]
    if bad:
        raise UnsupportedAssetError(path, f"required glTF extension(s) not supported: {', '.join(map(str, bad))}")


def _get(doc: dict, key: str, i, path: str, what: str) -> dict:
    items = doc.get(key, [])
    if not isinstance(i, int) or isinstance(i, bool) or not 0 <= i < len(items) or not isinstance(items[i], dict):
        raise AssetFormatError(path, f"{what} refers to {key}[{i!r}], but the file has {len(items)} {key}")
    return items[i]


# --- buffers and accessors -----------------------------------------------------------------------
class _Buffers:
    """Lazily resolved buffer bytes: GLB BIN chunk, data URIs, or files inside the asset folder."""

    def __init__(self, doc: dict, binchunk: bytes | None, path: str):
        self.doc, self.bin, self.path = doc, binchunk, path
        self.folder = Path(path).resolve().parent
        self.cache: dict[int, bytes] = {}
        self.views: dict[int, memoryview] = {}  # decoded EXT_meshopt_compression bufferViews

    def __getitem__(self, i: int) -> bytes:
        if i not in self.cache:
            self.cache[i] = self._load(i)
        return self.cache[i]

    def _load(self, i: int) -> bytes:
        buf = _get(self.doc, "buffers", i, self.path, "a bufferView")
        length = buf.get("byteLength")
        if not isinstance(length, int) or length < 0:
            raise AssetFormatError(self.path, f"buffers[{i}].byteLength is {length!r}; expected an integer >= 0")
        uri = buf.get("uri")
        if uri is None:
            if self.bin is None:
                raise AssetFormatError(self.path, f"buffers[{i}] has no uri and the file has no GLB BIN chunk")
            data = self.bin
        elif not isinstance(uri, str):
            raise AssetFormatError(self.path, f"buffers[{i}].uri is {uri!r}; expected a string")
        elif uri.startswith("data:"):
            head, sep, payload = uri.partition(",")
            if not sep or not head.endswith(";base64"):
                raise UnsupportedAssetError(self.path, f"buffers[{i}] data URI is not base64 ({head[:40]!r})")
            try:
                data = base64.b64decode(payload, validate=False)
            except (ValueError, TypeError) as e:
                raise AssetFormatError(self.path, f"buffers[{i}] data URI does not decode: {e}") from None
        else:
            data = self._external(i, uri)
        if len(data) < length:
            raise AssetFormatError(self.path, f"buffers[{i}] has {len(data)} bytes, byteLength says {length}")
        return data

    def _external(self, i: int, uri: str) -> bytes:
        rel = urllib.parse.unquote(uri)
        parts = rel.replace("\\", "/").split("/")
        if (urllib.parse.urlsplit(uri).scheme or rel.startswith(("/", "\\")) or os.path.isabs(rel)
                or ".." in parts or (len(rel) > 1 and rel[1] == ":")):
            raise UnsafeAssetError(self.path, f"buffers[{i}].uri {uri!r} points outside the asset's folder; "
                                              "expected a relative path inside it or a data URI")
        target = (self.folder / rel).resolve()
        if self.folder not in target.parents:
            raise UnsafeAssetError(self.path, f"buffers[{i}].uri {uri!r} resolves outside the asset's folder")
        if not target.is_file():
            raise AssetFormatError(self.path, f"buffers[{i}].uri {uri!r}: no such file next to the asset")
        return target.read_bytes()


def _view_bytes(doc: dict, bufs: _Buffers, vi, path: str, what: str) -> tuple[bytes, int, int, int | None]:
    """(buffer bytes, view start offset, view length, byteStride or None), all checked."""
    view = _get(doc, "bufferViews", vi, path, what)
    meshopt = (view.get("extensions") or {}).get("EXT_meshopt_compression")
    if meshopt is None:
        data = bufs[view.get("buffer")]
        off, length = view.get("byteOffset", 0), view.get("byteLength")
    else:  # the view's own buffer is a fallback (placeholder): never read
        data = _meshopt_view(doc, bufs, vi, view, meshopt, path, what)
        off, length = 0, len(data)
    stride = view.get("byteStride")
    if not isinstance(off, int) or not isinstance(length, int) or off < 0 or length < 0 or off + length > len(data):
        raise AssetFormatError(path, f"bufferViews[{vi}] spans bytes [{off!r}, +{length!r}) of a "
                                     f"{len(data)}-byte buffer; expected it inside the buffer")
    if stride is not None and (not isinstance(stride, int) or not 4 <= stride <= 252):
        raise AssetFormatError(path, f"bufferViews[{vi}].byteStride is {stride!r}; expected 4..252")
    return data, off, length, stride


def _meshopt_view(doc: dict, bufs: _Buffers, vi, view: dict, ext, path: str, what: str) -> memoryview:
    """The plain bytes (``count * byteStride``, read-only) of an ``EXT_meshopt_compression``
    bufferView, decoded once per file. Checked first: the compressed range lies inside its buffer, the view's
    byteLength is count * byteStride and a view byteStride equals the extension's (spec); the
    decoder checks the rest before it allocates (``gltf_codecs.check_meshopt``)."""
    if vi in bufs.views:
        return bufs.views[vi]
    where = f"{what}: bufferViews[{vi}].extensions.EXT_meshopt_compression"
    if not isinstance(ext, dict):
        raise AssetFormatError(path, f"{where} is a {type(ext).__name__}; expected an object")
    src = bufs[ext.get("buffer")]
    off, length = ext.get("byteOffset", 0), ext.get("byteLength")
    if not isinstance(off, int) or not isinstance(length, int) or off < 0 or length < 0 or off + length > len(src):
        raise AssetFormatError(path, f"{where} spans bytes [{off!r}, +{length!r}) of a {len(src)}-byte buffer; "
                                     "expected it inside the buffer")
    count, stride = ext.get("count"), ext.get("byteStride")
    if isinstance(count, int) and isinstance(stride, int) and view.get("byteLength") != count * stride:
        raise AssetFormatError(path, f"{where}: count {count} x byteStride {stride} = {count * stride} bytes, but "
                                     f"bufferViews[{vi}].byteLength is {view.get('byteLength')!r}; expected them equal")
    if view.get("byteStride") is not None and view.get("byteStride") != stride:
        raise AssetFormatError(path, f"{where}: byteStride is {stride!r}, bufferViews[{vi}].byteStride "
                                     f"{view.get('byteStride')!r}; expected them equal")
    try:
        data = gltf_codecs.decode_meshopt(memoryview(src)[off:off + length], count, stride, ext.get("mode"),
                                          ext.get("filter", "NONE"))
    except gltf_codecs.CodecError as e:
        raise AssetFormatError(path, f"{where} does not decode: {e}") from None
    bufs.views[vi] = data
    return data


def _strided(data: bytes, start: int, count: int, ncomp: int, dtype, stride: int | None,
             avail: int, path: str, what: str) -> np.ndarray:
    """(count, ncomp) copy of elements at ``start`` + i * stride, checked against ``avail`` bytes."""
    item = np.dtype(dtype).itemsize
    elem = item * ncomp
    stride = elem if stride is None else stride
    if stride < elem:
        raise AssetFormatError(path, f"{what}: byteStride {stride} is smaller than its element ({elem} bytes)")
    need = 0 if count == 0 else (count - 1) * stride + elem
    if need > avail:
        raise AssetFormatError(path, f"{what}: {count} elements of {elem} bytes at stride {stride} need {need} "
                                     f"bytes, but its bufferView has {avail}")
    if count == 0:
        return np.zeros((0, ncomp), dtype=dtype)
    if stride == elem:
        return np.frombuffer(data, dtype=dtype, count=count * ncomp, offset=start).reshape(count, ncomp)
    arr = np.ndarray((count, ncomp), dtype=dtype, buffer=data, offset=start, strides=(stride, item))
    return arr.copy()


def read_accessor(doc: dict, bufs: _Buffers, ai, path: str, what: str, normalize: bool = True) -> np.ndarray:
    """Decode accessor ``ai`` -> (count, ncomp) array (float64 when float or normalized, else its int type).

    MAT4 comes back as (count, 16) in glTF column-major order. Sparse substitution applied.
    """
    acc = _get(doc, "accessors", ai, path, what)
    what = f"accessors[{ai}] ({what})"
    ctype, atype, count = acc.get("componentType"), acc.get("type"), acc.get("count")
    if ctype not in _COMPONENT or atype not in _NCOMP:
        raise AssetFormatError(path, f"{what} has componentType {ctype!r} / type {atype!r}; expected one of "
                                     f"{sorted(_COMPONENT)} / {sorted(_NCOMP)}")
    if not isinstance(count, int) or count < 0:
        raise AssetFormatError(path, f"{what}.count is {count!r}; expected an integer >= 0")
    dtype, ncomp = _COMPONENT[ctype], _NCOMP[atype]
    elem = np.dtype(dtype).itemsize * ncomp
    aoff = acc.get("byteOffset", 0)
    if not isinstance(aoff, int) or aoff < 0:
        raise AssetFormatError(path, f"{what}.byteOffset is {aoff!r}; expected an integer >= 0")
    if "bufferView" in acc:
        data, voff, vlen, stride = _view_bytes(doc, bufs, acc["bufferView"], path, what)
        if aoff > vlen:
            raise AssetFormatError(path, f"{what}.byteOffset {aoff} is past its bufferView's {vlen} bytes")
        out = _strided(data, voff + aoff, count, ncomp, dtype, stride, vlen - aoff, path, what)
    else:
        if count * elem > MAX_IMPLICIT_ACCESSOR_BYTES:
            raise AssetFormatError(path, f"{what} has no bufferView but count {count} ({count * elem} bytes); "
                                         f"at most {MAX_IMPLICIT_ACCESSOR_BYTES} bytes allowed")
        out = np.zeros((count, ncomp), dtype=dtype)
    sparse = acc.get("sparse")
    if sparse is not None:
        out = _apply_sparse(doc, bufs, sparse, out, path, what)
    if acc.get("normalized") and normalize and ctype in _NORM:
        return np.maximum(out.astype(np.float64) / _NORM[ctype], -1.0)
    if ctype == 5126:
        return out.astype(np.float64)
    return out


def _apply_sparse(doc, bufs, sparse: dict, out: np.ndarray, path: str, what: str) -> np.ndarray:
    n = sparse.get("count")
    if not isinstance(n, int) or not 0 <= n <= len(out):
        raise AssetFormatError(path, f"{what}.sparse.count is {n!r}; expected 0..{len(out)}")
    ind, val = sparse.get("indices", {}), sparse.get("values", {})
    ict = ind.get("componentType")
    if ict not in (5121, 5123, 5125):
        raise AssetFormatError(path, f"{what}.sparse.indices.componentType is {ict!r}; expected 5121, 5123 or 5125")
    d, o, ln, _ = _view_bytes(doc, bufs, ind.get("bufferView"), path, what + ".sparse.indices")
    io = ind.get("byteOffset", 0)
    if not isinstance(io, int) or not 0 <= io <= ln:
        raise AssetFormatError(path, f"{what}.sparse.indices.byteOffset {io!r} is outside its bufferView")
    idx = _strided(d, o + io, n, 1, _COMPONENT[ict], None, ln - io, path, what + ".sparse.indices")[:, 0]
    d, o, ln, _ = _view_bytes(doc, bufs, val.get("bufferView"), path, what + ".sparse.values")
    vo = val.get("byteOffset", 0)
    if not isinstance(vo, int) or not 0 <= vo <= ln:
        raise AssetFormatError(path, f"{what}.sparse.values.byteOffset {vo!r} is outside its bufferView")
    vals = _strided(d, o + vo, n, out.shape[1], out.dtype, None, ln - vo, path, what + ".sparse.values")
    if n and int(idx.max()) >= len(out):
        raise AssetFormatError(path, f"{what}.sparse index {int(idx.max())} >= count {len(out)}")
    out = out.copy()
    out[idx.astype(np.int64)] = vals
    return out


# --- scene graph ------------------------------------------------------------------------------------
def node_local(node: dict, i: int, path: str) -> np.ndarray:
    """Local 4x4 of node ``i`` from ``matrix`` (column-major) or T/R/S -> (4, 4) float64."""
    try:
        if "matrix" in node:
            m = np.asarray(node["matrix"], dtype=np.float64)
            if m.shape != (16,):
                raise ValueError(f"matrix has {m.size} numbers, expected 16")
            m = m.reshape(4, 4).T
        else:
            t = np.asarray(node.get("translation", [0, 0, 0]), dtype=np.float64)
            x, y, z, w = np.asarray(node.get("rotation", [0, 0, 0, 1]), dtype=np.float64)
            s = np.asarray(node.get("scale", [1, 1, 1]), dtype=np.float64)
            q = np.array([w, x, y, z])
            nq = np.linalg.norm(q)
            if t.shape != (3,) or s.shape != (3,) or not nq > 0:
                raise ValueError("translation/scale need 3 numbers, rotation a nonzero quaternion")
            m = trs_to_matrix(t, q / nq, s)
    except (TypeError, ValueError) as e:
        raise AssetFormatError(path, f"nodes[{i}] transform is invalid: {e}") from None
    if not np.isfinite(m).all():
        raise AssetFormatError(path, f"nodes[{i}] transform has NaN or inf")
    return m


def scene_graph(doc: dict, path: str) -> tuple[np.ndarray, list[int]]:
    """Parent of every node (-1 for roots) and a depth-first order (roots in index order).

    Returns (parent (N,) int64, order list of node indices). A node listed as the child of two
    nodes, or a cycle (a node among its own descendants), is an ``AssetFormatError`` naming the
    nodes.
    """
    nodes = doc.get("nodes", [])
    if not isinstance(nodes, list):
        raise AssetFormatError(path, "'nodes' is not a list")
    n = len(nodes)
    parent = np.full(n, -1, dtype=np.int64)
    for i, node in enumerate(nodes):
        if not isinstance(node, dict):
            raise AssetFormatError(path, f"nodes[{i}] is not an object")
        for c in node.get("children", []):
            if not isinstance(c, int) or isinstance(c, bool) or not 0 <= c < n:
                raise AssetFormatError(path, f"nodes[{i}].children has {c!r}; expected another node index < {n}")
            if c == i:
                raise AssetFormatError(path, f"{_node(nodes, i)} lists itself as a child; glTF nodes form a tree")
            if parent[c] >= 0:
                raise AssetFormatError(path, f"{_node(nodes, c)} has two parents, {_node(nodes, int(parent[c]))} "
                                             f"and {_node(nodes, i)}; glTF nodes form a tree")
            parent[c] = i
    order: list[int] = []
    for r in np.flatnonzero(parent < 0):
        stack = [int(r)]
        while stack:
            i = stack.pop()
            order.append(i)
            stack.extend(reversed(nodes[i].get("children", [])))
    if len(order) != n:
        # every node off the tree has one parent, so walking up from one ends in a cycle
        u, seen = min(set(range(n)) - set(order)), []
        while u not in seen:
            seen.append(u)
            u = int(parent[u])
        cycle = seen[seen.index(u):]  # child -> parent
        first = min(cycle)
        i = cycle.index(first)
        down = [first] + (cycle[i + 1:] + cycle[:i])[::-1]  # parent -> child, from its lowest index
        raise AssetFormatError(path, f"the node hierarchy has a cycle: {_node(nodes, down[-1])}.children holds "
                                     f"{_node(nodes, first)}, an ancestor of nodes[{down[-1]}] "
                                     f"({' -> '.join(f'nodes[{c}]' for c in down + [first])})")
    return parent, order


def check_scene_roots(doc: dict, parent: np.ndarray, path: str) -> None:
    """Every scene's ``nodes`` are roots (glTF 2.0, 5.27: "the root nodes of the scene"): a listed
    node that is another node's child is an ``AssetFormatError`` naming the scene, the node and
    its parent. parent : (N,) int64 of ``scene_graph``. Entries that are no node index are left to
    the reader of the scene (its message names them)."""
    scenes = doc.get("scenes", [])
    if not isinstance(scenes, list):
        raise AssetFormatError(path, f"'scenes' is a {type(scenes).__name__}; expected a list")
    nodes = doc.get("nodes", [])
    for si, sc in enumerate(scenes):
        roots = sc.get("nodes", []) if isinstance(sc, dict) else []
        for r in roots if isinstance(roots, list) else []:
            if isinstance(r, int) and not isinstance(r, bool) and 0 <= r < len(parent) and parent[r] >= 0:
                raise AssetFormatError(path, f"scenes[{si}].nodes lists {_node(nodes, r)}, a child of "
                                             f"{_node(nodes, int(parent[r]))}; a scene lists root nodes only")


def _node(nodes: list, i: int) -> str:
    """``nodes[i]`` with its name, for messages."""
    name = nodes[i].get("name")
    return f"nodes[{i}] ({name!r})" if isinstance(name, str) and name else f"nodes[{i}]"


def world_transforms(locals_: np.ndarray, parent: np.ndarray, order: list[int]) -> np.ndarray:
    """Rest world transforms. locals_ : (N, 4, 4), parent : (N,), order parents first -> (N, 4, 4)."""
    g = np.empty_like(locals_)
    for i in order:
        p = parent[i]
        g[i] = locals_[i] if p < 0 else g[p] @ locals_[i]
    return g


# --- primitives ------------------------------------------------------------------------------------
def triangles(prim: dict, indices: np.ndarray | None, n_vertices: int, path: str, what: str) -> np.ndarray | None:
    """Triangle list (f, 3) int64 of a primitive, or None for points/lines modes."""
    mode = prim.get("mode", 4)
    if mode not in _MODES:
        raise AssetFormatError(path, f"{what} has mode {mode!r}; expected 0..6")
    if mode < 4:
        return None
    idx = np.arange(n_vertices, dtype=np.int64) if indices is None else indices.reshape(-1).astype(np.int64)
    if len(idx) and (idx.max() >= n_vertices):
        raise AssetFormatError(path, f"{what} index {int(idx.max())} >= its {n_vertices} vertices")
    if mode == 4:
        return idx[: len(idx) // 3 * 3].reshape(-1, 3)
    k = np.arange(max(len(idx) - 2, 0))
    if mode == 5:  # strip: odd triangles flip to keep the winding
        odd = (k % 2).astype(bool)
        tri = np.stack([idx[k], np.where(odd, idx[k + 2], idx[k + 1]), np.where(odd, idx[k + 1], idx[k + 2])], axis=1)
    else:  # fan
        tri = np.stack([np.full_like(k, idx[0] if len(idx) else 0), idx[k + 1], idx[k + 2]], axis=1)
    keep = (tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2])  # drop strip restarts
    return tri[keep]


def _influences(doc, bufs, prim: dict, n: int, path: str, what: str,
                decoded: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """All JOINTS_k / WEIGHTS_k sets -> (n, 4 * sets) int64 skin-local joints, float64 weights.

    ``decoded``: the primitive's Draco-decoded attributes (``_draco_primitive``), if any."""
    attrs = prim.get("attributes", {})
    js, ws = [], []
    k = 0
    while f"JOINTS_{k}" in attrs and f"WEIGHTS_{k}" in attrs:
        j = _attribute(doc, bufs, attrs, f"JOINTS_{k}", decoded, path, what)
        w = _attribute(doc, bufs, attrs, f"WEIGHTS_{k}", decoded, path, what)
        if len(j) != n or len(w) != n or j.shape[1] != 4 or w.shape[1] != 4:
            raise AssetFormatError(path, f"{what} JOINTS_{k}/WEIGHTS_{k} have shapes {j.shape}/{w.shape}; "
                                         f"expected ({n}, 4) each")
        if np.issubdtype(j.dtype, np.floating):
            raise AssetFormatError(path, f"{what} JOINTS_{k} is float; expected unsigned bytes or shorts")
        js.append(j.astype(np.int64))
        ws.append(w.astype(np.float64))
        k += 1
    if not js:
        return np.zeros((n, 0), np.int64), np.zeros((n, 0))
    return np.concatenate(js, axis=1), np.concatenate(ws, axis=1)


def _attribute(doc, bufs, attrs: dict, name: str, decoded: dict | None, path: str, what: str) -> np.ndarray:
    """Attribute ``name`` of a primitive as ``read_accessor`` gives it, from its Draco-decoded
    values when ``decoded`` has them (``_draco_primitive``), else from its accessor."""
    if decoded is not None and name in decoded["attributes"]:
        return decoded["attributes"][name]
    return read_accessor(doc, bufs, attrs[name], path, f"{what} {name}")


def _check_position_type(doc: dict, ai, path: str, what: str) -> None:
    """POSITION is float, or (KHR_mesh_quantization declared) byte / short, normalized or not: the
    node transform (skinned meshes: the inverse bind matrices) dequantizes it."""
    ctype = _get(doc, "accessors", ai, path, f"{what} POSITION").get("componentType")
    declared = "KHR_mesh_quantization" in (doc.get("extensionsUsed") or []) + (doc.get("extensionsRequired") or [])
    if ctype == 5126 or (declared and ctype in (5120, 5121, 5122, 5123)):
        return
    raise AssetFormatError(path, f"accessors[{ai}] ({what} POSITION) has componentType {ctype!r}; expected 5126 "
                                 "(float), or 5120-5123 (byte, short) with KHR_mesh_quantization in extensionsUsed"
                                 + ("" if declared else " (it is not)"))


def _draco_primitive(doc, bufs, prim: dict, path: str, what: str) -> dict | None:
    """A primitive's ``KHR_draco_mesh_compression`` data decoded, or None without the extension.

    -> {"indices": (3 f,) int64 or None (points), "attributes": {name: array as read_accessor
    gives it}}; the extension's ``attributes`` map glTF names to Draco unique ids, the
    primitive's accessors give count, type, componentType and normalized (checked against the
    decoded data before it is used). A decoder error is an ``AssetFormatError`` naming the
    primitive; DracoPy missing is an ``UnsupportedAssetError``.
    """
    ext = (prim.get("extensions") or {}).get("KHR_draco_mesh_compression")
    if ext is None:
        return None
    where = f"{what} KHR_draco_mesh_compression"
    if not isinstance(ext, dict) or not isinstance(ext.get("attributes"), dict):
        raise AssetFormatError(path, f"{where} is {ext!r}; expected an object with bufferView and attributes")
    data, off, length, _ = _view_bytes(doc, bufs, ext.get("bufferView"), path, where)
    attrs = prim.get("attributes", {})
    mode = prim.get("mode", 4)
    if mode not in (0, 4):
        raise AssetFormatError(path, f"{where}: the primitive has mode {mode!r}; Draco stores 4 (triangles) "
                                     "or 0 (points)")
    wanted = {}
    for name, uid in ext["attributes"].items():
        if name not in attrs:
            raise AssetFormatError(path, f"{where} maps {name!r}, which the primitive's attributes lack")
        if not isinstance(uid, int) or isinstance(uid, bool) or uid < 0:
            raise AssetFormatError(path, f"{where}.attributes[{name!r}] is {uid!r}; expected a Draco unique id >= 0")
        acc = _get(doc, "accessors", attrs[name], path, f"{where} {name}")
        ctype, atype, count = acc.get("componentType"), acc.get("type"), acc.get("count")
        if ctype not in _COMPONENT or atype not in _NCOMP or not isinstance(count, int) or count < 0:
            raise AssetFormatError(path, f"accessors[{attrs[name]}] ({where} {name}) has componentType {ctype!r}, "
                                         f"type {atype!r}, count {count!r}; expected one of {sorted(_COMPONENT)}, "
                                         f"{sorted(_NCOMP)} and an integer >= 0")
        norm = _NORM[ctype] if acc.get("normalized") and ctype in _NORM else None
        wanted[name] = gltf_codecs.DracoAttribute(uid, count, _NCOMP[atype], np.dtype(_COMPONENT[ctype]), norm)
    index_count = None
    if "indices" in prim:
        index_count = _get(doc, "accessors", prim["indices"], path, f"{what} indices").get("count")
        if not isinstance(index_count, int) or index_count < 0:
            raise AssetFormatError(path, f"accessors[{prim['indices']}] ({what} indices).count is {index_count!r}; "
                                         "expected an integer >= 0")
    try:
        indices, values = gltf_codecs.decode_draco(memoryview(data)[off:off + length], wanted, index_count,
                                                   triangles=mode == 4)
    except gltf_codecs.MissingCodecError as e:
        raise UnsupportedAssetError(path, f"{where}: {e}") from None
    except gltf_codecs.CodecError as e:
        raise AssetFormatError(path, f"{where} does not decode: {e}") from None
    return {"indices": indices, "attributes": values}


# --- the reader ----------------------------------------------------------------------------------------
def load_gltf(path: str | os.PathLike, strict: bool = False, scene: int | None = None) -> Character:
    """Read a skinned .glb / .gltf file into a ``Character`` (see the module docstring for the frame).

    ``scene`` picks the scene (default: the file's ``scene``, else 0). ``strict`` turns weight
    fixes into ``SkinError``. A malformed document (wrong JSON types) is an ``AssetFormatError``.
    """
    path = os.fspath(path)
    try:
        return _load_gltf(path, strict, scene)
    except (TypeError, KeyError, AttributeError, IndexError, ValueError) as e:
        raise AssetFormatError(path, f"malformed glTF ({type(e).__name__}: {e})") from e


class OpenedGltf(NamedTuple):
    """A parsed glTF file: its bytes' sha256, JSON, buffers, nodes, node tree (parent (N,) int,
    -1 for roots; a parent-first order) and node local matrices (N, 4, 4)."""

    sha256: str
    binary: bool
    doc: dict
    bufs: "_Buffers"
    nodes: list
    parent: np.ndarray
    order: list[int]
    locals: np.ndarray


def open_gltf(path: str) -> OpenedGltf:
    """Read, parse and check a .glb / .gltf file (what the character and the clip readers share)."""
    data, sha = read_asset(path)
    doc, binchunk = parse_container(data, path)
    check_extensions(doc, path)
    nodes = doc.get("nodes", [])
    parent, order = scene_graph(doc, path)
    check_scene_roots(doc, parent, path)
    locals_ = np.stack([node_local(nd, i, path) for i, nd in enumerate(nodes)]) if nodes else np.zeros((0, 4, 4))
    return OpenedGltf(sha, data[:4] == b"glTF", doc, _Buffers(doc, binchunk, path), nodes, parent, order, locals_)


def _load_gltf(path: str, strict: bool, scene: int | None) -> Character:
    sha, binary, doc, bufs, nodes, parent, order, locals_ = open_gltf(path)
    g_rest = world_transforms(locals_, parent, order)  # (N, 4, 4)

    # nodes of the chosen scene, depth-first
    scenes = doc.get("scenes", [])
    if scenes:
        si = doc.get("scene", 0) if scene is None else scene
        sc = _get(doc, "scenes", si, path, "the default scene")
        roots = sc.get("nodes", [])
        for r in roots:
            if not isinstance(r, int) or not 0 <= r < len(nodes):
                raise AssetFormatError(path, f"scenes[{si}] lists node {r!r}; the file has {len(nodes)} nodes")
        in_scene = np.zeros(len(nodes), dtype=bool)
        in_scene[roots] = True
        for i in order:
            if parent[i] >= 0 and in_scene[parent[i]]:
                in_scene[i] = True
    else:
        in_scene = np.ones(len(nodes), dtype=bool)

    skinned = [i for i in range(len(nodes)) if in_scene[i] and "mesh" in nodes[i] and "skin" in nodes[i]]
    if not skinned:
        raise SkinError(path, "no skinned mesh: no node in the scene has both 'mesh' and 'skin'")
    skin_ids = sorted({nodes[i]["skin"] for i in skinned}, key=lambda s: (not isinstance(s, int), s))
    skins = {s: _get(doc, "skins", s, path, "a mesh node") for s in skin_ids}

    # joints: union of the skins' joint nodes, depth-first order
    joint_set: set[int] = set()
    for s, sk in skins.items():
        js = sk.get("joints")
        if not isinstance(js, list) or not js or not all(isinstance(j, int) and 0 <= j < len(nodes) for j in js):
            raise AssetFormatError(path, f"skins[{s}].joints is not a non-empty list of node indices < {len(nodes)}")
        joint_set.update(js)
    jnodes = [i for i in order if i in joint_set]  # (k,) node indices
    jindex = {nd: j for j, nd in enumerate(jnodes)}
    k = len(jnodes)
    depth = np.zeros(len(nodes), dtype=np.int64)
    for i in order:
        if parent[i] >= 0:
            depth[i] = depth[parent[i]] + 1
    parents = np.full(k, -1, dtype=np.int32)
    below_nonjoint = 0
    for j, nd in enumerate(jnodes):
        a, hops = joint_at_or_above(parent[nd], parent, jindex)
        if a >= 0:
            parents[j] = jindex[a]
            below_nonjoint += hops > 0

    # per-skin bind frame
    bind = np.zeros((k, 4, 4))
    bound = np.zeros(k, dtype=bool)
    k_skin: dict[int, np.ndarray] = {}
    conflicts = 0
    for s, sk in skins.items():
        js = [jindex[n] for n in sk["joints"]]
        if "inverseBindMatrices" in sk:
            ibm = read_accessor(doc, bufs, sk["inverseBindMatrices"], path, f"skins[{s}].inverseBindMatrices")
            if ibm.shape[1] != 16 or len(ibm) < len(js):
                raise AssetFormatError(path, f"skins[{s}].inverseBindMatrices has {len(ibm)} MAT4 for {len(js)} joints")
            ibm = ibm[: len(js)].reshape(-1, 4, 4).transpose(0, 2, 1)  # column-major -> (n, 4, 4)
        else:
            ibm = np.broadcast_to(np.eye(4), (len(js), 4, 4))
        if not np.isfinite(ibm).all() or (np.abs(np.linalg.det(ibm[:, :3, :3])) < 1e-300).any():
            raise AssetFormatError(path, f"skins[{s}].inverseBindMatrices has NaN/inf or singular matrices")
        shared = [a for a, j in enumerate(js) if bound[j]]
        cands = shared if shared else range(len(js))
        a0 = min(cands, key=lambda a: depth[jnodes[js[a]]])
        j0 = js[a0]
        ks = (bind[j0] if shared else g_rest[jnodes[j0]]) @ ibm[a0]  # (4, 4)
        k_skin[s] = ks
        bg = ks @ np.linalg.inv(ibm)  # (n, 4, 4)
        for a, j in enumerate(js):
            if bound[j]:
                if np.abs(bg[a] - bind[j]).max() > 1e-6 * (1.0 + np.abs(bind[j]).max()):
                    conflicts += 1
            else:
                bind[j], bound[j] = bg[a], True
    bind = fill_unbound_binds(parents, g_rest[jnodes], bind, bound)

    # meshes: skinned nodes in node order, then rigid meshes below a joint
    verts, faces, sj, sw = [], [], [], []
    counters = {"skipped_primitives": 0, "rigid_meshes": 0, "unattached_meshes": 0}
    nv = 0

    def add_mesh(ni: int, xform: np.ndarray, lut: np.ndarray | None, rigid_joint: int | None) -> None:
        nonlocal nv
        mesh = _get(doc, "meshes", nodes[ni]["mesh"], path, f"nodes[{ni}]")
        for pi, prim in enumerate(mesh.get("primitives", [])):
            what = f"meshes[{nodes[ni]['mesh']}].primitives[{pi}]"
            attrs = prim.get("attributes", {})
            if "POSITION" not in attrs:
                raise AssetFormatError(path, f"{what} has no POSITION")
            _check_position_type(doc, attrs["POSITION"], path, what)
            draco = _draco_primitive(doc, bufs, prim, path, what)  # None, or its decoded attributes
            pos = _attribute(doc, bufs, attrs, "POSITION", draco, path, what)
            if pos.shape[1] != 3:
                raise AssetFormatError(path, f"{what} POSITION has {pos.shape[1]} components; expected 3")
            n = len(pos)
            if draco is not None:
                ind = draco["indices"]
            else:
                ind = read_accessor(doc, bufs, prim["indices"], path, f"{what} indices") if "indices" in prim else None
            tri = triangles(prim, ind, n, path, what)
            if tri is None:
                counters["skipped_primitives"] += 1
                continue
            pos = pos.astype(np.float64)
            verts.append(pos @ xform[:3, :3].T + xform[:3, 3])  # (n, 3) world at bind
            faces.append(tri + nv)
            if rigid_joint is None:
                j, w = _influences(doc, bufs, prim, n, path, what, draco)
                live = w > 0
                if (live & (j >= len(lut))).any():
                    bad = int(j[live & (j >= len(lut))].max())
                    raise SkinError(path, f"{what} weights joint {bad} of a skin with {len(lut)} joints")
                j = lut[np.minimum(j, len(lut) - 1)]  # skin-local -> character joint index
            else:
                j, w = np.full((n, 1), rigid_joint, np.int64), np.ones((n, 1))
            sj.append(j)
            sw.append(w)
            nv += n

    for ni in skinned:
        s = nodes[ni]["skin"]
        lut = np.array([jindex[n] for n in skins[s]["joints"]], dtype=np.int64)
        add_mesh(ni, k_skin[s], lut, None)
    for ni in range(len(nodes)):
        if not in_scene[ni] or "mesh" not in nodes[ni] or "skin" in nodes[ni]:
            continue
        a, _ = joint_at_or_above(ni, parent, jindex)
        if a < 0:
            counters["unattached_meshes"] += 1
            continue
        J = jindex[a]
        xform = bind[J] @ np.linalg.solve(g_rest[a], g_rest[ni])  # (4, 4) raw -> bind world
        add_mesh(ni, xform, None, J)
        counters["rigid_meshes"] += 1
    if not verts:
        raise SkinError(path, "the skinned meshes have no triangle primitives")

    vertices = np.concatenate(verts)  # (v, 3)
    face_arr = np.concatenate(faces).astype(np.int32)  # (f, 3)
    m = max(x.shape[1] for x in sj)
    pad = lambda a, fill: np.pad(a, ((0, 0), (0, m - a.shape[1])), constant_values=fill)  # noqa: E731
    raw_j = np.concatenate([pad(x, 0) for x in sj])  # (v, m)
    raw_w = np.concatenate([pad(x, 0.0) for x in sw])  # (v, m)
    skin_j, skin_w, wreport = clean_weights(raw_j, raw_w, vertices, k, strict=strict, path=path)

    names = _joint_names(nodes, jnodes)
    rest_t, rest_q, rest_s = (np.zeros((k, 3)), np.zeros((k, 4)), np.ones((k, 3)))
    for j, nd in enumerate(jnodes):  # the file's own TRS; matrix nodes decomposed
        if "matrix" in nodes[nd]:
            with np.errstate(divide="ignore", invalid="ignore"):  # matrix_to_quat divides unused branches
                rest_t[j], rest_q[j], rest_s[j] = matrix_to_trs(locals_[nd])
        else:
            x, y, z, w = nodes[nd].get("rotation", [0, 0, 0, 1])
            q = np.array([w, x, y, z], dtype=np.float64)
            rest_t[j] = nodes[nd].get("translation", [0, 0, 0])
            rest_q[j] = q / np.linalg.norm(q)
            rest_s[j] = nodes[nd].get("scale", [1, 1, 1])
    base = np.stack([g_rest[parent[nd]] if parent[nd] >= 0 else np.eye(4) for nd in jnodes])
    inverse_bind = np.linalg.inv(bind)
    report = {
        "format": "glb" if binary else "gltf",
        "naming": detect_convention(names) or "other",
        "skins": len(skins),
        "skin_bind_conflicts": conflicts,
        "joints_below_nonjoint_nodes": below_nonjoint,
        **counters,
        "bind_vs_scene_rest": bind_vs_rest(g_rest[jnodes], inverse_bind, vertices),
        "unit_meters": 1.0,
        "up_axis": "+Y",
        **{f"weights_{key}": v for key, v in wreport.items()},
    }
    return Character(
        name=Path(path).stem, vertices=vertices, faces=face_arr, joint_names=names, parents=parents,
        bind_global=bind, inverse_bind=inverse_bind, skin_joints=skin_j, skin_weights=skin_w,
        rest_translation=rest_t, rest_rotation=rest_q, rest_scale=rest_s, base=base,
        joint_nodes=np.asarray(jnodes, dtype=np.int64), unit_meters=1.0, up_axis="+Y",
        source=path, sha256=sha, report=report)


def _joint_names(nodes: list, jnodes: list[int]) -> list[str]:
    """Node names, or ``#<node index>`` when unnamed or shared by several joints."""
    raw = [nodes[n].get("name") if isinstance(nodes[n].get("name"), str) and nodes[n].get("name") else None
           for n in jnodes]
    seen: dict[str, int] = {}
    for r in raw:
        if r is not None:
            seen[r] = seen.get(r, 0) + 1
    return [r if r is not None and seen[r] == 1 and not r.startswith("#") else f"#{n}" for r, n in zip(raw, jnodes)]
