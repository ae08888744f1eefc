"""Fingerprints of the code that makes the bytes: the package's Python sources and the compiled
extensions as they are installed (an editable install included), hashed once per process.

``code_fingerprint()`` goes into every shard's task hash, so a resumed build after any code
change rebuilds what that code made; ``fingerprint(modules)`` keys cache entries by the modules
that computed them (a decoder's sources, say), so an unrelated change keeps the cache.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent
#: the compiled extensions whose bytes the pipeline's output depends on
EXTENSIONS = ("datagen._pair_kernels", "datagen._stream_copy", "cgal_wrap._cgal_wrap")


@functools.lru_cache(maxsize=None)
def _file_hash(path: str) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


@functools.lru_cache(maxsize=None)
def _extension_file(name: str) -> str | None:
    try:
        spec = importlib.util.find_spec(name)
    except (ImportError, ValueError):
        return None
    return spec.origin if spec is not None and spec.origin and Path(spec.origin).is_file() else None


def _digest(files: list[tuple[str, str]]) -> str:
    h = hashlib.sha256()
    for label, path in sorted(files):
        h.update(f"{label}\0{_file_hash(path)}\n".encode())
    return h.hexdigest()


@functools.lru_cache(maxsize=None)
def code_fingerprint() -> str:
    """sha256 over every ``datagen/**/*.py`` source (by path inside the package) and the
    compiled extensions (by module name; a missing one is named as missing)."""
    files = [(p.relative_to(PACKAGE_DIR).as_posix(), str(p)) for p in PACKAGE_DIR.rglob("*.py")
             if "__pycache__" not in p.parts]
    h = hashlib.sha256(_digest(files).encode())
    for name in EXTENSIONS:
        origin = _extension_file(name)
        h.update(f"{name}\0{_file_hash(origin) if origin else 'missing'}\n".encode())
    return h.hexdigest()


@functools.lru_cache(maxsize=None)
def fingerprint(*modules: str) -> str:
    """sha256 over the sources (or binaries) of ``modules`` (dotted names, e.g.
    ``"datagen.assets.bvh"``, ``"datagen._pair_kernels"``)."""
    files = []
    for name in modules:
        origin = _extension_file(name)
        if origin is None:
            raise ValueError(f"fingerprint: module {name!r} not found")
        files.append((name, origin))
    return _digest(files)
