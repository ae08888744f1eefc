"""Animation clips of glTF and FBX files: list them, sample them, turn them into poses.

A *clip* is one glTF ``animations[i]`` or one FBX take (animation stack). ``read_clip_file``
lists a file's clips (``ClipInfo``: name, time range, keys, animated nodes) and the skeleton
they move (``ClipFile``); ``sample_clip`` evaluates one clip at frames or times and returns the
world transforms of the skeleton's joints (``ClipSamples``). Two ways to use samples:

- ``clip_pose(character, samples)``: the character's **own** clip (same file bytes) applied to
  its skeleton directly, no retargeting. The pose carries the clip's joint transforms
  (``Pose.local``), so skinning reproduces the file's animation (what Blender shows).
- ``clip_motion(samples)``: a ``Motion`` for ``retarget`` onto other characters. Its zero pose
  (OFFSETs, identity rotations) is the file's scene-graph rest with every joint frame aligned
  to the world axes, as a BVH's; rotations are the joints' world rotations relative to that
  rest; scale is folded into the translations (positions are exact).

Clip ids and frames. A clip's ``ident`` is its name when that is non-empty, unique in the file
and not a decimal integer, else its index; ``FILE#IDENT`` names it and ``FILE#<index>`` works
for every clip. Frame ``i`` of a clip sampled at ``fps`` is clip time ``start + i / fps``, for
``i`` in ``0 .. floor(duration * fps)`` (``KEY_TIME_TOL`` of slack); the default ``fps`` is the
clip's own key rate (keys on a regular grid, e.g. 24 or 30 Hz; FBX: else the file's frame
rate), else ``CLIP_FPS``. A clip that animates no node transform (an empty FBX "Take 001", a
morph-only glTF animation) has ``keys == 0``.

glTF (own decoder, glTF 2.0 spec and its Appendix C): ``translation``, ``rotation``, ``scale``
channels; ``LINEAR`` (slerp along the shorter arc for rotations), ``STEP``, ``CUBICSPLINE``
(Hermite on the file's in/out tangents scaled by the key interval; rotations normalized after);
before the first and after the last key a channel holds that key's value. ``weights`` (morph)
channels, channels without a target node (extension pointers) and unknown paths are ignored
and counted in ``ClipInfo.ignored``. Joints are the skins' joint nodes (a file without skins:
the animated nodes and the mesh-less nodes below them); their world transforms are the scene
graph's, every ancestor included.

VRM (``vrm.py``): a .vrma file's joints are the nodes of its ``VRMC_vrm_animation`` humanoid map,
a .vrm file's its skins' joints; a joint that the file's humanoid map names is named by its VRM
1.0 bone (``hips``, ``leftUpperArm``, ...: the map travels with the names, through the clip
cache and into ``clip_motion``, and ``retarget.motion_declared`` reads it back), and a VRM 0.x
file's transforms are turned to face +Z, as the character reader turns the avatar.

FBX: ufbx evaluates the take (``evaluate_scene``: layers, inherit modes, pivots, the character
reader's unit and axis conversion, meters and +Y up) in the child process wrapper of the
character reader (``fbx._extract_in_child``; ``python -m datagen.assets.clips IN OUT REQUEST``).
A take spans its own time range (its keys' range when it states none). Joints are the bone
nodes and the skin clusters' nodes, as the character reader has them. A file with a skeleton
and no mesh is a valid clip source.

Untrusted input: accessor types and counts are checked (``gltf.read_accessor`` checks bytes),
key times must be finite and non-decreasing, values finite, rotation keys nonzero, a node and
path are animated once per animation, CUBICSPLINE has 3 outputs per key and 2 keys or more; a
clip longer than ``MAX_CLIP_FRAMES`` frames at its sampling rate is refused.

The machine's clip cache (``clip_cache``) keeps each file's listing and its clips' samples; a
miss decodes ``decode_frames``: a whole clip up to ``CLIP_DECODE_ALL`` joint-frames, else the
``CLIP_BLOCK_FRAMES``-frame blocks it was asked for. ``list_clips`` answers the planner from it.
"""

from __future__ import annotations

import json
import os
import re
import sys
import tempfile
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ..constants import CLIP_FPS, KEY_TIME_TOL, MAX_CLIP_FRAMES
from ..errors import AssetError, AssetFormatError, ConfigError, MotionError, RetargetError
from ..geometry.transforms import matrix_to_quat, matrix_to_trs, quat_to_matrix, trs_to_matrix
from .motion import Motion, Pose

# the readers (and the helpers they share) are imported where they are used: the FBX child
# process needs neither the glTF reader nor the weights module (scipy), only this module and ufbx

CLIP_EXTENSIONS = (".glb", ".gltf", ".fbx", ".vrm", ".vrma")
_TRS = {"translation": 3, "rotation": 4, "scale": 3}
_INTERPOLATIONS = ("LINEAR", "STEP", "CUBICSPLINE")
_INTEGER = re.compile(r"[0-9]+")
CLIP_BLOCK_FRAMES = 64        # frames per block of a clip's cached samples
CLIP_DECODE_ALL = 1_000_000   # joint-frames (~128 MB of transforms) up to which a miss decodes the whole clip


