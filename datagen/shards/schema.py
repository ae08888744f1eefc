"""The shard schema, derived from ``record.FIELDS`` (the one declaration) and the pair sizes.

Column layout (one row per pair):

- "str" fields -> ``string``; "int" -> ``int32``; "float" -> ``float64`` (the field's dtype).
- "array" fields (fixed shape, symbols n, a, c) -> flat ``fixed_size_list<element: T>[prod(shape)]``,
  row-major, with field metadata ``shape`` (JSON, e.g. ``"[32768, 6]"``), ``dtype`` (the stored
  element dtype), ``kind`` and ``doc``. Flat lists, not ``arrow.fixed_shape_tensor``: Hugging Face
  ``datasets`` cannot read the extension type and reads nested lists ~400x slower.
- "joint" fields (first axis = the skeleton's k) -> variable-length ``list<element: T>`` of the
  flattened per-joint values, metadata ``shape`` like ``"[-1, 4, 4]"``.

With ``point_dtype="float16"`` the point-like float32 arrays (``FLOAT16_FIELDS``) are stored as
float16 (0.5 mm quantization on a 1 m character); ``bone_rigid`` and ``to_asset`` keep their dtype.

Schema-level metadata (key ``b"datagen"``, one JSON object) in every file: schema version, the
build parameters' hash (``params_hash``), the shard's task hash, project version, CGAL version,
point dtype, the n/a/c sizes, ``projection`` ("cylinder" or "line": where ``source_proj`` lies,
``[geometry] projection``; "cylinder" for shards written before it was recorded) and
``target_surface`` (the manifest's ``[geometry] target_surface``: "outer" or "all", where
``target_points`` were sampled; "all" for shards written before it was recorded). Shards with the
evaluation ground truth add ``eval`` = ``{"surface": s, "volume": u, "near": m, "surface_mode":
"outer" | "all"}`` and the ``optional`` columns whose size is not 0; without it (``eval`` absent)
a shard has neither, so its bytes do not change.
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

SCHEMA_VERSION = 1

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
        if spec.optional and sizes[spec.shape[0]] == 0:
            continue
        dtype = stored_dtype(name, point_dtype)
        value = _ARROW_TYPES[dtype]
        if spec.kind in ("str", "int", "float"):
            out.append(pa.field(name, value, nullable=False, metadata={"kind": spec.kind, "doc": spec.doc}))
            continue
        shape = field_shape(name, sizes)
        if spec.kind == "array":
            typ = pa.list_(pa.field("element", value, nullable=False), math.prod(shape))
        elif spec.kind == "joint":
            typ = pa.list_(pa.field("element", value, nullable=False))
        else:
            raise ValueError(f"FIELDS[{name!r}].kind={spec.kind!r}: expected str, int, float, array or joint")
        md = {"kind": spec.kind, "shape": json.dumps(list(shape)), "dtype": dtype, "doc": spec.doc}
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

def record_to_row(record: PairRecord, schema: pa.Schema) -> dict:
    """One record as column -> value: python str/int/float for scalars, a flat 1-D numpy array of
    the stored dtype for array fields, a flat array (or list[str] for names) for joint fields.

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


def records_to_table(records, schema: pa.Schema) -> pa.Table:
    """Records (an iterable of PairRecord) as one Arrow table of ``schema``; joint fields of every
    record must agree on k (``len(bone_names)``)."""
    records = list(records)
    rows = [record_to_row(r, schema) for r in records]
    for row, rec in zip(rows, records):
        _check_joint_counts(rec.pair_id, row, schema)
    columns = []
    for field in schema:
        name, typ = field.name, field.type
        vals = [r[name] for r in rows]
        if pa.types.is_fixed_size_list(typ):
            flat = np.concatenate(vals) if vals else np.zeros(0, typ.value_type.to_pandas_dtype())
            columns.append(pa.FixedSizeListArray.from_arrays(pa.array(flat, typ.value_type), type=typ))
        elif pa.types.is_list(typ) and not pa.types.is_string(typ.value_type):
            lengths = np.array([len(v) for v in vals], dtype=np.int32)
            offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int32)  # (rows + 1,)
            flat = np.concatenate(vals) if vals else np.zeros(0, typ.value_type.to_pandas_dtype())
            columns.append(pa.ListArray.from_arrays(pa.array(offsets, pa.int32()), pa.array(flat, typ.value_type),
                                                    type=typ))
        else:
            columns.append(pa.array(vals, typ))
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

def column_to_numpy(column: pa.Array | pa.ChunkedArray, field: pa.Field):
    """One column of ``rows`` values as numpy: "array" fields -> (rows, *shape) of the stored dtype;
    "joint" fields -> list of (k, *per_joint) arrays (list[str] for names); strings -> list[str];
    int/float scalars -> (rows,) array."""
    if isinstance(column, pa.ChunkedArray):  # one chunk (one row group): no concatenation copy
        column = column.chunk(0) if column.num_chunks == 1 else column.combine_chunks()
    kind = FIELDS[field.name].kind if field.name in FIELDS else None
    typ = field.type
    if pa.types.is_fixed_size_list(typ):
        shape = metadata_shape(field) or (typ.list_size,)
        values = column.values if column.offset == 0 else column.flatten()  # flatten() honours slices
        flat = values.to_numpy(zero_copy_only=False)[: len(column) * typ.list_size]  # (rows * prod(shape),)
        return flat.reshape(len(column), *shape)
    if pa.types.is_list(typ):
        per = tuple(s for s in (metadata_shape(field) or (-1,))[1:])
        offsets = column.offsets.to_numpy()  # (rows + 1,) relative to the values buffer
        values = column.values
        if pa.types.is_string(typ.value_type):
            names = values.to_pylist()
            return [names[offsets[i]:offsets[i + 1]] for i in range(len(column))]
        flat = values.to_numpy(zero_copy_only=False)
        return [flat[offsets[i]:offsets[i + 1]].reshape(-1, *per) for i in range(len(column))]
    if pa.types.is_string(typ) or kind == "str":
        return column.to_pylist()
    return column.to_numpy(zero_copy_only=False)


def table_to_arrays(table: pa.Table | pa.RecordBatch) -> dict:
    """Every column of ``table`` via ``column_to_numpy`` (leading axis / list index = row)."""
    return {f.name: column_to_numpy(table.column(f.name), f) for f in table.schema}


def row_to_arrays(table: pa.Table | pa.RecordBatch, i: int) -> dict:
    """Row ``i`` of ``table`` as the record's numpy arrays with their documented shapes
    (e.g. ``source_points`` (n, 6), ``bone_rigid`` (k, 4, 4)); scalars as python values."""
    if not 0 <= i < table.num_rows:
        raise IndexError(f"row {i} of a table with {table.num_rows} rows")
    cols = table_to_arrays(table.slice(i, 1))
    out = {}
    for name, v in cols.items():
        first = v[0]
        out[name] = first.item() if isinstance(first, np.generic) else first
    return out
