"""The shard schema, derived from ``record.FIELDS`` (the one declaration) and the pair sizes.

Layout (schema version 2): **one row per source**, holding its k_t targets. A record field's
``per`` says where it lives:

- ``per="source"`` fields (the source's points, projections, bones, frame, ...) are columns of
  their record type: "str" -> ``string``; "int" -> ``int32``; "float" -> ``float64``; "array"
  fields (fixed shape, symbols n, a, c) -> flat ``fixed_size_list<element: T>[prod(shape)]``,
  row-major; "joint" fields (first axis = the skeleton's k) -> ``list<element: T>`` of the
  flattened per-joint values.
- ``per="pair"`` fields (pair_id, the target's points, anchors, bone motions, ground truth) are
  ``list<element: X>`` of that type X, one element per target, in the order of the pairs.
- ``per="derived"`` fields are not stored: ``target_proj`` is ``cylinders.carry_projections``
  of the stored ``source_proj``, ``bone_rigid`` and ``source_bone``, computed by the builder and
  by every reader with that one function (``DERIVED``).

Field metadata: ``kind``, ``per``, ``shape`` (JSON, the per-pair shape, e.g. ``"[32768, 6]"``,
-1 = joints), ``dtype`` (the stored element dtype) and ``doc``. Flat lists, not
``arrow.fixed_shape_tensor``: Hugging Face ``datasets`` cannot read the extension type and reads
nested lists ~400x slower. Row groups hold whole sources, at most ``writer.ROW_GROUP_PAIRS``
pairs each (a source with more targets alone); a row group's pair count is the value count of
its ``pair_id`` column chunk (``row_group_pairs``: footer only). One row per pair: expand the
``per="pair"`` lists (``table_to_arrays`` / ``row_to_arrays`` here, ``datagen.reader``; in
DuckDB ``UNNEST`` them together, see the dataset card).

With ``point_dtype="float16"`` the point-like float32 arrays (``FLOAT16_FIELDS``) are stored as
float16 (0.5 mm quantization on a 1 m character); ``bone_rigid`` and ``to_asset`` keep their dtype.

Schema-level metadata (key ``b"datagen"``, one JSON object) in every file: schema version, the
build parameters' hash (``params_hash``), the shard's task hash, project version, CGAL version,
point dtype, the n/a/c sizes, ``projection`` ("cylinder" or "line": where ``source_proj`` lies,
``[geometry] projection``) and ``target_surface`` (the manifest's ``[geometry] target_surface``:
"outer" or "all", where ``target_points`` were sampled). Shards with the evaluation ground truth
add ``eval`` = ``{"surface": s, "volume": u, "near": m, "surface_mode": "outer" | "all"}`` and the
``optional`` columns whose size is not 0; without it (``eval`` absent) a shard has neither, so
its bytes do not change.
"""

from __future__ import annotations

import functools
import json
import math
from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from .. import __version__, constants
from ..record import FIELDS, PairRecord

SCHEMA_VERSION = 2

#: what each schema version was, for the error a folder of another version gets
SCHEMA_LAYOUTS = {1: "one row per pair", 2: "one row per source, its targets in list columns"}

#: key of the schema-level metadata (a JSON object) in every shard
META_KEY = b"datagen"

#: point-like float32 arrays that ``point_dtype="float16"`` stores as float16
FLOAT16_FIELDS = frozenset({
    "source_points", "target_points", "source_proj", "target_proj",
    "target_anchors", "completion_anchors", "completion_dist",
})

POINT_DTYPES = ("float32", "float16")

#: where ``source_proj`` lies (manifest ``[geometry] projection``): cylinder surface or bone segment
PROJECTIONS = ("cylinder", "line")

#: where ``target_points`` are sampled (manifest ``[geometry] target_surface``)
TARGET_SURFACES = ("outer", "all")

_ARROW_TYPES = {
    "str": pa.string(), "bool": pa.bool_(), "int32": pa.int32(), "int64": pa.int64(), "float16": pa.float16(),
    "float32": pa.float32(), "float64": pa.float64(),
}