# --- what a file holds -------------------------------------------------------------------------
@dataclass(slots=True, eq=False)
class ClipInfo:
    """One clip of a file.

    Attributes
    ----------
    index : int
      Position in the file (glTF ``animations[index]``, FBX take order).
    name : str
      As in the file ("" when unnamed).
    ident : str
      What ``FILE#IDENT`` names it by (module docstring).
    start, end : float
      Clip seconds of its first and last key (FBX: the take's time range).
    keys : int
      Distinct key times over its node-transform channels (``KEY_TIME_TOL`` apart).
    joints : int
      Nodes whose transform it animates.
    key_rate : float or None
      Hz of the clip's own frames: the regular grid its keys sit on, else (FBX) the file's frame
      rate; None when neither is known.
    ignored : dict[str, int]
      Channels ignored, by kind (``"weights"``, ``"no_node"``, an unknown path).
    source : str
      The file.
    """

    index: int
    name: str
    ident: str
    start: float
    end: float
    keys: int
    joints: int
    key_rate: float | None = None
    ignored: dict = field(default_factory=dict)
    source: str = ""

    @property
    def duration(self) -> float:
        return self.end - self.start

    def rate(self, fps: float | None = None) -> float:
        """Sampling rate: ``fps`` when given, else the key rate, else ``CLIP_FPS``."""
        return float(fps) if fps else float(self.key_rate or CLIP_FPS)

    def n_frames(self, fps: float | None = None) -> int:
        """Frames at ``rate(fps)``; a ``MotionError`` past ``MAX_CLIP_FRAMES``."""
        n = float(np.floor((max(self.duration, 0.0) + KEY_TIME_TOL) * self.rate(fps))) + 1
        if not n <= MAX_CLIP_FRAMES:
            raise MotionError(self.source, f"clip {self.ident!r} lasts {self.duration:g} s: more than "
                                           f"{MAX_CLIP_FRAMES} frames at {self.rate(fps):g} fps")
        return int(n)

    def frame_times(self, frames, fps: float | None = None) -> np.ndarray:
        """frames (m,) int in ``0 .. n_frames(fps) - 1`` -> clip times (m,) float64."""
        f = np.asarray(frames).reshape(-1)
        n = self.n_frames(fps)
        if f.size and (not np.issubdtype(f.dtype, np.integer) or f.min() < 0 or f.max() >= n):
            raise MotionError(self.source, f"clip {self.ident!r} has frames 0..{n - 1} at {self.rate(fps):g} fps, "
                                           f"got {f[:8].tolist()}")
        return np.minimum(self.start + f.astype(np.float64) / self.rate(fps), max(self.end, self.start))


@dataclass(slots=True, eq=False)
class ClipFile:
    """The clips of one file and the skeleton they move.

    Attributes
    ----------
    source, sha256 : str
      The file and the hex digest of its bytes (``Character.sha256`` of the same file).
    format : str
      "glb", "gltf", "vrm", "vrma" or "fbx".
    clips : list[ClipInfo]
    node_ids : (k,) int64
      glTF node index / FBX element id of each joint (as ``Character.joint_nodes``).
    joint_names : list[str], length k
      Node names (``#<node id>`` when unnamed or shared).
    parents : (k,) int32
      Parent joint, -1 for roots; topologically ordered.
    rest : (k, 4, 4) float64
      Joint world transforms at the file's scene-graph rest (no animation).
    """

    source: str
    sha256: str
    format: str
    clips: list
    node_ids: np.ndarray
    joint_names: list
    parents: np.ndarray
    rest: np.ndarray


@dataclass(slots=True, eq=False)
class ClipSamples:
    """One clip evaluated at some times.

    file : ClipFile; clip : ClipInfo; fps : float (the rate frames were counted at);
    times : (t,) float64 clip seconds; world : (t, k, 4, 4) float64 joint world transforms.
    """

    file: ClipFile
    clip: ClipInfo
    fps: float
    times: np.ndarray
    world: np.ndarray

    def take(self, idx) -> "ClipSamples":
        """The samples at positions ``idx`` (m,) int."""
        idx = np.asarray(idx, dtype=np.int64).reshape(-1)
        return ClipSamples(self.file, self.clip, self.fps, self.times[idx], self.world[idx])


def split_clip_ref(ref: str) -> tuple[str, str | None]:
    """``FILE`` or ``FILE#CLIP`` -> (file, clip selector or None).

    ``FILE`` is the longest prefix before a ``#`` that is an existing file (file and clip names
    may hold ``#`` themselves); when none is, ``(ref, None)`` (the caller reports the file).
    """
    ref = os.fspath(ref)
    if os.path.isfile(ref) or "#" not in ref:
        return ref, None
    i = len(ref)
    while (i := ref.rfind("#", 0, i)) > 0:
        if os.path.isfile(ref[:i]):
            return ref[:i], ref[i + 1:]
    return ref, None


def is_clip_file(path: str) -> bool:
    """True for the extensions that hold clips besides BVH (.glb, .gltf, .fbx, .vrm, .vrma)."""
    return Path(path).suffix.lower() in CLIP_EXTENSIONS


def find_clip(clips: list[ClipInfo], selector: str | None, path) -> ClipInfo:
    """The clip ``selector`` names (ident, name or index); None: the first clip with keys."""
    if selector is None or selector == "":
        for c in clips:
            if c.keys:
                return c
        raise MotionError(path, f"no clip animates a node transform ({_listing(clips)})")
    if _INTEGER.fullmatch(selector) and int(selector) < len(clips):
        return clips[int(selector)]
    for c in clips:
        if selector in (c.ident, c.name):
            return c
    raise MotionError(path, f"no clip {selector!r}; the file has {_listing(clips)}")


def _listing(clips: list[ClipInfo]) -> str:
    if not clips:
        return "no clips"
    names = ", ".join(f"#{c.ident}" for c in clips[:12])
    return f"{len(clips)} clip(s): {names}{', ...' if len(clips) > 12 else ''}"


def merge_times(times) -> np.ndarray:
    """Sorted distinct key times (n,) float64, times closer than ``KEY_TIME_TOL`` merged."""
    t = np.unique(np.asarray(times, dtype=np.float64).reshape(-1))
    return t[np.concatenate([[True], np.diff(t) > KEY_TIME_TOL])] if len(t) else t


