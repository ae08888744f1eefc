"""Plans: what a manifest builds, pair by pair and shard by shard, deterministically.

``make_plan(manifest)`` resolves the inputs (``collect``), draws each split's sources and their
targets (``sources``, with the keyed draws of ``draw``), and cuts them into content-named
shards (``shards``). Its cost grows with the pairs asked for, not with characters x clips: a
character draws its clips by rendezvous over the pool's hashes, clip lengths come from headers
or the clip cache, and a grown collection keeps most pair ids and shards (see ``sources`` and
``shards``). ``datagen plan`` is in ``cli``.
"""

from __future__ import annotations

from ..manifest import Manifest
from .collect import collect_inputs, ensure_procedural, procedural_dir
from .shards import cut_shards
from .sources import explicit_sources, split_members, split_sources
from .specs import REST, PairSpec, Plan, PoseRef, ShardSpec, SourceSpec

__all__ = ["REST", "PairSpec", "Plan", "PoseRef", "ShardSpec", "SourceSpec", "ensure_procedural", "make_plan",
           "procedural_dir"]


def make_plan(manifest: Manifest) -> Plan:
    """Resolve the inputs and enumerate every pair and shard, deterministically."""
    plan = collect_inputs(manifest)
    per_shard = manifest.shards["pairs_per_shard"]
    if manifest.pairs["explicit"] is not None:
        sources = explicit_sources(plan, manifest.pairs["explicit"])
        for split in dict.fromkeys(s.split for s in sources):
            plan.shards += cut_shards(split, [s for s in sources if s.split == split], per_shard)
        return plan
    for split, chars, clips in split_members(plan):
        plan.shards += cut_shards(split, split_sources(plan, split, chars, clips), per_shard)
    return plan
