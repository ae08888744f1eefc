"""``datagen inspect PATH [--json]``: describe a character or motion file.

Characters (.glb, .gltf, .fbx): vertex / face / joint counts, naming convention, weight
statistics, bind vs scene-graph rest difference, units, hidden surface (faces inside other parts
at the bind pose, ``geometry.outer.bind_hidden_faces``: what the training targets leave out), and
the file's animation clips (name, duration, keys, joints; ``assets/clips.py``). Motions (.bvh):
joints (End Sites excluded), frames, frame time, rotation orders; a .glb / .gltf / .fbx file with
clips but no skinned mesh (a skeleton-only download) is a motion with its clips. Both: the
humanoid joints retargeting finds (``retarget.humanoid_labels``: by names, else by shape), the
core joints it could not place, and why the shape could not help. ``--json`` prints exactly one
JSON object with ``kind`` = "character" or "motion". A bad file raises an ``AssetError`` (the
CLI prints one line).
"""

from __future__ import annotations

import json
import os
from collections import Counter
from pathlib import Path

import numpy as np

from ..constants import CLIP_FPS
from ..errors import AssetError, AssetFormatError, DatagenError, SkinError, UnsupportedAssetError
from .humanoid import GROUPS
from .loader import CHARACTER_EXTENSIONS, load_character
from .retarget import character_rests, humanoid_labels, motion_rests


def describe_humanoid(names: list[str], rests) -> dict:
    """The humanoid labels of a skeleton as ``inspect`` prints them: {canonical: joint name} in
    joint order, which of them the shape placed, the core joints not placed, the convention and
    the shape's refusal (None)."""
    lab = humanoid_labels(names, rests)
    return {
        "convention": lab.convention,
        "joints": {c: names[j] for j, c in enumerate(lab.canonical) if c},
        "by_shape": [c for c, by in zip(lab.canonical, lab.by) if by == "shape"],
        "not_placed": list(lab.missing),
        "shape_refused": lab.reason,
    }


def describe_character(path: str) -> dict:
    """Summary dict of a character file (what ``inspect --json`` prints)."""
    from ..geometry.outer import bind_hidden_faces, hidden_area_fraction

    c = load_character(path)
    sums = c.skin_weights.sum(axis=1)  # (v,)
    hidden = bind_hidden_faces(c.vertices, c.faces) if len(c.faces) else np.zeros(0, dtype=bool)
    used = np.unique(c.skin_joints[c.skin_weights > 0])
    return {
        "kind": "character",
        "path": os.fspath(path),
        "name": c.name,
        "sha256": c.sha256,
        "vertices": int(len(c.vertices)),
        "faces": int(len(c.faces)),
        "joints": int(c.n_joints),
        "joint_names": list(c.joint_names),
        "roots": int((c.parents < 0).sum()),
        "naming": c.report.get("naming", "other"),
        "influences": int(c.skin_weights.shape[1]),
        "weighted_joints": int(len(used)),
        "weight_sum_range": [float(sums.min()), float(sums.max())],
        "bind_vs_scene_rest": float(c.report.get("bind_vs_scene_rest", 0.0)),
        "bbox_min": c.vertices.min(axis=0).tolist(),
        "bbox_max": c.vertices.max(axis=0).tolist(),
        "unit_meters": float(c.unit_meters),
        "up_axis": c.up_axis,
        "hidden_faces": int(hidden.sum()),
        "hidden_area_frac": hidden_area_fraction(c.vertices, c.faces, hidden) if len(c.faces) else 0.0,
        "report": c.report,
        "humanoid": describe_humanoid(list(c.joint_names), character_rests(c)),
        **_clips(path),
    }


def _clips(path: str) -> dict:
    """``{"clips": [...], ...}`` of a .glb / .gltf / .fbx file, or ``{"clips": [], "clips_error": ...}``."""
    from .clips import read_clip_file

    try:
        return _clip_summary(read_clip_file(path))
    except AssetError as e:
        return {"clips": [], "clips_error": e.reason}


def _clip_summary(f) -> dict:
    return {"clips": [{"index": c.index, "name": c.name, "id": c.ident, "start_s": c.start, "end_s": c.end,
                       "duration_s": c.duration, "keys": c.keys, "joints": c.joints, "key_rate": c.key_rate,
                       "frames": c.n_frames(), "ignored_channels": c.ignored} for c in f.clips],
            "skeleton_joints": len(f.joint_names)}


def describe_clip_file(path: str, why: str) -> dict:
    """Summary of a .glb / .gltf / .fbx file that is no character (``why``) but holds clips."""
    from .clips import read_clip_file

    f = read_clip_file(path)
    return {"kind": "motion", "path": os.fspath(path), "name": Path(path).stem, "sha256": f.sha256,
            "format": f.format, "joints": len(f.joint_names), "joint_names": list(f.joint_names),
            "not_a_character": why, **_clip_summary(f)}


def _rotation_order(channels: tuple[str, ...]) -> str:
    return "".join(ch[0].upper() for ch in channels if ch.lower().endswith("rotation"))


def describe_motion(path: str) -> dict:
    """Summary dict of a BVH clip."""
    from .bvh import read_bvh

    m = read_bvh(path)
    orders = Counter(_rotation_order(tuple(ch)) for ch in m.channels)
    return {
        "kind": "motion",
        "path": os.fspath(path),
        "name": m.name,
        "sha256": m.sha256,
        "joints": int(m.n_joints),
        "joint_names": list(m.joint_names),
        "end_sites": int(len(m.end_sites)),
        "frames": int(m.n_frames),
        "frame_time": float(m.frame_time),
        "fps": float(1.0 / m.frame_time) if m.frame_time > 0 else None,
        "duration_s": float(m.n_frames * m.frame_time),
        "channel_orders": dict(orders),
        "root_channels": list(m.channels[0]) if m.channels else [],
        "humanoid": describe_humanoid(list(m.joint_names), motion_rests(m)),
    }


