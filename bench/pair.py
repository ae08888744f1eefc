"""Pair synthesis end to end on one core: per-stage seconds, pairs per second, peak RSS, and
the peers a user would reach for, measured in the same process on the same inputs.

Characters: Xbot.glb from ../shared/realdata (loaded with ``load_character``, 1.81 m, 49112
faces) when present, and the procedural character ``generate_character(0)``. Poses: one source
and 4 targets retargeted from ``mixamo_test_freebvh.bvh`` when present, else bind poses with a
few seeded shoulder/elbow/hip/knee rotations. Sizes are the paper's (32768 points, 4096 anchors,
512 completion anchors, alpha 0.02, offset 0.001).

Per character: ``make_source`` once and ``make_pair`` for the 4 targets (``StageTimer`` gives
the stages, CPU seconds: the machine may be shared), then ``write_shard`` of the 4 records into a
temporary folder; best of ``REPS`` repetitions by total time (every stage reported from that one
repetition). The same at 8 and 16 targets per source (pairs/s/core and everything but the wrap
per pair). The peer pipelines (``bench/pair_peer.py``: pymeshlab's alpha wrap, trimesh's
sampling, trimesh's closest points (naive) or libigl's (competent), fpsample, libigl's fast winding
number for the outer targets, an in-place numpy continuation, pyarrow's default write) make the
same records from the same inputs, timed alternately with ours (CPU seconds, one core), at 4, 8
and 16 targets per source. The dense case: Xbot subdivided to
4x and 16x its faces (the same surface), each level in a fresh process (its peak RSS alone):
wrap, closest points of the source samples, everything but the wrap per pair, and the exactness
checks on the full-resolution mesh; and how far the wrap moves when its input moves by a fraction
of the offset (the floor of any "two wraps within an offset" check). Peers, on the
pipeline's own inputs of that repetition: area sampling of the source wrap and of the posed
target vs ``trimesh.sample.sample_surface``; exact closest points of the wrap samples on the
posed clean source vs ``trimesh.proximity.closest_point`` (with its error rate against our
distances, and ours checked by brute force over all faces on a subset); FPS 4096 of the wrap
samples vs ``fpsample.bucket_fps_kdline_sampling`` (h=7).

Hidden inner surface (issue 16): per character, the bind-pose hidden-face decision (once per
character per shard), ``make_pair`` CPU seconds with ``target_surface = "all"`` and ``"outer"``
timed alternately on the same source and targets (the added cost per pair), and the share of
target points and completion anchors on hidden surface by the per-pose outer test
(``outer.outer_mask``, libigl's default accuracy) in either mode; the same shares on the Xbot pairs
of ``manifests/realdata.toml``.

The script re-executes itself pinned to one core with one BLAS/OpenMP thread (the variables
must be set before numpy is imported). Usage: ``python bench/pair.py [--quick]`` (``--quick``:
trimesh's closest point on 4096 of the queries, time scaled to all of them).
"""

from __future__ import annotations

import os
import subprocess
import sys

PIN_ENV = "DATAGEN_BENCH_PAIR_PINNED"
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def _reexec_pinned(argv: list[str]) -> int:
    """Run this script again with one BLAS/OpenMP thread (set before numpy loads); its exit code."""
    env = dict(os.environ, **{v: "1" for v in THREAD_VARS}, **{PIN_ENV: "1"})
    return subprocess.run([sys.executable, os.path.abspath(__file__), *argv], env=env).returncode


if __name__ == "__main__" and os.environ.get(PIN_ENV) != "1":
    sys.exit(_reexec_pinned(sys.argv[1:]))

import dataclasses  # noqa: E402
import resource  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import fpsample  # noqa: E402
import trimesh  # noqa: E402

from bench import pair_peer  # noqa: E402
from bench._results import best_of, write_section  # noqa: E402
from bench.pair_peer import KDLINE_HEIGHT  # noqa: E402
from bench.pair_stages import greedy_ok  # noqa: E402
from datagen.assets.bvh import read_bvh  # noqa: E402
from datagen.assets.loader import load_character  # noqa: E402
from datagen.assets.motion import Pose  # noqa: E402
from datagen.assets.procedural import generate_character  # noqa: E402
from datagen.assets.retarget import retarget  # noqa: E402
from datagen.geometry import outer  # noqa: E402
from datagen.geometry.correspond import MeshQuery  # noqa: E402
from datagen.geometry.fps import farthest_point_sampling  # noqa: E402
from datagen.geometry.sampling import face_areas_normals, sample_surface  # noqa: E402
from datagen.geometry.transforms import axis_angle_to_quat, quat_mul  # noqa: E402
from datagen.geometry.transforms import apply  # noqa: E402
from datagen.pair import PairParams, Skinner, StageTimer, make_pair, make_pairs, make_source, make_target  # noqa: E402
from datagen.poses import identity_pose  # noqa: E402
from datagen.shards.schema import SchemaMeta  # noqa: E402
from datagen.shards.writer import write_shard  # noqa: E402

REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata"
XBOT = REALDATA / "characters" / "Xbot.glb"
CLIP = REALDATA / "motions" / "mixamo_test_freebvh.bvh"
CLIP_FRAMES = (10, 25, 40, 55, 68)  # source, then the 4 targets
MORE_FRAMES = (18, 32, 47, 61, 0, 5, 14, 21, 29, 36, 44, 51)  # then up to 16 targets
N_TARGETS = 4
TARGET_COUNTS = (4, 8, 16)  # targets per source (manifest [pairs] targets_per_source)
REPS = 3
PEER_REPS = 2
DENSE_LEVELS = (0, 1, 2)  # Xbot's faces split in four this many times: 49k, 196k, 786k
SAMPLING_REPS = 21  # sampling takes ~10 ms: many alternating repetitions
BRUTE_QUERIES = 64  # closest-point queries checked against every face
STABILITY_EPS = (1e-4, 1e-2, 0.25)  # input moves of the wrap-stability rows, in offsets
STABILITY_SAMPLES = 100_000  # area samples per wrap for their Hausdorff distance
SEED = 0

# targets (issues 5 and 19), never loosened
MAX_REST_S = 0.05      # everything but the wrap, per pair, the shard write included
MIN_PAIRS_PER_S = 5.5  # including the wrap and the shard write, one core, Xbot at 4 targets
MIN_PEER_SPEEDUP = {"naive": 4.0, "competent": 5.0}  # pairs/s against the peer pipelines (issues 19, 28)
PEERS = {"naive": "trimesh", "competent": "igl"}  # peer pipeline -> its closest points
MAX_RSS_MB = 400.0     # peak RSS of a worker on Xbot
MAX_DENSE_RATIO = 2.0  # everything per pair at 786k faces vs 49k
MIN_CLOSEST_SPEEDUP = 8.0
MAX_FPS_RATIO = 1.5
MAX_SAMPLING_RATIO = 1.0

PER_SOURCE = ("skin", "wrap", "sample", "correspond", "fps", "cylinders")  # make_source stages
PER_TARGET = ("skin", "sample", "target")                                   # make_pair stages


def pin_one_core() -> int:
    """Pin this process to its first allowed CPU; returns that CPU."""
    cpu = sorted(os.sched_getaffinity(0))[0]
    os.sched_setaffinity(0, {cpu})
    return cpu