def cgal_version() -> str:
    """Version of CGAL that ``cgal_wrap`` was built against; "unknown" only if the extension is missing."""
    try:
        from cgal_wrap import CGAL_VERSION
    except ImportError:
        return "unknown"
    return str(CGAL_VERSION)


@dataclass(frozen=True, slots=True)
class SchemaMeta:
    """What a shard's schema depends on, and what it records about its provenance."""

    n_points: int = constants.N_POINTS
    n_anchors: int = constants.N_ANCHORS
    n_completion: int = constants.N_COMPLETION
    point_dtype: str = "float32"
    params_hash: str = ""  # the build parameters its pairs depend on (plan.Plan.params_hash)
    target_surface: str = "outer"
    task_hash: str = ""   # what exactly the shard was built from (see executors.base.task_hash)
    eval: dict | None = None  # the ground truth's sizes and surface mode; None: no ground truth
    projection: str = "cylinder"  # where source_proj lies (manifest [geometry] projection)

    def schema(self) -> pa.Schema:
        return arrow_schema(self.n_points, self.n_anchors, self.n_completion, self.point_dtype,
                            params_hash=self.params_hash, target_surface=self.target_surface,
                            task_hash=self.task_hash, eval=self.eval, projection=self.projection)

    @classmethod
    def from_schema(cls, schema: pa.Schema) -> "SchemaMeta":
        """Inverse of ``schema()`` (reads the ``b"datagen"`` metadata); ValueError when absent."""
        meta = schema_metadata(schema)
        return cls(int(meta["n_points"]), int(meta["n_anchors"]), int(meta["n_completion"]),
                   str(meta["point_dtype"]), str(meta.get("params_hash", "")),
                   str(meta.get("target_surface", "all")), str(meta.get("task_hash", "")), meta.get("eval"),
                   str(meta.get("projection", "cylinder")))


#: the ground truth's sizes: size symbol -> key of the ``eval`` metadata
EVAL_SIZES = {"s": "surface", "u": "volume", "m": "near"}
SURFACE_MODES = ("outer", "all")


def _sizes(n_points: int, n_anchors: int, n_completion: int, eval: dict | None = None) -> dict[str, int]:
    sizes = {"n": n_points, "a": n_anchors, "c": n_completion}
    for sym, v in sizes.items():
        if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 1:
            raise ValueError(f"pair size {sym}={v!r}: expected a positive integer")
    ev = {} if eval is None else eval
    if not isinstance(ev, dict) or (ev and ev.get("surface_mode") not in SURFACE_MODES):
        raise ValueError(f"eval={eval!r}: expected None or {{surface, volume, near, surface_mode in {SURFACE_MODES}}}")
    for sym, key in EVAL_SIZES.items():
        v = ev.get(key, 0)
        if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 0:
            raise ValueError(f"eval.{key}={v!r}: expected an integer >= 0")
        sizes[sym] = v
    return {k: int(v) for k, v in sizes.items()}


def field_shape(name: str, sizes: dict[str, int]) -> tuple[int, ...]:
    """Concrete shape of field ``name``: symbols n/a/c/s/u/m replaced by ``sizes``, k by -1 (per row)."""
    spec = FIELDS[name]
    return tuple(-1 if s == "k" else sizes[s] if isinstance(s, str) else int(s) for s in spec.shape)


def stored_dtype(name: str, point_dtype: str) -> str:
    """Element dtype of ``name`` on disk (float16 for ``FLOAT16_FIELDS`` when asked)."""
    if point_dtype not in POINT_DTYPES:
        raise ValueError(f"point_dtype={point_dtype!r}: expected one of {POINT_DTYPES}")
    if point_dtype == "float16" and name in FLOAT16_FIELDS:
        return "float16"
    return FIELDS[name].dtype


