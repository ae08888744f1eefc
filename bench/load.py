"""Loader speed, side by side: full character load vs trimesh's mesh-only load, FBX load, BVH
parse + FK vs the ``bvh`` PyPI package's parse alone, animation clips (FBX take load +
evaluation, glTF animation sampling) per frame against the BVH path (parse + FK per frame), and
a Mixamo FBX download (Samba_Dancing.fbx) through the machine's clip cache, cold and warm.
Writes the "load" section of RESULTS.md.

    python bench/load.py [--repeat 5]
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import resource
import statistics
import sys
import tempfile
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


def alternate(fns: dict, repeat: int, clock=None) -> dict:
    """Median seconds of each callable by ``clock`` (default ``timed``), run in alternation (one
    warm-up round first)."""
    clock = clock or timed
    for fn in fns.values():
        fn()
    times = {k: [] for k in fns}
    for _ in range(repeat):
        for k, fn in fns.items():
            times[k].append(clock(fn))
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
    clip_rows = clip_sampling(args.repeat) + "\n\n" + clip_cache(args.repeat)
    body = "\n".join(rows) + f"\n\nMedian of {args.repeat} alternating runs after one warm-up run each.\n\n" + clip_rows
    write_section("load", body, "python bench/load.py")
    return 0


def cpu_seconds(fn) -> float:
    """CPU seconds (user + system, this process and its finished child processes) of one call."""
    def now() -> float:
        return sum(r.ru_utime + r.ru_stime for r in (resource.getrusage(resource.RUSAGE_SELF),
                                                     resource.getrusage(resource.RUSAGE_CHILDREN)))
    t = now()
    fn()
    return now() - t


def clip_sampling(repeat: int) -> str:
    """Per-frame cost of FBX takes and glTF animations vs the BVH path, in CPU time (children
    included: the FBX child process), medians of alternating runs."""
    from datagen.assets.bvh import global_transforms, read_bvh
    from datagen.assets.clips import find_clip, read_clip_file, sample_clip

    chars, motions = SHARED / "characters", SHARED / "motions"
    cases = []  # (label, path, clip, frames, joints, fixed fn, all-frames fn)
    for name, clip, fps in (("Samba_Dancing.fbx", "mixamo.com", 0), ("Xbot.glb", "idle", 300)):
        path = chars / name
        f = read_clip_file(path)
        n, k = find_clip(f.clips, clip, path).n_frames(fps), len(f.joint_names)
        cases.append((f"{name}#{clip}", n, k, lambda p=path, c=clip: sample_clip(p, c, frames=[0]),
                      lambda p=path, c=clip, n=n, r=fps: sample_clip(p, c, frames=list(range(n)), fps=r)))
    for name in ("mixamo_test_freebvh.bvh", "cmu_01_01.bvh"):
        path = motions / name
        m = read_bvh(path)
        cases.append((name, m.n_frames, m.n_joints, None, lambda p=path: global_transforms(read_bvh(p))))
    fns = {}
    for label, n, k, one, every in cases:
        if one is not None:
            fns[label, "one"] = one
        fns[label, "all"] = every
    med = alternate(fns, repeat, cpu_seconds)
    rows = ["| clip | frames x joints | fixed cost (load, one frame) | per frame | per joint-frame | "
            "per joint-frame vs BVH (cmu_01_01.bvh) |", "|---|---|---|---|---|---|"]
    per = {}
    for label, n, k, one, _ in cases:
        fixed = med[label, "one"] if one is not None else 0.0
        per[label] = (med[label, "all"] - fixed) / max(n - (one is not None), 1)
    ref = per["cmu_01_01.bvh"] / [c[2] for c in cases if c[0] == "cmu_01_01.bvh"][0]
    for label, n, k, one, _ in cases:
        what = "sample_clip (ufbx evaluate_scene in the child)" if label.endswith("mixamo.com") else (
            "sample_clip (own glTF decoder)" if "#" in label else "read_bvh + FK (parse included)")
        fixed = f"{med[label, 'one'] * 1e3:.0f} ms" if one is not None else "- (all in the per-frame cost)"
        rows.append(f"| {label}: {what} | {n} x {k} | {fixed} | {per[label] * 1e6:.0f} us | "
                    f"{per[label] / k * 1e6:.2f} us | {per[label] / k / ref:.1f}x |")
    return ("Animation clips, CPU seconds (this process and its children), median of "
            f"{repeat} alternating runs; per frame = (all frames - one frame) / (frames - 1), BVH: "
            "parse + FK of the whole file / frames. Xbot's idle is sampled at 300 fps (751 frames) so "
            "that its per-frame cost stands out of the file parse. The machine is shared by other "
            "sessions: compare ratios, not absolute times.\n\n" + "\n".join(rows))


def clip_cache(repeat: int) -> str:
    """Samba_Dancing.fbx (a Mixamo download: skin and one take) through the clip cache
    (``clip_cache.load_samples``): cold (an empty cache: the listing and all the take's frames
    decoded in one ufbx child, stored in blocks) and warm (the frames from their blocks), against
    ``sample_clip`` of the same frames without the cache; CPU seconds (children included),
    medians of alternating runs."""
    from datagen import cache
    from datagen.assets.clip_cache import load_samples
    from datagen.assets.clips import sample_clip

    path, clip = SHARED / "characters" / "Samba_Dancing.fbx", "mixamo.com"
    frames = [0, 100, 200, 300, 400]
    old = os.environ.get(cache.CACHE_ENV)
    with tempfile.TemporaryDirectory(prefix="bench-clip-cache-") as tmp:
        def cold():
            os.environ[cache.CACHE_ENV] = tempfile.mkdtemp(dir=tmp)  # warm() then reads this one
            cache._DIGESTS.clear()  # a fresh machine has not hashed the file either
            load_samples(path, clip, frames)

        try:
            med = alternate({"cold": cold, "warm": lambda: load_samples(path, clip, frames),
                             "uncached": lambda: sample_clip(path, clip, frames=frames)}, repeat, cpu_seconds)
        finally:
            if old is None:
                os.environ.pop(cache.CACHE_ENV, None)
            else:
                os.environ[cache.CACHE_ENV] = old
    rows = ["| Samba_Dancing.fbx#mixamo.com, 5 frames | CPU ms | vs sample_clip without the cache |", "|---|---|---|"]
    for name, what in (("cold", "clip cache cold (empty: listing + the whole take decoded and stored)"),
                       ("warm", "clip cache warm (frames from the cached blocks)"),
                       ("uncached", "sample_clip, no cache (ufbx child per call)")):
        rows.append(f"| {what} | {med[name] * 1e3:.1f} | {med[name] / med['uncached']:.2f}x |")
    return (f"A Mixamo FBX download through the machine's clip cache, CPU seconds (children included), median of "
            f"{repeat} alternating runs.\n\n" + "\n".join(rows))


if __name__ == "__main__":
    sys.exit(main())
