"""The page-level decode of fixed-shape array columns (``shards.pages``): the same tables as
Arrow's reader, the fast path taken on the writer's shards, Arrow for everything else, and no
file that Arrow rejects read as data."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from datagen.shards import SchemaMeta, shard_name, write_shard
from datagen.shards import pages
from datagen.shards.validate import synthetic_records

N, A, C = 40, 10, 6
ARRAYS = ("source_points", "source_bone", "anchor_idx", "source_proj", "target_points", "target_anchors",
          "completion_anchors", "completion_dist", "to_asset")


def _shard(root: Path, point_dtype: str = "float32", eval: dict | None = None) -> Path:
    rng = np.random.default_rng(3)
    recs = []
    for j, k in enumerate((1, 3, 2, 4)):  # sources of k targets
        recs += synthetic_records([f"c|a:{j}|b:{t}|lbs|{t}" for t in range(k)], rng, N, A, C, n_joints=3 + j)
    if eval:
        s, u, m = eval["surface"], eval["volume"], eval["near"]
        f32 = lambda *shape: rng.normal(size=shape).astype(np.float32)  # noqa: E731
        recs = [dataclasses.replace(r, eval_surface=f32(s, 6), eval_volume=f32(u, 3), eval_sdf=f32(u),
                                    eval_inside=rng.random(u) < 0.5, eval_near=f32(m, 3), eval_near_sdf=f32(m),
                                    eval_near_inside=rng.random(m) < 0.5) for r in recs]
    path = root / shard_name(0)
    write_shard(recs, path, SchemaMeta(N, A, C, point_dtype, "h", eval=eval), pairs_per_group=3)
    return path


def _open(path: Path):
    mapped = pa.memory_map(str(path))
    return pq.ParquetFile(mapped), mapped.read_buffer()


def _arrow_reads(monkeypatch) -> list[list[str]]:
    """The column lists that a PageReader hands to Arrow from now on."""
    calls = []
    real = pq.ParquetFile.read_row_group

    def spy(self, i, columns=None, **kw):
        calls.append(list(columns))
        return real(self, i, columns=columns, **kw)

    monkeypatch.setattr(pq.ParquetFile, "read_row_group", spy)
    return calls


@pytest.fixture(scope="module", params=["float32", "float16"])
def shard(request, tmp_path_factory):
    return _shard(tmp_path_factory.mktemp(request.param), request.param)


def test_equals_arrow_and_decodes_the_arrays_itself(shard, monkeypatch):
    pf, data = _open(shard)
    names = pf.schema_arrow.names
    want = [[pf.read_row_group(g, columns=cols) for g in range(pf.metadata.num_row_groups)]
            for cols in (names, ["target_points", "pair_id"], ["source_points"], ["to_asset", "target_anchors"])]
    calls = _arrow_reads(monkeypatch)
    reader = pages.PageReader(pf, data)
    for tables, cols in zip(want, (names, ["target_points", "pair_id"], ["source_points"], ["to_asset", "target_anchors"])):
        for g, ref in enumerate(tables):
            got = reader.read_row_group(g, cols)
            assert got.equals(ref) and got.schema.equals(ref.schema, check_metadata=True), (cols, g)
            assert got.column_names == ref.column_names
    assert calls and all(not set(c) & set(ARRAYS) for c in calls), calls  # Arrow decoded none of the arrays


def _read_as_arrow(path: Path, monkeypatch) -> set[str]:
    """Every row group of ``path``, all columns, through a PageReader: asserts each table equals
    Arrow's; returns the columns the PageReader had Arrow decode."""
    pf, data = _open(path)
    names = pf.schema_arrow.names
    refs = [pf.read_row_group(g, columns=names) for g in range(pf.metadata.num_row_groups)]
    calls = _arrow_reads(monkeypatch)
    reader = pages.PageReader(pf, data)
    for g, ref in enumerate(refs):
        assert reader.read_row_group(g, names).equals(ref)
    return {c for call in calls for c in call}


def test_ground_truth_columns_take_the_fast_path(tmp_path, monkeypatch):
    path = _shard(tmp_path, eval={"surface": 30, "volume": 20, "near": 10, "surface_mode": "outer"})
    by_arrow = _read_as_arrow(path, monkeypatch)
    names = pq.ParquetFile(path).schema_arrow.names
    fixed = [n for n in names if pages.FIELDS[n].kind == "array" and pages.FIELDS[n].dtype != "bool"]
    assert len(fixed) > len(ARRAYS) and not by_arrow & set(fixed)  # bits: Arrow's


