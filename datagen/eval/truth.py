"""Evaluation ground truth on the clean target mesh (the paper's protocol, after 3DShape2VecSet).

Per pair, in the pair's normalized frame (``record.py``):

- ``eval_surface`` (s, 6): area-uniform samples with unit face normals on the **outer** surface:
  a sample is kept when the generalized winding number just outside it, ``w(p + eps n)`` with
  ``eps = geometry.outer.probe_eps`` (1e-3 of the diagonal), is at most 0.5. Real characters
  are overlapping closed parts (Xbot: 31 % of the area inside other parts); a mesh extracted
  from a field has no inner surface, so inner samples would bias CD. Candidates are
  oversampled (``constants.EVAL_OVERSAMPLE``, then from the observed keep rate) and the first
  ``s`` outer ones kept. ``surface_mode = "all"`` keeps every sample.
- ``eval_volume`` (u, 3): uniform in ``[-1, 1]^3``; ``eval_sdf`` (u,): ``signed_distance``;
  ``eval_inside`` (u,): ``eval_sdf < 0``.
- optionally ``eval_near`` (m, 3) = outer samples + Gaussian noise (first half sigma 0.005,
  second half 0.05, ``constants.EVAL_NEAR_SIGMAS``), with ``eval_near_sdf``/``eval_near_inside``.

**Signed distance**: the sign from the generalized winding number (inside iff w > 0.5,
``geometry.outer.winding_number_decided``: exact crossing counts on closed parts, the fast
hierarchical value of the open faces' share, recomputed exactly where it is near 0.5), robust on
open, overlapping and self-intersecting meshes; the magnitude is the exact unsigned distance
(``correspond.MeshQuery``). Not ray parity (``trimesh.contains``: wrong where parts overlap
or the mesh is open) and not ``(1 - 2w) d`` (libigl's and pcu's winding modes: 3x the distance
where two parts overlap).

All draws come from the pair's generator (``inputs.pair_rng``), after its training samples,
so turning the ground truth on leaves every other array unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .. import constants
from ..geometry import outer
from ..geometry.correspond import MeshQuery
from ..geometry.normalize import similarity_inverse
from ..geometry.sampling import sample_surface
from ..geometry.transforms import apply

MAX_DRAWS = 8  # rounds of outer-surface candidates before a mesh counts as having none


@dataclass(frozen=True, slots=True)
class TruthParams:
    """Sizes of the ground-truth sets (0 turns one off) and the surface mode (manifest ``[eval]``)."""

    surface: int = constants.EVAL_SURFACE
    volume: int = constants.EVAL_VOLUME
    near: int = 0
    surface_mode: str = "outer"

    def __post_init__(self):
        if self.surface_mode not in ("outer", "all"):
            raise ValueError(f"surface_mode={self.surface_mode!r}: expected 'outer' or 'all'")
        for key in ("surface", "volume", "near"):
            if getattr(self, key) < 0:
                raise ValueError(f"{key}={getattr(self, key)}: expected >= 0")

    @classmethod
    def from_config(cls, cfg: dict | None) -> "TruthParams | None":
        """From ``Manifest.eval_for(split)`` (None: no ground truth)."""
        return None if not cfg else cls(int(cfg["surface"]), int(cfg["volume"]), int(cfg["near"]),
                                        str(cfg["surface_mode"]))

    def config(self) -> dict:
        """The shard's ``eval`` schema metadata."""
        return {"surface": self.surface, "volume": self.volume, "near": self.near, "surface_mode": self.surface_mode}


def signed_distance(vertices: np.ndarray, faces: np.ndarray, queries: np.ndarray,
                    query: MeshQuery | None = None, winding: np.ndarray | None = None) -> np.ndarray:
    """Signed distance to a mesh, negative inside: ``-d`` where the winding number is > 0.5.

    vertices : (v, 3) float, faces : (f, 3) int, queries : (q, 3) float.
    query : the mesh's MeshQuery when one is built already; winding : (q,) the queries' winding
    numbers when known (``winding_number_decided``). Returns (q,) float64.
    """
    q = np.asarray(queries, dtype=np.float64)
    if query is None:
        query = MeshQuery(vertices, faces)
    if winding is None:
        winding = outer.winding_number_decided(vertices, faces, q)
    dist = query.closest(q)[3]  # (q,) exact unsigned distance
    return np.where(winding > 0.5, -dist, dist)


