"""Dask engine: ``run_for_shard`` as Dask futures on a cluster or a LocalCluster.

On a cluster, start a scheduler and workers that see the same output folder (a shared file
system) and the same project install, then point the build at the scheduler::

    dask-scheduler                                   # prints tcp://HOST:8786
    dask-worker tcp://HOST:8786 --nworkers 8 --nthreads 1   # on each node
    datagen build manifests/train.toml --out /shared/out --backend dask --scheduler tcp://HOST:8786

On Slurm, ``dask-jobqueue``'s ``SLURMCluster`` gives the scheduler address the same way. Each
shard still runs in its own child process (crash and timeout isolation), so one worker thread
per worker process is enough. Without ``--scheduler``, ``--jobs N`` starts a LocalCluster of N
worker processes.

A task whose client died (or that the scheduler otherwise released) keeps running on its worker
until its babysitter sees it is no longer wanted: it then kills the shard's child and releases
the shard's lock, which a rerun's task for the same shard waits on. Keys are unique per build, so
a rerun never adopts a task of a dead client.
"""

from __future__ import annotations

import itertools
import uuid
from collections.abc import Iterable

from .base import ShardError, ShardResult, ShardTask, run_for_shard

#: worker task states in which a task is still wanted (anything else: cancelled, released, gone)
_RUNNING_STATES = ("executing", "long-running")


# Our tasks babysit shard subprocesses, so on the LocalCluster we start, Dask's statistical
# profiler (a 10 ms sampler in every worker), work stealing and a frequent system monitor only
# take CPU from the shards; forked workers skip re-importing everything.
LOCAL_CLUSTER_CONFIG = {
    "distributed.worker.multiprocessing-method": "fork",
    "distributed.worker.profile.enabled": False,
    "distributed.scheduler.work-stealing": False,
    "distributed.admin.system-monitor.interval": "2s",
    "distributed.admin.tick.interval": "1s",
    # the same environment as the local engine (Dask would set MALLOC_TRIM_THRESHOLD_ and one
    # BLAS thread in its workers, which the shard processes inherit: about 5 % slower here)
    "distributed.nanny.pre-spawn-environ": {},
}


def run_on_worker(task: ShardTask) -> ShardResult | ShardError:
    """``run_for_shard`` as a Dask task: stops when the worker no longer runs this task."""
    from distributed import get_worker

    worker = get_worker()
    key = worker.get_current_task()

    def lost() -> bool:
        ts = worker.state.tasks.get(key)
        return ts is None or ts.state not in _RUNNING_STATES

    return run_for_shard(task, lost)


def run_dask(tasks: Iterable[ShardTask], scheduler: str | None = None, jobs: int = 1, on_result=None,
             on_start=None) -> list[ShardResult | ShardError]:
    """Run every task, one per worker thread at a time; ``on_start(task)`` is called as each is
    submitted, ``on_result(result)`` as each ends. An environment error (ShardError.environment)
    submits no further shard."""
    import dask
    from dask.distributed import Client, LocalCluster, as_completed

    results = []
    token = uuid.uuid4().hex[:12]
    with dask.config.set({} if scheduler else LOCAL_CLUSTER_CONFIG):
        cluster = None if scheduler else LocalCluster(n_workers=jobs, threads_per_worker=1, processes=True,
                                                     dashboard_address=None)
        client = Client(scheduler or cluster)
        try:
            # a greedy queue, as a process pool does: one shard per worker thread in flight, the
            # next submitted when one finishes (Dask would otherwise assign every shard up front,
            # and it cannot know their durations)
            slots = max(1, sum(w["nthreads"] for w in client.scheduler_info()["workers"].values()))
            queue = iter(tasks)

            def submit(t):
                if on_start:
                    on_start(t)
                return client.submit(run_on_worker, t, pure=False, key=f"shard-{t.name}-{token}")

            running = as_completed([submit(t) for t in itertools.islice(queue, slots)])
            for fut in running:
                r = fut.result()
                results.append(r)
                if on_result:
                    on_result(r)
                if isinstance(r, ShardError) and r.environment:
                    queue = iter(())
                nxt = next(queue, None)
                if nxt is not None:
                    running.add(submit(nxt))
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    return results