def describe(path: str) -> dict:
    """Dispatch on the extension; unexpected failures on a bad file become ``AssetFormatError``."""
    ext = Path(path).suffix.lower()
    if ext not in CHARACTER_EXTENSIONS + (".bvh",):
        raise UnsupportedAssetError(path, f"cannot inspect {ext or 'extension-less'} files; expected "
                                          f"{', '.join(CHARACTER_EXTENSIONS + ('.bvh',))}")
    if not Path(path).is_file():
        raise FileNotFoundError(f"{path}: no such file")
    try:
        if ext == ".bvh":
            return describe_motion(path)
        try:
            return describe_character(path)
        except SkinError as e:  # no skinned mesh: a skeleton with clips is still a motion source
            d = describe_clip_file(path, e.reason)
            if not d["clips"]:
                raise e from None
            return d
    except (DatagenError, OSError):
        raise
    except Exception as e:  # a malformed file must not show a traceback
        raise AssetFormatError(path, f"could not read the file ({type(e).__name__}: {e})") from e


def _humanoid_text(h: dict) -> list[str]:
    joints, shape = h["joints"], set(h["by_shape"])
    named = f"{len(joints) - len(shape)} by {h['convention']} names" if h["convention"] else "names unknown"
    lines = [f"  humanoid: {len(joints)} joints labelled ({named}, {len(shape)} by shape); not placed: "
             f"{', '.join(h['not_placed']) or 'none'}"]
    if h["shape_refused"]:
        lines.append(f"    shape refused: {h['shape_refused']}")
    grouped = set()
    for group, members in GROUPS.items():
        got = [f"{c if group == 'trunk' else c[2:]}={joints[c]}{'*' * (c in shape)}" for c in members if c in joints]
        grouped |= set(members)
        if got:
            lines.append(f"    {group}: {' '.join(got)}")
    rest = [f"{c}={n}" for c, n in joints.items() if c not in grouped]
    if rest:
        lines.append(f"    other: {' '.join(rest)}")
    if shape:
        lines.append("    (* placed by shape)")
    return lines


def _clip_lines(d: dict) -> list[str]:
    if d.get("clips_error"):
        return [f"  clips: unreadable ({d['clips_error']})"]
    lines = [f"  clips: {len(d['clips'])}" + (f" (skeleton of {d['skeleton_joints']} joints)" if d["clips"] else "")]
    for c in d["clips"]:
        rate = f"{c['key_rate']:g} fps" if c["key_rate"] else f"{CLIP_FPS:g} fps (default)"
        ign = "".join(f", {n} {k} channel(s) ignored" for k, n in c["ignored_channels"].items())
        label = "" if c["id"] == c["name"] else f" ({c['name'] or 'unnamed'})"
        lines.append(f"    #{c['id']}{label}: {c['duration_s']:.4g} s ({c['start_s']:g}..{c['end_s']:g}), "
                     f"{c['keys']} keys, {c['joints']} joints animated, {c['frames']} frames at {rate}{ign}")
    return lines


def _text(d: dict) -> str:
    if d["kind"] == "motion" and "clips" in d:
        return "\n".join([f"{d['path']}: motion ({d['format']}, {d['joints']} joints; not a character: "
                          f"{d['not_a_character']})"] + _clip_lines(d))
    if d["kind"] == "motion":
        orders = ", ".join(f"{o} x{n}" for o, n in d["channel_orders"].items())
        return "\n".join([f"{d['path']}: motion, {d['joints']} joints (+{d['end_sites']} End Sites), {d['frames']} "
                          f"frames, frame time {d['frame_time']:g} s ({d['fps'] or 0:.4g} fps), rotation orders: "
                          f"{orders}"] + _humanoid_text(d["humanoid"]))
    r = d["report"]
    lines = [
        f"{d['path']}: character ({r.get('format', '?')}), {d['vertices']} vertices, {d['faces']} triangles, "
        f"{d['joints']} joints ({d['weighted_joints']} weighted, {d['roots']} roots), naming: {d['naming']}",
        f"  skins: {r.get('skins')}, rigid meshes: {r.get('rigid_meshes', 0)}, influences/vertex: {d['influences']}, "
        f"raw weight sums [{r.get('weights_weight_sum_min', 0):.4g}, {r.get('weights_weight_sum_max', 0):.4g}]",
        f"  weight fixes: {r.get('weights_rows_off_1pct', 0)} rows off by > 1 %, "
        f"{r.get('weights_rows_zero_filled', 0)} zero rows filled, {r.get('weights_rows_truncated', 0)} rows truncated",
        f"  bind vs scene-graph rest: {d['bind_vs_scene_rest']:.3g} (0 = the rest is the bind pose)",
        f"  units: {d['unit_meters']:g} m per unit, up {d['up_axis']}, bbox {np.round(d['bbox_min'], 4).tolist()} .. "
        f"{np.round(d['bbox_max'], 4).tolist()}",
        f"  hidden surface: {d['hidden_area_frac']:.1%} of the area ({d['hidden_faces']} of {d['faces']} faces "
        f"inside other parts at the bind pose; left out of the training targets)",
    ] + _humanoid_text(d["humanoid"])
    return "\n".join(lines + _clip_lines(d))


def _jsonable(x):
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.floating,)):
        return float(x)
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON serializable: {type(x).__name__}")


def cmd_inspect(args) -> int:
    """CLI handler: ``args.path``, ``args.json``. Prints one JSON object with ``--json``."""
    d = describe(args.path)
    if args.json:
        print(json.dumps(d, default=_jsonable))
    else:
        print(_text(d))
    return 0
