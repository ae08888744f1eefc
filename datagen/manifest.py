"""Manifests (``manifests/*.toml``): load, validate, and enumerate pairs and shards deterministically.

A manifest declares inputs (character and motion globs, or the procedural generator), splits
(held-out characters and clips by rule), pair sampling, geometry parameters and sharding. Every
random draw derives from ``(seed, identity of what is drawn)`` via ``derive_rng``, never from
worker order, so a pair's bytes do not depend on which worker builds it or how many there are.

Schema (every key optional unless marked; unknown keys are errors)::

    [dataset]    name = "demo"        seed = 0
    [characters] globs = ["data/**/*.glb"]            # paths relative to the manifest file
                 procedural = { count = 4, seed = 0 }  # or/and the embedded generator
                 strict_weights = false
    [motions]    globs = [...]   procedural = true   root_translation = "drop" | "keep"
                 joint_map = { "CharacterJoint" = "ClipJoint" }
                 own_clips = false   fps = 0.0
                     (globs take .bvh, and .fbx / .glb / .gltf files: each FBX take and glTF
                      animation that moves a node is a clip ``<file id>#<clip>``, see
                      assets/clips.py; a file with a skeleton and no mesh will do. ``fps``
                      samples those clips; 0 = each clip's own key rate, else 30; BVH clips
                      keep their frames. ``own_clips``: every character's own clips are
                      motions of that character alone, applied to its skeleton without
                      retargeting (a clip of the character's own file always is), and a
                      character's own clips and its other clips form two pools: a source's
                      targets come from its clip's pool, so a rig no other clip can drive
                      still gets all its pairs)
    [splits.NAME]  characters = "rest" | { first = N } | { last = N } | { names = [...] }
                   motions    = (same rules)
                   max_sources = N   (a named subset: the first N sources; 0 = hold out only, build nothing)
    [pairs]      targets_per_source = 4   skinning = "lbs" | "dqs"
                 source_frames = { mode = "stride" | "random", count = 4, stride = 30, start = 0 }
                 rest_source_prob = 0.1   rest_target_prob = 0.1   finger_prob = 0.5   twist_deg = 0
                 explicit = [{ pair_id, split, character, source = { motion, frame },
                               target = { motion, frame }, target_index }, ...]
                     (a resolved list, as `datagen select-stress` writes: exactly these pairs are
                      built, grouped into sources in list order; splits then only hold out)
    [geometry]   n_points = 32768  n_anchors = 4096  n_completion = 512  alpha = 0.02
                 offset = 0.001  wrap = true  radius_ratio = 0.25  extent = 0.95
                 wrap_simplify_faces = 100000
                     (meshes with at least this many faces are wrapped simplified within a quarter
                      offset, inside regions skinned alike, ``wrap.simplified_input``; 0: never)
                 point_dtype = "float32" | "float16"
                 target_surface = "outer" | "all"
                     (where target_points and hence completion_anchors are sampled: "outer" skips
                      the character's faces hidden inside other parts at the bind pose,
                      ``geometry/outer.py``; "all" samples every face)
    [shards]     pairs_per_shard = 64
    [eval]       splits = []   surface = 50000   volume = 50000   near = 0   surface_mode = "outer" | "all"
                     (evaluation ground truth, ``datagen/eval/truth.py``, in the pairs of the named
                      splits: outer-surface samples, uniform points in [-1, 1]^3 with signed
                      distance and inside flag, near-surface points; a count of 0 turns its set
                      off, no splits turns it all off and the shards are as without [eval])

Splits are resolved in file order; ``"rest"`` takes what earlier splits did not hold out. Own
clips are clips like the others for the split rules (sorted among them by id); a character uses
the shared clips of its split and its own.
"""

from __future__ import annotations

import glob
import hashlib
import json
import os
import sys
try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import constants
from .errors import ConfigError

