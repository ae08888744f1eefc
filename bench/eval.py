"""Evaluation ground truth and scoring on one core (issue 17), against trimesh doing the same work.

Inputs: Xbot.glb (../shared/realdata, 49112 faces, overlapping closed parts) posed from
``mixamo_test_freebvh.bvh`` (source frame 10, targets 25/40/55/68), each target in its pair's
normalized frame (``geometry/normalize.py``: the source's hips frame, source and target in
[-0.95, 0.95]^3). Without the real data: the procedural character with seeded limb rotations.

- **Ground truth per pair** (``truth.ground_truth``, the paper's sizes: 50k outer-surface samples,
  50k uniform points with signed distance; everything included: sampling, the winding numbers,
  the distances, the float32 arrays). Target <= 1.5 s.
- **Scoring per pair** (``metrics.score_mesh``: 50k predicted outer samples, CD / F-score, IoU,
  SDF-RMSE) of two predictions: the target's alpha wrap at ``PRED_ALPHA`` (one closed fused
  surface, as a mesh decoded from a field is) and the source-pose mesh (the "no posing"
  baseline, with all its inner parts: its hidden 30 % costs a second round of samples).
  Target <= 1.0 s.
- **Peer**: the same work with trimesh: ``trimesh.sample.sample_surface``, the outer test and the
  inside flags with ``mesh.contains`` (ray parity, rtree), distances with
  ``trimesh.proximity.closest_point``, timed on ``PEER_CLOSEST`` of the 50k uniform points,
  ``PEER_VOLUME`` of their inside tests and ``PEER_PROBES`` of the surface probes and
  scaled to the full sets (on Xbot trimesh takes ~8 ms per closest point, ~0.5 ms per uniform
  and ~4 ms per near-surface ray test, and ~0.4 MB per near-surface query: ``contains`` runs in
  chunks). Signs checked against the exact generalized
  winding number (``igl.winding_number``, every triangle) on ``CHECK`` uniform and ``CHECK``
  near-surface points (sigma 0.005 / 0.05) per pair, for both.

Best of ``REPS`` per pair for ours, one run for the peer, targets on the mean over the pairs;
the script re-executes itself pinned to one core with one BLAS/OpenMP thread. Usage: ``python bench/eval.py``.
"""

from __future__ import annotations

import os
import subprocess
import sys

PIN_ENV = "DATAGEN_BENCH_EVAL_PINNED"
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")

if __name__ == "__main__" and os.environ.get(PIN_ENV) != "1":
    env = dict(os.environ, **{v: "1" for v in THREAD_VARS}, **{PIN_ENV: "1"})
    sys.exit(subprocess.run([sys.executable, os.path.abspath(__file__), *sys.argv[1:]], env=env).returncode)

import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import trimesh  # noqa: E402
from scipy.spatial import cKDTree  # noqa: E402

from bench._results import write_section  # noqa: E402
from bench.pair import SEED, load_inputs, one_pose, pin_one_core  # noqa: E402
from datagen import constants  # noqa: E402
from datagen.eval import metrics as M  # noqa: E402
from datagen.eval import truth  # noqa: E402
from datagen.geometry import normalize, outer  # noqa: E402
from datagen.geometry.transforms import apply  # noqa: E402
from datagen.pair import Skinner  # noqa: E402
from datagen.wrap import wrap_mesh  # noqa: E402

REPS = 3
PEER_CLOSEST = 100     # trimesh closest-point queries per set (time scaled to the set)
PEER_PROBES = 500      # trimesh outer tests per surface sampling (time scaled likewise)
PEER_VOLUME = 5000     # trimesh inside tests of the 50k uniform points (time scaled likewise)
PRED_ALPHA = 0.005     # the closed prediction: the target's alpha wrap at this alpha (~30k faces)
CHECK = 2000           # points per kind checked against the exact winding number
MAX_TRUTH_S = 1.5      # targets (issue 17)
MAX_SCORE_S = 1.0


def posed_pairs():
    """(label, faces, [(target vertices, source vertices) normalized per pair]) of the first
    benchmark character (Xbot when present)."""
    label, c, poses, how = load_inputs()[0]
    sk = Skinner(c, "lbs")
    g_src = sk.globals(one_pose(poses, 0))[0]
    v_src = sk.vertices(g_src[None])[0]
    frame = normalize.canonical_frame(g_src[:, :3, 3], c.joint_names)
    pairs = []
    for i in range(1, poses.rotations.shape[0]):
        v_t = sk.vertices(sk.globals(one_pose(poses, i)))[0]
        n = normalize.normalization(frame, [v_src, v_t], constants.EXTENT)
        pairs.append((apply(n, v_t), apply(n, v_src)))
    return f"{label}, {how}", np.asarray(c.faces, np.int64), pairs


