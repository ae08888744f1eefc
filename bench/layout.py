"""The shard layout (issue 25): schema 1 (one row per pair, every source array stored once per
target) against schema 2 (one row per source, its targets in list columns, ``target_proj``
derived), on the same real pairs, side by side in one script.

Pairs: Xbot (realdata) with SOURCES sources of 4 targets each from ``mixamo_test_freebvh.bvh``
(real ``make_source`` / ``make_target`` / ``make_pairs``, float32 points). Schema 1 is the code of
``BASELINE_REV`` (the last revision with it), exported with ``git archive`` into a temporary
folder and run in a child process on the same records (pickled as field dicts). Measured:

- bytes per pair on disk, and the shard write (``write_shard``: table, Parquet, sha256, rename)
  CPU ms per pair of a new shard (the previous one removed untimed), best of WRITE_REPS after a
  warm-up write, one thread;
- reader rows/s, every trainer column, 2 DataLoader workers, batches of 8: schema 1 with its
  ``PairDataset`` + ``DataLoader(batch_size=8, collate_fn=collate)``; schema 2 with
  ``PairDataset(batch_size=8)`` + ``DataLoader(batch_size=None)`` (and, for reference, with
  DataLoader batching); COPIES shards of the pairs (distinct files, epochs of COPIES x the pairs),
  persistent workers warmed by one epoch, page-cached files, best of READ_REPS epochs, rounds
  alternating between the two processes (the verdict on best over best; the median of the
  rounds' ratios beside it, as the machine's speed drifts within a run);
- shuffle quality: the mean and max number of pairs of one source in a batch of 8 (both
  layouts, the same seed and buffer), against ~1.3 for batches drawn uniformly;
- the decode of a schema-2 shard's row groups, every stored column, one Arrow thread, CPU ms per
  pair: Arrow's ``read_row_group`` against ``shards.pages.PageReader``'s (the reader's), best
  of DECODE_REPS alternating rounds.

    python bench/layout.py
"""

from __future__ import annotations

import json
import os
import pickle
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench._results import write_section  # noqa: E402

BASELINE_REV = "58a33c7"  # schema 1, the last revision before issue 25
REALDATA = ROOT.parent / "shared" / "realdata"
XBOT = REALDATA / "characters" / "Xbot.glb"
CLIP = REALDATA / "motions" / "mixamo_test_freebvh.bvh"
SOURCES = 12
TARGETS = 4
WRITE_REPS = 7  # after a warm-up write: the first allocates the process's buffers
READ_REPS = 7
DECODE_REPS = 9
COPIES = 16  # the reader reads this many shards of the pairs (distinct files): epochs of COPIES x 48 pairs
BATCH = 8
TRAINER = None  # every column

CHILD = r'''
import sys
sys.meta_path = [f for f in sys.meta_path if not type(f).__module__.startswith("_editable")]
sys.path = [p for p in sys.path if p not in ("", {repo!r})]
sys.path.insert(0, {base!r})
import json, pickle, time
from pathlib import Path
import numpy as np
import datagen
assert datagen.__file__.startswith({base!r}), datagen.__file__
from datagen.record import PairRecord
from datagen.shards import SchemaMeta, write_index, write_shard
records = [PairRecord(**d) for d in pickle.loads(Path({records!r}).read_bytes())]
meta = SchemaMeta(*{sizes!r}, "float32", "bench")
out = Path({out!r})
write_shard(records, out / "train" / "shard-00000.parquet", meta)  # warm-up
best = None
for _ in range({write_reps}):
    (out / "train" / "shard-00000.parquet").unlink()  # a build writes new shards: no file replaced
    t = time.process_time()
    info = write_shard(records, out / "train" / "shard-00000.parquet", meta)
    dt = time.process_time() - t
    best = dt if best is None else min(best, dt)
write_index(out, {{"train": [info]}})
import torch
from torch.utils.data import DataLoader
from datagen.reader import PairDataset, collate
torch.set_num_threads(1)
counts = []
for e in range(4):
    q = PairDataset(out, split="train", columns=["pair_id"], seed=1)
    q.set_epoch(e)
    ids = [s["pair_id"] for s in q]
    for i in range(0, len(ids) - {batch} + 1, {batch}):
        srcs = ["|".join(x.split("|")[:2]) for x in ids[i:i + {batch}]]
        counts.append(max(srcs.count(x) for x in set(srcs)))
print(json.dumps({{"bytes": info.bytes, "write_s": best, "pairs": len(records),
                  "quality": [float(np.mean(counts)), int(max(counts))]}}), flush=True)
infos = [info] + [write_shard(records, out / "train" / f"shard-{{i:05d}}.parquet", meta) for i in range(1, {copies})]
write_index(out, {{"train": infos}})
ds = PairDataset(out, split="train", seed=0)
dl = DataLoader(ds, batch_size={batch}, num_workers=2, collate_fn=collate, persistent_workers=True)
def epoch():
    n = 0
    for b in dl:
        n += len(b["pair_id"])
    return n
epoch()
for line in sys.stdin:
    t = time.perf_counter(); n = epoch(); dt = time.perf_counter() - t
    print(json.dumps({{"rows_s": n / dt}}), flush=True)
'''


