"""Load any supported character file.

``load_character(path)`` dispatches on the extension (.glb / .gltf -> glTF reader, .vrm -> the
glTF reader and the file's VRM extension (``vrm.vrm_character``: its humanoid map in the report,
a VRM 0.x avatar turned to face +Z), .fbx -> ufbx reader in a child process); anything else (a
.vrma animation included: it is a motion) is an ``UnsupportedAssetError``. What the readers
share lives in ``readers.py``: they import it, never this module, so imports only go one way. The
readers are imported when a file is read (a cached load needs neither them nor scipy.spatial).

``load_character(path, cache=True)`` keeps what a .glb or .fbx file loads to in the machine's
cache (``$DATAGEN_CACHE/characters``, ``datagen.cache``), keyed by the file's bytes, ``strict``,
the readers' code and the versions of the libraries they use: a build's later shards read the
arrays instead of parsing the file again (an FBX costs a child interpreter). A .gltf file, or a
.glb / .vrm whose buffers name other files, is always read (its key would have to cover those files).
"""

from __future__ import annotations

import json
import os
import struct
from pathlib import Path

import numpy as np

from ..errors import AssetFormatError, UnsupportedAssetError
from .character import Character

CHARACTER_EXTENSIONS = (".glb", ".gltf", ".fbx", ".vrm")
CACHE_KIND = "characters"
#: the modules a character file is read with (their fingerprint keys a cached load)
READER_MODULES = ("datagen.assets.loader", "datagen.assets.gltf", "datagen.assets.gltf_codecs", "datagen.assets.vrm",
                  "datagen.assets.fbx",
                  "datagen.assets.ufbx_scene",
                  "datagen.assets.readers", "datagen.assets.weights", "datagen.assets.skeleton_maps",
                  "datagen.assets.character", "datagen.joint_names", "datagen.geometry.transforms",
                  "datagen.constants", "datagen.errors")
READER_LIBRARIES = ("numpy", "scipy", "ufbx", "DracoPy")
_ARRAYS = ("vertices", "faces", "parents", "bind_global", "inverse_bind", "skin_joints", "skin_weights",
           "rest_translation", "rest_rotation", "rest_scale", "base", "joint_nodes")
#: the arrays of a cached load: name -> (dtype kind, shape), None any length (``cache.conforms``)
_SPEC = {"vertices": ("f", (None, 3)), "faces": ("i", (None, 3)), "parents": ("i", (None,)),
         "bind_global": ("f", (None, 4, 4)), "inverse_bind": ("f", (None, 4, 4)), "skin_joints": ("i", (None, None)),
         "skin_weights": ("f", (None, None)), "rest_translation": ("f", (None, 3)), "rest_rotation": ("f", (None, 4)),
         "rest_scale": ("f", (None, 3)), "base": ("f", (None, 4, 4)), "joint_nodes": ("i", (None,)),
         "joint_names": ("U", (None,)), "unit_meters": ("f", ()), "up_axis": ("U", ()), "report": ("U", ())}


def load_character(path: str | os.PathLike, strict: bool = False, cache: bool = False) -> Character:
    """Read a rigged character (.glb, .gltf, .vrm, .fbx) into a ``Character`` in world space at
    bind pose.

    ``strict`` turns every weight-hygiene fix into a ``SkinError``. ``cache``: through the
    machine's cache (see the module docstring); the character is the same either way.
    """
    ext = Path(path).suffix.lower()
    if ext == ".vrma":
        raise UnsupportedAssetError(path, "a .vrma file is a VRM animation (a motion: --motion, [motions] globs), "
                                          f"not a character; expected one of {', '.join(CHARACTER_EXTENSIONS)}")
    if ext not in CHARACTER_EXTENSIONS:
        raise UnsupportedAssetError(path, f"unsupported character extension {ext or '(none)'!r}; "
                                          f"expected one of {', '.join(CHARACTER_EXTENSIONS)}")
    if cache and ext != ".gltf" and not (ext in (".glb", ".vrm") and _names_other_files(path)):
        return _cached_load(path, strict)
    return _read(path, strict)


