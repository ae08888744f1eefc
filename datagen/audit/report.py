"""``datagen audit`` and ``datagen select-stress``: run the defect metrics over a manifest or a
shard folder, write ``audit.parquet`` and a self-contained ``report.html``, pick stress pairs.

Inputs
------
* ``MANIFEST.toml``: ``make_plan``; every source is computed with ``pair.make_source`` and
  every pair with ``pair.make_target`` and ``pair.make_pairs`` (the manifest's parameters), as a build would.
* ``SHARD_DIR``: ``SHARD_DIR/build.json`` names the manifest (and its hash, which must still
  match); the pairs present in the shards are audited. ``pair_id``, ``target_anchors``,
  ``completion_dist``, ``to_asset`` and ``wrap_faces`` are read from the shards (selected
  columns); the clean posed meshes and the wrap are recomputed from the manifest, and a wrap
  whose face count differs from the shard's is an error (the shards came from other code).

Poses are rebuilt exactly as the shard builder builds them: the same ``inputs.ShardInputs`` (one
retarget per (character, clip) with the frames the shard needs, finger and twist augmentation)
and the same derived generators (``inputs.source_rng``, ``inputs.pair_rng``).

Outputs (``--out DIR``)
-----------------------
* ``audit.parquet``: **one row per pair**; the source-level metrics (``metrics.SourceAudit``)
  are repeated on each of the source's pairs, then the target-level ones
  (``metrics.TargetAudit``). Units are in the column names (cm, cm^2, litres, seconds). For a
  character with hidden faces at the bind pose (``pair.Skinner.hidden_faces``) the fused and
  exposed figures count outer surface only (``outer_only``; ``fused_all_area_cm2`` and
  ``exposed_all_area_cm2`` include the hidden surface), see ``metrics``.
* ``report.html``: one offline file: summary numbers, a colour legend, interactive 3D views
  of the worst ``N_WORST`` sources (plotly, its JavaScript embedded once), histograms (PNG)
  and a sortable pair table with PNG thumbnails (data URIs).

``select-stress`` scores the test split's sources (split "test", all splits when there is no
"test"), ranks their pairs by self-contact score (highest first, ties by pair id) and writes
the top K as a resolved manifest: the input manifest's sections plus ``[pairs] explicit``
(see :func:`stress_manifest_text`).
"""

from __future__ import annotations

import base64
import html
import io
import json
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ConfigError, DatagenError
from ..shards.writer import atomic_write_bytes
from . import metrics as M

N_WORST = 5              # sources shown in 3D
MAX_VIEW_FACES = 12000   # meshes in the 3D views are decimated to at most this many faces
THUMB_SIZE = (128, 96)   # thumbnail (height, width) in pixels
BUILD_JSON = "build.json"

COLOURS = {  # legend: part -> (colour, meaning)
    "clean": ("#b8b8b8", "clean posed source"),
    "fused": ("#d62728", "fused: clean outer surface farther than tau from the wrap"),
    "wrap": ("#6baed6", "alpha wrap (translucent)"),
    "bridge": ("#08306b", "bridge / web: wrap farther than tau from the clean source"),
    "target": ("#c7c7c7", "clean target"),
    "exposed": ("#ff7f0e", "newly exposed: outer target surface farther than tau + anchor spacing from all "
                           "target anchors"),
}


# ============================================================================ the audit loop
@dataclass(slots=True, eq=False)
class View:
    """What the 3D view of one source needs (asset coordinates)."""

    source_id: str
    metrics: dict
    vertices: np.ndarray          # (v, 3) clean posed source
    faces: np.ndarray             # (f, 3)
    clean_far: np.ndarray         # (f,)
    wrap_vertices: np.ndarray     # (w, 3)
    wrap_faces: np.ndarray        # (fw, 3)
    wrap_far: np.ndarray          # (fw,)
    target_id: str = ""
    target_vertices: np.ndarray | None = None   # (v, 3) clean target of its most exposed pair
    exposed: np.ndarray | None = None           # (f,)
    unit_meters: float = 1.0


def _scale_of(to_asset: np.ndarray) -> float:
    """Uniform scale of a similarity (4, 4): asset distance per normalized distance."""
    return float(np.cbrt(np.linalg.det(np.asarray(to_asset, dtype=np.float64)[:3, :3])))