def key_rate(times) -> float | None:
    """Hz of the regular grid the key times sit on (each within ``KEY_TIME_TOL``), or None.

    A rate within 1e-4 of an integer is that integer (float32 key times of a 24 Hz clip)."""
    t = merge_times(times)
    if len(t) < 2:
        return None
    step = float(np.diff(t).min())
    off = (t - t[0]) / step
    if float(np.abs(off - np.round(off)).max()) * step > KEY_TIME_TOL:
        return None
    rate = 1.0 / step
    near = round(rate)
    return float(near) if near > 0 and abs(rate - near) <= 1e-4 * rate else rate


def _idents(names: list[str]) -> list[str]:
    count = Counter(names)
    return [n if n and count[n] == 1 and not _INTEGER.fullmatch(n) else str(i) for i, n in enumerate(names)]


def _infos(names, starts, ends, key_times, joints, ignored, source: str) -> list[ClipInfo]:
    out = []
    for i, (name, ident) in enumerate(zip(names, _idents(names))):
        out.append(ClipInfo(index=i, name=name, ident=ident, start=float(starts[i]), end=float(ends[i]),
                            keys=int(len(merge_times(key_times[i]))), joints=int(joints[i]),
                            key_rate=key_rate(key_times[i]), ignored=dict(ignored[i]), source=source))
    return out


# --- public entry points ---------------------------------------------------------------------------
def read_clip_file(path: str | os.PathLike) -> ClipFile:
    """The clips of a .glb / .gltf / .vrm / .vrma / .fbx file and its skeleton (no sampling)."""
    return _read(os.fspath(path), None)[0]


def sample_clip(path: str | os.PathLike, selector: str | None = None, frames=None, times=None,
                fps: float | None = None) -> ClipSamples:
    """Evaluate clip ``selector`` (``find_clip``) of a .glb / .gltf / .vrm / .vrma / .fbx file.

    frames : (m,) int frames at ``fps`` (default the clip's rate), or times : (m,) float clip
    seconds (exactly one of the two). Returns ``ClipSamples`` with world (m, k, 4, 4).
    """
    if (frames is None) == (times is None):
        raise ValueError("sample_clip needs exactly one of frames and times")
    if frames is not None:
        frames = np.asarray(frames).reshape(-1)
        if frames.size and not np.issubdtype(frames.dtype, np.integer):
            raise ValueError(f"frames must be integers, got {frames[:8].tolist()}")
    else:
        times = np.asarray(times, dtype=np.float64).reshape(-1)
        if not np.all(np.isfinite(times)):
            raise ValueError(f"times must be finite, got {times[:8].tolist()}")
    request = {"clip": selector, "frames": None if frames is None else frames.tolist(),
               "times": None if times is None else times.tolist(), "fps": fps, "blocks": False}
    return _read(os.fspath(path), request)[1]


def sample_blocks(path: str | os.PathLike, selector: str | None, frames, fps: float | None = None
                  ) -> tuple[ClipFile, ClipSamples]:
    """The file's clips and the samples of clip ``selector`` at ``decode_frames`` of ``frames``
    (m,) int (checked as ``sample_clip`` checks them): what the clip cache stores on a miss."""
    frames = np.asarray(frames, dtype=np.int64).reshape(-1)
    request = {"clip": selector, "frames": frames.tolist(), "times": None, "fps": fps, "blocks": True}
    return _read(os.fspath(path), request)


