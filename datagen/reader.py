"""The trainer-facing reader: PyTorch datasets over a shard folder (with ``worker_shm``, the only
modules that import torch).

One sample is a dict, column -> value (only the ``columns`` asked for):

- "array" fields -> tensors of their documented shape and stored dtype, e.g. ``source_points``
  (n, 6) float32, ``source_bone`` (n,) int32, ``anchor_idx`` (a,) int32, ``completion_dist`` (c,)
  float32, ``to_asset`` (4, 4) float64. Float16 storage comes back as float32 unless
  ``keep_float16=True``.
- "joint" fields -> tensors with the skeleton's k first: ``bone_parents`` (k,) int32,
  ``source_bones`` / ``target_bones`` (k, 6), ``bone_radius`` (k,), ``bone_rigid`` (k, 4, 4)
  float32; ``bone_names`` -> list[str].
- strings -> str; ints / floats -> 0-d tensors (int32 / float64).

``collate`` stacks fixed-shape fields into a leading batch axis and keeps joint fields and
strings as lists (k differs between characters). ``PairDataset(batch_size=B)`` yields such
batches itself (``DataLoader(batch_size=None)``), writing each batch once from the decoded row
groups: the fast path. ``target_proj`` is derived from the stored arrays
(``shards.schema.DERIVED``), the same bits the builder computed.

With DataLoader workers, each sample is written into a shared-memory segment that the worker
reuses once the consumer has dropped its tensors (``worker_shm``); ``collate`` in a worker
(``batch_size=B, collate_fn=collate``) writes the batch into one such segment. The consumer maps
each segment once, so steady state touches no fresh pages. Consumer-side tensors are views of that
memory: a segment is not reused while any of its tensors is alive, so keeping a sample is safe
(it only keeps that segment out of the worker's pool). Each worker decodes with its share of the
cores as Arrow threads (C // W of C cores for W workers). Without workers, READ_AHEAD row groups
are decoded by background threads while the consumer works. The array columns are decoded from
their Parquet pages by ``shards.pages`` (half of Arrow's decode time), the rest by Arrow. Shards
are memory-mapped (pages are decompressed straight from the page cache, saving a copy of every
compressed byte); they are written once by atomic rename, never rewritten in place, which a
mapping would not survive. Each reading thread keeps at most OPEN_SHARDS shards open (least
recently used closed first), so a dataset of thousands of shards does not exhaust file
descriptors.

Splitting: the work unit is one Parquet row group (whole sources, ``writer.ROW_GROUP_PAIRS``
pairs at most); rows here are pairs (a source's targets in order). Per epoch the units are
permuted (``seed``, ``epoch``) into one sequence of pairs; rank ``r`` of ``W`` takes the
contiguous pairs ``[r T / W, (r + 1) T / W)`` of that sequence (T pairs in all), and its
``num_workers`` DataLoader workers each take a contiguous share of those (``worker_rows``) whose
size depends only on the rank's pair count (in whole batches when the dataset batches). A row
group on a boundary is decoded by each reader of it, each keeping its part. Every pair is read
exactly once per epoch over all ranks and workers, deterministically; ranks differ by at most one
pair. With ``drop_last=True`` (the default when ``world_size > 1``, as under
``torch.distributed``) every rank reads exactly ``T // W`` pairs and the last ``T % W`` of the
epoch's order are dropped (other pairs each epoch), so every rank's workers get the same shares
and a DDP loop takes the same number of steps on every rank for any ``batch_size`` and
``num_workers``, as with torch's ``DistributedSampler``.
Within a consumer a shuffle buffer of ``buffer_size`` rows mixes rows across row groups
(memory: the decoded row groups its pairs view, ~10 MB each at full size: ~20 of them with the
default buffer, plus READ_AHEAD without workers).

Errors: a row group that cannot be decoded (a corrupt or truncated shard) raises
``ShardReadError`` naming the shard, the row group and ``datagen validate``. With
``on_error="skip"`` the row group is skipped instead, with one warning per shard and a count at
the end of the epoch (per consumer); skipped rows break the equal steps of ``drop_last``.
"""

from __future__ import annotations

import bisect
import collections
import os
import threading
import warnings
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch
from torch.utils.data import Dataset, IterableDataset, get_worker_info

