"""Reusable shared-memory segments that carry samples from DataLoader worker processes to the
consumer (Linux; elsewhere, or with ``DATAGEN_WORKER_SHM=0``, ``share`` returns its input and
torch's own transport applies).

Why: torch moves every tensor a worker returns into a *fresh* shared-memory segment. Fresh pages
must be allocated and zeroed by the kernel on first touch, and the file descriptor travels over an
authenticated socket per storage. On the 2-core bench machine that cost ~2.4 ms of worker time per
2 MB sample, against ~3.5 ms to decode it. Here each worker keeps a pool of memfd segments and
writes a sample (or a batch) into a free one; the consumer maps a segment once
(``/proc/<worker>/fd/<fd>``) and keeps the mapping, so steady state touches no new pages and
sends only a small layout tuple through the queue (~0.5 ms per 2.4 MB sample, mostly the copy, which
uses non-temporal stores: ``copy_into(..., stream=True)``).

Ownership, two flag bytes at the start of each segment:
- byte 0, "held by the worker": set when the worker fills the segment, cleared when the
  worker-side tensors are gone;
- byte 1, "held by the consumer": set by the worker when the sample is pickled for the queue,
  cleared by the consumer when the last tensor rebuilt from it is garbage-collected.
The worker reuses a segment only when both bytes are 0; each byte has one writer at a time.

The consumer keeps its mappings (up to CONSUMER_CACHE_BYTES of address space). Those of exited
workers are dropped when a new worker's first sample arrives: after the last epoch, its workers'
segments stay mapped (and their pages in memory) until the next workers start or the process exits.

A ``SharedSample`` behaves as the sample dict inside the worker. If worker-side code replaces its
values before it is sent, it pickles as a plain dict (torch's transport, correct but slower).
"""

from __future__ import annotations

import collections
import math
import mmap
import os
import sys
import threading
import weakref

import numpy as np
import torch
from torch.utils.data import get_worker_info

try:
    from . import _stream_copy  # the package's native extension (stream_copy/)
except ImportError:  # a source tree that was never built: cached stores
    _stream_copy = None
if _stream_copy is not None and not _stream_copy.accelerated():  # no AVX2 + F16C: numpy / torch are as fast
    _stream_copy = None

ENV_SWITCH = "DATAGEN_WORKER_SHM"
HEADER = 64  # flag bytes, then data at a cache-line boundary
ALIGN = 64  # every array starts at a multiple of this
MIN_SEGMENT = 1 << 16
STREAM_MIN_BYTES = 1 << 16  # smaller copies go through the cache (they cost little either way)
MAX_SEGMENTS = 256  # per worker (one fd each); with all held (e.g. a big shuffle buffer), torch's transport


