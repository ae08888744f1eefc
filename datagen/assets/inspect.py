"""``datagen inspect PATH [--json]``: describe a character or motion file.

Characters (.glb, .gltf, .vrm, .fbx): vertex / face / joint counts, naming convention, weight
statistics and repairs (``Character.weight_repairs``), bind vs scene-graph rest difference,
units, hidden surface (faces inside other parts at the bind pose,
``geometry.outer.bind_hidden_faces``: what the training targets leave out), and
the file's animation clips (name, duration, keys, joints; ``assets/clips.py``), a VRM avatar's
spec, forward and humanoid bones, the height of a humanoid with a warning outside
``HUMANOID_HEIGHT_M`` (its units are off), and what the file states about its licence
(``asset_statements``: glTF ``asset.copyright``, VRM ``meta``, FBX document info). Motions (.bvh):
joints (End Sites excluded), frames, frame time, rotation orders; a .vrma file, or a .glb / .gltf
/ .fbx file with clips but no skinned mesh (a skeleton-only download), is a motion with its clips.
Both: the humanoid joints retargeting finds (``retarget.humanoid_labels``: by the file's humanoid
map, names, else shape), the core joints it could not place, the skeleton's joints left without a
label (a clip leaves them at their rest rotation), and why the shape could not help. ``--json`` prints exactly one
JSON object with ``kind`` = "character" or "motion". A bad file raises an ``AssetError`` (the
CLI prints one line).
"""

from __future__ import annotations

import functools
import json
import math
import os
import sys
from collections import Counter
from pathlib import Path

import numpy as np

from ..constants import CLIP_FPS
from ..errors import AssetError, AssetFormatError, DatagenError, SkinError, UnsupportedAssetError
from .humanoid import GROUPS
from .loader import CHARACTER_EXTENSIONS, load_character
from .retarget import HumanoidRest, character_rests, humanoid_labels, motion_rests

#: a humanoid (as loaded: after the file's unit metadata and scale) outside this height range, in
#: meters, is warned about by ``inspect``, ``plan`` and the dataset card: its units are off
HUMANOID_HEIGHT_M = (0.5, 2.6)
#: the labels ``humanoid_height`` needs placed to call a skeleton a humanoid
HUMANOID_NEEDS = ("hips", "head", "l_thigh", "r_thigh")
FACTS_KIND = "facts"  # machine cache kind of ``character_facts`` (and FBX statements)

UNLABELLED_SHOWN = 12  # unlabelled joints named in the text (``--json`` lists them all)


def describe_humanoid(names: list[str], rests) -> dict:
    """The humanoid labels of a skeleton as ``inspect`` prints them: {canonical: joint name} in
    joint order, which of them the shape placed, the core joints not placed, the joints with no
    label (retargeting keeps them at rest), the convention and the shape's refusal (None)."""
    lab = humanoid_labels(names, rests)
    return {
        "convention": lab.convention,
        "joints": {c: names[j] for j, c in enumerate(lab.canonical) if c},
        "by_file": [c for c, by in zip(lab.canonical, lab.by) if by == "file"],
        "by_shape": [c for c, by in zip(lab.canonical, lab.by) if by == "shape"],
        "not_placed": list(lab.missing),
        "unlabelled": [names[j] for j, c in enumerate(lab.canonical) if not c],
        "shape_refused": lab.reason,
    }


def humanoid_height(c) -> float | None:
    """Height in meters of a character that is a humanoid (``humanoid_labels`` places every one
    of ``HUMANOID_NEEDS``): the extent of its bind-pose vertices along its up axis times
    ``unit_meters``; None for any other character."""
    labels = set(humanoid_labels(list(c.joint_names), character_rests(c)).canonical)
    if not labels.issuperset(HUMANOID_NEEDS) or not len(c.vertices):
        return None
    axis = {"x": 0, "y": 1, "z": 2}.get(c.up_axis.lstrip("+-").lower(), 1)
    return float(np.ptp(np.asarray(c.vertices, dtype=np.float64)[:, axis])) * float(c.unit_meters)