def arrow_schema(n_points: int = constants.N_POINTS, n_anchors: int = constants.N_ANCHORS,
                 n_completion: int = constants.N_COMPLETION, point_dtype: str = "float32",
                 params_hash: str = "", target_surface: str = "outer", task_hash: str = "",
                 eval: dict | None = None, projection: str = "cylinder") -> pa.Schema:
    """The Arrow schema of a shard for pairs of ``n_points`` points, ``n_anchors`` anchors and
    ``n_completion`` completion anchors, with the ground truth ``eval`` describes (see the module
    docstring; None: none); one field per ``FIELDS`` entry present, in declaration order.
    ``target_surface`` ("outer" / "all") and ``projection`` ("cylinder" / "line") are recorded in
    the metadata."""
    sizes = _sizes(n_points, n_anchors, n_completion, eval)
    if target_surface not in TARGET_SURFACES:
        raise ValueError(f"target_surface={target_surface!r}: expected one of {TARGET_SURFACES}")
    if projection not in PROJECTIONS:
        raise ValueError(f"projection={projection!r}: expected one of {PROJECTIONS}")
    out = []
    for name, spec in FIELDS.items():
        if spec.per == "derived" or (spec.optional and sizes[spec.shape[0]] == 0):
            continue
        dtype = stored_dtype(name, point_dtype)
        value = _ARROW_TYPES[dtype]
        md = {"kind": spec.kind, "per": spec.per, "doc": spec.doc}
        if spec.kind in ("str", "int", "float"):
            typ = value
        else:
            shape = field_shape(name, sizes)
            if spec.kind == "array":
                typ = pa.list_(pa.field("element", value, nullable=False), math.prod(shape))
            elif spec.kind == "joint":
                typ = pa.list_(pa.field("element", value, nullable=False))
            else:
                raise ValueError(f"FIELDS[{name!r}].kind={spec.kind!r}: expected str, int, float, array or joint")
            md.update(shape=json.dumps(list(shape)), dtype=dtype)
        if spec.per == "pair":
            typ = pa.list_(pa.field("element", typ, nullable=False))
        out.append(pa.field(name, typ, nullable=False, metadata=md))
    meta = {
        "schema_version": SCHEMA_VERSION, "params_hash": str(params_hash), "task_hash": str(task_hash),
        "datagen_version": __version__, "cgal_version": cgal_version(), "point_dtype": point_dtype,
        "n_points": sizes["n"], "n_anchors": sizes["a"], "n_completion": sizes["c"],
        "target_surface": target_surface, "projection": projection,
    }
    if eval:
        meta["eval"] = {**{key: sizes[sym] for sym, key in EVAL_SIZES.items()}, "surface_mode": eval["surface_mode"]}
    return pa.schema(out, metadata={META_KEY: json.dumps(meta, sort_keys=True).encode()})


def schema_metadata(schema: pa.Schema) -> dict:
    """The ``b"datagen"`` JSON object of a shard's schema; ValueError when missing or unreadable."""
    raw = (schema.metadata or {}).get(META_KEY)
    if raw is None:
        raise ValueError("schema has no b'datagen' metadata: not a datagen shard")
    try:
        meta = json.loads(raw)
    except (ValueError, UnicodeDecodeError) as e:
        raise ValueError(f"b'datagen' schema metadata is not JSON: {e}") from e
    if not isinstance(meta, dict):
        raise ValueError(f"b'datagen' schema metadata is {type(meta).__name__}: expected a JSON object")
    return meta


def schema_version_message(version) -> str:
    """Why a shard of schema ``version`` cannot be read, and what to do."""
    what = SCHEMA_LAYOUTS.get(version, "unknown")
    return (f"schema version {version!r} ({what}), expected {SCHEMA_VERSION} ({SCHEMA_LAYOUTS[SCHEMA_VERSION]}): "
            f"rebuild the folder with this datagen (`datagen build MANIFEST --out DIR`), or read it with the "
            f"datagen that wrote it")


