"""Shards: schema derived from FIELDS, round trip, determinism, atomicity, markers, index, validate."""

from __future__ import annotations

import itertools
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

import datagen
from datagen.cli import main as cli_main
from datagen.record import FIELDS as ALL_FIELDS
from datagen.shards import (FLOAT16_FIELDS, SCHEMA_VERSION, SchemaMeta, arrow_schema, marker_valid, read_marker,
                            row_to_arrays, schema_metadata, shard_name, table_to_arrays, temp_files, write_failures,
                            write_index, write_marker, write_shard)
from datagen.shards.schema import duckdb_pairs_sql, field_per, pair_columns, row_group_pairs
from datagen.shards.validate import Problem, synthetic_records, validate_dir

N, A, C = 64, 16, 8
META = SchemaMeta(N, A, C, "float32", "params-hash-123")

# the fields of every pair (the optional evaluation ground truth is tested in test_eval.py)
FIELDS = {k: v for k, v in ALL_FIELDS.items() if not v.optional}
STORED = {k: v for k, v in FIELDS.items() if v.per != "derived"}


def records(count: int, seed: int = 0, split: str = "train", start: int = 0) -> list:
    """``count`` pairs, numbered from ``start``: pairs j of source j // 3 (3 targets per source)."""
    rng = np.random.default_rng(seed)
    out = []
    for g, js in itertools.groupby(range(start, start + count), key=lambda j: j // 3):
        out += synthetic_records([f"char{g}|walk:{g}|run:{j}|lbs|{j}" for j in js], rng, N, A, C,
                                 n_joints=3 + g % 5, split=split)
    return out


def build_dir(root: Path, meta: SchemaMeta = META, rows=(5, 4), test_rows: int = 3, failures: bool = True) -> dict:
    """A complete shard folder: train shards of ``rows`` rows, one test shard, markers, index."""
    by_split = {"train": [], "test": []}
    start = 0
    for i, r in enumerate(rows):
        info = write_shard(records(r, seed=i, start=start), root / "train" / shard_name(i), meta, pairs_per_group=2)
        write_marker(info.path, info)
        by_split["train"].append(info)
        start += r
    info = write_shard(records(test_rows, seed=99, split="test", start=1000), root / "test" / shard_name(0), meta)
    by_split["test"].append(info)
    fp = None
    if failures:
        fp = root / "failures.parquet"
        write_failures(fp, [{"pair_id": "bad|x:0|y:0|lbs", "split": "train", "stage": "load",
                             "exception": "AssetFormatError", "message": "truncated GLB"}])
    write_index(root, by_split, fp)
    return by_split


# --- schema -------------------------------------------------------------------------------

def test_schema_is_derived_from_fields():
    s = arrow_schema(N, A, C)
    assert s.names == list(STORED) and "target_proj" not in s.names  # derived, not stored
    for name, spec in STORED.items():
        f = s.field(name)
        assert field_per(f) == spec.per, name
        typ = f.type.value_type if spec.per == "pair" else f.type  # per pair: one list element per target
        if spec.per == "pair":
            assert pa.types.is_list(f.type), name
        if spec.kind == "array":
            assert pa.types.is_fixed_size_list(typ), name
            shape = json.loads(f.metadata[b"shape"])
            sym = {"n": N, "a": A, "c": C}
            assert shape == [sym.get(x, x) for x in spec.shape], name
            assert typ.list_size == int(np.prod(shape)), name
            assert f.metadata[b"dtype"].decode() == spec.dtype
        elif spec.kind == "joint":
            assert pa.types.is_list(typ), name
            assert json.loads(f.metadata[b"shape"]) == [-1, *spec.shape[1:]], name
        elif spec.kind == "str":
            assert typ == pa.string()
        else:
            assert typ == {"int32": pa.int32(), "float64": pa.float64()}[spec.dtype]
    assert s.field("source_points").metadata[b"shape"] == b"[64, 6]"
    assert s.field("bone_rigid").metadata[b"shape"] == b"[-1, 4, 4]"
    assert pair_columns(s) == [n for n, v in STORED.items() if v.per == "pair"]


def _leaf(typ: pa.DataType) -> pa.DataType:
    while pa.types.is_list(typ) or pa.types.is_fixed_size_list(typ):
        typ = typ.value_type
    return typ


def test_float16_storage_only_for_point_fields():
    s16 = arrow_schema(N, A, C, "float16")
    for name in STORED:
        value = _leaf(s16.field(name).type)
        if name in FLOAT16_FIELDS:
            assert value == pa.float16(), name
        else:
            assert value != pa.float16(), name
    assert _leaf(s16.field("bone_rigid").type) == pa.float32()
    assert _leaf(s16.field("to_asset").type) == pa.float64()
    with pytest.raises(ValueError, match="point_dtype"):
        arrow_schema(N, A, C, "bfloat16")
    with pytest.raises(ValueError, match="n=0"):
        arrow_schema(0, A, C)


def test_file_metadata(tmp_path):
    info = write_shard(records(3), tmp_path / shard_name(0), META)
    meta = schema_metadata(pq.read_schema(info.path))
    assert meta["schema_version"] == SCHEMA_VERSION
    assert meta["params_hash"] == "params-hash-123"
    assert meta["projection"] == "cylinder"
    line = SchemaMeta(N, A, C, projection="line")
    assert SchemaMeta.from_schema(line.schema()) == line
    assert meta["datagen_version"] == datagen.__version__
    assert meta["cgal_version"] and isinstance(meta["cgal_version"], str)
    assert (meta["point_dtype"], meta["n_points"], meta["n_anchors"], meta["n_completion"]) == ("float32", N, A, C)
    assert SchemaMeta.from_schema(pq.read_schema(info.path)) == META
    md = pq.ParquetFile(info.path).metadata
    col = {md.row_group(0).column(j).path_in_schema: md.row_group(0).column(j) for j in range(md.num_columns)}
    assert "BYTE_STREAM_SPLIT" in col["source_points.list.element"].encodings
    assert col["source_points.list.element"].compression == "ZSTD"
    assert not col["source_points.list.element"].has_dictionary_page


# --- round trip ---------------------------------------------------------------------------

@pytest.mark.parametrize("point_dtype", ["float32", "float16"])
def test_round_trip(tmp_path, point_dtype):
    recs = records(7)  # sources of 3, 3 and 1 targets
    info = write_shard(recs, tmp_path / shard_name(0), SchemaMeta(N, A, C, point_dtype), pairs_per_group=4)
    assert info.rows == 7 and info.bytes == info.path.stat().st_size
    pf = pq.ParquetFile(info.path)
    assert pf.metadata.num_rows == 3  # one row per source
    assert row_group_pairs(pf.metadata) == [3, 4]  # whole sources, at most 4 pairs (but one source)
    table = pq.read_table(info.path)
    cols = table_to_arrays(table)
    for i, rec in enumerate(recs):
        row = row_to_arrays(table, i)
        assert list(row) == list(FIELDS)
        for name, spec in FIELDS.items():
            want, got = getattr(rec, name), row[name]
            if spec.kind in ("str", "int", "float") or name == "bone_names":
                assert got == want, name
                continue
            assert got.shape == np.asarray(want).shape, name
            if point_dtype == "float16" and name in FLOAT16_FIELDS:
                assert got.dtype == np.float16
                tol = 5e-4 if name != "target_proj" else 2e-3  # derived from the float16 source_proj
                np.testing.assert_allclose(got.astype(np.float32), want, atol=tol, rtol=0, err_msg=name)
            else:
                assert got.dtype == np.asarray(want).dtype, name
                np.testing.assert_array_equal(got, want, err_msg=name)  # target_proj: the builder's bits
        np.testing.assert_array_equal(cols["source_points"][i], row["source_points"])
        np.testing.assert_array_equal(cols["target_proj"][i], row["target_proj"])


def test_a_source_is_stored_once(tmp_path):
    """Per-source fields differing between one source's records are refused; the records of a
    source must be consecutive."""
    recs = records(3)
    recs[1].source_points = recs[1].source_points.copy()
    write_shard(recs, tmp_path / shard_name(0), META)  # equal values in another array: fine
    recs[1].source_points[0, 0] += 0.5
    with pytest.raises(ValueError, match=r"pair 'char0\|walk:0\|run:1\|lbs\|1' field source_points: differs"):
        write_shard(recs, tmp_path / shard_name(1), META)
    recs = records(6)
    with pytest.raises(ValueError, match="not consecutive"):
        write_shard([*recs[:2], *recs[3:], recs[2]], tmp_path / shard_name(2), META)


def test_shape_mismatch_names_pair_and_field(tmp_path):
    recs = records(2)
    recs[1].source_points = recs[1].source_points[:-1]
    path = tmp_path / shard_name(0)
    with pytest.raises(ValueError, match=r"field source_points: shape \(63, 6\), expected \(64, 6\)"):
        write_shard(recs, path, META)
    recs = records(2)
    recs[0].bone_rigid = recs[0].bone_rigid[:-1]
    with pytest.raises(ValueError, match="bone_rigid.*expected k="):
        write_shard(recs, path, META)
    assert list(tmp_path.iterdir()) == []  # nothing, not even a temp file


def test_other_readers(tmp_path, monkeypatch):
    """datasets, polars and DuckDB open the shards (one row per source), and the card's one-liners
    give one row per pair with the pairs' values."""
    info32 = write_shard(records(5), tmp_path / "f32" / shard_name(0), META)
    info16 = write_shard(records(5), tmp_path / "f16" / shard_name(0), SchemaMeta(N, A, C, "float16"))
    monkeypatch.setenv("HF_DATASETS_OFFLINE", "1")
    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf"))
    import datasets
    import duckdb
    import polars as pl
    for info in (info32, info16):
        table = pq.read_table(info.path)
        ds = datasets.load_dataset("parquet", data_files=str(info.path), split="train", cache_dir=str(tmp_path / "hfc"))
        assert ds.num_rows == 2
        got = np.asarray(ds[1]["source_points"], dtype=np.float32).reshape(N, 6)
        want = row_to_arrays(table, 3)["source_points"].astype(np.float32)  # pair 3 is source 1's first
        np.testing.assert_array_equal(got, want)
        got = np.asarray(ds[1]["target_points"][1], dtype=np.float32).reshape(N, 6)
        np.testing.assert_array_equal(got, row_to_arrays(table, 4)["target_points"].astype(np.float32))
        df = pl.read_parquet(info.path)
        assert df.shape == (2, len(STORED))
        flat = df.explode(pair_columns(table.schema))
        assert flat["pair_id"].to_list() == [r.pair_id for r in records(5)]
        rows = duckdb.sql(duckdb_pairs_sql(str(info.path), table.schema)).fetchall()
        names = duckdb.sql(duckdb_pairs_sql(str(info.path), table.schema)).columns
        assert len(rows) == 5 and set(names) == set(STORED)
        for i, r in enumerate(rows):
            pair = dict(zip(names, r))
            ref = row_to_arrays(table, i)
            assert pair["pair_id"] == ref["pair_id"] and pair["source_frame"] == ref["source_frame"]
            np.testing.assert_array_equal(np.asarray(pair["target_anchors"], np.float32),
                                          ref["target_anchors"].reshape(-1).astype(np.float32))


# --- determinism and atomicity ------------------------------------------------------------

def test_deterministic_bytes(tmp_path):
    a = write_shard(records(6, seed=3), tmp_path / "a" / shard_name(0), META)
    b = write_shard(records(6, seed=3), tmp_path / "b" / shard_name(0), META)
    assert a.path.read_bytes() == b.path.read_bytes()
    assert a.sha256 == b.sha256
    c = write_shard(records(6, seed=4), tmp_path / "c" / shard_name(0), META)
    assert c.sha256 != a.sha256
    assert temp_files(tmp_path) == []


def test_failed_write_keeps_old_file_and_leaves_no_temp(tmp_path):
    path = tmp_path / shard_name(0)
    good = write_shard(records(3), path, META)
    before = path.read_bytes()
    recs = records(3)
    recs[2].anchor_idx = recs[2].anchor_idx[:3]
    with pytest.raises(ValueError):
        write_shard(recs, path, META)
    assert path.read_bytes() == before and good.sha256 == read_sha(path)
    assert sorted(p.name for p in tmp_path.iterdir()) == [shard_name(0)]


def read_sha(path: Path) -> str:
    import hashlib
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_temp_files_found(tmp_path):
    (tmp_path / "train").mkdir()
    stale = tmp_path / "train" / f".{shard_name(3)}.tmp-12345"
    stale.write_bytes(b"PAR1 truncated")
    (tmp_path / "train" / "notes.txt").write_text("x")
    assert temp_files(tmp_path) == [stale]


def test_shard_name():
    assert shard_name(0) == "shard-00000.parquet"
    assert shard_name(123) == "shard-00123.parquet"
    with pytest.raises(ValueError, match="-1"):
        shard_name(-1)


# --- markers, index, failures -------------------------------------------------------------

def test_marker(tmp_path):
    path = tmp_path / shard_name(0)
    assert not marker_valid(path)
    info = write_shard(records(3), path, META)
    assert not marker_valid(path)  # no marker yet
    write_marker(path, info)
    m = read_marker(path)
    st = os.stat(path)
    assert (m["rows"], m["bytes"], m["sha256"]) == (3, info.bytes, info.sha256)
    assert m["identity"] == {"st_dev": st.st_dev, "st_ino": st.st_ino, "st_size": st.st_size,
                             "st_mtime_ns": st.st_mtime_ns}
    assert marker_valid(path) and marker_valid(path, verify=True)
    # same size, other content, the old mtime put back: the identity matches, only the hash tells
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert marker_valid(path) and not marker_valid(path, verify=True)


def test_marker_identity_decides_without_reading(tmp_path, monkeypatch):
    """A touched, replaced or truncated file is incomplete, and the check hashes nothing (the
    bytes it reads are measured in tests/test_resume.py)."""
    import datagen.shards.writer as writer

    path = tmp_path / shard_name(0)
    write_marker(path, write_shard(records(3), path, META))
    st = os.stat(path)
    monkeypatch.setattr(writer, "sha256_file", lambda p, *a: pytest.fail(f"{p} re-hashed"))
    assert marker_valid(path)
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 1000))  # touched
    assert not marker_valid(path)
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert marker_valid(path)
    monkeypatch.undo()
    copy = tmp_path / "copy"
    copy.write_bytes(path.read_bytes())  # the same bytes and mtime in another file (inode)
    os.utime(copy, ns=(st.st_atime_ns, st.st_mtime_ns))
    os.replace(copy, path)
    assert not marker_valid(path)
    write_marker(path, writer.ShardInfo(3, st.st_size, read_marker(path)["sha256"], path))  # identity of now
    assert marker_valid(path, verify=True)
    with open(path, "r+b") as f:
        f.truncate(st.st_size - 10)
    assert not marker_valid(path)


