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

from .base import ShardResult, ShardTask, completed_result, run_for_shard


def run_dask(tasks: list[ShardTask], scheduler: str | None = None, jobs: int = 1, on_result=None
             ) -> list[ShardResult]:
    from dask.distributed import Client, LocalCluster, as_completed

    results, todo = [], []
    for t in tasks:
        done = completed_result(t)
        (todo.append(t) if done is None else results.append(done))
        if done is not None and on_result:
            on_result(done)
    if not todo:
        return results
    cluster = None
    if scheduler:
        client = Client(scheduler)
    else:
        cluster = LocalCluster(n_workers=jobs, threads_per_worker=1, processes=True, dashboard_address=None)
        client = Client(cluster)
    try:
        futures = client.map(run_for_shard, todo, pure=False, key=[f"shard-{t.name}" for t in todo])
        for fut in as_completed(futures):
            r = fut.result()
            results.append(r)
            if on_result:
                on_result(r)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return results
