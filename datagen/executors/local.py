"""Local engine: a joblib/loky process pool of ``jobs`` workers running ``run_for_shard``."""

from __future__ import annotations

from .base import ShardResult, ShardTask, run_for_shard, split_completed


def run_local(tasks: list[ShardTask], jobs: int = 1, on_result=None) -> list[ShardResult]:
    """Run every shard; complete shards are skipped without starting a worker."""
    results, todo = split_completed(tasks, on_result)
    if not todo:
        return results
    if jobs == 1:
        outs = map(run_for_shard, todo)
    else:
        from joblib import Parallel, delayed

        outs = Parallel(n_jobs=jobs, backend="loky", return_as="generator_unordered")(
            delayed(run_for_shard)(t) for t in todo)
    for r in outs:
        results.append(r)
        if on_result:
            on_result(r)
    return results