def test_sha256_files_in_threads(tmp_path):
    import hashlib

    from datagen.shards.writer import sha256_files

    paths = [tmp_path / f"f{i}" for i in range(5)]
    for i, p in enumerate(paths):
        p.write_bytes(bytes([i]) * (1000 * i))
    expected = [hashlib.sha256(p.read_bytes()).hexdigest() for p in paths]
    assert sha256_files(paths, jobs=3) == sha256_files(paths) == expected
    assert sha256_files([tmp_path / "missing"], jobs=2) == [None]
    with pytest.raises(ValueError, match="jobs=0"):
        sha256_files(paths, jobs=0)


def test_index_and_failures(tmp_path):
    by_split = build_dir(tmp_path)
    index = json.loads((tmp_path / "index.json").read_text())
    assert index["schema_version"] == SCHEMA_VERSION
    assert index["failures"] == "failures.parquet"
    assert index["splits"] == {"test": 3, "train": 9} and index["rows"] == 12
    listed = {(s["split"], s["path"]): s for s in index["shards"]}
    for split, infos in by_split.items():
        for info in infos:
            s = listed[(split, f"{split}/{info.path.name}")]
            assert (s["rows"], s["bytes"], s["sha256"]) == (info.rows, info.bytes, info.sha256)
    fail = pq.read_table(tmp_path / "failures.parquet").to_pylist()
    assert fail == [{"pair_id": "bad|x:0|y:0|lbs", "split": "train", "stage": "load",
                     "exception": "AssetFormatError", "message": "truncated GLB"}]
    with pytest.raises(ValueError, match="missing keys"):
        write_failures(tmp_path / "f2.parquet", [{"pair_id": "x"}])
    with pytest.raises(ValueError, match="not inside"):
        write_index(tmp_path / "train", by_split)
    assert temp_files(tmp_path) == []


