"""A row group's fixed-shape array columns decoded straight from their Parquet pages.

Arrow assembles every list value through its repetition and definition levels, and for a shard's
point arrays that bookkeeping costs more than the decompression and the byte-stream-split decode
together (~0.5 of 0.75 ms per pair for ``target_points``). An "array" field has the same number of
values in every entry (its ``shape``) and no nulls, so its levels say nothing the schema does not:
``PageReader.read_row_group`` decompresses each data page of such a column chunk, checks its
levels against the shape by their runs (a few per entry) and decodes the values (PLAIN or
BYTE_STREAM_SPLIT) into one numpy array, then wraps it in the same Arrow types, so the table
equals ``ParquetFile.read_row_group``'s.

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

from typing import NamedTuple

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


def _chunk_values(data: memoryview, chunk, width: int, levels: _Levels, n_values: int) -> np.ndarray:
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


class _Fixed(NamedTuple):
    """A column the fast path decodes: its field, its entries' type, leaf column, dtype and width."""

    field: pa.Field
    entry: pa.FixedSizeListType
    leaf: int
    dtype: np.dtype
    width: int
    per_pair: bool


class PageReader:
    """One shard (``pf``, a ``ParquetFile``, and ``data``, its bytes, e.g. a memory map) read row
    group by row group, its fixed-shape "array" columns decoded from their pages (module
    docstring). What to decode how is worked out once per column list."""

    def __init__(self, pf: pq.ParquetFile, data: pa.Buffer):
        self.file, self.metadata, self.schema = pf, pf.metadata, pf.schema_arrow
        self._data = memoryview(data).cast("B")  # unsigned bytes (a pa.Buffer exports signed ones)
        self._plans: dict[tuple[str, ...], tuple] = {}

    @classmethod
    def open(cls, path) -> "PageReader":
        """The shard at ``path``, memory-mapped (one map for Arrow and the pages)."""
        mapped = pa.memory_map(str(path))
        return cls(pq.ParquetFile(mapped), mapped.read_buffer())  # the buffer: the whole map, no copy

    def _plan(self, columns: tuple[str, ...]) -> tuple[dict[str, _Fixed], list[str], pa.Schema]:
        """(the fast path's columns, the columns Arrow decodes, the table's schema)."""
        plan = self._plans.get(columns)
        if plan is not None:
            return plan
        schema, md = self.schema, self.metadata
        leaf_of = {md.schema.column(j).path.split(".")[0]: j for j in range(md.num_columns)}
        fast = {}
        for name in columns:
            if name not in schema.names or name not in FIELDS or FIELDS[name].kind != "array" or name not in leaf_of:
                continue
            field = schema.field(name)
            per_pair = field_per(field) == "pair"
            if per_pair and "pair_id" not in schema.names:  # it gives each source's targets
                continue
            entry = field.type.value_type if per_pair else field.type
            column = md.schema.column(leaf_of[name])
            dt = _numpy_dtype(column)
            levels = (2, 2) if per_pair else (1, 1)  # what the writer's non-null lists have
            if not pa.types.is_fixed_size_list(entry) or entry.list_size < 1 or dt is None \
                    or metadata_shape(field) is None \
                    or (column.max_repetition_level, column.max_definition_level) != levels:
                continue
            fast[name] = _Fixed(field, entry, leaf_of[name], *dt, per_pair)
        arrow = [c for c in columns if c not in fast]
        if any(f.per_pair for f in fast.values()) and "pair_id" not in arrow:
            arrow.append("pair_id")
        plan = fast, arrow, pa.schema([schema.field(c) for c in columns], metadata=schema.metadata)
        self._plans[columns] = plan
        return plan

    def read_row_group(self, group: int, columns: list[str], use_threads: bool = True) -> pa.Table:
        """Row group ``group``, columns ``columns``: the table
        ``ParquetFile.read_row_group(group, columns=columns, use_threads=use_threads)`` gives, its
        fixed-shape array columns decoded from their pages where they are as the writer makes them,
        the rest by Arrow. Arrow's errors for what it cannot decode."""
        columns = tuple(columns)
        fast, arrow, out_schema = self._plan(columns)
        if not fast:
            return self.file.read_row_group(group, columns=list(columns), use_threads=use_threads)
        table = self.file.read_row_group(group, columns=arrow, use_threads=use_threads)
        rg = self.metadata.row_group(group)
        offsets = first = None
        if any(f.per_pair for f in fast.values()):  # (sources + 1,) int32: where each source's pairs start
            col = table.column("pair_id")
            col = col.chunk(0) if col.num_chunks == 1 else col.combine_chunks()
            offsets = col.offsets if col.offset == 0 else pa.array(np.asarray(col.offsets) - col.offsets[0].as_py())
            starts = np.asarray(offsets)
            first = np.zeros(int(starts[-1]), bool)  # (pairs,) a source's first pair starts its row
            first[starts[:-1][np.diff(starts) > 0]] = True
        rows = np.ones(rg.num_rows, bool)  # a source's entry starts its row
        arrays = {}
        for name, f in fast.items():
            levels = _Levels(f.entry.list_size, first, 2, 2) if f.per_pair else _Levels(f.entry.list_size, rows, 1, 1)
            try:
                raw = _chunk_values(self._data, rg.column(f.leaf), f.width, levels, len(levels.first) * f.entry.list_size)
            except (_Malformed, IndexError, MemoryError, OSError, pa.ArrowException):
                arrays[name] = self.file.read_row_group(group, columns=[name], use_threads=use_threads).column(0)
                continue
            inner = pa.FixedSizeListArray.from_arrays(pa.array(raw.view(f.dtype), type=f.entry.value_type), type=f.entry)
            arrays[name] = pa.ListArray.from_arrays(offsets, inner, type=f.field.type) if f.per_pair else inner
        return pa.Table.from_arrays([arrays[c] if c in arrays else table.column(c) for c in columns], schema=out_schema)
