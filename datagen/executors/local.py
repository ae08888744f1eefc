"""Local engine: ``jobs`` threads, each the babysitter (``run_for_shard``) of one shard at a time.

The work happens in each shard's child process; a babysitter only waits for it, so threads
suffice, and the children are the coordinator's own: they die with it (see ``child.py``).
Tasks are taken from their iterable one at a time, as threads free up (60,000 queued
ShardTasks would hold every pair of the plan as dicts). Ctrl-C (or any error here) stops every
babysitter, which kills its child.
"""

from __future__ import annotations

import itertools
import threading
from collections.abc import Iterable
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait

from .base import ShardError, ShardResult, ShardTask, run_for_shard


def run_local(tasks: Iterable[ShardTask], jobs: int = 1, on_result=None, on_start=None
              ) -> list[ShardResult | ShardError]:
    """Run every task, ``jobs`` at a time; ``on_start(task)`` is called in the babysitter's thread
    as it begins, ``on_result(result)`` as each ends. An environment error
    (ShardError.environment) starts no further shard."""
    stop = threading.Event()
    results = []
    queue = iter(tasks)

    def babysit(task: ShardTask) -> ShardResult | ShardError:
        if on_start:
            on_start(task)
        return run_for_shard(task, stop.is_set)

    with ThreadPoolExecutor(max_workers=jobs, thread_name_prefix="shard") as pool:
        running = {pool.submit(babysit, t) for t in itertools.islice(queue, jobs)}
        try:
            while running:
                done, running = wait(running, return_when=FIRST_COMPLETED)
                for fut in done:
                    r = fut.result()
                    results.append(r)
                    if on_result:
                        on_result(r)
                    if isinstance(r, ShardError) and r.environment:
                        queue = iter(())
                    running |= {pool.submit(babysit, t) for t in itertools.islice(queue, 1)}
        except BaseException:  # leaving the pool waits for the babysitters to kill their children
            stop.set()
            for f in running:
                f.cancel()
            raise
    return results