# --- validate ------------------------------------------------------------------------------

@pytest.mark.parametrize("point_dtype", ["float32", "float16"])
def test_validate_passes_on_good_shards(tmp_path, point_dtype, capsys):
    build_dir(tmp_path, SchemaMeta(N, A, C, point_dtype))
    assert validate_dir(tmp_path) == []
    assert cli_main(["validate", str(tmp_path)]) == 0
    assert "ok: 3 shards, 12 rows" in capsys.readouterr().out


def _rewrite_column(path: Path, name: str, row: int, fn) -> None:
    """Replace ``name`` of pair ``row`` in shard ``path`` by ``fn(value)`` (a numpy array), keeping
    the schema (a per-source column: the value of the pair's source, so all its pairs)."""
    table = pq.read_table(path)
    field = table.schema.field(name)
    counts = [len(v) for v in table.column("pair_id").to_pylist()]
    src = int(np.searchsorted(np.cumsum(counts), row, side="right"))
    values = table.column(name).to_pylist()
    holder, key = (values, src) if field_per(field) == "source" else (values[src], row - sum(counts[:src]))
    orig = np.asarray(holder[key])
    holder[key] = fn(orig.astype(np.float64)).astype(orig.dtype).tolist()
    col = pa.array(values, field.type)
    table = table.set_column(table.schema.get_field_index(name), field, col)
    pq.write_table(table, path, row_group_size=1)