def read_shard_pairs(path: Path) -> dict[str, dict]:
    """pair_id -> {target_anchors (a, 3), completion_dist (c,), to_asset (4, 4), wrap_faces} of one shard."""
    import pyarrow.parquet as pq

    from ..shards.schema import table_pairs

    cols = ["pair_id", "target_anchors", "completion_dist", "to_asset", "wrap_faces"]
    return {p["pair_id"]: {c: p[c] for c in cols[1:]} for p in table_pairs(pq.read_table(path, columns=cols), cols)}


def audit_plan(plan, shard_dir: Path | None = None, n_worst: int = N_WORST, log=None,
               splits: set[str] | None = None, target_side: bool = True, thumbnails: bool = True):
    """Audit every source (and pair) of ``plan``; returns (rows, views, notes, thumbs).

    shard_dir : audit only the pairs present in its shards (target data read from them);
      None: compute every pair. splits : restrict to these splits. target_side : False skips
      the pairs' target metrics (and the full source synthesis): what ``select-stress`` needs.
    rows : one dict per pair; views : the ``n_worst`` sources of highest score, worst first;
    thumbs : PNG data URIs, source id -> source with fused faces, 't:' + pair id -> target
    with exposed faces (when ``thumbnails``).
    """
    from ..geometry.transforms import apply
    from ..inputs import ShardInputs, pair_rng, source_rng
    from ..pair import PairParams, make_pairs, make_source, make_target, source_mesh

    m = plan.manifest
    params = PairParams.from_manifest(m.geometry, m.pairs["skinning"], pairs=m.pairs)
    characters: dict = {}
    motions: dict = {}
    skinners: dict = {}
    rows: list[dict] = []
    views: list[View] = []
    notes: list[str] = []
    thumbs: dict[str, str] = {}
    n_sources = sum(len(sh.sources) for sh in plan.shards if splits is None or sh.split in splits)
    done = 0
    for shard in plan.shards:
        if splits is not None and shard.split not in splits:
            continue
        stored = None
        if shard_dir is not None:
            path = shard_dir / shard.name
            if not path.is_file():
                notes.append(f"shard {shard.name} is missing from {shard_dir}: its "
                             f"{len(shard.pair_ids)} pairs are not audited")
                done += len(shard.sources)
                continue
            stored = read_shard_pairs(path)
        poser = ShardInputs(shard.sources, plan.characters, plan.motions, m.pairs, m.motions,
                            m.characters["strict_weights"], character_cache=characters, motion_cache=motions,
                            skinner_cache=skinners)
        for spec in shard.sources:
            done += 1
            pairs = [p for p in spec.pairs if stored is None or p.pair_id in stored]
            if not pairs:
                continue
            t0 = time.perf_counter()
            try:
                c = poser.character(spec.character)
                sk = poser.skinner(spec.character, params.skinning)
                rng = source_rng(m.seed, shard.split, spec.source_id)
                pose = poser.pose(spec.character, spec.source, rng)
                if target_side:
                    src = make_source(sk, pose, params, rng)
                    verts, wv, wf, wsec = src.vertices, src.wrap_vertices, src.wrap_faces, src.wrap_seconds
                else:  # make_source's first stages only: skin, then wrap
                    _, verts, wv, wf, wsec = source_mesh(sk, pose, params)
            except DatagenError as e:
                notes.append(f"source {spec.source_id}: {type(e).__name__}: {e}")
                continue
            tau = M.audit_tau(verts, params.offset)
            outer = bool(sk.hidden_faces().any())  # hidden parts at the bind pose, as the targets decide
            sa = M.audit_source(verts, c.faces, wv, wf, c.skin_joints, c.skin_weights, c.parents,
                                c.joint_names, tau, c.unit_meters, outer)
            base = {"source_id": spec.source_id, "split": spec.split, "character": spec.character,
                    "source_motion": spec.source.motion, "source_frame": int(spec.source.frame),
                    "wrap_seconds": float(wsec), **sa.metrics}
            worst_target = (None, None, -1.0, "")
            r_cov = M.covering_radius(src.points, src.points[src.anchor_idx]) if target_side else 0.0
            poses, made = {}, {}
            if target_side:
                for p in pairs:
                    prng = pair_rng(m.seed, p.pair_id)
                    poses[p.pair_id] = tpose = poser.pose(spec.character, p.target, prng)
                    if stored is None:
                        made[p.pair_id] = make_target(sk, src, tpose, params, prng, p.record_ids())
                if stored is None:  # as the build makes them: the source's frame holds all its targets
                    made = dict(zip(made, make_pairs(sk, src, list(made.values()), params)))
            for p in pairs:
                row = {"pair_id": p.pair_id, **base, "target_motion": p.target.motion,
                       "target_frame": int(p.target.frame)}
                if target_side:
                    tpose = poses[p.pair_id]
                    if stored is None:
                        rec = made[p.pair_id]
                        got = {"target_anchors": rec.target_anchors, "completion_dist": rec.completion_dist,
                               "to_asset": rec.to_asset, "wrap_faces": rec.wrap_faces}
                    else:
                        got = stored[p.pair_id]
                        if params.wrap and int(got["wrap_faces"]) != len(wf):
                            raise DatagenError(
                                f"pair {p.pair_id}: the recomputed wrap has {len(wf)} faces but the shard "
                                f"{shard.name} says {int(got['wrap_faces'])}: the shards were built by other "
                                f"code or inputs than {m.path}")
                    tverts = sk.vertices(sk.globals(tpose)[0][None])[0]  # (v, 3) clean target
                    anchors = apply(np.asarray(got["to_asset"], np.float64),
                                    np.asarray(got["target_anchors"], np.float64))
                    dist = np.asarray(got["completion_dist"], np.float64) * _scale_of(got["to_asset"])
                    ta = M.audit_target(tverts, c.faces, anchors, dist, tau, r_cov, c.unit_meters, outer)
                    row.update(ta.metrics)
                    if thumbnails:
                        thumbs["t:" + p.pair_id] = _png_data_uri(render_thumbnail(
                            tverts, c.faces, ta.exposed >= 0.5, COLOURS["target"][0], COLOURS["exposed"][0]))
                    if ta.metrics["exposed_frac"] > worst_target[2]:
                        worst_target = (tverts, ta.exposed, ta.metrics["exposed_frac"], p.pair_id)
                rows.append(row)
            score = sa.metrics["self_contact_score"]
            if thumbnails:
                thumbs[spec.source_id] = _png_data_uri(render_thumbnail(
                    verts, c.faces, sa.clean_far >= 0.5, COLOURS["clean"][0], COLOURS["fused"][0]))
            views.append(View(spec.source_id, dict(rows[-1]), verts, np.asarray(c.faces), sa.clean_far,
                              np.asarray(wv), np.asarray(wf), sa.wrap_far, worst_target[3], worst_target[0],
                              worst_target[1], c.unit_meters))
            views.sort(key=lambda v: (-v.metrics["self_contact_score"], v.source_id))
            del views[n_worst:]
            if log:
                log(f"audit [{done}/{n_sources}] {spec.source_id}: score {score:.3f}, fused "
                    f"{sa.metrics['fused_area_cm2']:.0f} cm^2, bridged {sa.metrics['bridged_area_cm2']:.0f} cm^2, "
                    f"{len(pairs)} pairs ({time.perf_counter() - t0:.1f} s)")
    return rows, views, notes, thumbs