from . import worker_shm
from .record import FIELDS
from .shards import pages
from .shards.schema import (SCHEMA_VERSION, pair_fields, row_group_pairs, schema_metadata, schema_version_message,
                            stored_columns, table_pairs)
from .shards.writer import INDEX_NAME, read_index, shard_files

DEFAULT_BUFFER = 64  # rows held by each consumer's shuffle buffer
READ_AHEAD = 2  # row groups decoded ahead of the consumer when there are no DataLoader workers
OPEN_SHARDS = 16  # shards each reading thread keeps open (file descriptor + mapping), least recently used out


ON_ERROR = ("raise", "skip")


class ShardReadError(OSError):
    """A shard (or one of its row groups) that Arrow cannot decode; the message names the file,
    the row group and the command that checks the folder."""


def _read_error(path: str, group: int | None, exc: BaseException) -> ShardReadError:
    where = path if group is None else f"{path} row group {group}"
    folder = Path(path).parent.parent if (Path(path).parent.parent / INDEX_NAME).is_file() else Path(path).parent
    reason = " ".join(str(exc).split())  # Arrow's messages span lines
    return ShardReadError(f"{where}: {type(exc).__name__}: {reason} (run `datagen validate {folder}` to check the folder)")


def _check_version(path: str, schema: pa.Schema) -> None:
    """ValueError naming ``path`` when it is not a shard of this schema version."""
    try:
        version = schema_metadata(schema).get("schema_version")
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None
    if version != SCHEMA_VERSION:
        raise ValueError(f"{path}: {schema_version_message(version)}")


# --- shard discovery ------------------------------------------------------------------------

def _splits_arg(split) -> set[str] | None:
    if split is None:
        return None
    return {split} if isinstance(split, str) else {str(s) for s in split}


def discover_shards(root: str | os.PathLike, split=None) -> list[tuple[Path, str | None]]:
    """Shards under ``root`` as (path, split), in index order (``index.json``), or, without an
    index, every ``*.parquet`` below ``root`` in sorted order with its parent folder as split.

    ``split`` : None (all), a split name, or a list of names.
    """
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: no such shard folder")
    want = _splits_arg(split)
    if (root / INDEX_NAME).is_file():
        found = [(root / s["path"], str(s["split"])) for s in read_index(root)["shards"]]
    else:
        found = [(p, p.parent.name if p.parent != root else None) for p in shard_files(root)]
    if want is not None:
        known = {s for _, s in found}
        missing = want - known
        if missing:
            raise ValueError(f"split(s) {sorted(missing)} not in {root}: expected one of {sorted(k for k in known if k)}")
        found = [(p, s) for p, s in found if s in want]
    return found


