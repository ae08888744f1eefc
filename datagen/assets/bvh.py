"""BVH motion clips: reader, writer and forward kinematics.

Reading rules (checked against ``../shared/realdata/motions``):

- Tokens are split on any ASCII whitespace (tabs after ``Frames:``, CRLF, ``.0083333``); ``{``
  and ``}`` are tokens even when glued to a word. Joint names run up to the ``{`` (names with
  spaces survive).
- Each joint has its own channel list and rotation order (``threejs_pirouette`` mixes ZYX and
  ZXY). The local rotation is the product of the rotation channels in file order, each about the
  already-rotated axes: ``Zrotation Xrotation Yrotation`` is ``R_Z @ R_X @ R_Y``.
- Position channels **replace** the matching OFFSET component, for every joint that has them
  (the Bandai clips carry the root motion in ``Hips`` below a static ``joint_Root``).
- End Sites are kept in ``Motion.end_sites`` (not joints).
- The MOTION block is checked before anything is allocated: the frame count against
  ``MAX_BVH_FRAMES`` and against the bytes actually present, and frames x joints against
  ``MAX_BVH_JOINT_FRAMES``. Every data line must hold exactly one frame. Any violation, a
  non-numeric or non-finite value, or a malformed hierarchy raises ``MotionError`` naming the
  file, the line and the reason. Nothing else escapes the reader.

``bvh_frame_count`` answers ``read_bvh(path).n_frames`` from the file's head alone (the
HIERARCHY and the three MOTION header lines, at most ``MAX_BVH_HEADER_BYTES``), with the same
checks of the header (``_header``) and of the data size against the file size; it does not read
the data lines, so a file whose data is bad gets its count here and its error from ``read_bvh``.
"""

from __future__ import annotations

import codecs
import hashlib
import itertools
import math
import os
import re
import warnings
from pathlib import Path
from typing import NamedTuple

import numpy as np

from datagen.assets.motion import Motion
from datagen.constants import MAX_ASSET_BYTES, MAX_BVH_FRAMES
from datagen.errors import MotionError
from datagen.geometry.skinning import joint_depths
from datagen.geometry.transforms import quat_to_matrix

# A clip may hold at most this many (frame, joint) samples: the arrays are allocated from
# the header, and frames x joints is not bounded by the file size alone (zero-channel joints).
MAX_BVH_JOINT_FRAMES = 50_000_000
# bvh_frame_count reads at most this much of a file to find the end of its MOTION header
MAX_BVH_HEADER_BYTES = 16 << 20
_HEAD_BLOCK = 1 << 14  # its first read; each further read doubles what it has

_CHANNEL_NAMES = {f"{a}{kind}".lower(): f"{a}{kind}" for a in "XYZ" for kind in ("position", "rotation")}
_TOKEN = re.compile(r"[{}]|[^\s{}]+")
_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?\Z")
_MOTION_LINE = re.compile(r"^[ \t]*MOTION[ \t]*\r?$", re.MULTILINE)
_MOTION_HEADER = re.compile(
    r"MOTION[ \t]*\r?\n\s*Frames[ \t]*:[ \t]*(?P<frames>\S+)[ \t]*\r?\n"
    r"\s*Frame[ \t]+Time[ \t]*:[ \t]*(?P<ft>\S+)[ \t]*(?:\r?\n|\Z)")
_WHITESPACE = np.zeros(256, dtype=bool)
_WHITESPACE[[9, 10, 11, 12, 13, 32]] = True  # the bytes C's isspace() accepts


# ------------------------------------------------------------------------------------------
# reading
# ------------------------------------------------------------------------------------------

