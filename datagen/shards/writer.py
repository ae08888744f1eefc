"""Writing shards: deterministic Parquet bytes, atomic renames, completion markers, the index.

Atomicity: every file goes to a temporary name in its own directory (``.NAME.tmp-<pid>``), is
fsynced, then ``os.replace``d onto its final name (and the directory fsynced), so a reader never
sees a truncated ``.parquet``. Order for one shard: parquet (rename) -> ``<shard>.done.json``
marker (rename: sha256, rows, the task hash the shard was built from, its failed pairs, and the
file's identity after its rename); ``index.json`` is written last, after every shard of the run.

Completion is decided from the marker alone (``valid_marker``): a shard is complete when its marker
names the current schema version and task hash and ``os.stat`` of the file still shows the
recorded identity (inode, size, mtime in ns), so a rerun of a complete build reads no shard byte;
``verify=True`` (``datagen build --verify``) also re-hashes the file against the marker's sha256.

Determinism: the same records and ``SchemaMeta`` give the same bytes (no timestamps in Parquet
footers; ``created_by`` names the pyarrow version, so bytes are stable per pyarrow version).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from pathlib import Path
from typing import NamedTuple

import pyarrow as pa
import pyarrow.parquet as pq

from .schema import SCHEMA_VERSION, SchemaMeta, records_to_table, source_groups

#: pairs per Parquet row group (whole sources; a source with more targets alone): the unit of
#: random access and of reader work splitting. At full size 8 pairs of 4-target sources = ~10 MB
#: decoded per group (see bench/reader.py).
ROW_GROUP_PAIRS = 8
ZSTD_LEVEL = 1
MARKER_SUFFIX = ".done.json"
INDEX_NAME = "index.json"
FAILURES_NAME = "failures.parquet"
#: where a build writes its failures table, relative to the output folder: two folders deep,
#: so that neither ``<split>/*.parquet`` nor ``*/*.parquet`` (the globs datasets, polars and
#: DuckDB users type) takes it for data
FAILURES_PATH = f"meta/failures/{FAILURES_NAME}"

#: ``os.stat`` fields a marker records of its shard; the last three must match for the shard to be
#: complete. ``st_dev`` is recorded for diagnosis only: hosts that mount one shared file system
#: (NFS, Lustre) each number it differently, and the path already names the file system.
IDENTITY_FIELDS = ("st_dev", "st_ino", "st_size", "st_mtime_ns")
COMPARED_IDENTITY = ("st_ino", "st_size", "st_mtime_ns")

_TMP_RE = re.compile(r"^\..+\.tmp-\d+$")
#: a shard's path inside the output folder: ``<split>/shard-<12 hex>.parquet`` (a plan's shards,
#: named by their content, ``shard_key_name``) or ``<split>/shard-NNNNN.parquet`` (``shard_name``)
SHARD_PATH_RE = re.compile(r"^[^/]+/shard-(\d{5}|[0-9a-f]{12})\.parquet$")

#: the failures table: one row per pair that could not be built
FAILURES_SCHEMA = pa.schema([
    pa.field("pair_id", pa.string(), nullable=False),
    pa.field("split", pa.string(), nullable=False),
    pa.field("stage", pa.string(), nullable=False),
    pa.field("exception", pa.string(), nullable=False),
    pa.field("message", pa.string(), nullable=False),
], metadata={b"datagen": json.dumps({"schema_version": SCHEMA_VERSION, "table": "failures"}).encode()})


class ShardInfo(NamedTuple):
    rows: int
    bytes: int
    sha256: str
    path: Path
    task_hash: str = ""  # what the shard was built from ("" when not built from a task)
    identity: dict | None = None  # file_identity(path) just after its rename (None: not taken)


def shard_name(i: int) -> str:
    """File name of shard ``i``: ``shard-00000.parquet``."""
    if not isinstance(i, int) or isinstance(i, bool) or not 0 <= i < 100_000:
        raise ValueError(f"shard index {i!r}: expected an integer in [0, 99999]")
    return f"shard-{i:05d}.parquet"


def shard_key_name(key: str) -> str:
    """File name of the shard whose content key is ``key`` (12 hex digits): ``shard-<key>.parquet``."""
    if not re.fullmatch(r"[0-9a-f]{12}", key):
        raise ValueError(f"shard key {key!r}: expected 12 lowercase hex digits")
    return f"shard-{key}.parquet"


def temp_path(path: str | os.PathLike) -> Path:
    """The temporary name ``path`` is written under before its rename (same directory)."""
    path = Path(path)
    return path.with_name(f".{path.name}.tmp-{os.getpid()}")


def folder_files(root: str | os.PathLike, skip: tuple[str, ...] = ()) -> tuple[list[str], list[str]]:
    """(shard files, leftover temporary files) below ``root``, as sorted paths relative to it
    (``train/shard-<key>.parquet``), found in one walk that enters no folder named in ``skip``.
    Shard files: Parquet files other than failure tables and hidden temporaries."""
    root = os.fspath(root)
    shards, temps = [], []
    for folder, subfolders, files in os.walk(root):
        subfolders[:] = [d for d in subfolders if d not in skip]
        rel = os.path.relpath(folder, root)
        prefix = "" if rel == os.curdir else rel.replace(os.sep, "/") + "/"
        for name in files:
            if name.startswith("."):
                if _TMP_RE.match(name):
                    temps.append(prefix + name)
            elif name.endswith(".parquet") and name != FAILURES_NAME:
                shards.append(prefix + name)
    return sorted(shards), sorted(temps)


def shard_files(root: str | os.PathLike) -> list[Path]:
    """Every shard file below ``root``, sorted (see ``folder_files``)."""
    return sorted(Path(root) / p for p in folder_files(root)[0])


def temp_files(directory: str | os.PathLike) -> list[Path]:
    """Leftover temporary files under ``directory`` (recursively), e.g. after a ``kill -9``.

    Removing them is the coordinator's job at the start of a run, before any worker writes.
    """
    return sorted(Path(directory) / p for p in folder_files(directory)[1])


def temps_of(*paths: str | os.PathLike) -> list[Path]:
    """Leftover temporary files (any writer's pid) of the final files ``paths`` (one directory)."""
    paths = [Path(p) for p in paths]
    prefixes = tuple(f".{p.name}.tmp-" for p in paths)
    try:
        with os.scandir(paths[0].parent) as it:
            names = [e.name for e in it if e.name.startswith(prefixes)]
    except FileNotFoundError:
        return []
    return sorted(paths[0].parent / n for n in names if n.rsplit(".tmp-", 1)[1].isdigit())


def sha256_file(path: str | os.PathLike, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def sha256_files(paths: list[Path], jobs: int = 1) -> list[str | None]:
    """sha256 of every file of ``paths`` (None for one that cannot be read), hashed by ``jobs``
    threads (hashlib and file reads release the GIL)."""
    if jobs < 1:
        raise ValueError(f"jobs={jobs!r}: expected an integer >= 1")

    def one(p: Path) -> str | None:
        try:
            return sha256_file(p)
        except OSError:
            return None

    if jobs == 1 or len(paths) < 2:
        return [one(p) for p in paths]
    with ThreadPoolExecutor(max_workers=jobs, thread_name_prefix="sha256") as pool:
        return list(pool.map(one, paths))


def file_identity(path: str | os.PathLike) -> dict:
    """``IDENTITY_FIELDS`` of ``os.stat(path)``: what a marker records of its shard."""
    st = os.stat(path)
    return {k: getattr(st, k) for k in IDENTITY_FIELDS}


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:  # platforms without directory fds
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextmanager
def _named(path: Path):
    """Errors of writes name ``path`` (``write``, ``fsync`` and pyarrow's errors name no file)."""
    try:
        yield
    except OSError as e:
        if e.filename is None and e.errno:
            raise OSError(e.errno, os.strerror(e.errno), str(path)) from e
        raise


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` so that readers see the old file or the whole new one: a
    ``temp_path`` file (which ``temp_files`` finds after a crash), fsynced, then renamed."""
    path = Path(path)
    tmp = temp_path(path)
    try:
        with _named(tmp):
            with open(tmp, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
            _fsync_dir(path.parent)
    finally:
        tmp.unlink(missing_ok=True)


def _leaf_paths(typ: pa.DataType, name: str) -> tuple[str, pa.DataType]:
    """The Parquet leaf column of an Arrow column (lists nest as ``<name>.list.element``) and its type."""
    while pa.types.is_list(typ) or pa.types.is_fixed_size_list(typ):
        name, typ = f"{name}.list.element", typ.value_type
    return name, typ


def _write_parquet_atomic(table: pa.Table, path: Path, groups: list[int], task_hash: str = "",
                          rows: int | None = None) -> ShardInfo:
    """Write ``table`` with the shard encodings to ``path`` atomically, in row groups of ``groups``
    rows each (in order, summing to its rows); returns its ShardInfo (``rows``: what it counts,
    default the table's rows)."""
    if sum(groups) != table.num_rows or any(g < 1 for g in groups):
        raise ValueError(f"row groups {groups}: expected positive sizes summing to {table.num_rows} rows")
    # byte stream split on float32/float64 leaves only: DuckDB cannot decode it on float16 (FLBA)
    floats, scalars = [], []
    for field in table.schema:
        leaf, typ = _leaf_paths(field.type, field.name)
        if pa.types.is_floating(typ) and typ != pa.float16():
            floats.append(leaf)
        if leaf == field.name:
            scalars.append(field.name)
    strings = [_leaf_paths(f.type, f.name)[0] for f in table.schema if pa.types.is_string(_leaf_paths(f.type, f.name)[1])]
    # encoded in memory (the shard's bytes, less than the records already held), hashed from that
    # buffer, written once
    sink = pa.BufferOutputStream()
    with pq.ParquetWriter(
        sink, table.schema, compression="zstd", compression_level=ZSTD_LEVEL,
        use_byte_stream_split=floats or False, use_dictionary=strings or False,
        write_statistics=scalars or False,  # min/max of 200k-value lists cost footer bytes, help nobody
    ) as writer:
        start = 0
        for g in groups:
            writer.write_table(table.slice(start, g), row_group_size=g)
            start += g
        if not groups:
            writer.write_table(table)
    data = sink.getvalue()
    info = ShardInfo(table.num_rows if rows is None else rows, data.size, hashlib.sha256(data).hexdigest(), path,
                     task_hash)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, data)
    info = info._replace(identity=file_identity(path))
    return info


def row_groups(targets: list[int], pairs_per_group: int = ROW_GROUP_PAIRS) -> list[int]:
    """Source rows per row group: consecutive sources while their targets fit ``pairs_per_group``
    (at least one source per group). targets : targets of each source, in order."""
    groups, pairs = [], 0
    for t in targets:
        if groups and pairs + t <= pairs_per_group:
            groups[-1] += 1
            pairs += t
        else:
            groups.append(1)
            pairs = t
    return groups


def write_shard(records, path: str | os.PathLike, schema_meta: SchemaMeta,
                pairs_per_group: int = ROW_GROUP_PAIRS) -> ShardInfo:
    """Write ``records`` (PairRecords, each source's consecutive, in order) as one shard at ``path``
    (one row per source, row groups of at most ``pairs_per_group`` pairs), atomically.

    ``schema_meta`` gives the sizes, point dtype, manifest and task hashes. Raises ValueError (naming
    pair and field) on a record of the wrong shape; then nothing is written and an existing
    ``path`` is left untouched. ``ShardInfo.rows`` counts pairs.
    """
    if not isinstance(pairs_per_group, int) or pairs_per_group < 1:
        raise ValueError(f"pairs_per_group={pairs_per_group!r}: expected a positive integer")
    records = list(records)
    table = records_to_table(records, schema_meta.schema())
    groups = row_groups([b - a for a, b in source_groups(records)], pairs_per_group)
    return _write_parquet_atomic(table, Path(path), groups, schema_meta.task_hash, rows=len(records))


# --- completion markers -------------------------------------------------------------------

def marker_path(path: str | os.PathLike) -> Path:
    path = Path(path)
    return path.with_name(path.name + MARKER_SUFFIX)


def marker_body(path: str | os.PathLike, info: ShardInfo, failures: list[dict] = ()) -> dict:
    """What ``write_marker`` writes for shard ``path``: sha256, rows, bytes, schema version,
    ``info.task_hash``, the file's identity (``info.identity``, else the file's now) and the
    shard's failed pairs (``failures`` rows as in ``write_failures``)."""
    path = Path(path)
    identity = info.identity if info.identity is not None else file_identity(path)
    return {"shard": path.name, "rows": int(info.rows), "bytes": int(info.bytes), "sha256": info.sha256,
            "schema_version": SCHEMA_VERSION, "task_hash": info.task_hash, "identity": identity,
            "failures": list(failures)}


def write_marker(path: str | os.PathLike, info: ShardInfo, failures: list[dict] = ()) -> Path:
    """Write ``<shard>.done.json`` (``marker_body``) atomically, after the shard's rename: from
    then on the shard is complete."""
    out = marker_path(path)
    atomic_write_bytes(out, (json.dumps(marker_body(path, info, failures), sort_keys=True, indent=1) + "\n").encode())
    return out


def read_marker(path: str | os.PathLike) -> dict | None:
    """The marker of shard ``path`` as a dict, None when missing, unreadable or malformed."""
    try:
        with open(os.fspath(path) + MARKER_SUFFIX, "rb") as f:  # marker_path, without pathlib's cost
            body = json.loads(f.read())
    except (OSError, ValueError):
        return None
    keys = {"rows": int, "bytes": int, "sha256": str, "identity": dict}
    if not isinstance(body, dict) or any(not isinstance(body.get(k), t) for k, t in keys.items()):
        return None
    if any(not isinstance(body["identity"].get(k), int) for k in COMPARED_IDENTITY):
        return None
    if not isinstance(body.setdefault("failures", []), list):
        return None
    return body


def same_file(marker: dict, st: os.stat_result) -> bool:
    """True when ``st`` (``os.stat`` of a shard) shows the file its ``marker`` recorded: the same
    inode, size and mtime (see ``COMPARED_IDENTITY``)."""
    return all(marker["identity"][k] == getattr(st, k) for k in COMPARED_IDENTITY)


def valid_marker(path: str | os.PathLike, task_hash: str | None = None, verify: bool = False) -> dict | None:
    """The marker of shard ``path`` when the shard is complete, else None (a missing shard too).

    Complete: the marker parses, names the current schema version and, if given, ``task_hash``,
    and ``os.stat`` of the file matches the identity it recorded (``same_file``: a file replaced,
    rewritten or touched since is not complete); no byte of the shard is read. ``verify`` also
    re-hashes the file against the marker's sha256 (what ``datagen build --verify`` does).
    """
    body = read_marker(path)
    if body is None or body.get("schema_version") != SCHEMA_VERSION:
        return None
    if task_hash is not None and body.get("task_hash") != task_hash:
        return None
    try:
        ok = same_file(body, os.stat(path)) and (not verify or sha256_file(path) == body["sha256"])
    except OSError:
        return None
    return body if ok else None


def marker_valid(path: str | os.PathLike, verify: bool = False) -> bool:
    """True when shard ``path`` is complete (see ``valid_marker``)."""
    return valid_marker(path, verify=verify) is not None


# --- index and failures -------------------------------------------------------------------

def write_failures(path: str | os.PathLike, rows) -> ShardInfo:
    """Write the failures table (pair_id, split, stage, exception, message), atomically.

    ``rows`` : iterable of dicts with those keys (``exception`` = the exception type's name),
    kept in the given order.
    """
    rows = list(rows)
    names = FAILURES_SCHEMA.names
    for i, r in enumerate(rows):
        missing = [k for k in names if k not in r]
        if missing:
            raise ValueError(f"failure row {i}: missing keys {missing}, expected {names}")
    cols = [pa.array([str(r[k]) for r in rows], pa.string()) for k in names]
    table = pa.Table.from_arrays(cols, schema=FAILURES_SCHEMA)
    return _write_parquet_atomic(table, Path(path), [len(rows)] if rows else [])


def write_index(out_dir: str | os.PathLike, shards_by_split: dict, failures_path: str | os.PathLike | None = None,
                provenance: dict | None = None) -> Path:
    """Write ``out_dir/index.json`` atomically (call it last): per shard its split, path relative to
    ``out_dir``, rows, bytes, sha256, schema version and task hash, plus the failures table's path.

    ``shards_by_split`` : split name -> list of ShardInfo (paths inside ``out_dir``).
    ``provenance`` : what built the folder (``dataset``, ``manifest``, ``manifest_hash``), kept at the top.
    """
    out_dir = Path(out_dir)
    root, cwd = os.path.join(os.path.realpath(out_dir), ""), os.getcwd()  # root ends with a separator
    real_folders: dict[str, str] = {}  # a shard's folder -> its real path: one realpath per folder
    shards = []
    for split in sorted(shards_by_split):
        for info in sorted(shards_by_split[split], key=lambda s: str(s.path)):
            folder, name = os.path.split(os.path.join(cwd, os.fspath(info.path)))
            if folder not in real_folders:
                real_folders[folder] = os.path.realpath(folder)
            real = os.path.join(real_folders[folder], name)
            if not real.startswith(root):
                raise ValueError(f"shard {info.path} is not inside the index folder {out_dir}")
            rel = real[len(root):]
            shards.append({"split": str(split), "path": rel.replace(os.sep, "/"), "rows": int(info.rows),
                           "bytes": int(info.bytes), "sha256": info.sha256, "schema_version": SCHEMA_VERSION,
                           **({"task_hash": info.task_hash} if info.task_hash else {})})
    failures = None
    if failures_path is not None:
        fp = Path(failures_path)
        fp = (fp if fp.is_absolute() else Path.cwd() / fp).resolve()
        failures = fp.relative_to(root).as_posix() if fp.is_relative_to(root) else str(fp)
    splits = {}
    for s in shards:
        splits[s["split"]] = splits.get(s["split"], 0) + s["rows"]
    body = {**(provenance or {}), "schema_version": SCHEMA_VERSION, "rows": sum(splits.values()),
            "splits": splits, "shards": shards, "failures": failures}
    out = out_dir / INDEX_NAME
    atomic_write_bytes(out, _json_text(body, "shards").encode())
    return out


def _json_text(body: dict, rows_key: str) -> str:
    """``body`` as indented JSON text with one line per item of its list ``body[rows_key]`` (each
    item by the C encoder: the pure-Python indenting one takes seconds for 60,000 shards)."""
    parts = []
    for key, value in body.items():
        if key == rows_key and value:
            rows = ",\n".join("  " + json.dumps(row) for row in value)
            parts.append(f" {json.dumps(key)}: [\n{rows}\n ]")
        else:
            parts.append(f" {json.dumps(key)}: " + json.dumps(value, indent=1).replace("\n", "\n "))
    return "{\n" + ",\n".join(parts) + "\n}\n"


def read_index(out_dir: str | os.PathLike) -> dict:
    """``out_dir/index.json`` as a dict (FileNotFoundError when absent, ValueError when malformed)."""
    path = Path(out_dir) / INDEX_NAME
    try:
        body = json.loads(path.read_text())
    except ValueError as e:
        raise ValueError(f"{path}: not JSON ({e})") from e
    if not isinstance(body, dict) or not isinstance(body.get("shards"), list):
        raise ValueError(f"{path}: expected an object with a 'shards' list")
    for i, s in enumerate(body["shards"]):
        if not isinstance(s, dict) or not all(k in s for k in ("split", "path", "rows", "bytes", "sha256")):
            raise ValueError(f"{path}: shards[{i}] lacks split/path/rows/bytes/sha256")
        p = Path(s["path"])
        if p.is_absolute() or ".." in p.parts:
            raise ValueError(f"{path}: shards[{i}].path {s['path']!r} leaves the folder (expected a relative path)")
    return body
