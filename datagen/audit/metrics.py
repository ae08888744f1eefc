"""Alpha-wrap defect metrics: pure functions on arrays (issue 8).

The wrap is meant to create defects (fused limbs, filled armpits); these functions measure
them on one posed source and one clean target. All lengths are in the asset's units unless a
name says ``_cm``/``_cm2``/``_l`` (converted with ``Character.unit_meters``).

Threshold
---------
``tau = AUDIT_TAU_OFFSETS * offset``, the wrap offset in asset units (``offset_rel *
bbox_diagonal`` of the posed clean source): 5 x 0.1 % = 0.5 % of the diagonal by default.
A wrap that only offsets the surface stays within ``offset`` (= tau / 5) of it; anything
farther than tau is a defect.

Per-face "farther than tau" areas (quadrature)
---------------------------------------------
Each triangle of longest edge ``L`` is split into ``m^2`` congruent sub-triangles, ``m =
clip(ceil(L / h), 1, QUAD_MAX_LEVEL)`` with spacing ``h = QUAD_SPACING x tau = 1.35 tau``
(:func:`face_quadrature`); each sub-triangle is represented by its centroid with weight
``area / m^2``, and its exact point-to-mesh distance (``correspond.MeshQuery``, libigl AABB)
decides whether the sub-triangle counts. Every point of a sub-triangle is within ``h / sqrt 3
= 0.78 tau`` of its centroid (for faces below the level cap) and distance is 1-Lipschitz, so
surface farther than ``1.78 tau`` is always counted and surface nearer than ``0.22 tau``,
which includes the plain offset band (``tau / 5``), never is; in between a sub-triangle
counts by its centroid. (An adaptive 1-to-4 refinement that decides exactly outside
``tau +- 0.25 tau`` was measured: about 2x the queries of the uniform rule at h = tau, because the
wrap's distance to the clean surface crosses tau over large smooth regions; not worth it.)
The same samples plus the mesh vertices give the directed Hausdorff distances (the max of
exact distances over that sampling: a lower estimate within ``0.78 tau`` of the true value).

Outer surface only
------------------
Real characters are overlapping closed parts: surface inside another part (joint shells, eyes,
teeth: hidden, ``geometry/outer.py``) lies farther than tau from any wrap by construction and
no AI-made mesh has it. With ``outer=True`` (the caller's choice: a character with hidden faces
at the bind pose, ``pair.Skinner.hidden_faces``, as the training targets decide) the fused and
exposed areas, their fractions and the clean-to-wrap and target-to-anchor maxima count outer
surface only: the outer test of the posed mesh (``outer.OuterTest``, probe ``outer.probe_eps``)
runs on the points farther than the threshold (the only ones whose status changes a figure) and
drops the hidden ones. The fractions divide by the area less that hidden far surface (hidden
surface within tau of the wrap, thin layers under the skin, is not probed and stays in the
denominator). ``fused_all_*`` and ``exposed_all_*`` keep the all-surface figures. The bridges,
their area and the fused bone pairs are outer by construction: the wrap lies outside every part,
and the closest clean point of a point outside every part is never inside one (the segment to
it would cross that part's surface first).

Fused bone pairs
----------------
Bridge samples (wrap samples farther than tau from the clean source) are mapped to the
dominant skin joint of their exact closest clean point (``correspond.dominant_joint``). Bridge
faces (a face with at least one bridge sample) are grouped into connected components by
shared edges: one component is one web or bridge. In a component, a bone *participates* when
its samples carry at least ``MIN_BONE_SHARE`` of the component's bridged area; every pair of
participating bones that are **not adjacent** is a fused pair, credited with the bridged
area of the component's samples anchored on either bone. Adjacency (:func:`bone_adjacency`):
the same joint, parent/child, or siblings (same parent: Shoulder-Neck, LeftUpLeg-RightUpLeg,
Index1-Middle1), because their surfaces meet by construction; a grandparent is *not* adjacent
(an upper arm webbed to Spine2 past the shoulder is a real fusion). Pairs below
``MIN_PAIR_AREA_FRAC`` of the clean surface area are dropped as noise.

Newly exposed target surface
----------------------------
Anchors are a sparse FPS subset of the source points; their covering radius ``r_cov`` (every
source sample lies within it of an anchor) is usually larger than tau (4096 anchors on a
human: ~1-2 cm against tau ~1 cm), so "farther than tau from all anchors" alone would count
most of any target. The exposure threshold is therefore ``tau + r_cov``
(:func:`exposure_threshold`): beyond it a target point is farther than tau from anything the
carried anchors can cover. The same threshold counts far completion anchors.

Self-contact score (stress-test selection)
-----------------------------------------
``score = fused_frac + bridged_frac + PAIR_WEIGHT * n_fused_pairs``: fused area / clean area
(outer surface, see above) plus bridged area / wrap area, plus 0.01 per fused non-adjacent bone
pair (one pair weighs like 1 % of the surface being swallowed), see :func:`self_contact_score`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..geometry.correspond import MeshQuery, dominant_joint
from ..geometry.manifold import to_manifold
from ..geometry.outer import OuterTest
from ..geometry.sampling import face_areas_normals, vertex_normals

# --- audit constants (module-local, documented above) --------------------------------------
AUDIT_TAU_OFFSETS = 5          # tau = this x the wrap offset (0.5 % of the bbox diagonal)
QUAD_MAX_LEVEL = 16            # at most 16^2 quadrature sub-triangles per face 
QUAD_SPACING = 1.35            # quadrature spacing h = 1.35 tau (module docstring)
MIN_BONE_SHARE = 0.1           # a bone joins a bridge component with >= 10 % of its area
MIN_PAIR_AREA_FRAC = 1e-4      # fused pairs below 0.01 % of the clean area are dropped
PAIR_WEIGHT = 0.01             # self-contact score per fused bone pair

__all__ = [
    "AUDIT_TAU_OFFSETS", "bbox_diagonal", "audit_tau", "face_areas", "face_quadrature", "far_area",
    "signed_volume", "wrap_validity", "bone_adjacency", "face_components", "fused_bone_pairs",
    "format_pairs", "exposure_threshold", "covering_radius", "far_outer", "exposed_area", "self_contact_score",
    "SourceAudit", "TargetAudit", "audit_source", "audit_target",
]


# ------------------------------------------------------------------------------ basic geometry
def bbox_diagonal(vertices: np.ndarray) -> float:
    """Length of the axis-aligned bounding-box diagonal. vertices : (v, 3) float."""
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise ValueError(f"vertices must be a non-empty (v, 3) array, got shape {v.shape}")
    return float(np.linalg.norm(v.max(axis=0) - v.min(axis=0)))


def audit_tau(vertices: np.ndarray, offset: float) -> float:
    """The defect threshold ``AUDIT_TAU_OFFSETS x offset`` in asset units.

    vertices : (v, 3) float, the posed clean source (the wrap's own reference for its offset);
    offset : the wrap offset as a fraction of that bbox diagonal.
    """
    if not offset > 0:
        raise ValueError(f"offset must be > 0, got offset={offset}")
    return float(AUDIT_TAU_OFFSETS * offset * bbox_diagonal(vertices))


def face_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Triangle areas. vertices : (v, 3) float, faces : (f, 3) int -> (f,) float64."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    return 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)


def _subtriangle_centroids(m: int) -> np.ndarray:
    """Barycentric centroids of the m^2 sub-triangles of the regular m-subdivision: (m^2, 3)."""
    i, j = np.meshgrid(np.arange(m), np.arange(m), indexing="ij")
    up = (i + j) <= m - 1                              # upward sub-triangles
    down = (i + j) <= m - 2                            # downward ones
    u = np.concatenate([(i[up] + 1 / 3) / m, (i[down] + 2 / 3) / m])
    w = np.concatenate([(j[up] + 1 / 3) / m, (j[down] + 2 / 3) / m])
    return np.stack([1.0 - u - w, u, w], axis=1)     # (m^2, 3)


def face_quadrature(vertices: np.ndarray, faces: np.ndarray, spacing: float,
                    max_level: int = QUAD_MAX_LEVEL) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Area quadrature points: sub-triangle centroids of an ``m``-subdivision of each face.

    Parameters
    ----------
    vertices : (v, 3) float
    faces : (f, 3) int
    spacing : float > 0, largest sub-triangle edge ``h`` (``m = clip(ceil(L / h), 1, max_level)``
      with ``L`` the face's longest edge).

    Returns
    -------
    points : (q, 3) float64
    face : (q,) int64, the face of each point (faces in increasing order, grouped)
    weight : (q,) float64, area represented by each point; ``bincount(face, weight)`` is the
      face areas exactly.
    """
    if not spacing > 0:
        raise ValueError(f"quadrature spacing must be > 0, got {spacing}")
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    tri = v[f]                                                      # (f, 3, 3)
    longest = np.linalg.norm(tri - tri[:, [1, 2, 0]], axis=2).max(axis=1)  # (f,)
    level = np.clip(np.ceil(longest / spacing), 1, max_level).astype(np.int64)  # (f,)
    area = face_areas(v, f)
    pts, fid, wts = [], [], []
    for m in np.unique(level):
        sel = np.flatnonzero(level == m)                            # faces at this level
        bary = _subtriangle_centroids(int(m))                       # (m^2, 3)
        pts.append(np.einsum("sc,fcd->fsd", bary, tri[sel]).reshape(-1, 3))  # (|sel| m^2, 3)
        fid.append(np.repeat(sel, len(bary)))
        wts.append(np.repeat(area[sel] / len(bary), len(bary)))
    order = np.argsort(np.concatenate(fid), kind="stable")
    return np.concatenate(pts)[order], np.concatenate(fid)[order], np.concatenate(wts)[order]


def far_area(dist: np.ndarray, face: np.ndarray, weight: np.ndarray, n_faces: int,
             tau: float) -> np.ndarray:
    """Per-face area farther than ``tau``: dist, face, weight (q,) from a quadrature -> (f,) float64."""
    far = np.asarray(dist) > tau                                    # (q,)
    return np.bincount(np.asarray(face)[far], np.asarray(weight)[far], minlength=n_faces)


def signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Enclosed volume by the divergence theorem (exact for closed outward meshes; for open or
    inconsistently oriented meshes only an estimate). vertices (v, 3), faces (f, 3) -> float."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    c = v[f] - v.mean(axis=0)                                       # (f, 3, 3), centred for precision
    return float(np.einsum("fi,fi->f", c[:, 0], np.cross(c[:, 1], c[:, 2])).sum() / 6.0)


# ------------------------------------------------------------------------------ wrap validity
def _edge_counts(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(undirected edge multiplicities (e,), directed-edge duplicates count) of a triangle list."""
    f = np.asarray(faces, dtype=np.int64)
    directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])  # (3f, 2)
    n = int(f.max()) + 1 if len(f) else 1
    dkeys = directed[:, 0] * n + directed[:, 1]
    dup = len(dkeys) - len(np.unique(dkeys))
    und = np.sort(directed, axis=1)
    _, counts = np.unique(und[:, 0] * n + und[:, 1], return_counts=True)
    return counts, dup


def wrap_validity(vertices: np.ndarray, faces: np.ndarray) -> dict:
    """Topological validity of a wrap.

    vertices : (v, 3) float, faces : (f, 3) int. Returns a dict: ``watertight`` (every edge in
    exactly two faces, each direction once), ``manifold`` (manifold3d accepts it as a
    2-manifold: status NoError), ``genus`` and ``components`` (manifold3d; -1 when not a
    manifold), ``faces``, ``volume`` (asset units^3, signed, outward positive).
    """
    f = np.asarray(faces, dtype=np.int64)
    counts, dup = _edge_counts(f) if len(f) else (np.zeros(0), 0)
    watertight = bool(len(f) and np.all(counts == 2) and dup == 0)
    man = to_manifold(vertices, f)
    ok = man is not None
    return {"watertight": watertight, "manifold": bool(ok),
            "genus": int(man.genus()) if ok else -1,
            "components": int(len(man.decompose())) if ok else -1,
            "faces": int(len(f)), "volume": signed_volume(vertices, f)}


# --------------------------------------------------------------------------- fused bone pairs
def bone_adjacency(parents: np.ndarray) -> np.ndarray:
    """Which bones count as adjacent (their surfaces meet by construction).

    parents : (k,) int, -1 for roots. Returns (k, k) bool: True on the diagonal, for
    parent/child and for siblings (same parent); grandparents and cousins are not adjacent.
    """
    p = np.asarray(parents, dtype=np.int64)
    k = len(p)
    adj = np.eye(k, dtype=bool)
    child = np.flatnonzero(p >= 0)
    adj[child, p[child]] = adj[p[child], child] = True
    same = (p[:, None] == p[None, :]) & (p[:, None] >= 0)          # (k, k) siblings
    return adj | same


def face_components(faces: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Connected components of the masked faces through shared edges.

    faces : (f, 3) int; mask : (f,) bool. Returns (f,) int64 component label, -1 where unmasked.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    f = np.asarray(faces, dtype=np.int64)
    sel = np.flatnonzero(mask)
    labels = np.full(len(f), -1, dtype=np.int64)
    if len(sel) == 0:
        return labels
    sub = f[sel]
    edges = np.sort(np.concatenate([sub[:, [0, 1]], sub[:, [1, 2]], sub[:, [2, 0]]]), axis=1)  # (3s, 2)
    owner = np.tile(np.arange(len(sel)), 3)
    n = int(f.max()) + 1
    key = edges[:, 0] * n + edges[:, 1]
    order = np.argsort(key, kind="stable")
    key, owner = key[order], owner[order]
    same = np.flatnonzero(key[1:] == key[:-1])                      # consecutive faces sharing an edge
    g = coo_matrix((np.ones(len(same)), (owner[same], owner[same + 1])), shape=(len(sel), len(sel)))
    _, lab = connected_components(g, directed=False)
    labels[sel] = lab
    return labels


def fused_bone_pairs(faces: np.ndarray, sample_face: np.ndarray, sample_weight: np.ndarray,
                     sample_bone: np.ndarray, parents: np.ndarray, min_area: float = 0.0,
                     min_share: float = MIN_BONE_SHARE) -> list[tuple[int, int, float]]:
    """Non-adjacent bone pairs joined by bridges (see the module docstring for the rule).

    Parameters
    ----------
    faces : (fw, 3) int, the wrap's faces.
    sample_face, sample_weight, sample_bone : (b,) int64, float64, int — the **bridge**
      samples only: their wrap face, area, and dominant joint of their closest clean point.
    parents : (k,) int, the skeleton.
    min_area : pairs with less credited area are dropped.

    Returns
    -------
    [(a, b, area)] with a < b joint indices, summed over components, largest area first
    (ties by joint indices).
    """
    if len(sample_face) == 0:
        return []
    adj = bone_adjacency(parents)
    k = len(adj)
    mask = np.zeros(len(faces), dtype=bool)
    mask[sample_face] = True
    comp = face_components(faces, mask)[sample_face]                # (b,) component of each sample
    key = comp * k + np.asarray(sample_bone, dtype=np.int64)
    ukey, inv = np.unique(key, return_inverse=True)
    area = np.bincount(inv, sample_weight)                          # (u,) area per (component, bone)
    ucomp, ubone = ukey // k, ukey % k
    totals: dict[tuple[int, int], float] = {}
    for c in np.unique(ucomp):
        rows = np.flatnonzero(ucomp == c)
        total = area[rows].sum()
        part = rows[area[rows] >= min_share * total]                # participating bones
        for ia in range(len(part)):
            for ib in range(ia + 1, len(part)):
                a, b = int(ubone[part[ia]]), int(ubone[part[ib]])
                if adj[a, b]:
                    continue
                pair = (min(a, b), max(a, b))
                totals[pair] = totals.get(pair, 0.0) + float(area[part[ia]] + area[part[ib]])
    out = [(a, b, s) for (a, b), s in totals.items() if s >= min_area]
    return sorted(out, key=lambda t: (-t[2], t[0], t[1]))


def format_pairs(pairs: list[tuple[int, int, float]], joint_names: list[str], to_cm2: float) -> str:
    """'LeftForeArm-Spine1: 41 cm^2; ...' in the character's own joint names.

    pairs : from :func:`fused_bone_pairs` (area in asset units^2); to_cm2 : cm^2 per unit^2.
    """
    return "; ".join(f"{joint_names[a]}-{joint_names[b]}: {s * to_cm2:.0f} cm^2" for a, b, s in pairs)


# ------------------------------------------------------------------------------ outer surface
def far_outer(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray, normals: np.ndarray,
              far: np.ndarray) -> np.ndarray:
    """Which points count for an outer-surface figure: all but the far ones on hidden surface.

    vertices : (v, 3) float, faces : (f, 3) int: the posed mesh the points lie on.
    points, normals : (q, 3) float, points on it and their unit normals; far : (q,) bool, the
    points beyond the figure's threshold: only those are probed (``outer.OuterTest``).
    Returns (q,) bool.
    """
    keep = np.ones(len(points), dtype=bool)
    idx = np.flatnonzero(far)
    if len(idx):
        keep[idx] = OuterTest(vertices, faces)(np.asarray(points)[idx], np.asarray(normals)[idx])
    return keep


# ----------------------------------------------------------------------------- target exposure
def covering_radius(points: np.ndarray, anchors: np.ndarray) -> float:
    """Largest distance of a point to its nearest anchor. points (n, 3), anchors (a, 3) float."""
    from scipy.spatial import cKDTree

    d, _ = cKDTree(np.asarray(anchors, dtype=np.float64)).query(np.asarray(points, dtype=np.float64))
    return float(np.max(d)) if len(d) else 0.0


def exposure_threshold(tau: float, r_cov: float) -> float:
    """Distance beyond which a target point counts as newly exposed: ``tau + r_cov``."""
    return float(tau + r_cov)


def exposed_area(target_vertices: np.ndarray, faces: np.ndarray, anchors: np.ndarray,
                 threshold: float, spacing: float, outer: bool = True) -> tuple[np.ndarray, np.ndarray, float]:
    """Per-face area of the clean target farther than ``threshold`` from every anchor.

    target_vertices : (v, 3) float; faces : (f, 3) int; anchors : (a, 3) float, the target
    anchors in the same (asset) frame; spacing : quadrature spacing (tau); outer : count outer
    surface only (module docstring).
    Returns (exposed (f,) float64 area per face, on outer surface when ``outer``; the same on
    all surface; max distance of the counted target surface to the anchors).
    """
    from scipy.spatial import cKDTree

    pts, fid, w = face_quadrature(target_vertices, faces, spacing)
    d, _ = cKDTree(np.asarray(anchors, dtype=np.float64)).query(pts)  # (q,)
    exposed_all = far_area(d, fid, w, len(faces), threshold)
    if not outer:
        return exposed_all, exposed_all, float(d.max())
    normals = face_areas_normals(target_vertices, faces)[1][fid]  # (q, 3)
    counted = far_outer(target_vertices, faces, pts, normals, d > threshold)
    exposed = far_area(np.where(counted, d, 0.0), fid, w, len(faces), threshold)
    return exposed, exposed_all, float(d[counted].max()) if counted.any() else 0.0


def self_contact_score(fused_frac: float, bridged_frac: float, n_pairs: int) -> float:
    """``fused_frac + bridged_frac + PAIR_WEIGHT * n_pairs`` (module docstring)."""
    return float(fused_frac + bridged_frac + PAIR_WEIGHT * n_pairs)


# --------------------------------------------------------------------------------- one source
@dataclass(slots=True, eq=False)
class SourceAudit:
    """The audit of one posed source.

    metrics : flat dict (name -> bool/int/float/str) for a table row; units in the names.
    clean_far : (f,) float64 fraction of each clean face farther than tau from the wrap (fused;
      outer surface only when the audit counts outer surface).
    wrap_far : (fw,) float64 fraction of each wrap face farther than tau from the clean source.
    pairs : [(joint a, joint b, bridged area in asset units^2)].
    """

    metrics: dict
    clean_far: np.ndarray
    wrap_far: np.ndarray
    pairs: list = field(default_factory=list)


def audit_source(clean_vertices: np.ndarray, faces: np.ndarray, wrap_vertices: np.ndarray,
                 wrap_faces: np.ndarray, skin_joints: np.ndarray, skin_weights: np.ndarray,
                 parents: np.ndarray, joint_names: list[str], tau: float,
                 unit_meters: float = 1.0, outer: bool = True) -> SourceAudit:
    """Every source-side metric of one posed source and its wrap.

    Parameters
    ----------
    clean_vertices : (v, 3) float, the posed clean source; faces : (f, 3) int.
    wrap_vertices : (w, 3) float, wrap_faces : (fw, 3) int, its alpha wrap.
    skin_joints : (v, n) int, skin_weights : (v, n) float: the character's skin.
    parents : (k,) int; joint_names : k names.
    tau : defect threshold, asset units (:func:`audit_tau`).
    unit_meters : meters per asset unit (areas reported in cm^2, lengths in cm, volumes in l).
    outer : count outer surface only (module docstring); False for a character with no hidden
      face at the bind pose, whose surface is all outer.
    """
    t0 = time.perf_counter()
    if not tau > 0:
        raise ValueError(f"tau must be > 0, got {tau}")
    cm, cm2, litre = 100.0 * unit_meters, (100.0 * unit_meters) ** 2, 1000.0 * unit_meters ** 3
    cv = np.asarray(clean_vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    wv = np.asarray(wrap_vertices, dtype=np.float64)
    wf = np.asarray(wrap_faces, dtype=np.int64)

    h = QUAD_SPACING * tau
    # clean -> wrap: swallowed (fused) surface
    cq, cf, cw = face_quadrature(cv, f, h)                          # (qc, 3), (qc,), (qc,)
    _, _, _, d_c = MeshQuery(wv, wf).closest(np.concatenate([cq, cv]))  # samples, then vertices
    fused_all = far_area(d_c[: len(cq)], cf, cw, len(f), tau)       # (f,)
    if outer:
        normals = np.concatenate([face_areas_normals(cv, f)[1][cf], vertex_normals(cv, f)])
        counted = far_outer(cv, f, np.concatenate([cq, cv]), normals, d_c > tau)  # (qc + v,)
        fused = far_area(np.where(counted[: len(cq)], d_c[: len(cq)], 0.0), cf, cw, len(f), tau)
    else:
        counted, fused = np.ones(len(d_c), dtype=bool), fused_all
    # wrap -> clean: bridges and webs
    wq, wfid, ww = face_quadrature(wv, wf, h)
    _, c_face, c_bary, d_w = MeshQuery(cv, f).closest(np.concatenate([wq, wv]))
    bridged = far_area(d_w[: len(wq)], wfid, ww, len(wf), tau)      # (fw,)
    h_cw, h_wc = float(d_c[counted].max()), float(d_w.max())

    clean_area, wrap_area = face_areas(cv, f), face_areas(wv, wf)
    far = np.flatnonzero(d_w[: len(wq)] > tau)                      # bridge samples
    bones = (dominant_joint(skin_joints, skin_weights, f, c_face[far], c_bary[far], len(joint_names))
             if len(far) else np.zeros(0, np.int32))
    pairs = fused_bone_pairs(wf, wfid[far], ww[far], bones, parents,
                             min_area=MIN_PAIR_AREA_FRAC * clean_area.sum())
    valid = wrap_validity(wv, wf)
    clean_vol = signed_volume(cv, f)
    fused_frac = float(fused.sum() / max(clean_area.sum() - (fused_all.sum() - fused.sum()), 1e-300))
    bridged_frac = float(bridged.sum() / max(wrap_area.sum(), 1e-300))
    metrics = {
        "tau_cm": tau * cm,
        "clean_faces": int(len(f)), "wrap_faces": valid["faces"],
        "wrap_watertight": valid["watertight"], "wrap_manifold": valid["manifold"],
        "wrap_genus": valid["genus"], "wrap_components": valid["components"],
        "clean_volume_l": clean_vol * litre, "wrap_volume_l": valid["volume"] * litre,
        "volume_ratio": valid["volume"] / clean_vol if clean_vol else float("nan"),
        "clean_area_cm2": float(clean_area.sum() * cm2), "wrap_area_cm2": float(wrap_area.sum() * cm2),
        "outer_only": bool(outer),
        "fused_area_cm2": float(fused.sum() * cm2), "fused_frac": fused_frac,
        "fused_all_area_cm2": float(fused_all.sum() * cm2),
        "bridged_area_cm2": float(bridged.sum() * cm2), "bridged_frac": bridged_frac,
        "hausdorff_clean_to_wrap_cm": h_cw * cm,
        "hausdorff_wrap_to_clean_cm": h_wc * cm,
        "distance_queries": int(len(d_c) + len(d_w)),
        "n_fused_pairs": len(pairs),
        "fused_pairs": format_pairs(pairs, joint_names, cm2),
        "self_contact_score": self_contact_score(fused_frac, bridged_frac, len(pairs)),
    }
    metrics["audit_source_seconds"] = time.perf_counter() - t0
    return SourceAudit(metrics, fused / np.maximum(clean_area, 1e-300), bridged / np.maximum(wrap_area, 1e-300),
                       pairs)


# --------------------------------------------------------------------------------- one target
@dataclass(slots=True, eq=False)
class TargetAudit:
    """metrics : flat dict; exposed : (f,) float64 fraction of each clean target face exposed (outer
    surface only when the audit counts outer surface)."""

    metrics: dict
    exposed: np.ndarray


def audit_target(target_vertices: np.ndarray, faces: np.ndarray, target_anchors: np.ndarray,
                 completion_dist: np.ndarray, tau: float, r_cov: float,
                 unit_meters: float = 1.0, outer: bool = True) -> TargetAudit:
    """Target-side metrics of one pair, in asset units.

    Parameters
    ----------
    target_vertices : (v, 3) float, the posed clean target; faces : (f, 3) int.
    target_anchors : (a, 3) float, the pair's target anchors mapped to asset coordinates.
    completion_dist : (c,) float, the completion anchors' distances, asset units.
    tau : the source's defect threshold; r_cov : the anchors' covering radius on the source
      samples (:func:`covering_radius`), asset units.
    outer : count outer surface only (as in :func:`audit_source`).
    """
    t0 = time.perf_counter()
    cm, cm2 = 100.0 * unit_meters, (100.0 * unit_meters) ** 2
    thr = exposure_threshold(tau, r_cov)
    exposed, exposed_all, dmax = exposed_area(target_vertices, faces, target_anchors, thr, tau, outer)
    area = face_areas(target_vertices, faces)
    outer_area = area.sum() - (exposed_all.sum() - exposed.sum())  # less the hidden exposed surface
    cd = np.asarray(completion_dist, dtype=np.float64)
    metrics = {
        "anchor_cover_cm": r_cov * cm, "exposure_threshold_cm": thr * cm,
        "target_area_cm2": float(area.sum() * cm2),
        "exposed_area_cm2": float(exposed.sum() * cm2),
        "exposed_frac": float(exposed.sum() / max(outer_area, 1e-300)),
        "exposed_all_area_cm2": float(exposed_all.sum() * cm2),
        "target_anchor_gap_cm": dmax * cm,
        "n_completion_far": int(np.count_nonzero(cd > thr)),
        "n_completion_far_tau": int(np.count_nonzero(cd > tau)),
        "audit_target_seconds": time.perf_counter() - t0,
    }
    return TargetAudit(metrics, exposed / np.maximum(area, 1e-300))