def _rewrite(path: Path, dst: Path, **options) -> Path:
    """``path``'s rows rewritten by pyarrow with ``options``, the same row groups."""
    pf = pq.ParquetFile(path)
    if options.get("use_byte_stream_split") is True:  # every float and int leaf
        leaves = [pf.metadata.schema.column(j) for j in range(pf.metadata.num_columns)]
        options["use_byte_stream_split"] = [c.path for c in leaves if c.physical_type in ("FLOAT", "DOUBLE", "INT32")]
    with pq.ParquetWriter(dst, pf.schema_arrow, **{"use_dictionary": False, **options}) as w:
        for g in range(pf.metadata.num_row_groups):
            w.write_table(pf.read_row_group(g))
    return dst


@pytest.mark.parametrize("options, fast", [
    (dict(data_page_version="2.0", compression="zstd", use_byte_stream_split=True), True),
    (dict(compression="none"), True),
    (dict(compression="zstd", data_page_size=512), True),  # many pages per column chunk
    (dict(compression="zstd", write_page_checksum=True, write_statistics=True), True),
    (dict(compression="lz4"), False),  # its decompression does not check the size: Arrow's
    (dict(compression="snappy", data_page_version="2.0"), False),
    (dict(compression="zstd", use_dictionary=True), False),
])
def test_other_writers_options(tmp_path, monkeypatch, options, fast):
    path = _rewrite(_shard(tmp_path), tmp_path / "other.parquet", **options)
    by_arrow = _read_as_arrow(path, monkeypatch)
    assert (not by_arrow & set(ARRAYS)) == fast, sorted(by_arrow & set(ARRAYS))


def _same(a: pa.Table, b: pa.Table) -> bool:
    """``a.equals(b)``, with NaNs equal when their bits are (damaged values can be any bits)."""
    if a.equals(b):
        return True
    if not a.schema.equals(b.schema):
        return False
    for x, y in zip(a.columns, b.columns):
        x, y = x.combine_chunks(), y.combine_chunks()
        while pa.types.is_list(x.type) or pa.types.is_fixed_size_list(x.type):
            if x.value_lengths() != y.value_lengths():
                return False
            x, y = x.flatten(), y.flatten()
        if pa.types.is_string(x.type) or pa.types.is_boolean(x.type):
            if not x.equals(y):
                return False
        elif not np.array_equal(np.asarray(x).view(np.uint8), np.asarray(y).view(np.uint8)):
            return False
    return True


def _outcome(pf, data, g, cols, fast: bool):
    try:
        return pages.PageReader(pf, data).read_row_group(g, cols) if fast else pf.read_row_group(g, columns=cols)
    except (OSError, pa.ArrowException):
        return "error"


@pytest.mark.parametrize("column", ["target_points", "source_bone"])
@pytest.mark.parametrize("options", [None, dict(compression="none"), dict(compression="none", data_page_version="2.0")])
def test_damaged_pages_read_as_arrow_reads_them(tmp_path, column, options):
    """Every byte of the column's first page header and levels (uncompressed: the levels are bytes
    of the file), and bytes of its values, set to other values: the fast path gives Arrow's table
    or, where Arrow fails, fails too (never other values)."""
    clean = _shard(tmp_path)
    if options is not None:
        clean = _rewrite(clean, tmp_path / "other.parquet", **options)
    raw = clean.read_bytes()
    pf = pq.ParquetFile(clean)
    leaf = next(j for j in range(pf.metadata.num_columns) if pf.metadata.schema.column(j).path.startswith(column + "."))
    chunk = pf.metadata.row_group(1).column(leaf)
    start = chunk.data_page_offset
    spots = [*range(start, start + 80), *range(start + 80, start + chunk.total_compressed_size, 97)]
    cols = [column, "pair_id"]
    for i in spots:
        for value in (0x00, 0xFF, raw[i] ^ 0x01, raw[i] ^ 0x80):
            if value == raw[i]:
                continue
            bad = bytearray(raw)
            bad[i] = value
            f = pq.ParquetFile(pa.BufferReader(bytes(bad)))
            data = pa.py_buffer(bytes(bad))
            ref, got = _outcome(f, data, 1, cols, False), _outcome(f, data, 1, cols, True)
            if isinstance(ref, str):
                assert isinstance(got, str), (i, value)
            else:
                assert not isinstance(got, str) and _same(got, ref), (i, value)


def test_thrift_reader_bounds():
    """Headers that claim more than the bytes hold, or nest without end, are refused."""
    for blob in (b"\x18\xff\xff\xff\x0f", b"\x19\xf5\xff\xff\xff\x0f", b"\x1c" * 64, b"\x15\xff\xff\xff\xff\xff\xff\xff\xff\xff\xff\x01"):
        with pytest.raises((pages._Malformed, IndexError)):
            pages._struct(memoryview(blob + b"\x00"), 0)
    assert pages._struct(memoryview(b"\x15\x06\x15\x08\x11\x00"), 0) == ({1: 3, 2: 4, 3: True}, 6)