def read_bvh(path: str | os.PathLike) -> Motion:
    """Read a BVH file into a ``Motion`` (clip units and frame, float64 arrays).

    Raises ``MotionError`` naming the file and the reason for anything that is not a valid
    BVH (see the module docstring for the rules).
    """
    path = Path(path)
    try:
        size = path.stat().st_size
        if size > MAX_ASSET_BYTES:
            raise MotionError(path, f"file is {size} bytes, more than the {MAX_ASSET_BYTES} allowed")
        data = path.read_bytes()
    except OSError as e:
        raise MotionError(path, f"cannot read: {e.strerror or e}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        text = data.decode("latin-1")  # names only; numbers are ASCII either way
    motion = parse_bvh(text, path=str(path))
    motion.name = path.stem
    motion.sha256 = hashlib.sha256(data).hexdigest()
    return motion


def parse_bvh(text: str, path: str = "<string>") -> Motion:
    """Parse BVH ``text`` (the whole file) into a ``Motion``; ``path`` only names it in errors."""
    if not isinstance(text, str):
        raise MotionError(path, f"expected BVH text (str), got {type(text).__name__}")
    if "\n" not in text and "\r" in text:
        text = text.replace("\r", "\n")  # classic Mac line ends
    head = _header(text, path, complete=True)
    _check_data_size(head, len(text) - head.end, path)
    values = _parse_frames(text[head.end:], head.frames, head.n_channels, path, head.body_line)  # (frames, n_ch)
    rotations, translations = _channels_to_pose(values, head.offsets, head.channels)
    return Motion(name=Path(path).stem, joint_names=head.names, parents=np.asarray(head.parents, dtype=np.int32),
                  offsets=head.offsets, rotations=rotations, translations=translations,
                  frame_time=float(head.frame_time), channels=head.channels, end_sites=head.end_sites,
                  source=str(path))


class _Header(NamedTuple):
    """What a BVH file says before its data lines (``_header``).

    names, parents, offsets (k, 3) float64, channels, end_sites: the hierarchy; frames, frame_time:
    the MOTION header; end: where the data lines start (offset into the text); body_line: their
    first line number.
    """

    names: list
    parents: list
    offsets: np.ndarray
    channels: list
    end_sites: dict
    frames: int
    frame_time: float
    end: int
    body_line: int

    @property
    def n_channels(self) -> int:
        return sum(len(c) for c in self.channels)


def _header(text: str, path: str, complete: bool) -> _Header | None:
    """The HIERARCHY and MOTION header of BVH ``text`` (line ends already normalized), checked:
    the frame count against ``MAX_BVH_FRAMES`` and, with the joints, ``MAX_BVH_JOINT_FRAMES``,
    the frame time positive, channels present when there are frames. ``text`` is the whole file
    when ``complete``, else a prefix of it: None then when the prefix ends before the header
    does. Raises ``MotionError`` naming the line."""
    m = _MOTION_LINE.search(text)
    if m is None or (not complete and m.end() == len(text)):  # a prefix may end inside a longer line
        if complete:
            raise MotionError(path, "no MOTION section (a line holding only 'MOTION')")
        return None
    h = _MOTION_HEADER.match(text, m.start())
    if not complete and (h is None or h.end() == len(text)):  # the Frame Time token may go on
        return None
    head_lines = text.count("\n", 0, m.start())
    names, parents, offsets, channels, end_sites = _parse_hierarchy(text[: m.start()], path)
    if h is None:
        raise MotionError(path, f"line {head_lines + 1}: expected 'MOTION', 'Frames: N', "
                                f"'Frame Time: T' on three lines")
    frames = _parse_int(h["frames"], path, head_lines + 2, "Frames")
    frame_time = _parse_float(h["ft"], path, head_lines + 3, "Frame Time")
    if frames < 0 or frames > MAX_BVH_FRAMES:
        raise MotionError(path, f"line {head_lines + 2}: Frames: {frames} is outside 0..{MAX_BVH_FRAMES}")
    if not frame_time > 0:
        raise MotionError(path, f"line {head_lines + 3}: Frame Time: {frame_time} must be positive")
    head = _Header(names, parents, offsets, channels, end_sites, frames, frame_time, h.end(),
                   text.count("\n", 0, h.end()) + 1)
    if frames * len(names) > MAX_BVH_JOINT_FRAMES:
        raise MotionError(path, f"{frames} frames x {len(names)} joints exceeds {MAX_BVH_JOINT_FRAMES} samples")
    if frames and head.n_channels == 0:
        raise MotionError(path, f"the hierarchy has no channels but Frames: {frames}")
    return head


def _check_data_size(head: _Header, body_len: int, path: str) -> None:
    """``MotionError`` when ``body_len`` characters after the header cannot hold the frames:
    each value takes a digit and a separator at least."""
    need = head.frames * head.n_channels * 2 - 1
    if need > body_len:
        raise MotionError(path, f"Frames: {head.frames} with {head.n_channels} channels needs at least "
                                f"{need} bytes of data, the file has {body_len}")


def bvh_frame_count(path: str | os.PathLike) -> int:
    """``read_bvh(path).n_frames`` from the file's head: the HIERARCHY and MOTION header are read
    and checked as ``read_bvh`` checks them, and the data size against the file size; the data
    lines are not read. Reads doubling blocks until the header ends, at most
    ``MAX_BVH_HEADER_BYTES``; a file with no line feed yet is read on, since only its end tells
    classic Mac line ends (``read_bvh`` turns them into line feeds) from a line feed further on.
    Raises ``MotionError`` naming the file and the reason.
    """
    path = Path(path)
    try:
        size = path.stat().st_size
        if size > MAX_ASSET_BYTES:
            raise MotionError(path, f"file is {size} bytes, more than the {MAX_ASSET_BYTES} allowed")
        with open(path, "rb") as f:
            data = b""
            while True:
                want = min(max(len(data), _HEAD_BLOCK), MAX_BVH_HEADER_BYTES - len(data))
                block = f.read(want) if want > 0 else b""
                data += block
                complete = len(data) >= size or (not block and want > 0)
                text, encoding = _decode_prefix(data, complete)
                if "\n" in text:
                    head = _header(text, str(path), complete)
                elif complete:
                    head = _header(text.replace("\r", "\n"), str(path), True)
                else:
                    head = None
                if head is not None:
                    _check_data_size(head, size - len(text[:head.end].encode(encoding)), str(path))
                    return head.frames
                if want <= 0:
                    raise MotionError(path, f"no complete MOTION header (MOTION, Frames, Frame Time lines) in the "
                                            f"first {MAX_BVH_HEADER_BYTES} bytes")
    except OSError as e:
        raise MotionError(path, f"cannot read: {e.strerror or e}") from None


def _decode_prefix(data: bytes, complete: bool) -> tuple[str, str]:
    """(text, encoding) of the first bytes of a file, decoded as ``read_bvh`` decodes the whole:
    UTF-8, else Latin-1 (a multi-byte character cut by the end of a prefix is left out)."""
    try:
        return codecs.utf_8_decode(data, "strict", complete)[0], "utf-8"
    except UnicodeDecodeError:
        return data.decode("latin-1"), "latin-1"


def _parse_int(tok: str, path: str, line: int, what: str) -> int:
    if not re.fullmatch(r"[+-]?\d{1,12}", tok):
        raise MotionError(path, f"line {line}: {what} {tok!r} is not an integer")
    return int(tok)


def _parse_float(tok: str, path: str, line: int, what: str) -> float:
    if not _NUMBER.match(tok):
        raise MotionError(path, f"line {line}: {what} {tok!r} is not a number")
    v = float(tok)
    if not np.isfinite(v):
        raise MotionError(path, f"line {line}: {what} {tok!r} is not finite")
    return v


def _parse_hierarchy(head: str, path: str):
    """Tokens of the HIERARCHY block -> names, parents, offsets (k, 3), channels, end_sites.

    Iterative (an explicit stack), so deeply nested input cannot exhaust Python's recursion.
    """
    tokens = _TOKEN.findall(head)  # their positions are looked up only to name a bad one's line
    i = 0

    def fail(reason: str, at: int | None = None):
        at = i if at is None else at
        pos = next(itertools.islice(_TOKEN.finditer(head), at, None)).start() if at < len(tokens) else len(head)
        line = head.count("\n", 0, pos) + 1
        raise MotionError(path, f"line {line}: {reason}")

    def take() -> str:
        nonlocal i
        if i >= len(tokens):
            fail("unexpected end of the HIERARCHY block")
        i += 1
        return tokens[i - 1]

    def number(what: str) -> float:
        tok = take()
        if not _NUMBER.match(tok):
            fail(f"{what}: {tok!r} is not a number", i - 1)
        v = float(tok)
        if not math.isfinite(v):
            fail(f"{what}: {tok!r} is not finite", i - 1)
        return v

    def name_until_brace(keyword: str) -> str:
        parts = []
        while True:
            tok = take()
            if tok == "{":
                break
            if tok == "}":
                fail(f"{keyword} name is followed by '}}', expected '{{'", i - 1)
            parts.append(tok)
        if not parts:
            fail(f"{keyword} without a name", i - 1)
        return " ".join(parts)

    if not tokens or tokens[0] != "HIERARCHY":
        fail("the file must start with HIERARCHY", 0)
    i = 1
    names: list[str] = []
    parents: list[int] = []
    offsets: list[tuple[float, float, float] | None] = []
    channels: list[tuple[str, ...]] = []
    end_sites: dict[int, np.ndarray] = {}
    stack: list[int] = []  # open joint blocks
    seen_channels: set[int] = set()
    while i < len(tokens):
        tok = take()
        if tok in ("ROOT", "JOINT"):
            if (tok == "ROOT") != (not stack):
                fail(f"{tok} {'inside a joint' if stack else 'outside a joint'}; "
                     f"expected {'JOINT' if stack else 'ROOT'}", i - 1)
            names.append(name_until_brace(tok))
            parents.append(stack[-1] if stack else -1)
            offsets.append(None)
            channels.append(())
            stack.append(len(names) - 1)
        elif tok == "OFFSET":
            if not stack:
                fail("OFFSET outside a joint", i - 1)
            j = stack[-1]
            if offsets[j] is not None:
                fail(f"second OFFSET for joint {names[j]!r}", i - 1)
            offsets[j] = (number("OFFSET"), number("OFFSET"), number("OFFSET"))
        elif tok == "CHANNELS":
            if not stack:
                fail("CHANNELS outside a joint", i - 1)
            j = stack[-1]
            if j in seen_channels:
                fail(f"second CHANNELS for joint {names[j]!r}", i - 1)
            seen_channels.add(j)
            n_tok = take()
            if not re.fullmatch(r"\d", n_tok) or int(n_tok) > 6:
                fail(f"CHANNELS count {n_tok!r} for joint {names[j]!r}, expected 0..6", i - 1)
            chans = []
            for _ in range(int(n_tok)):
                c = take()
                canon = _CHANNEL_NAMES.get(c.lower())
                if canon is None:
                    fail(f"joint {names[j]!r}: {c!r} is not a channel name "
                         f"(expected X/Y/Z + position/rotation; CHANNELS said {n_tok})", i - 1)
                if canon in chans:
                    fail(f"joint {names[j]!r}: channel {canon} repeated", i - 1)
                chans.append(canon)
            channels[j] = tuple(chans)
        elif tok == "End":
            if not stack:
                fail("End Site outside a joint", i - 1)
            j = stack[-1]
            if take() != "Site":
                fail("expected 'Site' after 'End'", i - 1)
            if take() != "{":
                fail("expected '{' after 'End Site'", i - 1)
            if take() != "OFFSET":
                fail("expected OFFSET in End Site", i - 1)
            site = (number("End Site OFFSET"), number("End Site OFFSET"), number("End Site OFFSET"))
            if take() != "}":
                fail("expected '}' closing End Site", i - 1)
            if j in end_sites:
                fail(f"second End Site for joint {names[j]!r}", i - 1)
            end_sites[j] = np.array(site, dtype=np.float64)
        elif tok == "}":
            if not stack:
                fail("'}' without an open joint", i - 1)
            j = stack.pop()
            if offsets[j] is None:
                fail(f"joint {names[j]!r} has no OFFSET", i - 1)
        else:
            fail(f"unexpected {tok!r}, expected ROOT, JOINT, OFFSET, CHANNELS, End Site or '}}'", i - 1)
    if stack:
        line = head.count("\n") + 1
        raise MotionError(path, f"line {line}: joint {names[stack[-1]]!r} is not closed "
                                f"before MOTION")
    if not names:
        raise MotionError(path, "HIERARCHY has no ROOT joint")
    return names, parents, np.array(offsets, dtype=np.float64).reshape(-1, 3), channels, end_sites


def _parse_frames(body: str, frames: int, n_ch: int, path: str, first_line: int) -> np.ndarray:
    """The data block -> (frames, n_ch) float64; exactly one frame per non-blank line."""
    if frames == 0:
        if body.strip():
            raise MotionError(path, f"line {first_line}: data after 'Frames: 0'")
        return np.zeros((0, n_ch))
    raw = body.encode("utf-8")
    b = np.frombuffer(raw, dtype=np.uint8)
    ws = _WHITESPACE[b]  # (n,) bool
    starts = np.flatnonzero(~ws & np.concatenate(([True], ws[:-1])))  # token starts
    newlines = np.flatnonzero(b == 10)
    line_idx = np.searchsorted(newlines, starts)  # (n_tokens,) line of each token
    per_line = np.bincount(line_idx) if len(starts) else np.zeros(0, dtype=np.int64)
    data_lines = np.flatnonzero(per_line)  # line indices with tokens
    bad = np.flatnonzero(per_line[data_lines] != n_ch)
    if len(bad):
        li = int(data_lines[bad[0]])
        raise MotionError(path, f"line {first_line + li}: {int(per_line[li])} values, expected {n_ch} "
                                f"(one frame per line)")
    if len(data_lines) != frames:
        where = first_line + (int(data_lines[frames]) if len(data_lines) > frames else int(len(per_line)))
        raise MotionError(path, f"line {where}: {len(data_lines)} frames of data, expected Frames: {frames}")
    values = None
    if b.max(initial=0) < 128:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            try:
                values = np.fromstring(raw, dtype=np.float64, sep=" ")
            except (ValueError, DeprecationWarning):
                values = None
    if values is None or values.size != frames * n_ch or not np.isfinite(values).all():
        _diagnose(body, path, first_line)
        raise MotionError(path, f"line {first_line}: the data block could not be read as numbers")
    return values.reshape(frames, n_ch)


def _diagnose(body: str, path: str, first_line: int) -> None:
    """Slow path: raise ``MotionError`` at the first token that is not a finite number."""
    for li, line in enumerate(body.split("\n")):
        for tok in line.split():
            if not _NUMBER.match(tok) or not np.isfinite(float(tok)):
                raise MotionError(path, f"line {first_line + li}: {tok[:40]!r} is not a finite number")


def _channels_to_pose(values: np.ndarray, offsets: np.ndarray, channels: list[tuple[str, ...]]):
    """Channel values (t, c) -> local rotations (t, k, 4) and translations (t, k, 3).

    Position channels replace the matching OFFSET component; rotation channels compose in
    file order. Joints are grouped by rotation order so each order is one vectorized call.
    """
    t, k = values.shape[0], len(channels)
    translations = np.repeat(offsets[None], t, axis=0)  # (t, k, 3)
    rotations = np.zeros((t, k, 4))
    rotations[..., 0] = 1.0
    groups: dict[str, tuple[list[int], list[list[int]]]] = {}
    col = 0
    for j, chans in enumerate(channels):
        rot_cols, order = [], ""
        for c in chans:
            axis = "XYZ".index(c[0])
            if c.endswith("position"):
                translations[:, j, axis] = values[:, col]
            else:
                rot_cols.append(col)
                order += c[0]
            col += 1
        if order:
            joints, cols = groups.setdefault(order, ([], []))
            joints.append(j)
            cols.append(rot_cols)
    for order, (joints, cols) in groups.items():
        angles = values[:, np.asarray(cols)]  # (t, g, len(order)) degrees
        rotations[:, joints] = euler_to_quat_fast(angles, order)
    return rotations, translations


def euler_to_quat_fast(angles_deg: np.ndarray, order: str) -> np.ndarray:
    """``transforms.euler_to_quat`` for the reader's hot path (same convention and result).

    angles_deg : (..., m) float64 degrees in channel order; order : m axis letters ("ZXY").
    Multiplies the elementary half-angle quaternions in closed form on contiguous component
    arrays instead of general Hamilton products. Returns (..., 4) w first.
    """
    half = np.radians(angles_deg) * 0.5  # (..., m)
    c, s = np.cos(half), np.sin(half)
    w = c[..., 0].copy()
    v = [np.zeros_like(w), np.zeros_like(w), np.zeros_like(w)]
    v["XYZ".index(order[0])] = s[..., 0].copy()
    for i in range(1, len(order)):
        ci, si = c[..., i], s[..., i]
        a = "XYZ".index(order[i])
        b, d = (a + 1) % 3, (a + 2) % 3  # q * (c + s e_a): e_a x e_b = e_d
        w, v[a], v[b], v[d] = (w * ci - v[a] * si, v[a] * ci + w * si,
                               v[b] * ci + v[d] * si, v[d] * ci - v[b] * si)
    return np.stack([w, v[0], v[1], v[2]], axis=-1)


# ------------------------------------------------------------------------------------------
# forward kinematics
# ------------------------------------------------------------------------------------------

def _quat_to_matrix_kt(q: np.ndarray) -> np.ndarray:
    """q : (t, k, 4) w first -> rotation matrices laid out (k, 3, 3, t) for the FK loop."""
    w, x, y, z = (np.ascontiguousarray(q[..., i].T) for i in range(4))  # each (k, t)
    xx, yy, zz, xy, xz, yz, wx, wy, wz = x * x, y * y, z * z, x * y, x * z, y * z, w * x, w * y, w * z
    return np.stack([np.stack([1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy)], 1),
                     np.stack([2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx)], 1),
                     np.stack([2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy)], 1)], 1)


