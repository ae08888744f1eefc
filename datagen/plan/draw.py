"""Keyed draws that a growing collection disturbs as little as possible.

Every draw is a pure function of the manifest seed and the names involved, never of positions
in a sorted list, so a new character or clip (a name anywhere in the order) changes only the
draws it takes part in:

- ``uniforms(seed, *parts, n=)``: ``n`` floats in [0, 1) from the hash of ``parts``;
- ``rendezvous(keys, items)``: highest-random-weight choice. Slot ``j`` of a character takes
  the item whose score ``mix(hash(item) ^ key_j)`` is largest among those earlier slots did not
  take. A new item takes a slot only where it outscores the item the slot held (probability
  ``new / total`` per slot, its fair share), and the other slots keep theirs;
- ``keep_lowest(ids, n)``: a stable subset, the ``n`` ids of lowest hash (bottom-k sampling).

Scores are 64-bit: ``hash64`` takes the first 8 bytes of a sha256, ``mix`` is SplitMix64's
finalizer (a bijection on uint64 with full avalanche), applied in numpy over whole pools.
"""

from __future__ import annotations

import hashlib

import numpy as np

_M1, _M2 = np.uint64(0xBF58476D1CE4E5B9), np.uint64(0x94D049BB133111EB)
_S30, _S27, _S31 = np.uint64(30), np.uint64(27), np.uint64(31)
_TO_UNIT = 1.0 / 2.0**53


def hash64(seed: int, *parts) -> int:
    """A 64-bit hash of ``(seed, *parts)`` (strings / ints)."""
    blob = "\x1f".join(map(str, (int(seed), *parts))).encode()
    return int.from_bytes(hashlib.sha256(blob).digest()[:8], "little")


def hash64_array(seed: int, names: list[str], *parts) -> np.ndarray:
    """``hash64(seed, *parts, name)`` of each name: (n,) uint64."""
    prefix = "\x1f".join(map(str, (int(seed), *parts, ""))).encode()
    out = np.empty(len(names), np.uint64)
    for i, name in enumerate(names):
        out[i] = int.from_bytes(hashlib.sha256(prefix + name.encode()).digest()[:8], "little")
    return out


def mix(z: np.ndarray) -> np.ndarray:
    """SplitMix64's finalizer, elementwise: (...,) uint64 -> (...,) uint64."""
    z = z.copy()
    z ^= z >> _S30
    z *= _M1
    z ^= z >> _S27
    z *= _M2
    z ^= z >> _S31
    return z


def uniforms(seed: int, *parts, n: int) -> np.ndarray:
    """(n,) float64 in [0, 1), a function of ``(seed, *parts)`` only; the i-th value does not
    depend on ``n``."""
    base = np.uint64(hash64(seed, *parts))
    z = mix(base + np.arange(1, n + 1, dtype=np.uint64) * np.uint64(0x9E3779B97F4A7C15))
    return (z >> np.uint64(11)).astype(np.float64) * _TO_UNIT


def rendezvous(keys: np.ndarray, item_hashes: np.ndarray) -> np.ndarray:
    """Slots filled by highest random weight, without replacement.

    keys : (k,) uint64, one per slot, in slot order; item_hashes : (n,) uint64 (``hash64_array``
    of the items). Returns (min(k, n),) int64: the item index each slot takes, slot ``j``
    choosing among the items slots ``< j`` did not take.
    """
    k = min(len(keys), len(item_hashes))
    if k == 0:
        return np.zeros(0, np.int64)
    scores = mix(mix(item_hashes[None, :] ^ keys[:k, None]) + keys[:k, None])
    taken = np.empty(k, np.int64)
    for j in range(k):
        row = scores[j]
        if j:
            row[taken[:j]] = 0
        taken[j] = int(np.argmax(row))
    return taken


def keep_lowest(seed: int, ids: list[str], n: int, *parts) -> list[int]:
    """Indices (in input order) of the ``n`` ids with the lowest ``hash64(seed, *parts, id)``: a
    subset that a grown list changes only where new ids rank in."""
    if n >= len(ids):
        return list(range(len(ids)))
    h = hash64_array(seed, ids, *parts)
    keep = np.argsort(h, kind="stable")[:n]
    return sorted(keep.tolist())
