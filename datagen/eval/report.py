"""``datagen eval``: score predicted meshes against the ground truth in test shards, write
``metrics.parquet``, ``summary.csv`` and a self-contained ``report.html``.

Inputs
------
* ``--gt SHARD_DIR``: shards built with ground truth (manifest ``[eval]``, ``truth.py``); the
  pairs of ``--split`` (default ``test``) are scored, in index order.
* ``PRED_DIR``: one mesh per pair, any format trimesh reads, named ``<safe_id>.<ext>`` with
  ``safe_id(pair_id)`` (``re.sub(r"[^A-Za-z0-9._-]", "_", pair_id)``), in the pair's normalized
  frame (``--frame asset``: asset coordinates, mapped with ``inv(to_asset)``). A file is read
  from its bytes with its extension as the format: nothing outside it is opened (a glTF that
  names external buffers fails), and files over ``constants.MAX_ASSET_BYTES`` are refused.
* or ``--baseline clean-target`` (the ground-truth mesh itself: the ceiling) / ``--baseline
  source`` (the clean source-pose mesh: "no posing"): recomputed from the manifest that
  ``SHARD_DIR/build.json`` names, exactly as the build posed them.
* ``--stress MANIFEST``: its pairs (``[pairs] explicit`` as ``datagen select-stress`` writes,
  or whatever the manifest enumerates) are flagged and summarized apart.

Every pair of the split gets one row: ``scored``, ``missing`` (no prediction: listed in
``missing.txt`` and counted, never scored as zero) or ``failed`` (unreadable or degenerate mesh,
several predictions for one pair, ...: the reason is in the row). Metrics: ``metrics.py``;
predicted samples are seeded from the pair id, so a re-run gives the same numbers.

Outputs (``--out DIR``): ``metrics.parquet`` (one row per pair), ``summary.csv`` (per subset:
counts, mean and median of each metric over the scored pairs; also printed), ``missing.txt``,
``report.html`` (summary, metric distributions, the ``N_WORST`` pairs of highest CD with their
ground-truth outer samples over the predicted surface, a sortable table; offline plotly).
Exit status 0 when every pair is scored, 3 otherwise.
"""

from __future__ import annotations

import csv
import html
import io
import re
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import constants
from ..audit.report import _CSS, _SORT_JS, MAX_VIEW_FACES, _decimate, _mesh_trace, load_build
from ..errors import ConfigError
from ..shards.writer import atomic_write_bytes
from . import metrics as M

N_WORST = 10            # pairs shown in 3D
VIEW_POINTS = 6000      # ground-truth samples drawn per view
FAR_OUTSIDE = 1.5       # |coordinate| of a prediction beyond which the run notes a frame mix-up
METRICS = ("cd", "f_score", "precision", "recall", "iou", "sdf_rmse")
SUMMARY_METRICS = ("cd", "f_score", "iou", "sdf_rmse")
LABELS = {"cd": "CD", "f_score": "F-score", "iou": "IoU", "sdf_rmse": "SDF-RMSE"}
GT_COLUMNS = ("pair_id", "split", "character", "source_motion", "source_frame", "target_motion", "target_frame",
              "to_asset", "eval_surface", "eval_volume", "eval_sdf", "eval_inside")
ID_COLUMNS = GT_COLUMNS[:7]
BASELINES = ("clean-target", "source")


def safe_id(pair_id: str) -> str:
    """File stem of a pair's prediction: every character outside ``[A-Za-z0-9._-]`` becomes ``_``."""
    return re.sub(r"[^A-Za-z0-9._-]", "_", pair_id)


class PredictionError(Exception):
    """A prediction that cannot be scored (the message is the reason recorded for the pair)."""


# ============================================================================ inputs
def find_predictions(pred_dir: Path) -> dict[str, list[Path]]:
    """safe id -> prediction files ``<safe_id>.<ext>`` in ``pred_dir`` (hidden files and folders
    skipped; more than one file for an id is the pair's failure)."""
    if not pred_dir.is_dir():
        raise ConfigError(f"{pred_dir}: no such prediction folder")
    out: dict[str, list[Path]] = {}
    for p in sorted(pred_dir.iterdir()):
        if p.name.startswith(".") or "." not in p.name or not p.is_file():
            continue
        out.setdefault(p.name.rsplit(".", 1)[0], []).append(p)
    return out


