"""Manifests (``manifests/*.toml``): load and validate; ``datagen.plan`` turns one into pairs and shards.

A manifest declares inputs (character and motion globs, or the procedural generator), splits
(held-out characters and clips by rule), pair sampling, geometry parameters and sharding. Every
random draw derives from ``(seed, identity of what is drawn)`` via ``derive_rng``, never from
worker order, so a pair's bytes do not depend on which worker builds it or how many there are.

Schema (every key optional unless marked; unknown keys are errors)::

    [dataset]    name = "demo"        seed = 0
    [characters] globs = ["data/**/*.glb"]            # paths relative to the manifest file
                 procedural = { count = 4, seed = 0 }  # or/and the embedded generator
                 strict_weights = false
                     (false: skin weights are repaired and the repairs counted, assets/weights.py:
                      NaN / inf / negative weights dropped, their rows renormalized, rows left
                      empty filled from the nearest weighted vertex; true: a character whose skin
                      needs any fix fails to load, the error naming the file and the count)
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
                   max_sources = N   (a subset of N sources, drawn by keyed hash across characters and
                                      clips, plan/draw.py; 0 = hold out only, build nothing)
    [pairs]      targets_per_source = 4   skinning = "lbs" | "dqs"
                 sources_per_character = 0   target_clips = 0
                     (0: every clip of a character's pool gives sources, targets from the whole
                      pool, the test protocol; N: each character draws N clips by rendezvous,
                      plan/sources.py, and its sources' targets come from those clips, or from
                      ``target_clips`` more drawn per pool; a grown collection keeps most pairs)
                 bone_noise = 0.0   bone_assign = "weights" | "smoothed"
                     (the source skeleton the projections, radii and bone motions use, as a
                      skeleton extractor would give it: joints off by N(0, (bone_noise x bone
                      length)^2) per axis, bones connected; points' bones from the skin weights
                      or from weights smoothed over the mesh; points and targets unchanged)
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
                 projection = "cylinder" | "line"
                     (where source_proj lies: on the bone's cylinder, the paper's model, or at the
                      closest point of the bone's segment, the ablation's skeleton as lines)
                 target_surface = "outer" | "all"
                     (where target_points and hence completion_anchors are sampled: "outer" skips
                      the character's faces hidden inside other parts at the bind pose,
                      ``geometry/outer.py``; "all" samples every face)
    [shards]     pairs_per_shard = 64   (at most; a split is cut by content, plan/shards.py)
    [eval]       splits = []   surface = 50000   volume = 50000   near = 0   surface_mode = "outer" | "all"
                     (evaluation ground truth, ``datagen/eval/truth.py``, in the pairs of the named
                      splits: outer-surface samples, uniform points in [-1, 1]^3 with signed
                      distance and inside flag, near-surface points; a count of 0 turns its set
                      off; counts without splits are an error, since they would build nothing)

Splits are resolved in file order; ``"rest"`` takes what earlier splits did not hold out. Own
clips are clips like the others for the split rules (sorted among them by id); a character uses
the shared clips of its split and its own.
"""

from __future__ import annotations

import hashlib
import os
try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib
from dataclasses import dataclass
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
              "explicit": ((list,), None), "sources_per_character": ((int,), 0), "target_clips": ((int,), 0),
              "bone_noise": ((float, int), 0.0), "bone_assign": ((str,), "weights")},
    "geometry": {"n_points": ((int,), constants.N_POINTS), "n_anchors": ((int,), constants.N_ANCHORS),
                 "n_completion": ((int,), constants.N_COMPLETION), "alpha": ((float,), constants.WRAP_ALPHA),
                 "offset": ((float,), constants.WRAP_OFFSET), "wrap": ((bool,), True),
                 "wrap_simplify_faces": ((int,), constants.WRAP_SIMPLIFY_FACES),
                 "radius_ratio": ((float,), constants.CYLINDER_RADIUS_RATIO),
                 "extent": ((float,), constants.EXTENT), "point_dtype": ((str,), "float32"),
                 "target_surface": ((str,), "outer"), "projection": ((str,), "cylinder")},
    "shards": {"pairs_per_shard": ((int,), 64)},
    "eval": {"splits": ((list,), []), "surface": ((int,), constants.EVAL_SURFACE),
             "volume": ((int,), constants.EVAL_VOLUME), "near": ((int,), 0), "surface_mode": ((str,), "outer")},
}
_FRAMES = {"mode": ((str,), "stride"), "count": ((int,), 4), "stride": ((int,), 30), "start": ((int,), 0)}
_PROCEDURAL = {"count": ((int,), 4), "seed": ((int,), 0)}
_SPLIT = {"characters": ((str, dict), "rest"), "motions": ((str, dict), "rest"), "max_sources": ((int,), -1)}
_CHOICES = {("motions", "root_translation"): ("drop", "keep"), ("pairs", "skinning"): ("lbs", "dqs"), ("pairs", "bone_assign"): ("weights", "smoothed"),
            ("geometry", "point_dtype"): ("float32", "float16"), ("source_frames", "mode"): ("stride", "random"),
            ("geometry", "target_surface"): ("outer", "all"), ("geometry", "projection"): ("cylinder", "line"), ("eval", "surface_mode"): ("outer", "all")}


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
    if not 0 <= sec["pairs"]["bone_noise"] < float("inf"):
        raise ConfigError(f"pairs.bone_noise must be >= 0 (a fraction of each bone's length), got {sec['pairs']['bone_noise']}")
    for key in ("sources_per_character", "target_clips"):
        if sec["pairs"][key] < 0:
            raise ConfigError(f"pairs.{key} must be >= 0, got {sec['pairs'][key]}")
    if sec["pairs"]["target_clips"] and not sec["pairs"]["sources_per_character"]:
        raise ConfigError("pairs.target_clips needs pairs.sources_per_character > 0 (without it every clip of the "
                          "pool is a source and targets come from the whole pool)")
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
    counts = sorted(set(data.get("eval", {})) - {"splits"})
    if counts and not ev["splits"]:
        raise ConfigError(f"[eval] sets {', '.join('eval.' + k for k in counts)} but no splits, so no ground truth "
                          f"would be built: name them (eval.splits = [\"test\"]) or remove those keys")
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