def surface_samples(vertices: np.ndarray, faces: np.ndarray, count: int, rng: np.random.Generator,
                    mode: str = "outer", queries: np.ndarray | None = None,
                    oversample: float = constants.EVAL_OVERSAMPLE):
    """``count`` area-uniform samples of the outer surface (``mode="outer"``) or of all of it.

    vertices : (v, 3) float, faces : (f, 3) int; rng : the only randomness.
    queries : (q, 3) float, optional: points whose winding numbers are wanted too (computed in
      the first candidate round, sharing its tree build).
    oversample : candidates of the first round per sample wanted (later rounds: from the keep rate).
    Returns points (count, 3) float64, normals (count, 3) float64 unit, and the (q,) winding
    numbers of ``queries`` (None when not given). ValueError when the outer surface is too
    small to give ``count`` samples in ``MAX_DRAWS`` rounds.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    extra = np.zeros((0, 3)) if queries is None else np.asarray(queries, dtype=np.float64)
    if mode == "all":
        p, n, _, _ = sample_surface(v, f, count, rng)
        w = outer.winding_number_decided(v, f, extra) if queries is not None else None
        return p, n, w
    if mode != "outer":
        raise ValueError(f"mode={mode!r}: expected 'outer' or 'all'")
    eps = outer.probe_eps(v)
    pts, nrms, w_extra = [], [], None
    kept = drawn = 0
    m = math.ceil(count * oversample)  # the first draw; then from the keep rate
    for _ in range(MAX_DRAWS):
        p, n, _, _ = sample_surface(v, f, m, rng)
        q = np.concatenate([p + eps * n, extra if w_extra is None else extra[:0]])  # (m [+ q], 3)
        w = outer.winding_number_decided(v, f, q)
        if w_extra is None:
            w_extra = w[m:]
        keep = w[:m] <= 0.5
        pts.append(p[keep])
        nrms.append(n[keep])
        kept, drawn = kept + int(keep.sum()), drawn + m
        if kept >= count or kept == 0:
            break
        m = math.ceil((count - kept) / max(kept / drawn, 0.05) * 1.1) + 16
    if kept < count:
        raise ValueError(f"outer surface too small: {kept} of {drawn} surface samples are outer (not inside "
                         f"another part), {count} wanted")
    return np.concatenate(pts)[:count], np.concatenate(nrms)[:count], (w_extra if queries is not None else None)


def ground_truth(vertices: np.ndarray, faces: np.ndarray, params: TruthParams, rng: np.random.Generator) -> dict:
    """The ground-truth arrays of one mesh (see the module docstring), keyed by record field.

    vertices : (v, 3) float in the normalized frame, faces : (f, 3) int; rng : the pair's
    generator. Returns float32 points (``eval_surface`` (s, 6), ``eval_volume`` (u, 3),
    ``eval_near`` (m, 3)), float32 signed distances and bool inside flags; the sets whose size
    is 0 are absent.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    out = {}
    # stored points are float32: distances and signs are those of the stored coordinates
    vol = rng.uniform(-1.0, 1.0, (params.volume, 3)).astype(np.float32).astype(np.float64)  # (u, 3)
    n_surf = max(params.surface, params.near)
    if n_surf:
        p, n, w_vol = surface_samples(v, f, n_surf, rng, params.surface_mode, vol)
    else:
        p, n, w_vol = np.zeros((0, 3)), np.zeros((0, 3)), outer.winding_number_decided(v, f, vol)
    if params.surface:
        out["eval_surface"] = np.concatenate([p[:params.surface], n[:params.surface]], axis=1).astype(np.float32)
    query = MeshQuery(v, f)
    if params.volume:
        sdf = signed_distance(v, f, vol, query, w_vol).astype(np.float32)
        out.update(eval_volume=vol.astype(np.float32), eval_sdf=sdf, eval_inside=sdf < 0)
    if params.near:
        m = params.near
        sigma = np.where(np.arange(m) < m // 2, *constants.EVAL_NEAR_SIGMAS)  # (m,)
        near = (p[:m] + rng.normal(size=(m, 3)) * sigma[:, None]).astype(np.float32)  # (m, 3)
        sdf = signed_distance(v, f, near.astype(np.float64), query).astype(np.float32)
        out.update(eval_near=near, eval_near_sdf=sdf, eval_near_inside=sdf < 0)
    return out


def attach(record, vertices: np.ndarray, faces: np.ndarray, params: TruthParams, rng: np.random.Generator) -> None:
    """Set the ground-truth fields of ``record`` (a PairRecord) from its clean target mesh.

    vertices : (v, 3) float, the posed clean target in **asset** coordinates (mapped into the
    pair's frame with ``inv(record.to_asset)``); faces : (f, 3) int; rng : the pair's generator.
    """
    n_mat = similarity_inverse(np.asarray(record.to_asset, dtype=np.float64))
    for name, value in ground_truth(apply(n_mat, vertices), faces, params, rng).items():
        setattr(record, name, value)