def chain_fk(parents: np.ndarray, rotations: np.ndarray, translations: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray]:
    """Forward kinematics of a rigid joint chain (no scale).

    parents : (k,) int, topologically ordered, -1 for roots
    rotations : (t, k, 4) float64 local unit quaternions, w first
    translations : (t, k, 3) float64 local translations (roots: world)
    Returns world rotation matrices (t, k, 3, 3) and world positions (t, k, 3).

    Works joint by joint on a (k, 3, 3, t) layout, so each step is a few contiguous
    broadcasts over all frames (3x3 ``matmul`` on tiny batches is several times slower).
    """
    parents = np.asarray(parents)
    joint_depths(parents)  # validates the topological order
    local = _quat_to_matrix_kt(np.asarray(rotations, dtype=np.float64))  # (k, 3, 3, t)
    tr = np.ascontiguousarray(np.asarray(translations, dtype=np.float64).transpose(1, 2, 0))  # (k, 3, t)
    world_r = np.empty_like(local)
    world_p = np.empty_like(tr)
    for j, p in enumerate(parents.tolist()):
        if p < 0:
            world_r[j] = local[j]
            world_p[j] = tr[j]
            continue
        rp = world_r[p]  # (3, 3, t)
        np.sum(rp[:, :, None, :] * local[j][None], axis=1, out=world_r[j])  # R_p @ R_j per frame
        world_p[j] = world_p[p] + (rp * tr[j][None]).sum(axis=1)  # p_p + R_p @ t_j
    return world_r.transpose(3, 0, 1, 2), world_p.transpose(2, 0, 1)