class _Shards:
    """The row groups (work units) of a shard folder and how to turn one into samples."""

    def __init__(self, root, split, columns, keep_float16: bool):
        shards = discover_shards(root, split)
        if not shards:
            raise ValueError(f"{root}: no shards" + ("" if split is None else f" in split {split!r}"))
        self.paths = [str(p) for p, _ in shards]
        self.units: list[tuple[int, int, int]] = []  # (shard index, row group, pairs)
        schema = None
        for i, p in enumerate(self.paths):
            try:
                md = pq.ParquetFile(p).metadata
            except (OSError, pa.ArrowException) as e:  # footer unreadable: nothing of it can be read
                raise _read_error(p, None, e) from e
            if schema is None:
                schema = md.schema.to_arrow_schema()
                _check_version(p, schema)
            self.units += [(i, g, n) for g, n in enumerate(row_group_pairs(md)) if n > 0]
        names = pair_fields(schema.names)
        if columns is None:
            columns = names
        else:
            columns = [columns] if isinstance(columns, str) else list(columns)
            unknown = [c for c in columns if c not in names]
            if unknown:
                raise ValueError(f"unknown column(s) {unknown}: expected names from {names}")
        self.columns = list(dict.fromkeys(columns))
        self.stored = stored_columns(self.columns)  # what is decoded
        self.cast = {} if keep_float16 else {np.dtype(np.float16): np.dtype(np.float32)}  # stored -> returned
        self._local = threading.local()  # per thread: {shard index: open ParquetFile}
        self._pid = os.getpid()

    def __getstate__(self):  # open files are per process
        state = self.__dict__.copy()
        state["_local"], state["_pid"] = None, None
        return state

    @property
    def num_rows(self) -> int:
        return sum(u[2] for u in self.units)

    def read_table(self, u: int) -> pa.Table:
        """Row group ``u`` (the selected columns) as decoded by Arrow; ShardReadError when it
        cannot be decoded."""
        if self._pid != os.getpid():
            self._local, self._pid = threading.local(), os.getpid()
        files = self._local.__dict__.setdefault("files", collections.OrderedDict())  # one thread's, LRU
        shard, group, _ = self.units[u]
        try:
            reader = files.pop(shard, None)
            if reader is None:
                reader = pages.PageReader.open(self.paths[shard])
                while len(files) >= OPEN_SHARDS:
                    files.popitem(last=False)  # closed once unreferenced (decoded tables keep their memory)
            files[shard] = reader
            return reader.read_row_group(group, self.stored, use_threads=_arrow_threads() > 1)
        except (OSError, pa.ArrowException) as e:
            raise _read_error(self.paths[shard], group, e) from e

    def read_segment(self, seg: tuple[int, int, int]) -> list[dict]:
        """Pairs ``[start, stop)`` of row group ``u`` for ``seg = (u, start, stop)`` (``rows``)."""
        u, start, stop = seg
        return self.rows(self.read_table(u), start, stop)

    def iter_segments(self, segments: list[tuple[int, int, int]], on_error: str = "raise"):
        """The pairs of each segment in turn (one list per segment, in file order, read-only views
        of the decoded row group, ``rows``). Without DataLoader workers, READ_AHEAD row groups are decoded by
        background threads (Arrow releases the GIL) while the current one is converted and
        consumed: two groups in flight keep both Arrow threads busy where one 8-row group alone
        leaves them idle at its end. ``on_error="skip"``: undecodable segments are skipped (one
        warning per shard, a count at the end)."""
        skipped: dict[int, int] = {}  # shard -> rows skipped

        def tables():
            if get_worker_info() is not None:  # the workers are the parallelism
                for seg in segments:
                    yield seg, lambda seg=seg: self.read_segment(seg)
                return
            with ThreadPoolExecutor(READ_AHEAD, thread_name_prefix="datagen-read-ahead") as pool:
                ahead = collections.deque((g, pool.submit(self.read_segment, g)) for g in segments[:READ_AHEAD])
                for nxt in [*segments[READ_AHEAD:], *[None] * min(READ_AHEAD, len(segments))]:
                    seg, fut = ahead.popleft()
                    if nxt is not None:
                        ahead.append((nxt, pool.submit(self.read_segment, nxt)))
                    yield seg, fut.result

        for seg, result in tables():
            try:
                rows = result()
            except ShardReadError as e:
                if on_error == "raise":
                    raise
                shard = self.units[seg[0]][0]
                if shard not in skipped:
                    warnings.warn(f"skipping undecodable row groups of {self.paths[shard]}: {e}", stacklevel=2)
                skipped[shard] = skipped.get(shard, 0) + seg[2] - seg[1]
                continue
            yield rows
        if skipped:
            warnings.warn(f"skipped {sum(skipped.values())} rows of {len(skipped)} shard(s) this epoch "
                          f"(on_error='skip'): {', '.join(self.paths[s] for s in sorted(skipped))}", stacklevel=2)

    def rows(self, table: pa.Table, start: int = 0, stop: int | None = None) -> list[dict]:
        """Pairs ``[start, stop)`` of a decoded row group: dicts of read-only numpy views of the
        Arrow buffers (no copy; a source's arrays shared by its pairs), derived fields computed."""
        return table_pairs(table, self.columns, start, stop)

    def own(self, row: dict) -> dict:
        """``row`` as a sample that owns its memory: in a DataLoader worker one pooled
        shared-memory segment (``worker_shm``), else one copy per field."""
        shared = worker_shm.share(row, self.cast)
        return shared if shared is not row else _owned(row, self.cast)


_ARROW_SHARE_PID: int | None = None  # the DataLoader worker process that set its Arrow share