# ------------------------------------------------------------------------------------- schema
_SCHEMA: dict[str, dict[str, tuple]] = {
    # section -> key -> (allowed types, default)
    "dataset": {"name": ((str,), "dataset"), "seed": ((int,), 0)},
    "characters": {"globs": ((list,), []), "procedural": ((dict,), None), "strict_weights": ((bool,), False)},
    "motions": {"globs": ((list,), []), "procedural": ((bool,), False),
                "root_translation": ((str,), "drop"), "joint_map": ((dict,), {}),
                "own_clips": ((bool,), False), "fps": ((float,), 0.0)},
    "pairs": {"targets_per_source": ((int,), 4), "skinning": ((str,), "lbs"), "source_frames": ((dict,), {}),
              "rest_source_prob": ((float, int), 0.1), "rest_target_prob": ((float, int), 0.1),
              "finger_prob": ((float, int), 0.5), "twist_deg": ((float, int), 0.0),
              "explicit": ((list,), None)},
    "geometry": {"n_points": ((int,), constants.N_POINTS), "n_anchors": ((int,), constants.N_ANCHORS),
                 "n_completion": ((int,), constants.N_COMPLETION), "alpha": ((float,), constants.WRAP_ALPHA),
                 "offset": ((float,), constants.WRAP_OFFSET), "wrap": ((bool,), True),
                 "wrap_simplify_faces": ((int,), constants.WRAP_SIMPLIFY_FACES),
                 "radius_ratio": ((float,), constants.CYLINDER_RADIUS_RATIO),
                 "extent": ((float,), constants.EXTENT), "point_dtype": ((str,), "float32"),
                 "target_surface": ((str,), "outer")},
    "shards": {"pairs_per_shard": ((int,), 64)},
    "eval": {"splits": ((list,), []), "surface": ((int,), constants.EVAL_SURFACE),
             "volume": ((int,), constants.EVAL_VOLUME), "near": ((int,), 0), "surface_mode": ((str,), "outer")},
}
_FRAMES = {"mode": ((str,), "stride"), "count": ((int,), 4), "stride": ((int,), 30), "start": ((int,), 0)}
_PROCEDURAL = {"count": ((int,), 4), "seed": ((int,), 0)}
_SPLIT = {"characters": ((str, dict), "rest"), "motions": ((str, dict), "rest"), "max_sources": ((int,), -1)}
_CHOICES = {("motions", "root_translation"): ("drop", "keep"), ("pairs", "skinning"): ("lbs", "dqs"),
            ("geometry", "point_dtype"): ("float32", "float16"), ("source_frames", "mode"): ("stride", "random"),
            ("geometry", "target_surface"): ("outer", "all"), ("eval", "surface_mode"): ("outer", "all")}


def _check_table(where: str, table: dict, spec: dict) -> dict:
    """Fill defaults and type-check one table; unknown keys and bad types are ConfigErrors."""
    if not isinstance(table, dict):
        raise ConfigError(f"[{where}] must be a table, got {type(table).__name__}")
    out = {}
    for key in table:
        if key not in spec:
            raise ConfigError(f"unknown key {where}.{key}; allowed: {', '.join(sorted(spec))}")
    for key, (types, default) in spec.items():
        value = table.get(key, default)
        if float in types:
            types = (*types, int)
        if value is not None and not isinstance(value, types) or isinstance(value, bool) and bool not in types:
            names = " or ".join(t.__name__ for t in types)
            raise ConfigError(f"{where}.{key} must be {names}, got {value!r}")
        section = where.split(".")[-1]
        if (section, key) in _CHOICES and value not in _CHOICES[section, key]:
            raise ConfigError(f"{where}.{key} must be one of {_CHOICES[section, key]}, got {value!r}")
        out[key] = float(value) if float in types and isinstance(value, int) else value
    return out