def make_records():
    from datagen.assets.bvh import read_bvh
    from datagen.assets.loader import load_character
    from datagen.assets.motion import Pose
    from datagen.assets.retarget import retarget
    from datagen.pair import PairParams, Skinner, make_pairs, make_source, make_target

    c = load_character(XBOT)
    clip = read_bvh(CLIP)
    frames = np.linspace(0, clip.n_frames - 1, SOURCES * (1 + TARGETS)).astype(int).tolist()
    poses = retarget(clip, c, frames=frames)
    skinner = Skinner(c, "lbs")
    params = PairParams()
    records = []
    for s in range(SOURCES):
        def pose(i):
            return Pose(poses.rotations[i:i + 1].copy(), poses.root_translation[i:i + 1].copy())

        rng = np.random.default_rng(s)
        base = s * (1 + TARGETS)
        src = make_source(skinner, pose(base), params, rng)
        targets = []
        for t in range(1, 1 + TARGETS):
            ids = {"pair_id": f"Xbot|clip:{frames[base]}|clip:{frames[base + t]}|lbs|{t - 1}", "split": "train",
                   "character": "Xbot.glb", "source_motion": "clip", "source_frame": frames[base],
                   "target_motion": "clip", "target_frame": frames[base + t]}
            targets.append(make_target(skinner, src, pose(base + t), params, np.random.default_rng([s, t]), ids))
        records += make_pairs(skinner, src, targets, params)
    return records, (params.n_points, params.n_anchors, params.n_completion)


def export_baseline(dest: Path) -> Path:
    """The package at BASELINE_REV under ``dest`` with this checkout's compiled extensions."""
    import datagen._pair_kernels as kernels

    data = subprocess.run(["git", "archive", BASELINE_REV, "datagen"], cwd=ROOT, check=True,
                          capture_output=True).stdout
    dest.mkdir(parents=True, exist_ok=True)
    subprocess.run(["tar", "-x", "-C", str(dest)], input=data, check=True)
    for so in Path(kernels.__file__).parent.glob("*.so"):
        shutil.copy2(so, dest / "datagen" / so.name)
    return dest


def batch_sources(ids: list[str]) -> int:
    """Pairs of the most frequent source in a batch of pair ids."""
    srcs = ["|".join(i.split("|")[:2]) for i in ids]
    return max(srcs.count(s) for s in set(srcs))


def shuffle_quality(root: Path, batch_mode: bool) -> tuple[float, int]:
    """(mean, max) pairs of one source per batch of BATCH over 4 epochs, 0 workers."""
    from datagen.reader import PairDataset

    counts = []
    for epoch in range(4):
        ds = PairDataset(root, split="train", columns=["pair_id"], seed=1, batch_size=BATCH if batch_mode else None)
        ds.set_epoch(epoch)
        if batch_mode:
            counts += [batch_sources(list(b["pair_id"])) for b in ds]
        else:
            ids = [s["pair_id"] for s in ds]
            counts += [batch_sources(ids[i:i + BATCH]) for i in range(0, len(ids) - BATCH + 1, BATCH)]
    return float(np.mean(counts)), int(max(counts))