def _arrow_threads() -> int:
    """Arrow's decode threads in this process. In a DataLoader worker: the worker's share of the
    cores, set once per worker (torch likewise gives each worker one intra-op thread), so W
    workers on C cores decode with C // W threads each rather than C each."""
    global _ARROW_SHARE_PID
    info = get_worker_info()
    if info is not None and _ARROW_SHARE_PID != os.getpid():
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
        pa.set_cpu_count(max(1, cores // info.num_workers))
        _ARROW_SHARE_PID = os.getpid()
    return pa.cpu_count()


def _owned(row: dict, cast: dict) -> dict:
    """``row`` with arrays and numpy scalars as tensors that own writable memory (one copy)."""
    return {name: _own_value(v, cast) for name, v in row.items()}


def _rank_world(rank: int | None, world_size: int | None) -> tuple[int, int]:
    if rank is None or world_size is None:
        if torch.distributed.is_available() and torch.distributed.is_initialized():
            r, w = torch.distributed.get_rank(), torch.distributed.get_world_size()
        else:
            r, w = int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1))
        rank = r if rank is None else rank
        world_size = w if world_size is None else world_size
    if not (isinstance(world_size, int) and world_size >= 1 and isinstance(rank, int) and 0 <= rank < world_size):
        raise ValueError(f"rank={rank!r}, world_size={world_size!r}: expected 0 <= rank < world_size")
    return rank, world_size


# --- datasets -------------------------------------------------------------------------------

