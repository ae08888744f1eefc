"""Reader throughput: PairDataset (0 and 2 DataLoader workers) vs pyarrow.parquet.read_table of the
same columns, bytes per pair (float32 / float16 point storage), and the row-group size trade-off.

Synthetic full-size pairs (32768 points, 4096 anchors, 512 completion anchors, 67 joints), random
but valid (``validate.synthetic_record``); random data compresses like real data's low bits.
Files are freshly written, so reads come from the page cache: this measures decode + conversion.
The reader against its predecessor (schema 1, the code of before issue 25, in a child process on
the same real pairs) is ``bench/layout.py``.

    python bench/reader.py [--rows 64]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench._results import best_of, write_section  # noqa: E402
from datagen import constants  # noqa: E402
from datagen.shards import SchemaMeta, shard_name, write_index, write_shard  # noqa: E402
from datagen.shards.validate import synthetic_record  # noqa: E402

JOINTS = 67
ROWS_PER_SHARD = 32
REPEATS = 15
POINT_COLUMNS = ["source_points", "anchor_idx", "target_anchors", "target_points", "completion_anchors"]


def build(root: Path, rows: int, point_dtype: str, row_group_rows: int) -> int:
    """Write ``rows`` full-size pairs as shards of ROWS_PER_SHARD under root/train; returns bytes."""
    rng = np.random.default_rng(0)
    meta = SchemaMeta(constants.N_POINTS, constants.N_ANCHORS, constants.N_COMPLETION, point_dtype, "bench")
    infos, done = [], 0
    while done < rows:
        m = min(ROWS_PER_SHARD, rows - done)
        recs = [synthetic_record(f"c{done + i}|a:0|b:1|lbs", rng, constants.N_POINTS, constants.N_ANCHORS,
                                 constants.N_COMPLETION, JOINTS) for i in range(m)]
        infos.append(write_shard(recs, root / "train" / shard_name(len(infos)), meta, pairs_per_group=row_group_rows))
        done += m
    write_index(root, {"train": infos})
    return sum(i.bytes for i in infos)


def raw_pyarrow(root: Path, columns) -> tuple[int, int]:
    rows = nbytes = 0
    for p in sorted((root / "train").glob("*.parquet")):
        t = pq.read_table(p, columns=columns)
        rows += t.num_rows
        nbytes += t.nbytes
    return rows, nbytes


def make_pass(root: Path, columns, workers: int, batch: int | None, keep_float16: bool = False):
    """A function doing one epoch over the dataset; with workers, persistent ones started (and
    warmed by one epoch) here, so the timing is steady state without worker start-up."""
    from torch.utils.data import DataLoader

    from datagen.reader import PairDataset, collate

    ds = PairDataset(root, split="train", columns=columns, seed=0, keep_float16=keep_float16)
    if workers == 0 and batch is None:
        it = ds
    else:
        it = DataLoader(ds, batch_size=batch, num_workers=workers, persistent_workers=workers > 0,
                        collate_fn=collate if batch else None)

    def one() -> int:
        if batch is None:
            return sum(1 for _ in it)
        return sum(len(next(iter(b.values()))) for b in it)

    one()
    return one


def make_probe(root: Path, columns, copy: bool):
    """A diagnostic epoch function like ``make_pass`` (2 persistent workers) without PairDataset:
    each worker decodes its share of the row groups (memory-mapped, one Arrow thread) and sends one
    int per row; with ``copy`` it also copies every fixed-size column's values once, into a ring of
    buffers holding as many rows as the reader's shuffle buffer (memory the rows would live in), with
    the reader's streaming stores: the least any multi-process reader has to do to get rows out of
    Arrow's memory."""
    from torch.utils.data import DataLoader, IterableDataset, get_worker_info

    from datagen.reader import DEFAULT_BUFFER
    from datagen.worker_shm import copy_into

    groups = [(str(p), g) for p in sorted((root / "train").glob("*.parquet"))
              for g in range(pq.ParquetFile(p).metadata.num_row_groups)]

    class Probe(IterableDataset):
        def __iter__(self):
            info = get_worker_info()
            files, ring = {}, {}
            for i, (path, g) in enumerate(groups[info.id::info.num_workers]):
                pf = files.get(path) or files.setdefault(path, pq.ParquetFile(path, memory_map=True))
                table = pf.read_row_group(g, columns=columns, use_threads=False)
                if copy:
                    slot = i % max(1, DEFAULT_BUFFER // table.num_rows)
                    for name, col in zip(table.column_names, table.columns):
                        if pa.types.is_fixed_size_list(col.type):
                            values = col.chunk(0).values.to_numpy(zero_copy_only=False)
                            dst = ring.get((slot, name))
                            if dst is None or dst.shape != values.shape or dst.dtype != values.dtype:
                                dst = ring[slot, name] = np.empty_like(values)
                            copy_into(dst, values, stream=True)
                yield from range(table.num_rows)

    loader = DataLoader(Probe(), batch_size=None, num_workers=2, persistent_workers=True)

    def one() -> int:
        return sum(1 for _ in loader)

    one()
    return one


def measure(root: Path, cols, float16: bool) -> tuple[float, float, dict]:
    """Raw pyarrow and each reader variant, interleaved round by round: (raw rows/s, decoded bytes
    per row, {variant: (rows/s, paired ratio)}), rows/s the best of REPEATS rounds, the paired
    ratio the median over rounds of variant/raw timed back to back."""
    variants = [(0, None, False), (2, None, False), (2, 8, False)]
    if float16:  # the same without the float32 conversion: what pyarrow returns too
        variants += [(0, None, True), (2, None, True)]
    passes = {v: make_pass(root, cols, *v) for v in variants}
    if cols is None:  # where the 2-worker time goes (diagnostics, no target)
        passes.update({("probe", copy): make_probe(root, cols, copy) for copy in (False, True)})
    raw, times = [], {v: [] for v in passes}
    rows = nbytes = 0
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        rows, nbytes = raw_pyarrow(root, cols)
        raw.append(time.perf_counter() - t0)
        for v, fn in passes.items():
            t0 = time.perf_counter()
            n = fn()
            times[v].append(time.perf_counter() - t0)
            assert n == rows, (v, n, rows)
    out = {v: (rows / min(t), float(np.median(np.array(raw) / np.array(t)))) for v, t in times.items()}
    return rows / min(raw), nbytes / rows, out


def group_read_ms(root: Path) -> float:
    """Mean ms to decode one row group (all columns): the cost of one uncached random row access."""
    paths = sorted((root / "train").glob("*.parquet"))
    t0, groups = time.perf_counter(), 0
    for p in paths:
        pf = pq.ParquetFile(p)
        for g in range(pf.metadata.num_row_groups):
            pf.read_row_group(g)
            groups += 1
    return (time.perf_counter() - t0) / groups * 1e3


def copy_kernels() -> list[str]:
    """ms per row of the worker's copy into its segment: numpy / torch against ``_stream_copy``'s
    non-temporal kernels, into 70 rotating 4 MiB memfd segments (as many as a worker's pool holds
    with the default shuffle buffer, so destinations are cold), best of REPEATS x 200 copies."""
    import mmap
    import os

    import torch

    from datagen import _stream_copy

    segs = []
    for _ in range(70):
        fd = os.memfd_create("bench-segment", os.MFD_CLOEXEC)
        os.ftruncate(fd, 4 << 20)
        segs.append(np.frombuffer(mmap.mmap(fd, 4 << 20), np.uint8))
        os.close(fd)
    n = constants.N_POINTS * 18 + constants.N_ANCHORS * 3  # one row's point values (float16 storage)
    rng = np.random.default_rng(0)
    f32 = [rng.random(n, np.float32) for _ in range(8)]
    f16 = [a.astype(np.float16) for a in f32]

    def ms(fn) -> float:
        def run():
            for i in range(200):
                fn(segs[i % len(segs)][:n * 4], i % 8)
        return best_of(run, REPEATS)[0] / 200 * 1e3

    streamed = "non-temporal ms" if _stream_copy.accelerated() else "`_stream_copy` ms (no AVX2 + F16C: portable)"
    table = [f"| copy into a cold segment (one row's points) | cached stores ms | {streamed} |", "|---|---|---|"]
    plain = ms(lambda d, i: np.copyto(d.view(np.float32), f32[i]))
    stream = ms(lambda d, i: _stream_copy.copy(d, f32[i].view(np.uint8)))
    table.append(f"| float32, {n * 4 / 1e6:.1f} MB (numpy / `_stream_copy.copy`) | {plain:.3f} | {stream:.3f} |")
    plain = ms(lambda d, i: torch.from_numpy(d.view(np.float32)).copy_(torch.from_numpy(f16[i])))
    stream = ms(lambda d, i: _stream_copy.half_to_float(d.view(np.float32), f16[i].view(np.uint16)))
    table.append(f"| float16 -> float32, {n / 1e6:.2f} M values (torch / `_stream_copy.half_to_float`) | "
                 f"{plain:.3f} | {stream:.3f} |")
    return table


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rows", type=int, default=64)
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    lines = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        sizes = {}
        for dtype in ("float32", "float16"):
            t0 = time.perf_counter()
            sizes[dtype] = build(tmp / dtype, args.rows, dtype, 8)
            write_s = time.perf_counter() - t0
            lines.append(f"- {dtype} points: {sizes[dtype] / args.rows / 1e6:.3f} MB per pair on disk "
                         f"({args.rows} pairs, generate + write {write_s:.1f} s)")

        TARGET = 0.8  # issue 6: at least 0.8x of raw pyarrow throughput
        missed, cells = [], 0  # reader cells below TARGET (best/best, paired), and all of them
        rows_table = ["| storage | columns | reader | rows/s | decoded MB/s | vs pyarrow (best / best) | "
                      "vs pyarrow (median of paired rounds) |", "|---|---|---|---|---|---|---|"]
        for dtype in ("float32", "float16"):
            root = tmp / dtype
            for label, cols in (("all", None), ("points", POINT_COLUMNS)):
                raw_rate, per_row, rates = measure(root, cols, dtype == "float16")
                mb = per_row / 1e6  # decoded (stored dtype) MB per row
                rows_table.append(f"| {dtype} | {label} | pyarrow read_table | {raw_rate:.0f} | {raw_rate * mb:.0f} | 1.00x "
                                  "| 1.00x |")
                for v, (rate, ratio) in rates.items():
                    if v[0] == "probe":
                        how = "diagnostic: 2 workers decode, send one int per row" + (", copy stored bytes once" if v[1] else "")
                    else:
                        workers, batch, keep = v
                        how = (f"PairDataset, {workers} workers" + (f", batch {batch} + collate" if batch else "")
                               + (", keep_float16" if keep else ""))
                    rows_table.append(f"| {dtype} | {label} | {how} | {rate:.0f} | {rate * mb:.0f} | "
                                      f"{rate / raw_rate:.2f}x | {ratio:.2f}x |")
                    if v[0] == "probe":
                        continue
                    cells += 1
                    if min(rate / raw_rate, ratio) < TARGET:
                        missed.append(f"{dtype} / {label} / {how}: {rate / raw_rate:.3f}x best/best, "
                                      f"{ratio:.3f}x paired")
                print(*rows_table[-1 - len(rates):], sep="\n", flush=True)

        rg_table = ["| row group rows | MB per pair | read_table rows/s | ms per uncached random row (one group) |",
                    "|---|---|---|---|"]
        for rg in (2, 8, 32):
            root = tmp / f"rg{rg}"
            b = build(root, min(args.rows, 32), "float32", rg)
            t_raw, (rows, _) = best_of(lambda: raw_pyarrow(root, None), REPEATS)
            ms = min(group_read_ms(root) for _ in range(REPEATS))
            rg_table.append(f"| {rg} | {b / rows / 1e6:.3f} | {rows / t_raw:.0f} | {ms:.1f} |")
            print(rg_table[-1], flush=True)

    body = "\n".join([
        f"Synthetic full-size pairs: {constants.N_POINTS} points, {constants.N_ANCHORS} anchors, "
        f"{constants.N_COMPLETION} completion anchors, {JOINTS} joints; zstd 1, byte-stream-split on float32/64 "
        f"(not on float16: DuckDB cannot decode it there), row groups of 8; {REPEATS} interleaved rounds: rows/s "
        "of the best round, ratios best over best and the median of the rounds' back-to-back ratios (raw "
        "pyarrow's round times vary more than the reader's); page-cached files; "
        "torch intra-op threads 1; "
        "workers persistent and warmed by one epoch (steady state, no start-up; samples reach the consumer "
        "through reused shared-memory segments written with non-temporal stores, `datagen/worker_shm.py`); "
        "without workers the next two row groups are decoded by read-ahead threads. The reader memory-maps "
        "the shards; read_table runs with its defaults. "
        "Diagnostic rows (no target) split the 2-worker cost: decoding alone, then one copy of the decoded "
        "arrays (streaming stores, as the reader's), the least a multi-process reader does before any transport.",
        "", *lines, "", *rows_table, "",
        f"Target (issue 6): at least {TARGET}x of raw pyarrow on both ratios. "
        + ("Met in every cell." if not missed else f"**Missed** in {len(missed)} of {cells} "
           "reader cells this run: " + "; ".join(missed) + "."),
        "",
        "Row-group size (float32, one shard; random access decodes a whole row group per row):", "", *rg_table,
        "", "The worker's copy into its segment (the copy that the diagnostic rows above isolate), single thread:",
        "", *copy_kernels(),
    ])
    write_section("reader", body, "python bench/reader.py")


if __name__ == "__main__":
    main()