def height_warning(path, height: float | None) -> str | None:
    """The warning for a humanoid ``height`` meters tall read from ``path`` (None: no humanoid);
    None when the height is inside ``HUMANOID_HEIGHT_M``."""
    lo, hi = HUMANOID_HEIGHT_M
    if height is None or lo <= height <= hi:
        return None
    return (f"{os.fspath(path)}: humanoid {height:.3g} m tall as loaded, outside {lo:g}-{hi:g} m; "
            "check the file's units (unit metadata, armature scale)")


REPAIRS = ("entries_dropped", "rows_renormalized", "rows_filled")  # ``Character.weight_repairs``


@functools.lru_cache(maxsize=1)
def _facts_code() -> tuple:
    """What a character's facts depend on besides its bytes: the readers' and mappers' code and
    their libraries' versions (once per process)."""
    from .. import cache
    from ..fingerprint import fingerprint
    from .loader import READER_LIBRARIES, READER_MODULES
    from .retarget import MAP_MODULES

    return (fingerprint(*READER_MODULES, *MAP_MODULES, "datagen.assets.inspect"), cache.versions(*READER_LIBRARIES))


def _facts_key(path: str, strict: bool, digest: str | None = None) -> str | None:
    """The machine-cache key of ``path``'s facts (``character_facts``), of the file's ``digest``
    (default: ``cache.file_digest``); None for files whose bytes are not all in the file (a
    .gltf, or a .glb naming other files): those are not cached."""
    from .. import cache
    from .loader import _names_other_files

    ext = Path(path).suffix.lower()
    if ext == ".gltf" or (digest is None and ext in (".glb", ".vrm") and _names_other_files(path)):
        return None
    return cache.make_key("character-facts", digest or cache.file_digest(path), bool(strict), *_facts_code())


def _facts(c) -> dict:
    """What the card and ``plan`` say of a loaded character: its humanoid height (None: not a
    humanoid) and its skin repairs (``Character.weight_repairs``)."""
    return {"height_m": humanoid_height(c), "weight_repairs": c.weight_repairs}


def _entry(facts: dict) -> dict:
    h = facts["height_m"]
    return {"height_m": np.float64(math.nan if h is None else h),
            "repairs": np.array([facts["weight_repairs"][k] for k in REPAIRS], np.int64)}


def _from_entry(entry: dict) -> dict:
    h = float(entry["height_m"])
    return {"height_m": None if math.isnan(h) else h,
            "weight_repairs": dict(zip(REPAIRS, map(int, entry["repairs"])))}


_SPEC = {"height_m": ("f", ()), "repairs": ("i", (len(REPAIRS),))}


def store_facts(path: str | os.PathLike, c, strict: bool = False) -> None:
    """Cache the facts of ``c``, the character just loaded from ``path`` (what ``plan`` reads)."""
    from .. import cache

    key = _facts_key(os.fspath(path), strict)
    if key is not None:
        cache.store(FACTS_KIND, key, _entry(_facts(c)))


def character_facts(path: str | os.PathLike, strict: bool = False, load: bool = True):
    """{height_m, weight_repairs} of the character file ``path`` (``_facts``), through the
    machine's cache (kind ``FACTS_KIND``, keyed by the file's bytes and the code), where
    ``inspect`` and a miss here store them. ``load=False``: the cached facts only, ``...``
    (Ellipsis) when they are not known yet (nothing is loaded)."""
    from .. import cache

    path = os.fspath(path)
    if not load:  # no character read: a file whose bytes were never hashed is not known either
        digest = cache.known_digest(path)
        key = None if digest is None else _facts_key(path, strict, digest)
        entry = None if key is None else cache.load(FACTS_KIND, key)
        return _from_entry(entry) if entry is not None and cache.conforms(entry, _SPEC) else ...
    key = _facts_key(path, strict)
    if key is None:
        return _facts(load_character(path, strict=strict))
    entry = cache.fetch(FACTS_KIND, key, lambda: _entry(_facts(load_character(path, strict=strict, cache=True))),
                        _SPEC)
    return _from_entry(entry)