def decode_ms(path: Path) -> dict[str, float]:
    """CPU ms per pair to decode every row group of ``path`` (every stored column, one Arrow
    thread): Arrow's ``read_row_group`` and ``pages.PageReader``'s, best of DECODE_REPS rounds."""
    import pyarrow as pa

    from datagen.shards import pages, row_group_pairs

    threads = pa.cpu_count()
    pa.set_cpu_count(1)
    reader = pages.PageReader.open(path)
    pf = reader.file
    names, groups = pf.schema_arrow.names, range(pf.metadata.num_row_groups)
    pairs = sum(row_group_pairs(pf.metadata))
    ways = {"arrow": lambda g: pf.read_row_group(g, columns=names, use_threads=False),
            "pages": lambda g: reader.read_row_group(g, names, use_threads=False)}
    best = dict.fromkeys(ways, float("inf"))
    for _ in range(DECODE_REPS):
        for k, read in ways.items():
            t = time.process_time()
            for g in groups:
                read(g)
            best[k] = min(best[k], (time.process_time() - t) / pairs * 1e3)
    pa.set_cpu_count(threads)
    return best


def main() -> None:
    import torch
    from torch.utils.data import DataLoader

    from datagen.reader import PairDataset, collate
    from datagen.shards import SchemaMeta, write_index, write_shard

    if not XBOT.exists() or not CLIP.exists():
        raise SystemExit(f"needs {XBOT} and {CLIP} (../shared/realdata)")
    torch.set_num_threads(1)
    records, sizes = make_records()
    tmp = Path(tempfile.mkdtemp(prefix="datagen-layout-"))
    try:
        base = export_baseline(tmp / "base")
        (tmp / "records.pkl").write_bytes(pickle.dumps([r.as_dict() for r in records]))
        code = CHILD.format(repo=str(ROOT), base=str(base), records=str(tmp / "records.pkl"), sizes=sizes,
                            out=str(tmp / "v1"), write_reps=WRITE_REPS, batch=BATCH, copies=COPIES)
        child = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                 text=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
        old = json.loads(child.stdout.readline())

        meta = SchemaMeta(*sizes, "float32", "bench")
        write_shard(records, tmp / "v2" / "train" / "shard-00000.parquet", meta)  # warm-up
        best = None
        for _ in range(WRITE_REPS):
            (tmp / "v2" / "train" / "shard-00000.parquet").unlink()  # a build writes new shards: no file replaced
            t = time.process_time()
            info = write_shard(records, tmp / "v2" / "train" / "shard-00000.parquet", meta)
            dt = time.process_time() - t
            best = dt if best is None else min(best, dt)
        write_index(tmp / "v2", {"train": [info]})
        decode = decode_ms(tmp / "v2" / "train" / "shard-00000.parquet")
        q_new = shuffle_quality(tmp / "v2", True)  # on the one shard: pair ids repeat in the copies
        q_new_loader = shuffle_quality(tmp / "v2", False)
        infos = [info] + [write_shard(records, tmp / "v2" / "train" / f"shard-{i:05d}.parquet", meta)
                          for i in range(1, COPIES)]
        write_index(tmp / "v2", {"train": infos})
        new = {"bytes": info.bytes, "write_s": best, "pairs": len(records)}

        loaders = {
            "PairDataset(batch_size=8), DataLoader(batch_size=None)":
                DataLoader(PairDataset(tmp / "v2", split="train", seed=0, batch_size=BATCH), batch_size=None,
                           num_workers=2, persistent_workers=True),
            "PairDataset, DataLoader(batch_size=8, collate_fn=collate)":
                DataLoader(PairDataset(tmp / "v2", split="train", seed=0), batch_size=BATCH, num_workers=2,
                           collate_fn=collate, persistent_workers=True),
        }

        def epoch(dl) -> float:
            t = time.perf_counter()
            n = sum(len(b["pair_id"]) for b in dl)
            return n / (time.perf_counter() - t)

        for dl in loaders.values():
            epoch(dl)  # warm the workers
        rates = {"old": [], **{k: [] for k in loaders}}
        for _ in range(READ_REPS):  # alternating rounds
            child.stdin.write("go\n")
            child.stdin.flush()
            rates["old"].append(json.loads(child.stdout.readline())["rows_s"])
            for k, dl in loaders.items():
                rates[k].append(epoch(dl))
        child.stdin.close()
        try:
            child.wait(timeout=60)
        except subprocess.TimeoutExpired:  # its persistent workers' shutdown: nothing left to measure
            child.kill()
            child.wait()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    mib = 1 << 20
    n = new["pairs"]
    old_rate = max(rates["old"])
    rows = [
        f"Xbot (realdata), {SOURCES} sources x {TARGETS} targets = {n} pairs, float32, "
        f"{sizes[0]} points, {sizes[1]} anchors, {sizes[2]} completion anchors; schema 1 = the code of "
        f"{BASELINE_REV} in a child process on the same records; the readers read {COPIES} shards of them "
        f"({COPIES * n} pairs an epoch).", "",
        "| | schema 1 (a row per pair) | schema 2 (a row per source) | ratio | target | verdict |",
        "|---|---|---|---|---|---|",
        f"| MiB per pair on disk | {old['bytes'] / n / mib:.3f} | {new['bytes'] / n / mib:.3f} | "
        f"{new['bytes'] / old['bytes']:.2f}x | <= 1.0 MiB | {'met' if new['bytes'] / n / mib <= 1.0 else 'MISSED'} |",
        f"| shard write, CPU ms per pair | {old['write_s'] / n * 1e3:.1f} | {new['write_s'] / n * 1e3:.1f} | "
        f"{new['write_s'] / old['write_s']:.2f}x | <= 7 ms | {'met' if new['write_s'] / n * 1e3 <= 7 else 'MISSED'} |",
    ]
    for k in loaders:
        r = max(rates[k])
        paired = float(np.median(np.array(rates[k]) / np.array(rates["old"])))  # each round's ratio
        target = "PairDataset(batch_size" in k
        rows.append(f"| reader rows/s, 2 workers, batch 8, every column: {k} | {old_rate:.0f} | {r:.0f} | "
                    f"{r / old_rate:.2f}x (median of the rounds' ratios {paired:.2f}x) | "
                    f"{'>= 1.8x' if target else '-'} | "
                    f"{('met' if r / old_rate >= 1.8 else 'MISSED') if target else '-'} |")
    rows.append(f"| decode of a schema-2 shard, every stored column, 1 thread, CPU ms per pair: Arrow's "
                f"read_row_group / the reader's (shards/pages.py) | - | {decode['arrow']:.2f} / {decode['pages']:.2f} | "
                f"{decode['pages'] / decode['arrow']:.2f}x | - | - |")
    rows += ["", f"Reader rounds (rows/s, alternating): schema 1 {[round(x) for x in rates['old']]}; "
             + "; ".join(f"{k}: {[round(x) for x in v]}" for k, v in rates.items() if k != "old"), "",
             f"Shuffle quality (pairs of one source per batch of {BATCH}, 4 epochs, buffer 64, seed 1): "
             f"schema 1 mean {old['quality'][0]:.2f}, max {old['quality'][1]}; schema 2 batching in the dataset mean {q_new[0]:.2f}, max {q_new[1]}; schema 2 samples batched by "
             f"8 mean {q_new_loader[0]:.2f}, max {q_new_loader[1]}. Both layouts feed the same buffer with a "
             f"source's pairs together (schema 1 stored them as consecutive rows of one row group)."]
    write_section("layout", "\n".join(rows), "python bench/layout.py")


if __name__ == "__main__":
    main()
