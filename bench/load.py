"""Loader speed, side by side: full character load vs trimesh's mesh-only load, FBX load, BVH
parse + FK vs the ``bvh`` PyPI package's parse alone. Writes the "load" section of RESULTS.md.

    python bench/load.py [--repeat 5]
"""

from __future__ import annotations

import argparse
import importlib.util
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from _results import write_section  # noqa: E402

from datagen.assets.loader import load_character  # noqa: E402

SHARED = ROOT.parent / "shared" / "realdata"


def timed(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def alternate(fns: dict, repeat: int) -> dict[str, float]:
    """Median seconds of each callable, run in alternation (one warm-up round first)."""
    for fn in fns.values():
        fn()
    times = {k: [] for k in fns}
    for _ in range(repeat):
        for k, fn in fns.items():
            times[k].append(timed(fn))
    return {k: statistics.median(v) for k, v in times.items()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    if not SHARED.is_dir():
        print(f"{SHARED} is absent: nothing to benchmark", file=sys.stderr)
        return 1
    import trimesh

    rows = ["| what | ours | reference | ratio |", "|---|---|---|---|"]
    xbot = SHARED / "characters" / "Xbot.glb"
    t = alternate({"ours": lambda: load_character(xbot),
                   "trimesh": lambda: trimesh.load(str(xbot), force="mesh")}, args.repeat)
    rows.append(f"| Xbot.glb full load (mesh + skeleton + skin) vs `trimesh.load(force='mesh')` (mesh only) | "
                f"{t['ours'] * 1e3:.1f} ms | {t['trimesh'] * 1e3:.1f} ms | {t['ours'] / t['trimesh']:.2f}x "
                f"(target <= 2x) |")

    ybot = SHARED / "characters" / "Y_Bot.fbx"
    t = alternate({"fbx": lambda: load_character(ybot)}, args.repeat)
    rows.append(f"| Y_Bot.fbx full load (ufbx in a child process, incl. its start) | {t['fbx'] * 1e3:.0f} ms | - | - |")

    if importlib.util.find_spec("datagen.assets.bvh") is not None:
        from bvh import Bvh

        from datagen.assets.bvh import global_positions, read_bvh
        clips = sorted((SHARED / "motions").glob("*.bvh"), key=lambda p: p.stat().st_size)[-2:]
        for clip in clips:
            mb = clip.stat().st_size / 1e6
            t = alternate({"ours": lambda: global_positions(read_bvh(clip)),
                           "bvh": lambda: Bvh(clip.read_text())}, args.repeat)
            rows.append(f"| {clip.name} ({mb:.2f} MB): parse + FK vs `bvh` parse alone | "
                        f"{mb / t['ours']:.1f} MB/s | {mb / t['bvh']:.1f} MB/s | "
                        f"{t['bvh'] / t['ours']:.1f}x faster (target >= 2x) |")
    else:
        rows.append("| BVH parse + FK | datagen.assets.bvh not available | - | - |")
    body = "\n".join(rows) + f"\n\nMedian of {args.repeat} alternating runs after one warm-up run each."
    write_section("load", body, "python bench/load.py")
    return 0


if __name__ == "__main__":
    sys.exit(main())