def _read(path: str | os.PathLike, strict: bool) -> Character:
    """The reader of ``path``'s extension (.glb / .gltf / .vrm / .fbx, lower case or not) on it."""
    ext = Path(path).suffix.lower()
    if ext == ".fbx":
        from .fbx import load_fbx

        return load_fbx(path, strict=strict)
    from .gltf import load_gltf

    c = load_gltf(path, strict=strict)
    if ext != ".vrm":
        return c
    from .gltf import parse_container
    from .readers import read_asset
    from .vrm import vrm_character

    data, sha = read_asset(path)
    if sha != c.sha256:
        raise AssetFormatError(path, "the file changed while it was read; expected the same bytes twice")
    doc, _ = parse_container(data, os.fspath(path))
    try:
        return vrm_character(c, doc)
    except (TypeError, KeyError, AttributeError, IndexError, ValueError) as e:
        raise AssetFormatError(path, f"malformed VRM extension ({type(e).__name__}: {e})") from e


def _cached_load(path: str | os.PathLike, strict: bool) -> Character:
    """``load_character(path, strict)`` through the cache entry of the file's bytes. A character
    that the entry would not give back exactly (a report that JSON changes, say), or a file that
    changed while it was read, is not stored."""
    from .. import cache
    from ..fingerprint import fingerprint

    sha = cache.file_digest(path)
    key = cache.make_key("character", sha, bool(strict), fingerprint(*READER_MODULES),
                         cache.versions(*READER_LIBRARIES))
    got = cache.load(CACHE_KIND, key)
    if got is not None and cache.conforms(got, _SPEC):
        return character_from_arrays(got, path, sha)
    c = _read(path, strict)
    try:
        arrays = character_arrays(c)
    except (TypeError, ValueError):  # a report JSON cannot write
        return c
    back = character_from_arrays(arrays, path, sha)
    if c.sha256 == sha and all(getattr(back, name) == getattr(c, name)
                               for name in ("joint_names", "unit_meters", "up_axis", "report")):
        cache.store(CACHE_KIND, key, arrays)
    return c


def character_arrays(c: Character) -> dict[str, np.ndarray]:
    """A character's fields as named arrays (no pickles): its arrays, ``joint_names`` (k,) str,
    ``unit_meters`` () float64, ``up_axis`` () str, ``report`` () str (JSON). ``name``, ``source``
    and ``sha256`` are the file's, not kept."""
    return {**{name: np.asarray(getattr(c, name)) for name in _ARRAYS},
            "joint_names": np.array(list(c.joint_names), dtype=str), "unit_meters": np.array(float(c.unit_meters)),
            "up_axis": np.array(c.up_axis), "report": np.array(json.dumps(c.report))}


def character_from_arrays(arrays: dict[str, np.ndarray], path: str | os.PathLike, sha256: str) -> Character:
    """The ``Character`` of :func:`character_arrays` read from ``path`` (name: its stem), whose
    bytes have the sha256 hex ``sha256``."""
    path = os.fspath(path)
    return Character(name=Path(path).stem, **{name: arrays[name] for name in _ARRAYS},
                     joint_names=arrays["joint_names"].tolist(), unit_meters=float(arrays["unit_meters"]),
                     up_axis=str(arrays["up_axis"]), source=path, sha256=sha256,
                     report=json.loads(str(arrays["report"])))


def _names_other_files(path: str | os.PathLike) -> bool:
    """Whether a .glb file's JSON names a buffer outside the file (a uri that is no data URI); a
    file that is no GLB counts as such (the reader then says what is wrong with it)."""
    try:
        with open(path, "rb") as f:
            head = f.read(20)  # magic, version, length; the first chunk's length and type
            length = struct.unpack("<I", head[12:16])[0]
            doc = json.loads(f.read(length)) if head[:4] == b"glTF" and head[16:20] == b"JSON" else None
    except (OSError, struct.error, ValueError):
        return True
    if not isinstance(doc, dict) or not isinstance(doc.get("buffers", []), list):
        return True
    buffers = doc.get("buffers", [])
    return any(not isinstance(b, dict) or not str(b.get("uri", "data:")).startswith("data:") for b in buffers)