def load_prediction(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (v, 3) float64, faces (f, 3) int64) of one prediction file; PredictionError
    naming what is wrong (format, size, no faces, non-finite or out-of-range values, no area)."""
    import trimesh

    ext = path.suffix[1:].lower()
    if ext not in trimesh.available_formats():
        raise PredictionError(f"{path.name}: .{ext} is not a mesh format trimesh reads")
    size = path.stat().st_size
    if size > constants.MAX_ASSET_BYTES:
        raise PredictionError(f"{path.name}: {size} bytes, more than the {constants.MAX_ASSET_BYTES} allowed")
    try:
        mesh = trimesh.load(io.BytesIO(path.read_bytes()), file_type=ext, force="mesh", process=False)
    except Exception as e:  # trimesh raises anything from ValueError to struct.error on bad bytes
        raise PredictionError(f"{path.name}: unreadable {ext} ({type(e).__name__}: {e})") from None
    faces = getattr(mesh, "faces", None)
    if faces is None or len(faces) == 0:
        raise PredictionError(f"{path.name}: no triangles (a {type(mesh).__name__}), a mesh is expected")
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if f.ndim != 2 or f.shape[1] != 3 or f.min() < 0 or f.max() >= len(v):
        raise PredictionError(f"{path.name}: face indices outside [0, {len(v)}) or not triangles")
    if not np.isfinite(v).all():
        raise PredictionError(f"{path.name}: {int((~np.isfinite(v)).any(1).sum())} vertices are not finite")
    return v, f


def read_ground_truth(gt_dir: Path, split: str):
    """Yield (shard name, surface mode, rows) per shard of ``split``: rows are dicts of
    ``GT_COLUMNS`` (arrays with their record shapes), read one row group at a time."""
    import pyarrow.parquet as pq

    from ..shards.schema import schema_metadata, stored_columns, table_pairs
    from ..shards.writer import read_index

    try:
        index = read_index(gt_dir)
    except FileNotFoundError:
        raise ConfigError(f"{gt_dir}: no index.json (not a complete shard folder)") from None
    shards = [s for s in index["shards"] if s["split"] == split]
    if not shards:
        raise ConfigError(f"{gt_dir}: no shards in split {split!r} (splits: {sorted(index.get('splits', {}))})")
    for s in shards:
        pf = pq.ParquetFile(gt_dir / s["path"])
        ev = schema_metadata(pf.schema_arrow).get("eval")
        names = set(pf.schema_arrow.names)
        if not ev or "eval_surface" not in names and "eval_volume" not in names:
            raise ConfigError(f"{s['path']} has no ground truth: build it with [eval] splits = [{split!r}] "
                              f"in the manifest (manifests/test_full.toml does)")
        cols = [c for c in GT_COLUMNS if c in names]
        for g in range(pf.metadata.num_row_groups):
            yield s["path"], ev["surface_mode"], table_pairs(pf.read_row_group(g, columns=stored_columns(cols)), cols)


def baseline_meshes(plan, shard_name: str, pair_ids: set[str], kind: str) -> dict:
    """pair id -> (vertices (v, 3) asset coordinates, faces (f, 3)) of a baseline for the pairs
    of one shard: the clean target (``clean-target``) or the clean source pose (``source``),
    posed as the build posed them (same inputs, poses and generators)."""
    from ..inputs import ShardInputs, pair_rng, source_rng

    shard = next((sh for sh in plan.shards if sh.name == shard_name), None)
    if shard is None:
        raise ConfigError(f"shard {shard_name} is not in the plan of {plan.manifest.path}: "
                          "the shards come from another manifest")
    m = plan.manifest
    poser = ShardInputs(shard.sources, plan.characters, plan.motions, m.pairs, m.motions,
                        m.characters["strict_weights"])
    out = {}
    for spec in shard.sources:
        pairs = [p for p in spec.pairs if p.pair_id in pair_ids]
        if not pairs:
            continue
        c = poser.character(spec.character)
        sk = poser.skinner(spec.character, m.pairs["skinning"])
        if kind == "source":
            pose = poser.pose(spec.character, spec.source, source_rng(m.seed, shard.split, spec.source_id))
            verts = sk.vertices(sk.globals(pose)[0][None])[0]
            out.update({p.pair_id: (verts, c.faces) for p in pairs})
            continue
        for p in pairs:
            pose = poser.pose(spec.character, p.target, pair_rng(m.seed, p.pair_id))
            out[p.pair_id] = (sk.vertices(sk.globals(pose)[0][None])[0], c.faces)
    return out


def stress_ids(path: str) -> set[str]:
    """Pair ids of a stress manifest (its explicit list, else what it enumerates)."""
    from ..manifest import load_manifest
    from ..plan import make_plan

    m = load_manifest(path)
    if m.pairs["explicit"] is not None:
        return {str(e["pair_id"]) for e in m.pairs["explicit"]}
    return {p.pair_id for p in make_plan(m).pairs()}


# ============================================================================ the loop
@dataclass(slots=True, eq=False)
class View:
    """A worst pair's 3D view: decimated predicted mesh and ground-truth samples (normalized frame)."""

    pair_id: str
    row: dict
    vertices: np.ndarray   # (v, 3)
    faces: np.ndarray      # (f, 3)
    gt_points: np.ndarray  # (<= VIEW_POINTS, 3)


