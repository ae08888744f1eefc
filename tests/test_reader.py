"""The torch reader: exactly-once splitting over workers x ranks, per-epoch shuffling, shapes, collate."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

torch = pytest.importorskip("torch", reason="the reader needs torch (the [torch] extra)")
from torch.utils.data import DataLoader  # noqa: E402

from datagen.reader import PairDataset, PairMapDataset, collate, discover_shards  # noqa: E402
from datagen.shards import SchemaMeta, row_group_pairs, row_to_arrays, shard_name, write_index, write_shard  # noqa: E402
from datagen.shards.validate import synthetic_record, synthetic_records  # noqa: E402

N, A, C = 48, 12, 6
TRAIN_ROWS = (7, 5, 6)  # pairs per shard, in sources of 1, 2, 3, 1, ... targets; row groups of <= 2 pairs
TEST_ROWS = 3


def _build(root: Path, point_dtype: str, index: bool = True) -> dict[str, list[str]]:
    meta = SchemaMeta(N, A, C, point_dtype, "h")
    rng = np.random.default_rng(7)
    ids: dict[str, list[str]] = {"train": [], "test": []}
    infos: dict[str, list] = {"train": [], "test": []}
    for split, sizes in (("train", TRAIN_ROWS), ("test", (TEST_ROWS,))):
        for s, rows in enumerate(sizes):
            recs, i, j = [], 0, 0
            while i < rows:  # sources of 1, 2, 3, 1, ... targets
                k = min(1 + j % 3, rows - i)
                recs += synthetic_records([f"{split}{s}_{i + t}|a:{j}|b:{i + t}|lbs|{t}" for t in range(k)], rng,
                                          N, A, C, n_joints=2 + (j % 4), split=split)
                i, j = i + k, j + 1
            ids[split] += [r.pair_id for r in recs]
            infos[split].append(write_shard(recs, root / split / shard_name(s), meta, pairs_per_group=2))
    if index:
        write_index(root, infos)
    return ids


@pytest.fixture(scope="module")
def shards32(tmp_path_factory):
    root = tmp_path_factory.mktemp("shards32")
    return root, _build(root, "float32")


@pytest.fixture(scope="module")
def shards16(tmp_path_factory):
    root = tmp_path_factory.mktemp("shards16")
    return root, _build(root, "float16")


def _ids(ds, workers: int = 0) -> list[str]:
    if workers == 0:
        return [s["pair_id"] for s in ds]
    return [s["pair_id"] for s in DataLoader(ds, batch_size=None, num_workers=workers)]


@pytest.mark.parametrize("shuffle", [True, False])
def test_every_row_once_per_epoch_2_workers_2_ranks(shards32, shuffle):
    root, ids = shards32
    for epoch in (0, 1):
        seen = Counter()
        per_rank = []
        for rank in (0, 1):
            ds = PairDataset(root, split="train", columns=["pair_id"], shuffle=shuffle, seed=5, buffer_size=4,
                             rank=rank, world_size=2, drop_last=False)
            ds.set_epoch(epoch)
            got = _ids(ds, workers=2)
            per_rank.append(set(got))
            seen.update(got)
        assert sorted(seen) == sorted(ids["train"]) and set(seen.values()) == {1}
        assert per_rank[0] and per_rank[1] and not (per_rank[0] & per_rank[1])


def test_more_consumers_than_row_groups(shards32):
    root, ids = shards32
    seen = Counter()
    for rank in range(3):
        seen.update(_ids(PairDataset(root, split="test", columns=["pair_id"], rank=rank, world_size=3,
                                     drop_last=False), workers=2))
    assert sorted(seen) == sorted(ids["test"]) and set(seen.values()) == {1}


@pytest.mark.parametrize("world", [2, 4])
def test_drop_last_gives_every_rank_the_same_rows(shards32, world):
    """Unequal row groups (2, 2, 2, 1, 2, 2, 1, 2, 2, 2 rows + the test split's 2, 1): every rank
    reads total // world rows per epoch over 2 workers, no row twice; the rows dropped change
    between epochs. drop_last is the default when world_size > 1."""
    root, ids = shards32
    total = sum(TRAIN_ROWS) + TEST_ROWS  # 21: not a multiple of 2 or 4
    dropped = []
    for epoch in (0, 1, 2):
        seen, counts = Counter(), []
        for rank in range(world):
            ds = PairDataset(root, columns=["pair_id"], seed=3, buffer_size=4, rank=rank, world_size=world)
            ds.set_epoch(epoch)
            assert ds.drop_last and ds.rows_per_rank == total // world
            got = _ids(ds, workers=2)
            counts.append(len(got))
            seen.update(got)
        assert counts == [total // world] * world
        assert set(seen.values()) == {1} and set(seen) <= set(ids["train"] + ids["test"])
        dropped.append(set(ids["train"] + ids["test"]) - set(seen))
        assert len(dropped[-1]) == total % world
    assert len({frozenset(d) for d in dropped}) > 1
    # without drop_last: every row once, ranks differ by at most one row
    counts = [len(_ids(PairDataset(root, columns=["pair_id"], rank=r, world_size=world, drop_last=False)))
              for r in range(world)]
    assert sum(counts) == total and max(counts) - min(counts) <= 1


def _corrupt(path: Path, column: str = "source_points", n: int = 20) -> None:
    """Flip ``n`` bytes at the start of ``column``'s chunk in row group 0 (its page header)."""
    rg = pq.ParquetFile(path).metadata.row_group(0)
    col = next(rg.column(j) for j in range(rg.num_columns) if rg.column(j).path_in_schema.startswith(column))
    data = bytearray(path.read_bytes())
    for i in range(col.data_page_offset, col.data_page_offset + n):
        data[i] ^= 0xFF
    path.write_bytes(bytes(data))


def test_decode_errors_name_the_shard_and_skip_counts(tmp_path):
    ids = _build(tmp_path, "float32")
    bad = tmp_path / "train" / shard_name(1)
    _corrupt(bad)
    with pytest.raises(OSError, match=r"train/shard-00001\.parquet row group 0: .*datagen validate"):
        list(PairDataset(tmp_path, split="train", columns=["source_points"], shuffle=False))
    with pytest.warns(UserWarning) as record:
        got = _ids(PairDataset(tmp_path, split="train", columns=["pair_id", "source_points"], on_error="skip"))
    msgs = [str(w.message) for w in record]
    assert sum("skipping undecodable row groups of" in m and "shard-00001" in m for m in msgs) == 1
    lost = row_group_pairs(pq.ParquetFile(bad).metadata)[0]
    assert any(m.startswith(f"skipped {lost} rows of 1 shard(s) this epoch") for m in msgs)
    assert len(got) == sum(TRAIN_ROWS) - lost and set(got) < set(ids["train"])
    # in DataLoader workers the error reaches the trainer with its message
    with pytest.raises(Exception, match=r"shard-00001\.parquet row group 0"):
        _ids(PairDataset(tmp_path, split="train", columns=["source_points", "pair_id"]), workers=2)
    with pytest.raises(ValueError, match="on_error"):
        PairDataset(tmp_path, on_error="ignore")


def test_shuffle_reproducible_and_differs_between_epochs(shards32):
    root, ids = shards32

    def order(seed, epoch, workers=0):
        ds = PairDataset(root, split="train", columns=["pair_id"], seed=seed, buffer_size=6)
        ds.set_epoch(epoch)
        return _ids(ds, workers)

    e0, e1 = order(1, 0), order(1, 1)
    assert sorted(e0) == sorted(e1) == sorted(ids["train"])
    assert e0 != e1
    assert order(1, 0) == e0 and order(1, 1) == e1
    assert order(2, 0) != e0
    assert order(1, 0, workers=2) == order(1, 0, workers=2)
    assert e0 != ids["train"]  # shuffled, not file order
    plain = PairDataset(root, split="train", columns=["pair_id"], shuffle=False)
    assert _ids(plain) == ids["train"]


@pytest.mark.parametrize("storage", ["float32", "float16"])
def test_shapes_dtypes_and_values(shards32, shards16, storage):
    root, ids = shards32 if storage == "float32" else shards16
    ds = PairDataset(root, split="train", shuffle=False)
    samples = list(ds)
    assert len(samples) == ds.num_rows == sum(TRAIN_ROWS)
    table = pq.read_table(root / "train" / shard_name(0))
    for i, s in enumerate(samples[:TRAIN_ROWS[0]]):
        k = len(s["bone_names"])
        shapes = {"source_points": (N, 6), "target_points": (N, 6), "source_bone": (N,), "anchor_idx": (A,),
                  "source_proj": (N, 3), "target_proj": (N, 3), "target_anchors": (A, 3),
                  "completion_anchors": (C, 3), "completion_dist": (C,), "to_asset": (4, 4),
                  "bone_parents": (k,), "source_bones": (k, 6), "target_bones": (k, 6), "bone_radius": (k,),
                  "bone_rigid": (k, 4, 4), "source_frame": (), "wrap_faces": ()}
        for name, shape in shapes.items():
            assert isinstance(s[name], torch.Tensor) and tuple(s[name].shape) == shape, name
        for name in ("source_points", "target_proj", "completion_dist", "bone_rigid", "source_bones"):
            assert s[name].dtype == torch.float32, name
        assert s["to_asset"].dtype == torch.float64 and s["source_bone"].dtype == torch.int32
        assert s["anchor_idx"].dtype == torch.int32 and s["to_asset"].dtype == torch.float64
        assert isinstance(s["pair_id"], str) and isinstance(s["skinning"], str)
        assert isinstance(s["bone_names"], list) and all(isinstance(b, str) for b in s["bone_names"])
        ref = row_to_arrays(table, i)
        assert s["pair_id"] == ref["pair_id"] == ids["train"][i]
        for name in ("source_points", "bone_rigid", "to_asset", "bone_parents", "completion_dist"):
            np.testing.assert_array_equal(s[name].numpy(), ref[name].astype(s[name].numpy().dtype), err_msg=name)
        assert s["source_points"].numpy().flags.writeable
    if storage == "float16":
        kept = next(iter(PairDataset(root, split="train", columns=["source_points", "bone_rigid"], keep_float16=True)))
        assert kept["source_points"].dtype == torch.float16 and kept["bone_rigid"].dtype == torch.float32


def test_column_selection(shards32):
    root, _ = shards32
    s = next(iter(PairDataset(root, columns=["source_points", "pair_id"])))
    assert set(s) == {"source_points", "pair_id"}
    with pytest.raises(ValueError, match=r"unknown column\(s\) \['nope'\]"):
        PairDataset(root, columns=["pair_id", "nope"])


def test_collate_with_workers(shards32):
    root, ids = shards32
    ds = PairDataset(root, split="train", columns=["pair_id", "source_points", "bone_rigid", "bone_names", "wrap_faces"])
    batches = list(DataLoader(ds, batch_size=4, num_workers=2, collate_fn=collate))
    got = [p for b in batches for p in b["pair_id"]]
    assert sorted(got) == sorted(ids["train"])
    ref = PairMapDataset(root, split="train", columns=["source_points", "bone_rigid"])
    row_of = {p: i for i, p in enumerate(ids["train"])}
    for b in batches:  # values survive the trip through worker processes
        for j, p in enumerate(b["pair_id"]):
            want = ref[row_of[p]]
            assert torch.equal(b["source_points"][j], want["source_points"])
            assert torch.equal(b["bone_rigid"][j], want["bone_rigid"])
    b = batches[0]
    B = len(b["pair_id"])
    assert b["source_points"].shape == (B, N, 6) and b["source_points"].dtype == torch.float32
    assert b["wrap_faces"].shape == (B,)
    assert isinstance(b["bone_rigid"], list) and len(b["bone_rigid"]) == B
    assert all(m.shape == (len(n), 4, 4) for m, n in zip(b["bone_rigid"], b["bone_names"]))
    with pytest.raises(ValueError, match="empty"):
        collate([])


@pytest.mark.parametrize("workers", [0, 2])
@pytest.mark.parametrize("storage", ["float32", "float16"])
def test_dataset_batches_equal_collate_of_its_samples(shards32, shards16, workers, storage):
    """``PairDataset(batch_size=B)`` gives the batches ``collate`` makes of the same samples,
    every column (scalars, joint fields, names, derived ``target_proj``), in and out of workers."""
    root, _ = shards32 if storage == "float32" else shards16
    batched = PairDataset(root, split="train", seed=4, batch_size=3)
    plain = PairDataset(root, split="train", seed=4)
    got = list(DataLoader(batched, batch_size=None, num_workers=workers))
    want = list(DataLoader(plain, batch_size=3, num_workers=workers, collate_fn=collate))
    assert len(got) == len(want) and set(got[0]) == set(want[0]) == set(plain.columns)
    for g, w in zip(got, want):
        for key in w:
            if isinstance(w[key], torch.Tensor):
                assert g[key].dtype == w[key].dtype and torch.equal(g[key], w[key]), key
            elif w[key] and isinstance(w[key][0], torch.Tensor):
                assert all(torch.equal(a, b) for a, b in zip(g[key], w[key])), key
            else:
                assert g[key] == w[key], key


def test_splits(shards32):
    root, ids = shards32
    assert sorted(_ids(PairDataset(root, columns=["pair_id"]))) == sorted(ids["train"] + ids["test"])
    assert sorted(_ids(PairDataset(root, split=["test"], columns=["pair_id"]))) == sorted(ids["test"])
    with pytest.raises(ValueError, match=r"split\(s\) \['val'\]"):
        PairDataset(root, split="val")


def test_folder_without_index(tmp_path):
    ids = _build(tmp_path, "float32", index=False)
    assert [s for _, s in discover_shards(tmp_path)] == ["test"] + ["train"] * 3
    assert sorted(_ids(PairDataset(tmp_path, split="train", columns=["pair_id"]))) == sorted(ids["train"])


def test_a_folder_of_another_schema_version_gets_a_clear_error(tmp_path):
    """Shards of schema 1 (one row per pair): the reader and validate name the version, the two
    layouts and the fix, instead of failing on the columns."""
    import json

    from datagen.shards.validate import validate_dir

    _build(tmp_path, "float32")
    path = tmp_path / "train" / shard_name(0)
    table = pq.read_table(path)
    meta = json.loads(table.schema.metadata[b"datagen"])
    meta["schema_version"] = 1
    pq.write_table(table.replace_schema_metadata({b"datagen": json.dumps(meta).encode()}), path)
    with pytest.raises(ValueError, match=r"shard-00000\.parquet: schema version 1 \(one row per pair\), expected 2 "
                                         r"\(one row per source.*rebuild the folder"):
        PairDataset(tmp_path, split="train")
    problems = [p for p in validate_dir(tmp_path) if p.check == "schema_version"]
    assert len(problems) == 1 and "schema version 1 (one row per pair)" in problems[0].message


def test_rank_from_environment_and_bad_rank(shards32, monkeypatch):
    root, ids = shards32
    monkeypatch.setenv("WORLD_SIZE", "2")
    got = []
    for r in ("0", "1"):
        monkeypatch.setenv("RANK", r)
        ds = PairDataset(root, split="train", columns=["pair_id"])
        assert (ds.rank, ds.world_size) == (int(r), 2)
        got += _ids(ds)
    assert sorted(got) == sorted(ids["train"])
    with pytest.raises(ValueError, match="rank=2, world_size=2"):
        PairDataset(root, rank=2, world_size=2)


def test_map_dataset(shards32):
    root, ids = shards32
    ds = PairMapDataset(root, split="train", columns=["pair_id", "source_points", "bone_rigid"])
    assert len(ds) == sum(TRAIN_ROWS)
    assert [ds[i]["pair_id"] for i in range(len(ds))] == ids["train"]
    assert ds[-1]["pair_id"] == ids["train"][-1]
    with pytest.raises(IndexError):
        ds[len(ds)]
    ref = row_to_arrays(pq.read_table(root / "train" / shard_name(1)), 2)
    s = ds[TRAIN_ROWS[0] + 2]
    np.testing.assert_array_equal(s["source_points"].numpy(), ref["source_points"])
    s["source_points"].zero_()  # callers own their tensors: the cache is untouched
    np.testing.assert_array_equal(ds[TRAIN_ROWS[0] + 2]["source_points"].numpy(), ref["source_points"])
    loader = DataLoader(ds, batch_size=3, shuffle=True, num_workers=2, collate_fn=collate,
                        generator=torch.Generator().manual_seed(0))
    got = [p for b in loader for p in b["pair_id"]]
    assert sorted(got) == sorted(ids["train"])


@pytest.mark.parametrize("storage", ["float32", "float16"])
def test_worker_samples_survive_segment_reuse(shards32, shards16, storage):
    """Held samples keep their values while the workers reuse the segments of dropped ones."""
    from datagen import worker_shm

    root, ids = shards32 if storage == "float32" else shards16
    ds = PairDataset(root, split="train", seed=3, buffer_size=2)
    loader = DataLoader(ds, batch_size=None, num_workers=2, persistent_workers=True)
    before = set(worker_shm._MAPS)
    kept, seen = {}, 0
    for epoch in range(3):
        ds.set_epoch(epoch)
        for i, s in enumerate(loader):
            seen += 1
            if epoch == 0 and i % 2 == 0:
                kept[s["pair_id"]] = s
    assert seen == 3 * len(ids["train"]) and len(kept) == (len(ids["train"]) + 1) // 2
    tables = {i: pq.read_table(root / "train" / shard_name(i)) for i in range(len(TRAIN_ROWS))}
    starts = np.cumsum([0, *TRAIN_ROWS])
    for pid, s in kept.items():
        i = ids["train"].index(pid)
        shard = int(np.searchsorted(starts, i, side="right") - 1)
        ref = row_to_arrays(tables[shard], i - int(starts[shard]))
        for name in ("source_points", "target_anchors", "bone_rigid", "to_asset", "anchor_idx", "source_bones"):
            assert s[name].dtype == (torch.float64 if name == "to_asset" else torch.int32 if name == "anchor_idx"
                                     else torch.float32), name
            np.testing.assert_array_equal(s[name].numpy(), ref[name].astype(s[name].numpy().dtype), err_msg=name)
        assert s["bone_names"] == ref["bone_names"] and int(s["source_frame"]) == ref["source_frame"]
    if worker_shm.available():
        used = set(worker_shm._MAPS) - before
        assert len({t for t, _ in used}) == 2  # one pool per worker
        assert len(used) < seen  # segments were reused across samples and epochs


class _Doubled(torch.utils.data.IterableDataset):
    """A worker-side transform that replaces a value of each sample."""

    def __init__(self, ds):
        self.ds = ds

    def __iter__(self):
        for s in self.ds:
            s["source_points"] = s["source_points"] * 2
            yield s


def test_worker_side_changes_reach_the_consumer(shards32):
    root, _ = shards32
    cols = ["pair_id", "source_points"]
    want = {s["pair_id"]: s["source_points"] * 2 for s in PairDataset(root, split="train", columns=cols)}
    got = list(DataLoader(_Doubled(PairDataset(root, split="train", columns=cols)), batch_size=None, num_workers=2))
    assert len(got) == len(want)
    for s in got:
        assert torch.equal(s["source_points"], want[s["pair_id"]])


def test_consumer_forgets_segments_of_exited_workers(shards32):
    from datagen import worker_shm

    if not worker_shm.available():
        pytest.skip(reason="needs worker_shm (Linux memfd and /proc)")
    root, _ = shards32
    ds = PairDataset(root, split="train", columns=["pair_id", "source_points"])
    tokens = []
    for _ in range(2):  # non-persistent workers: new processes (and pools) every epoch
        before = {t for t, _ in worker_shm._MAPS}
        assert sum(1 for _ in DataLoader(ds, batch_size=None, num_workers=2)) == sum(TRAIN_ROWS)
        tokens.append({t for t, _ in worker_shm._MAPS} - before)
    assert len(tokens[0]) == len(tokens[1]) == 2
    assert not tokens[0] & {t for t, _ in worker_shm._MAPS}  # the first epoch's workers exited


class _ArrowThreads(torch.utils.data.IterableDataset):
    """Yields Arrow's thread count as seen by a worker after the reader decoded a row group."""

    def __init__(self, ds):
        self.ds = ds

    def __iter__(self):
        import pyarrow as pa

        next(iter(self.ds))
        yield pa.cpu_count()


@pytest.mark.parametrize("workers", [1, 2])
def test_workers_split_the_cores_between_their_arrow_threads(shards32, workers):
    import os

    root, _ = shards32
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    ds = _ArrowThreads(PairDataset(root, split="train", columns=["pair_id"], world_size=1, rank=0))
    got = list(DataLoader(ds, batch_size=None, num_workers=workers))
    assert got == [max(1, cores // workers)] * workers


def _open_shard_fds(root: Path) -> int:
    fd_dir = Path("/proc/self/fd")
    count = 0
    for fd in fd_dir.iterdir():
        try:
            count += str(Path(fd).readlink()).startswith(str(root))
        except OSError:
            pass
    return count


@pytest.mark.skipif(not Path("/proc/self/fd").is_dir(), reason="needs /proc to count open files")
def test_open_shards_are_bounded(tmp_path, monkeypatch):
    """Thousands of shards must not mean thousands of open files per reading thread."""
    import datagen.reader as reader

    meta = SchemaMeta(N, A, C, "float32", "h")
    rng = np.random.default_rng(3)
    infos = [write_shard([synthetic_record(f"s{s}|a:0|b:1|lbs", rng, N, A, C, n_joints=3)],
                         tmp_path / "train" / shard_name(s), meta) for s in range(12)]
    write_index(tmp_path, {"train": infos})
    monkeypatch.setattr(reader, "OPEN_SHARDS", 3)
    ds = PairMapDataset(tmp_path)  # reads in the calling thread
    seen = []
    for i in range(len(ds)):
        seen.append(ds[i]["pair_id"])
        assert _open_shard_fds(tmp_path) <= 3
    assert seen == [f"s{s}|a:0|b:1|lbs" for s in range(12)]
    assert sorted(s["pair_id"] for s in PairDataset(tmp_path, seed=1)) == sorted(seen)  # read-ahead threads too
    assert _open_shard_fds(tmp_path) <= 3 * (1 + reader.READ_AHEAD)