def metadata_shape(field: pa.Field) -> tuple[int, ...] | None:
    """Per-row shape recorded in a field's metadata (-1 = joints), None for scalar fields."""
    raw = (field.metadata or {}).get(b"shape")
    return None if raw is None else _parse_shape(raw)


@functools.lru_cache(maxsize=256)
def _parse_shape(raw: bytes) -> tuple[int, ...]:
    shape = json.loads(raw)
    if not isinstance(shape, list) or not all(isinstance(s, int) and (s > 0 or s == -1) for s in shape):
        raise ValueError(f"field metadata shape {raw!r}: expected a JSON list of positive ints (or -1)")
    return tuple(shape)


# --- records -> table ---------------------------------------------------------------------

def source_key(record: PairRecord) -> tuple:
    """What identifies a record's source: (split, character, source motion, frame, skinning)."""
    return (record.split, record.character, record.source_motion, int(record.source_frame), record.skinning)


def record_to_row(record: PairRecord, schema: pa.Schema) -> dict:
    """One record as column -> its stored value (a pair's element for ``per="pair"`` columns):
    python str/int/float for scalars, a flat 1-D numpy array of the stored dtype for array
    fields, a flat array (or list[str] for names) for joint fields.

    Raises ValueError naming the pair, the field, the shape found and the shape expected.
    """
    row = {}
    for field in schema:
        name = field.name
        spec = FIELDS[name]
        value = getattr(record, name)
        if value is None and spec.optional:
            raise ValueError(f"pair {record.pair_id!r} field {name}: missing (the shard's schema has ground truth)")
        if spec.kind == "str":
            if not isinstance(value, str):
                raise ValueError(f"pair {record.pair_id!r} field {name}: got {type(value).__name__}, expected str")
            row[name] = value
        elif spec.kind == "int":
            row[name] = int(value)
        elif spec.kind == "float":
            row[name] = float(value)
        elif spec.kind == "joint" and spec.dtype == "str":
            row[name] = [str(s) for s in value]
        else:
            shape = metadata_shape(field)
            arr = np.asarray(value)
            ok = arr.ndim == len(shape) and all(s == -1 or s == d for s, d in zip(shape, arr.shape))
            if not ok:
                raise ValueError(f"pair {record.pair_id!r} field {name}: shape {arr.shape}, expected {tuple(shape)} "
                                 "(-1 = number of joints)")
            dtype = field.metadata[b"dtype"].decode()
            if arr.dtype.kind == "f" and np.dtype(dtype).kind in "iu":
                raise ValueError(f"pair {record.pair_id!r} field {name}: dtype {arr.dtype}, expected integers")
            row[name] = np.ascontiguousarray(arr, dtype=dtype).reshape(-1)  # (prod(shape),)
    return row


def _same(a, b) -> bool:
    if a is b:
        return True
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.shape == b.shape and bool(np.array_equal(a, b))
    return a == b


def source_groups(records: list[PairRecord]) -> list[tuple[int, int]]:
    """[start, stop) of each source's records: runs of one ``source_key``. ValueError when a
    source's records are not consecutive."""
    groups, seen = [], set()
    for i, r in enumerate(records):
        key = source_key(r)
        if groups and key == source_key(records[groups[-1][0]]):
            groups[-1][1] = i + 1
            continue
        if key in seen:
            raise ValueError(f"pair {r.pair_id!r}: the records of source {key} are not consecutive")
        seen.add(key)
        groups.append([i, i + 1])
    return [(a, b) for a, b in groups]


def _arrow_array(vals: list, typ: pa.DataType) -> pa.Array:
    """One column (or a list column's elements) of type ``typ`` from stored values (record_to_row's)."""
    if pa.types.is_fixed_size_list(typ):
        flat = np.concatenate(vals) if vals else np.zeros(0, typ.value_type.to_pandas_dtype())
        return pa.FixedSizeListArray.from_arrays(pa.array(flat, typ.value_type), type=typ)
    if pa.types.is_list(typ) and not pa.types.is_string(typ.value_type):
        offsets = np.zeros(len(vals) + 1, np.int32)
        np.cumsum([len(v) for v in vals], out=offsets[1:])
        flat = np.concatenate(vals) if vals else np.zeros(0, typ.value_type.to_pandas_dtype())
        return pa.ListArray.from_arrays(pa.array(offsets, pa.int32()), pa.array(flat, typ.value_type), type=typ)
    return pa.array(vals, typ)


