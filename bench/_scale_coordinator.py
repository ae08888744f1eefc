"""The build coordinator at the paper's scale (issue 24): 60,000 shards, reruns, parts.

- Coordinator start: a plan of ``N_SHARDS`` synthetic shards (``ShardSpec`` / ``SourceSpec`` /
  ``PairSpec`` objects made here, ``PAIRS_PER_SHARD`` pairs each, on the characters and clips of a
  small procedural manifest) and ``datagen build``'s start on it, timed in this process:
  ``make_tasks`` (a task hash per shard), then ``start_build`` (folder lock, ``_tidy``'s walk of
  the folder, ``build.json``, a marker read and a stat per shard), on an empty folder and on a
  folder where every shard is complete (tiny shard files, their markers written by
  ``writer.marker_body``; the first file in index order is a real shard, the card reads its schema).
- Index and card: ``write_outputs`` (failures table, ``index.json``, the card) for those 60,000
  complete shards.
- Rerun of a complete real build: one process builds 4 shards, reruns, and counts the bytes a
  second rerun reads (``rchar`` of ``/proc/self/io``, every read() of the process) against the
  bytes of its shards, as in ``tests/test_resume.py``; re-hashing, as before issue 24, read more
  than 100 %.
- Parts: two ``datagen build --part I/2 --jobs 1`` at once into one folder against one plain
  ``datagen build --jobs 2``, wall time of each and whether the shard bytes are identical.

Usage: ``python bench/_scale_coordinator.py [--shards N] [--pairs-per-shard P]`` prints the rows;
``rows(scratch)`` returns them for ``bench/scale.py``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

N_SHARDS = 60_000
PAIRS_PER_SHARD = 4          # one source and its 4 targets: tiny shards
START_TARGET_S = 60.0
INDEX_TARGET_S = 10.0
READ_TARGET = 0.05           # a rerun reads under this fraction of its shards' bytes
MANIFEST = """
[dataset]
name = "scale"
seed = 3
[characters]
procedural = {{ count = 1, seed = 1 }}
[motions]
procedural = true
[splits.train]
characters = "rest"
motions = "rest"
max_sources = {sources}
[pairs]
targets_per_source = 1
source_frames = {{ mode = "stride", count = 2, stride = 10, start = 5 }}
[geometry]
n_points = {n_points}
n_anchors = 64
n_completion = 16
wrap = false
[shards]
pairs_per_shard = 1
"""
READ_COUNTER = """
import json, sys
from pathlib import Path
from datagen.executors.base import build
from datagen.manifest import load_manifest
from datagen.plan import make_plan

def rchar():
    with open("/proc/self/io") as f:
        return int(next(line for line in f if line.startswith("rchar:")).split()[1])