def _packed(levels: list[int], bits: int) -> bytes:
    """``levels`` as bit-packed groups of 8 (Parquet's RLE / bit-packed hybrid)."""
    groups = -(-len(levels) // 8)
    word = sum(v << (k * bits) for k, v in enumerate(levels))
    return bytes([groups << 1 | 1]) + word.to_bytes(groups * bits, "little")


def test_levels_are_checked_against_the_shape():
    """Two rows (sources) of 2 and 1 entries of 4 values: repetition 0 starts a row, 1 a row's next
    entry, 2 the rest; definition levels all 2."""
    levels = pages._Levels(4, np.array([True, False, True]), 2, 2)
    rep = [0, 2, 2, 2, 1, 2, 2, 2, 0, 2, 2, 2]
    levels.check(memoryview(_packed(rep, 2)), 0, 12, rep=True)
    runs = bytes([1 << 1, 0, 3 << 1, 2, 1 << 1, 1, 3 << 1, 2, 1 << 1, 0, 3 << 1, 2])  # RLE runs, value bytes
    levels.check(memoryview(runs), 0, 12, rep=True)
    levels.check(memoryview(bytes([12 << 1, 2])), 0, 12, rep=False)
    levels.check(memoryview(_packed(rep[4:], 2)), 4, 8, rep=True)  # a page starting at value 4
    for bad in ([0, 2, 2, 2, 0, 2, 2, 2, 0, 2, 2, 2],   # the second entry as a new row
                [0, 2, 2, 1, 2, 2, 2, 2, 0, 2, 2, 2],   # an entry of 3
                [0, 2, 2, 2, 1, 2, 2, 2, 1, 2, 2, 2]):  # the second row merged into the first
        with pytest.raises(pages._Malformed):
            levels.check(memoryview(_packed(bad, 2)), 0, 12, rep=True)
    with pytest.raises(pages._Malformed):  # a run of 2s across an entry start
        levels.check(memoryview(bytes([1 << 1, 0, 7 << 1, 2, 4 << 1, 2])), 0, 12, rep=True)
    with pytest.raises(pages._Malformed):  # a null (definition 1)
        levels.check(memoryview(bytes([5 << 1, 2, 1 << 1, 1, 6 << 1, 2])), 0, 12, rep=False)
    with pytest.raises((pages._Malformed, IndexError)):  # fewer levels than values
        levels.check(memoryview(bytes([11 << 1, 2])), 0, 12, rep=False)


def test_no_allocation_beyond_the_cap():
    """A footer that claims a column chunk larger than _MAX_CHUNK_BYTES is Arrow's to decode."""
    from types import SimpleNamespace

    huge = pages._MAX_CHUNK_BYTES // 4 + 1
    chunk = SimpleNamespace(compression="ZSTD", has_dictionary_page=False, num_values=huge, encodings=("RLE",),
                            data_page_offset=4, total_compressed_size=10, total_uncompressed_size=1 << 40)
    with pytest.raises(pages._Malformed, match="column chunk sizes"):
        pages._chunk_values(memoryview(bytes(64)), chunk, 4, pages._Levels(1, np.ones(1, bool), 1, 1), huge)


def test_without_the_extension(shard, monkeypatch):
    """The byte-stream-split decode in numpy when the native extension is missing: the same table."""
    pf, data = _open(shard)
    names = pf.schema_arrow.names
    ref = pf.read_row_group(1, columns=names)
    monkeypatch.setattr(pages, "_stream_copy", None)
    assert pages.PageReader(pf, data).read_row_group(1, names).equals(ref)


def test_byte_stream_join_matches_numpy():
    sc = pytest.importorskip("datagen._stream_copy", reason="the native extension is not built")
    rng = np.random.default_rng(0)
    for width in (1, 2, 3, 4, 8):
        for n in (0, 1, 7, 1000):
            values = rng.integers(0, 256, size=(n, width), dtype=np.uint8)
            split = np.ascontiguousarray(values.T).reshape(-1)
            out = np.empty(n * width, np.uint8)
            sc.byte_stream_join(out, split, width)
            np.testing.assert_array_equal(out.reshape(n, width), values)
    with pytest.raises(ValueError, match="width 3 does not divide 8"):
        sc.byte_stream_join(np.empty(8, np.uint8), np.zeros(8, np.uint8), 3)