def records_to_table(records, schema: pa.Schema) -> pa.Table:
    """Records (an iterable of PairRecord; each source's consecutive, in order) as one Arrow
    table of ``schema``: one row per source. ValueError (naming pair and field) when a record's
    ``per="source"`` field differs from its source's first record's, or a joint field's k from
    ``len(bone_names)``."""
    records = list(records)
    rows = [record_to_row(r, schema) for r in records]
    for row, rec in zip(rows, records):
        _check_joint_counts(rec.pair_id, row, schema)
    groups = source_groups(records)
    for a, b in groups:
        for field in schema:
            if FIELDS[field.name].per != "source":
                continue
            for i in range(a + 1, b):  # the same object (as make_pairs gives) or equal stored values
                if not _same(getattr(records[i], field.name), getattr(records[a], field.name)) and \
                        not _same(rows[i][field.name], rows[a][field.name]):
                    raise ValueError(f"pair {records[i].pair_id!r} field {field.name}: differs from pair "
                                     f"{records[a].pair_id!r} of the same source (a per-source field)")
    starts = np.array([a for a, _ in groups] + [len(records)], np.int32)  # (sources + 1,)
    columns = []
    for field in schema:
        name, typ = field.name, field.type
        if FIELDS[name].per == "source":
            columns.append(_arrow_array([rows[a][name] for a, _ in groups], typ))
        else:
            inner = _arrow_array([r[name] for r in rows], typ.value_type)
            columns.append(pa.ListArray.from_arrays(pa.array(starts, pa.int32()), inner, type=typ))
    return pa.Table.from_arrays(columns, schema=schema)


def _check_joint_counts(pair_id: str, row: dict, schema: pa.Schema) -> None:
    k = len(row["bone_names"])
    for field in schema:
        if FIELDS[field.name].kind != "joint":
            continue
        per = math.prod(s for s in metadata_shape(field) if s != -1)
        if len(row[field.name]) != k * per:
            raise ValueError(f"pair {pair_id!r} field {field.name}: {len(row[field.name]) // max(per, 1)} joints, "
                             f"expected k={k} (len(bone_names))")


# --- table -> arrays ----------------------------------------------------------------------

#: fields that are not stored: name -> (the stored fields it is computed from, how)
DERIVED = {"target_proj": (("source_proj", "bone_rigid", "source_bone"), "cylinders.carry_projections")}


def field_per(field: pa.Field) -> str:
    """Where a shard column's values live: "source" or "pair" (its field metadata)."""
    return (field.metadata or {}).get(b"per", b"pair").decode()


def pair_fields(stored) -> list[str]:
    """The pair fields that the stored columns ``stored`` give: those stored, and the derived
    ones whose inputs are stored, in ``FIELDS`` order."""
    return [n for n in FIELDS if n in stored or (n in DERIVED and all(d in stored for d in DERIVED[n][0]))]


def stored_columns(columns) -> list[str]:
    """The stored columns a read of the pair fields ``columns`` needs: the derived fields'
    inputs in their place, and ``pair_id`` (it gives each source's target count)."""
    out = []
    for c in columns:
        out += DERIVED[c][0] if c in DERIVED else [c]
    return list(dict.fromkeys([*out, "pair_id"]))


def row_group_pairs(metadata) -> list[int]:
    """Pairs in each row group of a shard, from its footer alone (``pq.FileMetaData``): the value
    count of the ``pair_id`` column chunk (sources are never written without a target)."""
    leaf = next((i for i in range(metadata.num_columns) if metadata.schema.column(i).path.split(".")[0] == "pair_id"),
                None)
    if leaf is None:
        raise ValueError("shard has no pair_id column")
    return [metadata.row_group(g).column(leaf).num_values for g in range(metadata.num_row_groups)]