plan = make_plan(load_manifest(sys.argv[1]))
built = build(plan, Path(sys.argv[2]), jobs=2)
first = build(plan, Path(sys.argv[2]))  # a rerun that imports what a rerun imports: not counted
before = rchar()
second = build(plan, Path(sys.argv[2]))
print(json.dumps({"rc": [built, first, second], "read": rchar() - before}))
"""


def manifest(folder: Path, sources: int, n_points: int) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "scale.toml"
    path.write_text(MANIFEST.format(sources=sources, n_points=n_points))
    return path


def verdict(ok: bool) -> str:
    return "met" if ok else "missed"


def synthetic_plan(scratch: Path, n_shards: int, pairs_per_shard: int):
    """The plan of a small procedural manifest with ``n_shards`` synthetic shards of
    ``pairs_per_shard`` pairs (one source each) on its characters and clips instead of its own."""
    from datagen.manifest import load_manifest
    from datagen.plan import PairSpec, PoseRef, ShardSpec, SourceSpec, make_plan

    plan = make_plan(load_manifest(manifest(scratch / "synthetic", 2, 256)))
    char, clips = next(iter(plan.characters)), list(plan.motions)
    shards = []
    for i in range(n_shards):
        src = PoseRef(clips[i % len(clips)], i // len(clips))
        pairs = []
        for k in range(pairs_per_shard):
            tgt = PoseRef(clips[(i + k + 1) % len(clips)], k)
            pairs.append(PairSpec(f"{char}|{src}|{tgt}|lbs|{k}", "train", char, src, tgt, k))
        shards.append(ShardSpec("train", f"{i:012x}", [SourceSpec("train", char, src, pairs)]))
    plan.shards = shards
    return plan


def fake_complete(out: Path, tasks) -> None:
    """Tiny files for every shard of ``tasks`` with markers naming their task hashes (the first
    of each split in index order a real one-pair shard: the card reads their schemas)."""
    import numpy as np

    from datagen.shards.schema import SchemaMeta
    from datagen.shards.validate import synthetic_record
    from datagen.shards.writer import ShardInfo, marker_body, marker_path, write_shard

    firsts = {}
    for name in sorted(tasks.names):
        firsts.setdefault(name.split("/", 1)[0], name)
    firsts = set(firsts.values())
    record = synthetic_record("x|a:0|b:0|lbs|0", np.random.default_rng(0))
    for name in firsts:
        write_shard([record], out / name, SchemaMeta(64, 16, 8, "float32", tasks.params_hash))
    tiny = b"PAR1" + bytes(16) + b"PAR1"
    for name, task_hash, n_pairs in zip(tasks.names, tasks.hashes, tasks.n_pairs):
        path = out / name
        if name in firsts:
            data = path.read_bytes()
        else:
            data = tiny
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(data)
        info = ShardInfo(n_pairs, len(data), hashlib.sha256(data).hexdigest(), path, task_hash)
        marker_path(path).write_text(json.dumps(marker_body(path, info)))


def time_start(plan, out: Path) -> tuple[float, float, list, list]:
    """(seconds of make_tasks, seconds of start_build, complete results, indices to build)."""
    from datagen.executors.base import make_tasks, start_build

    t0 = time.perf_counter()
    tasks = make_tasks(plan, str(out), pair_timeout=300.0)
    t1 = time.perf_counter()
    _, results, todo = start_build(plan, out, tasks, range(len(tasks)))
    return t1 - t0, time.perf_counter() - t1, results, todo


def coordinator_rows(scratch: Path, n_shards: int, pairs_per_shard: int) -> list[str]:
    from datagen.executors.base import FOLDER_LOCK, WORK_DIR, make_tasks, write_outputs
    from datagen.executors.lock import exclusive

    plan = synthetic_plan(scratch, n_shards, pairs_per_shard)
    size = f"{n_shards:,} shards of {pairs_per_shard} pairs"
    mk_empty, start_empty, _, todo = time_start(plan, scratch / "empty")
    if len(todo) != n_shards:
        raise RuntimeError(f"an empty folder: {n_shards - len(todo)} shards found complete")
    out = scratch / "complete"
    t = time.perf_counter()
    fake_complete(out, make_tasks(plan, str(out), 300.0))
    made = time.perf_counter() - t
    mk, start, results, todo = time_start(plan, out)
    if todo:
        raise RuntimeError(f"{len(todo)} of the {n_shards} fake complete shards are found incomplete")
    t = time.perf_counter()
    with exclusive(out / WORK_DIR / FOLDER_LOCK):
        write_outputs(out, plan, results)
    index_s = time.perf_counter() - t
    index_mb = (out / "index.json").stat().st_size / 2**20
    worst = max(mk_empty + start_empty, mk + start)
    return [
        f"| coordinator start, {size}: make_tasks + start_build, empty folder / every shard complete "
        f"(folder made in {made:.0f} s) | {mk_empty:.1f} + {start_empty:.1f} s / {mk:.1f} + {start:.1f} s "
        f"| <= {START_TARGET_S:.0f} s | {verdict(worst <= START_TARGET_S)} |",
        f"| index.json ({index_mb:.0f} MiB) + card + failures table, {n_shards:,} complete shards "
        f"| {index_s:.1f} s | <= {INDEX_TARGET_S:.0f} s | {verdict(index_s <= INDEX_TARGET_S)} |",
    ]


def datagen_build(m: Path, out: Path, env: dict, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "datagen.cli", "build", str(m), "--out", str(out), "--quiet",
                             *extra], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def finish(*procs: subprocess.Popen) -> None:
    for p in procs:
        err = p.communicate()[1].decode()
        if p.returncode != 0:
            raise RuntimeError(f"{' '.join(map(str, p.args))} exited {p.returncode}: {err[-2000:]}")


def shard_sums(out: Path) -> dict[str, str]:
    return {p.relative_to(out).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(out.rglob("shard-*.parquet"))}


def rerun_row(scratch: Path, env: dict) -> str:
    m = manifest(scratch / "rerun", 4, 16384)
    out = scratch / "rerun" / "out"
    r = subprocess.run([sys.executable, "-c", READ_COUNTER, str(m), str(out)], env=env, capture_output=True,
                       text=True, check=True)
    got = json.loads(r.stdout.strip().splitlines()[-1])
    total = sum(p.stat().st_size for p in out.rglob("shard-*.parquet"))
    share = got["read"] / total
    return (f"| rerun of a complete build ({total / 2**20:.1f} MiB in 4 shards): bytes read / shard bytes "
            f"| {100 * share:.2f} % ({got['read'] / 2**10:.0f} KiB) | < {100 * READ_TARGET:.0f} % "
            f"| {verdict(share < READ_TARGET and got['rc'] == [0, 0, 0])} |")


def parts_row(scratch: Path, env: dict) -> str:
    m = manifest(scratch / "parts", 8, 4096)
    t = time.perf_counter()
    finish(datagen_build(m, scratch / "parts" / "plain", env, "--jobs", "2"))
    plain = time.perf_counter() - t
    t = time.perf_counter()
    finish(*(datagen_build(m, scratch / "parts" / "parts", env, "--jobs", "1", "--part", f"{i}/2") for i in range(2)))
    parts = time.perf_counter() - t
    a, b = shard_sums(scratch / "parts" / "plain"), shard_sums(scratch / "parts" / "parts")
    same = a == b and len(a) == 8 and (scratch / "parts" / "parts" / "index.json").is_file()
    return (f"| --part 0/2 and 1/2 at once (--jobs 1 each) into one folder vs one plain build (--jobs 2), "
            f"8 shards | {parts:.1f} s vs {plain:.1f} s wall, bytes identical: {'yes' if same else 'no'} "
            f"| identical bytes, index.json written | {verdict(same)} |")


def rows(scratch: Path, n_shards: int = N_SHARDS, pairs_per_shard: int = PAIRS_PER_SHARD) -> list[str]:
    """Markdown rows ``| what | value | target | verdict |`` (see the module docstring)."""
    env = dict(os.environ, DATAGEN_CACHE=str(scratch / "cache"))
    before = os.environ.get("DATAGEN_CACHE")
    os.environ["DATAGEN_CACHE"] = env["DATAGEN_CACHE"]  # the synthetic plan's procedural assets
    try:
        out = coordinator_rows(scratch / "coordinator", n_shards, pairs_per_shard)
    finally:
        if before is None:
            os.environ.pop("DATAGEN_CACHE")
        else:
            os.environ["DATAGEN_CACHE"] = before
    return out + [rerun_row(scratch, env), parts_row(scratch, env)]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--shards", type=int, default=N_SHARDS)
    ap.add_argument("--pairs-per-shard", type=int, default=PAIRS_PER_SHARD)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        print("\n".join(rows(Path(tmp), args.shards, args.pairs_per_shard)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