def evaluate(gt_dir: Path, split: str = "test", pred_dir: Path | None = None, baseline: str | None = None,
             frame: str = "normalized", tau: float = constants.EVAL_TAU, stress: set[str] | None = None,
             n_samples: int = constants.EVAL_PRED_SAMPLES, n_worst: int = N_WORST, log=None):
    """Score every pair of ``split`` in ``gt_dir``; returns (rows, views, notes).

    Exactly one of ``pred_dir`` and ``baseline`` (``BASELINES``). rows: one dict per pair (the
    ids, ``stress``, ``status``, ``reason``, ``prediction`` and ``METRICS``, None where not
    scored); views: the ``n_worst`` scored pairs of highest CD, worst first; notes: what the
    user should know (unmatched prediction files, stress pairs not in the ground truth).
    """
    from ..geometry.normalize import similarity_inverse
    from ..geometry.transforms import apply
    from ..manifest import derive_rng

    if (pred_dir is None) == (baseline is None):
        raise ConfigError("give PRED_DIR or --baseline (one of them)")
    if baseline is not None and baseline not in BASELINES:
        raise ConfigError(f"--baseline {baseline!r}: expected one of {BASELINES}")
    if frame not in ("normalized", "asset"):
        raise ConfigError(f"--frame {frame!r}: expected 'normalized' or 'asset'")
    if not tau > 0:
        raise ConfigError(f"--tau must be > 0, got {tau}")
    stress = stress or set()
    preds = find_predictions(pred_dir) if pred_dir is not None else {}
    plan = load_build(gt_dir)[0] if baseline is not None else None
    rows: list[dict] = []
    views: list[View] = []
    notes: list[str] = []
    matched: set[str] = set()
    far: list[str] = []  # pairs whose prediction reaches far outside [-1, 1]^3
    for shard_name, mode, gts in read_ground_truth(gt_dir, split):
        meshes = baseline_meshes(plan, shard_name, {g["pair_id"] for g in gts}, baseline) if plan else {}
        for gt in gts:
            pid = gt["pair_id"]
            row = {c: gt[c] for c in ID_COLUMNS}
            row.update(stress=pid in stress, status="scored", reason="", prediction=baseline or "",
                       **dict.fromkeys(METRICS))
            rows.append(row)
            t0 = time.perf_counter()
            try:
                if baseline is not None:
                    verts, faces = meshes[pid]
                    verts = apply(similarity_inverse(gt["to_asset"]), verts)
                else:
                    files = preds.get(safe_id(pid), [])
                    matched.add(safe_id(pid))
                    if not files:
                        row.update(status="missing", reason=f"no {safe_id(pid)}.<ext> in {pred_dir}")
                        continue
                    if len(files) > 1:
                        raise PredictionError(f"{len(files)} predictions: {', '.join(p.name for p in files)}")
                    row["prediction"] = files[0].name
                    verts, faces = load_prediction(files[0])
                    if frame == "asset":
                        verts = apply(similarity_inverse(gt["to_asset"]), verts)
                if np.abs(verts).max() > FAR_OUTSIDE:
                    far.append(pid)
                gt_arrays = {k: gt[k] for k in ("eval_surface", "eval_volume", "eval_sdf", "eval_inside") if k in gt}
                scores = M.score_mesh(verts, faces, gt_arrays, derive_rng(0, "eval", pid), tau, n_samples, mode)
            except Exception as e:  # the pair's failure, with its reason; the rest is scored
                row.update(status="failed", reason=str(e) if isinstance(e, PredictionError) else f"{type(e).__name__}: {e}")
                continue
            row.update({k: (None if v != v else v) for k, v in scores.items()})
            if log:
                log(f"eval [{len(rows)}] {pid}: " + ", ".join(f"{LABELS[k]} {_fmt(row[k])}" for k in SUMMARY_METRICS)
                    + f" ({time.perf_counter() - t0:.2f} s)")
            if n_worst and row["cd"] is not None and (len(views) < n_worst or row["cd"] > views[-1].row["cd"]):
                dv, df, _ = _decimate(verts, faces, np.zeros(len(faces)), MAX_VIEW_FACES)
                surf = gt.get("eval_surface", np.zeros((0, 6)))
                pick = np.linspace(0, len(surf) - 1, min(VIEW_POINTS, len(surf))).astype(np.int64)
                views.append(View(pid, row, np.asarray(dv), np.asarray(df), np.asarray(surf[pick, :3])))
                views.sort(key=lambda v: (-v.row["cd"], v.pair_id))
                del views[n_worst:]
    unmatched = sorted(set(preds) - matched)
    if unmatched:
        notes.append(f"{len(unmatched)} prediction file name(s) match no pair of split {split!r}: "
                     + ", ".join(unmatched[:10]) + (" ..." if len(unmatched) > 10 else ""))
    if far:
        hint = "" if frame == "asset" else " (asset coordinates? then --frame asset)"
        notes.append(f"{len(far)} prediction(s) reach beyond {FAR_OUTSIDE:g} in the normalized frame, where the "
                     f"ground truth lies in [-0.95, 0.95]^3{hint}: " + ", ".join(far[:5]) + (" ..." if len(far) > 5 else ""))
    absent = stress - {r["pair_id"] for r in rows}
    if absent:
        notes.append(f"{len(absent)} stress pair(s) are not in the ground truth's split {split!r}")
    return rows, views, notes