def target_counts(table: pa.Table | pa.RecordBatch) -> np.ndarray:
    """(sources,) int64: targets of each source row of ``table``, from a ``per="pair"`` column."""
    for field in table.schema:
        if field_per(field) == "pair":
            col = table.column(field.name)
            col = col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col
            return np.diff(col.offsets.to_numpy()).astype(np.int64)
    raise ValueError(f"columns {table.schema.names}: none is per pair (read pair_id too to expand sources)")


def column_to_numpy(column: pa.Array | pa.ChunkedArray, field: pa.Field):
    """One column as numpy, one entry per source row (``per="source"``) or per pair (``per="pair"``,
    the lists' elements in order): "array" fields -> (entries, *shape) of the stored dtype;
    "joint" fields -> list of (k, *per_joint) arrays (list[str] for names); strings -> list[str];
    int/float scalars -> (entries,) array. Views of the Arrow buffers where the layout allows."""
    if isinstance(column, pa.ChunkedArray):  # one chunk (one row group): no concatenation copy
        column = column.chunk(0) if column.num_chunks == 1 else column.combine_chunks()
    typ = field.type
    if field_per(field) == "pair":
        column, typ = column.flatten(), typ.value_type  # flatten() honours slices
    kind = FIELDS[field.name].kind if field.name in FIELDS else None
    if pa.types.is_fixed_size_list(typ):
        shape = metadata_shape(field) or (typ.list_size,)
        values = column.values if column.offset == 0 else column.flatten()
        flat = values.to_numpy(zero_copy_only=False)[: len(column) * typ.list_size]  # (entries * prod(shape),)
        return flat.reshape(len(column), *shape)
    if pa.types.is_list(typ):
        per = tuple(s for s in (metadata_shape(field) or (-1,))[1:])
        offsets = column.offsets.to_numpy()  # (entries + 1,) relative to the values buffer
        values = column.values
        if pa.types.is_string(typ.value_type):
            names = values.to_pylist()
            return [names[offsets[i]:offsets[i + 1]] for i in range(len(column))]
        flat = values.to_numpy(zero_copy_only=False)
        return [flat[offsets[i]:offsets[i + 1]].reshape(-1, *per) for i in range(len(column))]
    if pa.types.is_string(typ) or kind == "str":
        return column.to_pylist()
    return column.to_numpy(zero_copy_only=False)


def _derive(name: str, get) -> np.ndarray:
    """Derived field ``name`` of one pair; ``get(field)`` gives its stored inputs."""
    from ..geometry.cylinders import carry_projections

    if name == "target_proj":
        proj = get("source_proj")
        return carry_projections(proj, get("bone_rigid"), get("source_bone"), dtype=proj.dtype)
    raise KeyError(name)


def table_pairs(table: pa.Table | pa.RecordBatch, columns=None, start: int = 0, stop: int | None = None
                ) -> list[dict]:
    """The pairs ``[start, stop)`` of a table of source rows: one dict per pair, column -> value,
    in order.

    Source-level values are shared by the pairs of a source (the same numpy views, no copy);
    derived fields (``DERIVED``) are computed when ``columns`` asks for them (default: every
    stored field plus the derivable ones). Arrays are read-only views of the Arrow buffers.
    """
    names = table.schema.names
    columns = pair_fields(names) if columns is None else list(columns)
    counts = target_counts(table)
    need = stored_columns(columns)
    if "pair_id" not in names and "pair_id" not in columns:  # another per-pair column gives the counts
        need.remove("pair_id")
    missing = [c for c in need if c not in names]
    if missing:
        raise ValueError(f"column(s) {missing} not in the table: expected names from {names}")
    cols = {c: column_to_numpy(table.column(c), table.schema.field(c)) for c in need}
    shared = {c for c in need if field_per(table.schema.field(c)) == "source"}
    derived = [c for c in columns if c in DERIVED]
    src_of = np.repeat(np.arange(len(counts)), counts)  # (pairs,) source row of each pair
    out = []
    for j in range(start, len(src_of) if stop is None else stop):
        r = src_of[j]
        vals = {c: v[r] if c in shared else v[j] for c, v in cols.items()}
        for c in derived:
            vals[c] = _derive(c, vals.__getitem__)
        out.append({c: vals[c] for c in columns})
    return out


