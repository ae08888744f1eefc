"""Pure geometry stages of pair synthesis next to the peers a user would reach for (one core).

Meshes: Xbot.glb from ../shared/realdata (loaded with ``trimesh.load(force="mesh")``, 1.8 cm
tall as trimesh loads it) when present, and a procedural capsule figure made with manifold3d.
Stages: area sampling (vs ``trimesh.sample.sample_surface`` on a fresh mesh object: each pair
samples a new wrap), exact closest points of 32768 near-surface queries (vs
``trimesh.proximity.closest_point``, with its error rate), exact FPS 4096 of 32768 (vs
``fpsample.bucket_fps_kdline_sampling`` h=7, which ignores the start index), FPS continuation
512 over 32768 seeded with 4096, dominant joint of 32768 points (synthetic 67-joint skin).

Usage: ``python bench/pair_stages.py [--quick]`` (``--quick`` skips trimesh's closest point on
the full query set and uses 4096 of its queries instead).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import sys  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import fpsample  # noqa: E402
import manifold3d as m3  # noqa: E402
import trimesh  # noqa: E402

from bench._results import best_of, write_section  # noqa: E402
from datagen.geometry.correspond import MeshQuery, dominant_joint  # noqa: E402
from datagen.geometry.fps import farthest_point_sampling, fps_continue, fps_reference  # noqa: E402
from datagen.geometry.sampling import sample_surface  # noqa: E402

XBOT = Path(__file__).resolve().parents[2] / "shared" / "realdata" / "characters" / "Xbot.glb"
N_POINTS, N_ANCHORS, N_COMPLETION = 32768, 4096, 512
KDLINE_HEIGHT = 7  # fpsample bucket tree height (2**7 leaves), as QuickFPS suggests for ~32k points


def _capsule(a, b, r, segments=48):
    s = m3.Manifold.sphere(r, segments)
    return m3.Manifold.batch_hull([s.translate(tuple(a)), s.translate(tuple(b))])


def capsule_figure() -> tuple[np.ndarray, np.ndarray]:
    """A T-posed figure of capsules (about 1.8 units tall), one closed manifold mesh."""
    parts = [
        _capsule((0, 0.95, 0), (0, 1.45, 0), 0.16),  # torso
        _capsule((0, 1.6, 0), (0, 1.7, 0), 0.11),  # head
        _capsule((0.1, 0.9, 0), (0.12, 0.08, 0), 0.07),  # legs
        _capsule((-0.1, 0.9, 0), (-0.12, 0.08, 0), 0.07),
        _capsule((0.15, 1.42, 0), (0.85, 1.42, 0), 0.05),  # arms
        _capsule((-0.15, 1.42, 0), (-0.85, 1.42, 0), 0.05),
    ]
    mesh = m3.Manifold.batch_boolean(parts, m3.OpType.Add).to_mesh()
    return np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3], np.asarray(mesh.tri_verts, dtype=np.int64)


def greedy_ok(points, idx) -> bool:
    """Each pick attains the maximum float32 squared distance to the picks before it (any tie)."""
    p = np.ascontiguousarray(points, dtype=np.float32)
    d = np.full(len(p), np.inf, dtype=np.float32)
    for i, j in enumerate(idx):
        if i and d[j] != d.max():
            return False
        np.minimum(d, ((p - p[j]) ** 2).sum(axis=1, dtype=np.float32), out=d)
    return True


def bench_mesh(name, v, f, quick):
    rng = np.random.default_rng(0)
    diag = float(np.linalg.norm(v.max(0) - v.min(0)))
    rows = []

    # --- sampling
    t_ours, (pts, _, _, _) = best_of(lambda: sample_surface(v, f, N_POINTS, np.random.default_rng(1)), 7)
    t_tm, _ = best_of(lambda: trimesh.sample.sample_surface(trimesh.Trimesh(v, f, process=False), N_POINTS, seed=1), 7)
    rows.append((name, f"area sampling {N_POINTS}", t_ours, "trimesh.sample.sample_surface", t_tm, "uniform (chi-square test)"))

    # --- closest points: queries 0.2 % of the diagonal off the surface (a wrap's offset scale)
    q = pts + rng.normal(size=pts.shape) * 2e-3 * diag
    t_ours, (cp, fi, bary, dist) = best_of(lambda: MeshQuery(v, f).closest(q), 3)
    n_tm = 4096 if quick else len(q)
    tm_mesh = trimesh.Trimesh(v, f, process=False)
    t_tm, (tm_cp, tm_d, tm_f) = best_of(lambda: trimesh.proximity.closest_point(tm_mesh, q[:n_tm]), 1)
    t_tm *= len(q) / n_tm
    wrong = np.mean(tm_d > dist[:n_tm] + 1e-9 * diag)
    ours_bad = np.mean(dist > np.linalg.norm(q - pts, axis=1) + 1e-12 * diag)  # sample is a candidate
    rows.append((name, f"closest points {len(q)} (tree + query)", t_ours,
                 "trimesh.proximity.closest_point" + (" (x8 of 4096)" if quick else ""), t_tm,
                 f"ours exact ({ours_bad:.1%} worse than a known candidate); trimesh wrong for {wrong:.1%}"))

    # --- FPS
    start = int(rng.integers(len(pts)))
    t_ours, idx = best_of(lambda: farthest_point_sampling(pts, N_ANCHORS, start), 7)
    p32 = np.ascontiguousarray(pts, dtype=np.float32)
    t_fp, fp_idx = best_of(lambda: fpsample.bucket_fps_kdline_sampling(p32, N_ANCHORS, KDLINE_HEIGHT, start_idx=start), 7)
    ref = fps_reference(pts, N_ANCHORS, start, dtype=np.float32)
    same = np.array_equal(idx, ref)
    rows.append((name, f"FPS {N_ANCHORS} of {len(pts)}", t_ours, "fpsample bucket_fps_kdline h=7", t_fp,
                 f"every pick farthest (float32): {greedy_ok(pts, idx)}; same as numpy loop: "
                 f"{same if same else 'no, first split at a float32 tie'}; starts at start_idx: {idx[0] == start}; "
                 f"fpsample starts at start_idx: {fp_idx[0] == start}"))

    # --- continuation over a second cloud seeded with the anchors
    tgt, _, _, _ = sample_surface(v, f, N_POINTS, np.random.default_rng(2))
    t_c, (cidx, cdist) = best_of(lambda: fps_continue(tgt, pts[idx], N_COMPLETION), 5)
    rows.append((name, f"FPS continuation {N_COMPLETION} over {len(tgt)}, {N_ANCHORS} seeds", t_c, "-", float("nan"),
                 f"dist non-increasing: {bool(np.all(np.diff(cdist) <= 0))}"))

    # --- dominant joint (synthetic skin: 67 joints, 4 influences per vertex)
    sj = rng.integers(0, 67, (len(v), 4))
    sw = rng.random((len(v), 4))
    sw /= sw.sum(1, keepdims=True)
    t_d, _ = best_of(lambda: dominant_joint(sj, sw, f, fi, bary, 67), 5)
    rows.append((name, f"dominant joint {len(q)} (67 joints)", t_d, "-", float("nan"), ""))
    return rows


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    quick = "--quick" in argv
    try:
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    except (AttributeError, OSError):
        pass
    meshes = []
    if XBOT.exists():
        xm = trimesh.load(XBOT, force="mesh")
        meshes.append((f"Xbot ({len(xm.faces)} faces)", np.asarray(xm.vertices, dtype=np.float64),
                       np.asarray(xm.faces, dtype=np.int64)))
    cv, cf = capsule_figure()
    meshes.append((f"capsule figure ({len(cf)} faces)", cv, cf))
    lines = ["| mesh | stage | ours (ms) | peer | peer (ms) | ratio ours/peer | exactness |",
             "|---|---|---|---|---|---|---|"]
    for name, v, f in meshes:
        for mesh, stage, t, peer, tp, note in bench_mesh(name, v, f, quick):
            ratio = f"{t / tp:.2f}" if np.isfinite(tp) else "-"
            tps = f"{tp * 1e3:.1f}" if np.isfinite(tp) else "-"
            lines.append(f"| {mesh} | {stage} | {t * 1e3:.1f} | {peer} | {tps} | {ratio} | {note} |")
    body = "\n".join(lines) + ("\n\nOne core (affinity + 1 BLAS thread), best of several runs; "
                               "targets: closest points >= 8x faster than trimesh and exact, "
                               "FPS <= 1.5x fpsample and exact with the start honoured, sampling no slower.")
    write_section("pair stages", body, "python bench/pair_stages.py" + (" --quick" if quick else ""))


if __name__ == "__main__":
    main()
