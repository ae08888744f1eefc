"""Engines that run shards: ``local`` (babysitter threads) and ``dask`` (dask.distributed).

Both call the one engine-agnostic ``base.run_for_shard``; nothing below this package imports an
engine.
"""
