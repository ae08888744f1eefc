"""``datagen show SHARD_DIR --pair PAIR_ID -o pair.html``: one pair on one offline page.

Two 3D views (plotly, embedded like the audit report, nothing fetched), in the pair's normalized
frame. Source pose: the source points coloured by ``source_bone``, the FPS anchors and the bone
cylinders (``source_bones``, ``bone_radius``). Target pose: the target points, the target
anchors (the anchors carried by the skinning) and the completion anchors. Every layer is a
legend entry: click one to hide or show it.
"""

from __future__ import annotations

import html
from pathlib import Path

import numpy as np

from .errors import ConfigError

#: categorical colours for the bones (Tableau 20, cycled)
BONE_COLOURS = ["#1f77b4", "#aec7e8", "#ff7f0e", "#ffbb78", "#2ca02c", "#98df8a", "#d62728", "#ff9896",
                "#9467bd", "#c5b0d5", "#8c564b", "#c49c94", "#e377c2", "#f7b6d2", "#7f7f7f", "#c7c7c7",
                "#bcbd22", "#dbdb8d", "#17becf", "#9edae5"]
LAYERS = ("source points", "anchors", "bone cylinders", "target points", "target anchors", "completion anchors")
CYLINDER_SIDES = 12


def read_pair(shard_dir: str | Path, pair_id: str) -> dict:
    """The arrays of pair ``pair_id`` (``shards.schema.row_to_arrays``) from a shard folder: only
    the ``pair_id`` column of each shard is read until the pair is found."""
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    from .reader import discover_shards
    from .shards.schema import row_to_arrays

    for path, _ in discover_shards(shard_dir):
        pf = pq.ParquetFile(path)
        for g in range(pf.metadata.num_row_groups):
            ids = pf.read_row_group(g, columns=["pair_id"]).column("pair_id").combine_chunks().flatten()
            hit = pc.index(ids, pair_id).as_py()
            if hit >= 0:  # the hit-th pair of the row group's sources
                return row_to_arrays(pf.read_row_group(g), hit)
    raise ConfigError(f"pair {pair_id!r} is not in {shard_dir} (its pair ids are in each shard's pair_id column)")


