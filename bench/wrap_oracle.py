"""The wrap's oracle: the project's BVH oracle (``oracle="bvh"``, the default) against CGAL's own
(``"aabb"``) on many distinct characters, and the audit statistics of their wraps against the
wrap-stability floor.

Characters: the demo's procedural ones (``generate_character(0..3)``) and every character of
../shared/realdata that loads, each posed by ``bench/pair.py``'s seeded limb rotations. Per
character, one process, wraps at alpha 2 % and offset 0.1 % of the posed mesh's diagonal:

- wrap CPU seconds with each oracle (best of 2, alternating) and how often the two answered
  differently (``cgal_wrap.oracle_agreement``: intersection tests must never differ);
- the source audit (``audit.metrics.audit_source``, tau = 5 offsets) of both wraps: fused area,
  bridged area, wrap volume;
- the floor: the same statistics of CGAL's wrap of the input moved by 1e-4 offsets (a random
  direction per vertex, FLOOR_SEEDS seeds), the largest difference to CGAL's wrap of the unmoved input.
  The wrap's chords change with the input's last bits (bench/pair.py's stability rows), so no
  oracle can agree with CGAL's more closely than that.

Usage: ``python bench/wrap_oracle.py``
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from _results import write_section  # noqa: E402

REALDATA = HERE.parents[1] / "shared" / "realdata" / "characters"
ALPHA, OFFSET = 0.02, 0.001
FLOOR_EPS, FLOOR_SEEDS = 1e-4, 8
STATS = (("fused_area_cm2", "fused cm²"), ("bridged_area_cm2", "bridged cm²"), ("wrap_volume_l", "volume l"))


def characters():
    from datagen.assets.loader import load_character
    from datagen.assets.procedural import generate_character

    for i in range(4):
        yield generate_character(i)
    if REALDATA.exists():
        for path in sorted(REALDATA.iterdir()):
            if path.suffix.lower() not in (".glb", ".gltf", ".fbx", ".vrm"):
                continue
            try:
                yield load_character(path)
            except Exception as e:  # noqa: BLE001 - a real file the loader refuses is reported, not fatal
                print(f"skipped {path.name}: {type(e).__name__}: {e}", flush=True)


def cpu_seconds(fn):
    t0 = time.process_time()
    out = fn()
    return time.process_time() - t0, out


def row(c) -> tuple[str, float, float, bool]:
    import cgal_wrap
    from datagen.audit import metrics as M
    from datagen.pair import Skinner
    from pair import bent_poses

    sk = Skinner(c, "lbs")
    v = sk.vertices(sk.globals(bent_poses(c, 1, 0)))[0]
    f = np.asarray(c.faces, np.int64)
    diag = float(np.linalg.norm(v.max(0) - v.min(0)))
    outer = bool(sk.hidden_faces().any())
    tau = M.audit_tau(v, OFFSET)

    def wrap(x, oracle):
        return cgal_wrap.alpha_wrap(x, f, ALPHA * diag, OFFSET * diag, relative=False, oracle=oracle)

    def stats(w):
        m = M.audit_source(v, f, w[0], w[1], c.skin_joints, c.skin_weights, c.parents, c.joint_names, tau,
                           c.unit_meters, outer).metrics
        return np.array([m[k] for k, _ in STATS])

    times = {"aabb": [], "bvh": []}
    for _ in range(2):
        for oracle in times:
            s, w = cpu_seconds(lambda: wrap(v, oracle))
            times[oracle].append(s)
            if oracle == "aabb":
                w_aabb = w
            else:
                w_bvh = w
    agree = cgal_wrap.oracle_agreement(v, f, ALPHA * diag, OFFSET * diag, relative=False)
    a, b = stats(w_aabb), stats(w_bvh)
    rng = np.random.default_rng(0)
    floor = np.zeros(len(STATS))
    for _ in range(FLOOR_SEEDS):
        step = rng.normal(size=v.shape)
        step *= FLOOR_EPS * OFFSET * diag / np.linalg.norm(step, axis=1, keepdims=True)
        floor = np.maximum(floor, np.abs(stats(wrap(v + step, "aabb")) - a))
    within = bool(np.all(np.abs(b - a) <= floor + 1e-9 * np.abs(a)))
    t_a, t_b = min(times["aabb"]), min(times["bvh"])
    cells = " | ".join(f"{x:.1f} / {y:.1f} ({abs(y - x):.1f}; {fl:.1f})" for x, y, fl in zip(a, b, floor))
    differ = agree["cells_differ"] + agree["balls_differ"]
    line = (f"| {c.name} | {len(f)} | {len(w_aabb[1])} / {len(w_bvh[1])} | {t_a:.3f} | {t_b:.3f} | {t_b / t_a:.2f}x | "
            f"{agree['cells'] + agree['balls']} / {differ} | {cells} | {'yes' if within else '**no**'} |")
    return line, t_a, t_b, within and differ == 0


def main() -> int:
    rows, total_a, total_b, ok = [], 0.0, 0.0, 0
    for c in characters():
        line, t_a, t_b, good = row(c)
        rows.append(line)
        total_a, total_b, ok = total_a + t_a, total_b + t_b, ok + good
        print(line, flush=True)
    body = "\n".join([
        "The wrap's two oracles on every character (the demo's procedural ones and each loadable real "
        "one, posed by seeded limb rotations), alpha 0.02 and offset 0.001 of the posed diagonal: wrap CPU "
        "seconds (best of 2, alternating), intersection queries of a wrap and how many the two answered "
        "differently, and the source audit (tau = 5 offsets) of each wrap: CGAL's oracle / ours (their "
        f"difference; the floor: the largest difference when CGAL's wrap's input moves {FLOOR_EPS:g} offsets, "
        f"{FLOOR_SEEDS} seeds).",
        "",
        "| character | faces | wrap faces (aabb / bvh) | aabb s | bvh s | bvh / aabb | queries / differing | "
        + " | ".join(f"{label} (diff; floor)" for _, label in STATS) + " | within the floor |",
        "|---|---:|---|---:|---:|---:|---|" + "---|" * len(STATS) + "---|",
        *rows,
        "",
        f"All {len(rows)} characters: wrap CPU s {total_a:.2f} (aabb) vs {total_b:.2f} (bvh) = "
        f"{total_b / total_a:.2f}x; {ok} of {len(rows)} with no differing answer and every statistic within the floor.",
    ])
    write_section("wrap oracle", body, "python bench/wrap_oracle.py")
    return 0


if __name__ == "__main__":
    sys.exit(main())
