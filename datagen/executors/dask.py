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
"""

from __future__ import annotations

import itertools

from .base import ShardResult, ShardTask, run_for_shard, split_completed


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


def run_dask(tasks: list[ShardTask], scheduler: str | None = None, jobs: int = 1, on_result=None
             ) -> list[ShardResult]:
    import dask
    from dask.distributed import Client, LocalCluster, as_completed

    results, todo = split_completed(tasks, on_result)
    if not todo:
        return results
    with dask.config.set({} if scheduler else LOCAL_CLUSTER_CONFIG):
        cluster = None if scheduler else LocalCluster(n_workers=jobs, threads_per_worker=1, processes=True,
                                                     dashboard_address=None)
        client = Client(scheduler or cluster)
        try:
            # a greedy queue, as a process pool does: one shard per worker thread in flight, the
            # next submitted when one finishes (Dask would otherwise assign every shard up front,
            # and it cannot know their durations)
            slots = max(1, sum(w["nthreads"] for w in client.scheduler_info()["workers"].values()))
            queue = iter(todo)

            def submit(t):
                return client.submit(run_for_shard, t, pure=False, key=f"shard-{t.name}")

            running = as_completed([submit(t) for t in itertools.islice(queue, slots)])
            for fut in running:
                r = fut.result()
                results.append(r)
                if on_result:
                    on_result(r)
                nxt = next(queue, None)
                if nxt is not None:
                    running.add(submit(nxt))
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    return results
