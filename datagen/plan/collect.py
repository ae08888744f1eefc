"""A plan's inputs: the files the globs match, the procedural assets, and every clip's length.

Clip lengths come from what is cheap to read: a BVH file's header (its ``Frames:`` line), the
clip cache for FBX / glTF / VRM / VRMA files (``assets.clips.list_clips``, decoded once per machine), never
a full parse per plan. An unreadable input is kept with 0 frames and its reason, so that the
build records its failure per pair and the rest of the plan stands.
"""

from __future__ import annotations

import glob
import os
from pathlib import Path

from ..assets.loader import CHARACTER_EXTENSIONS  # .glb, .gltf, .fbx, .vrm: the loader's own list
from ..cache import cache_root
from ..errors import ConfigError
from ..manifest import Manifest
from .specs import Plan


def resolve_globs(base: Path, patterns: list[str], kinds: tuple[str, ...], empty: list | None = None,
                  section: str = "") -> dict[str, str]:
    """id -> absolute path of the files the patterns match; a pattern that matches no file of
    ``kinds`` is appended to ``empty`` as (section, pattern, the absolute pattern it tried).

    Ids are the matched paths relative to the folder before the pattern's first wildcard
    (``data/**/*.glb`` -> relative to ``data``), symlinks not followed, so a folder of links
    keeps its own names; the path is the file the link points to.
    """
    out = {}
    for pat in patterns:
        full = pat if os.path.isabs(pat) else str(base / pat)
        prefix = full.split("*", 1)[0] if "*" in full else full
        root = os.path.abspath(prefix if prefix.endswith(os.sep) else os.path.dirname(prefix))
        found = 0
        for m in sorted(glob.glob(full, recursive=True)):
            if os.path.splitext(m)[1].lower() not in kinds or not os.path.isfile(m):
                continue
            found += 1
            rel = os.path.relpath(os.path.abspath(m), root)
            ident = Path(rel).as_posix() if not rel.startswith("..") else os.path.basename(m)
            out.setdefault(ident, os.path.realpath(m))
        if not found and empty is not None:
            empty.append((section, pat, os.path.normpath(full)))
    return out


def procedural_dir(manifest: Manifest) -> Path:
    """Where the procedural characters and clips of this manifest live: a cache shared by runs
    (``cache.cache_root()``), keyed by count, seed and project version. Generation is
    deterministic, so every machine of a cluster makes the same bytes."""
    from .. import __version__

    p = manifest.characters["procedural"] or {"count": 1, "seed": 0}
    return cache_root() / f"procedural-v{__version__}-n{p['count']}-s{p['seed']}"


def ensure_procedural(manifest: Manifest) -> Path | None:
    """Write the procedural characters and clips once; returns their folder (None if unused)."""
    if manifest.characters["procedural"] is None and not manifest.motions["procedural"]:
        return None
    from ..assets.procedural import write_assets

    folder = procedural_dir(manifest)
    if not folder.is_dir():
        p = manifest.characters["procedural"] or {"count": 1, "seed": 0}
        tmp = folder.with_name(f".{folder.name}.tmp-{os.getpid()}")
        write_assets(tmp, p["count"], p["seed"])
        try:
            os.replace(tmp, folder)  # atomic: a folder is either complete or absent
        except OSError:  # another process won the race; its files are identical
            import shutil
            shutil.rmtree(tmp, ignore_errors=True)
    return folder


def collect_inputs(manifest: Manifest) -> Plan:
    """A plan with its inputs resolved (characters, clips and their lengths) and no shards yet."""
    from ..assets.clips import CLIP_EXTENSIONS

    empty: list[tuple[str, str, str]] = []
    characters = resolve_globs(manifest.base, manifest.characters["globs"], CHARACTER_EXTENSIONS, empty,
                               "characters")
    motions = resolve_globs(manifest.base, manifest.motions["globs"], (".bvh",) + CLIP_EXTENSIONS, empty, "motions")
    folder = ensure_procedural(manifest)
    if folder is not None:
        if manifest.characters["procedural"] is not None:
            for p in sorted((folder / "characters").glob("*.glb")):
                characters.setdefault(p.stem, str(p))
        if manifest.motions["procedural"]:
            for p in sorted((folder / "motions").glob("*.bvh")):
                motions.setdefault(p.stem, str(p))
    plan = Plan(manifest, dict(sorted(characters.items())), {}, {}, empty_globs=empty)
    fps = manifest.motions["fps"]
    for ident, path in sorted(motions.items()):
        if os.path.splitext(path)[1].lower() != ".bvh":
            _add_clips(plan, ident, path, fps, None)
        else:
            _add_bvh(plan, ident, path)
    if manifest.motions["own_clips"]:
        for cid, path in plan.characters.items():
            _add_clips(plan, cid, path, fps, cid)
    plan.motions = dict(sorted(plan.motions.items()))
    return plan


def _add_bvh(plan: Plan, ident: str, path: str) -> None:
    from ..assets.bvh import bvh_frame_count

    plan.motions[ident] = path
    try:
        plan.motion_frames[ident] = bvh_frame_count(path)
    except Exception as e:  # reported per pair at build time; the plan stays complete
        plan.input_errors[ident] = f"{type(e).__name__}: {e}"
        plan.motion_frames[ident] = 0


def _add_clips(plan: Plan, ident: str, path: str, fps: float | None, owner: str | None) -> None:
    """The clips of a .glb / .gltf / .fbx / .vrm / .vrma file as motions ``<ident>#<clip>`` -> ``<path>#<clip>``
    (own clips of character ``owner`` when given). Clips that move no node are left out (a
    motion file without any is reported); an unreadable file stays as one id with 0 frames, so
    that its error is recorded per pair at build time."""
    from ..assets.clips import list_clips

    try:
        entries = [(f"{ident}#{clip}", f"{path}#{clip}", n) for clip, n in list_clips(path, fps)]
    except Exception as e:
        plan.input_errors[ident] = f"{type(e).__name__}: {e}"
        entries = [(ident, path, 0)]
    else:
        if not entries and owner is None:
            plan.input_errors[ident] = "no clip in the file moves a node (not a motion)"
    for mid, value, n in entries:
        if mid in plan.motions:  # already a shared clip ([motions] globs): not an own clip
            if plan.motions[mid] != value:
                raise ConfigError(f"motion id {mid!r} names two inputs: {plan.motions[mid]} and {value}")
            continue
        plan.motions[mid], plan.motion_frames[mid] = value, n
        if owner is not None:
            plan.clip_owner[mid] = owner