def decode_frames(n_frames: int, n_joints: int, frames) -> np.ndarray:
    """Frames a clip cache miss decodes -> (m,) int64, increasing: all ``n_frames`` when
    ``n_frames * n_joints <= CLIP_DECODE_ALL``, else every frame of each ``CLIP_BLOCK_FRAMES``
    block (``frame // CLIP_BLOCK_FRAMES``) that holds one of ``frames`` (m,) int."""
    if n_frames * n_joints <= CLIP_DECODE_ALL:
        return np.arange(n_frames, dtype=np.int64)
    blocks = np.unique(np.asarray(frames, dtype=np.int64) // CLIP_BLOCK_FRAMES)
    return np.concatenate([np.arange(b * CLIP_BLOCK_FRAMES, min((b + 1) * CLIP_BLOCK_FRAMES, n_frames))
                           for b in blocks.tolist()] or [np.zeros(0, dtype=np.int64)])


def list_clips(path: str | os.PathLike, fps: float | None = None) -> list[tuple[str, int]]:
    """(ident, frames at ``fps``) of each clip of a .glb / .gltf / .vrm / .vrma / .fbx file that moves a node
    (``ClipInfo.keys``), in file order, from the clip cache (decoded and stored on a miss).
    Raises what ``read_clip_file`` raises for a bad file, and ``ClipInfo.n_frames``'s
    ``MotionError`` for a clip past ``MAX_CLIP_FRAMES``."""
    from .clip_cache import load_clip_file

    return [(c.ident, c.n_frames(fps)) for c in load_clip_file(path).clips if c.keys]


def _read(path: str, request: dict | None) -> tuple[ClipFile, ClipSamples | None]:
    ext = Path(path).suffix.lower()
    if ext == ".fbx":
        return _read_fbx(path, request)
    if ext in (".glb", ".gltf", ".vrm", ".vrma"):
        try:
            return _read_gltf(path, request)
        except (TypeError, KeyError, AttributeError, IndexError, ValueError) as e:
            raise AssetFormatError(path, f"malformed glTF animation ({type(e).__name__}: {e})") from e
    raise AssetFormatError(path, f"clips come from {', '.join(CLIP_EXTENSIONS)} files, not "
                                 f"{ext or 'extension-less'} ones")


def _request_times(info: ClipInfo, request: dict, n_joints: int) -> tuple[float, np.ndarray]:
    fps = info.rate(request["fps"])
    if request["times"] is not None:
        return fps, np.asarray(request["times"], dtype=np.float64)
    frames = np.asarray(request["frames"], dtype=np.int64)
    times = info.frame_times(frames, request["fps"])  # checks the frames
    if not request["blocks"]:
        return fps, times
    return fps, info.frame_times(decode_frames(info.n_frames(request["fps"]), n_joints, frames), request["fps"])


# --- glTF ------------------------------------------------------------------------------------------
@dataclass(slots=True, eq=False)
class _Channel:
    node: int
    path: str            # translation | rotation | scale
    interpolation: str   # LINEAR | STEP | CUBICSPLINE
    times: np.ndarray    # (n,) float64 non-decreasing
    values: np.ndarray   # (n, c), CUBICSPLINE (n, 3, c): in-tangent, value, out-tangent; quaternions w first


def _read_gltf(path: str, request: dict | None) -> tuple[ClipFile, ClipSamples | None]:
    from .gltf import _joint_names, open_gltf
    from .readers import joint_at_or_above

    sha, binary, doc, bufs, nodes, parent, order, local = open_gltf(path)
    ext = Path(path).suffix.lower()
    vrm_spec, bones, fmt = None, {}, "glb" if binary else "gltf"
    if ext in (".vrm", ".vrma"):
        from .vrm import file_bones

        vrm_spec, bones = file_bones(doc, path)  # {bone: node}
        fmt = ext[1:]
    anims = doc.get("animations", [])
    if not isinstance(anims, list):
        raise AssetFormatError(path, "'animations' is not a list")
    decoded = [_gltf_animation(doc, bufs, ai, a, len(nodes), path) for ai, a in enumerate(anims)]

    if ext == ".vrma":  # the humanoid's nodes (expression and look-at nodes are no joints)
        if not bones:
            raise MotionError(path, "no skeleton: the VRMA's humanoid.humanBones names no bone")
        jset = set(bones.values())
    else:
        jset = _gltf_joint_nodes(doc, nodes, parent, order, decoded, path)
    jnodes = [i for i in order if i in jset]
    jindex = {nd: j for j, nd in enumerate(jnodes)}
    parents = np.array([jindex.get(joint_at_or_above(parent[nd], parent, jindex)[0], -1) for nd in jnodes],
                       dtype=np.int32)
    turn = _vrm_turn(ext, vrm_spec)
    rest_all = _world(local, parent, order, {}, jnodes, None)  # (1, k, 4, 4)
    if turn is not None:
        rest_all = turn @ rest_all
    names = [a.get("name") if isinstance(a.get("name"), str) else "" for a in anims]
    trs = [chans for chans, _ in decoded]  # each animation's translation / rotation / scale channels
    infos = _infos(names, [min((c.times[0] for c in ch), default=0.0) for ch in trs],
                   [max((c.times[-1] for c in ch), default=0.0) for ch in trs],
                   [np.concatenate([c.times for c in ch]) if ch else np.zeros(0) for ch in trs],
                   [len({c.node for c in ch}) for ch in trs], [ign for _, ign in decoded], path)
    file = ClipFile(source=path, sha256=sha, format=fmt, clips=infos, node_ids=np.asarray(jnodes, dtype=np.int64),
                    joint_names=_vrm_names(_joint_names(nodes, jnodes), jnodes, bones, vrm_spec),
                    parents=parents, rest=rest_all[0])
    if request is None:
        return file, None
    info = find_clip(infos, request["clip"], path)
    fps, times = _request_times(info, request, len(jnodes))
    channels = {(c.node, c.path): c for c in trs[info.index]}
    world = _world(local, parent, order, {i: _node_trs(nodes[i], local[i]) for i, _ in channels},
                   jnodes, (channels, times))
    if turn is not None:
        world = turn @ world
    if not np.all(np.isfinite(world)):
        raise MotionError(path, f"clip {info.ident!r} evaluates to NaN or inf joint transforms")
    return file, ClipSamples(file, info, fps, times, world)


def _vrm_turn(ext: str, spec: str | None) -> np.ndarray | None:
    """The turn a .vrm file's transforms get (a VRM 0.x avatar is read facing +Z, as the character
    reader turns it: ``vrm.TURN_0X``), None for every other file (.vrma clips face +Z)."""
    if ext == ".vrm" and spec == "0.x":
        from .vrm import TURN_0X

        return TURN_0X
    return None


def _vrm_names(names: list[str], jnodes: list[int], bones: dict[str, int], spec: str | None) -> list[str]:
    """Joint names of a .vrm / .vrma clip file: a humanoid bone's joint is named by its VRM 1.0
    bone (``vrm.bone_1_0``: the file's humanoid map travels with the names, through the clip cache
    and into ``clip_motion``); another joint whose name is a bone name gets ``#<node>``."""
    if not bones:
        return names
    from .vrm import bone_1_0

    by_node = {node: bone_1_0(bone, spec) for bone, node in bones.items()}
    taken = set(by_node.values())
    return [by_node.get(nd, f"#{nd}" if n in taken else n) for n, nd in zip(names, jnodes)]


def _gltf_animation(doc, bufs, ai: int, anim, n_nodes: int, path: str) -> tuple[list[_Channel], Counter]:
    """Decode ``animations[ai]`` -> (its TRS channels, ignored channel counts)."""
    from .gltf import _get

    where = f"animations[{ai}]"
    if not isinstance(anim, dict):
        raise AssetFormatError(path, f"{where} is not an object")
    samplers, channels = anim.get("samplers", []), anim.get("channels", [])
    if not isinstance(samplers, list) or not isinstance(channels, list):
        raise AssetFormatError(path, f"{where}.samplers / .channels must be lists")
    decoded: dict[int, tuple] = {}
    out, ignored, seen = [], Counter(), set()
    for ci, ch in enumerate(channels):
        w = f"{where}.channels[{ci}]"
        if not isinstance(ch, dict) or not isinstance(ch.get("target"), dict):
            raise AssetFormatError(path, f"{w} is not an object with a 'target'")
        node, kind = ch["target"].get("node"), ch["target"].get("path")
        if node is None:
            ignored["no_node"] += 1
            continue
        if kind not in _TRS:
            ignored[str(kind)] += 1
            continue
        if not isinstance(node, int) or isinstance(node, bool) or not 0 <= node < n_nodes:
            raise AssetFormatError(path, f"{w}.target.node is {node!r}; the file has {n_nodes} nodes")
        if (node, kind) in seen:
            raise AssetFormatError(path, f"{w} animates nodes[{node}].{kind} a second time; glTF allows one "
                                         "channel per node and path in an animation")
        seen.add((node, kind))
        si = ch.get("sampler")
        if si not in decoded:
            sampler = _get(anim, "samplers", si, path, w)
            decoded[si] = _gltf_sampler(doc, bufs, f"{where}.samplers[{si!r}]", sampler, path)
        interp, times, raw = decoded[si]
        out.append(_Channel(node, kind, interp, times, _channel_values(interp, times, raw, kind, w, path)))
    return out, ignored


def _gltf_sampler(doc, bufs, where: str, s: dict, path: str) -> tuple[str, np.ndarray, np.ndarray]:
    """(interpolation, key times (n,) float64, raw outputs (m, c) float64) of one sampler."""
    from .gltf import read_accessor

    interp = s.get("interpolation", "LINEAR")
    if interp not in _INTERPOLATIONS:
        raise AssetFormatError(path, f"{where}.interpolation is {interp!r}; expected one of "
                                     f"{', '.join(_INTERPOLATIONS)}")
    accessors = doc.get("accessors", [])
    ai = s.get("input")
    if not isinstance(ai, int) or not 0 <= ai < len(accessors) or not isinstance(accessors[ai], dict):
        raise AssetFormatError(path, f"{where}.input is {ai!r}; the file has {len(accessors)} accessors")
    if accessors[ai].get("componentType") != 5126 or accessors[ai].get("type") != "SCALAR":
        raise AssetFormatError(path, f"{where}.input must be a FLOAT SCALAR accessor (key times in seconds)")
    times = read_accessor(doc, bufs, ai, path, f"{where} input")[:, 0]
    if len(times) == 0:
        raise AssetFormatError(path, f"{where} has no keys")
    if not np.all(np.isfinite(times)):
        raise AssetFormatError(path, f"{where} has NaN or infinite key times")
    back = np.flatnonzero(np.diff(times) < 0)
    if len(back):
        i = int(back[0]) + 1
        raise AssetFormatError(path, f"{where} key times decrease at key {i} ({times[i]:g} after {times[i - 1]:g}); "
                                     "expected increasing times")
    values = read_accessor(doc, bufs, s.get("output"), path, f"{where} output")
    if not np.issubdtype(values.dtype, np.floating):
        raise AssetFormatError(path, f"{where}.output holds integers that are not normalized; expected FLOAT or "
                                     "normalized integers")
    if not np.all(np.isfinite(values)):
        raise AssetFormatError(path, f"{where}.output has NaN or infinite values")
    if interp == "CUBICSPLINE" and len(times) < 2:
        raise AssetFormatError(path, f"{where} is CUBICSPLINE with {len(times)} key; the spec needs 2 or more")
    return interp, times, values


def _channel_values(interp: str, times: np.ndarray, raw: np.ndarray, kind: str, where: str, path: str) -> np.ndarray:
    """Sampler outputs -> the channel's values: (n, c), or (n, 3, c) for CUBICSPLINE; w-first quaternions."""
    n, c = len(times), _TRS[kind]
    per = 3 if interp == "CUBICSPLINE" else 1
    if raw.shape != (per * n, c):
        raise AssetFormatError(path, f"{where} ({kind}, {interp}) has {raw.shape[0]} outputs of {raw.shape[1]} "
                                     f"components; expected {per * n} of {c} for its {n} keys")
    v = raw.reshape(n, per, c) if per == 3 else raw.copy()
    if kind == "rotation":
        v = v[..., [3, 0, 1, 2]]  # glTF xyzw -> w first
        keys = v[:, 1] if per == 3 else v
        norm = np.linalg.norm(keys, axis=-1)
        if (norm < 1e-12).any():
            raise AssetFormatError(path, f"{where} has a zero rotation quaternion at key "
                                         f"{int(np.argmax(norm < 1e-12))}")
        if per == 1:  # LINEAR / STEP: unit keys (CUBICSPLINE normalizes its result, as the spec says)
            v = v / norm[:, None]
    return v


def _gltf_joint_nodes(doc, nodes, parent, order, decoded, path) -> set[int]:
    """The skins' joint nodes; without skins the animated nodes and the mesh-less nodes below them."""
    skins = doc.get("skins", [])
    if not isinstance(skins, list):
        raise AssetFormatError(path, "'skins' is not a list")
    joints: set[int] = set()
    for s, sk in enumerate(skins):
        js = sk.get("joints") if isinstance(sk, dict) else None
        if not isinstance(js, list) or not all(isinstance(j, int) and 0 <= j < len(nodes) for j in js):
            raise AssetFormatError(path, f"skins[{s}].joints is not a list of node indices < {len(nodes)}")
        joints.update(js)
    if not joints:
        joints = {c.node for chans, _ in decoded for c in chans}
        for i in order:
            if parent[i] in joints and "mesh" not in nodes[i] and "camera" not in nodes[i]:
                joints.add(i)
    if not joints:
        raise MotionError(path, "no skeleton: the file has no skins and its animations move no node")
    return joints


def _node_trs(node: dict, local: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rest TRS of a node (t (3,), q (4,) w first, s (3,)); a ``matrix`` node decomposed."""
    if "matrix" in node:
        with np.errstate(divide="ignore", invalid="ignore"):  # matrix_to_quat's unused branches
            return matrix_to_trs(local)
    x, y, z, w = node.get("rotation", [0, 0, 0, 1])
    q = np.array([w, x, y, z], dtype=np.float64)
    return (np.asarray(node.get("translation", [0, 0, 0]), dtype=np.float64), q / np.linalg.norm(q),
            np.asarray(node.get("scale", [1, 1, 1]), dtype=np.float64))


def _world(local: np.ndarray, parent: np.ndarray, order: list[int], rest_trs: dict, jnodes: list[int],
           anim) -> np.ndarray:
    """Joint world transforms -> (t, k, 4, 4) float64 (t = 1 at rest).

    local : (N, 4, 4) rest locals; anim : None (rest) or (channels {(node, path): _Channel},
    times (t,)), with rest_trs {node: (t, q, s)} for the animated nodes. Only the joints and
    their ancestors are composed.
    """
    need: set[int] = set()
    for nd in jnodes:
        while nd >= 0 and nd not in need:
            need.add(nd)
            nd = int(parent[nd])
    channels, times = anim if anim is not None else ({}, np.zeros(1))
    world: dict[int, np.ndarray] = {}
    for i in order:
        if i not in need:
            continue
        if i in rest_trs:
            t, q, s = (evaluate_channel(channels[i, kind], times) if (i, kind) in channels else rest[None]
                       for kind, rest in zip(_TRS, rest_trs[i]))
            m = trs_to_matrix(t, q, s)  # (t, 4, 4)
        else:
            m = local[i]
        world[i] = m if parent[i] < 0 else world[int(parent[i])] @ m
    return np.stack([np.broadcast_to(world[nd], (len(times), 4, 4)) for nd in jnodes], axis=1)


def evaluate_channel(ch: _Channel, t: np.ndarray) -> np.ndarray:
    """Channel value at clip times t (T,) -> (T, c) float64 (glTF 2.0 Appendix C).

    Held at the first / last key outside the key range; quaternions come back unit."""
    t = np.asarray(t, dtype=np.float64)
    times, n = ch.times, len(ch.times)
    cubic = ch.interpolation == "CUBICSPLINE"
    vals = ch.values[:, 1] if cubic else ch.values  # (n, c) key values
    rot = ch.path == "rotation"
    after = np.searchsorted(times, t, side="right")  # (T,) keys at or before t
    if ch.interpolation == "STEP" or n == 1:
        return vals[np.clip(after - 1, 0, n - 1)].copy()
    k = np.clip(after - 1, 0, n - 2)  # (T,) segment start
    td = times[k + 1] - times[k]  # (T,)
    s = np.clip((t - times[k]) / np.where(td > 0, td, 1.0), 0.0, 1.0)[:, None]  # (T, 1)
    s = np.where((td > 0)[:, None], s, 1.0)
    if cubic:
        s2, s3 = s * s, s * s * s
        out = ((2 * s3 - 3 * s2 + 1) * vals[k] + td[:, None] * (s3 - 2 * s2 + s) * ch.values[k, 2]
               + (3 * s2 - 2 * s3) * vals[k + 1] + td[:, None] * (s3 - s2) * ch.values[k + 1, 0])
        return _unit(out) if rot else out
    if rot:
        return slerp(vals[k], vals[k + 1], s[:, 0])
    return (1.0 - s) * vals[k] + s * vals[k + 1]


def slerp(a: np.ndarray, b: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Spherical linear interpolation along the shorter arc (glTF Appendix C).

    a, b : (T, 4) unit quaternions (any component order); s : (T,) in [0, 1] -> (T, 4) unit."""
    d = np.sum(a * b, axis=-1)
    sign = np.where(d < 0, -1.0, 1.0)
    theta = np.arccos(np.clip(np.abs(d), 0.0, 1.0))  # (T,)
    small = theta < 1e-6  # nearly equal keys: normalized lerp
    sin = np.where(small, 1.0, np.sin(theta))
    wa = np.where(small, 1.0 - s, np.sin((1.0 - s) * theta) / sin)
    wb = np.where(small, s, np.sin(s * theta) / sin) * sign
    return _unit(wa[:, None] * a + wb[:, None] * b)


def _unit(q: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if (norm < 1e-12).any():
        raise MotionError(None, "a rotation channel evaluates to a zero quaternion")
    return q / norm


# --- FBX -------------------------------------------------------------------------------------------
def _read_fbx(path: str, request: dict | None) -> tuple[ClipFile, ClipSamples | None]:
    from .fbx import _extract_in_child, _unique, looks_like_fbx
    from .readers import read_asset

    data, sha = read_asset(path)
    if not looks_like_fbx(data[:65536]):
        raise AssetFormatError(path, "not an FBX file (no 'Kaydara FBX Binary' magic and no ASCII FBX header)")
    del data
    with tempfile.TemporaryDirectory(prefix="datagen-clip-") as tmp:
        req = os.path.join(tmp, "request.json")
        Path(req).write_text(json.dumps(request))
        raw = _extract_in_child(path, module="datagen.assets.clips", args=(req,))
    meta = json.loads(bytes(raw["meta"]).decode("utf-8"))
    if "error" in meta:  # the child's MotionError (an unknown clip, a bad frame)
        raise MotionError(path, meta["error"])
    infos = [ClipInfo(**{**c, "source": path}) for c in meta["clips"]]
    ids = raw["node_ids"].astype(np.int64)
    file = ClipFile(source=path, sha256=sha, format="fbx", clips=infos, node_ids=ids,
                    joint_names=_unique(list(meta["names"]), ids.tolist()), parents=raw["parents"].astype(np.int32),
                    rest=raw["rest"])
    if request is None:
        return file, None
    info = infos[int(meta["clip"])]
    return file, ClipSamples(file, info, float(meta["fps"]), raw["times"], raw["world"])


_FBX_TRANSFORM_PROPS = ("Lcl Translation", "Lcl Rotation", "Lcl Scaling")


def _child_main(src: str, out: str, request_file: str) -> None:  # pragma: no cover - runs in the child
    import ufbx

    from .ufbx_scene import open_scene

    def m44(m) -> list:  # ufbx Matrix (4 columns) -> rows of a 4x4
        c = (m.c0, m.c1, m.c2, m.c3)
        return [[v.x for v in c], [v.y for v in c], [v.z for v in c], [0.0, 0.0, 0.0, 1.0]]

    request = json.loads(Path(request_file).read_text())
    scene, keep, items = open_scene(src, ignore_animation=False)  # keep: every ufbx object until os._exit
    nodes = items(scene.nodes)
    index = {n.element_id: i for i, n in enumerate(nodes)}
    parent = np.full(len(nodes), -1, np.int64)
    joint = np.zeros(len(nodes), bool)
    for i, n in enumerate(nodes):
        p = n.parent
        keep.append(p)
        parent[i] = index[p.element_id] if p is not None else -1
        joint[i] = n.attrib_type == ufbx.ElementType.BONE
    for deformer in items(scene.skin_deformers):
        for c in items(deformer.clusters):
            b = c.bone_node
            keep.append(b)
            if b is not None:
                joint[index[b.element_id]] = True
    order = _tree_order(parent)
    jnodes = [i for i in order if joint[i]]
    jindex = {nd: j for j, nd in enumerate(jnodes)}
    parents = []
    for nd in jnodes:
        a = int(parent[nd])
        while a >= 0 and a not in jindex:
            a = int(parent[a])
        parents.append(jindex.get(a, -1))
    ids = [nodes[i].element_id for i in jnodes]
    rest = np.array([m44(nodes[i].node_to_world) for i in jnodes], dtype=np.float64).reshape(-1, 4, 4)

    stacks = items(scene.anim_stacks)
    names, starts, ends, key_times, animated = [], [], [], [], []
    for s in stacks:
        names.append(s.name)
        starts.append(s.time_begin)
        ends.append(s.time_end)
        times, moved = [], set()
        for layer in items(s.layers):
            for prop in items(layer.anim_props):
                el = prop.element
                keep.append(el)
                if el is None or el.element_id not in index or prop.prop_name not in _FBX_TRANSFORM_PROPS:
                    continue
                value = prop.anim_value
                keep.append(value)
                before = len(times)
                for curve in items(value.curves):
                    if curve is not None:
                        times.extend(k.time for k in items(curve.keyframes))
                if len(times) > before:
                    moved.add(el.element_id)
        key_times.append(np.asarray(times, dtype=np.float64))
        animated.append(len(moved))
        if ends[-1] <= starts[-1] and len(times):  # no time range in the take: its keys' range
            starts[-1], ends[-1] = min(times), max(times)
    meta = {"names": [nodes[i].name for i in jnodes]}
    res = {"node_ids": np.asarray(ids, np.int64), "parents": np.asarray(parents, np.int32), "rest": rest}
    try:
        if not jnodes:
            raise MotionError(src, "no skeleton: the FBX has no bone nodes")
        if not np.all(np.isfinite(rest)):
            raise MotionError(src, "a bone's rest transform has NaN or inf")
        bad = [i for i in range(len(stacks)) if not (np.isfinite(starts[i]) and np.isfinite(ends[i])
                                                      and np.all(np.isfinite(key_times[i])))]
        if bad:
            raise MotionError(src, f"take {names[bad[0]]!r} has non-finite times")
        infos = _infos(names, starts, ends, key_times, animated, [{}] * len(stacks), src)
        file_fps = float(scene.settings.frames_per_second)
        for c in infos:  # keys off any grid (Mixamo keys some curves at half frames): the file's rate
            if c.key_rate is None and np.isfinite(file_fps) and file_fps > 0:
                c.key_rate = file_fps
        meta["clips"] = [{k: v for k, v in asdict(c).items() if k != "source"} for c in infos]
        if request is not None:
            info = find_clip(infos, request["clip"], src)
            fps, times = _request_times(info, request, len(jnodes))
            world = np.empty((len(times), len(jnodes), 4, 4))
            anim = stacks[info.index].anim
            keep.append(anim)
            for ti, t in enumerate(times.tolist()):
                ev = ufbx.evaluate_scene(scene, anim, t, evaluate_skinning=False)
                en = list(ev.nodes)
                for a, nd in enumerate(jnodes):
                    world[ti, a] = m44(en[nd].node_to_world)
                del en
                ev.free()  # the evaluated scene's elements are all gone: freeing it is safe
                del ev
            if not np.all(np.isfinite(world)):
                raise MotionError(src, f"take {info.name!r} evaluates to NaN or inf bone transforms")
            meta.update(clip=info.index, fps=fps)
            res.update(times=times, world=world)
    except AssetError as e:
        meta = {"error": e.reason}
    res["meta"] = np.frombuffer(json.dumps(meta).encode("utf-8"), dtype=np.uint8)
    np.savez(out, **res)
    sys.stdout.flush()
    os._exit(0)  # never let the interpreter tear the ufbx scene down


def _tree_order(parent: np.ndarray) -> list[int]:
    """Depth-first node order, roots and children by index. parent : (n,) int, -1 for roots."""
    children: list[list[int]] = [[] for _ in range(len(parent))]
    for i, p in enumerate(parent.tolist()):
        if p >= 0:
            children[p].append(i)
    order, stack = [], [i for i in range(len(parent) - 1, -1, -1) if parent[i] < 0]
    while stack:
        i = stack.pop()
        order.append(i)
        stack.extend(reversed(children[i]))
    return order


# --- using samples -----------------------------------------------------------------------------------
def _rotation(m: np.ndarray) -> np.ndarray:
    """Rotation part of affine transforms (..., 4, 4), scale removed -> (..., 3, 3)."""
    with np.errstate(divide="ignore", invalid="ignore"):  # matrix_to_quat's unused branches
        return quat_to_matrix(matrix_to_trs(m)[1])


def clip_motion(samples: ClipSamples) -> Motion:
    """The samples as a ``Motion`` (one frame per sample) for ``retarget``.

    Zero pose = the file's scene-graph rest (positions), with identity world rotations; frame
    rotations are ``W_t @ W_rest^T`` per joint (world), made local to the parent's; local
    translations put every joint at its sampled world position.
    """
    f = samples.file
    parents = np.asarray(f.parents, dtype=np.int64)
    inner = parents >= 0
    rest_p = f.rest[:, :3, 3]  # (k, 3)
    rot = _rotation(samples.world) @ np.swapaxes(_rotation(f.rest), -1, -2)[None]  # (t, k, 3, 3) world, vs rest
    pos = samples.world[..., :3, 3]  # (t, k, 3)
    par = rot[:, parents[inner]]  # (t, m, 3, 3)
    local_r = rot.copy()
    local_r[:, inner] = np.swapaxes(par, -1, -2) @ rot[:, inner]
    local_t = pos.copy()
    local_t[:, inner] = np.einsum("tmji,tmj->tmi", par, pos[:, inner] - pos[:, parents[inner]])
    offsets = rest_p.copy()
    offsets[inner] = rest_p[inner] - rest_p[parents[inner]]
    return Motion(name=f"{Path(f.source).name}#{samples.clip.ident}", joint_names=list(f.joint_names),
                  parents=f.parents.copy(), offsets=offsets, rotations=matrix_to_quat(local_r), translations=local_t,
                  frame_time=1.0 / samples.fps, source=f.source, sha256=f.sha256)


def clip_pose(character, samples: ClipSamples, root: str = "keep") -> Pose:
    """A character's own clip as poses (p = samples), no retargeting.

    ``Pose.local`` holds each joint's sampled transform relative to its parent joint's (roots:
    to ``character.base``), so FK gives the clip's joint world transforms; rotations are
    identity deltas on top. root : "keep" (the clip's own placement) or "drop" (the first root
    joint held at its bind-pose position). Raises ``RetargetError`` for another file's clip.
    """
    f = samples.file
    where = character.source or character.name
    if root not in ("drop", "keep"):
        raise ConfigError(f"root must be 'drop' or 'keep', got {root!r}")
    if f.sha256 != character.sha256:
        raise RetargetError(where, f"clip {Path(f.source).name}#{samples.clip.ident} comes from another file; "
                                   "only a character's own clips apply without retargeting")
    col = {int(n): i for i, n in enumerate(np.asarray(f.node_ids).tolist())}
    missing = [nm for n, nm in zip(np.asarray(character.joint_nodes).tolist(), character.joint_names) if n not in col]
    if missing:
        raise RetargetError(where, f"the clip's skeleton lacks joints {missing[:5]} of the character")
    g = samples.world[:, [col[int(n)] for n in np.asarray(character.joint_nodes).tolist()]]  # (t, k, 4, 4)
    parents = np.asarray(character.parents, dtype=np.int64)
    parent_g = np.where((parents >= 0)[None, :, None, None], g[:, np.maximum(parents, 0)],
                        np.asarray(character.base)[None])  # (t, k, 4, 4)
    local = np.linalg.solve(parent_g, g)  # (t, k, 4, 4)
    t, k = g.shape[:2]
    rotations = np.zeros((t, k, 4))
    rotations[..., 0] = 1.0
    shift = np.zeros((t, 3))
    if root == "drop":
        r = int(np.flatnonzero(parents < 0)[0])
        shift = character.bind_global[r, :3, 3] - g[:, r, :3, 3]
    return Pose(rotations=rotations, root_translation=shift, local=local)


def motion_at_times(motion: Motion, times) -> Motion:
    """A BVH-style clip evaluated between its frames: frame ``i`` is time ``i * frame_time``;
    rotations slerp and translations lerp between the two frames around each time (held at
    the ends). times : (m,) float seconds -> Motion with m frames."""
    x = np.clip(np.asarray(times, dtype=np.float64).reshape(-1) / motion.frame_time, 0, motion.n_frames - 1)
    i0 = np.minimum(np.floor(x).astype(np.int64), max(motion.n_frames - 2, 0))
    i1 = np.minimum(i0 + 1, motion.n_frames - 1)
    s = x - i0  # (m,)
    k = motion.n_joints
    rot = slerp(motion.rotations[i0].reshape(-1, 4), motion.rotations[i1].reshape(-1, 4),
                np.repeat(s, k)).reshape(len(x), k, 4)
    tr = (1 - s)[:, None, None] * motion.translations[i0] + s[:, None, None] * motion.translations[i1]
    return Motion(motion.name, list(motion.joint_names), motion.parents.copy(), motion.offsets.copy(), rot, tr,
                  motion.frame_time, list(motion.channels), dict(motion.end_sites), motion.source, motion.sha256)


if __name__ == "__main__":  # pragma: no cover - the child process entry point
    if len(sys.argv) != 4:
        sys.stderr.write("usage: python -m datagen.assets.clips IN.fbx OUT.npz REQUEST.json\n")
        sys.exit(2)
    _child_main(sys.argv[1], sys.argv[2], sys.argv[3])