CORRUPTIONS = [
    ("source_points", 3, lambda v: np.where(np.arange(v.size) == 7, np.nan, v), "finite"),
    ("source_points", 1, lambda v: v * 1.01, "unit_normals"),
    ("bone_rigid", 2, lambda v: v * np.where(np.arange(v.size) == 0, 1.2, 1.0), "rigid"),
    ("target_bones", 4, lambda v: v - 0.01, "target_bones"),
    ("anchor_idx", 1, lambda v: np.where(np.arange(v.size) == 1, v[0], v), "anchor_idx"),
    ("anchor_idx", 2, lambda v: np.where(np.arange(v.size) == 1, N, v), "anchor_idx"),
    ("completion_dist", 0, lambda v: v[::-1], "completion_dist"),
    ("source_bone", 3, lambda v: v + 100, "source_bone"),
    ("bone_parents", 0, lambda v: np.where(np.arange(v.size) == 0, 0, v), "bone_parents"),
    ("target_anchors", 2, lambda v: v * 1.5, "extent"),
    ("to_asset", 1, lambda v: v * np.r_[np.zeros(12), np.ones(4)], "to_asset"),
]


@pytest.mark.parametrize("column,row,fn,check", CORRUPTIONS, ids=[f"{c[0]}-{c[3]}" for c in CORRUPTIONS])
def test_validate_names_the_failed_check(tmp_path, column, row, fn, check, capsys):
    build_dir(tmp_path, failures=False)
    shard = tmp_path / "train" / shard_name(0)
    _rewrite_column(shard, column, row, fn)
    problems = validate_dir(tmp_path)
    hits = [p for p in problems if p.check == check]
    assert hits, problems
    assert any(p.shard == "train/shard-00000.parquet" and p.row == row and p.column == column for p in hits), hits
    # the rewritten file no longer matches index.json either
    assert any(p.check == "index" and ("sha256" in p.message or "bytes" in p.message) for p in problems)
    assert cli_main(["validate", str(tmp_path)]) == 1
    out = capsys.readouterr().out
    assert f"train/shard-00000.parquet row {row} column {column}: {check}:" in out


