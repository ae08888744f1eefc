"""Decoded motions in the machine's cache (``datagen.cache``, kind ``"clips"``): each motion file
is decoded once per machine, and every later shard builds its ``Motion`` or ``ClipSamples``
from the stored arrays, with no parse and no FBX child process.

Entries, keyed by the file's content digest (``cache.file_digest``), the decoder's fingerprint
(its modules' sources, numpy's version, the installed ufbx package's files, the constants that
shape the result) and the parameters:

- a BVH file: ``read_bvh``'s ``Motion`` (``_motion_arrays``);
- a glTF / FBX file: its ``ClipFile`` (clips, joints, rest; ``_file_arrays``): the listing
  ``clips.list_clips`` answers the planner from;
- a glTF / FBX clip at a sampling rate, per ``clips.CLIP_BLOCK_FRAMES``-frame block: the joint
  world transforms of the block's frames. A miss decodes ``clips.decode_frames`` (a clip of up to
  ``clips.CLIP_DECODE_ALL`` joint-frames whole, else the blocks asked for) in one decoder run,
  which also stores the listing.

What comes back is bit-identical to the decoders' own result (``read_bvh``, ``read_clip_file``,
``sample_clip`` at the same frames): arrays are stored as float64 and each frame's transforms
do not depend on the other frames sampled with it. Strings (joint names, channels, clip names)
go in a JSON ``meta`` array, since numpy string arrays drop trailing NULs. A file that cannot
be read is passed to its decoder, which raises what it raises without the cache.
"""

from __future__ import annotations

import functools
import importlib.util
import json
import os
from dataclasses import asdict
from pathlib import Path

import numpy as np

from .. import cache
from ..constants import CLIP_FPS, KEY_TIME_TOL
from .bvh import read_bvh
from .clips import CLIP_BLOCK_FRAMES, ClipFile, ClipInfo, ClipSamples, decode_frames, find_clip, sample_blocks
from .motion import Motion

KIND = "clips"
BVH_DECODER_MODULES = ("datagen.assets.bvh", "datagen.assets.clip_cache")
CLIP_DECODER_MODULES = ("datagen.assets.clips", "datagen.assets.clip_cache", "datagen.assets.gltf",
                        "datagen.assets.vrm", "datagen.assets.fbx", "datagen.assets.ufbx_scene", "datagen.assets.readers",
                        "datagen.geometry.transforms")
_BVH_SPEC = {"meta": ("u", (None,)), "parents": ("i", (None,)), "offsets": ("f", (None, 3)),
             "rotations": ("f", (None, None, 4)), "moved": ("i", (None,)),
             "moved_translations": ("f", (None, None, 3)), "frame_time": ("f", ()),
             "end_site_joints": ("i", (None,)), "end_site_offsets": ("f", (None, 3))}
_FILE_SPEC = {"meta": ("u", (None,)), "node_ids": ("i", (None,)), "parents": ("i", (None,)),
              "rest": ("f", (None, 4, 4))}


@functools.lru_cache(maxsize=None)
def bvh_decoder() -> str:
    """Key part naming the BVH decoder: its sources and numpy's version."""
    from ..fingerprint import fingerprint

    return cache.make_key(fingerprint(*BVH_DECODER_MODULES), np.__version__)


@functools.lru_cache(maxsize=None)
def clip_decoder() -> str:
    """Key part naming the glTF / FBX clip decoder: its sources, numpy's version, the installed
    ufbx package's files (``ufbx_digest``), and the constants its listing and frame times
    depend on."""
    from ..fingerprint import fingerprint

    return cache.make_key(fingerprint(*CLIP_DECODER_MODULES), np.__version__, ufbx_digest(), CLIP_FPS,
                          KEY_TIME_TOL, CLIP_BLOCK_FRAMES)


def ufbx_digest() -> str:
    """Digest of the files of the installed ufbx package (its native library included), found
    without importing it; "ufbx missing" when it is not installed."""
    spec = importlib.util.find_spec("ufbx")
    if spec is None or not spec.submodule_search_locations:
        return "ufbx missing"
    files = sorted(p for d in spec.submodule_search_locations for p in Path(d).iterdir() if p.is_file())
    return cache.make_key([(p.name, cache.file_digest(p)) for p in files])