def peak_rss_mb() -> float:
    """Peak resident set size of this process so far, MiB: Linux's VmHWM (of this program: unlike
    ru_maxrss it does not keep a forking parent's peak across exec), else ru_maxrss (KiB)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return float(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def bent_poses(character, n: int, seed: int) -> Pose:
    """n bind poses with seeded rotations (20-60 deg) of shoulders, elbows, hips and knees.

    Returns Pose: rotations (n, k, 4) float64, root_translation (n, 3) float64.
    """
    rng = np.random.default_rng(seed)
    pose = identity_pose(character.n_joints, n)
    keys = ("arm", "forearm", "upleg", "leg")  # Mixamo-like names; others stay in bind pose
    joints = [j for j, name in enumerate(character.joint_names)
              if name.lower().split(":")[-1].removeprefix("left").removeprefix("right") in keys]
    for j in joints:
        axis = rng.normal(size=(n, 3))  # (n, 3)
        angle = np.radians(rng.uniform(20.0, 60.0, n))  # (n,)
        pose.rotations[:, j] = quat_mul(axis_angle_to_quat(axis, angle), pose.rotations[:, j])
    return pose


def load_inputs(n_targets: int = N_TARGETS) -> list[tuple[str, object, Pose, str]]:
    """(label, character, poses (1 + n_targets), how the poses were made) per benchmark character."""
    clip = read_bvh(CLIP) if CLIP.exists() else None
    chars = []
    if XBOT.exists():
        chars.append(load_character(XBOT))
    chars.append(generate_character(SEED))
    out = []
    for c in chars:
        if clip is not None:
            frames = list((CLIP_FRAMES + MORE_FRAMES)[:1 + n_targets])
            poses, how = retarget(clip, c, frames=frames), f"{CLIP.name} frames {frames}"
        else:
            poses, how = bent_poses(c, 1 + n_targets, SEED), "bind pose + seeded limb rotations"
        label = f"{c.name} ({len(c.faces)} faces, {c.n_joints} joints)"
        out.append((label, c, poses, how))
    return out


def one_pose(poses: Pose, i: int) -> Pose:
    return Pose(poses.rotations[i:i + 1].copy(), poses.root_translation[i:i + 1].copy())


def run_source(skinner: Skinner, poses: Pose, params: PairParams, out_dir: Path) -> dict:
    """One source (poses[0]), a pair per other pose, one shard of them. CPU seconds per stage
    (source / targets summed / write) and the Source (the peers' inputs)."""
    rng = np.random.default_rng(SEED)
    t_src, t_tgt = StageTimer(clock=time.process_time), StageTimer(clock=time.process_time)
    t0 = time.process_time()
    src = make_source(skinner, one_pose(poses, 0), params, rng, t_src)
    targets = []
    for i in range(1, len(poses.rotations)):
        ids = {"pair_id": f"bench-{i}", "split": "train", "character": skinner.character.name,
               "source_motion": "bench", "source_frame": 0, "target_motion": "bench", "target_frame": i}
        targets.append(make_target(skinner, src, one_pose(poses, i), params, rng, ids, t_tgt))
    records = make_pairs(skinner, src, targets, params, t_tgt)
    t_pairs = time.process_time()
    meta = SchemaMeta(params.n_points, params.n_anchors, params.n_completion, "float32", "bench")
    (out_dir / "shard-00000.parquet").unlink(missing_ok=True)  # a build writes new shards: no file replaced
    t1 = time.process_time()
    info = write_shard(records, out_dir / "shard-00000.parquet", meta)
    t2 = time.process_time()
    return {"source": dict(t_src.seconds), "targets": dict(t_tgt.seconds), "pairs_s": t_pairs - t0,
            "write": t2 - t1, "total": t_pairs - t0 + t2 - t1, "src": src, "bytes": info.bytes, "records": records,
            "k": len(records)}


def rest_per_pair(run: dict) -> float:
    """Everything but the wrap (and the shard write), CPU seconds per pair of a run_source result."""
    s, t = run["source"], run["targets"]
    return (sum(s.values()) - s.get("wrap", 0.0) + sum(t.values())) / run["k"]


def brute_closest_distance(vertices: np.ndarray, faces: np.ndarray, queries: np.ndarray) -> np.ndarray:
    """Exact closest distance of each query over every face (no acceleration structure).

    vertices (v, 3) float64, faces (f, 3) int, queries (q, 3) float64 -> (q,) float64.
    """
    tris = vertices[faces]  # (f, 3, 3)
    out = np.empty(len(queries))
    for i, q in enumerate(queries):
        cp = trimesh.triangles.closest_point(tris, np.broadcast_to(q, (len(tris), 3)))  # (f, 3)
        out[i] = np.sqrt(((cp - q) ** 2).sum(axis=1).min())
    return out


def interleaved_best(ours, peer, reps: int) -> tuple[float, float]:
    """Best seconds of ``ours()`` and ``peer()`` timed alternately (a load spike hits both)."""
    t_ours, t_peer = float("inf"), float("inf")
    for _ in range(reps):
        t_ours = min(t_ours, best_of(ours, 1)[0])
        t_peer = min(t_peer, best_of(peer, 1)[0])
    return t_ours, t_peer


def peers(c, src, params: PairParams, quick: bool) -> list[tuple]:
    """(stage, ours s, peer name, peer s, target kind, note) rows on the pipeline's inputs."""
    rows = []
    faces = np.asarray(c.faces, dtype=np.int64)
    diag = float(np.linalg.norm(src.vertices.max(0) - src.vertices.min(0)))
    n = params.n_points

    # --- area sampling: the source wrap (a fresh mesh per source) and the posed clean mesh
    for what, v, f in (("source wrap", src.wrap_vertices, src.wrap_faces), ("posed clean mesh", src.vertices, faces)):
        t_ours, t_tm = interleaved_best(lambda: sample_surface(v, f, n, np.random.default_rng(1)),
                                        lambda: trimesh.sample.sample_surface(trimesh.Trimesh(v, f, process=False),
                                                                              n, seed=1), SAMPLING_REPS)
        rows.append((f"area sampling {n} on the {what} ({len(f)} faces)", t_ours, "trimesh.sample.sample_surface",
                     t_tm, "sampling", ""))

    # --- exact closest points of the wrap samples on the posed clean source
    q = src.points
    t_ours, (_, _, _, dist) = best_of(lambda: MeshQuery(src.vertices, faces).closest(q), 3)
    n_tm = 4096 if quick else len(q)
    tm_mesh = trimesh.Trimesh(src.vertices, faces, process=False)
    t_tm, (_, tm_d, _) = best_of(lambda: trimesh.proximity.closest_point(tm_mesh, q[:n_tm]), 1)
    t_tm *= len(q) / n_tm
    excess = tm_d - dist[:n_tm]  # (n_tm,) > 0 where trimesh missed the closest triangle
    wrong = excess > 1e-9 * diag
    sub = np.random.default_rng(SEED).choice(len(q), BRUTE_QUERIES, replace=False)
    brute = brute_closest_distance(src.vertices, faces, q[sub])
    ours_err = float(np.abs(dist[sub] - brute).max())
    rows.append((f"closest points {len(q)} (tree + query)", t_ours,
                 "trimesh.proximity.closest_point" + (" (4096, scaled)" if quick else ""), t_tm, "closest",
                 f"trimesh wrong for {wrong.mean():.2%} of {n_tm} (max excess {excess.max() / diag:.1e} of the "
                 f"diagonal); ours vs brute force over all faces on {BRUTE_QUERIES}: max |diff| "
                 f"{ours_err / diag:.1e} of the diagonal"))

    # --- FPS on the wrap samples
    start = int(np.random.default_rng(SEED).integers(n))
    t_ours, idx = best_of(lambda: farthest_point_sampling(q, params.n_anchors, start), 7)
    p32 = np.ascontiguousarray(q, dtype=np.float32)
    t_fp, fp_idx = best_of(lambda: fpsample.bucket_fps_kdline_sampling(p32, params.n_anchors, KDLINE_HEIGHT), 7)
    rows.append((f"FPS {params.n_anchors} of {n}", t_ours, f"fpsample bucket_fps_kdline h={KDLINE_HEIGHT}", t_fp,
                 "fps", f"every pick farthest (float32): ours {greedy_ok(q, idx)}, fpsample "
                 f"{greedy_ok(q, fp_idx)}; ours starts at the seeded index: {bool(idx[0] == start)}"))
    return rows


def peer_rows(label, c, src, params, quick) -> list[str]:
    """Markdown rows of the peer table for one character."""
    rows = []
    for stage, ours, peer, tp, kind, note in peers(c, src, params, quick):
        ratio = ours / tp
        if kind == "closest":
            goal, ok = f">= {MIN_CLOSEST_SPEEDUP:g}x faster", tp / ours >= MIN_CLOSEST_SPEEDUP
            shown = f"{tp / ours:.1f}x faster"
        elif kind == "fps":
            goal, ok = f"<= {MAX_FPS_RATIO}x its time", ratio <= MAX_FPS_RATIO
            shown = f"{ratio:.2f}x its time"
        else:
            goal, ok = "no slower", ratio <= MAX_SAMPLING_RATIO
            shown = f"{ratio:.3f}x its time"
        rows.append(f"| {label} | {stage} | {ours * 1e3:.1f} | {peer} | {tp * 1e3:.1f} | {shown} | {goal}: "
                    f"{verdict(ok)} | {note} |")
    return rows


def hidden_shares(skinner: Skinner, vertices: np.ndarray, rec) -> tuple[float, float]:
    """Shares of ``rec``'s target points and completion anchors on hidden surface of the posed
    clean target ``vertices`` (v, 3): ``outer.outer_mask`` (probe ``outer.probe_eps``)."""
    f = skinner.character.faces
    pts = apply(rec.to_asset, rec.target_points[:, :3].astype(np.float64))  # (n, 3) asset frame
    rot = rec.to_asset[:3, :3] / np.cbrt(np.linalg.det(rec.to_asset[:3, :3]))
    nrm = rec.target_points[:, 3:].astype(np.float64) @ rot.T
    anchors = apply(rec.to_asset, rec.completion_anchors.astype(np.float64))  # (c, 3)
    a_nrm = face_areas_normals(vertices, f)[1][MeshQuery(vertices, f).closest(anchors)[1]]
    return (1.0 - float(outer.outer_mask(vertices, f, pts, nrm).mean()),
            1.0 - float(outer.outer_mask(vertices, f, anchors, a_nrm).mean()))


def outer_row(label, c, poses, params) -> str:
    """Markdown row of the hidden-surface table: bind-pose decision, make_pair CPU seconds
    "all" vs "outer" (alternately, best of REPS per target), hidden shares in both modes."""
    t_bind = min(best_cpu(lambda: outer.bind_hidden_faces(c.vertices, c.faces)) for _ in range(REPS))
    skinner = Skinner(c, params.skinning)
    frac = outer.hidden_area_fraction(c.vertices, c.faces, skinner.hidden_faces())
    src = make_source(skinner, one_pose(poses, 0), params, np.random.default_rng(SEED))
    modes = {m: dataclasses.replace(params, target_surface=m) for m in ("all", "outer")}
    cpu = {m: 0.0 for m in modes}
    shares = {m: np.zeros(2) for m in modes}
    for i in range(1, 1 + N_TARGETS):
        pose = one_pose(poses, i)
        verts = skinner.vertices(skinner.globals(pose))[0]
        ids = {"pair_id": f"bench-{i}", "split": "train", "character": c.name, "source_motion": "bench",
               "source_frame": 0, "target_motion": "bench", "target_frame": i}
        best, recs = {m: float("inf") for m in modes}, {}
        for _ in range(REPS):
            for m, p in modes.items():
                t, recs[m] = best_cpu(lambda: make_pair(skinner, src, pose, p, np.random.default_rng(i), ids), out=True)
                best[m] = min(best[m], t)
        for m in modes:
            cpu[m] += best[m] / N_TARGETS
            shares[m] += np.array(hidden_shares(skinner, verts, recs[m])) / N_TARGETS
    return (f"| {label} | {t_bind:.3f} s ({frac:.1%} of the area) | {cpu['all'] * 1e3:.1f} | {cpu['outer'] * 1e3:.1f} | "
            f"{(cpu['outer'] - cpu['all']) * 1e3:+.1f} | {shares['all'][0]:.2%} → {shares['outer'][0]:.2%} | "
            f"{shares['all'][1]:.2%} → {shares['outer'][1]:.2%} |")


def best_cpu(fn, out: bool = False):
    """CPU seconds of one call of ``fn`` (and its result when ``out``)."""
    t = time.process_time()
    res = fn()
    t = time.process_time() - t
    return (t, res) if out else t


def realdata_rows(params) -> list[str]:
    """Hidden shares of the Xbot pairs of manifests/realdata.toml in both modes (as a build makes them)."""
    from datagen.inputs import ShardInputs, pair_rng, source_rng
    from datagen.manifest import load_manifest
    from datagen.plan import make_plan

    plan = make_plan(load_manifest(Path(__file__).resolve().parents[1] / "manifests" / "realdata.toml"))
    m = plan.manifest
    rows = []
    for shard in plan.shards:
        inputs = ShardInputs(shard.sources, plan.characters, plan.motions, m.pairs, m.motions)
        for spec in shard.sources:
            if not spec.character.startswith("Xbot"):
                continue
            skinner = inputs.skinner(spec.character, params.skinning)
            rng = source_rng(m.seed, shard.split, spec.source_id)
            src = make_source(skinner, inputs.pose(spec.character, spec.source, rng), params, rng)
            for p in spec.pairs:
                cells = []
                for mode in ("all", "outer"):
                    prng = pair_rng(m.seed, p.pair_id)
                    pose = inputs.pose(spec.character, p.target, prng)
                    pp = PairParams.from_manifest(dict(m.geometry, target_surface=mode), m.pairs["skinning"])
                    rec = make_pair(skinner, src, pose, pp, prng, p.record_ids())
                    cells.append(hidden_shares(skinner, skinner.vertices(skinner.globals(pose))[0], rec))
                rows.append(f"| `{p.pair_id}` | {cells[0][0]:.2%} → {cells[1][0]:.2%} | "
                            f"{cells[0][1]:.2%} → {cells[1][1]:.2%} |")
                print(rows[-1], flush=True)
    return rows


def verdict(ok: bool) -> str:
    return "**met**" if ok else "**MISSED**"


def bench_character(label, c, poses, how, params) -> tuple[list[str], list[str], object]:
    """Markdown rows of the stage table and the target table, and the best run's Source."""
    skinner = Skinner(c, params.skinning)
    runs = []
    with tempfile.TemporaryDirectory(prefix="bench-pair-") as tmp:
        run_source(skinner, poses, params, Path(tmp))  # warm-up: imports, first-touch allocations
        for _ in range(REPS):
            runs.append(run_source(skinner, poses, params, Path(tmp)))
    rss = peak_rss_mb()
    best = min(runs, key=lambda r: r["total"])
    totals = sorted(r["total"] for r in runs)
    s, t = best["source"], best["targets"]
    k = N_TARGETS

    stage_rows = [f"| {label} | source: {name} | {s.get(name, 0.0) * 1e3:.1f} | {s.get(name, 0.0) / k * 1e3:.1f} |"
                  for name in PER_SOURCE]
    stage_rows += [f"| {label} | targets: {name} | {t.get(name, 0.0) * 1e3:.1f} | {t.get(name, 0.0) / k * 1e3:.1f} |"
                   for name in PER_TARGET]
    stage_rows.append(f"| {label} | shard write ({k} records, {best['bytes'] / 1e6:.1f} MB) | "
                      f"{best['write'] * 1e3:.1f} | {best['write'] / k * 1e3:.1f} |")

    rest = rest_per_pair(best)
    rate = k / best["total"]
    target_rows = [
        f"| {label} | everything but the wrap, per pair (the shard write included, as the issue counts it) | "
        f"{rest + best['write'] / k:.3f} s ({rest:.3f} s without the write) | <= {MAX_REST_S} s | "
        f"{verdict(rest + best['write'] / k <= MAX_REST_S)} |",
        f"| {label} | pairs/s/core incl. wrap + shard write | {rate:.2f} (wrap {s.get('wrap', 0.0):.3f} s per "
        f"source, {len(best['src'].wrap_faces)} faces; totals {', '.join(f'{x:.2f}' for x in totals)} s) | "
        f">= {MIN_PAIRS_PER_S} (Xbot) | {verdict(rate >= MIN_PAIRS_PER_S) if 'Xbot' in label else '-'} |",
        f"| {label} | peak RSS (process so far) | {rss:.0f} MiB | <= {MAX_RSS_MB:.0f} MiB (Xbot) | "
        f"{verdict(rss <= MAX_RSS_MB)} |",
    ]

    print(f"{label}: poses from {how}; best total {best['total']:.3f} s", flush=True)
    return stage_rows, target_rows, best["src"]


def rate_rows(params) -> list[str]:
    """Markdown rows: pairs/s/core and everything but the wrap per pair at TARGET_COUNTS targets
    per source (best of 2 runs after a warm-up, CPU seconds)."""
    rows = []
    for k in TARGET_COUNTS:
        for label, c, poses, _ in load_inputs(k):
            skinner = Skinner(c, params.skinning)
            with tempfile.TemporaryDirectory(prefix="bench-pair-") as tmp:
                run_source(skinner, poses, params, Path(tmp))
                best = min((run_source(skinner, poses, params, Path(tmp)) for _ in range(2)), key=lambda r: r["total"])
            rate = k / best["total"]
            rows.append(f"| {label} | {k} | {best['source'].get('wrap', 0.0):.3f} | {rest_per_pair(best):.3f} | "
                        f"{best['write'] / k:.3f} | {rate:.2f} |")
            print(rows[-1], flush=True)
    return rows


def peer_pipeline_rows(params) -> list[str]:
    """Markdown rows: ours (make_source, make_pair, write_shard) vs the peer pipelines
    (bench/pair_peer.py: naive, trimesh's closest points; competent, libigl's) on the same character
    and poses, at TARGET_COUNTS targets per source, alternately, PEER_REPS each; pairs/s from CPU
    seconds incl. wrap and write. Every shard validates."""
    from datagen.shards.validate import validate_shard

    rows = []
    meta = SchemaMeta(params.n_points, params.n_anchors, params.n_completion, "float32", "bench")
    for k in TARGET_COUNTS:
        for label, c, poses, _ in load_inputs(k):
            skinner = Skinner(c, params.skinning)
            skinner.hidden_faces()
            hidden = pair_peer.peer_hidden_faces(c)  # once per character, as ours: not counted

            def ids_of(i):
                return {"pair_id": f"peer-{i}", "split": "train", "character": c.name, "source_motion": "bench",
                        "source_frame": 0, "target_motion": "bench", "target_frame": i}

            ours, peer, problems = [], {name: [] for name in PEERS}, []
            with tempfile.TemporaryDirectory(prefix="bench-pair-") as tmp:
                run_source(skinner, poses, params, Path(tmp))  # warm-up
                for _ in range(PEER_REPS):
                    ours.append(run_source(skinner, poses, params, Path(tmp))["total"])
                    problems += validate_shard(Path(tmp) / "shard-00000.parquet")
                    for name, closest in PEERS.items():
                        seconds, records = pair_peer.peer_pairs(c, poses, params, hidden, SEED, ids_of, closest)
                        write = pair_peer.peer_write(records, meta, Path(tmp) / "peer.parquet")
                        peer[name].append((sum(seconds.values()) + write, seconds, write))
                        problems += validate_shard(Path(tmp) / "peer.parquet")
            t_ours = min(ours)
            for name in PEERS:
                t_peer, st, write = min(peer[name], key=lambda x: x[0])
                ratio = t_peer / t_ours
                stages = ", ".join(f"{stage} {v:.2f}" for stage, v in st.items())
                target = MIN_PEER_SPEEDUP[name]
                rows.append(f"| {label} | {k} | {name} | {k / t_ours:.2f} | {k / t_peer:.2f} ({stages}, write {write:.2f} s) "
                            f"| {ratio:.1f}x | >= {target:g}x | {verdict(ratio >= target)} | "
                            f"{'all validate' if not problems else f'{len(problems)} problems: {problems[0]}'} |")
                print(rows[-1], flush=True)
    return rows


def hausdorff_offsets(a: tuple, b: tuple, offset: float, rng) -> tuple[float, float]:
    """Two-sided distance of meshes a and b ((vertices, faces) each): STABILITY_SAMPLES area
    samples of each to the other (exact closest points); (max, 99th percentile) in offsets."""
    d = np.concatenate([MeshQuery(*b).closest(sample_surface(*a, STABILITY_SAMPLES, rng)[0])[3],
                        MeshQuery(*a).closest(sample_surface(*b, STABILITY_SAMPLES, rng)[0])[3]])
    return float(d.max() / offset), float(np.percentile(d, 99) / offset)


def dense_level(level: int, params) -> dict:
    """One dense level in this process: Xbot's faces split in four ``level`` times; CPU seconds of
    the wrap input's simplification (once per character), of the wrap, of the closest points of
    the source samples (tree refit + query), of everything but the wrap per pair (N_TARGETS
    targets), peak RSS (loading and subdividing included), the exactness checks on that mesh and,
    where the wrap input is simplified, its distance to the posed mesh and the distance of its
    wrap to the full mesh's."""
    from datagen.wrap import wrap_mesh

    c = load_character(XBOT)
    c = pair_peer.subdivided(c, level) if level else c
    poses = retarget(read_bvh(CLIP), c, frames=list(CLIP_FRAMES))
    skinner = Skinner(c, params.skinning)
    skinner.hidden_faces()
    skinner.outer_parts()
    t_simplify, simple = best_cpu(lambda: skinner.wrap_input(params.wrap_simplify_faces, params.offset), out=True)
    with tempfile.TemporaryDirectory(prefix="bench-pair-") as tmp:
        run_source(skinner, poses, params, Path(tmp))
        best = min((run_source(skinner, poses, params, Path(tmp)) for _ in range(2)), key=lambda r: r["total"])
    rss = peak_rss_mb()  # the pipeline's, before the checks below
    src = best["src"]
    query = skinner.mesh_query(src.vertices)
    t_closest = min(best_cpu(lambda: query.closest(src.points)) for _ in range(3))
    _, _, _, dist = query.closest(src.points)
    sub = np.random.default_rng(SEED).choice(len(src.points), 16, replace=False)
    faces = np.asarray(c.faces, np.int64)
    brute = brute_closest_distance(src.vertices, faces, src.points[sub])
    diag = float(np.linalg.norm(src.vertices.max(0) - src.vertices.min(0)))
    rec = best["records"][0]
    out = {"faces": len(c.faces), "wrap": best["source"]["wrap"], "wrap_faces": len(src.wrap_faces),
           "closest": t_closest, "rest": rest_per_pair(best), "write": best["write"] / best["k"],
           "total": best["total"] / best["k"], "rss": rss,
           "closest_err": float(np.abs(dist[sub] - brute).max() / diag),
           "fps_ok": bool(greedy_ok(src.points, src.anchor_idx)),
           "comp_ok": bool(np.all(np.diff(rec.completion_dist) <= 0)),
           "input_faces": len(faces) if simple is None else len(simple[1]), "simplify": t_simplify}
    if simple is not None:
        rng = np.random.default_rng(SEED)
        offset = params.offset * diag
        kept, sfaces = simple
        out["input_dist"] = hausdorff_offsets((src.vertices, faces), (src.vertices[kept], sfaces), offset, rng)
        full = wrap_mesh(src.vertices, faces, params.alpha * diag, offset, relative=False)
        out["wrap_dist"] = hausdorff_offsets((np.asarray(full.vertices), np.asarray(full.faces, np.int64)),
                                             (src.wrap_vertices, np.asarray(src.wrap_faces, np.int64)), offset, rng)
    return out


def dense_rows(params) -> list[str]:
    """Markdown rows of the dense case, each level in a fresh process (its own peak RSS)."""
    import json

    out = []
    for level in DENSE_LEVELS:
        env = dict(os.environ, **{v: "1" for v in THREAD_VARS}, **{PIN_ENV: "1"})
        res = subprocess.run([sys.executable, os.path.abspath(__file__), "--dense-level", str(level)], env=env,
                             capture_output=True, text=True)
        if res.returncode:
            out.append({"faces": f"level {level} failed: {res.stderr.strip().splitlines()[-1:]}"})
            continue
        out.append(json.loads(res.stdout.strip().splitlines()[-1]))
        print(out[-1], flush=True)
    base = out[0].get("total")
    rows = []
    for d in out:
        if "total" not in d:
            rows.append(f"| {d['faces']} | | | | | | | | | | |")
            continue
        ratio = d["total"] / base if base else float("nan")
        if "input_dist" in d:
            simplified = (f"{d['input_faces']} ({d['simplify']:.2f} s) | {d['input_dist'][0]:.2f} | "
                          f"{d['wrap_dist'][0]:.1f} ({d['wrap_dist'][1]:.1f})")
        else:
            simplified = f"{d['input_faces']} (the mesh) | 0 | 0"
        rows.append(f"| {d['faces']} | {simplified} | {d['wrap']:.2f} ({d['wrap_faces']} faces) | "
                    f"{d['closest'] * 1e3:.0f} | {d['rest']:.3f} | {d['total']:.3f} | {ratio:.2f}x (<= "
                    f"{MAX_DENSE_RATIO:g}x: {verdict(ratio <= MAX_DENSE_RATIO)}) | {d['rss']:.0f} | closest vs brute "
                    f"force {d['closest_err']:.0e} of the diagonal, FPS farthest {d['fps_ok']}, completion "
                    f"non-increasing {d['comp_ok']} |")
    return rows


def wrap_stability_rows(params) -> list[str]:
    """Markdown rows: how far the wrap moves when its input moves a little. Per character, the
    source pose's wrap against the wrap of the same mesh with every vertex moved ``eps`` offsets
    in a random direction (alpha and offset fixed in mesh units), two-sided Hausdorff distance by
    STABILITY_SAMPLES area samples on each wrap and exact closest points on the other; the same
    input wrapped twice first (0: the wrap is deterministic)."""
    from datagen.wrap import wrap_mesh

    rows = []
    rng = np.random.default_rng(SEED)
    for label, c, poses, _ in load_inputs():
        skinner = Skinner(c, params.skinning)
        v = skinner.vertices(skinner.globals(one_pose(poses, 0)))[0]  # (v, 3)
        f = np.asarray(c.faces, np.int64)
        diag = float(np.linalg.norm(v.max(0) - v.min(0)))
        alpha, offset = params.alpha * diag, params.offset * diag

        def wrap(x):
            w = wrap_mesh(x, f, alpha, offset, relative=False)
            return np.asarray(w.vertices, np.float64), np.asarray(w.faces, np.int64)

        w0 = wrap(v)
        cells = []
        for eps in (0.0, *STABILITY_EPS):
            step = rng.normal(size=v.shape)
            step *= eps * offset / np.linalg.norm(step, axis=1, keepdims=True)
            w1 = wrap(v + step)
            h, h99 = hausdorff_offsets(w0, w1, offset, rng)
            cells.append(f"{h:.2f} ({h99:.2f}; {len(w1[1])} faces)")
        rows.append(f"| {label} | {len(w0[1])} | " + " | ".join(cells) + " |")
        print(rows[-1], flush=True)
    return rows


def main(argv: list[str]) -> int:
    quick = "--quick" in argv
    cpu = pin_one_core()
    params = PairParams()
    if "--dense-level" in argv:  # a child of dense_rows
        import json

        print(json.dumps(dense_level(int(argv[argv.index("--dense-level") + 1]), params)))
        return 0
    stage_rows, target_rows, hows, done = [], [], [], []
    for label, c, poses, how in load_inputs():  # the pipeline first: its RSS without the peers'
        a, b, src = bench_character(label, c, poses, how, params)
        stage_rows += a
        target_rows += b
        hows.append(f"{label}: {how}")
        done.append((label, c, src, poses))
    rates_md = rate_rows(params)
    pipeline_md = peer_pipeline_rows(params)
    dense_md = dense_rows(params) if XBOT.exists() and "--no-dense" not in argv else ["| (skipped) | | | | | | | | | | |"]
    stability_md = wrap_stability_rows(params)
    peers_md = [row for label, c, src, _ in done for row in peer_rows(label, c, src, params, quick)]
    outer_md = [outer_row(label, c, poses, params) for label, c, _, poses in done]
    real_md = realdata_rows(params) if XBOT.exists() else ["| (../shared/realdata absent) | | |"]
    load = os.getloadavg()
    body = "\n".join([
        f"One source + {N_TARGETS} targets per character, {params.n_points} points, {params.n_anchors} anchors, "
        f"{params.n_completion} completion, alpha {params.alpha}, offset {params.offset}, {params.skinning}; "
        f"pinned to CPU {cpu} with 1 BLAS/OpenMP thread; best of {REPS} after a warm-up (all stages from that "
        f"run). Poses: {'; '.join(hows)}. Load average at the end: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}.",
        "",
        "| character | stage | CPU ms (whole source, 4 targets) | CPU ms per pair |",
        "|---|---|---|---|",
        *stage_rows,
        "",
        "Source stages run once per source and are shared by its targets (per pair = / "
        f"{N_TARGETS}); `targets: target` is bone rigid motion, anchor transfer, normalization and "
        "the completion FPS. Character load and retargeting happen once per shard and are not counted.",
        "",
        "| character | target (issues 5, 19) | measured | target | verdict |",
        "|---|---|---|---|---|",
        *target_rows,
        "",
        "Targets per source (a manifest setting): CPU seconds per source of the wrap, per pair of everything "
        "else and of the shard write, and pairs/s/core with both (best of 2 after a warm-up):",
        "",
        "| character | targets per source | wrap s per source | everything but the wrap s per pair | "
        "shard write s per pair | pairs/s/core |",
        "|---|---|---|---|---|---|",
        *rates_md,
        "",
        "End to end against the peer pipelines (bench/pair_peer.py: the naive one with trimesh's closest "
        "points, the competent one with libigl's AABB closest points, otherwise the same: pymeshlab's wrap, "
        "trimesh sampling, fpsample, libigl's winding numbers for the outer targets, numpy's continuation, "
        "pyarrow's write), same character and poses, 4, 8 and 16 targets per source, one core, CPU seconds "
        f"incl. wrap and shard write, alternately (best of {PEER_REPS}); the peer's stage seconds for the "
        "whole source:",
        "",
        "| character | targets per source | peer | ours pairs/s | peer pairs/s (stage s) | ours vs peer | target | "
        "verdict | records |",
        "|---|---|---|---|---|---|---|---|---|",
        *pipeline_md,
        "",
        "Dense meshes: Xbot with every face split in four 0, 1, 2 times (same surface; skin weights of a "
        "new vertex the mean of its edge's), each level in a fresh process. From "
        f"{params.wrap_simplify_faces} faces (manifest geometry.wrap_simplify_faces) the wrap's input is the "
        "mesh simplified at its bind pose (`wrap.simplified_input`: half-edge collapses within a quarter "
        "offset, inside regions skinned alike; CPU s once per character, not counted per pair), posed by "
        "its own vertices: its two-sided distance to the posed mesh, and the distance of its wrap to the "
        "wrap of the full posed mesh (max, 99th percentile), in offsets, by "
        f"{STABILITY_SAMPLES} samples per mesh; the floor of the latter is the wrap's own instability "
        "(the table after this one). Then the wrap CPU s per source, closest points of the 32768 source "
        "samples (refit + query), CPU s per pair (4 targets), the ratio to the 49k-face level, peak RSS, "
        "and the exactness checks on the full-resolution mesh (correspondence, target sampling and "
        "completion use it, never the simplified input):",
        "",
        "| faces | wrap input faces (simplify s) | input vs posed mesh | wrap vs the full mesh's wrap | wrap s | "
        "closest points ms | everything but the wrap s per pair | everything s per pair (incl. wrap, write) | "
        "vs 49k faces | peak RSS MiB | exactness |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
        *dense_md,
        "",
        "How far the wrap moves when its input moves a little: the source pose's wrap against the wrap of the "
        "same mesh with every vertex moved the given distance in a random direction (alpha and offset fixed), "
        f"two-sided Hausdorff distance in offsets by {STABILITY_SAMPLES} samples per wrap (99th percentile; "
        "faces of the moved input's wrap). The wrap's facets are chords of about alpha (20 offsets) between "
        "vertices on the offset surface, and which chords the refinement picks changes with the input's last "
        "bits: no simplified input can keep two wraps within an offset of each other, since an input moved by "
        "1e-4 offsets does not.",
        "",
        "| character | wrap faces | same input | " + " | ".join(f"moved {e:g} offsets" for e in STABILITY_EPS) + " |",
        "|---|---|---|" + "---|" * len(STABILITY_EPS),
        *stability_md,
        "",
        "Peers on the same inputs (the best run's source wrap, posed meshes and wrap samples):",
        "",
        "| character | stage | ours (ms) | peer | peer (ms) | ours vs peer | target | exactness |",
        "|---|---|---|---|---|---|---|---|",
        *peers_md,
        "",
        "trimesh ties closest-point candidates within an absolute 1e-8, so its error rate depends on the "
        "units: these meshes are in metres as `load_character` returns them (Xbot 1.81 m); "
        "bench/pair_stages.py measures trimesh's own 1.8 cm load of Xbot. FPS exactness: every pick attains the "
        "float32 maximum distance to the picks before it (fpsample starts from its own index).",
        "",
        "Hidden inner surface (issue 16): `make_pair` CPU ms per pair with `target_surface = \"all\"` and "
        "`\"outer\"` (the default), timed alternately on the same source and targets (best of "
        f"{REPS} per target, mean over {N_TARGETS}); the bind-pose decision runs once per character per shard; "
        "hidden shares by the per-pose outer test (`outer.outer_mask`), all → outer. The machine is shared "
        "with other sessions: CPU times, and ratios from one script.",
        "",
        "| character | bind-pose hidden faces (once per character) | make_pair all (ms) | make_pair outer (ms) | "
        "added per pair (ms) | target points hidden | completion anchors hidden |",
        "|---|---|---|---|---|---|---|",
        *outer_md,
        "",
        "The Xbot pairs of `manifests/realdata.toml` (as a build makes them; hidden shares all → outer):",
        "",
        "| pair | target points hidden | completion anchors hidden |",
        "|---|---|---|",
        *real_md,
    ])
    write_section("pair", body, "python bench/pair.py" + (" --quick" if quick else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
