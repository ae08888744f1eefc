"""The sources of each split, each with its targets.

Splits take their characters and clips by rule, in file order (``"rest"``: what earlier splits
did not hold out). Within a split a character uses the shared clips and its own; its own clips
and the others form two pools, and a source's targets come from its clip's pool.

Two ways to pick a character's source clips:

- **exhaustive** (``sources_per_character = 0``, the test protocol): every clip of its pool,
  targets drawn from the whole pool of the source's clip;
- **sampled** (``sources_per_character = N``): the character draws N clips by rendezvous
  (``draw.rendezvous``, slots keyed by (seed, character, slot)), and the targets of its sources
  come from those clips (or, with ``target_clips = T``, from T more slots drawn the same way in
  each pool). A clip added to the collection changes a character's draws only where it wins a
  slot: its fair share, so a character's pairs, and the shard that holds them, mostly stay.

Each drawn clip gives ``source_frames`` frames (``select_frames``, keyed by (character, clip));
a source is the rest pose instead with probability ``rest_source_prob``, and each
target with ``rest_target_prob``; every draw of a source comes from ``draw.uniforms`` of its
identity. ``max_sources`` keeps a split's N sources of lowest keyed hash (``draw.keep_lowest``).
"""

from __future__ import annotations

import bisect

import numpy as np

from ..errors import ConfigError
from . import draw
from .specs import REST, PairSpec, Plan, PoseRef, SourceSpec, pair_id


def split_members(plan: Plan) -> list[tuple[str, list[str], list[str]]]:
    """(split, its characters, its clips) in manifest order."""
    char_ids, clip_ids = list(plan.characters), list(plan.motions)
    taken_c: set[str] = set()
    taken_m: set[str] = set()
    out = []
    for split, rule in plan.manifest.splits.items():
        chars = _take(char_ids, rule["characters"], taken_c)
        clips = _take(clip_ids, rule["motions"], taken_m)
        taken_c.update(chars)
        taken_m.update(clips)
        out.append((split, chars, clips))
    return out


def _take(items: list[str], rule, taken: set[str]) -> list[str]:
    if rule == "rest":
        return [x for x in items if x not in taken]
    (k, v), = rule.items()
    if k == "first":
        return items[:v]
    if k == "last":
        return items[len(items) - v:] if v else []
    missing = [x for x in v if x not in items]
    if missing:
        raise ConfigError(f"split names not among the inputs: {missing}")
    chosen = set(v)
    return [x for x in items if x in chosen]


def own_clip_files(plan: Plan) -> dict[str, set[str]]:
    """character -> the clip ids of its own file (``own_clips`` only; empty otherwise)."""
    if not plan.manifest.motions["own_clips"]:
        return {}
    from ..assets.clips import split_clip_ref

    by_file: dict[str, set[str]] = {}
    for mid, ref in plan.motions.items():
        by_file.setdefault(split_clip_ref(ref)[0], set()).add(mid)
    return {c: by_file.get(path, set()) for c, path in plan.characters.items()}


class _Pool:
    """A split's clips as seen by one character: shared ones (hashed once) plus its own."""

    def __init__(self, plan: Plan, clips: list[str]):
        self.plan = plan
        self.shared = [x for x in clips if x not in plan.clip_owner]
        self.shared_hash = draw.hash64_array(0, self.shared, "clip")
        self.own: dict[str, list[str]] = {}
        for x in clips:
            if x in plan.clip_owner:
                self.own.setdefault(plan.clip_owner[x], []).append(x)
        self.own_files = own_clip_files(plan)

    def of(self, character: str) -> tuple[list[str], np.ndarray]:
        """The character's clips (sorted) and their hashes."""
        own = self.own.get(character, [])
        if not own:
            return self.shared, self.shared_hash
        mine = sorted(self.shared + own)
        return mine, draw.hash64_array(0, mine, "clip")

    def own_positions(self, character: str, mine: list[str]) -> np.ndarray:
        """Positions in ``mine`` (sorted) of the clips of the character's own file: (m,) int64."""
        own = self.own_files.get(character)
        if not own:
            return np.zeros(0, np.int64)
        pos = [bisect.bisect_left(mine, x) for x in own]
        return np.array(sorted(p for p, x in zip(pos, own) if p < len(mine) and mine[p] == x), np.int64)


def split_sources(plan: Plan, split: str, chars: list[str], clips: list[str]) -> list[SourceSpec]:
    """Every source of one split, character by character (sorted), each character's in draw order."""
    cfg = plan.manifest.pairs
    n_draw, n_target = cfg["sources_per_character"], cfg["target_clips"]
    seed = plan.manifest.seed
    pool = _Pool(plan, clips)
    sources: list[SourceSpec] = []
    for c in chars:
        mine, hashes = pool.of(c)
        own = np.zeros(len(mine), bool)
        own[pool.own_positions(c, mine)] = True
        if n_draw:
            keys = np.array([draw.hash64(seed, "source-slot", c, j) for j in range(n_draw)], np.uint64)
            drawn = draw.rendezvous(keys, hashes)
        else:
            drawn = np.arange(len(mine))
        by_clip: dict[str, list[SourceSpec]] = {}
        for is_own in (True, False):
            of_pool = drawn[own[drawn] == is_own]
            if not len(of_pool):
                continue
            if not n_draw:  # targets from the whole pool of the source's clip
                choices = np.flatnonzero(own == is_own)
            elif n_target:  # from the character's target slots in that pool
                in_pool = np.flatnonzero(own == is_own)
                keys = np.array([draw.hash64(seed, "target-slot", c, is_own, j) for j in range(n_target)], np.uint64)
                choices = in_pool[draw.rendezvous(keys, hashes[in_pool])]
            else:  # from the clips the character drew in that pool
                choices = of_pool
            names = [mine[i] for i in choices]
            for i in of_pool:
                by_clip[mine[i]] = _clip_sources(plan, split, c, mine[i], names)
        for i in drawn:  # draw order, whatever the pool
            sources += by_clip[mine[i]]
    seen: set[str] = set()
    unique = []
    for s in sources:  # a source appears once per split even when several clips drew the rest pose
        if s.source_id not in seen:
            seen.add(s.source_id)
            unique.append(s)
    limit = plan.manifest.splits[split]["max_sources"]
    if 0 <= limit < len(unique):
        keep = draw.keep_lowest(seed, [s.source_id for s in unique], limit, "subset", split)
        unique = [unique[i] for i in keep]
    return unique


