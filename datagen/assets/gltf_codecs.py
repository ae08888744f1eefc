"""Decoders of compressed glTF geometry: small pure functions on bytes and arrays.

``EXT_meshopt_compression`` is decoded here in numpy, from the bitstreams of the extension's
specification (KhronosGroup/glTF, ``extensions/2.0/Vendor/EXT_meshopt_compression``): Appendix A,
mode ``ATTRIBUTES`` (header ``0xa0``), ``TRIANGLES`` (``0xe1``) and ``INDICES`` (``0xd1``), and
Appendix B, the filters ``OCTAHEDRAL``, ``QUATERNION`` and ``EXPONENTIAL``. The tests check it
byte for byte against meshoptimizer's reference decoder (the ``meshopt`` package, a dev
dependency) and against the reference implementation's published byte vectors (the filters to
the spec's one unit in the last place: the reference's SIMD path rounds differently). Attribute
decoding walks the stream once per group of 16 elements in Python and decodes the groups with
numpy (about 10 MB of output a second; a decoded view takes about 2.5 times its size while it is
decoded); triangle and index decoding walk one triangle / index at a time (a few hundred
thousand a second).

``KHR_draco_mesh_compression`` is decoded with DracoPy, imported when a Draco primitive is read,
so this module (and the package) imports without it.

Untrusted input: every size a decoder writes is checked before anything is allocated: the
decoded size against ``max_bytes``, and the claimed element count against the fewest bytes a
valid stream of that many elements takes (so a small file cannot ask for a large buffer).
Malformed data raises ``CodecError`` (a ``ValueError``) naming the bad value and what was
expected; ``gltf.py`` turns it into an ``AssetFormatError`` naming the file and the primitive.
"""

from __future__ import annotations

from array import array
from itertools import repeat
from typing import NamedTuple

import numpy as np

MESHOPT_MODES = ("ATTRIBUTES", "TRIANGLES", "INDICES")
MESHOPT_FILTERS = ("NONE", "OCTAHEDRAL", "QUATERNION", "EXPONENTIAL")
#: the most bytes one decoded bufferView may have (the same bound as an accessor without a view)
MAX_DECODED_BYTES = 256 << 20

_VERTEX_HEADER, _TRIANGLE_HEADER, _SEQUENCE_HEADER = 0xA0, 0xE1, 0xD1
_VERTEX_TAIL_MIN = 32  # the attribute stream's tail: the baseline element, zero-padded in front to 32 bytes
_TRIANGLE_TAIL = 16  # the triangle stream's codeaux table
_SEQUENCE_TAIL = 4

# sentinels (all bits set) in one byte of 2-bit / 4-bit deltas: how many extra bytes a group reads
_SENTINELS2 = np.array([sum(((b >> s) & 3) == 3 for s in (0, 2, 4, 6)) for b in range(256)], np.int64)
_SENTINELS4 = np.array([sum(((b >> s) & 15) == 15 for s in (0, 4)) for b in range(256)], np.int64)
_SENTINEL_COUNTS2, _SENTINEL_COUNTS4 = _SENTINELS2.tolist(), _SENTINELS4.tolist()
_GROUP_CHUNK = 1 << 16  # groups decoded at a time (bounds the index temporaries to ~8 MiB)


class CodecError(ValueError):
    """Compressed data (or its description) that does not decode; the message says why."""


class MissingCodecError(CodecError):
    """The package that decodes this compression is not installed; the message names it."""


