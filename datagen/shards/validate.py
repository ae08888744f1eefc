"""``datagen validate DIR``: schema and invariant checks on a shard folder.

Checks (the name printed with each problem):

- ``index``: ``DIR/index.json`` present, every listed shard present with the listed rows, bytes,
  sha256 (every shard re-hashed, by ``--jobs`` threads) and schema version, no unlisted shard;
  ``provenance``: every shard's metadata names the index's manifest hash and the shard's task
  hash (no shard of another build under its name); ``failures``: the failures table it names
  exists and has the failures schema.
- ``readable``, ``metadata``, ``schema_version``, ``schema`` (field names and Arrow types vs the
  schema derived from ``FIELDS`` and the file's sizes), ``shape`` (field metadata shape / dtype).
- Per row group: ``targets`` (every source row has a target, every per-pair column as many).
- Per pair (rows count pairs, each source's targets in order; ``target_proj`` is derived, not
  stored): ``finite`` (every float), ``unit_normals``, ``anchor_idx`` (in range, unique),
  ``joint_count`` (joint fields agree on k), ``source_bone`` and ``bone_parents`` (valid joint
  indices, parents acyclic), ``completion_dist`` (>= 0, non-increasing), ``bone_radius`` (>= 0),
  ``rigid`` (R^T R = I, det 1, last row 0 0 0 1), ``target_bones`` (= bone_rigid applied to source_bones), ``extent``
  (every coordinate in [-1, 1]), ``to_asset`` (affine, invertible), ``skinning`` (lbs | dqs),
  ``split`` (= the index's split), ``unique_pair_id`` (over the folder).
- Ground truth, in shards whose metadata has ``eval`` (its columns are then part of ``schema``
  and ``shape``): ``finite``, ``unit_normals`` and ``extent`` of ``eval_surface``, ``extent``
  of ``eval_volume``, ``eval_sign`` (``eval_inside`` = ``eval_sdf < 0``, the same for the
  near-surface set).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ..errors import ConfigError
from ..geometry.cylinders import carry_projections
from ..geometry.transforms import quat_to_matrix
from ..record import FIELDS, PairRecord
from .schema import (SCHEMA_VERSION, arrow_schema, field_per, row_group_pairs, schema_metadata,
                     schema_version_message, table_to_arrays, target_counts)
from .writer import FAILURES_SCHEMA, INDEX_NAME, read_index, sha256_files, shard_files

# tolerances, per stored point dtype (float16 keeps ~3 significant digits: 0.5 mm on 1 m)
NORMAL_TOL = {"float32": 1e-3, "float16": 5e-3}      # | |n| - 1 |
TRANSFER_TOL = {"float32": 2e-4, "float16": 2e-3}    # absolute; 1e-4 of the [-1, 1] box for float32
RIGID_TOL = 1e-4                                     # max |R^T R - I|, |det R - 1| (bone_rigid is float32)
EXTENT_BOX = 1.0 + 1e-6                              # coordinates live in [-1, 1]^3 (pipeline: 0.95)
TO_ASSET_MAX_COND = 1e12                             # condition number above which to_asset is singular
SKINNING = ("lbs", "dqs")

_COORD_FIELDS = ("source_points", "target_points", "source_proj", "target_proj", "target_anchors",
                 "completion_anchors", "source_bones", "target_bones", "eval_surface", "eval_volume")
_EVAL_SIGNS = (("eval_sdf", "eval_inside"), ("eval_near_sdf", "eval_near_inside"))


class Problem(NamedTuple):
    """One failed check: ``shard`` relative to the folder, ``row`` in the shard (None: file-level)."""

    shard: str
    row: int | None
    column: str | None
    check: str
    message: str

    def __str__(self) -> str:
        where = self.shard + ("" if self.row is None else f" row {self.row}") + \
            ("" if self.column is None else f" column {self.column}")
        return f"{where}: {self.check}: {self.message}"


# --- per-row invariants ---------------------------------------------------------------------

def _bad_rows(mask: np.ndarray) -> list[int]:
    return [int(i) for i in np.flatnonzero(mask)]


def _check_fixed(cols: dict, point_dtype: str, n_points: int) -> list[tuple[int, str, str, str]]:
    """Vectorized checks on the fixed-shape columns of one row group; (row, column, check, message)."""
    out = []
    for name, v in cols.items():
        if isinstance(v, np.ndarray) and v.dtype.kind == "f":
            bad = ~np.isfinite(v.reshape(len(v), -1))  # (rows, values)
            for r in _bad_rows(bad.any(1)):
                out.append((r, name, "finite", f"{int(bad[r].sum())} non-finite values"))
    f = {k: (v.astype(np.float64) if isinstance(v, np.ndarray) and v.dtype.kind == "f" else v) for k, v in cols.items()}
    tol = NORMAL_TOL[point_dtype]
    for name in ("source_points", "target_points", "eval_surface"):
        if name in f:
            err = np.abs(np.linalg.norm(f[name][..., 3:], axis=-1) - 1.0)  # (rows, n)
            err = np.where(np.isfinite(err), err, 0.0).max(1)  # (rows,)
            for r in _bad_rows(err > tol):
                out.append((r, name, "unit_normals", f"| |n| - 1 | = {err[r]:.3g} > {tol:g}"))
    if "anchor_idx" in f:
        idx = f["anchor_idx"]  # (rows, a)
        for r in range(len(idx)):
            lo, hi = int(idx[r].min()), int(idx[r].max())
            if lo < 0 or hi >= n_points:
                out.append((r, "anchor_idx", "anchor_idx", f"indices in [{lo}, {hi}], expected [0, {n_points})"))
            elif len(np.unique(idx[r])) != idx.shape[1]:
                out.append((r, "anchor_idx", "anchor_idx", f"{idx.shape[1] - len(np.unique(idx[r]))} repeated indices"))
    if "completion_dist" in f:
        d = f["completion_dist"]  # (rows, c)
        for r in range(len(d)):
            if (d[r] < 0).any():
                out.append((r, "completion_dist", "completion_dist", f"min {d[r].min():.3g} < 0"))
            elif (np.diff(d[r]) > 0).any():
                j = int(np.flatnonzero(np.diff(d[r]) > 0)[0])
                out.append((r, "completion_dist", "completion_dist",
                            f"increases at {j}: {d[r][j]:.6g} -> {d[r][j + 1]:.6g} (expected non-increasing)"))
    for name in _COORD_FIELDS:
        if name in f and FIELDS[name].kind == "array":
            xyz = f[name][..., :3]
            m = np.where(np.isfinite(xyz), np.abs(xyz), 0.0).reshape(len(xyz), -1).max(1)  # (rows,)
            for r in _bad_rows(m > EXTENT_BOX):
                out.append((r, name, "extent", f"max |coordinate| {m[r]:.4g} outside [-1, 1]"))
    if "to_asset" in f:
        for r, m in enumerate(f["to_asset"]):
            if not np.isfinite(m).all():
                continue
            if np.abs(m[3] - [0, 0, 0, 1]).max() > 1e-9:
                out.append((r, "to_asset", "to_asset", f"last row {m[3].tolist()}, expected [0, 0, 0, 1]"))
            elif np.linalg.cond(m) > TO_ASSET_MAX_COND:
                out.append((r, "to_asset", "to_asset", f"not invertible (condition number {np.linalg.cond(m):.3g})"))
    for sdf, inside in _EVAL_SIGNS:
        if sdf in f and inside in f:
            bad = (f[inside] != (f[sdf] < 0)) & np.isfinite(f[sdf])  # (rows, u); NaN: reported as finite
            for r in _bad_rows(bad.any(1)):
                out.append((r, inside, "eval_sign", f"{int(bad[r].sum())} of {bad.shape[1]} points have "
                            f"{inside} != ({sdf} < 0)"))
    if "skinning" in f:
        for r, s in enumerate(f["skinning"]):
            if s not in SKINNING:
                out.append((r, "skinning", "skinning", f"{s!r}, expected one of {SKINNING}"))
    return out


def _check_joints(cols: dict, point_dtype: str) -> list[tuple[int, str, str, str]]:
    """Per-row checks that involve the skeleton (k varies per row)."""
    out = []
    rows = len(next(iter(cols.values())))
    tol = TRANSFER_TOL[point_dtype]
    for r in range(rows):
        for name in ("source_bones", "target_bones"):  # first: the checks below stop at a row's first failure
            if name in cols:
                m = np.nan_to_num(np.abs(cols[name][r]), nan=0.0).max(initial=0.0)
                if m > EXTENT_BOX:
                    out.append((r, name, "extent", f"max |coordinate| {m:.4g} outside [-1, 1]"))
        if "bone_names" in cols:
            k = len(cols["bone_names"][r])
        elif "bone_parents" in cols:
            k = len(cols["bone_parents"][r])
        else:  # nothing gives k: the extents above are all there is to check
            continue
        bad_count = [n for n in ("bone_parents", "source_bones", "target_bones", "bone_radius", "bone_rigid")
                     if n in cols and len(cols[n][r]) != k]
        if bad_count:
            for n in bad_count:
                out.append((r, n, "joint_count", f"{len(cols[n][r])} joints, expected k={k} (len(bone_names))"))
            continue
        if "source_bone" in cols:
            sb = cols["source_bone"][r]
            if sb.min() < 0 or sb.max() >= k:
                out.append((r, "source_bone", "source_bone", f"joint indices in [{sb.min()}, {sb.max()}], expected [0, {k})"))
                continue
        if "bone_parents" in cols:
            p = cols["bone_parents"][r].astype(np.int64)
            if ((p < -1) | (p >= k)).any() or (p == np.arange(k)).any():
                out.append((r, "bone_parents", "bone_parents", f"parents {p.tolist()}: expected -1 or another joint in [0, {k})"))
            elif not _acyclic(p):
                out.append((r, "bone_parents", "bone_parents", "parent links form a cycle"))
        if "bone_radius" in cols:
            rad = cols["bone_radius"][r]
            if np.isfinite(rad).all() and (rad < 0).any():
                out.append((r, "bone_radius", "bone_radius", f"min {rad.min():.3g} < 0"))
        if "bone_rigid" not in cols:
            continue
        M = cols["bone_rigid"][r].astype(np.float64)  # (k, 4, 4)
        if not np.isfinite(M).all():
            continue
        R = M[:, :3, :3]
        orth = np.abs(np.einsum("kji,kjl->kil", R, R) - np.eye(3)).max(axis=(1, 2))  # (k,)
        det = np.linalg.det(R)  # (k,)
        last = np.abs(M[:, 3] - [0, 0, 0, 1]).max(1)  # (k,)
        bad = (orth > RIGID_TOL) | (np.abs(det - 1) > RIGID_TOL) | (last > 1e-6)
        if bad.any():
            j = int(np.flatnonzero(bad)[0])
            out.append((r, "bone_rigid", "rigid", f"joint {j}: max|R^T R - I| = {orth[j]:.3g}, det = {det[j]:.6g}, "
                        f"last row {M[j, 3].tolist()} (expected a rotation, det 1, last row 0 0 0 1)"))
            continue
        if {"source_bones", "target_bones"} <= cols.keys():
            sbn = cols["source_bones"][r].astype(np.float64).reshape(k, 2, 3)  # (k, head/tail, 3)
            pred = np.einsum("kij,ksj->ksi", R, sbn) + M[:, None, :3, 3]  # (k, 2, 3)
            err = np.abs(pred - cols["target_bones"][r].reshape(k, 2, 3)).max(axis=(1, 2))  # (k,)
            if np.nanmax(err, initial=0.0) > tol:
                j = int(np.nanargmax(err))
                out.append((r, "target_bones", "target_bones", f"joint {j} is {err[j]:.3g} from bone_rigid applied to "
                            f"source_bones (tolerance {tol:g})"))
    return out


def _acyclic(parents: np.ndarray) -> bool:
    """parents : (k,) int, -1 = root; True when every chain of parent links ends at a root."""
    k = len(parents)
    state = np.zeros(k, np.int8)  # 0 unknown, 1 on the current chain, 2 reaches a root
    for start in range(k):
        chain, j = [], start
        while j != -1 and state[j] == 0:
            state[j] = 1
            chain.append(j)
            j = int(parents[j])
        if j != -1 and state[j] == 1:
            return False
        state[chain] = 2
    return True


def _check_joint_finite(cols: dict) -> list[tuple[int, str, str, str]]:
    out = []
    for name, v in cols.items():
        if FIELDS.get(name, (None,))[0] == "joint" and FIELDS[name].dtype.startswith("float"):
            for r, arr in enumerate(v):
                bad = int((~np.isfinite(arr)).sum())
                if bad:
                    out.append((r, name, "finite", f"{bad} non-finite values"))
    return out


# --- one shard ------------------------------------------------------------------------------

def _check_schema(name: str, schema: pa.Schema) -> tuple[list[Problem], dict | None]:
    try:
        meta = schema_metadata(schema)
    except ValueError as e:
        return [Problem(name, None, None, "metadata", str(e))], None
    if meta.get("schema_version") != SCHEMA_VERSION:
        return [Problem(name, None, None, "schema_version", schema_version_message(meta.get("schema_version")))], None
    try:
        expected = arrow_schema(meta["n_points"], meta["n_anchors"], meta["n_completion"], meta["point_dtype"],
                                eval=meta.get("eval"))
    except (KeyError, ValueError, TypeError) as e:
        return [Problem(name, None, None, "metadata", f"bad sizes or point dtype in metadata: {e!r}")], None
    out = []
    got = {f.name: f for f in schema}
    for f in expected:
        g = got.get(f.name)
        if g is None:
            out.append(Problem(name, None, f.name, "schema", "column missing"))
        elif g.type != f.type:
            out.append(Problem(name, None, f.name, "schema", f"type {g.type}, expected {f.type}"))
        else:
            for key in (b"shape", b"dtype"):
                want, have = (f.metadata or {}).get(key), (g.metadata or {}).get(key)
                if want != have:
                    out.append(Problem(name, None, f.name, "shape", f"metadata {key.decode()} {have!r}, expected {want!r}"))
    for extra in got.keys() - set(expected.names):
        out.append(Problem(name, None, extra, "schema", "column not in the schema"))
    return out, meta


def validate_shard(path: str | Path, name: str | None = None, split: str | None = None,
                   pair_ids: dict | None = None) -> list[Problem]:
    """Problems of one shard file. ``name``: how problems name it; ``split``: the split every row
    must carry; ``pair_ids``: pair id -> (shard, row) seen so far (updated; duplicates reported)."""
    path = Path(path)
    name = name or path.name
    try:
        pf = pq.ParquetFile(path)
    except Exception as e:  # pyarrow raises ArrowInvalid / OSError for corrupt files
        return [Problem(name, None, None, "readable", f"cannot read Parquet ({type(e).__name__}: {e})")]
    problems, meta = _check_schema(name, pf.schema_arrow)
    if problems or meta is None:
        return problems
    point_dtype, n_points = meta["point_dtype"], int(meta["n_points"])
    group_pairs = row_group_pairs(pf.metadata)
    row0 = 0
    for g in range(pf.metadata.num_row_groups):
        try:
            table = pf.read_row_group(g)
        except Exception as e:
            problems.append(Problem(name, row0, None, "readable", f"row group {g}: {type(e).__name__}: {e}"))
            row0 += group_pairs[g]
            continue
        if table.num_rows == 0:  # a shard whose every pair failed is valid and empty
            continue
        bad = _check_targets(table)
        if bad:
            problems += [Problem(name, row0, None, "targets", f"row group {g}: {msg}") for msg in bad]
            row0 += group_pairs[g]
            continue
        cols = table_to_arrays(table, table.schema.names)  # the stored fields (nothing derived to check)
        found = _check_fixed(cols, point_dtype, n_points) + _check_joint_finite(cols) + _check_joints(cols, point_dtype)
        for r, col, check, msg in sorted(found, key=lambda t: (t[0], t[1], t[2])):
            problems.append(Problem(name, row0 + r, col, check, msg))
        for r in range(len(cols["pair_id"])):
            if split is not None and cols["split"][r] != split:
                problems.append(Problem(name, row0 + r, "split", "split",
                                        f"{cols['split'][r]!r}, expected {split!r} (the index's split)"))
            if pair_ids is not None:
                pid = cols["pair_id"][r]
                if pid in pair_ids:
                    s, rr = pair_ids[pid]
                    problems.append(Problem(name, row0 + r, "pair_id", "unique_pair_id",
                                            f"{pid!r} already in {s} row {rr}"))
                else:
                    pair_ids[pid] = (name, row0 + r)
        row0 += len(cols["pair_id"])
    return problems


def _check_targets(table: pa.Table) -> list[str]:
    """The per-pair list columns of a row group of source rows: every source has a target, and
    every such column the same number of them."""
    counts = {f.name: target_counts(table.select([f.name])) for f in table.schema if field_per(f) == "pair"}
    ref = counts["pair_id"]
    out = [f"source row {int(i)} has no target" for i in np.flatnonzero(ref == 0)]
    for name, c in counts.items():
        if not np.array_equal(c, ref):
            i = int(np.flatnonzero(c != ref)[0])
            out.append(f"column {name} lists {int(c[i])} targets in source row {i}, pair_id {int(ref[i])}")
    return out


# --- the folder -----------------------------------------------------------------------------

def _check_index(root: Path, jobs: int = 1) -> tuple[list[Problem], list[tuple[Path, str | None]]]:
    """Index problems and the shards to validate, (path, split or None); the listed shards of the
    right size are hashed by ``jobs`` threads."""
    problems = []
    on_disk = shard_files(root)
    try:
        index = read_index(root)
    except FileNotFoundError:
        problems.append(Problem(INDEX_NAME, None, None, "index", "missing (written last by a complete build)"))
        return problems, [(p, None) for p in on_disk]
    except ValueError as e:
        problems.append(Problem(INDEX_NAME, None, None, "index", str(e)))
        return problems, [(p, None) for p in on_disk]
    listed = []
    paths = [root / s["path"] for s in index["shards"]]
    sizes = [p.stat().st_size if p.is_file() else None for p in paths]
    same_size = [i for i, s in enumerate(index["shards"]) if sizes[i] == s["bytes"]]
    sums = dict(zip(same_size, sha256_files([paths[i] for i in same_size], jobs)))
    for i, s in enumerate(index["shards"]):
        p, size = paths[i], sizes[i]
        if size is None:
            problems.append(Problem(s["path"], None, None, "index", "listed in index.json but missing"))
            continue
        if size != s["bytes"]:
            problems.append(Problem(s["path"], None, None, "index", f"{size} bytes, index.json says {s['bytes']}"))
        elif sums[i] != s["sha256"]:
            problems.append(Problem(s["path"], None, None, "index", "sha256 differs from index.json"))
        if s.get("schema_version") != SCHEMA_VERSION:
            problems.append(Problem(s["path"], None, None, "index",
                                    f"index schema version {s.get('schema_version')!r}, expected {SCHEMA_VERSION}"))
        try:
            pf = pq.ParquetFile(p)
        except Exception:
            pf = None  # reported as unreadable by the shard checks
        pairs = _pairs_in(pf)
        if pairs is not None and pairs != s["rows"]:
            problems.append(Problem(s["path"], None, None, "index", f"{pairs} pairs, index.json says {s['rows']}"))
        if pf is not None:
            problems += _check_provenance(s, pf.schema_arrow, index.get("params_hash"))
        listed.append((p, str(s["split"])))
    known = {p.resolve() for p, _ in listed}
    for p in on_disk:
        if p.resolve() not in known:
            problems.append(Problem(p.relative_to(root).as_posix(), None, None, "index", "shard not listed in index.json"))
    if index.get("failures"):
        fp = root / index["failures"]
        if not fp.is_file():
            problems.append(Problem(str(index["failures"]), None, None, "failures", "named in index.json but missing"))
        else:
            try:
                schema = pq.read_schema(fp)
                if schema.names != FAILURES_SCHEMA.names:
                    problems.append(Problem(str(index["failures"]), None, None, "failures",
                                            f"columns {schema.names}, expected {FAILURES_SCHEMA.names}"))
            except Exception as e:
                problems.append(Problem(str(index["failures"]), None, None, "failures", f"unreadable: {e}"))
    return problems, listed


def _pairs_in(pf) -> int | None:
    """Pairs in a shard from its footer; None when it cannot tell (reported by the shard checks)."""
    if pf is None:
        return None
    try:
        return sum(row_group_pairs(pf.metadata))
    except ValueError:
        return None


def _check_provenance(entry: dict, schema: pa.Schema, params_hash: str | None) -> list[Problem]:
    """The shard's metadata against what index.json says built it (parameters' hash, task hash)."""
    try:
        meta = schema_metadata(schema)
    except ValueError:
        return []  # reported by the shard's metadata check
    out = []
    for key, want in (("params_hash", params_hash), ("task_hash", entry.get("task_hash"))):
        if want and meta.get(key) != want:
            out.append(Problem(entry["path"], None, None, "provenance",
                               f"built with {key} {meta.get(key) or 'none'}, index.json says {want} "
                               f"(a shard of another build)"))
    return out


def validate_dir(directory: str | Path, jobs: int = 1) -> list[Problem]:
    """Every problem of the shard folder ``directory`` (empty when it is clean); ``jobs`` threads
    hash the shards."""
    root = Path(directory)
    if not root.is_dir():
        raise FileNotFoundError(f"{directory}: no such shard folder")
    problems, shards = _check_index(root, jobs)
    pair_ids: dict = {}
    for p, split in shards:
        problems += validate_shard(p, p.relative_to(root).as_posix(), split, pair_ids)
    return problems


def cmd_validate(args) -> int:
    """``datagen validate DIR``: one line per problem on stdout; 0 when clean, 1 otherwise."""
    if args.jobs < 1:
        raise ConfigError(f"--jobs must be >= 1, got {args.jobs}")
    problems = validate_dir(args.dir, args.jobs)
    for p in problems:
        print(p)
    if problems:
        print(f"datagen validate: {len(problems)} problem(s) in {args.dir}", file=sys.stderr)
        return 1
    try:
        index = read_index(args.dir)
        print(f"ok: {len(index['shards'])} shards, {index.get('rows', 0)} rows in {args.dir}")
    except (OSError, ValueError):
        print(f"ok: {args.dir}")
    return 0


# --- a valid random record (tests, benchmarks) ------------------------------------------------

def _source_of(pair_id: str) -> tuple[str, str, int | None, str | None]:
    """(character, source motion, source frame or None, skinning or None) of a pair id
    ``<character>|<motion>:<frame>|<target>|<skinning>...`` (what parses of it)."""
    parts = pair_id.split("|")
    motion, frame = "clip_a", None
    if len(parts) > 1 and ":" in parts[1]:
        m, f = parts[1].rsplit(":", 1)
        if f.lstrip("-").isdigit():
            motion, frame = m, int(f)
    skin = parts[3] if len(parts) > 3 and parts[3] in SKINNING else None
    return parts[0], motion, frame, skin


def synthetic_records(pair_ids: list[str], rng: np.random.Generator, n_points: int = 64, n_anchors: int = 16,
                      n_completion: int = 8, n_joints: int = 5, split: str = "train") -> list[PairRecord]:
    """Random PairRecords of one source (its character, motion, frame and skinning parsed from the
    first pair id where it can be) with one target each of ``pair_ids``, that pass every check of
    this module (unit normals, rigid bone_rigid, target_proj / target_bones computed from it,
    coordinates in the box), sharing the source's arrays as a build does: for tests and benchmarks."""
    n, a, c, k = n_points, n_anchors, n_completion, n_joints
    if a > n:
        raise ValueError(f"n_anchors={a} > n_points={n}: anchors index distinct points")

    def points(m: int) -> np.ndarray:  # (m, 6) float32, xyz in [-0.9, 0.9], unit normals
        nrm = rng.normal(size=(m, 3))
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
        return np.concatenate([rng.uniform(-0.9, 0.9, (m, 3)), nrm], 1).astype(np.float32)

    def rotations(m: int) -> np.ndarray:  # (m, 3, 3)
        q = rng.normal(size=(m, 4))
        return quat_to_matrix(q / np.linalg.norm(q, axis=1, keepdims=True))

    character, motion, frame, skin = _source_of(pair_ids[0])
    source_bones = rng.uniform(-0.45, 0.45, (k, 2, 3)).astype(np.float32)  # (k, head/tail, 3)
    to_asset = np.eye(4)
    to_asset[:3, :3] = rng.uniform(0.5, 2.0) * rotations(1)[0]
    to_asset[:3, 3] = rng.normal(size=3)
    shared = dict(
        split=split, character=character, source_motion=motion,
        source_frame=int(rng.integers(0, 100)) if frame is None else frame,
        skinning=skin or str(rng.choice(SKINNING)), source_points=points(n),
        source_bone=rng.integers(0, k, n).astype(np.int32), anchor_idx=rng.permutation(n)[:a].astype(np.int32),
        source_proj=rng.uniform(-0.45, 0.45, (n, 3)).astype(np.float32),  # |p| <= 0.78, |R p + t| <= 0.95
        bone_names=[f"joint_{j}" for j in range(k)],
        bone_parents=np.array([-1] + [int(rng.integers(0, j)) for j in range(1, k)], np.int32),
        source_bones=source_bones.reshape(k, 6), bone_radius=rng.uniform(0.01, 0.1, k).astype(np.float32),
        to_asset=to_asset, wrap_faces=int(rng.integers(0, 10_000)),
    )
    out = []
    for pid in pair_ids:
        rigid = np.tile(np.eye(4), (k, 1, 1))  # (k, 4, 4)
        rigid[:, :3, :3] = rotations(k)
        rigid[:, :3, 3] = rng.uniform(-0.1, 0.1, (k, 3))  # |t| <= 0.17
        rigid = rigid.astype(np.float32)
        R64 = rigid.astype(np.float64)
        target_bones = np.einsum("kij,ksj->ksi", R64[:, :3, :3], source_bones) + R64[:, None, :3, 3]  # (k, 2, 3)
        out.append(PairRecord(
            pair_id=pid, **shared, target_motion="clip_b", target_frame=int(rng.integers(0, 100)),
            target_proj=carry_projections(shared["source_proj"], rigid, shared["source_bone"]),
            target_anchors=rng.uniform(-0.9, 0.9, (a, 3)).astype(np.float32),
            target_points=points(n),
            completion_anchors=rng.uniform(-0.9, 0.9, (c, 3)).astype(np.float32),
            completion_dist=np.sort(rng.uniform(0.0, 0.5, c))[::-1].astype(np.float32),
            target_bones=target_bones.reshape(k, 6).astype(np.float32), bone_rigid=rigid,
        ))
    return out


def synthetic_record(pair_id: str, rng: np.random.Generator, n_points: int = 64, n_anchors: int = 16,
                     n_completion: int = 8, n_joints: int = 5, split: str = "train") -> PairRecord:
    """A random PairRecord that passes every check of this module: ``synthetic_records`` of one pair."""
    return synthetic_records([pair_id], rng, n_points, n_anchors, n_completion, n_joints, split)[0]