def input_warnings(characters: dict[str, str], skip_under: Path | None = None, strict: bool = False,
                   load: bool = True) -> tuple[list[tuple[str, str, float]], list[tuple[str, str, dict]], int]:
    """What to warn of the characters ``characters`` {id: path}, in id order (``character_facts``):
    (id, path, height in meters) of each humanoid outside ``HUMANOID_HEIGHT_M``; (id, path,
    weight repairs) of each whose skin weights were repaired; how many are not known yet
    (``load=False``: only cached facts are used, nothing loaded). Files under ``skip_under`` (the
    procedural assets, generated in range) and files that cannot be loaded (the build reports
    those per pair) are left out."""
    heights, repairs, unknown = [], [], 0
    root = None if skip_under is None else Path(skip_under).resolve()
    for ident, path in sorted(characters.items()):
        if root is not None and Path(path).resolve().is_relative_to(root):
            continue
        try:
            facts = character_facts(path, strict=strict, load=load)
        except Exception:  # noqa: BLE001 - unreadable: the build records it per pair
            continue
        if facts is ...:
            unknown += 1
            continue
        if height_warning(path, facts["height_m"]):
            heights.append((ident, path, facts["height_m"]))
        if any(facts["weight_repairs"].values()):
            repairs.append((ident, path, facts["weight_repairs"]))
    return heights, repairs, unknown


def repair_text(repairs: dict) -> str:
    """``Character.weight_repairs`` in words."""
    return (f"{repairs['entries_dropped']} NaN / inf / negative weights dropped, "
            f"{repairs['rows_renormalized']} rows renormalized, {repairs['rows_filled']} rows filled from the "
            "nearest weighted vertex")


def asset_statements(path: str | os.PathLike) -> list[str]:
    """What an asset file states about its licence and authorship, as lines: glTF / VRM / VRMA
    ``asset.copyright`` and VRM ``meta`` (``vrm.licence_statements``); FBX copyright / author
    properties and ``Original|ApplicationName`` (``fbx_statements``); [] for BVH files, files
    that state nothing and files that cannot be read. Through the machine's cache (kind
    ``FACTS_KIND``, keyed by the file's bytes, this code and ufbx's version): a card rewritten
    over the same collection reads no asset again (a .gltf, JSON text, is read each time)."""
    from .. import cache
    from ..fingerprint import fingerprint

    path = os.fspath(path)
    ext = Path(path).suffix.lower()
    if ext not in (".glb", ".gltf", ".vrm", ".vrma", ".fbx"):
        return []
    try:
        if ext == ".gltf":
            return _statements(path, ext)
        key = cache.make_key("statements", cache.file_digest(path),
                             fingerprint("datagen.assets.inspect", "datagen.assets.fbx", "datagen.assets.gltf",
                                         "datagen.assets.vrm"), cache.versions("ufbx"))
        got = cache.fetch(FACTS_KIND, key, lambda: {"lines": np.frombuffer(
            json.dumps(_statements(path, ext)).encode("utf-8"), dtype=np.uint8)}, {"lines": ("u", (None,))})
        return [str(x) for x in json.loads(bytes(got["lines"]).decode("utf-8"))]
    except (AssetError, OSError, TypeError, AttributeError, ValueError):
        return []


def _statements(path: str, ext: str) -> list[str]:
    """``asset_statements`` of one file, read now."""
    from .gltf import parse_container
    from .readers import read_asset
    from .vrm import licence_statements

    if ext == ".fbx":
        return fbx_statements(path)
    doc, _ = parse_container(read_asset(path)[0], path)
    return licence_statements(doc)


#: FBX document properties that state authorship or a licence (``fbx_statements``), by name ending
_FBX_STATEMENT_PROPS = ("copyright", "author", "license", "licence")