class PairDataset(IterableDataset):
    """Streaming dataset over a shard folder; see the module docstring for samples and splitting.

    Parameters
    ----------
    root : shard folder (with ``index.json``, or any folder of shards)
    split : None (all splits), a split name, or a list of names
    columns : None (all) or the column names to read (only those are decoded)
    shuffle : permute row groups per epoch and mix rows through a ``buffer_size``-row buffer
    seed : with the epoch, fixes every permutation (reproducible; differs between epochs)
    rank, world_size : distributed position; None reads torch.distributed (if initialized) or
      RANK / WORLD_SIZE, else 0 / 1. Resolved here, in the constructing process.
    drop_last : every rank reads exactly ``num_rows // world_size`` rows per epoch (None: True
      when ``world_size > 1``); False: ranks differ by at most one row, no row dropped
    keep_float16 : return float16-stored arrays as float16 instead of float32
    on_error : "raise" (default) a ``ShardReadError`` naming the shard and row group, or "skip"
      undecodable row groups with a warning
    batch_size : None (default) yields samples (batch them with ``DataLoader(batch_size=B,
      collate_fn=collate)``); B yields batches of B pairs as ``collate`` makes them, each written
      once (into one shared-memory segment in a worker), for ``DataLoader(batch_size=None)``:
      the fast path. Either way every rank takes the same number of steps (module docstring).

    Call ``set_epoch(e)`` before each epoch (with ``persistent_workers=False``, the default, so
    that workers see it).
    """

    def __init__(self, root, split=None, columns=None, shuffle: bool = True, seed: int = 0,
                 buffer_size: int = DEFAULT_BUFFER, rank: int | None = None, world_size: int | None = None,
                 drop_last: bool | None = None, keep_float16: bool = False, on_error: str = "raise",
                 batch_size: int | None = None):
        super().__init__()
        if not isinstance(buffer_size, int) or buffer_size < 1:
            raise ValueError(f"buffer_size={buffer_size!r}: expected a positive integer")
        if batch_size is not None and (not isinstance(batch_size, int) or isinstance(batch_size, bool)
                                       or batch_size < 1):
            raise ValueError(f"batch_size={batch_size!r}: expected None or a positive integer")
        self.batch_size = batch_size
        if on_error not in ON_ERROR:
            raise ValueError(f"on_error={on_error!r}: expected one of {ON_ERROR}")
        self._shards = _Shards(root, split, columns, keep_float16)
        self.shuffle, self.seed, self.buffer_size = bool(shuffle), int(seed), buffer_size
        self.rank, self.world_size = _rank_world(rank, world_size)
        self.drop_last = self.world_size > 1 if drop_last is None else bool(drop_last)
        self.on_error = on_error
        self.epoch = 0

    @property
    def columns(self) -> list[str]:
        return list(self._shards.columns)

    @property
    def num_rows(self) -> int:
        """Rows of the selected split(s) over all ranks (one epoch)."""
        return self._shards.num_rows

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    @property
    def rows_per_rank(self) -> int:
        """Rows this rank reads per epoch (with ``drop_last``, the same on every rank)."""
        total, w, r = self.num_rows, self.world_size, self.rank
        return total // w if self.drop_last else (r + 1) * total // w - r * total // w

    def rank_rows(self) -> tuple[np.ndarray, np.ndarray, int, int]:
        """This epoch's order: (units in order, first row of each plus the total (units + 1,),
        this rank's first row, its end row)."""
        order = np.arange(len(self._shards.units))
        if self.shuffle:
            order = np.random.default_rng([self.seed, self.epoch]).permutation(order)  # (units,)
        rows = np.array([self._shards.units[u][2] for u in order], dtype=np.int64)
        starts = np.concatenate([[0], np.cumsum(rows)])  # (units + 1,) first row of each unit
        total, w, r = int(starts[-1]), self.world_size, self.rank
        lo, hi = (r * (total // w), (r + 1) * (total // w)) if self.drop_last else (r * total // w, (r + 1) * total // w)
        return order, starts, lo, hi

    def worker_rows(self, worker: int = 0, workers: int = 1, rank_rows: tuple[int, int] | None = None
                    ) -> tuple[int, int]:
        """The rows ``[lo, hi)`` of the epoch's order that DataLoader worker ``worker`` of
        ``workers`` of this rank reads: a contiguous share of its rank's rows (``rank_rows``,
        default from ``rank_rows()``) whose size depends only on the rank's row count (the same
        on every rank with ``drop_last``), in whole batches of ``batch_size`` when the dataset
        batches (the last worker takes the partial batch at the rank's end, when there is one)."""
        lo, hi = self.rank_rows()[2:] if rank_rows is None else rank_rows
        n, b = hi - lo, self.batch_size or 1
        full = n // b  # whole batches of the rank
        cut = [lo + (i * full // workers) * b for i in range(workers)] + [hi]
        return cut[worker], cut[worker + 1]

    def segments_for(self, worker: int = 0, workers: int = 1) -> list[tuple[int, int, int]]:
        """What DataLoader worker ``worker`` of ``workers`` of this rank reads this epoch, in
        order: (row-group unit, first pair, end pair) segments of its rows (``worker_rows``)."""
        order, starts, rank_lo, rank_hi = self.rank_rows()
        lo, hi = self.worker_rows(worker, workers, (rank_lo, rank_hi))
        first = int(np.searchsorted(starts, lo, side="right")) - 1
        segs = []
        for i in range(max(first, 0), len(order)):
            if starts[i] >= hi:
                break
            segs.append((int(order[i]), int(max(lo - starts[i], 0)), int(min(hi, starts[i + 1]) - starts[i])))
        return segs

    def _pairs(self):
        """This consumer's pairs this epoch, in order (shuffled through the buffer when asked):
        read-only views of the decoded row groups."""
        info = get_worker_info()
        workers, worker = (1, 0) if info is None else (info.num_workers, info.id)
        segments = self.segments_for(worker, workers)
        if not self.shuffle:
            for rows in self._shards.iter_segments(segments, self.on_error):
                yield from rows
            return
        consumers = self.world_size * workers
        consumer = self.rank * workers + worker
        rng = np.random.default_rng([self.seed, self.epoch, consumer, consumers])
        buf: list[dict] = []
        for rows in self._shards.iter_segments(segments, self.on_error):
            for s in rows:
                if len(buf) < self.buffer_size:
                    buf.append(s)
                    continue
                j = int(rng.integers(len(buf)))
                buf[j], s = s, buf[j]
                yield s
        while buf:  # drain in random order
            j = int(rng.integers(len(buf)))
            buf[j], buf[-1] = buf[-1], buf[j]
            yield buf.pop()

    def __iter__(self):
        if self.batch_size is None:
            for pair in self._pairs():
                yield self._shards.own(pair)
            return
        batch = []
        for pair in self._pairs():
            batch.append(pair)
            if len(batch) == self.batch_size:
                yield _batch(batch, self._shards.cast)
                batch = []
        if batch:
            yield _batch(batch, self._shards.cast)


class PairMapDataset(Dataset):
    """Map-style dataset over a shard folder: ``len(ds)`` rows, ``ds[i]`` a sample dict (see the
    module docstring), rows in index order. Each access decodes the row's whole row group and
    keeps the last two decoded groups per process (sequential or row-group-local access is cheap;
    uniformly random access costs one row group per row)."""

    CACHE_GROUPS = 2

    def __init__(self, root, split=None, columns=None, keep_float16: bool = False):
        self._shards = _Shards(root, split, columns, keep_float16)
        self._starts = np.cumsum([0] + [u[2] for u in self._shards.units]).tolist()  # (units + 1,)
        self._cache: dict[int, list[dict]] = {}

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_cache"] = {}
        return state

    @property
    def columns(self) -> list[str]:
        return list(self._shards.columns)

    def __len__(self) -> int:
        return self._starts[-1]

    def __getitem__(self, i: int) -> dict:
        n = len(self)
        if not isinstance(i, (int, np.integer)):
            raise TypeError(f"index {i!r}: expected an integer")
        i = int(i) + n if i < 0 else int(i)
        if not 0 <= i < n:
            raise IndexError(f"row {i} of a dataset with {n} rows")
        u = bisect.bisect_right(self._starts, i) - 1
        rows = self._cache.get(u)
        if rows is None:
            rows = self._shards.rows(self._shards.read_table(u))
            if len(self._cache) >= self.CACHE_GROUPS:
                self._cache.pop(next(iter(self._cache)))
            self._cache[u] = rows
        return self._shards.own(rows[i - self._starts[u]])


def _own_value(v, cast: dict):
    if isinstance(v, (np.ndarray, np.generic)):
        own = np.empty(np.shape(v), cast.get(v.dtype, v.dtype))
        worker_shm.copy_into(own, np.asarray(v))
        return torch.from_numpy(own)
    return v


def _batch(pairs: list[dict], cast: dict) -> dict:
    """Pairs (read-only views) as the batch ``collate`` makes of their samples, each value
    written once: into one pooled shared-memory segment in a DataLoader worker, else into
    fresh tensors. ``cast`` : stored dtype -> returned dtype."""
    out = {}
    for key in pairs[0]:
        vals = [p[key] for p in pairs]
        kind = FIELDS[key].kind if key in FIELDS else None
        first = vals[0]
        stackable = kind in ("array", "int", "float") and isinstance(first, (np.ndarray, np.generic)) and \
            all(np.shape(v) == np.shape(first) and v.dtype == first.dtype for v in vals)
        out[key] = worker_shm.Stack(vals) if stackable else vals
    shared = worker_shm.share(out, cast)
    if shared is not out:
        return shared
    res = {}
    for key, vals in out.items():
        if isinstance(vals, worker_shm.Stack):
            first = np.asarray(vals[0])
            dst = np.empty((len(vals), *first.shape), cast.get(first.dtype, first.dtype))
            for i, v in enumerate(vals):
                worker_shm.copy_into(dst[i, ...], np.asarray(v))
            res[key] = torch.from_numpy(dst)
        else:
            res[key] = [_own_value(v, cast) for v in vals]
    return res


def collate(batch: list[dict]) -> dict:
    """Batch samples: fixed-shape fields (and scalars) stacked to (B, ...) tensors; joint fields,
    strings and ``bone_names`` kept as lists of length B. In a DataLoader worker the whole batch is
    written into one pooled shared-memory segment (``worker_shm``)."""
    if not batch:
        raise ValueError("collate of an empty batch")
    out = {}
    for key in batch[0]:
        vals = [b[key] for b in batch]
        kind = FIELDS[key].kind if key in FIELDS else None
        stackable = (kind != "joint" and all(isinstance(v, torch.Tensor) for v in vals)
                     and all(v.shape == vals[0].shape and v.dtype == vals[0].dtype for v in vals))
        out[key] = worker_shm.Stack(vals) if stackable else vals
    shared = worker_shm.share(out)
    if shared is not out:
        return shared
    return {k: torch.stack(v) if isinstance(v, worker_shm.Stack) else v for k, v in out.items()}