# ============================================================================ outputs
def summarize(rows: list[dict]) -> list[dict]:
    """One dict per subset (``full``, and ``stress`` when any pair is flagged): pair counts per
    status, mean and median of ``SUMMARY_METRICS`` over the scored pairs (None when none)."""
    subsets = [("full", rows)] + ([("stress", [r for r in rows if r["stress"]])] if any(r["stress"] for r in rows) else [])
    out = []
    for name, sub in subsets:
        d = {"subset": name, "pairs": len(sub)}
        for status in ("scored", "missing", "failed"):
            d[status] = sum(r["status"] == status for r in sub)
        for k in SUMMARY_METRICS:
            vals = np.array([r[k] for r in sub if r["status"] == "scored" and r[k] is not None], np.float64)
            d[f"{k}_mean"] = float(vals.mean()) if len(vals) else None
            d[f"{k}_median"] = float(np.median(vals)) if len(vals) else None
        out.append(d)
    return out


def summary_text(summary: list[dict], tau: float) -> str:
    """The summary as an aligned text table (what ``datagen eval`` prints)."""
    heads = ["subset", "pairs", "scored", "missing", "failed"] + [
        f"{LABELS[k]}{'@' + format(tau, 'g') if k == 'f_score' else ''} mean / median" for k in SUMMARY_METRICS]
    lines = []
    for d in summary:
        cells = [d["subset"], *(str(d[k]) for k in ("pairs", "scored", "missing", "failed"))]
        for k in SUMMARY_METRICS:
            mean, med = d[f"{k}_mean"], d[f"{k}_median"]
            cells.append("-" if mean is None else f"{mean:.4f} / {med:.4f}")
        lines.append(cells)
    width = [max(len(h), *(len(c[i]) for c in lines)) for i, h in enumerate(heads)]
    fmt = lambda cells: "  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(cells, width)))  # noqa: E731
    return "\n".join([fmt(heads), *map(fmt, lines)])


