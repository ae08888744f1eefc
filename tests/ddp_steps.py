"""Run by ``torchrun --nproc_per_node 2`` from tests/test_ddp.py: one DDP-style loop per
(mode, num_workers, batch size) of the grid over a shard folder, one ``all_reduce`` per step
(gloo). A rank that takes more steps than another blocks in its extra ``all_reduce`` until the
collective timeout; the counts each rank took are written to ``OUT/rank<r>.json``.

argv: SHARD_DIR OUT_DIR WORKERS (comma list) BATCHES (comma list)
"""

import datetime
import json
import sys
from pathlib import Path

import torch
import torch.distributed as dist
from torch.utils.data import DataLoader

from datagen.reader import PairDataset, collate


def main() -> None:
    root, out = sys.argv[1], Path(sys.argv[2])
    workers = [int(w) for w in sys.argv[3].split(",")]
    batches = [int(b) for b in sys.argv[4].split(",")]
    dist.init_process_group("gloo", timeout=datetime.timedelta(seconds=30))
    rank = dist.get_rank()
    done = []
    for mode in ("dataset", "loader"):  # PairDataset(batch_size=B), or DataLoader(batch_size=B) + collate
        for w in workers:
            for b in batches:
                ds = PairDataset(root, columns=["pair_id", "source_points", "target_proj", "bone_rigid"],
                                 batch_size=b if mode == "dataset" else None, seed=3)
                dl = DataLoader(ds, batch_size=None, num_workers=w) if mode == "dataset" else \
                    DataLoader(ds, batch_size=b, num_workers=w, collate_fn=collate)
                ids, steps = [], 0
                for epoch in range(2):
                    ds.set_epoch(epoch)
                    for batch in dl:
                        t = torch.ones(1)
                        dist.all_reduce(t)  # hangs (then times out) when the ranks' step counts differ
                        steps += 1
                        if epoch == 0:
                            ids += list(batch["pair_id"])
                done.append({"mode": mode, "workers": w, "batch": b, "steps": steps, "ids": ids})
    dist.barrier()
    (out / f"rank{rank}.json").write_text(json.dumps(done))
    dist.destroy_process_group()


if __name__ == "__main__":
    main()
