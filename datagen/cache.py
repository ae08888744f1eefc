"""The machine's cache (``$DATAGEN_CACHE``, default ``~/.cache/datagen``): decoded clips,
retarget maps, per-character precomputation, procedural assets.

An entry is a set of named arrays in one file ``<root>/<kind>/<key[:2]>/<key>.arrays``: a
payload (``_pack``: a JSON table of names, dtypes, shapes and offsets, then each array's bytes in C
order, 64-byte aligned; plain dtypes only, no pickles) followed by the sha256 of the payload. A
reader maps the arrays onto one buffer (no copy, no per-array header parse: a small entry loads
in tens of microseconds, where ``np.load`` of an ``.npz`` takes about 0.2 ms per array). Writes go to a
temporary name in the same folder and are renamed into place, so concurrent builds (several
processes, several hosts on a shared file system) never see a partial entry; two writers of one
key write the same bytes. A reader re-hashes the entry and treats one that does not verify (a
truncated copy, a disk error, an older layout) as missing: it is removed and rebuilt, never
trusted. A cache that cannot be written (read-only, full) only costs time.

``file_digest`` memoizes content hashes by the file's identity (path, device, inode, size,
modification and change times), in the process and, for files of ``DIGEST_MEMO_MIN_BYTES`` or
more, in the cache (kind ``"digests"``), so a warm run stats a large file instead of reading it.

Keys are content hashes (``file_digest``, ``array_digest``) plus the code and parameters that
made the entry (``datagen.fingerprint.fingerprint`` of the modules involved, ``versions`` of the
libraries), so an edited decoder or a new parameter never reads an old entry. ``fetch`` reads an
entry or builds and stores it, and rebuilds one whose arrays are not the names and shapes its
reader expects.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
from collections.abc import Callable
from pathlib import Path

import numpy as np

CACHE_ENV = "DATAGEN_CACHE"
_DIGEST = 32  # bytes of the sha256 trailer
_MAGIC = b"DGCACHE1"
_ALIGN = 64
_HEX = re.compile("[0-9a-f]+")
_KINDS = "biufcSU"  # numpy dtype kinds an entry holds: bool, integers, floats, complex, bytes, str
#: files smaller than this are hashed on every call (cheaper than reading a memo entry)
DIGEST_MEMO_MIN_BYTES = 1 << 16


def cache_root() -> Path:
    """``$DATAGEN_CACHE``, default ``~/.cache/datagen``."""
    return Path(os.environ.get(CACHE_ENV) or Path.home() / ".cache" / "datagen")


def make_key(*parts) -> str:
    """A cache key: sha256 hex of ``parts`` (strings, ints, floats, nested lists of them)."""
    return hashlib.sha256(repr(parts).encode()).hexdigest()


def array_digest(*arrays: np.ndarray) -> str:
    """sha256 hex of arrays' dtypes, shapes and values (C order): the content key of arrays that no
    single file holds (a character's mesh, say)."""
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype.str}{a.shape}\n".encode())
        h.update(a)
    return h.hexdigest()


def versions(*distributions: str) -> tuple[str, ...]:
    """Installed versions of ``distributions`` ("numpy", "libigl", ...; "missing" for one that is
    not installed): the key part of an entry that third-party code computed."""
    from importlib.metadata import PackageNotFoundError, version

    def one(name: str) -> str:
        try:
            return f"{name}=={version(name)}"
        except PackageNotFoundError:
            return f"{name} missing"

    return tuple(one(d) for d in distributions)


def entry_path(kind: str, key: str) -> Path:
    """Where entry ``key`` of ``kind`` ("clips", "retarget", "characters", ...) lives."""
    if not _HEX.fullmatch(key):
        raise ValueError(f"cache key {key!r}: expected lowercase hex (make_key)")
    return cache_root() / kind / key[:2] / f"{key}.arrays"


def load(kind: str, key: str) -> dict[str, np.ndarray] | None:
    """The arrays of entry ``key``, None when it is missing or does not verify (then it is
    removed, so that the caller's rebuild replaces it)."""
    path = entry_path(kind, key)
    try:
        with open(path, "rb") as f:
            blob = bytearray(os.fstat(f.fileno()).st_size)
            n = f.readinto(blob)
    except OSError:
        return None
    view = memoryview(blob)
    if n != len(blob) or n <= _DIGEST or hashlib.sha256(view[:-_DIGEST]).digest() != view[-_DIGEST:]:
        _discard(path)
        return None
    arrays = _unpack(blob, n - _DIGEST)
    if arrays is None:  # hashes right but is not this layout: an older or foreign entry
        _discard(path)
    return arrays


def store(kind: str, key: str, arrays: dict[str, np.ndarray]) -> bool:
    """Write entry ``key`` atomically; False when the cache cannot be written (nothing changes)."""
    path = entry_path(kind, key)
    parts = _pack(arrays)
    h = hashlib.sha256()
    for part in parts:
        h.update(part)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}-{os.urandom(4).hex()}")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "wb") as f:
            for part in parts:
                f.write(part)
            f.write(h.digest())
        os.replace(tmp, path)
    except OSError:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass
        return False
    return True


def conforms(arrays: dict[str, np.ndarray], spec: dict[str, tuple[str, tuple]]) -> bool:
    """Whether ``arrays`` are exactly the names of ``spec`` (name -> (dtype kind, shape)), each of
    that numpy dtype kind ("b", "i", "f", "U") and shape (None: any length on that axis)."""
    if set(arrays) != set(spec):
        return False
    for name, (kind, shape) in spec.items():
        a = arrays[name]
        if a.dtype.kind != kind or a.ndim != len(shape):
            return False
        if any(s is not None and s != n for s, n in zip(shape, a.shape)):
            return False
    return True