def test_validate_reports_bone_extent_after_a_failed_rigid_check(tmp_path):
    """A row whose bone_rigid is not rigid still gets its bone extents checked."""
    build_dir(tmp_path, failures=False)
    shard = tmp_path / "train" / shard_name(0)
    _rewrite_column(shard, "bone_rigid", 1, lambda v: v * np.where(np.arange(v.size) == 0, 1.2, 1.0))
    _rewrite_column(shard, "source_bones", 1, lambda v: v * 3.0)
    found = {(p.row, p.column, p.check) for p in validate_dir(tmp_path)}
    assert {(1, "bone_rigid", "rigid"), (1, "source_bones", "extent")} <= found, found


def test_validate_folder_level_problems(tmp_path):
    build_dir(tmp_path)
    (tmp_path / "failures.parquet").unlink()
    extra = write_shard(records(2, start=50), tmp_path / "train" / shard_name(7), META)
    write_shard(records(2, start=0), tmp_path / "train" / shard_name(8), META)  # duplicate pair ids
    write_shard(records(1, split="test", start=60), tmp_path / "train" / shard_name(9), META)  # wrong split
    problems = validate_dir(tmp_path)
    checks = {(p.shard, p.check) for p in problems}
    assert ("failures.parquet", "failures") in checks
    assert (f"train/{extra.path.name}", "index") in checks
    (tmp_path / "index.json").unlink()
    problems = validate_dir(tmp_path)
    assert Problem("index.json", None, None, "index", "missing (written last by a complete build)") in problems
    assert any(p.check == "unique_pair_id" and p.shard == "train/shard-00008.parquet" for p in problems)


def test_validate_schema_problems(tmp_path):
    path = tmp_path / shard_name(0)
    write_shard(records(2), path, META)
    table = pq.read_table(path)
    # drop a column; keep the metadata
    pq.write_table(table.drop_columns(["completion_dist"]).replace_schema_metadata(table.schema.metadata), path)
    problems = validate_dir(tmp_path)
    assert any(p.check == "schema" and p.column == "completion_dist" for p in problems), problems
    meta = json.loads(table.schema.metadata[b"datagen"])
    meta["schema_version"] = 99
    pq.write_table(table.replace_schema_metadata({b"datagen": json.dumps(meta).encode()}), path)
    assert any(p.check == "schema_version" for p in validate_dir(tmp_path))
    path.write_bytes(b"not parquet")
    assert any(p.check == "readable" for p in validate_dir(tmp_path))


def test_core_imports_without_torch():
    code = ("import sys, datagen.shards, datagen.shards.validate, datagen.shards.writer, datagen.cli; "
            "assert 'torch' not in sys.modules, 'torch imported'")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=Path(__file__).resolve().parents[1],
                   env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])})