def fbx_statements(path: str) -> list[str]:
    """An FBX file's document info as statement lines: the properties naming a copyright, an
    author or a licence, then ``Original|ApplicationName`` (and its vendor). ufbx reads them in a
    child process (``fbx._extract_in_child``: a crash there is an ``AssetFormatError``)."""
    from .fbx import _extract_in_child, looks_like_fbx

    with open(path, "rb") as f:
        if not looks_like_fbx(f.read(65536)):
            raise AssetFormatError(path, "not an FBX file (no 'Kaydara FBX Binary' magic and no ASCII FBX header)")
    raw = _extract_in_child(path, module="datagen.assets.inspect")
    props = json.loads(bytes(raw["props"]).decode("utf-8"))
    out = [f"{name}: {value}" for name, value in props.items()
           if value and name.rsplit("|", 1)[-1].lower().endswith(_FBX_STATEMENT_PROPS)]
    app = props.get("Original|ApplicationName")
    if app:
        vendor = props.get("Original|ApplicationVendor")
        out.append(f"Original|ApplicationName: {app}" + (f" ({vendor})" if vendor else ""))
    return out


def _fbx_props_child(src: str, out: str) -> None:  # pragma: no cover - runs in the child process
    """Child side of ``fbx_statements``: the scene's document properties {name: text} -> OUT.npz
    (``props``: JSON bytes)."""
    import gc
    gc.disable()  # ufbx objects must not be collected while the scene is alive (ufbx_scene.py)
    import ufbx
    try:
        scene = ufbx.load_file(src, ignore_geometry=True, ignore_animation=True, load_external_files=False,
                               ignore_embedded=True, file_format=ufbx.FileFormat.FBX, no_format_from_content=False)
    except Exception as e:  # a one-line reason for the parent
        sys.stderr.write(f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}\n")
        sys.stderr.flush()
        os._exit(3)
    meta = scene.metadata
    scene_props = meta.scene_props
    plist = list(scene_props.props)  # materialized once: ufbx lists must not be iterated twice
    app = meta.original_application
    keep = [scene, meta, scene_props, plist, *plist, app]  # every object alive until os._exit
    props = {p.name: p.value_str for p in plist if isinstance(p.name, str) and isinstance(p.value_str, str)}
    for key, value in (("Original|ApplicationName", app.name), ("Original|ApplicationVendor", app.vendor)):
        if isinstance(value, str) and value and not props.get(key):
            props[key] = value
    np.savez(out, props=np.frombuffer(json.dumps(props).encode("utf-8"), dtype=np.uint8))
    sys.stdout.flush()
    keep.clear()
    os._exit(0)  # never let the interpreter tear the ufbx scene down


def describe_character(path: str) -> dict:
    """Summary dict of a character file (what ``inspect --json`` prints)."""
    from ..geometry.outer import bind_hidden_faces, hidden_area_fraction

    c = load_character(path)
    sums = c.skin_weights.sum(axis=1)  # (v,)
    hidden = bind_hidden_faces(c.vertices, c.faces) if len(c.faces) else np.zeros(0, dtype=bool)
    used = np.unique(c.skin_joints[c.skin_weights > 0])
    height = humanoid_height(c)
    store_facts(path, c)  # what ``plan`` reads (it loads no character)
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
        "weight_repairs": c.weight_repairs,
        "bind_vs_scene_rest": float(c.report.get("bind_vs_scene_rest", 0.0)),
        "bbox_min": c.vertices.min(axis=0).tolist(),
        "bbox_max": c.vertices.max(axis=0).tolist(),
        "unit_meters": float(c.unit_meters),
        "up_axis": c.up_axis,
        "hidden_faces": int(hidden.sum()),
        "hidden_area_frac": hidden_area_fraction(c.vertices, c.faces, hidden) if len(c.faces) else 0.0,
        "report": c.report,
        "humanoid": describe_humanoid(list(c.joint_names), character_rests(c)),
        "height_m": height,
        "warnings": [w for w in (height_warning(path, height),) if w],
        "states": asset_statements(path),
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
    """Summary of a .glb / .gltf / .fbx / .vrma file that is no character (``why``) but holds
    clips, with the humanoid joints of its skeleton at the file's rest (a .vrma's by its map)."""
    from .clips import read_clip_file
    from .vrm import labels_from_bone_names

    f = read_clip_file(path)
    declared = labels_from_bone_names(f.joint_names) if f.format in ("vrm", "vrma") else ()
    rest = HumanoidRest(np.asarray(f.parents), np.asarray(f.rest)[:, :3, 3], declared=declared)
    return {"kind": "motion", "path": os.fspath(path), "name": Path(path).stem, "sha256": f.sha256,
            "format": f.format, "joints": len(f.joint_names), "joint_names": list(f.joint_names),
            "not_a_character": why, "humanoid": describe_humanoid(list(f.joint_names), [rest]),
            "states": asset_statements(path), **_clip_summary(f)}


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
    known = CHARACTER_EXTENSIONS + (".vrma", ".bvh")
    if ext not in known:
        raise UnsupportedAssetError(path, f"cannot inspect {ext or 'extension-less'} files; expected "
                                          f"{', '.join(known)}")
    if not Path(path).is_file():
        raise FileNotFoundError(f"{path}: no such file")
    try:
        if ext == ".bvh":
            return describe_motion(path)
        if ext == ".vrma":
            return describe_clip_file(path, "a VRM animation (.vrma) is a motion")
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
    joints, shape, file = h["joints"], set(h["by_shape"]), set(h.get("by_file", ()))
    n_named = len(joints) - len(shape) - len(file)
    named = f"{n_named} by {h['convention']} names" if h["convention"] else "names unknown"
    if file:
        named = f"{len(file)} by the file's humanoid map" + (f", {named}" if n_named else "")
    lines = [f"  humanoid: {len(joints)} joints labelled ({named}, {len(shape)} by shape); not placed: "
             f"{', '.join(h['not_placed']) or 'none'}"]
    if h["shape_refused"]:
        lines.append(f"    shape refused: {h['shape_refused']}")
    unlabelled = h.get("unlabelled", [])
    if unlabelled:
        more = f", ... (+{len(unlabelled) - UNLABELLED_SHOWN} more)" if len(unlabelled) > UNLABELLED_SHOWN else ""
        lines.append(f"    unlabelled (kept at rest): {', '.join(unlabelled[:UNLABELLED_SHOWN])}{more}")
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