# --- BVH -------------------------------------------------------------------------------------------
def load_bvh(path: str | os.PathLike) -> Motion:
    """``read_bvh(path)``, from the cache when the file's entry is there (stored otherwise)."""
    try:
        digest = cache.file_digest(path)
    except OSError:
        return read_bvh(path)  # its MotionError says why
    key = cache.make_key("bvh", digest, bvh_decoder())
    arrays = cache.fetch(KIND, key, lambda: _motion_arrays(read_bvh(path)), _BVH_SPEC)
    return _motion(arrays, Path(path), digest)


def _motion_arrays(m: Motion) -> dict[str, np.ndarray]:
    """A parsed BVH ``Motion`` -> entry arrays. Translations are kept only for the joints with
    position channels (the others' are their OFFSET in every frame)."""
    moved = np.array([j for j, ch in enumerate(m.channels) if any(c.endswith("position") for c in ch)],
                     dtype=np.int64)
    sites = sorted(m.end_sites)
    meta = {"names": list(m.joint_names), "channels": [list(c) for c in m.channels]}
    return {"meta": _json(meta), "parents": np.asarray(m.parents, dtype=np.int32), "offsets": m.offsets,
            "rotations": m.rotations, "moved": moved, "moved_translations": m.translations[:, moved],
            "frame_time": np.float64(m.frame_time), "end_site_joints": np.array(sites, dtype=np.int64),
            "end_site_offsets": np.array([m.end_sites[j] for j in sites], dtype=np.float64).reshape(-1, 3)}


def _motion(a: dict[str, np.ndarray], path: Path, digest: str) -> Motion:
    """Entry arrays -> the ``Motion`` ``read_bvh(path)`` returns."""
    meta = json.loads(bytes(a["meta"]))
    offsets = a["offsets"]
    translations = np.repeat(offsets[None], len(a["rotations"]), axis=0)  # (t, k, 3), as the parser builds it
    translations[:, a["moved"]] = a["moved_translations"]
    return Motion(name=path.stem, joint_names=meta["names"], parents=a["parents"], offsets=offsets,
                  rotations=a["rotations"], translations=translations, frame_time=float(a["frame_time"]),
                  channels=[tuple(c) for c in meta["channels"]],
                  end_sites={int(j): o for j, o in zip(a["end_site_joints"].tolist(), a["end_site_offsets"])},
                  source=str(path), sha256=digest)


# --- glTF / FBX ------------------------------------------------------------------------------------
def load_clip_file(path: str | os.PathLike) -> ClipFile:
    """``read_clip_file(path)``, from the cache when the file's entry is there (stored otherwise)."""
    from .clips import read_clip_file

    path = os.fspath(path)
    try:
        digest = cache.file_digest(path)
    except OSError:
        return read_clip_file(path)  # raises what the decoder raises for it
    got = cache.load(KIND, _file_key(digest))
    if got is not None and cache.conforms(got, _FILE_SPEC):
        return _clip_file(got, path, digest)
    file = read_clip_file(path)
    cache.store(KIND, _file_key(digest), _file_arrays(file))
    return file