def global_transforms(motion: Motion) -> np.ndarray:
    """World transform of every joint at every frame -> (t, k, 4, 4) float64 (clip units)."""
    r, p = chain_fk(motion.parents, motion.rotations, motion.translations)
    out = np.zeros(r.shape[:2] + (4, 4))
    out[..., :3, :3] = r
    out[..., :3, 3] = p
    out[..., 3, 3] = 1.0
    return out


def global_positions(motion: Motion) -> np.ndarray:
    """World position of every joint at every frame -> (t, k, 3) float64 (clip units)."""
    return np.ascontiguousarray(chain_fk(motion.parents, motion.rotations, motion.translations)[1])


def zero_pose_positions(motion: Motion) -> np.ndarray:
    """Joint positions of the zero-rotation pose (OFFSETs only, roots at their OFFSET) -> (k, 3)."""
    k = motion.n_joints
    rot = np.zeros((1, k, 4))
    rot[..., 0] = 1.0
    return chain_fk(motion.parents, rot, motion.offsets[None])[1][0]


# ------------------------------------------------------------------------------------------
# writing
# ------------------------------------------------------------------------------------------

def quat_to_euler_precise(q: np.ndarray, order: str) -> np.ndarray:
    """Inverse of ``euler_to_quat`` for three distinct axes -> (..., 3) degrees in (-180, 180].

    q : (..., 4) float64 unit quaternions, w first.
    The middle angle comes from ``atan2(sin, cos)`` rather than ``arcsin`` (which loses half
    the digits near +-90 degrees) and the last angle is solved given the first, so the angles
    recompose to the rotation to float precision even at and near gimbal lock; the writer needs
    that to round-trip to the printed digits.
    """
    m = quat_to_matrix(q)  # (..., 3, 3)
    i, j, k = ("XYZ".index(c) for c in order.upper())
    if len({i, j, k}) != 3:
        raise ValueError(f"order must name three distinct axes, got {order!r}")
    sign = 1.0 if (j - i) % 3 == 1 else -1.0  # even permutation of XYZ
    cos_b = np.hypot(m[..., i, i], m[..., i, j])
    b = np.arctan2(sign * m[..., i, k], cos_b)
    a = np.where(cos_b < 1e-15,  # gimbal lock to float noise: a and c share one freedom, put it in a
                 np.arctan2(sign * m[..., k, j], m[..., j, j]),
                 np.arctan2(-sign * m[..., j, k], m[..., k, k]))
    # c from N = R_i(a)^T M = R_j(b) R_k(c), whose row j is row j of R_k(c): consistent with
    # whatever a is, so near the lock the composed rotation stays exact (Day's method)
    r_i = quat_to_matrix(euler_to_quat_fast(np.degrees(a)[..., None], order[0]))  # (..., 3, 3)
    n_j = np.einsum("...u,...uv->...v", r_i[..., :, j], m)  # (..., 3) row j of N
    c = np.arctan2(sign * n_j[..., i], n_j[..., j])
    return np.degrees(np.stack([a, b, c], axis=-1))


