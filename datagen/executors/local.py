"""Local engine: ``jobs`` threads, each the babysitter (``run_for_shard``) of one shard at a time.

The work happens in each shard's child process; a babysitter only waits for it, so threads
suffice, and the children are the coordinator's own: they die with it (see ``child.py``).
Ctrl-C (or any error here) stops every babysitter, which kills its child.
"""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor, as_completed

from .base import ShardError, ShardResult, ShardTask, run_for_shard


def run_local(tasks: list[ShardTask], jobs: int = 1, on_result=None) -> list[ShardResult | ShardError]:
    """Run every task; an environment error (ShardError.environment) starts no further shard."""
    stop = threading.Event()
    results = []
    with ThreadPoolExecutor(max_workers=jobs, thread_name_prefix="shard") as pool:
        futures = [pool.submit(run_for_shard, t, stop.is_set) for t in tasks]
        try:
            for fut in as_completed(futures):
                if fut.cancelled():
                    continue
                r = fut.result()
                results.append(r)
                if on_result:
                    on_result(r)
                if isinstance(r, ShardError) and r.environment:
                    for f in futures:
                        f.cancel()
        except BaseException:  # leaving the pool waits for the babysitters to kill their children
            stop.set()
            for f in futures:
                f.cancel()
            raise
    return results