def best(fn, reps=REPS):
    """(best process seconds of ``reps`` calls, last result)."""
    t, out = float("inf"), None
    for _ in range(reps):
        t0 = time.process_time()
        out = fn()
        t = min(t, time.process_time() - t0)
    return t, out


def contains(m, q, chunk=1000):
    """``m.contains(q)`` in chunks (trimesh's ray test takes ~0.4 MB per near-surface query)."""
    return np.concatenate([m.contains(q[i:i + chunk]) for i in range(0, len(q), chunk)]) if len(q) else np.zeros(0, bool)


def scaled(fn, q, n):
    """Process seconds of ``fn(q[:n])`` scaled to all of ``q`` (the peer's slow queries)."""
    t0 = time.process_time()
    fn(q[:n])
    return (time.process_time() - t0) * len(q) / min(n, len(q))


def peer_outer_samples(m, count, rng, oversample):
    """Seconds of ``count`` outer samples with trimesh: area samples, ray-parity outer test."""
    t0 = time.process_time()
    k = int(np.ceil(count * oversample))
    p, fi = trimesh.sample.sample_surface(m, k, seed=int(rng.integers(2**31)))
    probes = p + outer.probe_eps(m.vertices) * m.face_normals[fi]
    return time.process_time() - t0 + scaled(lambda q: ~contains(m, q), probes, PEER_PROBES)


def peer_truth(v, f, rng):
    """Seconds of the ground truth with trimesh (only the work is timed: outer samples,
    inside flags and closest points of the 50k uniform points)."""
    m = trimesh.Trimesh(v, f, process=False)
    t = peer_outer_samples(m, constants.EVAL_SURFACE, rng, constants.EVAL_OVERSAMPLE)
    vol = rng.uniform(-1, 1, (constants.EVAL_VOLUME, 3))
    return t + scaled(lambda q: contains(m, q), vol, PEER_VOLUME) + \
        scaled(lambda q: trimesh.proximity.closest_point(m, q), vol, PEER_CLOSEST)


def peer_score(v, f, gt, rng):
    """Seconds of the scoring with trimesh: outer samples, KD-tree chamfer (scipy defaults), inside
    flags and closest points of the ground truth's volume points."""
    m = trimesh.Trimesh(v, f, process=False)
    t = peer_outer_samples(m, constants.EVAL_PRED_SAMPLES, rng, constants.EVAL_PRED_OVERSAMPLE)
    pts = trimesh.sample.sample_surface(m, constants.EVAL_PRED_SAMPLES, seed=1)[0]  # stand-in, same size
    t0 = time.process_time()
    cKDTree(pts).query(gt["eval_surface"][:, :3])
    cKDTree(gt["eval_surface"][:, :3]).query(pts)
    t += time.process_time() - t0
    vol = gt["eval_volume"].astype(np.float64)
    return t + scaled(lambda q: contains(m, q), vol, PEER_VOLUME) + \
        scaled(lambda q: trimesh.proximity.closest_point(m, q), vol, PEER_CLOSEST)