def fetch(kind: str, key: str, build: Callable[[], dict[str, np.ndarray]],
          spec: dict[str, tuple[str, tuple]]) -> dict[str, np.ndarray]:
    """Entry ``key`` of ``kind`` when it verifies and conforms to ``spec`` (see :func:`conforms`),
    else ``build()``, stored under ``key`` (replacing an entry that does not conform) and returned.

    ``build`` must return arrays that conform to ``spec``: ValueError otherwise (a bug of the
    caller, which would otherwise rebuild on every call)."""
    got = load(kind, key)
    if got is not None and conforms(got, spec):
        return got
    arrays = build()
    if not conforms(arrays, spec):
        shapes = {name: (a.dtype.str, a.shape) for name, a in arrays.items()}
        raise ValueError(f"cache entry {kind}/{key[:12]}: built arrays {shapes}, expected {spec}")
    store(kind, key, arrays)
    return arrays


def _pack(arrays: dict[str, np.ndarray]) -> list:
    """The payload of ``arrays`` as chunks of bytes: magic, the header's length (8 bytes,
    little-endian), the JSON header ``[[name, dtype.str, shape, offset, nbytes], ...]`` (offsets
    from the data start: the header's end rounded up to ``_ALIGN``), then each array's C-order
    bytes at its offset. ValueError for an array whose dtype is not plain (``_KINDS``)."""
    items, table, offset = [], [], 0
    for name, a in arrays.items():
        a = np.asarray(a)
        a = a if a.flags.c_contiguous else a.copy(order="C")  # (ascontiguousarray makes 0-d arrays 1-d)
        if a.dtype.kind not in _KINDS or a.dtype.fields is not None:
            raise ValueError(f"cache entry array {name!r} has dtype {a.dtype}; expected plain bool, integer, "
                             "float, complex, bytes or str arrays")
        items.append(a)
        table.append([str(name), a.dtype.str, list(a.shape), offset, a.nbytes])
        offset += _aligned(a.nbytes)
    header = json.dumps(table).encode()
    head = _MAGIC + len(header).to_bytes(8, "little") + header
    parts = [head + bytes(_aligned(len(head)) - len(head))]
    for a in items:
        parts += [a.reshape(-1).view(np.uint8).data, bytes(_aligned(a.nbytes) - a.nbytes)]
    return parts


def _unpack(blob: bytearray, size: int) -> dict[str, np.ndarray] | None:
    """The arrays of a payload ``blob[:size]`` (``_pack``), as writable views of ``blob``; None
    when it is not that layout."""
    m = len(_MAGIC)
    if size < m + 8 or blob[:m] != _MAGIC:
        return None
    n = int.from_bytes(blob[m:m + 8], "little")
    data = _aligned(m + 8 + n)
    try:
        table = json.loads(bytes(blob[m + 8:m + 8 + n]))
        out = {}
        for name, dtype, shape, offset, nbytes in table:
            dt = np.dtype(dtype)
            count = math.prod(shape)
            if dt.kind not in _KINDS or dt.fields is not None or count * dt.itemsize != nbytes or \
                    offset < 0 or data + offset + nbytes > size:
                return None
            out[name] = np.frombuffer(blob, dt, count, data + offset).reshape(shape)
    except (ValueError, TypeError):  # not JSON, not a table of that shape, not a dtype
        return None
    return out


def _aligned(n: int) -> int:
    return -(-n // _ALIGN) * _ALIGN


def _discard(path: Path) -> None:
    try:
        path.unlink(missing_ok=True)
    except OSError:
        pass


_DIGESTS: dict[tuple, str] = {}


def file_digest(path: str | os.PathLike) -> str:
    """sha256 hex of a file's bytes, memoized by the file's identity (``file_identity``): in this
    process, and for files of ``DIGEST_MEMO_MIN_BYTES`` or more in the cache, so that a file is
    read once however often (and in however many runs) it is asked for. A file that changes
    while it is hashed is hashed, not memoized."""
    ident = file_identity(path)
    if ident in _DIGESTS:
        return _DIGESTS[ident]
    key = make_key("digest", *ident) if ident[3] >= DIGEST_MEMO_MIN_BYTES else None
    memo = None if key is None else load("digests", key)
    if memo is not None and memo.keys() == {"sha256"} and memo["sha256"].shape == (32,):
        digest = bytes(memo["sha256"]).hex()
    else:
        h = hashlib.sha256()
        with open(path, "rb") as f:
            while block := f.read(1 << 20):
                h.update(block)
        digest = h.hexdigest()
        if file_identity(path) != ident:
            return digest
        if key is not None:
            store("digests", key, {"sha256": np.frombuffer(bytes.fromhex(digest), np.uint8)})
    _DIGESTS[ident] = digest
    return digest


def known_digest(path: str | os.PathLike) -> str | None:
    """``file_digest`` of ``path`` when it costs no read of a big file: memoized (this process or
    the cache's memo of its identity), or a file under ``DIGEST_MEMO_MIN_BYTES`` (hashed now);
    None otherwise (what ``plan`` asks, which reads no character)."""
    ident = file_identity(path)
    if ident in _DIGESTS:
        return _DIGESTS[ident]
    if ident[3] < DIGEST_MEMO_MIN_BYTES:
        return file_digest(path)
    memo = load("digests", make_key("digest", *ident))
    if memo is None or memo.keys() != {"sha256"} or memo["sha256"].shape != (32,):
        return None
    _DIGESTS[ident] = digest = bytes(memo["sha256"]).hex()
    return digest


def file_identity(path: str | os.PathLike) -> tuple:
    """(real path, device, inode, size, modification ns, change ns): what changes whenever the
    bytes can have (a rewrite, a rename onto the path, a restored modification time)."""
    st = os.stat(path)
    return (os.path.realpath(path), st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)
