"""Equal steps under DDP: real ``torchrun`` (gloo, 2 ranks), one ``all_reduce`` per step, over a
grid of batch sizes and DataLoader worker counts, for both ways of batching (the dataset's
``batch_size`` and DataLoader's). A rank with an extra step would block in its ``all_reduce``: the
collective times out after 30 s and the run fails."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch", reason="the reader needs torch (the [torch] extra)")

from datagen.shards import SchemaMeta, shard_name, write_index, write_shard  # noqa: E402
from datagen.shards.validate import synthetic_records  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
WORKERS = (0, 1, 2, 3)
BATCHES = (3, 4, 5, 8)
TARGETS = (1, 4, 2, 3, 4, 1, 2)  # targets per source, cycled: row groups of unequal pair counts


def _folder(root: Path) -> list[str]:
    """Shards of 7 to 31 pairs (91 in all), sources of 1-4 targets; returns the pair ids."""
    rng = np.random.default_rng(5)
    meta = SchemaMeta(32, 8, 4, "float32", "h")
    infos, ids, j = [], [], 0
    for s, pairs in enumerate((7, 19, 31, 11, 23)):
        recs = []
        while len(recs) < pairs:
            k = min(TARGETS[j % len(TARGETS)], pairs - len(recs))
            recs += synthetic_records([f"c{s}|m:{j}|t:{t}|lbs|{t}" for t in range(k)], rng, 32, 8, 4, n_joints=3)
            j += 1
        ids += [r.pair_id for r in recs]
        infos.append(write_shard(recs, root / "train" / shard_name(s), meta))
    write_index(root, {"train": infos})
    return ids


@pytest.mark.timeout(900)
def test_ddp_ranks_take_the_same_steps(tmp_path):
    ids = _folder(tmp_path / "shards")
    out = tmp_path / "out"
    out.mkdir()
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           str(ROOT / "tests" / "ddp_steps.py"), str(tmp_path / "shards"), str(out),
           ",".join(map(str, WORKERS)), ",".join(map(str, BATCHES))]
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    run = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=800)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    ranks = [json.loads((out / f"rank{r}.json").read_text()) for r in range(2)]
    per_rank = len(ids) // 2  # drop_last under DDP: 45 pairs per rank
    assert len(ranks[0]) == len(ranks[1]) == 2 * len(WORKERS) * len(BATCHES)
    for a, b in zip(*ranks):
        cfg = (a["mode"], a["workers"], a["batch"])
        assert (b["mode"], b["workers"], b["batch"]) == cfg
        assert a["steps"] == b["steps"], cfg
        # every pair at most once over both ranks and all workers, each rank its share
        seen = Counter(a["ids"] + b["ids"])
        assert set(seen.values()) == {1} and set(seen) <= set(ids), cfg
        assert len(a["ids"]) == len(b["ids"]) == per_rank, cfg
        if a["mode"] == "dataset":  # whole batches, one partial batch at most at the end of a rank
            assert a["steps"] == 2 * -(-per_rank // a["batch"]), cfg