# --- EXT_meshopt_compression -------------------------------------------------------------------
def meshopt_min_length(mode: str, count: int, stride: int) -> int:
    """The fewest bytes a valid ``mode`` stream of ``count`` elements of ``stride`` bytes takes.

    ATTRIBUTES: header byte, 2 header bits per group of 16 elements per byte of the element
    (rounded up to bytes per attribute block), the tail; TRIANGLES: header, a code byte per
    triangle, the 16-byte table; INDICES: header, a byte per index, 4 tail bytes.
    """
    if mode == "ATTRIBUTES":
        per = _block_elements(stride)
        full, rest = divmod(count, per)
        header = lambda n: ((n + 15) // 16 + 3) // 4  # noqa: E731  header bytes of one data block
        return 1 + stride * (full * header(per) + (header(rest) if rest else 0)) + max(stride, _VERTEX_TAIL_MIN)
    if mode == "TRIANGLES":
        return 1 + count // 3 + _TRIANGLE_TAIL
    return 1 + count + _SEQUENCE_TAIL


def check_meshopt(count, stride, mode, filter_, length: int, max_bytes: int = MAX_DECODED_BYTES) -> None:
    """Check an ``EXT_meshopt_compression`` description before decoding (spec, "JSON schema updates").

    ``length`` is the compressed byte count; ``count * stride`` must be at most ``max_bytes`` and
    ``length`` at least ``meshopt_min_length``. Raises ``CodecError``.
    """
    for name, v in (("count", count), ("byteStride", stride)):
        if not isinstance(v, int) or isinstance(v, bool) or v < 0:
            raise CodecError(f"{name} is {v!r}; expected an integer >= 0")
    if mode not in MESHOPT_MODES:
        raise CodecError(f"mode is {mode!r}; expected one of {', '.join(MESHOPT_MODES)}")
    if filter_ not in MESHOPT_FILTERS:
        raise CodecError(f"filter is {filter_!r}; expected one of {', '.join(MESHOPT_FILTERS)}")
    if mode == "ATTRIBUTES":
        if not (4 <= stride <= 256 and stride % 4 == 0):
            raise CodecError(f"byteStride is {stride} for mode ATTRIBUTES; expected a multiple of 4 in 4..256")
        need = {"OCTAHEDRAL": (4, 8), "QUATERNION": (8,)}.get(filter_)
        if need is not None and stride not in need:
            raise CodecError(f"byteStride is {stride} for filter {filter_}; expected {' or '.join(map(str, need))}")
    else:
        if stride not in (2, 4):
            raise CodecError(f"byteStride is {stride} for mode {mode}; expected 2 or 4")
        if filter_ != "NONE":
            raise CodecError(f"filter is {filter_} for mode {mode}; expected NONE")
        if mode == "TRIANGLES" and count % 3:
            raise CodecError(f"count is {count} for mode TRIANGLES; expected a multiple of 3")
    if count * stride > max_bytes:
        raise CodecError(f"count {count} x byteStride {stride} = {count * stride} decoded bytes; "
                         f"at most {max_bytes} allowed")
    least = meshopt_min_length(mode, count, stride)
    if length < least:
        raise CodecError(f"{length} compressed bytes cannot hold {count} elements of {stride} bytes in mode {mode}: "
                         f"a valid stream has at least {least}")


def decode_meshopt(data: bytes, count: int, stride: int, mode: str, filter_: str = "NONE",
                   max_bytes: int = MAX_DECODED_BYTES) -> memoryview:
    """Decode one ``EXT_meshopt_compression`` bufferView -> its ``count * stride`` plain bytes
    (a read-only byte memoryview of the decoded array: no copy).

    data : the compressed bytes (the extension's byteOffset / byteLength range)
    """
    check_meshopt(count, stride, mode, filter_, len(data), max_bytes)
    if mode == "ATTRIBUTES":
        rows = decode_vertex_buffer(data, count, stride)
        if filter_ == "OCTAHEDRAL":
            rows = filter_octahedral(rows)
        elif filter_ == "QUATERNION":
            rows = filter_quaternion(rows)
        elif filter_ == "EXPONENTIAL":
            rows = filter_exponential(rows)
        out = rows.reshape(-1)
    else:
        idx = decode_index_buffer(data, count) if mode == "TRIANGLES" else decode_index_sequence(data, count)
        out = idx.astype("<u2" if stride == 2 else "<u4").view(np.uint8)  # 2-byte indices keep their low 16 bits
    out.flags.writeable = False
    return memoryview(out)


def _block_elements(stride: int) -> int:
    """Elements per attribute block (spec: ``min((8192 / byteStride) & ~15, 256)``)."""
    return min((8192 // stride) & ~15, 256)


def decode_vertex_buffer(data: bytes, count: int, stride: int) -> np.ndarray:
    """Mode ATTRIBUTES (header ``0xa0``) -> rows : (count, stride) uint8.

    Each attribute block holds ``stride`` data blocks (one per byte of the element): 2 header
    bits per group of 16 elements (0: zero deltas, 1: 2-bit, 2: 4-bit sentinel coding, 3: raw
    bytes), then the groups; the zigzag byte deltas chain from the tail's baseline element.
    """
    if not 4 <= stride <= 256 or stride % 4:
        raise CodecError(f"byteStride {stride}; expected a multiple of 4 in 4..256")
    n = len(data)
    if n < meshopt_min_length("ATTRIBUTES", count, stride):
        raise CodecError(f"{n} bytes cannot hold {count} elements of {stride} bytes")
    if data[0] != _VERTEX_HEADER:
        hint = " (version 1, which EXT_meshopt_compression does not allow)" if data[0] == 0xA1 else ""
        raise CodecError(f"attribute stream header is {data[0]:#04x}{hint}; expected 0xa0")
    end = n - max(stride, _VERTEX_TAIL_MIN)  # the block data ends where the tail starts
    raw = np.frombuffer(data, np.uint8)
    baseline = raw[n - stride:]
    s2, s4 = _SENTINEL_COUNTS2, _SENTINEL_COUNTS4
    per = _block_elements(stride)
    modes, offsets = bytearray(), array("I" if n < 1 << 32 else "q")  # per group: its mode and first byte
    p = 1
    for start in range(0, count, per):
        groups = (min(per, count - start) + 15) // 16
        hb = (groups + 3) // 4
        for k in range(stride):
            h, p = p, p + hb
            if p > end:
                raise CodecError(f"attribute data ends inside the header bits of byte {k} of the block at element "
                                 f"{start} (byte {h} of {end})")
            if not any(data[h:p]):  # every group of this byte: zero deltas, no data
                modes.extend(bytes(groups))
                offsets.extend(repeat(p, groups))
                continue
            for g in range(groups):
                m = (data[h + (g >> 2)] >> ((g & 3) << 1)) & 3
                if m == 1:  # 16 2-bit deltas, then a byte for each sentinel
                    size = 4 + (s2[data[p]] + s2[data[p + 1]] + s2[data[p + 2]] + s2[data[p + 3]]
                                if p + 4 <= end else 0)
                elif m == 2:  # 16 4-bit deltas, then a byte for each sentinel
                    size = 8 + (sum(s4[x] for x in data[p:p + 8]) if p + 8 <= end else 0)
                else:
                    size = 16 if m == 3 else 0
                if p + size > end:
                    raise CodecError(f"attribute data ends inside group {g} of byte {k} of the block at element "
                                     f"{start} (it needs bytes {p}..{p + size}, the data ends at {end})")
                modes.append(m)
                offsets.append(p)
                p += size
    if p != end:
        raise CodecError(f"attribute data is {end - p} bytes longer than its {count} elements take "
                         f"(the blocks end at byte {p}, the tail starts at {end})")
    # the deltas of every group into (count rounded up to 16, stride); only the last block is short
    rows = np.zeros(((count + 15) // 16 * 16, stride), np.uint8)
    modes_a = np.frombuffer(modes, np.uint8)
    offsets_a = np.frombuffer(offsets, np.uint32 if offsets.typecode == "I" else np.int64)
    j = np.arange(16)
    for a in range(0, len(modes_a), _GROUP_CHUNK):
        i = np.arange(a, min(a + _GROUP_CHUNK, len(modes_a)), dtype=np.int64)
        row0, col = _group_places(i, count, stride, per)
        rows[row0[:, None] + j, col[:, None]] = _decode_groups(raw, modes_a[i], offsets_a[i].astype(np.int64))
    odd = rows & 1  # zigzag -> two's complement delta: (v >> 1) ^ -(v & 1), in place
    np.right_shift(rows, 1, out=rows)
    np.negative(odd, out=odd)
    np.bitwise_xor(rows, odd, out=rows)
    del odd
    np.cumsum(rows, axis=0, dtype=np.uint8, out=rows)  # uint8 wraps, as the spec's deltas do
    np.add(rows, baseline, out=rows)
    return rows[:count]


def _group_places(i: np.ndarray, count: int, stride: int, per: int) -> tuple[np.ndarray, np.ndarray]:
    """Group numbers (m,) in stream order (block, then byte, then group) -> (first element (m,),
    byte of the element (m,)) they hold deltas for."""
    full = count // per  # full blocks, then one shorter block
    gf, gl = per // 16, (count - full * per + 15) // 16
    in_full = i < full * stride * gf
    r = np.where(in_full, i % max(stride * gf, 1), i - full * stride * gf)
    g_per = np.where(in_full, gf, max(gl, 1))
    block_start = np.where(in_full, i // max(stride * gf, 1) * per, full * per)
    return block_start + 16 * (r % g_per), r // g_per


def _decode_groups(raw: np.ndarray, modes: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Zigzag byte deltas of groups (modes, first bytes already checked) -> (groups, 16) uint8."""
    out = np.zeros((len(modes), 16), np.uint8)
    j = np.arange(16)
    sel = modes == 3
    out[sel] = raw[offsets[sel][:, None] + j]
    for mode, bits, width in ((1, 2, 4), (2, 4, 8)):
        sel = modes == mode
        o = offsets[sel][:, None]
        per_byte = 8 // bits
        shift = (8 - bits) - bits * (j % per_byte)  # most significant bits first
        v = (raw[o + j // per_byte] >> shift) & ((1 << bits) - 1)
        sentinel = v == (1 << bits) - 1
        rank = np.cumsum(sentinel, axis=1) - 1  # the k-th sentinel reads the k-th byte after the bits
        extra = raw[np.where(sentinel, o + width + rank, 0)]
        out[sel] = np.where(sentinel, extra, v)
    return out


def _varint(data: bytes, p: int, end: int) -> tuple[int, int]:
    """Unsigned LEB128 of at most 5 bytes (32-bit result) at ``p`` -> (value, next p)."""
    v = shift = 0
    for _ in range(5):
        if p >= end:
            raise CodecError(f"a varint runs past the end of the data (byte {end})")
        b = data[p]
        p += 1
        v |= (b & 127) << shift
        if b < 128:
            break
        shift += 7
    return v & 0xFFFFFFFF, p


def _check_stream(data: bytes, items: int, what: str, header: int, tail: int) -> int:
    """The end of an index stream's data section (the ``tail`` bytes after it are its table),
    CodecError when ``data`` is too short for ``items`` one-byte-at-least codes or its header is
    not ``header``."""
    n = len(data)
    if n < 1 + items + tail:
        raise CodecError(f"{n} bytes cannot hold {items} {what} (at least {1 + items + tail})")
    if data[0] != header:
        raise CodecError(f"{what} stream header is {data[0]:#04x}; expected {header:#04x}")
    return n - tail


def decode_index_buffer(data: bytes, count: int) -> np.ndarray:
    """Mode TRIANGLES (header ``0xe1``) -> indices : (count,) uint32, ``count`` a multiple of 3.

    Per triangle one code byte, with an edge FIFO and a vertex FIFO of 16 entries each, extra
    bytes from the data section and the 16-byte ``codeaux`` table at the end (spec, Mode 1).
    """
    if count % 3:
        raise CodecError(f"index count {count}; expected a multiple of 3 for TRIANGLES")
    tri = count // 3
    end = _check_stream(data, tri, "triangles", _TRIANGLE_HEADER, _TRIANGLE_TAIL)
    aux = data[end:]
    edges = [(0xFFFFFFFF, 0xFFFFFFFF)] * 16  # FIFOs: entry (offset - 1 - i) & 15 is the i-th most recent
    verts = [0xFFFFFFFF] * 16
    eo = vo = 0
    nxt = last = 0
    out = array("I", [0]) * count
    p = 1 + tri
    M = 0xFFFFFFFF

    def index(p: int, last: int) -> tuple[int, int]:
        v, p = _varint(data, p, end)
        delta = ~(v >> 1) if v & 1 else v >> 1
        return (last + delta) & M, p

    for i in range(tri):
        code = data[1 + i]
        x, y = code >> 4, code & 15
        if x < 15:
            a, b = edges[(eo - 1 - x) & 15]
            if y == 0:
                c, nxt = nxt, nxt + 1
                verts[vo & 15] = c
                vo += 1
            elif y < 13:
                c = verts[(vo - 1 - y) & 15]
            else:
                if y == 15:
                    c, p = index(p, last)
                else:
                    c = (last - 1) & M if y == 13 else (last + 1) & M
                last = c
                verts[vo & 15] = c
                vo += 1
            edges[eo & 15] = (c, b)
            edges[(eo + 1) & 15] = (a, c)
            eo += 2
        else:
            if y < 14:
                z = aux[y]
                explicit_a = False
            else:
                if p >= end:
                    raise CodecError(f"triangle {i} needs a byte past the end of the data (byte {end})")
                z = data[p]
                p += 1
                if z == 0:
                    nxt = 0
                explicit_a = y == 15
            zb, zc = z >> 4, z & 15
            if explicit_a:
                a, p = index(p, last)
                last = a
            else:
                a, nxt = nxt, nxt + 1
            abc = [a]
            for f in (zb, zc):
                if f == 0:
                    v, nxt = nxt, nxt + 1
                elif f < 15 or y < 14:
                    v = verts[(vo - f) & 15]
                else:
                    v, p = index(p, last)
                    last = v
                abc.append(v)
            a, b, c = abc
            verts[vo & 15] = a
            vo += 1
            for f, v in ((zb, b), (zc, c)):
                if f == 0 or (f == 15 and y >= 14):
                    verts[vo & 15] = v
                    vo += 1
            edges[eo & 15] = (b, a)
            edges[(eo + 1) & 15] = (c, b)
            edges[(eo + 2) & 15] = (a, c)
            eo += 3
        if p > end:
            raise CodecError(f"triangle {i} reads past the end of the data (byte {end})")
        out[3 * i], out[3 * i + 1], out[3 * i + 2] = a & M, b & M, c & M
    if p != end:
        raise CodecError(f"triangle data has {end - p} bytes that no triangle code reads (expected none)")
    return np.frombuffer(out, np.uint32).copy()


def decode_index_sequence(data: bytes, count: int) -> np.ndarray:
    """Mode INDICES (header ``0xd1``) -> indices : (count,) uint32.

    Each index is a varint: bit 0 picks one of two baselines, the rest a zigzag delta from it.
    """
    end = _check_stream(data, count, "indices", _SEQUENCE_HEADER, _SEQUENCE_TAIL)
    base = [0, 0]
    out = array("I", [0]) * count
    p = 1
    for i in range(count):
        v, p = _varint(data, p, end)
        delta = ~(v >> 2) if v & 2 else v >> 2
        base[v & 1] = (base[v & 1] + delta) & 0xFFFFFFFF
        out[i] = base[v & 1]
    if p != end:
        raise CodecError(f"index data has {end - p} bytes that no index reads (expected none)")
    return np.frombuffer(out, np.uint32).copy()


def _round_away(x: np.ndarray) -> np.ndarray:
    """Round half away from zero, as the reference's ``int(x + (x >= 0 ? 0.5 : -0.5))``."""
    return np.trunc(x + np.where(x >= 0, np.float32(0.5), np.float32(-0.5)))


def filter_octahedral(rows: np.ndarray) -> np.ndarray:
    """Filter OCTAHEDRAL: rows (n, 4) of 4 int8 or (n, 8) of 4 int16 (x, y, 1.0 as K bits, w) ->
    the same layout with (x, y, z) the unit vector as normalized integers and w unchanged."""
    n, stride = rows.shape
    dtype = np.dtype("<i2") if stride == 8 else np.dtype("i1")
    v = np.ascontiguousarray(rows).view(dtype).reshape(n, 4).copy()
    top = np.float32(np.iinfo(dtype).max)
    x, y = v[:, 0].astype(np.float32), v[:, 1].astype(np.float32)
    z = v[:, 2].astype(np.float32) - np.abs(x) - np.abs(y)
    t = np.minimum(z, np.float32(0))
    x = x + np.where(x >= 0, t, -t)
    y = y + np.where(y >= 0, t, -t)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = top / np.sqrt(x * x + y * y + z * z)
        out = [np.nan_to_num(_round_away(c * s)) for c in (x, y, z)]
    for i, c in enumerate(out):
        v[:, i] = np.clip(c, -top, top).astype(dtype)
    return v.view(np.uint8).reshape(n, stride)


def filter_quaternion(rows: np.ndarray) -> np.ndarray:
    """Filter QUATERNION: rows (n, 8) of 4 int16 (three components scaled by sqrt 2, then 1.0 as
    K bits with the largest component's index in the low 2 bits) -> (n, 8) of the 4 quaternion
    components (x, y, z, w) as normalized int16."""
    n = len(rows)
    v = np.ascontiguousarray(rows).view("<i2").reshape(n, 4)
    ss = np.float32(1 / np.sqrt(2)) / (v[:, 3].astype(np.int32) | 3).astype(np.float32)
    abc = v[:, :3].astype(np.float32) * ss[:, None]
    ww = np.float32(1) - abc[:, 0] * abc[:, 0] - abc[:, 1] * abc[:, 1] - abc[:, 2] * abc[:, 2]
    w = np.sqrt(np.maximum(ww, np.float32(0)))
    comp = np.empty((n, 4), np.float32)
    qc = (v[:, 3] & 3).astype(np.int64)
    r = np.arange(n)
    for i in range(3):
        comp[r, (qc + 1 + i) & 3] = abc[:, i]
    comp[r, qc] = w
    out = np.clip(_round_away(comp * np.float32(32767)), -32767, 32767).astype("<i2")
    return out.view(np.uint8).reshape(n, 8)


def filter_exponential(rows: np.ndarray) -> np.ndarray:
    """Filter EXPONENTIAL: rows (n, 4k) of int32 words (8-bit signed exponent e, 24-bit signed
    mantissa m) -> (n, 4k) bytes of float32 ``m * 2**e``."""
    n, stride = rows.shape
    w = np.ascontiguousarray(rows).view("<i4").astype(np.int32)
    e = (w >> 24).astype(np.int64)
    m = ((w << 8) >> 8).astype(np.float64)
    with np.errstate(over="ignore"):
        f = np.ldexp(m, e).astype("<f4")
    return f.view(np.uint8).reshape(n, stride)


# --- KHR_draco_mesh_compression -----------------------------------------------------------------
class DracoAttribute(NamedTuple):
    """What a glTF accessor says a Draco attribute decodes to: the Draco ``unique_id``, the
    accessor's ``count`` and components, its component dtype and, for a normalized integer
    accessor, the divisor (127, 255, 32767, 65535) that maps it to [-1, 1] / [0, 1]."""

    unique_id: int
    count: int
    ncomp: int
    dtype: np.dtype
    normalize: float | None


def decode_draco(data: bytes, attributes: dict[str, DracoAttribute], index_count: int | None,
                 triangles: bool = True, max_bytes: int = MAX_DECODED_BYTES
                 ) -> tuple[np.ndarray | None, dict[str, np.ndarray]]:
    """Decode a Draco mesh -> (indices : (3 f,) int64 or None, {glTF attribute name: array}).

    Each attribute array is what ``gltf.read_accessor`` gives for an uncompressed accessor:
    (count, ncomp) float64 for float or normalized integer accessors, else (count, ncomp) of the
    accessor's integer dtype. The decoded point count, components and faces are checked against
    the accessors before any array of ours is made. ``triangles``: the primitive is a triangle
    list (Draco's faces are its indices; ``index_count`` is its indices accessor's count, if any);
    else a point cloud.
    """
    try:
        import DracoPy
    except ImportError:
        raise MissingCodecError("KHR_draco_mesh_compression needs the DracoPy package: pip install DracoPy") from None
    if not data:
        raise CodecError("the Draco bufferView is empty; expected Draco mesh bytes")
    for name, a in attributes.items():
        if a.count * a.ncomp * max(np.dtype(a.dtype).itemsize, 8) > max_bytes:
            raise CodecError(f"{name} claims {a.count} x {a.ncomp} values; at most {max_bytes} decoded bytes allowed")
    try:
        mesh = DracoPy.decode(bytes(data))
    except MemoryError:
        raise CodecError("the Draco data asks for more memory than there is") from None
    except Exception as e:  # DracoPy raises FileTypeException, TypeError or ValueError on bad data
        raise CodecError(f"the Draco data does not decode ({type(e).__name__}: {e})") from None
    faces = getattr(mesh, "faces", None) if triangles else None
    indices = None
    if triangles:
        if faces is None or np.ndim(faces) != 2 or np.shape(faces)[1] != 3 or len(faces) == 0:
            raise CodecError("the Draco data is a point cloud (no faces); the primitive is a triangle list")
        if index_count is not None and faces.size != index_count:
            raise CodecError(f"the Draco mesh has {len(faces)} triangles ({faces.size} indices); "
                             f"the indices accessor's count is {index_count}")
        indices = np.asarray(faces).reshape(-1).astype(np.int64)
    out = {}
    ids = sorted(a["unique_id"] for a in mesh.attributes)
    for name, a in attributes.items():
        att = mesh.get_attribute_by_unique_id(a.unique_id)
        if att is None or att.get("data") is None:
            raise CodecError(f"{name} is Draco attribute {a.unique_id}, which the Draco data does not have "
                             f"(its attributes' unique ids: {ids})")
        arr = np.asarray(att["data"])
        if arr.ndim == 1 and a.ncomp == 1:
            arr = arr[:, None]
        if arr.shape != (a.count, a.ncomp):
            raise CodecError(f"{name} (Draco attribute {a.unique_id}) decodes to shape {arr.shape}; "
                             f"its accessor says ({a.count}, {a.ncomp})")
        out[name] = _draco_values(name, arr, a)
    return indices, out


def _draco_values(name: str, arr: np.ndarray, a: DracoAttribute) -> np.ndarray:
    """A decoded Draco attribute converted as its accessor says (see ``decode_draco``)."""
    dtype = np.dtype(a.dtype)
    if dtype.kind == "f":
        if arr.dtype.kind != "f":
            raise CodecError(f"{name} decodes to {arr.dtype} values; its accessor is float")
        return arr.astype(np.float64)
    if arr.dtype.kind not in "iu":
        raise CodecError(f"{name} decodes to {arr.dtype} values; its accessor is {dtype.name}")
    info = np.iinfo(dtype)
    if arr.size and (int(arr.min()) < info.min or int(arr.max()) > info.max):
        raise CodecError(f"{name} decodes to values in [{int(arr.min())}, {int(arr.max())}]; its accessor's "
                         f"{dtype.name} holds [{info.min}, {info.max}]")
    if a.normalize:
        return np.maximum(arr.astype(np.float64) / a.normalize, -1.0)
    return arr.astype(dtype)
