"""A row group's fixed-shape array columns decoded straight from their Parquet pages.

Arrow assembles every list value through its repetition and definition levels, and for a shard's
point arrays that bookkeeping costs more than the decompression and the byte-stream-split decode
together (~0.5 of 0.75 ms per pair for ``target_points``). An "array" field has the same number of
values in every entry (its ``shape``) and no nulls, so its levels say nothing the schema does not:
``read_row_group`` decompresses each data page of such a column chunk, checks its levels against
the shape by their runs (a few per entry) and decodes the values (PLAIN or BYTE_STREAM_SPLIT) into
one numpy array, then wraps it in the same Arrow types, so the table equals
``ParquetFile.read_row_group``'s.

Only what the shard writer produces takes this path: data pages v1 or v2 with RLE levels, ZSTD or
no compression (zstd's decompression checks the exact size the header gives), no dictionary, no
nulls, levels and page value counts that add up to the fixed shape. Anything else -- another
codec or encoding, a page header that does not parse or does not add up, levels other than the
shape's, sizes beyond the column chunk's -- is decoded by Arrow instead, whose errors report a
corrupt file (a damaged page reads here as it reads there: tests). No allocation exceeds what the
footer's row counts and the schema's shapes give, nor _MAX_CHUNK_BYTES, and that only after the
column chunk's own sizes agree with it.
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ..record import FIELDS
from .schema import field_per, metadata_shape

try:
    from .. import _stream_copy  # the byte-stream-split decode (stream_copy/)
except ImportError:  # pragma: no cover - extension not built
    _stream_copy = None

# Parquet's enums (parquet.thrift)
_DATA_PAGE, _DATA_PAGE_V2 = 0, 3
_PLAIN, _RLE, _BYTE_STREAM_SPLIT = 0, 3, 9
_CODECS = {"UNCOMPRESSED": None, "ZSTD": "zstd"}  # codecs whose decompression checks the size
_DTYPES = {"FLOAT": np.float32, "DOUBLE": np.float64, "INT32": np.int32, "INT64": np.int64}  # physical type
_MAX_CHUNK_BYTES = 1 << 30  # values of one column chunk beyond which Arrow decodes it (a row group of ours: ~6 MB)
_MAX_DEPTH = 8  # nesting of Thrift structs a page header may have
_MAX_PACKED = 8192  # bit-packed levels a page may have (the writer's have a few): more, Arrow decodes it


class _Malformed(ValueError):
    """A page header or page that the fast path does not take (Arrow decodes the column)."""


# --- Thrift compact protocol: just what a PageHeader needs ---------------------------------

def _varint(b: memoryview, i: int) -> tuple[int, int]:
    out = shift = 0
    while shift < 64:
        c = b[i]
        i += 1
        out |= (c & 0x7F) << shift
        if c < 0x80:
            return out, i
        shift += 7
    raise _Malformed("varint longer than 64 bits")


def _zigzag(n: int) -> int:
    return (n >> 1) ^ -(n & 1)


def _skip(b: memoryview, i: int, typ: int, depth: int) -> int:
    if typ in (1, 2):  # bool: in the field header
        return i
    if typ == 3:
        return i + 1
    if typ in (4, 5, 6):
        return _varint(b, i)[1]
    if typ == 7:
        return i + 8
    if typ == 8:  # binary
        n, i = _varint(b, i)
        if i + n > len(b):
            raise _Malformed("binary past the end")
        return i + n
    if typ in (9, 10):  # list, set
        head = b[i]
        i += 1
        n, elem = head >> 4, head & 0x0F
        if n == 15:
            n, i = _varint(b, i)
        if n > len(b) - i:
            raise _Malformed("list longer than the page")
        for _ in range(n):
            i = i + 1 if elem in (1, 2) else _skip(b, i, elem, depth)  # a list's bools are bytes
        return i
    if typ == 12:
        return _struct(b, i, depth + 1)[1]
    raise _Malformed(f"Thrift type {typ}")


def _struct(b: memoryview, i: int, depth: int = 0) -> tuple[dict, int]:
    """A compact-protocol struct at ``b[i:]``: ({field id: int | bool | dict}, end) for its i32,
    bool and struct fields (the only types a page header's fields have); the others are skipped,
    so a field of the wrong type reads as absent, as Arrow's Thrift code reads it."""
    if depth > _MAX_DEPTH:
        raise _Malformed("page header nested too deep")
    out: dict = {}
    fid = 0
    while True:
        head = b[i]
        i += 1
        if head == 0:
            return out, i
        typ, delta = head & 0x0F, head >> 4
        if delta:
            fid += delta
        else:
            v, i = _varint(b, i)
            fid = _zigzag(v)
        if typ == 5:
            v, i = _varint(b, i)
            v = _zigzag(v)
            if not -2**31 <= v < 2**31:
                raise _Malformed("i32 out of range")
            out[fid] = v
        elif typ in (1, 2):
            out[fid] = typ == 1
        elif typ == 12:
            out[fid], i = _struct(b, i, depth + 1)
        else:
            i = _skip(b, i, typ, depth)


# --- one column chunk -----------------------------------------------------------------------


class _Levels:
    """The repetition and definition levels a fixed-shape column must have: entries of ``size``
    values each, none null or empty; an entry starts a row (level 0) where ``first[e]`` is set,
    else a row's next element (level ``max_rep - 1``); every other value repeats at ``max_rep``."""

    def __init__(self, size: int, first: np.ndarray, max_rep: int, max_def: int):
        if size < 1 or not 1 <= max_rep <= 2 or max_def < max_rep:
            raise _Malformed(f"levels {max_rep} / {max_def} for entries of {size}")
        self.size, self.first, self.max_rep, self.max_def = size, first, max_rep, max_def

    def _want(self, p: int) -> int:
        """The repetition level of value ``p`` of the column chunk."""
        if p % self.size:
            return self.max_rep
        return 0 if self.first[p // self.size] else self.max_rep - 1

    def check(self, stream: memoryview, p: int, count: int, rep: bool) -> None:
        """``stream``: the RLE / bit-packed hybrid levels of values ``[p, p + count)``."""
        top = self.max_rep if rep else self.max_def
        bits = top.bit_length()
        i = done = packed = 0
        while done < count:
            head, i = _varint(stream, i)
            if head & 1:  # bit-packed groups of 8
                n, nbytes = (head >> 1) * 8, (head >> 1) * bits
                packed += n
                if packed > _MAX_PACKED or i + nbytes > len(stream):
                    raise _Malformed("bit-packed levels")
                word = int.from_bytes(stream[i:i + nbytes], "little")
                for k in range(min(n, count - done)):
                    v = (word >> (k * bits)) & ((1 << bits) - 1)
                    if v != (self._want(p + done + k) if rep else top):
                        raise _Malformed("levels")
                i += nbytes
            else:  # a run of one value
                n, width = head >> 1, (bits + 7) // 8
                if n < 1 or i + width > len(stream):
                    raise _Malformed("RLE levels")
                v = int.from_bytes(stream[i:i + width], "little")
                i += width
                n = min(n, count - done)
                a = p + done
                if not rep:
                    ok = v == top
                elif v == top:  # no entry starts inside the run
                    ok = a % self.size != 0 and (a // self.size + 1) * self.size >= a + n
                else:
                    ok = n == 1 and self._want(a) == v
                if not ok:
                    raise _Malformed("levels")
            done += n


def _v1_levels(page: memoryview, i: int) -> tuple[memoryview, int]:
    """A v1 page's RLE levels at ``page[i:]`` (4-byte little-endian length, then the runs) and
    where they end."""
    if i + 4 > len(page):
        raise _Malformed("levels past the page")
    n = int.from_bytes(page[i:i + 4], "little")
    if i + 4 + n > len(page):
        raise _Malformed("levels past the page")
    return page[i + 4:i + 4 + n], i + 4 + n


def _chunk_values(data: memoryview, chunk, column, width: int, levels: _Levels, n_values: int) -> np.ndarray:
    """The ``n_values`` values of one column chunk as (n_values * width,) uint8, or _Malformed
    (``levels``: what its levels must be)."""
    codec_name = _CODECS.get(chunk.compression, False)
    if codec_name is False or chunk.has_dictionary_page or chunk.num_values != n_values:
        raise _Malformed(f"{chunk.compression} / dictionary / {chunk.num_values} values")
    if not set(chunk.encodings) <= {"PLAIN", "RLE", "BYTE_STREAM_SPLIT"}:
        raise _Malformed(f"encodings {chunk.encodings}")
    start, size = chunk.data_page_offset, chunk.total_compressed_size
    nbytes = n_values * width
    if start < 4 or size < 1 or start + size > len(data) or nbytes > min(chunk.total_uncompressed_size,
                                                                          _MAX_CHUNK_BYTES):
        raise _Malformed("column chunk sizes")
    if column.max_repetition_level != levels.max_rep or column.max_definition_level != levels.max_def:
        raise _Malformed("levels of the column")
    codec = None if codec_name is None else pa.Codec(codec_name)
    out = np.empty(nbytes, np.uint8)
    done, i, end = 0, start, start + size  # values so far, the next page header, the chunk's end
    while i < end:
        header, body = _struct(data[:end], i)
        kind, usize, csize = header.get(1), header.get(2, -1), header.get(3, -1)
        if not (0 <= csize <= end - body and usize >= 0):
            raise _Malformed("page sizes")
        if kind == _DATA_PAGE_V2 and isinstance(header.get(8), dict) and all(f in header[8] for f in range(1, 7)):
            h = header[8]
            count, encoding, def_len, rep_len = h[1], h[4], h[5], h[6]
            if h[2] != 0 or h[3] < 0 or not (0 <= rep_len and 0 <= def_len and rep_len + def_len <= min(csize, usize)):
                raise _Malformed("v2 page nulls / level sizes")
            rep_levels, def_levels = data[body:body + rep_len], data[body + rep_len:body + rep_len + def_len]
            raw, page_size = data[body + rep_len + def_len:body + csize], usize - rep_len - def_len
            compressed = h.get(7, True)
        elif kind == _DATA_PAGE and isinstance(header.get(5), dict) and all(f in header[5] for f in range(1, 5)):
            h = header[5]
            count, encoding = h[1], h[2]
            if h[3] != _RLE or h[4] != _RLE:
                raise _Malformed("v1 levels not RLE")
            raw, page_size, compressed = data[body:body + csize], usize, True
            rep_levels = def_levels = None  # inside the (compressed) page
        else:
            raise _Malformed(f"page type {kind}")
        want = count * width
        if not 0 < count <= n_values - done or encoding not in (_PLAIN, _BYTE_STREAM_SPLIT) \
                or page_size > want + 2 * (count + 68):  # levels of <= 2 bits: at most ~count / 4 bytes each
            raise _Malformed("page value count / encoding / size")
        if codec is not None and compressed:
            page = memoryview(codec.decompress(raw, decompressed_size=page_size, asbytes=False)).cast("B")
        elif len(raw) != page_size:
            raise _Malformed("uncompressed page size")
        else:
            page = raw
        j = 0
        if rep_levels is None:
            rep_levels, j = _v1_levels(page, j)
            def_levels, j = _v1_levels(page, j)
        levels.check(rep_levels, done, count, rep=True)
        levels.check(def_levels, done, count, rep=False)
        if len(page) - j != want:
            raise _Malformed("values of the page")
        src = np.frombuffer(page, np.uint8, want, j)
        dst = out[done * width:(done + count) * width]
        if encoding == _PLAIN or width == 1:
            dst[:] = src
        elif _stream_copy is not None:
            _stream_copy.byte_stream_join(dst, src, width)
        else:
            dst.reshape(count, width)[:] = src.reshape(width, count).T
        done += count
        i = body + csize
    if done != n_values:
        raise _Malformed(f"{done} values in the pages, expected {n_values}")
    return out


def _numpy_dtype(column) -> tuple[np.dtype, int] | None:
    """(numpy dtype, value bytes) of a leaf column's values, None for a type the fast path lacks."""
    if column.physical_type == "FIXED_LEN_BYTE_ARRAY" and column.length == 2 and str(column.logical_type) == "Float16":
        return np.dtype(np.float16), 2
    dtype = _DTYPES.get(column.physical_type)
    return None if dtype is None else (np.dtype(dtype), np.dtype(dtype).itemsize)


def read_row_group(pf: pq.ParquetFile, data: pa.Buffer, group: int, columns: list[str],
                   use_threads: bool = True) -> pa.Table:
    """Row group ``group`` of the shard ``pf`` (its bytes ``data``, e.g. a memory map), columns
    ``columns``: the table ``pf.read_row_group(group, columns=columns, use_threads=use_threads)``
    gives, its fixed-shape "array" columns decoded from their pages where they are as the writer
    makes them (module docstring), the rest by Arrow. Arrow's errors for what it cannot decode."""
    schema = pf.schema_arrow
    md = pf.metadata
    fast = {}
    leaf_of = {md.schema.column(j).path.split(".")[0]: j for j in range(md.num_columns)}
    for name in columns:
        field = schema.field(name) if name in schema.names else None
        if field is None or FIELDS.get(name) is None or FIELDS[name].kind != "array" or name not in leaf_of:
            continue
        if field_per(field) == "pair" and "pair_id" not in schema.names:  # it gives each source's targets
            continue
        typ = field.type.value_type if field_per(field) == "pair" else field.type
        dt = _numpy_dtype(md.schema.column(leaf_of[name]))
        if not pa.types.is_fixed_size_list(typ) or dt is None or metadata_shape(field) is None:
            continue
        fast[name] = (field, typ, dt)
    if not fast:
        return pf.read_row_group(group, columns=columns, use_threads=use_threads)
    per_pair = any(field_per(f) == "pair" for f, _, _ in fast.values())
    arrow_cols = [c for c in columns if c not in fast]
    if per_pair and "pair_id" not in arrow_cols:
        arrow_cols.append("pair_id")
    table = pf.read_row_group(group, columns=arrow_cols, use_threads=use_threads)
    rg = md.row_group(group)
    offsets = None
    if per_pair:  # (sources + 1,) int32: where each source's pairs start
        col = table.column("pair_id")
        col = col.chunk(0) if col.num_chunks == 1 else col.combine_chunks()
        offsets = col.offsets if col.offset == 0 else pa.array(np.asarray(col.offsets) - col.offsets[0].as_py())
    view = memoryview(data).cast("B")  # unsigned bytes (a pa.Buffer exports signed ones)
    arrays = {}
    for name, (field, typ, (dtype, width)) in fast.items():
        if field_per(field) == "pair":  # a source's first pair starts its row
            starts = np.asarray(offsets)
            first = np.zeros(int(starts[-1]), bool)
            first[starts[:-1][np.diff(starts) > 0]] = True
            shape = (typ.list_size, first, 2, 2)
        else:
            shape = (typ.list_size, np.ones(rg.num_rows, bool), 1, 1)
        try:
            levels = _Levels(*shape)
            raw = _chunk_values(view, rg.column(leaf_of[name]), md.schema.column(leaf_of[name]), width, levels,
                                len(levels.first) * typ.list_size)
        except (_Malformed, IndexError, MemoryError, OSError, pa.ArrowException):
            arrays[name] = pf.read_row_group(group, columns=[name], use_threads=use_threads).column(0)
            continue
        values = pa.array(raw.view(dtype), type=typ.value_type)
        inner = pa.FixedSizeListArray.from_arrays(values, type=typ)
        arrays[name] = pa.ListArray.from_arrays(offsets, inner, type=field.type) if field_per(field) == "pair" \
            else inner
    out = [arrays[c] if c in arrays else table.column(c) for c in columns]
    return pa.Table.from_arrays(out, schema=pa.schema([schema.field(c) for c in columns], metadata=schema.metadata))