# ============================================================================ images
def _png_data_uri(rgb: np.ndarray) -> str:
    """(h, w, 3) float in [0, 1] -> 'data:image/png;base64,...'."""
    import matplotlib.image

    buf = io.BytesIO()
    matplotlib.image.imsave(buf, np.clip(rgb, 0, 1), format="png")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


def _hex_rgb(colour: str) -> np.ndarray:
    return np.array([int(colour[i:i + 2], 16) for i in (1, 3, 5)]) / 255.0


def render_thumbnail(vertices: np.ndarray, faces: np.ndarray, highlight: np.ndarray, base: str,
                     mark: str, size: tuple[int, int] = THUMB_SIZE) -> np.ndarray:
    """Front view (looking down -Z, Y up) of a mesh with highlighted faces, as an image.

    vertices (v, 3) float, faces (f, 3) int, highlight (f,) bool; base/mark: '#rrggbb'.
    Quadrature points (spacing ~ one pixel) are splatted into a z-buffer and Lambert-shaded
    with their face normal. Returns (h, w, 3) float64 in [0, 1], white background.
    """
    h, w = size
    v = np.asarray(vertices, np.float64)
    lo, hi = v.min(axis=0), v.max(axis=0)
    scale = 0.92 * min((h - 1) / max(hi[1] - lo[1], 1e-12), (w - 1) / max(hi[0] - lo[0], 1e-12))
    pts, fid, _ = M.face_quadrature(v, faces, 1.0 / scale, max_level=6)  # (q, 3)
    n = np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]])  # (f, 3)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    shade = 0.35 + 0.65 * np.abs(n[:, 2])                            # (f,) head-on light
    col = np.where(np.asarray(highlight)[:, None], _hex_rgb(mark), _hex_rgb(base)) * shade[:, None]
    cx, cy = (lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2
    px = np.round((pts[:, 0] - cx) * scale + w / 2).astype(np.int64)
    py = np.round((cy - pts[:, 1]) * scale + h / 2).astype(np.int64)
    ok = (px >= 0) & (px < w) & (py >= 0) & (py < h)
    pix, z, f = py[ok] * w + px[ok], pts[ok, 2], fid[ok]
    order = np.lexsort((z, pix))                                      # by pixel, then depth
    last = np.r_[pix[order][1:] != pix[order][:-1], True]             # nearest (largest z) per pixel
    img = np.ones((h * w, 3))
    img[pix[order][last]] = col[f[order][last]]
    return img.reshape(h, w, 3)


def _histograms(rows: list[dict]) -> str:
    """PNG data URI of the metric histograms over sources (and pairs for target metrics)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    per_source = {r["source_id"]: r for r in rows}
    panels = [("fused_area_cm2", "fused area per source (cm²)", per_source.values()),
              ("bridged_area_cm2", "bridged area per source (cm²)", per_source.values()),
              ("self_contact_score", "self-contact score per source", per_source.values()),
              ("exposed_area_cm2", "newly exposed target area per pair (cm²)", rows)]
    fig, axes = plt.subplots(1, 4, figsize=(14, 2.8), dpi=80)
    for ax, (key, title, data) in zip(axes, panels):
        vals = [r[key] for r in data if key in r and r[key] == r[key]]
        ax.hist(vals, bins=max(5, min(30, len(vals))), color="#4c72b0")
        ax.set_title(title, fontsize=9)
        ax.tick_params(labelsize=8)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


# ============================================================================ 3D views
def _decimate(vertices: np.ndarray, faces: np.ndarray, value: np.ndarray, max_faces: int):
    """Quadric decimation to <= max_faces (fast-simplification; bench/audit.py compares it with
    pymeshlab on the audit's meshes); per-face ``value`` (f,) follows by the nearest original
    face centroid. Returns (vertices, faces, value)."""
    if len(faces) <= max_faces:
        return vertices, faces, value
    import fast_simplification
    from scipy.spatial import cKDTree

    v2, f2 = fast_simplification.simplify(np.asarray(vertices, np.float32), np.asarray(faces, np.int32),
                                          target_count=int(max_faces))
    v2 = np.asarray(v2, np.float64)
    _, near = cKDTree(vertices[faces].mean(axis=1)).query(v2[f2].mean(axis=1))
    return v2, f2, np.asarray(value)[near]


def _mesh_trace(vertices, faces, sel, colour, name, opacity=1.0, scene="scene", legend=True):
    """One plotly Mesh3d of the faces ``sel`` (bool (f,)), vertices compacted, float32."""
    import plotly.graph_objects as go

    f = np.asarray(faces)[sel]
    used, inv = np.unique(f, return_inverse=True)
    f = inv.reshape(-1, 3).astype(np.int32)
    v = np.asarray(vertices, np.float32)[used]
    return go.Mesh3d(x=v[:, 0], y=v[:, 1], z=v[:, 2], i=f[:, 0], j=f[:, 1], k=f[:, 2], color=colour,
                     opacity=opacity, name=name, showlegend=legend, flatshading=True, scene=scene,
                     hoverinfo="name", lighting={"ambient": 0.55, "diffuse": 0.6, "specular": 0.05})


def view_figure(view: View):
    """Plotly figure: clean source + fused faces + translucent wrap + bridges | target + exposed."""
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    two = view.target_vertices is not None
    fig = make_subplots(rows=1, cols=2 if two else 1,
                        specs=[[{"type": "scene"}] * (2 if two else 1)], horizontal_spacing=0.01,
                        subplot_titles=[f"source {view.source_id}", f"target of {view.target_id}"][: 2 if two else 1])
    v, f, far = _decimate(view.vertices, view.faces, view.clean_far, MAX_VIEW_FACES)
    fused = far >= 0.5
    fig.add_trace(_mesh_trace(v, f, ~fused, COLOURS["clean"][0], "clean source"), 1, 1)
    if fused.any():
        fig.add_trace(_mesh_trace(v, f, fused, COLOURS["fused"][0], "fused"), 1, 1)
    wv, wf, wfar = _decimate(view.wrap_vertices, view.wrap_faces, view.wrap_far, MAX_VIEW_FACES)
    bridge = wfar >= 0.5
    fig.add_trace(_mesh_trace(wv, wf, ~bridge, COLOURS["wrap"][0], "wrap", opacity=0.18), 1, 1)
    if bridge.any():
        fig.add_trace(_mesh_trace(wv, wf, bridge, COLOURS["bridge"][0], "bridge / web", opacity=0.55), 1, 1)
    if two:
        tv, tf, tex = _decimate(view.target_vertices, view.faces, view.exposed, MAX_VIEW_FACES)
        exp = tex >= 0.5
        fig.add_trace(_mesh_trace(tv, tf, ~exp, COLOURS["target"][0], "clean target", scene="scene2"), 1, 2)
        if exp.any():
            fig.add_trace(_mesh_trace(tv, tf, exp, COLOURS["exposed"][0], "newly exposed", scene="scene2"), 1, 2)
    cam = {"up": {"x": 0, "y": 1, "z": 0}, "eye": {"x": 0.4, "y": 0.2, "z": 2.3}}
    axis = {"visible": False}
    for name in ("scene", "scene2")[: 2 if two else 1]:
        fig.layout[name].update(aspectmode="data", camera=cam, xaxis=axis, yaxis=axis, zaxis=axis)
    fig.update_layout(height=520, margin={"l": 0, "r": 0, "t": 30, "b": 0}, paper_bgcolor="white",
                      legend={"orientation": "h", "y": -0.02})
    return fig


# ============================================================================ HTML
_CSS = """
body{font-family:system-ui,sans-serif;margin:16px;color:#222}h1{font-size:20px;margin:4px 0}
h2{font-size:16px;margin:18px 0 6px}.sum{display:flex;flex-wrap:wrap;gap:6px 18px;font-size:13px}
.sum div b{font-size:15px}.legend span{display:inline-block;width:14px;height:14px;margin:0 4px -2px 10px;
border:1px solid #555}.legend{font-size:12px}.view{height:520px;margin-bottom:8px;border:1px solid #ddd}
.vm{font-size:12px;margin:2px 0 4px}table{border-collapse:collapse;font-size:12px}
th,td{border:1px solid #ccc;padding:2px 5px;text-align:right}th{cursor:pointer;background:#f0f0f0}
td.l{text-align:left;max-width:320px}.note{color:#a33;font-size:12px}
"""

_SORT_JS = """
document.querySelectorAll('table.sortable th').forEach(function(th, col){
  th.addEventListener('click', function(){
    var body = th.closest('table').tBodies[0], rows = Array.prototype.slice.call(body.rows);
    var asc = th.getAttribute('data-dir') !== 'asc'; th.setAttribute('data-dir', asc ? 'asc' : 'desc');
    rows.sort(function(a, b){
      var x = a.cells[col].getAttribute('data-v'), y = b.cells[col].getAttribute('data-v');
      var nx = parseFloat(x), ny = parseFloat(y), r;
      r = (isNaN(nx) || isNaN(ny)) ? String(x).localeCompare(String(y)) : nx - ny;
      return asc ? r : -r;
    });
    rows.forEach(function(r){ body.appendChild(r); });
  });
});
"""

TABLE_COLUMNS = [  # key, header
    ("pair_id", "pair"), ("self_contact_score", "score"), ("fused_area_cm2", "fused cm²"),
    ("fused_all_area_cm2", "fused all cm²"),
    ("bridged_area_cm2", "bridged cm²"), ("n_fused_pairs", "fused pairs"), ("fused_pairs", "fused bone pairs"),
    ("exposed_area_cm2", "exposed cm²"), ("exposed_all_area_cm2", "exposed all cm²"),
    ("n_completion_far", "far completion"),
    ("hausdorff_wrap_to_clean_cm", "H wrap→clean cm"), ("hausdorff_clean_to_wrap_cm", "H clean→wrap cm"),
    ("wrap_watertight", "watertight"), ("wrap_genus", "genus"), ("wrap_components", "comps"),
    ("volume_ratio", "vol wrap/clean"), ("wrap_faces", "wrap faces"), ("wrap_seconds", "wrap s"),
    ("audit_source_seconds", "audit s"),
]


def _fmt(value) -> str:
    if isinstance(value, bool):
        return "yes" if value else "NO"
    if isinstance(value, float):
        return "nan" if value != value else (f"{value:.3f}" if abs(value) < 10 else f"{value:.0f}")
    return html.escape(str(value))


def _summary(rows: list[dict], notes: list[str]) -> list[tuple[str, str]]:
    src = list({r["source_id"]: r for r in rows}.values())
    if not src:
        return [("pairs", "0")]
    col = lambda key, data=src: np.array([r[key] for r in data if key in r], np.float64)  # noqa: E731
    counts: dict[str, int] = {}
    for r in src:
        for item in filter(None, r["fused_pairs"].split("; ")):
            name = item.rsplit(": ", 1)[0]
            counts[name] = counts.get(name, 0) + 1
    top = ", ".join(f"{k} ({n})" for k, n in sorted(counts.items(), key=lambda t: (-t[1], t[0]))[:5])
    out = [("sources", str(len(src))), ("pairs", str(len(rows))),
           ("tau", f"{col('tau_cm').min():.2f}–{col('tau_cm').max():.2f} cm"),
           ("fused area median / max", f"{np.median(col('fused_area_cm2')):.0f} / {col('fused_area_cm2').max():.0f} cm²"),
           ("fused area, all surface (hidden included), median / max",
            f"{np.median(col('fused_all_area_cm2')):.0f} / {col('fused_all_area_cm2').max():.0f} cm²"),
           ("bridged area median / max", f"{np.median(col('bridged_area_cm2')):.0f} / {col('bridged_area_cm2').max():.0f} cm²"),
           ("sources with fused bone pairs", f"{int((col('n_fused_pairs') > 0).sum())}"),
           ("wraps not watertight / not manifold",
            f"{sum(not r['wrap_watertight'] for r in src)} / {sum(not r['wrap_manifold'] for r in src)}"),
           ("max Hausdorff wrap→clean / clean→wrap",
            f"{col('hausdorff_wrap_to_clean_cm').max():.1f} / {col('hausdorff_clean_to_wrap_cm').max():.1f} cm"),
           ("audit s / wrap s per source (mean)",
            f"{col('audit_source_seconds').mean():.2f} / {col('wrap_seconds').mean():.2f}")]
    if "exposed_area_cm2" in rows[0]:
        out.append(("exposed target area median / max",
                    f"{np.median(col('exposed_area_cm2', rows)):.0f} / {col('exposed_area_cm2', rows).max():.0f} cm²"))
    if top:
        out.append(("most frequent fused pairs", html.escape(top)))
    return out


def render_html(rows: list[dict], views: list[View], notes: list[str], title: str,
                thumbs: dict[str, str]) -> str:
    """The self-contained report (see the module docstring). thumbs : key -> PNG data URI
    (source id for the source, 't:' + pair id for the target)."""
    parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
             f"<style>{_CSS}</style></head><body><h1>{html.escape(title)}</h1>"]
    parts.append("<div class='sum'>" + "".join(f"<div>{k}: <b>{v}</b></div>" for k, v in _summary(rows, notes))
                 + "</div>")
    parts.append("<p class='legend'>Colours:" + "".join(
        f"<span style='background:{c}'></span>{html.escape(t)}" for c, t in COLOURS.values())
        + ". Areas in cm², distances in cm (converted with the character's unit); tau = 5 × wrap offset; "
        "fused and exposed count outer surface only (surface inside another part is hidden), "
        "the 'all' columns include it."
        "</p>")
    for n in notes:
        parts.append(f"<p class='note'>{html.escape(n)}</p>")
    parts.append(f"<h2>Worst {len(views)} sources by self-contact score (drag to rotate)</h2>")
    for i, v in enumerate(views):
        mt = v.metrics
        parts.append(f"<p class='vm'><b>#{i + 1} {html.escape(v.source_id)}</b>: score "
                     f"{mt['self_contact_score']:.3f}, fused {mt['fused_area_cm2']:.0f} cm², bridged "
                     f"{mt['bridged_area_cm2']:.0f} cm²; "
                     f"{html.escape('; '.join(mt['fused_pairs'].split('; ')[:6]) or 'no fused bone pairs')}</p>")
        div = view_figure(v).to_html(full_html=False, include_plotlyjs=(i == 0), div_id=f"view-{i}",
                                     config={"displaylogo": False})
        parts.append(f"<div class='view'>{div}</div>")
    if rows:
        parts.append(f"<h2>Histograms</h2><img alt='histograms' src='{_histograms(rows)}'>")
    # thumbnails: one per source (and the target of each pair), set from one JS table at load
    parts.append("<h2>All pairs (click a header to sort)</h2><table class='sortable'><thead><tr>"
                 "<th>source</th><th>target</th>"
                 + "".join(f"<th>{h}</th>" for _, h in TABLE_COLUMNS) + "</tr></thead><tbody>")
    for r in rows:
        cells = [f"<td data-v='{html.escape(r['source_id'])}'><img data-thumb='{html.escape(r['source_id'])}' alt=''></td>",
                 f"<td data-v='{html.escape(r['pair_id'])}'><img data-thumb='t:{html.escape(r['pair_id'])}' alt=''></td>"]
        for key, _ in TABLE_COLUMNS:
            val = r.get(key, "")
            if key == "fused_pairs":  # the three largest shown, all in the tooltip
                short = "; ".join(str(val).split("; ")[:3]) + (" …" if str(val).count("; ") >= 3 else "")
                cells.append(f"<td class='l' title='{html.escape(str(val))}' data-v='{html.escape(str(val))}'>"
                             f"{html.escape(short)}</td>")
                continue
            cls = " class='l'" if isinstance(val, str) else ""
            cells.append(f"<td{cls} data-v='{html.escape(str(val))}'>{_fmt(val)}</td>")
        parts.append("<tr>" + "".join(cells) + "</tr>")
    parts.append("</tbody></table>")
    parts.append("<script>var THUMBS = " + json.dumps(thumbs) + ";\n"
                 "document.querySelectorAll('img[data-thumb]').forEach(function(im){"
                 "var s = THUMBS[im.getAttribute('data-thumb')]; if (s) { im.src = s; }});\n"
                 + _SORT_JS + "</script></body></html>")
    return "".join(parts)


def write_report(out: Path, rows: list[dict], views: list[View], notes: list[str], title: str,
                 thumbs: dict[str, str]) -> Path:
    """Write ``out/audit.parquet`` and ``out/report.html``; returns the HTML path."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    out.mkdir(parents=True, exist_ok=True)
    if rows:
        pq.write_table(pa.Table.from_pylist(rows), out / "audit.parquet")
    else:
        pq.write_table(pa.table({"pair_id": pa.array([], pa.string())}), out / "audit.parquet")
    text = render_html(rows, views, notes, title, thumbs)
    path = out / "report.html"
    atomic_write_bytes(path, text.encode("utf-8"))
    return path


# ============================================================================ commands
def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def load_build(shard_dir: Path):
    """(plan, build dict) of a shard folder from its ``build.json``; errors name what is wrong."""
    from ..manifest import load_manifest
    from ..plan import make_plan

    bj = shard_dir / BUILD_JSON
    if not bj.is_file():
        raise ConfigError(f"{bj} is missing: `datagen build` writes it (it names the manifest the "
                          f"shards were built from); audit a manifest directly instead")
    try:
        build = json.loads(bj.read_text())
        manifest_path = build["manifest"]
    except (ValueError, KeyError, TypeError) as e:
        raise ConfigError(f"{bj}: expected a JSON object with 'manifest' and 'manifest_hash' ({e})") from None
    plan = make_plan(load_manifest(manifest_path))
    if build.get("manifest_hash") not in (None, plan.manifest_hash):
        raise ConfigError(f"{bj}: manifest_hash {build['manifest_hash']} differs from {manifest_path} "
                          f"now ({plan.manifest_hash}): the manifest or its inputs changed since the build")
    return plan, build


def cmd_audit(args) -> int:
    """``datagen audit SHARD_DIR|MANIFEST --out DIR``."""
    from ..manifest import load_manifest
    from ..plan import make_plan

    src = Path(args.source)
    t0 = time.perf_counter()
    if src.is_dir():
        plan, _ = load_build(src)
        shard_dir = src
    elif src.suffix.lower() == ".toml":
        plan, shard_dir = make_plan(load_manifest(src)), None
    else:
        raise ConfigError(f"audit: {src} is neither a shard folder nor a manifest (.toml)")
    rows, views, notes, thumbs = audit_plan(plan, shard_dir, log=_log)
    title = f"alpha-wrap defect audit: {plan.manifest.dataset['name']} ({src})"
    path = write_report(Path(args.out), rows, views, notes, title, thumbs)
    for n in notes:
        _log("audit: " + n)
    print(f"audit: {len(rows)} pairs from {len({r['source_id'] for r in rows})} sources in "
          f"{time.perf_counter() - t0:.1f} s -> {Path(args.out) / 'audit.parquet'}, {path}")
    return 0


def rank_pairs(rows: list[dict], count: int) -> list[dict]:
    """The ``count`` rows of highest ``self_contact_score``, ties by ``pair_id`` (ascending)."""
    return sorted(rows, key=lambda r: (-r["self_contact_score"], r["pair_id"]))[:count]


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if v != v else ("inf" if v == math.inf else "-inf" if v == -math.inf else repr(v))
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a valid TOML basic string
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {type(v).__name__} {v!r} as TOML")


def _toml_key(k: str) -> str:
    return k if k.replace("_", "").replace("-", "").isalnum() and k.isascii() else json.dumps(k)


def _rebase_globs(globs: list[str], base: Path, new_base: Path) -> list[str]:
    """Manifest globs (relative to ``base``) rewritten relative to ``new_base``."""
    out = []
    for g in globs:
        full = g if os.path.isabs(g) else os.path.normpath(os.path.join(str(base), g))
        out.append(Path(os.path.relpath(full, str(new_base))).as_posix())
    return out


def stress_manifest_text(manifest, chosen: list[dict], out_path: Path, count: int) -> str:
    """A resolved manifest of the chosen pairs.

    The input manifest's sections, unchanged except ``[dataset] name`` (+ ``_stress``), the
    globs (rebased on the output's folder) and ``[eval] splits`` (the chosen pairs' splits: a
    stress set is scored, so its shards carry ground truth), plus ``[pairs] explicit``: one inline table per
    pair, in rank order, ``{ pair_id, split, character, source = { motion, frame }, target =
    { motion, frame }, target_index }``: exactly a ``manifest.PairSpec``. The split is the
    pair's own, so the seeds derived from (split, source) give the same bytes as that split.
    A loader supporting it builds exactly these pairs (grouped into sources by (split,
    character, source) in order) instead of enumerating; scores are in comments.
    """
    base, new_base = manifest.base, out_path.resolve().parent
    secs = {"dataset": dict(manifest.dataset, name=manifest.dataset["name"] + "_stress"),
            "characters": dict(manifest.characters), "motions": dict(manifest.motions),
            "pairs": dict(manifest.pairs), "geometry": dict(manifest.geometry), "shards": dict(manifest.shards),
            "eval": dict(manifest.eval, splits=sorted({r["split"] for r in chosen}))}
    for key in ("characters", "motions"):
        secs[key]["globs"] = _rebase_globs(secs[key]["globs"], base, new_base)
    if secs["characters"]["procedural"] is None:
        del secs["characters"]["procedural"]
    lines = [f"# Stress test: the {len(chosen)} of the requested {count} pairs with the highest self-contact",
             f"# score (datagen/audit/metrics.py: fused_frac + bridged_frac + {M.PAIR_WEIGHT} x fused bone pairs),",
             "# ties by pair id. Written by `datagen select-stress` from",
             f"# {manifest.path} (sha256 {manifest.text_sha256}).",
             "# rank  score   fused cm^2  pairs  pair_id"]
    for i, r in enumerate(chosen):
        lines.append(f"# {i + 1:4d}  {r['self_contact_score']:.4f}  {r['fused_area_cm2']:9.0f}  "
                     f"{r['n_fused_pairs']:5d}  {r['pair_id']}")
    for name in ("dataset", "characters", "motions"):
        lines += ["", f"[{name}]"] + [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in secs[name].items()]
    for split, rule in manifest.splits.items():
        lines += ["", f"[splits.{_toml_key(split)}]"] + [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in rule.items()]
    lines += ["", "[pairs]"] + [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in secs["pairs"].items()
                                if k != "explicit" and v is not None]
    lines.append("explicit = [")
    for r in chosen:
        entry = {"pair_id": r["pair_id"], "split": r["split"], "character": r["character"],
                 "source": {"motion": r["source_motion"], "frame": r["source_frame"]},
                 "target": {"motion": r["target_motion"], "frame": r["target_frame"]},
                 "target_index": int(r["target_index"])}
        lines.append("  " + _toml_value(entry) + ",")
    lines.append("]")
    for name in ("geometry", "shards", "eval"):
        lines += ["", f"[{name}]"] + [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in secs[name].items()]
    return "\n".join(lines) + "\n"


def cmd_select_stress(args) -> int:
    """``datagen select-stress MANIFEST --count K -o OUT.toml``."""
    from ..manifest import load_manifest
    from ..plan import make_plan

    if args.count < 1:
        raise ConfigError(f"--count must be >= 1, got {args.count}")
    plan = make_plan(load_manifest(args.manifest))
    splits = {"test"} if "test" in plan.manifest.splits else None
    rows, _, notes, _ = audit_plan(plan, None, n_worst=0, log=_log, splits=splits, target_side=False,
                                   thumbnails=False)
    index = {p.pair_id: p.target_index for p in plan.pairs()}
    for r in rows:
        r["target_index"] = index[r["pair_id"]]
    chosen = rank_pairs(rows, args.count)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out, stress_manifest_text(plan.manifest, chosen, out, args.count).encode())
    for n in notes:
        _log("select-stress: " + n)
    print(f"select-stress: {len(chosen)} of {len(rows)} {'test' if splits else 'all'} pairs -> {out}")
    return 0