@dataclass(slots=True)
class Manifest:
    """A validated manifest: sections as plain dicts with defaults filled, plus where it came from."""

    path: Path
    dataset: dict
    characters: dict
    motions: dict
    splits: dict
    pairs: dict
    geometry: dict
    shards: dict
    eval: dict
    text_sha256: str

    @property
    def seed(self) -> int:
        return self.dataset["seed"]

    @property
    def base(self) -> Path:
        return self.path.parent

    def eval_for(self, split: str) -> dict | None:
        """The ground truth the pairs of ``split`` carry: ``{surface, volume, near, surface_mode}``,
        None when ``[eval] splits`` does not name the split or every count is 0."""
        e = self.eval
        if split not in e["splits"] or not (e["surface"] or e["volume"] or e["near"]):
            return None
        return {k: e[k] for k in ("surface", "volume", "near", "surface_mode")}


def load_manifest(path: str | os.PathLike) -> Manifest:
    """Read and validate a manifest TOML file."""
    path = Path(path)
    try:
        raw = path.read_bytes()
        data = tomllib.loads(raw.decode("utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"manifest {path} does not exist") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(f"manifest {path} is not valid TOML: {e}") from None
    unknown = set(data) - set(_SCHEMA) - {"splits"}
    if unknown:
        raise ConfigError(f"unknown section(s) {sorted(unknown)} in {path}; allowed: "
                          f"{', '.join(sorted(set(_SCHEMA) | {'splits'}))}")
    sec = {name: _check_table(name, data.get(name, {}), spec) for name, spec in _SCHEMA.items()}
    sec["pairs"]["source_frames"] = _check_table("pairs.source_frames", sec["pairs"]["source_frames"], _FRAMES)
    if sec["characters"]["procedural"] is not None:
        sec["characters"]["procedural"] = _check_table("characters.procedural", sec["characters"]["procedural"], _PROCEDURAL)
    splits = data.get("splits", {"train": {}})
    if not isinstance(splits, dict) or not splits:
        raise ConfigError("[splits] must hold at least one [splits.NAME] table")
    sec["splits"] = {name: _check_table(f"splits.{name}", t, _SPLIT) for name, t in splits.items()}
    for name, split in sec["splits"].items():
        for key in ("characters", "motions"):
            _check_rule(f"splits.{name}.{key}", split[key])
        if split["max_sources"] < -1:
            raise ConfigError(f"splits.{name}.max_sources must be >= 0, got {split['max_sources']}")
    for key in ("rest_source_prob", "rest_target_prob", "finger_prob"):
        if not 0.0 <= sec["pairs"][key] <= 1.0:
            raise ConfigError(f"pairs.{key} must be in [0, 1], got {sec['pairs'][key]}")
    for key in ("n_points", "n_anchors", "n_completion"):
        if sec["geometry"][key] <= 0:
            raise ConfigError(f"geometry.{key} must be > 0, got {sec['geometry'][key]}")
    if sec["geometry"]["wrap_simplify_faces"] < 0:
        raise ConfigError(f"geometry.wrap_simplify_faces must be >= 0, got {sec['geometry']['wrap_simplify_faces']}")
    g = sec["geometry"]
    if g["n_anchors"] > g["n_points"] or g["n_completion"] > g["n_points"]:
        raise ConfigError(f"geometry.n_anchors ({g['n_anchors']}) and n_completion ({g['n_completion']}) "
                          f"must not exceed n_points ({g['n_points']})")
    if g["alpha"] <= 0 or g["offset"] <= 0 or not 0 < g["extent"] <= 1 or g["radius_ratio"] <= 0:
        raise ConfigError("geometry.alpha, offset, radius_ratio must be > 0 and extent in (0, 1]")
    if sec["pairs"]["targets_per_source"] < 1 or sec["shards"]["pairs_per_shard"] < 1:
        raise ConfigError("pairs.targets_per_source and shards.pairs_per_shard must be >= 1")
    if not sec["characters"]["globs"] and sec["characters"]["procedural"] is None:
        raise ConfigError("[characters] needs globs or procedural")
    if not sec["motions"]["globs"] and not sec["motions"]["procedural"] and not sec["motions"]["own_clips"]:
        raise ConfigError("[motions] needs globs, procedural = true or own_clips = true")
    if not 0 <= sec["motions"]["fps"] < float("inf"):
        raise ConfigError(f"motions.fps must be > 0 (or 0: each clip's own key rate), got {sec['motions']['fps']}")
    ev = sec["eval"]
    unknown = [x for x in ev["splits"] if not isinstance(x, str) or x not in sec["splits"]]
    if unknown:
        raise ConfigError(f"eval.splits {unknown} are not among the splits {sorted(sec['splits'])}")
    for key in ("surface", "volume", "near"):
        if ev[key] < 0:
            raise ConfigError(f"eval.{key} must be >= 0 (0 turns it off), got {ev[key]}")
    return Manifest(path=path.resolve(), text_sha256=hashlib.sha256(raw).hexdigest(), **sec)


def _check_rule(where: str, rule) -> None:
    if rule == "rest":
        return
    if isinstance(rule, dict) and len(rule) == 1:
        (k, v), = rule.items()
        if k in ("first", "last") and isinstance(v, int) and v >= 0:
            return
        if k == "names" and isinstance(v, list) and all(isinstance(x, str) for x in v):
            return
    raise ConfigError(f"{where} must be \"rest\", {{first = N}}, {{last = N}} or {{names = [...]}}, got {rule!r}")


# ------------------------------------------------------------------------------ deterministic rng
def derive_rng(seed: int, *parts) -> np.random.Generator:
    """A generator that depends only on ``seed`` and the identity ``parts`` (strings/ints)."""
    digest = hashlib.sha256("\x1f".join(map(str, parts)).encode()).digest()
    return np.random.default_rng([int(seed) & 0xFFFFFFFF, *np.frombuffer(digest[:16], np.uint32).tolist()])


# ------------------------------------------------------------------------------------ the plan
@dataclass(slots=True, frozen=True)
class PoseRef:
    """A pose: a clip id and frame, or ``("rest", -1)`` for the bind pose."""

    motion: str
    frame: int

    def __str__(self) -> str:
        return f"{self.motion}:{self.frame}"


@dataclass(slots=True, frozen=True)
class PairSpec:
    """Everything that identifies one pair; its bytes depend on this and the manifest only."""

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

    @classmethod
    def from_dict(cls, d: dict) -> "SourceSpec":
        """Inverse of ``dataclasses.asdict`` (tasks travel to workers as JSON)."""
        pairs = [PairSpec(p["pair_id"], p["split"], p["character"], PoseRef(**p["source"]), PoseRef(**p["target"]),
                          p["target_index"]) for p in d["pairs"]]
        return cls(d["split"], d["character"], PoseRef(**d["source"]), pairs)


@dataclass(slots=True)
class ShardSpec:
    split: str
    index: int  # index within its split
    sources: list[SourceSpec]

    @property
    def name(self) -> str:
        from .shards.writer import shard_name

        return f"{self.split}/{shard_name(self.index)}"

    @property
    def pair_ids(self) -> list[str]:
        return [p.pair_id for s in self.sources for p in s.pairs]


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

    def pairs(self) -> list[PairSpec]:
        return [p for sh in self.shards for s in sh.sources for p in s.pairs]


def _resolve_globs(base: Path, patterns: list[str], kinds: tuple[str, ...], empty: list | None = None,
                   section: str = "") -> dict[str, str]:
    """id -> absolute path of the files the patterns match; a pattern that matches no file of
    ``kinds`` is appended to ``empty`` as (section, pattern, the absolute pattern it tried)."""
    out = {}
    for pat in patterns:
        full = pat if os.path.isabs(pat) else str(base / pat)
        matches = sorted(glob.glob(full, recursive=True))
        # ids are relative to the folder before the first wildcard ("data/**/*.glb" -> "data")
        prefix = full.split("*", 1)[0] if "*" in full else full
        root = Path(prefix) if prefix.endswith(os.sep) else Path(prefix).parent
        found = 0
        for m in matches:
            if Path(m).suffix.lower() not in kinds or not os.path.isfile(m):
                continue
            found += 1
            try:
                ident = Path(m).resolve().relative_to(root.resolve()).as_posix()
            except ValueError:
                ident = Path(m).name
            out.setdefault(ident, str(Path(m).resolve()))
        if not found and empty is not None:
            empty.append((section, pat, os.path.normpath(full)))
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
    return [x for x in items if x in v]


CACHE_ENV = "DATAGEN_CACHE"


def procedural_dir(manifest: Manifest) -> Path:
    """Where the procedural characters and clips of this manifest live: a cache shared by runs
    (``$DATAGEN_CACHE``, default ``~/.cache/datagen``), keyed by count, seed and project version.
    Generation is deterministic, so every machine of a cluster makes the same bytes."""
    from . import __version__

    p = manifest.characters["procedural"] or {"count": 1, "seed": 0}
    root = Path(os.environ.get(CACHE_ENV) or Path.home() / ".cache" / "datagen")
    return root / f"procedural-v{__version__}-n{p['count']}-s{p['seed']}"


def ensure_procedural(manifest: Manifest) -> Path | None:
    """Write the procedural characters and clips once; returns their folder (None if unused)."""
    if manifest.characters["procedural"] is None and not manifest.motions["procedural"]:
        return None
    from .assets.procedural import write_assets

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


def make_plan(manifest: Manifest) -> Plan:
    """Resolve inputs and enumerate every pair and shard, deterministically."""
    from .assets.bvh import read_bvh
    from .assets.clips import CLIP_EXTENSIONS

    empty: list[tuple[str, str, str]] = []
    characters = _resolve_globs(manifest.base, manifest.characters["globs"], (".glb", ".gltf", ".fbx"), empty,
                                "characters")
    motions = _resolve_globs(manifest.base, manifest.motions["globs"], (".bvh",) + CLIP_EXTENSIONS, empty, "motions")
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
        if Path(path).suffix.lower() != ".bvh":
            _add_clips(plan, ident, path, fps, None)
            continue
        plan.motions[ident] = path
        try:
            plan.motion_frames[ident] = read_bvh(path).n_frames
        except Exception as e:  # reported per pair at build time; the plan stays complete
            plan.input_errors[ident] = f"{type(e).__name__}: {e}"
            plan.motion_frames[ident] = 0
    if manifest.motions["own_clips"]:
        for cid, path in plan.characters.items():
            _add_clips(plan, cid, path, fps, cid)
    plan.motions = dict(sorted(plan.motions.items()))
    _enumerate(plan)
    return plan


def _add_clips(plan: Plan, ident: str, path: str, fps: float | None, owner: str | None) -> None:
    """The clips of a .glb / .gltf / .fbx file as motions ``<ident>#<clip>`` -> ``<path>#<clip>``
    (own clips of character ``owner`` when given). Clips that move no node are left out (a
    motion file without any is reported); an unreadable file stays as one id with 0 frames, so
    that its error is recorded per pair at build time."""
    from .assets.clips import read_clip_file

    try:
        clips = [c for c in read_clip_file(path).clips if c.keys]
        entries = [(f"{ident}#{c.ident}", f"{path}#{c.ident}", c.n_frames(fps)) for c in clips]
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


def _explicit_sources(plan: Plan, entries: list) -> list[SourceSpec]:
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
        want = f"{spec.character}|{src}|{tgt}|{skin}|{spec.target_index}"
        if spec.pair_id != want:
            raise ConfigError(f"{where}.pair_id {spec.pair_id!r} does not match its fields ({want!r})")
        key = (spec.split, spec.character, src)
        groups.setdefault(key, SourceSpec(spec.split, spec.character, src, [])).pairs.append(spec)
    return list(groups.values())


def _shard(plan: Plan, split: str, sources: list[SourceSpec]) -> None:
    """Cut one split's sources into shards of about pairs_per_shard pairs (sources kept whole)."""
    per_shard = plan.manifest.shards["pairs_per_shard"]
    shards: list[list[SourceSpec]] = [[]]
    count = 0
    for s in sources:
        if shards[-1] and count + len(s.pairs) > per_shard:
            shards.append([])
            count = 0
        shards[-1].append(s)
        count += len(s.pairs)
    plan.shards += [ShardSpec(split, i, sh) for i, sh in enumerate(shards) if sh]


def _enumerate(plan: Plan) -> None:
    m = plan.manifest
    if m.pairs["explicit"] is not None:
        sources = _explicit_sources(plan, m.pairs["explicit"])
        for split in dict.fromkeys(s.split for s in sources):
            _shard(plan, split, [s for s in sources if s.split == split])
        return
    seed = m.seed
    pairs_cfg = m.pairs
    fr = pairs_cfg["source_frames"]
    char_ids, clip_ids = list(plan.characters), list(plan.motions)
    own: dict[str, set[str]] = {}  # character -> the clips of its own file (own_clips only)
    if m.motions["own_clips"]:
        from .assets.clips import split_clip_ref

        by_file: dict[str, set[str]] = {}
        for mid, ref in plan.motions.items():
            by_file.setdefault(split_clip_ref(ref)[0], set()).add(mid)
        own = {c: by_file.get(path, set()) for c, path in plan.characters.items()}
    taken_c: set[str] = set()
    taken_m: set[str] = set()
    for split, rule in m.splits.items():
        chars = _take(char_ids, rule["characters"], taken_c)
        clips = _take(clip_ids, rule["motions"], taken_m)
        taken_c.update(chars)
        taken_m.update(clips)
        sources: list[SourceSpec] = []
        for c in chars:
            mine = [x for x in clips if plan.clip_owner.get(x, c) == c]  # shared clips and c's own
            own_c = own.get(c, set())
            pools = {True: [x for x in mine if x in own_c], False: [x for x in mine if x not in own_c]}
            for clip in mine:
                pool = pools[clip in own_c]  # targets from the source clip's pool
                n = plan.motion_frames[clip]
                rng = derive_rng(seed, "frames", c, clip)
                # a broken clip still yields one source so its failure is recorded per pair
                frames = [0] if n == 0 else _frames(n, fr, rng)
                for f in frames:
                    rng = derive_rng(seed, "source", c, clip, f)
                    src = PoseRef("rest", -1) if rng.random() < pairs_cfg["rest_source_prob"] else PoseRef(clip, int(f))
                    sources.append(_targets(split, c, src, pool, plan, rng, pairs_cfg))
        # a source appears once per split even when several clips drew the rest pose
        seen, unique = set(), []
        for s in sources:
            if s.source_id not in seen:
                seen.add(s.source_id)
                unique.append(s)
        if rule["max_sources"] >= 0:
            unique = unique[: rule["max_sources"]]
        _shard(plan, split, unique)


def _frames(n: int, fr: dict, rng: np.random.Generator) -> list[int]:
    from .poses import select_frames

    return select_frames(n, fr["count"], fr["stride"], fr["start"], rng, fr["mode"]).tolist() or [0]


def _targets(split, character, src, clips, plan, rng, cfg) -> SourceSpec:
    skin = cfg["skinning"]
    pairs = []
    for i in range(cfg["targets_per_source"]):
        if rng.random() < cfg["rest_target_prob"]:
            tgt = PoseRef("rest", -1)
        else:
            clip = clips[int(rng.integers(len(clips)))]
            n = max(plan.motion_frames[clip], 1)
            tgt = PoseRef(clip, int(rng.integers(n)))
        pid = f"{character}|{src}|{tgt}|{skin}|{i}"
        pairs.append(PairSpec(pid, split, character, src, tgt, i))
    return SourceSpec(split, character, src, pairs)


# --------------------------------------------------------------------------------------- plan CLI
def estimate_pair_bytes(geometry: dict, n_joints: int = 67) -> int:
    """Stored bytes of one pair before compression (zstd saves little on float samples)."""
    item = 2 if geometry["point_dtype"] == "float16" else 4
    n, a, c = geometry["n_points"], geometry["n_anchors"], geometry["n_completion"]
    per_point = item * (6 + 3 + 3 + 6) + 4  # source/target points, projections, source_bone
    return n * per_point + a * (4 + 3 * item) + c * 4 * item + n_joints * (6 + 6 + 1 + 16) * 4 + 512


def check_inputs(plan: Plan) -> None:
    """Warn on stderr about each glob that matched no file; a ``ConfigError`` naming them when
    the manifest found no character or no motion at all (nothing could be built)."""
    for section, pattern, where in plan.empty_globs:
        print(f"warning: [{section}] glob {pattern!r} matched no file (looked for {where})", file=sys.stderr)
    missing = [what for what, found in (("character", plan.characters), ("motion", plan.motions)) if not found]
    if missing:
        why = (f"expected files at {', '.join(where for _, _, where in plan.empty_globs)}" if plan.empty_globs
               else "the files found hold no clip that moves a node")
        raise ConfigError(f"no input: found no {' and no '.join(missing)} ({why})")


def estimate_eval_bytes(eval: dict | None) -> int:
    """Stored bytes of one pair's ground truth (``Manifest.eval_for``; None: 0)."""
    if not eval:
        return 0
    return eval["surface"] * 24 + (eval["volume"] + eval["near"]) * (12 + 4) + (eval["volume"] + eval["near"]) // 8


def cmd_plan(args) -> int:
    plan = make_plan(load_manifest(args.manifest))
    check_inputs(plan)
    m = plan.manifest
    print(f"manifest {m.path} (dataset {m.dataset['name']!r}, seed {m.seed})")
    own = f" ({len(plan.clip_owner)} own clips)" if plan.clip_owner else ""
    print(f"  characters: {len(plan.characters)}   motions: {len(plan.motions)}{own}")
    for ident, reason in plan.input_errors.items():
        print(f"  unreadable input {ident}: {reason}")
    per_pair = estimate_pair_bytes(m.geometry)
    total = total_bytes = 0
    for split in m.splits:
        shards = [s for s in plan.shards if s.split == split]
        n_src = sum(len(s.sources) for s in shards)
        n_pairs = sum(len(s.pair_ids) for s in shards)
        total += n_pairs
        split_bytes = n_pairs * (per_pair + estimate_eval_bytes(m.eval_for(split)))
        total_bytes += split_bytes
        print(f"  split {split:>12}: {n_pairs} pairs from {n_src} sources in {len(shards)} shards, "
              f"~{split_bytes / 2**20:.1f} MiB" + (" with ground truth" if m.eval_for(split) else ""))
    print(f"  total: {total} pairs, ~{total_bytes / 2**20:.1f} MiB ({per_pair / 2**20:.2f} MiB per pair"
          " without ground truth)")
    n_sources = sum(len(s.sources) for s in plan.shards)
    n_eval = sum(len(sh.pair_ids) for sh in plan.shards if m.eval_for(sh.split))
    print(f"  estimate: ~{estimate_core_hours(n_sources, total, n_eval):.3g} core-hours ({n_sources} sources x "
          f"{constants.COST_SOURCE_SECONDS:g} s + {total} pairs x {constants.COST_PAIR_SECONDS:g} s"
          + (f" + {n_eval} ground truths x {constants.COST_EVAL_SECONDS:g} s" if n_eval else "")
          + f", from {constants.COST_MACHINE})")
    return 0


def estimate_core_hours(n_sources: int, n_pairs: int, n_eval: int = 0) -> float:
    """Core-hours of a build of ``n_sources`` sources and ``n_pairs`` pairs, ``n_eval`` of them
    with ground truth, by the cost model of ``constants`` (per-stage seconds of bench/pair.py and
    bench/eval.py)."""
    return (n_sources * constants.COST_SOURCE_SECONDS + n_pairs * constants.COST_PAIR_SECONDS
            + n_eval * constants.COST_EVAL_SECONDS) / 3600.0