def sign_errors(v, f, rng):
    """Sign errors against the exact winding number on CHECK uniform and CHECK near-surface
    points: {(method, kind): wrong count}."""
    m = trimesh.Trimesh(v, f, process=False)
    uniform = rng.uniform(-1, 1, (CHECK, 3))
    p, _ = trimesh.sample.sample_surface(m, CHECK, seed=int(rng.integers(2**31)))
    sigma = np.where(np.arange(CHECK) < CHECK // 2, *constants.EVAL_NEAR_SIGMAS)
    near = p + rng.normal(size=(CHECK, 3)) * sigma[:, None]
    out = {}
    for kind, q in (("uniform", uniform), ("near-surface", near)):
        exact = outer.winding_number(v, f, q, exact=True) > 0.5
        out["ours", kind] = int(((truth.signed_distance(v, f, q) < 0) != exact).sum())
        out["trimesh contains", kind] = int((contains(m, q) != exact).sum())
    return out


def main() -> int:
    cpu = pin_one_core()
    label, faces, pairs = posed_pairs()
    rows, errors = [], {}
    for i, (v_t, v_s) in enumerate(pairs):
        t_gt, gt = best(lambda: truth.ground_truth(v_t, faces, truth.TruthParams(), np.random.default_rng(i)))
        wrap = wrap_mesh(v_t, faces, PRED_ALPHA, constants.WRAP_OFFSET)
        t_src, s_src = best(lambda: M.score_mesh(v_s, faces, gt, np.random.default_rng(i)))
        t_wrap, s_wrap = best(lambda: M.score_mesh(wrap.vertices, wrap.faces, gt, np.random.default_rng(i)))
        p_gt = peer_truth(v_t, faces, np.random.default_rng(i))
        p_src = peer_score(v_s, faces, gt, np.random.default_rng(i))
        p_wrap = peer_score(wrap.vertices, wrap.faces, gt, np.random.default_rng(i))
        for key, n in sign_errors(v_t, faces, np.random.default_rng(100 + i)).items():
            errors[key] = errors.get(key, 0) + n
        rows.append((t_gt, p_gt, t_src, p_src, t_wrap, p_wrap, len(wrap.faces), s_src, s_wrap))
        print(f"pair {i + 1}: truth {t_gt:.2f} s (trimesh {p_gt:.1f} s), score source {t_src:.2f} s "
              f"(trimesh {p_src:.1f} s), score wrap {t_wrap:.2f} s (trimesh {p_wrap:.1f} s)", flush=True)
    a = np.array([r[:6] for r in rows])  # (pairs, 6): ours, trimesh for truth, source, wrap
    ok = {"truth": a[:, 0].mean() <= MAX_TRUTH_S, "wrap": a[:, 4].mean() <= MAX_SCORE_S,
          "source": a[:, 2].mean() <= MAX_SCORE_S}  # targets on the mean seconds per pair
    lines = [f"{label}; {len(pairs)} pairs, one core (cpu {cpu}, affinity + 1 BLAS thread), process seconds, "
             f"ours best of {REPS} per pair, trimesh one run (closest points on {PEER_CLOSEST}, inside tests on "
             f"{PEER_VOLUME} of the 50k uniform points, outer tests on {PEER_PROBES} of the surface probes, "
             "scaled to the full sets); targets on the mean over the pairs.", "",
             "| per pair (50k + 50k points) | ours mean / max s | trimesh mean / max s | trimesh / ours | target |",
             "|---|---|---|---|---|"]
    wrap_faces = int(np.mean([r[6] for r in rows]))
    for j, key, name, target in [
            (0, "truth", "ground truth (outer samples, uniform points, SDF)", MAX_TRUTH_S),
            (2, "wrap", f"scoring a closed prediction (the target's alpha wrap, ~{wrap_faces} faces)", MAX_SCORE_S),
            (1, "source", f"scoring the source-pose mesh ({len(faces)} faces, overlapping parts)", MAX_SCORE_S)]:
        o, p = a[:, 2 * j], a[:, 2 * j + 1]
        lines.append(f"| {name} | {o.mean():.2f} / {o.max():.2f} | {p.mean():.0f} / {p.max():.0f} | "
                     f"{p.mean() / o.mean():.0f}x | <= {target} s {'met' if ok[key] else 'MISSED'} |")
    lines += ["", f"Sign errors against the exact winding number (igl.winding_number over every triangle), "
              f"{len(pairs)} pairs x {CHECK} points per kind:", "",
              "| method | uniform in [-1, 1]^3 | near-surface (sigma 0.005 / 0.05) |", "|---|---|---|"]
    for method in ("ours", "trimesh contains"):
        u, n = errors[method, "uniform"], errors[method, "near-surface"]
        tot = len(pairs) * CHECK
        lines.append(f"| {method} | {u} ({100 * u / tot:.2f} %) | {n} ({100 * n / tot:.2f} %) |")
    src = np.array([[r[7][k] for k in ("cd", "f_score", "iou", "sdf_rmse")] for r in rows]).mean(axis=0)
    wr = np.array([[r[8][k] for k in ("cd", "f_score", "iou", "sdf_rmse")] for r in rows]).mean(axis=0)
    lines += ["", "Scores (mean over the pairs; CD, F@0.02, IoU, SDF-RMSE): source-pose mesh "
              f"{src[0]:.4f}, {src[1]:.3f}, {src[2]:.3f}, {src[3]:.4f}; target's alpha wrap "
              f"{wr[0]:.4f}, {wr[1]:.3f}, {wr[2]:.3f}, {wr[3]:.4f}."]
    write_section("eval", "\n".join(lines), "python bench/eval.py")
    return 0 if ok["truth"] and ok["wrap"] else 1


if __name__ == "__main__":
    sys.exit(main())
