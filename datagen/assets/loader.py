"""Load any supported character file.

``load_character(path)`` dispatches on the extension (.glb / .gltf -> glTF reader, .fbx ->
ufbx reader in a child process); anything else is an ``UnsupportedAssetError``. What the readers
share lives in ``readers.py``: they import it, never this module, so imports only go one way.
"""

from __future__ import annotations

import os
from pathlib import Path

from ..errors import UnsupportedAssetError
from .character import Character
from .fbx import load_fbx
from .gltf import load_gltf

CHARACTER_EXTENSIONS = (".glb", ".gltf", ".fbx")


def load_character(path: str | os.PathLike, strict: bool = False) -> Character:
    """Read a rigged character (.glb, .gltf, .fbx) into a ``Character`` in world space at bind pose.

    ``strict`` turns every weight-hygiene fix into a ``SkinError``.
    """
    ext = Path(path).suffix.lower()
    if ext in (".glb", ".gltf"):
        return load_gltf(path, strict=strict)
    if ext == ".fbx":
        return load_fbx(path, strict=strict)
    raise UnsupportedAssetError(path, f"unsupported character extension {ext or '(none)'!r}; "
                                      f"expected one of {', '.join(CHARACTER_EXTENSIONS)}")
