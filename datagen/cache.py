"""The machine's cache (``$DATAGEN_CACHE``, default ``~/.cache/datagen``): decoded clips,
retarget maps, per-character precomputation, procedural assets.

An entry is a set of named arrays in one file ``<root>/<kind>/<key[:2]>/<key>.npz``: an
uncompressed ``.npz`` (no pickles) followed by the sha256 of those bytes. Writes go to a
temporary name in the same folder and are renamed into place, so concurrent builds (several
processes, several hosts on a shared file system) never see a partial entry; two writers of one
key write the same bytes. A reader re-hashes the entry and treats one that does not verify (a
truncated copy, a disk error, an older layout) as missing: it is removed and rebuilt, never
trusted. A cache that cannot be written (read-only, full) only costs time.

Keys are content hashes (``file_digest``) plus the code and parameters that made the entry
(``datagen.fingerprint.fingerprint`` of the modules involved), so an edited decoder or a new
parameter never reads an old entry.
"""

from __future__ import annotations

import hashlib
import io
import os
from pathlib import Path

import numpy as np

CACHE_ENV = "DATAGEN_CACHE"
_DIGEST = 32  # bytes of the sha256 trailer


def cache_root() -> Path:
    """``$DATAGEN_CACHE``, default ``~/.cache/datagen``."""
    return Path(os.environ.get(CACHE_ENV) or Path.home() / ".cache" / "datagen")


def make_key(*parts) -> str:
    """A cache key: sha256 hex of ``parts`` (strings, ints, floats, nested lists of them)."""
    return hashlib.sha256(repr(parts).encode()).hexdigest()


def entry_path(kind: str, key: str) -> Path:
    """Where entry ``key`` of ``kind`` ("clips", "retarget", "characters", ...) lives."""
    if not key or any(c not in "0123456789abcdef" for c in key):
        raise ValueError(f"cache key {key!r}: expected lowercase hex (make_key)")
    return cache_root() / kind / key[:2] / f"{key}.npz"


def load(kind: str, key: str) -> dict[str, np.ndarray] | None:
    """The arrays of entry ``key``, None when it is missing or does not verify (then it is
    removed, so that the caller's rebuild replaces it)."""
    path = entry_path(kind, key)
    try:
        blob = path.read_bytes()
    except OSError:
        return None
    payload, digest = blob[:-_DIGEST], blob[-_DIGEST:]
    if len(blob) <= _DIGEST or hashlib.sha256(payload).digest() != digest:
        _discard(path)
        return None
    try:
        with np.load(io.BytesIO(payload), allow_pickle=False) as z:
            return {name: z[name] for name in z.files}
    except Exception:  # a payload that hashes right but is no npz: an older or foreign layout
        _discard(path)
        return None


def store(kind: str, key: str, arrays: dict[str, np.ndarray]) -> bool:
    """Write entry ``key`` atomically; False when the cache cannot be written (nothing changes)."""
    path = entry_path(kind, key)
    buf = io.BytesIO()
    np.savez(buf, **{name: np.asarray(a) for name, a in arrays.items()})
    payload = buf.getvalue()
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "wb") as f:
            f.write(payload)
            f.write(hashlib.sha256(payload).digest())
        os.replace(tmp, path)
    except OSError:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass
        return False
    return True


def _discard(path: Path) -> None:
    try:
        path.unlink(missing_ok=True)
    except OSError:
        pass


_DIGESTS: dict[tuple, str] = {}


def file_digest(path: str | os.PathLike) -> str:
    """sha256 hex of a file's bytes, memoized in this process by the file's identity (device,
    inode, size, modification time), so a file is read once however often it is asked for."""
    st = os.stat(path)
    ident = (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns)
    if ident not in _DIGESTS:
        h = hashlib.sha256()
        with open(path, "rb") as f:
            while block := f.read(1 << 20):
                h.update(block)
        _DIGESTS[ident] = h.hexdigest()
    return _DIGESTS[ident]