def cylinder_mesh(bones: np.ndarray, radius: np.ndarray, sides: int = CYLINDER_SIDES
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Open cylinders around bones, one triangle strip each.

    bones : (k, 6) float (head xyz, tail xyz); radius : (k,) float. Bones of zero length or
    radius are left out. Returns vertices (m * 2 * sides, 3) float32, faces (m * 2 * sides, 3)
    int32 and the bone of each vertex (m * 2 * sides,) int32.
    """
    b = np.asarray(bones, np.float64).reshape(-1, 6)
    r = np.asarray(radius, np.float64)
    axis = b[:, 3:] - b[:, :3]  # (k, 3)
    length = np.linalg.norm(axis, axis=1)
    keep = np.flatnonzero((length > 1e-9) & (r > 0))
    if len(keep) == 0:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32), np.zeros(0, np.int32)
    d = axis[keep] / length[keep, None]  # (m, 3) unit axes
    helper = np.where(np.abs(d[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])  # (m, 3) not parallel to d
    u = np.cross(d, helper)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    w = np.cross(d, u)  # (m, 3)
    t = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    ring = np.cos(t)[None, :, None] * u[:, None] + np.sin(t)[None, :, None] * w[:, None]  # (m, s, 3)
    ring *= r[keep, None, None]
    verts = np.concatenate([b[keep, None, :3] + ring, b[keep, None, 3:] + ring], axis=1)  # (m, 2s, 3)
    i = np.arange(sides)
    j = (i + 1) % sides
    quad = np.stack([np.stack([i, j, sides + i], 1), np.stack([j, sides + j, sides + i], 1)], 1).reshape(-1, 3)
    faces = quad[None] + (2 * sides * np.arange(len(keep)))[:, None, None]  # (m, 2s, 3)
    bone = np.repeat(keep, 2 * sides)
    return verts.reshape(-1, 3).astype(np.float32), faces.reshape(-1, 3).astype(np.int32), bone.astype(np.int32)


def pair_figure(p: dict):
    """The plotly figure of one pair (``read_pair``'s dict): source view | target view."""
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    fig = make_subplots(rows=1, cols=2, specs=[[{"type": "scene"}] * 2], horizontal_spacing=0.01,
                        subplot_titles=[f"source {p['source_motion']}:{p['source_frame']}",
                                        f"target {p['target_motion']}:{p['target_frame']}"])
    names = list(p["bone_names"])
    palette = np.array(BONE_COLOURS)

    def points(xyz, name, scene, size, colour, text=None):
        xyz = np.asarray(xyz, np.float32)
        return go.Scatter3d(x=xyz[:, 0], y=xyz[:, 1], z=xyz[:, 2], mode="markers", name=name, scene=scene,
                            marker={"size": size, "color": colour}, text=text,
                            hoverinfo="text+name" if text is not None else "name")

    src, bone = p["source_points"], np.asarray(p["source_bone"])
    fig.add_trace(points(src[:, :3], LAYERS[0], "scene", 1.6, palette[bone % len(palette)].tolist(),
                         [names[j] for j in bone]), 1, 1)
    fig.add_trace(points(src[p["anchor_idx"], :3], LAYERS[1], "scene", 2.6, "#111111"), 1, 1)
    cv, cf, cb = cylinder_mesh(p["source_bones"], p["bone_radius"])
    fig.add_trace(go.Mesh3d(x=cv[:, 0], y=cv[:, 1], z=cv[:, 2], i=cf[:, 0], j=cf[:, 1], k=cf[:, 2],
                            vertexcolor=palette[cb % len(palette)].tolist(), opacity=0.35, name=LAYERS[2],
                            showlegend=True, scene="scene", hoverinfo="name", flatshading=True), 1, 1)
    fig.add_trace(points(p["target_points"][:, :3], LAYERS[3], "scene2", 1.6, "#9aa7b8"), 1, 2)
    fig.add_trace(points(p["target_anchors"], LAYERS[4], "scene2", 2.6, "#d62728"), 1, 2)
    fig.add_trace(points(p["completion_anchors"], LAYERS[5], "scene2", 4.5, "#ff00ff"), 1, 2)
    cam = {"up": {"x": 0, "y": 1, "z": 0}, "eye": {"x": 0.25, "y": 0.15, "z": 1.45}}
    box = {"visible": False, "range": [-1, 1]}
    for scene in ("scene", "scene2"):
        fig.layout[scene].update(aspectmode="cube", camera=cam, xaxis=box, yaxis=box, zaxis=box)
    fig.update_layout(height=640, margin={"l": 0, "r": 0, "t": 30, "b": 0}, paper_bgcolor="white",
                      legend={"orientation": "h", "y": -0.02, "itemsizing": "constant"})
    return fig


def render_pair_html(p: dict) -> str:
    """The self-contained page of one pair (plotly embedded)."""
    title = f"pair {p['pair_id']}"
    meta = (f"character <b>{html.escape(p['character'])}</b>, split {html.escape(p['split'])}, "
            f"skinning {html.escape(p['skinning'])}, {len(p['source_points'])} points, "
            f"{len(p['anchor_idx'])} anchors, {len(p['completion_anchors'])} completion anchors, "
            f"{len(p['bone_names'])} bones, wrap faces {p['wrap_faces']}. Click a legend entry to hide or show it.")
    div = pair_figure(p).to_html(full_html=False, include_plotlyjs=True, div_id="pair",
                                 config={"displaylogo": False})
    return (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
            "<style>body{font-family:system-ui,sans-serif;margin:16px;color:#222}h1{font-size:18px}"
            "p{font-size:13px}</style></head>"
            f"<body><h1>{html.escape(title)}</h1><p>{meta}</p>{div}</body></html>")


def cmd_show(args) -> int:
    from .shards.writer import atomic_write_bytes

    out = Path(args.out)
    if out.suffix.lower() not in (".html", ".htm"):
        raise ConfigError(f"-o {args.out}: expected an .html file")
    p = read_pair(args.dir, args.pair)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out, render_pair_html(p).encode("utf-8"))
    print(f"show: {args.pair} -> {out}")
    return 0
