"""The audit report's decimation (its 3D views hold at most ``MAX_VIEW_FACES`` faces per mesh):
fast-simplification, a runtime dependency, against pymeshlab's quadric edge collapse (a dev
dependency, what the report used before), on the meshes the audit shows: the clean character and
its alpha wrap, for a procedural character and ../shared/realdata Xbot.glb when present.

Time: median of ``REPEAT`` runs. Error: symmetric Hausdorff distance between the decimated and
the original mesh and the mean distance (exact closest points from 50,000 area samples of each onto
the other), as fractions of the bounding-box diagonal.

Usage: ``python bench/decimate.py``
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench._results import write_section  # noqa: E402
from datagen.audit.report import MAX_VIEW_FACES  # noqa: E402
from datagen.geometry.correspond import MeshQuery  # noqa: E402
from datagen.geometry.sampling import sample_surface  # noqa: E402
from datagen.wrap import wrap_mesh  # noqa: E402

XBOT = Path(__file__).resolve().parents[2] / "shared" / "realdata" / "characters" / "Xbot.glb"
REPEAT = 3
SAMPLES = 50_000


def fast_simplification(v, f, target):
    import fast_simplification

    v2, f2 = fast_simplification.simplify(np.asarray(v, np.float32), np.asarray(f, np.int32), target_count=target)
    return np.asarray(v2, np.float64), np.asarray(f2)


def pymeshlab(v, f, target):
    import pymeshlab as ml

    ms = ml.MeshSet()
    ms.add_mesh(ml.Mesh(np.asarray(v, np.float64), np.asarray(f, np.int32)))
    ms.meshing_decimation_quadric_edge_collapse(targetfacenum=int(target), preservetopology=True, preservenormal=True)
    m = ms.current_mesh()
    return m.vertex_matrix(), m.face_matrix()


def distances(v1, f1, v2, f2) -> tuple[float, float]:
    """(symmetric Hausdorff, mean of both directions) between two meshes, from area samples."""
    rng = np.random.default_rng(0)
    d = [MeshQuery(vb, fb).closest(sample_surface(va, fa, SAMPLES, rng)[0])[3]
         for (va, fa), (vb, fb) in (((v1, f1), (v2, f2)), ((v2, f2), (v1, f1)))]
    return float(max(x.max() for x in d)), float(np.mean(np.concatenate(d)))


def bench_mesh(label, v, f):
    diag = float(np.linalg.norm(v.max(0) - v.min(0)))
    cells = []
    for fn in (fast_simplification, pymeshlab):
        times = []
        for _ in range(REPEAT):
            t0 = time.perf_counter()
            v2, f2 = fn(v, f, MAX_VIEW_FACES)
            times.append(time.perf_counter() - t0)
        h, mean = distances(v, f, v2, f2)
        cells.append((float(np.median(times)), len(f2), h / diag, mean / diag))
    (tf, nf, hf, mf), (tp, np_, hp, mp) = cells
    row = (f"| {label} | {len(f)} | {tf * 1e3:.0f} ms, {nf} faces, {hf:.2e} / {mf:.1e} | {tp * 1e3:.0f} ms, "
           f"{np_} faces, {hp:.2e} / {mp:.1e} | {tp / tf:.1f}x | {hf / hp:.2f} |")
    print(row, flush=True)
    return row


def main() -> int:
    from datagen.assets.procedural import generate_character

    chars = [("procedural proc_0", generate_character(0))]
    if XBOT.exists():
        from datagen.assets.loader import load_character

        chars.append(("Xbot.glb", load_character(XBOT)))
    rows = []
    for name, c in chars:
        w = wrap_mesh(c.vertices, c.faces)
        rows.append(bench_mesh(f"{name} clean", c.vertices, c.faces))
        if len(w.faces) > MAX_VIEW_FACES:
            rows.append(bench_mesh(f"{name} wrap", w.vertices, w.faces))
    if not XBOT.exists():
        rows.append("| Xbot.glb | (absent: ../shared/realdata not here) | | | | |")
    table = "\n".join([
        f"Decimation to {MAX_VIEW_FACES} faces for the audit report's 3D views (median of {REPEAT}; error = "
        f"symmetric Hausdorff / mean distance from {SAMPLES} samples each way, fractions of the bbox diagonal). "
        "The wraps at alpha 2 % have fewer faces than the limit and are shown as they are.",
        "",
        "| mesh | faces | fast-simplification | pymeshlab | fast-simplification speed-up | Hausdorff ratio fs / pymeshlab |",
        "|---|---:|---|---|---:|---:|",
        *rows])
    write_section("decimate", table, "python bench/decimate.py")
    return 0


if __name__ == "__main__":
    sys.exit(main())
