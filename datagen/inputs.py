"""The inputs of one shard: characters and clips loaded once, clips retargeted once per
(character, clip), and the poses of every source and target built the same way wherever they
are needed (the shard builder and the audit). A glTF / FBX clip is sampled once per shard at
the frames its sources and targets use (plus frame 0, the retarget reference); a clip of the
character's own file (same bytes) is applied to its skeleton directly (``clips.clip_pose``).

Random streams: ``source_rng`` and ``pair_rng`` derive from (manifest seed, identity) only, so a
pose or a sample never depends on which worker builds it.
"""

from __future__ import annotations

import numpy as np

from .assets.motion import Pose
from .manifest import derive_rng
from .plan import PoseRef, SourceSpec


def source_rng(seed: int, split: str, source_id: str) -> np.random.Generator:
    """Generator of one source's pose augmentation and geometry samples."""
    return derive_rng(seed, "source", split, source_id)


def pair_rng(seed: int, pair_id: str) -> np.random.Generator:
    """Generator of one pair's target pose augmentation and target samples."""
    return derive_rng(seed, "pair", pair_id)


class ShardInputs:
    """Characters, clips and poses for a list of sources.

    sources : list[SourceSpec]; characters, motions : id -> path; pairs_cfg, motions_cfg : the
    manifest's [pairs] and [motions]; timer : optional ``pair.StageTimer`` (load_motion and
    retarget seconds); character_cache, motion_cache, skinner_cache : dicts shared across shards
    (optional).
    Failures raise: ``character`` an AssetError from the loader, ``pose`` a MotionError or
    RetargetError, so the caller can record the stage.
    """

    def __init__(self, sources: list[SourceSpec], characters: dict[str, str], motions: dict[str, str],
                 pairs_cfg: dict, motions_cfg: dict, strict_weights: bool = False, timer=None,
                 character_cache: dict | None = None, motion_cache: dict | None = None,
                 skinner_cache: dict | None = None):
        from .pair import StageTimer

        self.paths_c, self.paths_m = characters, motions
        self.cfg, self.motions_cfg, self.strict = pairs_cfg, motions_cfg, strict_weights
        self.timer = timer or StageTimer()
        self.characters = {} if character_cache is None else character_cache
        self.motions = {} if motion_cache is None else motion_cache
        self.skinners = {} if skinner_cache is None else skinner_cache
        self.needed: dict[tuple[str, str], set[int]] = {}  # frames per (character, clip)
        for s in sources:
            for ref in [s.source, *(p.target for p in s.pairs)]:
                if ref.motion != "rest":
                    self.needed.setdefault((s.character, ref.motion), set()).add(int(ref.frame))
        self.clip_frames: dict[str, set[int]] = {}  # frames per clip, over all characters
        for (_, clip), frames in self.needed.items():
            self.clip_frames.setdefault(clip, {0}).update(frames)
        self._poses: dict[tuple[str, str], tuple[list[int], Pose]] = {}

    def character(self, cid: str):
        """The loaded character ``cid`` (kept; a load error is kept and raised again), read through
        the machine's cache (``load_character(cache=True)``: a build's other shards skip the parse)."""
        from .assets.loader import load_character

        if cid not in self.characters:
            try:
                self.characters[cid] = load_character(self.paths_c[cid], strict=self.strict, cache=True)
            except Exception as e:
                self.characters[cid] = e
        c = self.characters[cid]
        if isinstance(c, Exception):
            raise c
        return c

    def skinner(self, cid: str, method: str):
        """The ``pair.Skinner`` of character ``cid`` with ``method`` ("lbs" / "dqs"), built once:
        its sparse operator depends on the mesh only, not on the pose; its bind-pose work (hidden
        faces, closed parts, simplified wrap input) goes through the machine's cache
        (``Skinner(cache=True)``), so it is computed once per machine, not once per shard."""
        from .pair import Skinner

        key = (cid, method)
        if key not in self.skinners:
            self.skinners[key] = Skinner(self.character(cid), method, cache=True)
        return self.skinners[key]

    def pose(self, cid: str, ref: PoseRef, rng: np.random.Generator) -> Pose:
        """One pose of ``ref`` on character ``cid`` (bind-pose deltas), with finger and twist
        augmentation drawn from ``rng`` as the manifest asks."""
        from .geometry.skinning import bind_local_matrices
        from .poses import apply_finger_pose, apply_twist, finger_pose, identity_pose, twist_pose

        c = self.character(cid)
        if ref.motion == "rest":
            pose = identity_pose(c.n_joints)
        else:
            key = (cid, ref.motion)
            if key not in self._poses:
                frames = sorted(self.needed[key])
                self._poses[key] = (frames, self._clip_poses(c, ref.motion, frames))
            frames, p = self._poses[key]
            i = frames.index(int(ref.frame))
            pose = Pose(p.rotations[i:i + 1].copy(), p.root_translation[i:i + 1].copy(),
                        None if p.local is None else p.local[i:i + 1].copy())
        if rng.random() < self.cfg["finger_prob"]:
            fingers = finger_pose(c, rng)
            if pose.local is not None and fingers:  # own clip: the fingers' pose replaces the clip's
                pose.local[0, list(fingers)] = bind_local_matrices(c)[list(fingers)]
            apply_finger_pose(pose, fingers)
        if self.cfg["twist_deg"] > 0:
            apply_twist(pose, twist_pose(c, rng, self.cfg["twist_deg"]))
        return pose

    def _clip_poses(self, c, mid: str, frames: list[int]) -> Pose:
        """Poses of clip ``mid`` at ``frames`` on character ``c``: BVH and other files' clips
        retargeted, the character's own clips applied directly. Motions come from the machine's
        clip cache (``clip_cache``: decoded once per machine) and retarget maps from the
        retarget cache (``retarget.retarget_map``), bit-identical to decoding and mapping here."""
        from .assets.clip_cache import load_bvh, load_samples
        from .assets.clips import clip_motion, clip_pose, is_clip_file, split_clip_ref
        from .assets.retarget import retarget

        cfg = self.motions_cfg
        joint_map, root = cfg["joint_map"] or None, cfg["root_translation"]
        path, selector = split_clip_ref(self.paths_m[mid])
        if not is_clip_file(path):
            if mid not in self.motions:
                with self.timer("load_motion"):
                    self.motions[mid] = load_bvh(path)
            with self.timer("retarget"):
                return retarget(self.motions[mid], c, frames=frames, joint_map=joint_map, root=root)
        want = tuple(sorted(self.clip_frames[mid]))
        if (mid, want) not in self.motions:
            with self.timer("load_motion"):
                self.motions[mid, want] = load_samples(path, selector, list(want), cfg.get("fps"))
        samples = self.motions[mid, want]
        sub = np.searchsorted(want, frames)  # positions of the frames among the sampled ones
        with self.timer("retarget"):
            if samples.file.sha256 == c.sha256:
                return clip_pose(c, samples.take(sub), root=root)
            return retarget(clip_motion(samples), c, frames=sub, joint_map=joint_map, root=root)