def load_samples(path: str | os.PathLike, selector: str | None, frames, fps: float | None = None) -> ClipSamples:
    """``sample_clip(path, selector, frames=frames, fps=fps)`` from the cache: the blocks that hold
    ``frames`` (m,) int are loaded, and those missing decoded (``clips.sample_blocks``) and
    stored, with the file's listing when that is missing too. Raises what ``sample_clip`` raises."""
    from .clips import sample_clip

    path = os.fspath(path)
    frames = np.asarray(frames).reshape(-1)
    if frames.size and not np.issubdtype(frames.dtype, np.integer):
        raise ValueError(f"frames must be integers, got {frames[:8].tolist()}")
    frames = frames.astype(np.int64)
    try:
        digest = cache.file_digest(path)
    except OSError:
        return sample_clip(path, selector, frames=frames, fps=fps)  # raises what the decoder raises for it
    got = cache.load(KIND, _file_key(digest))
    if got is None or not cache.conforms(got, _FILE_SPEC):
        return _decode(path, digest, selector, frames, fps)
    file = _clip_file(got, path, digest)
    info = find_clip(file.clips, selector, path)
    times = info.frame_times(frames, fps)  # checks the frames
    k = len(file.joint_names)
    blocks = {}
    for b in np.unique(frames // CLIP_BLOCK_FRAMES).tolist():
        world = _load_block(digest, info, fps, b, k)
        if world is None:
            return _decode(path, digest, selector, frames, fps)
        blocks[b] = world
    return ClipSamples(file, info, info.rate(fps), times, _gather(blocks, frames, k))


def _decode(path: str, digest: str, selector: str | None, frames: np.ndarray, fps: float | None) -> ClipSamples:
    """Decode the blocks of ``frames`` (or the whole clip), store them and the listing, and return
    the samples at ``frames``."""
    file, decoded = sample_blocks(path, selector, frames, fps)
    cache.store(KIND, _file_key(digest), _file_arrays(file))
    info = decoded.clip
    n, k = info.n_frames(fps), len(file.joint_names)
    at = decode_frames(n, k, frames)  # (m,) the frames of decoded.world, increasing
    blocks = {}
    for b in np.unique(at // CLIP_BLOCK_FRAMES).tolist():
        lo, hi = np.searchsorted(at, [b * CLIP_BLOCK_FRAMES, min((b + 1) * CLIP_BLOCK_FRAMES, n)])
        blocks[b] = decoded.world[lo:hi]
        cache.store(KIND, _block_key(digest, info, fps, b), {"world": _affine_rows(blocks[b])})
    return ClipSamples(file, info, decoded.fps, info.frame_times(frames, fps), _gather(blocks, frames, k))


def _load_block(digest: str, info: ClipInfo, fps: float | None, b: int, k: int) -> np.ndarray | None:
    """Stored world transforms of block ``b`` (``_affine_rows``: (c, k, 3, 4) or (c, k, 4, 4)
    float64), None when its entry is missing or not of that shape."""
    got = cache.load(KIND, _block_key(digest, info, fps, b))
    c = min((b + 1) * CLIP_BLOCK_FRAMES, info.n_frames(fps)) - b * CLIP_BLOCK_FRAMES
    w = None if got is None or set(got) != {"world"} else got["world"]
    if w is None or w.dtype != np.float64 or w.shape not in ((c, k, 3, 4), (c, k, 4, 4)):
        return None
    return w


def _affine_rows(world: np.ndarray) -> np.ndarray:
    """(c, k, 4, 4) -> the top three rows (c, k, 3, 4) when every bottom row is exactly
    (0, 0, 0, 1) (``_gather`` puts it back), else the transforms unchanged."""
    return world[:, :, :3] if np.array_equal(world[:, :, 3], np.broadcast_to([0.0, 0.0, 0.0, 1.0],
                                                                            world.shape[:2] + (4,))) else world


def _gather(blocks: dict[int, np.ndarray], frames: np.ndarray, k: int) -> np.ndarray:
    """World transforms (m, k, 4, 4) float64 of ``frames`` (m,) from their blocks {block:
    (c, k, 3 or 4, 4)}; a block of three rows gets the bottom row (0, 0, 0, 1)."""
    out = np.empty((len(frames), k, 4, 4))
    out[:, :, 3] = (0.0, 0.0, 0.0, 1.0)
    for b, world in blocks.items():
        sel = frames // CLIP_BLOCK_FRAMES == b
        out[sel, :, :world.shape[2]] = world[frames[sel] - b * CLIP_BLOCK_FRAMES]
    return out


def _file_key(digest: str) -> str:
    return cache.make_key("clip-file", digest, clip_decoder())


def _block_key(digest: str, info: ClipInfo, fps: float | None, b: int) -> str:
    return cache.make_key("clip-block", digest, clip_decoder(), info.index, info.rate(fps), b)


def _file_arrays(f: ClipFile) -> dict[str, np.ndarray]:
    """A ``ClipFile`` -> entry arrays."""
    meta = {"format": f.format, "names": list(f.joint_names),
            "clips": [{k: v for k, v in asdict(c).items() if k != "source"} for c in f.clips]}
    return {"meta": _json(meta), "node_ids": np.asarray(f.node_ids, dtype=np.int64),
            "parents": np.asarray(f.parents, dtype=np.int32), "rest": np.asarray(f.rest, dtype=np.float64)}


def _clip_file(a: dict[str, np.ndarray], path: str, digest: str) -> ClipFile:
    """Entry arrays -> the ``ClipFile`` ``read_clip_file(path)`` returns."""
    meta = json.loads(bytes(a["meta"]))
    return ClipFile(source=path, sha256=digest, format=meta["format"],
                    clips=[ClipInfo(**c, source=path) for c in meta["clips"]], node_ids=a["node_ids"],
                    joint_names=meta["names"], parents=a["parents"], rest=a["rest"])


def _json(obj) -> np.ndarray:
    return np.frombuffer(json.dumps(obj).encode("utf-8"), dtype=np.uint8)