def _states_lines(d: dict) -> list[str]:
    return [f"  states: {line}" for line in d.get("states", [])]


def _vrm_lines(r: dict) -> list[str]:
    v = r.get("vrm")
    if not isinstance(v, dict):
        return []
    turned = ", turned to face +Z" if v.get("turned") else ""
    off = f"; bones on no skin joint: {', '.join(v['not_joints'])}" if v.get("not_joints") else ""
    return [f"  vrm: VRM {v.get('spec')}, {len(v.get('bones', {}))} humanoid bones on joints, faces "
            f"{v.get('forward')} in the file{turned}{off}"]


def _text(d: dict) -> str:
    if d["kind"] == "motion" and "clips" in d:
        lines = [f"{d['path']}: motion ({d['format']}, {d['joints']} joints; not a character: "
                 f"{d['not_a_character']})"]
        lines += _humanoid_text(d["humanoid"]) if "humanoid" in d else []
        return "\n".join(lines + _states_lines(d) + _clip_lines(d))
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
        f"  weight repairs: {repair_text(d['weight_repairs'])}",
        f"  bind vs scene-graph rest: {d['bind_vs_scene_rest']:.3g} (0 = the rest is the bind pose)",
        f"  units: {d['unit_meters']:g} m per unit, up {d['up_axis']}, bbox {np.round(d['bbox_min'], 4).tolist()} .. "
        f"{np.round(d['bbox_max'], 4).tolist()}",
        f"  hidden surface: {d['hidden_area_frac']:.1%} of the area ({d['hidden_faces']} of {d['faces']} faces "
        f"inside other parts at the bind pose; left out of the training targets)",
    ] + _vrm_lines(r)
    if d.get("height_m") is not None:
        lines.append(f"  height: {d['height_m']:.4g} m (humanoid, as loaded)")
    lines += [f"  warning: {w}" for w in d.get("warnings", [])]
    lines += _states_lines(d) + _humanoid_text(d["humanoid"])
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


if __name__ == "__main__":  # pragma: no cover - the child process entry point of ``fbx_statements``
    if len(sys.argv) != 3:
        sys.stderr.write("usage: python -m datagen.assets.inspect IN.fbx OUT.npz\n")
        sys.exit(2)
    _fbx_props_child(sys.argv[1], sys.argv[2])
