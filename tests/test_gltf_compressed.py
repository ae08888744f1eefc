"""Compressed glTF: KHR_draco_mesh_compression (DracoPy), EXT_meshopt_compression (the numpy
decoder of ``gltf_codecs``) and KHR_mesh_quantization.

Real characters (../shared/realdata) are re-encoded here: Draco with DracoPy's encoder (14-bit
positions), meshopt with the ``meshopt`` package's encoder (meshoptimizer's own C++, a dev
dependency), quantization by hand (normalized int16 positions dequantized by the inverse bind
matrices of a skinned mesh, unsigned int16 positions dequantized by a node's scale and offset
for a rigid one). Each file must load to the character of the original file: the same mesh
within the quantization step (Draco's faces compared as triangles of matched vertices, since
Draco reorders and splits vertices), the same joints, binds and weights. The decoder itself is
checked byte for byte against meshoptimizer's reference decoder and the byte vectors of its
tests; hostile compressed data must be an ``AssetFormatError`` (fuzzed with hypothesis), and a
huge claimed size must not be allocated.
"""

from __future__ import annotations

import copy
import functools
import json
import struct
import subprocess
import sys
import tempfile
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from datagen.assets import gltf_codecs as gc
from datagen.assets.clips import sample_clip
from datagen.assets.gltf_write import encode_skinned_glb
from datagen.assets.loader import load_character
from datagen.errors import AssetError, AssetFormatError, UnsupportedAssetError
from datagen.geometry.transforms import trs_to_matrix

from conftest import realdata_file
from test_gltf import node_world

try:  # a runtime dependency; the Draco tests skip without it
    import DracoPy
except ImportError:
    DracoPy = None
needs_draco = pytest.mark.skipif(DracoPy is None, reason="DracoPy is not installed")
try:  # meshoptimizer's reference encoder/decoder (dev extra; its wheels start at Python 3.11)
    import meshopt
except ImportError:
    meshopt = None
needs_meshopt = pytest.mark.skipif(meshopt is None, reason="the meshopt package (dev extra) is not installed")

_DT = {5120: "i1", 5121: "u1", 5122: "<i2", 5123: "<u2", 5125: "<u4", 5126: "<f4"}
_NC = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}


# --- GLB in and out (independent of the reader) ---------------------------------------------------
def read_glb(path) -> tuple[dict, bytes]:
    data = open(path, "rb").read()
    n = struct.unpack_from("<I", data, 12)[0]
    m = struct.unpack_from("<I", data, 20 + n)[0]
    return json.loads(data[20:20 + n]), data[28 + n:28 + n + m]


def write_glb(path, doc: dict, binchunk: bytes) -> None:
    js = json.dumps(doc).encode()
    js += b" " * (-len(js) % 4)
    binchunk = bytes(binchunk) + b"\0" * (-len(binchunk) % 4)
    path.write_bytes(struct.pack("<III", 0x46546C67, 2, 28 + len(js) + len(binchunk))
                     + struct.pack("<II", len(js), 0x4E4F534A) + js + struct.pack("<II", len(binchunk), 0x004E4942)
                     + binchunk)


def plain(doc: dict, binchunk: bytes, ai: int) -> np.ndarray:
    """An accessor's stored values (count, ncomp) in its own dtype: no sparse, no normalization."""
    a = doc["accessors"][ai]
    assert "sparse" not in a
    v = doc["bufferViews"][a["bufferView"]]
    dt, nc = np.dtype(_DT[a["componentType"]]), _NC[a["type"]]
    stride = v.get("byteStride", dt.itemsize * nc)
    off = v.get("byteOffset", 0) + a.get("byteOffset", 0)
    return np.ndarray((a["count"], nc), dt, binchunk, off, (stride, dt.itemsize)).copy()


def _peak_bytes(fn) -> int:
    """Peak bytes Python allocated while ``fn()`` ran (tracemalloc)."""
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


class Rewrite:
    """A copy of a GLB's JSON and BIN that a test appends views and accessors to."""

    def __init__(self, doc: dict, binchunk: bytes):
        self.doc, self.bin = copy.deepcopy(doc), bytearray(binchunk)
        self.doc.setdefault("accessors", [])
        self.doc.setdefault("bufferViews", [])

    def blob(self, data: bytes) -> tuple[int, int]:
        """Append bytes to buffer 0 (4-aligned) -> (byteOffset, byteLength)."""
        self.bin += b"\0" * (-len(self.bin) % 4)
        off = len(self.bin)
        self.bin += data
        return off, len(data)

    def view(self, data: bytes, **extra) -> int:
        off, n = self.blob(data)
        self.doc["bufferViews"].append({"buffer": 0, "byteOffset": off, "byteLength": n, **extra})
        return len(self.doc["bufferViews"]) - 1

    def accessor(self, **fields) -> int:
        self.doc["accessors"].append(fields)
        return len(self.doc["accessors"]) - 1

    def use(self, *names: str, required: bool = True) -> None:
        for key in ("extensionsUsed",) + (("extensionsRequired",) if required else ()):
            self.doc[key] = sorted(set(self.doc.get(key, [])) | set(names))

    def write(self, path) -> None:
        self.doc["buffers"][0]["byteLength"] = len(self.bin)
        write_glb(path, self.doc, self.bin)


def skinned_meshes(doc: dict) -> list[int]:
    return sorted({nd["mesh"] for nd in doc["nodes"] if "mesh" in nd and "skin" in nd})


def vertex_slices(doc: dict) -> list[tuple[int, int, int, int]]:
    """(mesh, primitive, first vertex, count) in the order the reader lays out vertices:
    skinned nodes in node order, then mesh nodes below a joint (all triangle primitives here)."""
    nodes = doc["nodes"]
    joints = {j for s in doc["skins"] for j in s["joints"]}
    parent = {c: i for i, nd in enumerate(nodes) for c in nd.get("children", [])}

    def below_joint(i):
        while i is not None:
            if i in joints:
                return True
            i = parent.get(i)
        return False
    order = [i for i, nd in enumerate(nodes) if "mesh" in nd and "skin" in nd]
    order += [i for i, nd in enumerate(nodes) if "mesh" in nd and "skin" not in nd and below_joint(i)]
    out, v = [], 0
    for ni in order:
        mi = nodes[ni]["mesh"]
        for pi, prim in enumerate(doc["meshes"][mi]["primitives"]):
            n = doc["accessors"][prim["attributes"]["POSITION"]]["count"]
            out.append((mi, pi, v, n))
            v += n
    return out


def dense_weights(c) -> np.ndarray:
    """(v, k) weight of every joint at every vertex."""
    w = np.zeros((len(c.vertices), c.n_joints))
    rows = np.repeat(np.arange(len(c.vertices)), c.skin_joints.shape[1])
    np.add.at(w, (rows, c.skin_joints.reshape(-1)), c.skin_weights.reshape(-1))
    return w


def same_skeleton(a, b) -> None:
    assert a.joint_names == b.joint_names
    np.testing.assert_array_equal(a.parents, b.parents)
    np.testing.assert_array_equal(a.joint_nodes, b.joint_nodes)