def write_outputs(out: Path, rows: list[dict], views: list[View], notes: list[str], title: str,
                  tau: float) -> list[dict]:
    """Write metrics.parquet, summary.csv, missing.txt and report.html into ``out``; returns the summary."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    out.mkdir(parents=True, exist_ok=True)
    types = {"source_frame": pa.int32(), "target_frame": pa.int32(), "stress": pa.bool_(),
             **{k: pa.float64() for k in METRICS}}
    schema = pa.schema([(c, types.get(c, pa.string())) for c in
                        (*ID_COLUMNS, "stress", "status", "reason", "prediction", *METRICS)])
    buf = io.BytesIO()
    pq.write_table(pa.Table.from_pylist(rows, schema=schema), buf)
    atomic_write_bytes(out / "metrics.parquet", buf.getvalue())
    summary = summarize(rows)
    text = io.StringIO()
    w = csv.DictWriter(text, fieldnames=list(summary[0]), lineterminator="\n")
    w.writeheader()
    w.writerows(summary)
    atomic_write_bytes(out / "summary.csv", text.getvalue().encode())
    missing = [r["pair_id"] for r in rows if r["status"] == "missing"]
    atomic_write_bytes(out / "missing.txt", "".join(p + "\n" for p in missing).encode())
    atomic_write_bytes(out / "report.html", render_html(rows, summary, views, notes, title, tau).encode("utf-8"))
    return summary


def _distributions(rows: list[dict]):
    """Plotly figure: a histogram per summary metric over the scored pairs (stress overlaid)."""
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    fig = make_subplots(rows=1, cols=len(SUMMARY_METRICS), subplot_titles=[LABELS[k] for k in SUMMARY_METRICS])
    scored = [r for r in rows if r["status"] == "scored"]
    for j, k in enumerate(SUMMARY_METRICS, 1):
        for name, sub, colour in (("all pairs", scored, "#4c72b0"), ("stress", [r for r in scored if r["stress"]], "#dd8452")):
            vals = [r[k] for r in sub if r[k] is not None]
            if vals:
                fig.add_trace(go.Histogram(x=vals, name=name, marker_color=colour, opacity=0.75, legendgroup=name,
                                           showlegend=j == 1), 1, j)
    fig.update_layout(barmode="overlay", height=300, margin={"l": 30, "r": 10, "t": 30, "b": 30})
    return fig


def view_figure(view: View):
    """Plotly figure: the predicted surface (translucent) with the ground-truth samples over it."""
    import plotly.graph_objects as go

    fig = go.Figure([_mesh_trace(view.vertices, view.faces, np.ones(len(view.faces), bool), "#b8b8b8",
                                 "prediction", opacity=0.45)])
    g = view.gt_points
    fig.add_trace(go.Scatter3d(x=g[:, 0], y=g[:, 1], z=g[:, 2], mode="markers", name="ground truth (outer samples)",
                               marker={"size": 1.5, "color": "#d62728"}, hoverinfo="skip"))
    axis = {"visible": False}
    fig.update_layout(height=480, margin={"l": 0, "r": 0, "t": 0, "b": 0}, legend={"orientation": "h", "y": -0.02},
                      scene={"aspectmode": "data", "xaxis": axis, "yaxis": axis, "zaxis": axis,
                             "camera": {"up": {"x": 0, "y": 1, "z": 0}, "eye": {"x": 0.4, "y": 0.2, "z": 2.3}}})
    return fig


def _fmt(v) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else ""
    return f"{v:.4f}" if isinstance(v, float) else html.escape(str(v))


def render_html(rows: list[dict], summary: list[dict], views: list[View], notes: list[str], title: str,
                tau: float) -> str:
    """The self-contained report (see the module docstring)."""
    parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
             f"<style>{_CSS}</style></head><body><h1>{html.escape(title)}</h1>"]
    parts.append(f"<pre>{html.escape(summary_text(summary, tau))}</pre>")
    for n in notes:
        parts.append(f"<p class='note'>{html.escape(n)}</p>")
    for status in ("missing", "failed"):
        bad = [r for r in rows if r["status"] == status]
        if bad:
            items = "".join(f"<li>{html.escape(r['pair_id'])}: {html.escape(r['reason'])}</li>" for r in bad[:200])
            more = f"<li>... and {len(bad) - 200} more</li>" if len(bad) > 200 else ""
            parts.append(f"<h2>{len(bad)} {status} pairs</h2><ul class='note'>{items}{more}</ul>")
    parts.append("<h2>Distributions (scored pairs)</h2>")
    parts.append(_distributions(rows).to_html(full_html=False, include_plotlyjs=True, div_id="dist",
                                              config={"displaylogo": False}))
    parts.append(f"<h2>Worst {len(views)} pairs by CD (drag to rotate): prediction in grey, ground-truth "
                 f"outer samples in red</h2>")
    for i, v in enumerate(views):
        r = v.row
        parts.append(f"<p class='vm'><b>#{i + 1} {html.escape(v.pair_id)}</b>: CD {r['cd']:.4f}, F {_fmt(r['f_score'])}, "
                     f"IoU {_fmt(r['iou'])}, SDF-RMSE {_fmt(r['sdf_rmse'])}</p>")
        div = view_figure(v).to_html(full_html=False, include_plotlyjs=False, div_id=f"view-{i}",
                                     config={"displaylogo": False})
        parts.append(f"<div class='view'>{div}</div>")
    cols = ["pair_id", "character", "stress", "status", *SUMMARY_METRICS, "reason"]
    parts.append("<h2>All pairs (click a header to sort)</h2><table class='sortable'><thead><tr>"
                 + "".join(f"<th>{html.escape(LABELS.get(c, c))}</th>" for c in cols) + "</tr></thead><tbody>")
    for r in rows:
        cells = []
        for c in cols:
            v = r[c]
            cls = " class='l'" if isinstance(v, str) else ""
            cells.append(f"<td{cls} data-v='{html.escape('' if v is None else str(v))}'>{_fmt(v)}</td>")
        parts.append("<tr>" + "".join(cells) + "</tr>")
    parts.append(f"</tbody></table><script>{_SORT_JS}</script></body></html>")
    return "".join(parts)


# ============================================================================ command
def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def cmd_eval(args) -> int:
    """``datagen eval PRED_DIR --gt SHARD_DIR --out DIR [--split] [--tau] [--frame] [--stress] [--baseline]``."""
    if args.baseline and args.frame != "normalized":
        raise ConfigError("--frame applies to PRED_DIR, not to a --baseline")
    t0 = time.perf_counter()
    stress = stress_ids(args.stress) if args.stress else None
    gt_dir = Path(args.gt)
    rows, views, notes = evaluate(gt_dir, args.split, Path(args.pred_dir) if args.pred_dir else None,
                                  args.baseline, args.frame, args.tau, stress, log=None if args.quiet else _log)
    what = f"baseline {args.baseline}" if args.baseline else str(args.pred_dir)
    title = f"datagen eval: {what} against {gt_dir} ({args.split})"
    summary = write_outputs(Path(args.out), rows, views, notes, title, args.tau)
    for n in notes:
        _log("eval: " + n)
    missing = [r["pair_id"] for r in rows if r["status"] == "missing"]
    for r in rows:
        if r["status"] == "failed":
            _log(f"eval: failed {r['pair_id']}: {r['reason']}")
    if missing:
        _log(f"eval: {len(missing)} pairs have no prediction (listed in {Path(args.out) / 'missing.txt'}): "
             + ", ".join(missing[:5]) + (" ..." if len(missing) > 5 else ""))
    print(summary_text(summary, args.tau))
    print(f"eval: {len(rows)} pairs in {time.perf_counter() - t0:.1f} s -> {Path(args.out) / 'metrics.parquet'}, "
          f"summary.csv, report.html")
    return 0 if all(r["status"] == "scored" for r in rows) else 3
