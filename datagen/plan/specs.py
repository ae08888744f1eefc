"""What a plan is made of: poses, pairs, sources (a pose with its targets), shards, the plan."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field

from ..manifest import Manifest
from ..shards.writer import shard_key_name


# not frozen: a frozen dataclass's __init__ costs 4x, and a plan makes a million of these
@dataclass(slots=True, unsafe_hash=True)
class PoseRef:
    """A pose: a clip id and frame, or ``("rest", -1)`` for the bind pose."""

    motion: str
    frame: int

    def __str__(self) -> str:
        return f"{self.motion}:{self.frame}"


REST = PoseRef("rest", -1)


@dataclass(slots=True)
class PairSpec:
    """Everything that identifies one pair; its bytes depend on this, the manifest and the
    other targets built with its source (they share the source's normalized frame)."""

    pair_id: str
    split: str
    character: str
    source: PoseRef
    target: PoseRef
    target_index: int

    def record_ids(self) -> dict:
        """The identity fields of this pair's ``PairRecord``."""
        return {"pair_id": self.pair_id, "split": self.split, "character": self.character,
                "source_motion": self.source.motion, "source_frame": int(self.source.frame),
                "target_motion": self.target.motion, "target_frame": int(self.target.frame)}


def pair_id(character: str, source: PoseRef, target: PoseRef, skinning: str, index: int) -> str:
    """``<character>|<source>|<target>|<skinning>|<target index>``."""
    return f"{character}|{source}|{target}|{skinning}|{index}"


@dataclass(slots=True)
class SourceSpec:
    """One (character, source pose) with its targets: the unit computed once and reused."""

    split: str
    character: str
    source: PoseRef
    pairs: list[PairSpec]

    @property
    def source_id(self) -> str:
        return f"{self.character}|{self.source}"

    def to_dict(self) -> dict:
        """Plain data (what ``dataclasses.asdict`` gives, without its deep copies)."""
        src = {"motion": self.source.motion, "frame": self.source.frame}
        return {"split": self.split, "character": self.character, "source": src,
                "pairs": [{"pair_id": p.pair_id, "split": p.split, "character": p.character, "source": src,
                           "target": {"motion": p.target.motion, "frame": p.target.frame},
                           "target_index": p.target_index} for p in self.pairs]}

    @classmethod
    def from_dict(cls, d: dict) -> "SourceSpec":
        """Inverse of ``to_dict`` (tasks travel to workers as JSON)."""
        pairs = [PairSpec(p["pair_id"], p["split"], p["character"], PoseRef(**p["source"]), PoseRef(**p["target"]),
                          p["target_index"]) for p in d["pairs"]]
        return cls(d["split"], d["character"], PoseRef(**d["source"]), pairs)


@dataclass(slots=True)
class ShardSpec:
    """One shard: a split's run of sources, named by its content (``plan.shards.shard_key``)."""

    split: str
    key: str  # 12 hex digits
    sources: list[SourceSpec]

    @property
    def name(self) -> str:
        return f"{self.split}/{shard_key_name(self.key)}"

    @property
    def pair_ids(self) -> list[str]:
        return [p.pair_id for s in self.sources for p in s.pairs]

    @property
    def n_pairs(self) -> int:
        return sum(len(s.pairs) for s in self.sources)


@dataclass(slots=True)
class Plan:
    """What a manifest builds: inputs (id -> path), clip lengths, and shards in order."""

    manifest: Manifest
    characters: dict[str, str]
    motions: dict[str, str]
    motion_frames: dict[str, int]
    shards: list[ShardSpec] = field(default_factory=list)
    input_errors: dict[str, str] = field(default_factory=dict)  # id -> reason (unreadable at plan time)
    clip_owner: dict[str, str] = field(default_factory=dict)  # own clip id -> its character id
    empty_globs: list[tuple[str, str, str]] = field(default_factory=list)  # (section, glob, where) matching no input

    @property
    def manifest_hash(self) -> str:
        """Hash of the manifest text and the resolved inputs (ids, paths): stored in every shard."""
        blob = json.dumps({"manifest": self.manifest.text_sha256, "characters": self.characters,
                           "motions": self.motions}, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()

    @property
    def params_hash(self) -> str:
        """Hash of the manifest parameters a pair's bytes depend on (seed, ``[pairs]`` but the
        explicit list, ``[geometry]``, ``[eval]``, how clips are read and characters loaded), not
        of the inputs or how they are split and sharded: with a shard's pairs and input paths it
        says what the shard holds, so a grown collection keeps the shards it did not change."""
        m = self.manifest
        blob = json.dumps({"seed": m.seed, "pairs": {k: v for k, v in m.pairs.items() if k != "explicit"},
                           "geometry": m.geometry, "eval": m.eval,
                           "motions": {k: m.motions[k] for k in ("root_translation", "joint_map", "fps")},
                           "strict_weights": m.characters["strict_weights"]}, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()

    def pairs(self) -> list[PairSpec]:
        return [p for sh in self.shards for s in sh.sources for p in s.pairs]