# --- encoders ------------------------------------------------------------------------------------
def draco_glb(src, out, bits: int = 14) -> list[dict]:
    """Every skinned primitive of ``src`` Draco-encoded (POSITION ``bits`` bits, NORMAL 10 bits,
    JOINTS/WEIGHTS as generic attributes: exact) -> per primitive its Draco step and counts."""
    doc, b = read_glb(src)
    r = Rewrite(doc, b)
    info = []
    for mi in skinned_meshes(doc):
        for pi, prim in enumerate(r.doc["meshes"][mi]["primitives"]):
            a = prim["attributes"]
            pos = plain(doc, b, a["POSITION"]).astype(np.float32)
            faces = plain(doc, b, prim["indices"]).reshape(-1, 3).astype(np.uint32)
            names, generic = {}, {}
            for k, name in enumerate(("JOINTS_0", "WEIGHTS_0", "JOINTS_1", "WEIGHTS_1")):
                if name in a:
                    generic[20 + k] = plain(doc, b, a[name])
                    names[name] = 20 + k
            normals = plain(doc, b, a["NORMAL"]).astype(np.float64) if "NORMAL" in a else None
            blob = DracoPy.encode(pos, faces, quantization_bits=bits, normals=normals,
                                  normal_quantization_bits=10 if normals is not None else None,
                                  generic_attributes=generic)
            mesh = DracoPy.decode(blob)  # what the encoder knows: the decoded counts and unique ids
            for att in mesh.attributes:
                if att["attribute_type"] in (0, 1):
                    names["POSITION" if att["attribute_type"] == 0 else "NORMAL"] = att["unique_id"]
            npts = len(mesh.points)
            new = {}
            for name in names:
                old = doc["accessors"][a[name]]
                extra = {"normalized": True} if old.get("normalized") else {}
                if name == "POSITION":
                    extra = {"min": mesh.points.min(axis=0).tolist(), "max": mesh.points.max(axis=0).tolist()}
                new[name] = r.accessor(componentType=old["componentType"], type=old["type"], count=npts, **extra)
            prim["attributes"] = new  # TEXCOORD & co. dropped: Draco renumbered the vertices
            prim.pop("targets", None)
            prim["indices"] = r.accessor(componentType=5125, type="SCALAR", count=int(mesh.faces.size))
            prim["extensions"] = {"KHR_draco_mesh_compression": {"bufferView": r.view(blob), "attributes": names}}
            info.append({"mesh": mi, "prim": pi, "step": float(np.ptp(pos, axis=0).max()) / (2 ** bits - 1),
                         "points": npts, "faces": len(mesh.faces)})
    r.use("KHR_draco_mesh_compression")
    r.write(out)
    return info