def _write_channels(motion: Motion, j: int, tol: float) -> tuple[str, ...]:
    """Channels to write for joint ``j``: the clip's own when they represent its data exactly,
    else a superset (X/Y/Z positions added when translations leave the OFFSET, and a full
    Z X Y rotation when the clip's rotation channels are not three distinct axes)."""
    chans = tuple(motion.channels[j]) if len(motion.channels) == motion.n_joints else ()
    pos = [c for c in chans if c.endswith("position")]
    rot = [c for c in chans if c.endswith("rotation")]
    moved = np.abs(motion.translations[:, j] - motion.offsets[j]).max(axis=0, initial=0.0) > tol  # (3,)
    if any(moved[a] and f"{'XYZ'[a]}position" not in pos for a in range(3)):
        pos = ["Xposition", "Yposition", "Zposition"]
    if len(rot) not in (0, 3):
        rot = ["Zrotation", "Xrotation", "Yrotation"]
    if not rot:
        q = motion.rotations[:, j]
        if motion.n_frames and np.abs(np.abs(q[:, 0]) - 1.0).max() > 1e-12:
            rot = ["Zrotation", "Xrotation", "Yrotation"]
    if chans and pos == [c for c in chans if c.endswith("position")] and \
            rot == [c for c in chans if c.endswith("rotation")]:
        return chans  # keep the file's interleaving
    return tuple(pos + rot)