def table_to_arrays(table: pa.Table | pa.RecordBatch, columns=None) -> dict:
    """The pairs of ``table`` column-wise: leading axis / list index = pair (source rows
    expanded, derived fields computed; see ``table_pairs``). "array" fields -> (pairs, *shape);
    joint fields, strings -> lists; scalars -> (pairs,) arrays; [] for each column of a table
    without pairs."""
    pairs = table_pairs(table, columns)
    if not pairs:
        return {c: [] for c in (pair_fields(table.schema.names) if columns is None else columns)}
    out = {}
    for c in pairs[0]:
        vals = [p[c] for p in pairs]
        kind = FIELDS[c].kind if c in FIELDS else None
        out[c] = np.stack(vals) if kind == "array" else np.asarray(vals, FIELDS[c].dtype) \
            if kind in ("int", "float") else vals
    return out


def row_to_arrays(table: pa.Table | pa.RecordBatch, i: int) -> dict:
    """Pair ``i`` of ``table`` (pairs counted over its source rows) as the record's numpy arrays
    with their documented shapes (e.g. ``source_points`` (n, 6), ``bone_rigid`` (k, 4, 4),
    ``target_proj`` derived); scalars as python values."""
    counts = target_counts(table)
    if not 0 <= i < int(counts.sum()):
        raise IndexError(f"pair {i} of a table with {int(counts.sum())} pairs")
    r = int(np.searchsorted(np.cumsum(counts), i, side="right"))
    first = int(counts[:r].sum())
    pair = table_pairs(table.slice(r, 1))[i - first]
    return {k: v.item() if isinstance(v, np.generic) else v for k, v in pair.items()}


def pair_columns(schema: pa.Schema | None = None) -> list[str]:
    """The ``per="pair"`` columns of ``schema`` (default: of every shard without ground truth)."""
    schema = arrow_schema() if schema is None else schema
    return [f.name for f in schema if field_per(f) == "pair"]


def duckdb_pairs_sql(files: str, schema: pa.Schema | None = None) -> str:
    """DuckDB SQL giving one row per pair of the shards ``files`` (a path or glob): the per-pair
    lists unnested side by side, each source's columns repeated (``target_proj`` is derived:
    ``datagen.reader`` or ``table_to_arrays`` compute it). Splits with and without ground truth
    are read by column name (theirs NULL where a shard has none), so ``schema`` should hold
    every split's columns."""
    cols = pair_columns(schema)
    return (f"SELECT * EXCLUDE ({', '.join(cols)}), " + ", ".join(f"UNNEST({c}) AS {c}" for c in cols)
            + f" FROM read_parquet('{files}', union_by_name = true)")


def pairs_table(table: pa.Table | pa.RecordBatch) -> pa.Table:
    """``table`` (source rows) as one row per pair: the per-pair lists flattened (no copy), each
    source's columns repeated (``target_proj``, derived, is not among them). The Arrow
    equivalent of the card's DuckDB ``UNNEST``."""
    counts = target_counts(table)
    take = pa.array(np.repeat(np.arange(len(counts)), counts))
    cols, fields = [], []
    for f in table.schema:
        col = table.column(f.name)
        col = col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col
        if field_per(f) == "pair":
            cols.append(col.flatten())
            fields.append(pa.field(f.name, f.type.value_type, nullable=False, metadata=f.metadata))
        else:
            cols.append(col.take(take))
            fields.append(f)
    return pa.Table.from_arrays(cols, schema=pa.schema(fields, metadata=table.schema.metadata))