class MeshoptWriter(Rewrite):
    """Rewrite whose compressed views follow EXT_meshopt_compression: data in buffer 0, the
    parent views in a fallback buffer 1 that has no data (loading it would fail: it claims more
    bytes than the GLB BIN chunk has)."""

    def __init__(self, doc, binchunk):
        super().__init__(doc, binchunk)
        self.fallback = 0

    def compressed(self, enc: bytes, count: int, stride: int, mode: str, filt: str = "NONE",
                   view_stride: bool = False) -> int:
        off, n = self.blob(enc)
        ext = {"buffer": 0, "byteOffset": off, "byteLength": n, "byteStride": stride, "count": count, "mode": mode}
        if filt != "NONE":
            ext["filter"] = filt
        view = {"buffer": 1, "byteOffset": self.fallback, "byteLength": count * stride,
                "extensions": {"EXT_meshopt_compression": ext}}
        if view_stride:
            view["byteStride"] = stride
        self.fallback += count * stride + (-(count * stride) % 4)
        self.doc["bufferViews"].append(view)
        return len(self.doc["bufferViews"]) - 1

    def rows(self, arr: np.ndarray, filt: str = "NONE", filtered: np.ndarray | None = None, **kw) -> int:
        """Vertex rows (count, ...) -> a compressed ATTRIBUTES view (``filtered``: the filter's rows)."""
        data = arr if filtered is None else filtered
        enc = meshopt.encode_gltf_buffer(np.ascontiguousarray(data), "ATTRIBUTES")
        return self.compressed(enc, len(data), data.nbytes // len(data), "ATTRIBUTES", filt, **kw)

    def indices(self, idx: np.ndarray, mode: str, stride: int) -> int:
        enc = meshopt.encode_gltf_buffer(idx.astype(np.uint32).reshape(-1), mode)
        return self.compressed(enc, idx.size, stride, mode)

    def write(self, path) -> None:
        self.doc["buffers"] = self.doc["buffers"][:1] + [{
            "byteLength": max(self.fallback, len(self.bin) + 1024),
            "extensions": {"EXT_meshopt_compression": {"fallback": True}}}]
        super().write(path)


def meshopt_glb(src, out, position_filter: str = "NONE", exp_bits: int = 16, animations: bool = False) -> None:
    """Skinned primitives, skins and (``animations``) animation samplers of ``src`` in
    EXT_meshopt_compression views: POSITION float32 (filter NONE: exact; EXPONENTIAL: ``exp_bits``
    mantissa bits), NORMAL OCTAHEDRAL int16, JOINTS / WEIGHTS as stored, indices TRIANGLES or
    INDICES (alternating over mesh + primitive index), inverse binds as MAT4 rows; rotations
    QUATERNION (16 bits), other outputs EXPONENTIAL, key times plain."""
    doc, b = read_glb(src)
    r = MeshoptWriter(doc, b)
    done = {}

    def new_accessor(ai: int, view: int, **change) -> int:
        old = {k: v for k, v in doc["accessors"][ai].items() if k not in ("bufferView", "byteOffset")}
        return r.accessor(**{**old, "bufferView": view, **change})
    for mi in skinned_meshes(doc):
        for pi, prim in enumerate(r.doc["meshes"][mi]["primitives"]):
            a = prim["attributes"]
            pos = plain(doc, b, a["POSITION"]).astype(np.float32)
            if position_filter == "EXPONENTIAL":
                filtered = meshopt.encode_filter_exp(pos, exp_bits, "SharedVector")
                v = r.rows(pos, "EXPONENTIAL", filtered, view_stride=True)
            else:
                v = r.rows(pos, view_stride=True)
            a["POSITION"] = new_accessor(a["POSITION"], v)
            if "NORMAL" in a:
                n4 = np.concatenate([plain(doc, b, a["NORMAL"]), np.zeros((len(pos), 1), np.float32)], axis=1)
                v = r.rows(n4, "OCTAHEDRAL", meshopt.encode_filter_oct(n4, 8, 12), view_stride=True)
                a["NORMAL"] = new_accessor(a["NORMAL"], v, componentType=5122, normalized=True)
            for name in ("JOINTS_0", "WEIGHTS_0", "JOINTS_1", "WEIGHTS_1"):
                if name in a:
                    a[name] = new_accessor(a[name], r.rows(plain(doc, b, a[name]), view_stride=True))
            idx = plain(doc, b, prim["indices"]).reshape(-1)
            stride = 2 if len(pos) <= 65536 else 4
            v = r.indices(idx, "TRIANGLES" if (mi + pi) % 2 == 0 else "INDICES", stride)
            prim["indices"] = new_accessor(prim["indices"], v, componentType=5123 if stride == 2 else 5125)
    for skin in r.doc["skins"]:
        if "inverseBindMatrices" in skin:
            ai = skin["inverseBindMatrices"]
            skin["inverseBindMatrices"] = new_accessor(ai, r.rows(plain(doc, b, ai)))
    if animations:
        for anim in r.doc.get("animations", []):
            paths = {ch["sampler"]: ch["target"]["path"] for ch in anim["channels"]}
            for si, s in enumerate(anim["samplers"]):
                key = (s["input"], s["output"], paths.get(si), s.get("interpolation", "LINEAR"))
                if key in done:
                    s["input"], s["output"] = done[key]
                    continue
                s_in = new_accessor(s["input"], r.rows(plain(doc, b, s["input"])))
                vals = plain(doc, b, s["output"]).astype(np.float32)
                if paths.get(si) == "rotation" and key[3] != "CUBICSPLINE":  # unit quaternions only
                    q = vals / np.linalg.norm(vals, axis=1, keepdims=True)
                    v = r.rows(q, "QUATERNION", meshopt.encode_filter_quat(q, 8, 16))
                    s_out = new_accessor(s["output"], v, componentType=5122, normalized=True)
                else:
                    v = r.rows(vals, "EXPONENTIAL", meshopt.encode_filter_exp(vals, 20, "SharedComponent"))
                    s_out = new_accessor(s["output"], v)
                s["input"], s["output"] = done[key] = (s_in, s_out)
    r.use("EXT_meshopt_compression", "KHR_mesh_quantization")
    r.write(out)


def quantized_glb(src, out, declare: bool = True) -> dict:
    """KHR_mesh_quantization: skinned POSITION as normalized int16 (per skin one offset / scale,
    folded into its inverse bind matrices: a skinned mesh's node transform is ignored), NORMAL as
    normalized int8; rigid meshes' POSITION as unsigned int16 under a new child node whose
    translation / scale dequantize them -> {mesh: per-axis step in the mesh's own units}."""
    doc, b = read_glb(src)
    r = Rewrite(doc, b)
    steps = {}

    def bbox(meshes):
        ps = [plain(doc, b, p["attributes"]["POSITION"]) for m in meshes for p in doc["meshes"][m]["primitives"]]
        ps = np.concatenate(ps).astype(np.float64)
        return ps.min(axis=0), ps.max(axis=0)

    def rows(q: np.ndarray, width: int) -> np.ndarray:  # pad each element to a 4-byte stride
        return np.concatenate([q, np.zeros((len(q), width - q.shape[1]), q.dtype)], axis=1)

    by_skin = {}
    for nd in doc["nodes"]:
        if "mesh" in nd and "skin" in nd:
            by_skin.setdefault(nd["skin"], set()).add(nd["mesh"])
    for s, meshes in by_skin.items():
        lo, hi = bbox(meshes)
        c, h = (lo + hi) / 2, np.maximum((hi - lo) / 2, 1e-9)
        deq = trs_to_matrix(c, np.array([1.0, 0, 0, 0]), h)  # (4, 4) normalized int16 -> mesh units
        for mi in meshes:
            steps[mi] = h / 32767
            for prim in r.doc["meshes"][mi]["primitives"]:
                a = prim["attributes"]
                p = plain(doc, b, a["POSITION"]).astype(np.float64)
                q = np.clip(np.round((p - c) / h * 32767), -32767, 32767).astype(np.int16)
                a["POSITION"] = r.accessor(bufferView=r.view(rows(q, 4).tobytes(), byteStride=8), componentType=5122,
                                           normalized=True, type="VEC3", count=len(q))
                if "NORMAL" in a:
                    nq = np.round(plain(doc, b, a["NORMAL"]) * 127).astype(np.int8)
                    a["NORMAL"] = r.accessor(bufferView=r.view(rows(nq, 4).tobytes(), byteStride=4), componentType=5120,
                                             normalized=True, type="VEC3", count=len(nq))
        skin = r.doc["skins"][s]
        k = len(skin["joints"])
        if "inverseBindMatrices" in skin:
            ibm = plain(doc, b, skin["inverseBindMatrices"]).reshape(k, 4, 4).transpose(0, 2, 1).astype(np.float64)
        else:
            ibm = np.broadcast_to(np.eye(4), (k, 4, 4))
        new = (ibm @ deq).transpose(0, 2, 1).reshape(k, 16).astype(np.float32)
        skin["inverseBindMatrices"] = r.accessor(bufferView=r.view(new.tobytes()), componentType=5126, type="MAT4",
                                                 count=k)
    rigid = sorted({nd["mesh"] for nd in doc["nodes"] if "mesh" in nd and "skin" not in nd})
    deq_node = {}
    for mi in rigid:
        lo, hi = bbox([mi])
        ext = np.maximum(hi - lo, 1e-9)
        steps[mi] = ext / 65535
        deq_node[mi] = {"translation": lo.tolist(), "scale": (ext / 65535).tolist()}
        for prim in r.doc["meshes"][mi]["primitives"]:
            p = plain(doc, b, prim["attributes"]["POSITION"]).astype(np.float64)
            q = np.clip(np.round((p - lo) / ext * 65535), 0, 65535).astype(np.uint16)
            prim["attributes"] = {"POSITION": r.accessor(bufferView=r.view(rows(q, 4).tobytes(), byteStride=8),
                                                         componentType=5123, type="VEC3", count=len(q))}
    for i in range(len(doc["nodes"])):
        nd = r.doc["nodes"][i]
        if "mesh" in nd and "skin" not in nd:  # the mesh moves to a child that dequantizes it
            mi = nd.pop("mesh")
            r.doc["nodes"].append({"name": f"dequantize {i}", "mesh": mi, **deq_node[mi]})
            nd.setdefault("children", []).append(len(r.doc["nodes"]) - 1)
    if declare:
        r.use("KHR_mesh_quantization")
    r.write(out)
    return steps


def grid_glb(path, nx: int = 12, ny: int = 10) -> None:
    """A 2-joint skinned grid (nx * ny vertices, a gentle wave in z) written by ``gltf_write``."""
    gx, gy = np.meshgrid(np.linspace(-0.5, 0.5, nx), np.linspace(0.0, 2.0, ny))
    v = np.stack([gx.ravel(), gy.ravel(), 0.1 * np.sin(3 * gx.ravel() + gy.ravel())], axis=1)
    i = (np.arange(ny - 1)[:, None] * nx + np.arange(nx - 1)).ravel()
    faces = np.concatenate([np.stack([i, i + 1, i + nx + 1], 1), np.stack([i, i + nx + 1, i + nx], 1)])
    w1 = np.clip(v[:, 1] / 2, 0, 1)
    bind = np.stack([np.eye(4), trs_to_matrix(np.array([0, 1.0, 0]), np.array([1.0, 0, 0, 0]), np.ones(3))])
    path.write_bytes(encode_skinned_glb(
        vertices=v, normals=np.tile([0.0, 0, 1], (len(v), 1)), faces=faces, joint_names=["root", "tip"],
        parents=np.array([-1, 0]), translations=np.array([[0, 0, 0], [0, 1.0, 0]]),
        rotations=np.array([[1.0, 0, 0, 0]] * 2), scales=np.ones((2, 3)), inverse_bind=np.linalg.inv(bind),
        skin_joints=np.tile([0, 1, 0, 0], (len(v), 1)), skin_weights=np.stack([1 - w1, w1, 0 * w1, 0 * w1], 1)))


# --- comparisons ---------------------------------------------------------------------------------
def affine(raw: np.ndarray, loaded: np.ndarray) -> np.ndarray:
    """The linear part (3, 3) of the affine map raw (n, 3) -> loaded (n, 3), row vectors: the bind
    frame the reader put a primitive in (errors in the character @ inv of it are errors in the file)."""
    a = np.concatenate([raw, np.ones((len(raw), 1))], axis=1)
    m, *_ = np.linalg.lstsq(a, loaded, rcond=None)
    assert np.abs(a @ m - loaded).max() <= 1e-5 * (1 + np.abs(loaded).max())  # it is affine
    return m[:3]


F32 = float(np.finfo(np.float32).eps)


def clusters(points: np.ndarray, radius: float) -> np.ndarray:
    """Label (n,) of each point: connected components of points closer than ``radius``."""
    pairs = cKDTree(points).query_pairs(radius, output_type="ndarray")
    n = len(points)
    if not len(pairs):
        return np.arange(n)
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    return connected_components(g, directed=False)[1]


def min_first(tri: np.ndarray) -> np.ndarray:
    """Each triangle (f, 3) rotated to start at its smallest index (the winding kept)."""
    r = np.argmin(tri, axis=1)
    return np.stack([tri[np.arange(len(tri)), (r + k) % 3] for k in range(3)], axis=1)


def triangle_multiset(tri: np.ndarray) -> dict:
    """Triangles (f, 3) of labels -> {cyclic rotation with the smallest label first: count}
    (keeps the winding, forgets where a triangle starts and the triangles' order)."""
    keys, counts = np.unique(min_first(tri), axis=0, return_counts=True)
    return {tuple(k): int(c) for k, c in zip(keys.tolist(), counts)}


def compare_draco(src, out, info: list[dict]) -> list[float]:
    """The Draco file's character is the original's within the Draco step -> max error / step
    per primitive."""
    orig, dec = load_character(src), load_character(out)
    same_skeleton(orig, dec)
    np.testing.assert_array_equal(dec.bind_global, orig.bind_global)
    np.testing.assert_array_equal(dec.inverse_bind, orig.inverse_bind)
    doc, b = read_glb(src)
    by_prim = {(i["mesh"], i["prim"]): i for i in info}
    wo, wd = dense_weights(orig), dense_weights(dec)
    ratios, d0 = [], 0
    for mi, pi, s0, n0 in vertex_slices(doc):
        inf = by_prim[(mi, pi)]
        nd = inf["points"]
        raw = plain(doc, b, doc["meshes"][mi]["primitives"][pi]["attributes"]["POSITION"]).astype(np.float64)
        vo, vd = orig.vertices[s0:s0 + n0], dec.vertices[d0:d0 + nd]
        m = affine(raw, vo)
        slack = 16 * F32 * np.abs(raw).max()  # Draco dequantizes in float32
        tol = np.linalg.norm(m, 2) * (0.5 * np.sqrt(3) * inf["step"] + slack)
        dist, nn = cKDTree(vo).query(vd)
        assert dist.max() <= tol, (mi, pi, dist.max(), tol)
        per_axis = np.abs((vd - vo[nn]) @ np.linalg.inv(m)).max()  # in the file's units
        assert per_axis <= 0.5 * inf["step"] + slack, (mi, pi, per_axis, inf["step"])
        ratios.append(float(per_axis / inf["step"]))
        # the triangles, on vertices matched up to clusters of points closer than the error
        labels = clusters(vo, 2 * tol)
        fo = orig.faces[(orig.faces >= s0).all(1) & (orig.faces < s0 + n0).all(1)] - s0
        fd = dec.faces[(dec.faces >= d0).all(1) & (dec.faces < d0 + nd).all(1)] - d0
        assert len(fo) == len(fd) == inf["faces"]
        assert triangle_multiset(labels[fo]) == triangle_multiset(labels[nn][fd])
        # weights: the nearest vertex's, or those of another vertex of its cluster
        diff = np.abs(wd[d0:d0 + nd] - wo[s0:s0 + n0][nn]).max(axis=1)
        for v in np.flatnonzero(diff > 1e-7):
            members = np.flatnonzero(labels == labels[nn[v]])
            assert np.abs(wo[s0 + members] - wd[d0 + v]).max(axis=1).min() <= 1e-7, (mi, pi, v)
        d0 += nd
    assert d0 == len(dec.vertices)
    return ratios


def compare_positions(src, out, steps: dict) -> list[float]:
    """Same vertex order; every vertex within half a step per axis (through the bind frame) ->
    max error / step per primitive."""
    orig, q = load_character(src), load_character(out)
    same_skeleton(orig, q)
    assert q.vertices.shape == orig.vertices.shape
    np.testing.assert_array_equal(min_first(q.faces), min_first(orig.faces))
    np.testing.assert_array_equal(q.skin_joints, orig.skin_joints)
    np.testing.assert_allclose(q.skin_weights, orig.skin_weights, rtol=0, atol=1e-12)
    scale = 1 + np.abs(orig.bind_global).max()
    np.testing.assert_allclose(q.bind_global, orig.bind_global, rtol=0, atol=2e-5 * scale)  # float32 inverse binds
    doc, b = read_glb(src)
    ratios = []
    for mi, pi, s0, n0 in vertex_slices(doc):
        raw = plain(doc, b, doc["meshes"][mi]["primitives"][pi]["attributes"]["POSITION"]).astype(np.float64)
        vo, vq = orig.vertices[s0:s0 + n0], q.vertices[s0:s0 + n0]
        m = affine(raw, vo)
        step = np.asarray(steps[mi], float)
        slack = 16 * F32 * np.abs(raw).max()  # float32 inverse binds / node scales
        err = np.abs((vq - vo) @ np.linalg.inv(m))  # (n, 3) in the file's units
        assert (err <= 0.5 * step + slack).all(), (mi, pi, err.max(axis=0), step)
        ratios.append(float((err / step).max()))
    return ratios


REAL = ["RiggedSimple.glb", "CesiumMan.glb", "Xbot.glb"]


# --- Draco -----------------------------------------------------------------------------------------
@needs_draco
@pytest.mark.parametrize("name", REAL)
def test_draco_real_character_round_trip(name, tmp_path):
    src = realdata_file(name)
    info = draco_glb(src, tmp_path / "draco.glb", bits=14)
    ratios = compare_draco(src, tmp_path / "draco.glb", info)
    assert max(ratios) > 0.4  # it did quantize (the bound itself is checked in compare_draco)
    print(f"{name}: Draco 14-bit max per-axis error {max(ratios):.4f} steps (step {info[0]['step']:.3g})")


@needs_draco
def test_draco_synthetic_grid_and_required_extension(tmp_path):
    grid_glb(tmp_path / "grid.glb")
    info = draco_glb(tmp_path / "grid.glb", tmp_path / "draco.glb", bits=11)
    doc, _ = read_glb(tmp_path / "draco.glb")
    assert doc["extensionsRequired"] == ["KHR_draco_mesh_compression"]
    assert max(compare_draco(tmp_path / "grid.glb", tmp_path / "draco.glb", info)) > 0.4


@needs_draco
def test_draco_without_dracopy_names_file_primitive_and_package(tmp_path, monkeypatch):
    grid_glb(tmp_path / "grid.glb")
    draco_glb(tmp_path / "grid.glb", tmp_path / "draco.glb")
    monkeypatch.setitem(sys.modules, "DracoPy", None)  # `import DracoPy` now raises ImportError
    with pytest.raises(UnsupportedAssetError) as e:
        load_character(tmp_path / "draco.glb")
    msg = str(e.value)
    assert str(tmp_path / "draco.glb") in msg and "meshes[0].primitives[0]" in msg and "pip install DracoPy" in msg
    assert load_character(tmp_path / "grid.glb").n_joints == 2  # uncompressed files need no DracoPy
    code = ("import sys; sys.modules['DracoPy'] = None; import datagen.assets.gltf, datagen.assets.gltf_codecs; "
            "print('ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "ok"


# --- meshopt ---------------------------------------------------------------------------------------
@needs_meshopt
@pytest.mark.parametrize("name", REAL)
def test_meshopt_real_character_is_exact(name, tmp_path):
    src = realdata_file(name)
    meshopt_glb(src, tmp_path / "m.glb")
    doc, _ = read_glb(tmp_path / "m.glb")
    assert doc["buffers"][1]["extensions"]["EXT_meshopt_compression"]["fallback"] is True
    orig, m = load_character(src), load_character(tmp_path / "m.glb")
    same_skeleton(orig, m)
    for field in ("vertices", "skin_joints", "skin_weights", "bind_global", "inverse_bind", "base"):
        np.testing.assert_array_equal(getattr(m, field), getattr(orig, field), err_msg=field)
    # the triangle codec keeps the triangles and their order, not which corner comes first
    np.testing.assert_array_equal(min_first(m.faces), min_first(orig.faces))


@needs_meshopt
def test_meshopt_filters_on_positions_and_animation(tmp_path):
    """EXPONENTIAL positions (16-bit mantissas), QUATERNION rotations and EXPONENTIAL translations
    of CesiumMan's clip: the mesh within the mantissa step, the clip within the quaternion step."""
    src = realdata_file("CesiumMan.glb")
    meshopt_glb(src, tmp_path / "m.glb", position_filter="EXPONENTIAL", exp_bits=16, animations=True)
    doc, b = read_glb(src)
    exps = {}
    for mi in skinned_meshes(doc):  # SharedVector: one exponent per vertex, set by its largest coordinate
        for p in doc["meshes"][mi]["primitives"]:
            raw = plain(doc, b, p["attributes"]["POSITION"]).astype(np.float64)
            exps[mi] = 2.0 ** (np.floor(np.log2(np.abs(raw).max())) + 1 - 15)  # 2^e of the largest: a mantissa step
    ratios = compare_positions(src, tmp_path / "m.glb", {mi: [2 * e] * 3 for mi, e in exps.items()})
    print(f"CesiumMan: meshopt EXPONENTIAL(16) max error {max(ratios):.4f} of two mantissa steps")
    times = np.linspace(0.0, 1.9, 12)
    a, c = sample_clip(src, None, times=times), sample_clip(tmp_path / "m.glb", None, times=times)
    assert a.file.joint_names == c.file.joint_names
    diag = float(np.linalg.norm(np.ptp(load_character(src).vertices, axis=0)))
    err = np.abs(a.world[..., :3, 3] - c.world[..., :3, 3]).max()
    rot = np.abs(a.world[..., :3, :3] - c.world[..., :3, :3]).max()
    # 16-bit quaternions: each joint's rotation is off by ~1/32767 rad, added up along a chain of
    # about 10 joints; 20-bit translations add little
    assert rot <= 10 / 32767 and err <= 10 / 32767 * diag, (rot, err)
    print(f"CesiumMan clip: max rotation entry error {rot:.2e}, joint position error {err:.2e} (diag {diag:.2f})")


@needs_meshopt
def test_meshopt_synthetic_grid(tmp_path):
    grid_glb(tmp_path / "grid.glb")
    meshopt_glb(tmp_path / "grid.glb", tmp_path / "m.glb")
    a, m = load_character(tmp_path / "grid.glb"), load_character(tmp_path / "m.glb")
    np.testing.assert_array_equal(m.vertices, a.vertices)
    np.testing.assert_array_equal(min_first(m.faces), min_first(a.faces))
    np.testing.assert_array_equal(m.skin_weights, a.skin_weights)


# --- KHR_mesh_quantization -------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["CesiumMan.glb", "Xbot.glb", "RobotExpressive.glb"])
def test_mesh_quantization_real_character(name, tmp_path):
    src = realdata_file(name)
    steps = quantized_glb(src, tmp_path / "q.glb")
    ratios = compare_positions(src, tmp_path / "q.glb", steps)
    assert max(ratios) > 0.4  # it did quantize (the bound itself is checked in compare_positions)
    print(f"{name}: KHR_mesh_quantization max error {max(ratios):.4f} of a step (int16 / uint16)")


def test_mesh_quantization_synthetic_and_undeclared(tmp_path):
    grid_glb(tmp_path / "grid.glb")
    steps = quantized_glb(tmp_path / "grid.glb", tmp_path / "q.glb")
    assert max(compare_positions(tmp_path / "grid.glb", tmp_path / "q.glb", steps)) > 0.4
    quantized_glb(tmp_path / "grid.glb", tmp_path / "undeclared.glb", declare=False)
    with pytest.raises(AssetFormatError, match=r"POSITION\) has componentType 5122.*KHR_mesh_quantization"):
        load_character(tmp_path / "undeclared.glb")
    doc, b = read_glb(tmp_path / "q.glb")  # unsigned int positions are never allowed
    doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"]]["componentType"] = 5125
    write_glb(tmp_path / "u32.glb", doc, b)
    with pytest.raises(AssetFormatError, match="componentType 5125"):
        load_character(tmp_path / "u32.glb")


# --- the meshopt decoder itself --------------------------------------------------------------------
def test_spec_sentinel_example():
    """The 4-bit sentinel example of the spec (Appendix A, mode 0), as byte 0 of 16 elements."""
    group = bytes([0x17, 0x5F, 0xF0, 0xBC, 0x77, 0xA9, 0x21, 0x00, 0x34, 0xB5])
    stream = bytes([0xA0, 0b10]) + group + bytes([0, 0, 0]) + bytes(32)  # byte 0: mode 2; bytes 1-3: mode 0
    rows = gc.decode_vertex_buffer(stream, 16, 4)
    deltas = [-1, -4, -3, 26, -91, 0, -6, 6, -4, -4, 5, -5, 1, -1, 0, 0]
    assert rows[:, 0].tolist() == (np.cumsum(deltas) % 256).tolist() and not rows[:, 1:].any()


# byte vectors of meshoptimizer's decoder tests (js/meshopt_decoder.test.js, meshoptimizer 1.3)
VERTEX_V0 = bytes([
    0xa0, 0x01, 0x3f, 0x00, 0x00, 0x00, 0x58, 0x57, 0x58, 0x01, 0x26, 0x00, 0x00, 0x00, 0x01, 0x0c, 0x00, 0x00, 0x00, 0x58,
    0x01, 0x08, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x01, 0x3f, 0x00, 0x00, 0x00, 0x17, 0x18, 0x17, 0x01, 0x26, 0x00,
    0x00, 0x00, 0x01, 0x0c, 0x00, 0x00, 0x00, 0x17, 0x01, 0x08, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
    0x00, 0x00, 0x00, 0x00, 0x00])
VERTEX_V0_ROWS = [0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 44, 1, 0, 0, 0, 0, 0, 0, 244, 1, 0, 0, 0, 0, 44, 1, 0, 0, 0, 0, 0, 0,
                  244, 1, 44, 1, 44, 1, 0, 0, 0, 0, 244, 1, 244, 1]
VERTEX_MORE = bytes([
    0xa0, 0x00, 0x01, 0x2a, 0xaa, 0xaa, 0xaa, 0x02, 0x04, 0x44, 0x44, 0x44, 0x44, 0x44, 0x44, 0x44, 0x03, 0x00, 0x10, 0x10,
    0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
    0x00, 0x00, 0x00, 0x00, 0x00])
VERTEX_MORE_ROWS = [0, 0, 0, 0, 0, 1, 2, 8, 0, 2, 4, 16, 0, 3, 6, 24, 0, 4, 8, 32, 0, 5, 10, 40, 0, 6, 12, 48, 0, 7, 14, 56,
                    0, 8, 16, 64, 0, 9, 18, 72, 0, 10, 20, 80, 0, 11, 22, 88, 0, 12, 24, 96, 0, 13, 26, 104, 0, 14, 28, 112,
                    0, 15, 30, 120]
VERTEX_MODE2 = bytes([
    0xa0, 0x02, 0x08, 0x88, 0x88, 0x88, 0x88, 0x88, 0x88, 0x88, 0x02, 0x0a, 0xaa, 0xaa, 0xaa, 0xaa, 0xaa, 0xaa, 0xaa, 0x02,
    0x0c, 0xcc, 0xcc, 0xcc, 0xcc, 0xcc, 0xcc, 0xcc, 0x02, 0x0e, 0xee, 0xee, 0xee, 0xee, 0xee, 0xee, 0xee, 0x00, 0x00, 0x00,
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00])
VERTEX_MODE2_ROWS = [0, 0, 0, 0, 4, 5, 6, 7, 8, 10, 12, 14, 12, 15, 18, 21, 16, 20, 24, 28, 20, 25, 30, 35, 24, 30, 36, 42,
                     28, 35, 42, 49, 32, 40, 48, 56, 36, 45, 54, 63, 40, 50, 60, 70, 44, 55, 66, 77, 48, 60, 72, 84, 52,
                     65, 78, 91, 56, 70, 84, 98, 60, 75, 90, 105]
TRIANGLES = [
    (bytes([0xe1, 0xf0, 0x10, 0xfe, 0x1f, 0x3d, 0x00, 0x0a, 0x00, 0x76, 0x87, 0x56, 0x67, 0x78, 0xa9, 0x86, 0x65, 0x89,
            0x68, 0x98, 0x01, 0x69, 0x00, 0x00]), [0, 1, 2, 2, 1, 3, 0, 1, 2, 2, 1, 5, 2, 1, 4]),
    (bytes([0xe1, 0xf0, 0x10, 0xfe, 0xff, 0xf0, 0x0c, 0xff, 0x02, 0x02, 0x02, 0x00, 0x76, 0x87, 0x56, 0x67, 0x78, 0xa9,
            0x86, 0x65, 0x89, 0x68, 0x98, 0x01, 0x69, 0x00, 0x00]), [0, 1, 2, 2, 1, 3, 4, 6, 5, 7, 8, 9]),
    (bytes([0xe1, 0xf0, 0x20, 0x30, 0x40, 0x00, 0x76, 0x87, 0x56, 0x67, 0x78, 0xa9, 0x86, 0x65, 0x89, 0x68, 0x98, 0x01,
            0x69, 0x00, 0x00]), [0, 1, 2, 1, 0, 3, 2, 1, 4, 0, 2, 5]),
]
SEQUENCE = (bytes([0xd1, 0x00, 0x04, 0xcd, 0x01, 0x04, 0x07, 0x98, 0x1f, 0x00, 0x00, 0x00, 0x00]), [0, 1, 51, 2, 49, 1000])
FILTER_EXP = bytes([
    0xa0, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x03, 0x00, 0x00,
    0xff, 0xf7, 0xff, 0xff, 0x02, 0xff, 0xff, 0x7f, 0xfe])
FILTER_OCT8 = bytes([
    0xa0, 0x01, 0x07, 0x00, 0x00, 0x00, 0x1e, 0x01, 0x3f, 0x00, 0x00, 0x00, 0x8b, 0x8c, 0xfd, 0x00, 0x01, 0x26, 0x00, 0x00,
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x01, 0x7f, 0x00])
FILTER_12 = bytes([  # the oct12 and quat12 streams differ in two bytes
    0xa0, 0x01, 0x0f, 0x00, 0x00, 0x00, 0x3d, 0x5a, 0x01, 0x0f, 0x00, 0x00, 0x00, 0x0e, 0x0d, 0x01, 0x3f, 0x00, 0x00, 0x00,
    0x9a, 0x99, 0x26, 0x01, 0x3f, 0x00, 0x00, 0x00, 0x0e, 0x0d, 0x0a, 0x00, 0x00, 0x01, 0x26, 0x00, 0x00, 0x00, 0x00, 0x00,
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
    0x00, 0x00, 0x00, 0x00, 0x00, 0x01, 0x00, 0xff, 0x07, 0x00, 0x00])


def test_reference_byte_vectors():
    assert gc.decode_vertex_buffer(VERTEX_V0, 4, 12).reshape(-1).tolist() == VERTEX_V0_ROWS
    assert gc.decode_vertex_buffer(VERTEX_MORE, 16, 4).reshape(-1).tolist() == VERTEX_MORE_ROWS
    assert gc.decode_vertex_buffer(VERTEX_MODE2, 16, 4).reshape(-1).tolist() == VERTEX_MODE2_ROWS
    for data, want in TRIANGLES:
        assert gc.decode_index_buffer(data, len(want)).tolist() == want
        assert np.frombuffer(gc.decode_meshopt(data, len(want), 2, "TRIANGLES"), "<u2").tolist() == want
    assert gc.decode_index_sequence(*SEQUENCE[:1], len(SEQUENCE[1])).tolist() == SEQUENCE[1]
    out = np.frombuffer(gc.decode_meshopt(FILTER_EXP, 1, 16, "ATTRIBUTES", "EXPONENTIAL"), "<u4")
    assert out.tolist() == [0, 0x3FC00000, 0xC2100000, 0x49FFFFFE]
    out = np.frombuffer(gc.decode_meshopt(FILTER_OCT8, 4, 4, "ATTRIBUTES", "OCTAHEDRAL"), np.uint8)
    assert out.tolist() == [0, 1, 127, 0, 0, 159, 82, 1, 255, 1, 127, 0, 1, 130, 241, 1]
    out = np.frombuffer(gc.decode_meshopt(FILTER_12, 4, 8, "ATTRIBUTES", "OCTAHEDRAL"), "<u2")
    assert out.tolist() == [0, 16, 32767, 0, 0, 32621, 3088, 1, 32764, 16, 471, 0, 307, 28541, 16093, 1]
    quat = bytearray(FILTER_12)
    quat[34], quat[-4:] = 0x2A, bytes([0x00, 0x00, 0xFC, 0x07])
    out = np.frombuffer(gc.decode_meshopt(bytes(quat), 4, 8, "ATTRIBUTES", "QUATERNION"), "<u2")
    assert out.tolist() == [32767, 0, 11, 0, 0, 25013, 0, 21166, 11, 0, 23504, 22830, 158, 14715, 0, 29277]


@needs_meshopt
def test_decoder_matches_reference_decoder():
    """Random streams of every mode through meshoptimizer's encoder: byte for byte its decoder's
    output (filters within the spec's one unit in the last place)."""
    rng = np.random.default_rng(7)
    for it in range(120):
        stride = int(rng.choice([4, 8, 12, 16, 20, 36, 64, 132, 256]))
        count = int(rng.integers(1, 1100))
        kind = it % 3
        if kind == 0:
            rows = rng.integers(0, 256, (count, stride)).astype(np.uint8)
        elif kind == 1:
            rows = np.cumsum(rng.integers(-3, 4, (count, stride)), axis=0).astype(np.uint8)
        else:
            rows = (np.arange(count)[:, None] * rng.integers(0, 9, stride)).astype(np.uint8)
        enc = meshopt.encode_gltf_buffer(rows, "ATTRIBUTES")
        ref = meshopt.decode_gltf_buffer(enc, count, stride, "ATTRIBUTES")
        assert gc.decode_meshopt(enc, count, stride, "ATTRIBUTES") == ref.tobytes() == rows.tobytes()
        assert len(enc) >= gc.meshopt_min_length("ATTRIBUTES", count, stride)
    for stride in (4, 12, 64, 256):  # all-zero rows take exactly the fewest bytes
        for count in (1, 15, 16, 17, 255, 256, 257, 1000):
            enc = meshopt.encode_gltf_buffer(np.zeros((count, stride), np.uint8), "ATTRIBUTES")
            assert len(enc) == gc.meshopt_min_length("ATTRIBUTES", count, stride), (stride, count)
    for it in range(60):
        nv, nt = int(rng.integers(3, 70000 if it % 10 == 0 else 400)), int(rng.integers(1, 700))
        idx = rng.integers(0, nv, nt * 3).astype(np.uint32)
        if it % 2:
            idx = meshopt.reorder_mesh(idx, triangles=True, optsize=bool(it % 4 == 1))[0]
        for mode in ("TRIANGLES", "INDICES"):
            enc = meshopt.encode_gltf_buffer(idx, mode)
            assert len(enc) >= gc.meshopt_min_length(mode, idx.size, 4)
            for size in (2, 4):
                ref = meshopt.decode_gltf_buffer(enc, idx.size, size, mode)
                assert gc.decode_meshopt(enc, idx.size, size, mode) == ref.tobytes(), (it, mode, size)
    n = 400
    v = rng.normal(size=(n, 4)).astype(np.float32)
    v[:, :3] /= np.linalg.norm(v[:, :3], axis=1, keepdims=True)
    cases = [("OCTAHEDRAL", s, meshopt.encode_filter_oct(v, s, bits), "i1" if s == 4 else "<i2")
             for s, bits in ((4, 8), (4, 5), (8, 12), (8, 16))]
    q = v / np.linalg.norm(v, axis=1, keepdims=True)
    cases += [("QUATERNION", 8, meshopt.encode_filter_quat(q, 8, bits), "<i2") for bits in (6, 12, 16)]
    x = (rng.normal(size=(n, 3)) * 10.0 ** rng.integers(-6, 6, (n, 1))).astype(np.float32)
    cases += [("EXPONENTIAL", 12, meshopt.encode_filter_exp(x, bits, mode), None)
              for bits, mode in ((8, "Separate"), (15, "SharedVector"), (23, "SharedComponent"), (12, "Clamped"))]
    for filt, stride, rows, dt in cases:
        enc = meshopt.encode_gltf_buffer(rows, "ATTRIBUTES")
        ref = meshopt.decode_gltf_buffer(enc, n, stride, "ATTRIBUTES", filt)
        mine = np.frombuffer(gc.decode_meshopt(enc, n, stride, "ATTRIBUTES", filt), np.uint8).reshape(n, stride)
        if dt is None:  # exponential: exact
            assert np.array_equal(mine, ref), filt
        else:
            assert np.abs(mine.view(dt).astype(int) - ref.view(dt).astype(int)).max() <= 1, (filt, stride)


# --- hostile compressed data -----------------------------------------------------------------------
@functools.lru_cache(maxsize=None)
def _compressed_grid() -> dict:
    """The grid, Draco- and (with meshopt) meshopt-compressed: {kind: (doc, bin)}."""
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        grid_glb(d / "grid.glb")
        out = {}
        if DracoPy is not None:
            draco_glb(d / "grid.glb", d / "draco.glb")
            out["draco"] = read_glb(d / "draco.glb")
        if meshopt is not None:
            meshopt_glb(d / "grid.glb", d / "meshopt.glb")
            out["meshopt"] = read_glb(d / "meshopt.glb")
    return out


@pytest.fixture
def compressed() -> dict:
    return _compressed_grid()


def _draco_ext(doc):
    return doc["meshes"][0]["primitives"][0]["extensions"]["KHR_draco_mesh_compression"]


def _position_view(doc):
    prim = doc["meshes"][0]["primitives"][0]
    return doc["bufferViews"][doc["accessors"][prim["attributes"]["POSITION"]]["bufferView"]]


def _fails(tmp_path, doc, b, *words, cls=AssetFormatError):
    path = tmp_path / "bad.glb"
    write_glb(path, doc, b)
    with pytest.raises(cls) as e:
        load_character(path)
    assert str(path) in str(e.value)
    for w in words:
        assert w in str(e.value), str(e.value)
    return str(e.value)


@needs_draco
def test_draco_hostile(compressed, tmp_path):
    base, b = compressed["draco"]
    prim = "meshes[0].primitives[0] KHR_draco_mesh_compression"
    view = base["bufferViews"][_draco_ext(base)["bufferView"]]
    for length in (0, 1, 40, view["byteLength"] // 2, view["byteLength"] - 1):  # truncated
        doc = copy.deepcopy(base)
        doc["bufferViews"][_draco_ext(doc)["bufferView"]]["byteLength"] = length
        _fails(tmp_path, doc, b, prim)
    doc = copy.deepcopy(base)  # corrupted header
    bb = bytearray(b)
    bb[view["byteOffset"]:view["byteOffset"] + 5] = b"DRACX"
    _fails(tmp_path, doc, bytes(bb), prim, "does not decode")
    doc = copy.deepcopy(base)  # the view past its buffer
    doc["bufferViews"][_draco_ext(doc)["bufferView"]]["byteLength"] = len(b) + 1
    _fails(tmp_path, doc, b, "inside the buffer")
    for name in ("POSITION", "WEIGHTS_0"):  # an accessor claims more than is decoded
        doc = copy.deepcopy(base)
        doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"][name]]["count"] += 1
        _fails(tmp_path, doc, b, prim, name, "its accessor says")
    doc = copy.deepcopy(base)
    doc["accessors"][doc["meshes"][0]["primitives"][0]["indices"]]["count"] += 3
    _fails(tmp_path, doc, b, prim, "indices accessor's count")
    doc = copy.deepcopy(base)
    _draco_ext(doc)["attributes"]["JOINTS_0"] = 99
    _fails(tmp_path, doc, b, prim, "unique ids")
    doc = copy.deepcopy(base)  # a float accessor for integer data
    doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"]["JOINTS_0"]]["componentType"] = 5126
    _fails(tmp_path, doc, b, prim, "JOINTS_0 decodes to uint")
    doc = copy.deepcopy(base)  # a huge claim is refused before anything is decoded or allocated
    doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"]]["count"] = 10 ** 9
    assert _peak_bytes(lambda: _fails(tmp_path, doc, b, prim, "at most")) < 16 << 20


@needs_meshopt
def test_meshopt_hostile(compressed, tmp_path):
    base, b = compressed["meshopt"]
    prim = "meshes[0].primitives[0] POSITION"

    def case():
        doc = copy.deepcopy(base)
        return doc, _position_view(doc), _position_view(doc)["extensions"]["EXT_meshopt_compression"]
    doc, view, ext = case()
    for length in (0, 1, ext["byteLength"] // 2, ext["byteLength"] - 1):  # truncated
        ext["byteLength"] = length
        _fails(tmp_path, doc, b, prim, "EXT_meshopt_compression")
    doc, view, ext = case()  # corrupted: the header byte
    bb = bytearray(b)
    bb[ext["byteOffset"]] = 0xA1
    _fails(tmp_path, doc, bytes(bb), prim, "version 1")
    doc, view, ext = case()
    ext["byteOffset"] = len(b) - 10
    _fails(tmp_path, doc, b, "inside the buffer")
    doc, view, ext = case()  # more elements than the stream holds
    ext["count"] *= 2
    view["byteLength"] = ext["count"] * ext["byteStride"]
    _fails(tmp_path, doc, b, prim)
    doc, view, ext = case()  # the accessor reads past what is decoded
    doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"]]["count"] += 1
    _fails(tmp_path, doc, b, prim, "need")
    doc, view, ext = case()
    ext["count"] += 1
    _fails(tmp_path, doc, b, prim, "byteLength is")  # count * stride disagrees with the view
    for stride in (0, 6, 260, 2 ** 40):
        doc, view, ext = case()
        ext["byteStride"], view["byteLength"] = stride, stride * ext["count"]
        view.pop("byteStride")
        _fails(tmp_path, doc, b, prim, "byteStride")
    for key, value, word in (("mode", "LINES", "mode"), ("filter", "ZIP", "filter"),
                             ("filter", "QUATERNION", "filter")):
        doc, view, ext = case()
        ext[key] = value
        _fails(tmp_path, doc, b, prim, word)
    for count, stride in ((10 ** 9, 12), (2 ** 25, 256)):  # huge count * byteStride: refused, not allocated
        doc, view, ext = case()
        ext["count"], ext["byteStride"], view["byteLength"] = count, stride, count * stride
        view.pop("byteStride")
        assert _peak_bytes(lambda: _fails(tmp_path, doc, b, prim, "at most")) < 16 << 20
    doc, view, ext = case()  # a big count within the limit, in a stream far too short for it
    ext["count"], view["byteLength"] = 2 ** 20, 2 ** 20 * 12
    _fails(tmp_path, doc, b, prim, "cannot hold")


def _mutate(data: bytearray, ops) -> bytearray:
    for kind, pos, value in ops:
        pos %= max(len(data), 1)
        if kind == "set" and data:
            data[pos] = value
        elif kind == "xor" and data:
            data[pos] ^= 1 << (value % 8)
        elif kind == "insert":
            data[pos:pos] = bytes([value])
        elif kind == "delete":
            del data[pos:pos + 1 + value % 8]
    return data


_OPS = st.lists(st.tuples(st.sampled_from(["set", "xor", "insert", "delete"]), st.integers(0, 1 << 16),
                          st.integers(0, 255)), min_size=0, max_size=6)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(kind=st.sampled_from(["draco", "meshopt-position", "meshopt-indices", "meshopt-weights"]), ops=_OPS,
       cut=st.integers(0, 64), count=st.sampled_from([0, 0, 0, 1, 16, 255, 10 ** 6]))
def test_fuzz_compressed_views(kind, ops, cut, count):
    """Mutated compressed bytes, a truncated range, an accessor count larger than what is
    decoded: the reader raises an AssetError naming the file, or reads a character whose arrays
    agree. Unmutated bytes that are truncated (meshopt) or whose accessor asks for more elements
    are always an AssetFormatError."""
    compressed = _compressed_grid()
    if ("draco" if kind == "draco" else "meshopt") not in compressed:
        return
    doc, b = compressed["draco" if kind == "draco" else "meshopt"]
    doc = copy.deepcopy(doc)
    prim = doc["meshes"][0]["primitives"][0]
    name = {"draco": "POSITION", "meshopt-position": "POSITION", "meshopt-weights": "WEIGHTS_0"}.get(kind)
    acc = doc["accessors"][prim["attributes"][name] if name else prim["indices"]]
    acc["count"] += count
    if kind == "draco":
        where = doc["bufferViews"][_draco_ext(doc)["bufferView"]]
    else:
        where = doc["bufferViews"][acc["bufferView"]]["extensions"]["EXT_meshopt_compression"]
    start, n = where["byteOffset"], where["byteLength"]
    blob = _mutate(bytearray(b[start:start + n]), ops)
    blob = blob[:max(len(blob) - cut, 0)]
    where["byteLength"] = len(blob)
    must_fail = not ops and (count or (cut and kind != "draco"))
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "fuzz.glb"
        write_glb(path, doc, b[:start] + bytes(blob) + b[start + n:])
        try:
            c = load_character(path)
        except AssetError as e:
            assert str(path) in str(e) and e.reason
            assert isinstance(e, AssetFormatError) or not must_fail, e
            return
    assert not must_fail, "loaded"
    assert c.vertices.shape[1] == 3 and np.isfinite(c.vertices).all()
    assert c.faces.min() >= 0 and c.faces.max() < len(c.vertices)
    np.testing.assert_allclose(c.skin_weights.sum(axis=1), 1.0, atol=1e-6)