def select_frames(n_frames: int, frames: dict, u: np.ndarray) -> np.ndarray:
    """Frame indices of a clip of ``n_frames`` frames by the manifest's ``source_frames``.

    ``mode="stride"``: ``count`` frames ``start, start + stride, ...`` (the test protocol: 4
    frames at stride 30), truncated at the clip end. ``mode="random"``: the ``count`` frames of
    lowest ``u`` ((n_frames,) float64 keyed uniforms), a uniform draw without replacement.
    Returns (m,) int64 sorted, m <= count.
    """
    if n_frames <= 0:
        return np.zeros(0, np.int64)
    count = frames["count"]
    if frames["mode"] == "stride":
        return np.arange(frames["start"], n_frames, max(frames["stride"], 1), dtype=np.int64)[:count]
    if count >= n_frames:
        return np.arange(n_frames, dtype=np.int64)
    return np.sort(np.argpartition(u, count)[:count]).astype(np.int64)


def _clip_sources(plan: Plan, split: str, character: str, clip: str, choices: list[str]) -> list[SourceSpec]:
    """The sources a character draws from one clip, each with its targets from ``choices``.

    Draws: the frames from ``uniforms(seed, "frames", character, clip)``; for the i-th frame,
    ``1 + 3 k`` uniforms of ``uniforms(seed, "source", character, clip)``: rest source or not,
    then per target rest or not, which of ``choices``, which frame.
    """
    m, cfg = plan.manifest, plan.manifest.pairs
    k, skin = cfg["targets_per_source"], cfg["skinning"]
    n = plan.motion_frames[clip]
    u_frames = draw.uniforms(m.seed, "frames", character, clip, n=n) if cfg["source_frames"]["mode"] == "random" \
        else None
    frames = select_frames(n, cfg["source_frames"], u_frames).tolist() or [0]  # a broken clip: one source, recorded
    u = draw.uniforms(m.seed, "source", character, clip, n=len(frames) * (1 + 3 * k)).reshape(len(frames), 1 + 3 * k)
    rest_source = (u[:, 0] < cfg["rest_source_prob"]).tolist()
    rest_target = (u[:, 1::3] < cfg["rest_target_prob"]) | (not choices)
    which = (u[:, 2::3] * len(choices)).astype(np.int64) if choices else np.zeros((len(frames), k), np.int64)
    lengths = np.maximum(np.array([plan.motion_frames[x] for x in choices] or [1]), 1)
    when = (u[:, 3::3] * lengths[which]).astype(np.int64)
    rest_target, which, when = rest_target.tolist(), which.tolist(), when.tolist()
    out = []
    for f, rest, r_t, w_t, f_t in zip(frames, rest_source, rest_target, which, when):
        src = REST if rest else PoseRef(clip, int(f))
        head = f"{character}|{src}|"
        pairs = []
        for i in range(k):
            tgt = REST if r_t[i] else PoseRef(choices[w_t[i]], f_t[i])
            pairs.append(PairSpec(f"{head}{tgt.motion}:{tgt.frame}|{skin}|{i}", split, character, src, tgt, i))
        out.append(SourceSpec(split, character, src, pairs))
    return out


def explicit_sources(plan: Plan, entries: list) -> list[SourceSpec]:
    """SourceSpecs of a resolved pair list, grouped by (split, character, source) in list order."""
    skin = plan.manifest.pairs["skinning"]
    groups: dict[tuple, SourceSpec] = {}
    for i, e in enumerate(entries):
        where = f"pairs.explicit[{i}]"
        try:
            src, tgt = PoseRef(str(e["source"]["motion"]), int(e["source"]["frame"])), \
                PoseRef(str(e["target"]["motion"]), int(e["target"]["frame"]))
            spec = PairSpec(str(e["pair_id"]), str(e["split"]), str(e["character"]), src, tgt, int(e["target_index"]))
        except (KeyError, TypeError, ValueError) as err:
            raise ConfigError(f"{where} must be {{pair_id, split, character, source = {{motion, frame}}, "
                              f"target = {{motion, frame}}, target_index}}: {err!r}") from None
        if spec.character not in plan.characters:
            raise ConfigError(f"{where}.character {spec.character!r} is not among the inputs")
        for ref in (src, tgt):
            if ref.motion != "rest" and ref.motion not in plan.motions:
                raise ConfigError(f"{where}: motion {ref.motion!r} is not among the inputs")
        want = pair_id(spec.character, src, tgt, skin, spec.target_index)
        if spec.pair_id != want:
            raise ConfigError(f"{where}.pair_id {spec.pair_id!r} does not match its fields ({want!r})")
        key = (spec.split, spec.character, src)
        groups.setdefault(key, SourceSpec(spec.split, spec.character, src, [])).pairs.append(spec)
    return list(groups.values())