def _address_budget() -> int:
    """Address space of segments the consumer keeps mapped (LRU beyond it): 64 GiB, a quarter of
    an address-space limit (``ulimit -v``) if lower. Address space, not memory: the pages belong to
    the workers' segments either way, so the budget only has to cover every live worker's pool
    (up to MAX_SEGMENTS each; ~100 segments of 4 MiB per worker at full size with the default
    shuffle buffer) to keep steady state free of re-mapping."""
    budget = 1 << 36
    try:
        import resource

        soft, _ = resource.getrlimit(resource.RLIMIT_AS)
        if soft != resource.RLIM_INFINITY:
            budget = min(budget, soft // 4)
    except (ImportError, OSError, ValueError):
        pass
    return budget


CONSUMER_CACHE_BYTES = _address_budget()

_TORCH = {np.dtype(k).str: v for k, v in {
    np.float16: torch.float16, np.float32: torch.float32, np.float64: torch.float64, np.int8: torch.int8,
    np.int16: torch.int16, np.int32: torch.int32, np.int64: torch.int64, np.uint8: torch.uint8,
    np.bool_: torch.bool}.items()}
_TORCH_OK = set(_TORCH.values())


class _ReadSource:
    """A read-only array presented as writable so torch can read it without warning (torch only
    reads it here)."""

    def __init__(self, a: np.ndarray):
        self.base = a
        self.__array_interface__ = dict(a.__array_interface__, data=(a.__array_interface__["data"][0], False))


def copy_into(dst: np.ndarray, src: np.ndarray, stream: bool = False) -> None:
    """``dst[...] = src``, casting floats of different widths through torch (float16 -> float32
    is ~4x faster there than in numpy).

    stream : for memory that another process reads later (a segment): copies of STREAM_MIN_BYTES
      or more (same dtype, or float16 -> float32) use non-temporal stores (``_stream_copy``), which
      skip reading the cold destination into the cache first: 0.29 -> 0.20 ms per 2.4 MB copy,
      0.32 -> 0.15 ms per float16 -> float32 cast of as many values (``bench/reader.py``)
    """
    if stream and _stream_copy is not None and dst.nbytes >= STREAM_MIN_BYTES and dst.shape == src.shape \
            and dst.flags.c_contiguous and src.flags.c_contiguous:
        if dst.dtype == src.dtype:
            _stream_copy.copy(dst.reshape(-1).view(np.uint8), src.reshape(-1).view(np.uint8))
            return
        if src.dtype == np.float16 and dst.dtype == np.float32:
            _stream_copy.half_to_float(dst.reshape(-1), src.reshape(-1).view(np.uint16))
            return
    if src.dtype.kind != "f" or src.dtype.itemsize == dst.dtype.itemsize:  # numpy is as fast there
        dst[...] = src
        return
    src = np.ascontiguousarray(src)
    if not src.flags.writeable:
        src = np.asarray(_ReadSource(src))
    torch.from_numpy(dst).copy_(torch.from_numpy(src))


class Stack(list):
    """A list of equally shaped tensors/arrays that ``share`` writes as one (len, ...) tensor."""


_SUPPORTED = sys.platform.startswith("linux") and hasattr(os, "memfd_create") and os.path.isdir("/proc/self/fd")


def available() -> bool:
    """Whether ``share`` packs samples here: Linux with memfd and /proc, not switched off."""
    return _SUPPORTED and os.environ.get(ENV_SWITCH, "1") != "0"


# --- worker side ----------------------------------------------------------------------------

class _Segment:
    def __init__(self, ident: int, capacity: int):
        self.id, self.capacity = ident, capacity
        self.fd = os.memfd_create(f"datagen-sample-{ident}", os.MFD_CLOEXEC)
        os.ftruncate(self.fd, capacity)  # pages are allocated on first write only
        self.mm = mmap.mmap(self.fd, capacity)  # mm[0]: held by the worker, mm[1]: held by the consumer

    @property
    def flags(self) -> tuple[int, int]:
        return self.mm[0], self.mm[1]

    @property
    def free(self) -> bool:
        return not (self.mm[0] or self.mm[1])


class _Pool:
    def __init__(self):
        self.pid = os.getpid()
        self.token = os.urandom(8).hex()  # tells this pool's segments from a reused pid's
        self.by_capacity: dict[int, list[_Segment]] = {}  # capacity -> its segments
        self.count = 0  # segments made (their ids are 0 .. count - 1)

    def acquire(self, nbytes: int) -> _Segment | None:
        """The smallest free segment holding ``nbytes`` of data (a new one if none), marked held."""
        need = max(MIN_SEGMENT, 1 << (HEADER + nbytes - 1).bit_length())  # virtual; only used pages cost
        seg = None
        for capacity in sorted(c for c in self.by_capacity if c >= need):
            seg = next((s for s in self.by_capacity[capacity] if s.free), None)
            if seg is not None:
                break
        if seg is None:
            if self.count >= MAX_SEGMENTS:
                return None
            seg = _Segment(self.count, need)
            self.count += 1
            self.by_capacity.setdefault(need, []).append(seg)
        seg.mm[0] = 1
        return seg


_POOL: _Pool | None = None


def _pool() -> _Pool:
    global _POOL
    if _POOL is None or _POOL.pid != os.getpid():
        _POOL = _Pool()
    return _POOL


def _plan(value, cast: dict, offset: int):
    """(layout, end offset, [(offset, source, dtype, shape)]) of one value; arrays get data slots.
    An array's layout is ("t", offset, dtype.str, shape, size)."""
    if type(value) is np.ndarray:  # the common case, first
        return _slot(value, value.dtype, value.shape, cast, offset)
    first = value[0] if isinstance(value, Stack) else value
    if isinstance(first, torch.Tensor) and first.dtype not in _TORCH_OK:  # e.g. bfloat16: torch's transport
        return ("v", torch.stack(value) if isinstance(value, Stack) else value), offset, []
    if isinstance(value, Stack):
        first = _as_array(value[0])
        shape = (len(value), *first.shape)
        return _slot(value, first.dtype, shape, cast, offset)
    if isinstance(value, (np.ndarray, np.generic, torch.Tensor)):
        arr = _as_array(value)
        return _slot(arr, arr.dtype, arr.shape, cast, offset)
    if isinstance(value, list) and value and not isinstance(value[0], str) and \
            any(isinstance(v, (torch.Tensor, np.ndarray, np.generic, list)) for v in value):  # lists of names: as they are
        items, copies = [], []
        for v in value:
            lay, offset, c = _plan(v, cast, offset)
            items.append(lay)
            copies += c
        return ("l", items), offset, copies
    return ("v", value), offset, []


def _slot(src, dtype: np.dtype, shape: tuple, cast: dict, offset: int):
    dtype = cast.get(dtype, dtype)
    if not dtype.isnative:
        dtype = dtype.newbyteorder("=")
    if dtype.str not in _TORCH:  # no torch equivalent: sent by pickle as it is
        return ("v", src), offset, []
    size = math.prod(shape)
    end = offset + -(-size * dtype.itemsize // ALIGN) * ALIGN
    return ("t", offset, dtype.str, shape, size), end, [(offset, src, dtype, shape)]


def _as_array(value) -> np.ndarray:
    if type(value) is np.ndarray:
        return value
    if isinstance(value, torch.Tensor):
        return value.detach().cpu().numpy()
    return np.asarray(value)


def _unpack(layout, holder: memoryview):
    """The value of ``layout`` with tensors viewing ``holder`` (they keep it alive: torch.frombuffer
    holds the object it is given, where numpy's frombuffer would hold only the memory behind it
    and let ``holder``'s finalizer run while views are alive)."""
    tag = layout[0]
    if tag == "t":
        _, offset, dtype, shape, size = layout
        if size == 0:
            return torch.empty(shape, dtype=_TORCH[dtype])
        return torch.frombuffer(holder, dtype=_TORCH[dtype], count=size, offset=offset).view(shape)
    if tag == "l":
        return [_unpack(item, holder) for item in layout[1]]
    return layout[1]


class SharedSample(dict):
    """A sample dict whose tensors live in a pooled segment; pickles as a reference to it."""

    def _attach(self, pool: _Pool, seg: _Segment, layout: dict, originals: dict) -> SharedSample:
        self._pool, self._seg, self._layout, self._originals = pool, seg, layout, originals
        return self

    def __copy__(self):  # default_convert copies the sample before it is sent
        return SharedSample(self)._attach(self._pool, self._seg, self._layout, self._originals)

    def __reduce__(self):
        if os.getpid() != self._pool.pid or self.keys() != self._layout.keys() or \
                not all(_unchanged(self[k], self._originals[k], lay) for k, lay in self._layout.items()):
            return dict, (dict(self),)  # changed since it was packed: a plain dict
        seg = self._seg
        seg.mm[1] = 1  # the consumer holds it from now until its tensors are collected
        return _rebuild, (self._pool.token, self._pool.pid, seg.fd, seg.id, seg.capacity, self._layout)


def _unchanged(value, original, layout) -> bool:
    """Whether ``value`` is still what was packed as ``original`` (tensors: the same objects)."""
    if value is original:
        return True
    if layout[0] == "v":  # plain values (strings, lists of strings, numbers)
        return type(value) is type(original) and value == original
    if layout[0] == "l":
        return isinstance(value, list) and len(value) == len(original) and \
            all(_unchanged(v, o, lay) for v, o, lay in zip(value, original, layout[1]))
    return False


def share(sample: dict, cast: dict | None = None) -> dict:
    """``sample`` with its arrays copied into one pooled segment, in a DataLoader worker where
    ``available()``; otherwise ``sample`` itself.

    sample : str -> tensor / ndarray / numpy scalar / ``Stack`` / list of those / other value
      (strings, lists of strings, python numbers: sent as they are)
    cast : source dtype -> stored dtype (e.g. {float16: float32}), applied while copying
    """
    if get_worker_info() is None or not available():
        return sample
    cast = {np.dtype(k): np.dtype(v) for k, v in (cast or {}).items()}
    layout, copies, end = {}, [], 0
    for key, value in sample.items():
        layout[key], end, c = _plan(value, cast, end)
        copies += c
    pool = _pool()
    seg = pool.acquire(end)
    if seg is None:
        return sample
    holder = memoryview(seg.mm)[HEADER:HEADER + end]
    weakref.finalize(holder, seg.mm.__setitem__, 0, 0)  # worker-side tensors gone -> byte 0 clear
    for offset, src, dtype, shape in copies:
        dst = np.ndarray(shape, dtype, buffer=holder, offset=offset)  # (*shape,), dropped right after
        if isinstance(src, Stack):
            for i, v in enumerate(src):
                copy_into(dst[i, ...], _as_array(v), stream=True)
        else:
            copy_into(dst, src, stream=True)
        del dst
    out = {key: _unpack(lay, holder) for key, lay in layout.items()}
    return SharedSample(out)._attach(pool, seg, layout, dict(out))


# --- consumer side --------------------------------------------------------------------------

_MAPS: collections.OrderedDict = collections.OrderedDict()  # (token, segment id) -> mmap, LRU
_POOL_PIDS: dict[str, int] = {}  # token -> worker pid, for the pools _MAPS holds segments of
_MAPS_LOCK = threading.Lock()  # pin_memory threads unpickle too


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    return True


def _mapping(token: str, pid: int, fd: int, ident: int, capacity: int) -> mmap.mmap:
    key = (token, ident)
    with _MAPS_LOCK:
        mm = _MAPS.get(key)
        if mm is not None:
            _MAPS.move_to_end(key)
            return mm
        path = f"/proc/{pid}/fd/{fd}"
        try:
            f = os.open(path, os.O_RDWR | os.O_CLOEXEC)
        except OSError as e:
            raise RuntimeError(f"cannot map DataLoader worker {pid}'s sample segment {path} ({e.strerror}); "
                               f"set {ENV_SWITCH}=0 to use torch's shared-memory transport instead") from e
        try:
            mm = mmap.mmap(f, capacity)
        finally:
            os.close(f)
        if token not in _POOL_PIDS:  # a new worker: forget the segments of exited ones
            for t in [t for t, p in _POOL_PIDS.items() if not _alive(p)]:
                del _POOL_PIDS[t]
            for k in [k for k in _MAPS if k[0] not in _POOL_PIDS]:
                del _MAPS[k]  # samples still alive keep their own reference
            _POOL_PIDS[token] = pid
        _MAPS[key] = mm
        total = sum(len(m) for m in _MAPS.values())
        while total > CONSUMER_CACHE_BYTES and len(_MAPS) > 1:
            total -= len(_MAPS.popitem(last=False)[1])
        return mm


def _release(mm: mmap.mmap) -> None:
    if not mm.closed:
        mm[1] = 0


def _rebuild(token: str, pid: int, fd: int, ident: int, capacity: int, layout: dict) -> dict:
    mm = _mapping(token, pid, fd, ident, capacity)
    holder = memoryview(mm)[HEADER:]
    weakref.finalize(holder, _release, mm)  # last tensor of this sample gone -> byte 1 clear
    return {key: _unpack(lay, holder) for key, lay in layout.items()}
