"""Shards cut by content, so that a grown collection keeps most of them.

A split's sources, character by character, are cut into runs of at most ``P =
pairs_per_shard`` pairs (a source is never split, a character that fits one shard is kept
whole). Where a run may end depends only on the run and what comes next, never on the position
in the whole list (content-defined chunking, as in rsync or FastCDC): once a run holds half the
maximum, it ends before a character of ``n_c`` pairs with probability ``min(1, 2 n_c / P)`` (a
hash of the character's name decides) or, inside a character too large for one shard, before a
source of ``k`` pairs with probability ``2 k / P``; it ends before whatever would overflow it. A character added or changed thus moves the cuts of its own neighbourhood only,
and a shard is named by its content (split and first source, ``shard_key``), not by its
position: the other shards keep their names and pairs, and a rerun skips them.
"""

from __future__ import annotations

import hashlib

from ..errors import ConfigError
from . import draw
from .specs import ShardSpec, SourceSpec


def shard_key(split: str, first: SourceSpec) -> str:
    """12 hex digits naming the shard that starts with source ``first``."""
    return hashlib.sha256(f"{split}\x1f{first.source_id}".encode()).hexdigest()[:12]


def cut_shards(split: str, sources: list[SourceSpec], per_shard: int) -> list[ShardSpec]:
    """One split's sources (grouped by character, in order) as content-defined shards."""
    per_char: dict[str, int] = {}
    for s in sources:
        per_char[s.character] = per_char.get(s.character, 0) + len(s.pairs)
    runs: list[list[SourceSpec]] = []
    count = 0
    for s in sources:
        if not runs or count and _ends_before(split, s, runs[-1][-1], count, per_char, per_shard):
            runs.append([])
            count = 0
        runs[-1].append(s)
        count += len(s.pairs)
    shards = [ShardSpec(split, shard_key(split, run[0]), run) for run in runs]
    names = [sh.key for sh in shards]
    if len(set(names)) != len(names):  # 48-bit names: ~1e-5 at 60,000 shards
        raise ConfigError(f"split {split!r}: two shards share a name; change [dataset] seed or pairs_per_shard")
    return shards


def _ends_before(split: str, s: SourceSpec, prev: SourceSpec, count: int, per_char: dict[str, int],
                 per_shard: int) -> bool:
    """Whether the current run (``count`` pairs, ending with ``prev``) ends before source ``s``."""
    k, n_c = len(s.pairs), per_char[s.character]
    low = max(1, per_shard // 2)
    if s.character != prev.character:  # a character that fits one shard is kept whole
        return count + n_c > per_shard or count >= low and _u(split, s.character) < 2.0 * n_c / per_shard
    if count + k > per_shard:
        return True
    return n_c > per_shard and count >= low and _u(split, s.source_id) < 2.0 * k / per_shard


def _u(split: str, name: str) -> float:
    return draw.hash64(0, "cut", split, name) / 2.0**64