def _unsigned_zeros(values: np.ndarray, precision: int) -> np.ndarray:
    """Values that print as zero at ``precision`` decimals become +0 (no "-0.000000")."""
    return np.where(np.abs(values) < 0.5 * 10.0 ** -precision, 0.0, values)


def format_bvh(motion: Motion, precision: int = 6) -> str:
    """The BVH text of ``motion``; values printed with ``precision`` decimals (fixed point).

    Rotations are written as Euler angles in each joint's channel order (-180..180 degrees).
    """
    if not isinstance(precision, (int, np.integer)) or not 0 <= precision <= 17:
        raise ValueError(f"precision must be an integer in 0..17, got {precision!r}")
    k, t = motion.n_joints, motion.n_frames
    parents = np.asarray(motion.parents)
    joint_depths(parents)  # validates the order
    scale = float(np.abs(motion.offsets).max(initial=1.0))
    chans = [_write_channels(motion, j, 1e-12 * max(scale, 1.0)) for j in range(k)]
    f = f"%.{precision}f"
    offsets = _unsigned_zeros(np.asarray(motion.offsets, dtype=np.float64), precision)
    sites = {j: _unsigned_zeros(np.asarray(v, dtype=np.float64), precision) for j, v in motion.end_sites.items()}
    children: list[list[int]] = [[] for _ in range(k)]
    for j, p in enumerate(parents):
        if p >= 0:
            children[p].append(j)
    out = ["HIERARCHY"]

    stack: list[tuple[int, int, bool]] = [(int(r), 0, False) for r in np.flatnonzero(parents < 0)][::-1]
    while stack:  # iterative depth-first walk: (joint, depth, closing?)
        j, depth, closing = stack.pop()
        pad = "\t" * depth
        if closing:
            if j in motion.end_sites:
                out += [f"{pad}\tEnd Site", f"{pad}\t{{",
                        f"{pad}\t\tOFFSET " + " ".join(f % v for v in sites[j]), f"{pad}\t}}"]
            out.append(pad + "}")
            continue
        out.append(f"{pad}{'ROOT' if parents[j] < 0 else 'JOINT'} {motion.joint_names[j]}")
        out.append(pad + "{")
        out.append(f"{pad}\tOFFSET " + " ".join(f % v for v in offsets[j]))
        out.append(f"{pad}\tCHANNELS {len(chans[j])}" + "".join(" " + c for c in chans[j]))
        stack.append((j, depth, True))
        stack += [(c, depth + 1, False) for c in children[j][::-1]]
    out += ["MOTION", f"Frames: {t}", f"Frame Time: {motion.frame_time:.10g}"]
    columns = []
    for j, cs in enumerate(chans):
        order = "".join(c[0] for c in cs if c.endswith("rotation"))
        euler = quat_to_euler_precise(motion.rotations[:, j], order) if order else None  # (t, 3) degrees
        ri = 0
        for c in cs:
            if c.endswith("position"):
                columns.append(motion.translations[:, j, "XYZ".index(c[0])])
            else:
                columns.append(euler[:, ri])
                ri += 1
    data = np.stack(columns, axis=1) if columns else np.zeros((t, 0))  # (t, c)
    data = _unsigned_zeros(data, precision)
    line = " ".join([f] * data.shape[1])
    out += [line % tuple(row) for row in data.tolist()]
    return "\n".join(out) + "\n"


def write_bvh(motion: Motion, path: str | os.PathLike, precision: int = 6) -> None:
    """Write ``motion`` as a BVH file (see ``format_bvh``); reading it back reproduces the
    translations to 0.5 * 10**-precision and the rotations to the same precision in degrees."""
    text = format_bvh(motion, precision)
    with open(path, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(text)
