"""Planning at the paper's scale: ``datagen plan`` on 10,000 characters x 20,000 BVH clips.

The bench makes its own symlink farm: 10,000 character links (to one real or procedural GLB;
``plan`` reads no character file) and 20,000 BVH links with random names, round-robin over the
real clips of ``../shared/realdata/motions`` (else the procedural ones), so every clip's header
is opened and read. The manifest is ``manifests/train.toml`` (3 clips per character, 8 random frames
per clip, 4 targets: ~1M pairs). Each plan runs in a fresh process (``datagen
plan``, then ``--list``); wall time and the process's peak RSS (VmHWM) are reported.

Growth: the same farm with 1 % more characters and clips (new random names, anywhere in the
sorted order), planned in one process: pair ids kept and shards unchanged (same name, same pairs).

Usage: ``python bench/_scale_plan.py [--chars N --clips M]``; ``rows(scratch)`` for bench/scale.py.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
REALDATA = ROOT.parent / "shared" / "realdata"
PEAK_SCRIPT = """
import sys
from datagen.cli import main
rc = main(sys.argv[1:])
hwm = [l for l in open("/proc/self/status") if l.startswith("VmHWM")][0].split()[1]
print("VMHWM_KB", hwm, rc)
"""
GROWTH_SCRIPT = """
import json, sys
from datagen.manifest import load_manifest
from datagen.plan import make_plan
old, new = (make_plan(load_manifest(p)) for p in sys.argv[1:3])
a, b = {p.pair_id for p in old.pairs()}, {p.pair_id for p in new.pairs()}
shards = {sh.name: sh.pair_ids for sh in new.shards}
same = sum(shards.get(sh.name) == sh.pair_ids for sh in old.shards)
print(json.dumps({"pairs": len(a), "kept": len(a & b) / len(a), "shards": len(old.shards),
                  "same": same / len(old.shards)}))
"""


def farm(root: Path, n_chars: int, n_clips: int, grow: float = 0.0, seed: int = 0) -> Path:
    """``root/chars/*.glb`` and ``root/motions/*.bvh`` links with random names (``grow``: that
    fraction more of each, the first names the same as without it)."""
    clips = sorted((REALDATA / "motions").glob("*.bvh")) if REALDATA.is_dir() else []
    character = REALDATA / "characters" / "Xbot.glb"
    if not clips:
        from datagen.assets.procedural import write_assets

        write_assets(root / "proc", 1, 0)
        clips = sorted((root / "proc" / "motions").glob("*.bvh"))
        character = root / "proc" / "characters" / "proc_0.glb"
    rng = np.random.default_rng(seed)
    names = {"chars": rng.integers(0, 2**63, n_chars), "motions": rng.integers(0, 2**63, n_clips)}
    more = {"chars": rng.integers(0, 2**63, int(n_chars * grow)), "motions": rng.integers(0, 2**63, int(n_clips * grow))}
    for sub in ("chars", "motions"):
        (root / sub).mkdir(parents=True, exist_ok=True)
        for i, x in enumerate(np.concatenate([names[sub], more[sub]])):
            src = character if sub == "chars" else clips[i % len(clips)]
            os.symlink(src, root / sub / f"{x:016x}{src.suffix}")
    text = (ROOT / "manifests" / "train.toml").read_text()
    text = text.replace('globs = ["../data/mixamo/characters/*.fbx", "../data/humanrig/**/*.glb"]',
                        f'globs = ["{root}/chars/*.glb"]')
    text = text.replace('globs = ["../data/motions/**/*.bvh", "../data/motions/**/*.fbx"]',
                        f'globs = ["{root}/motions/*.bvh"]')
    (root / "m.toml").write_text(text)
    return root / "m.toml"


def timed_plan(manifest: Path, env: dict, *extra: str) -> tuple[float, float, str]:
    """(wall s, peak RSS MiB, stdout) of ``datagen plan MANIFEST *extra`` in a fresh process."""
    t = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", PEAK_SCRIPT, "plan", str(manifest), *extra], env=env,
                         capture_output=True, text=True, check=True).stdout
    wall = time.perf_counter() - t
    kb = int(out.split("VMHWM_KB")[1].split()[0])
    return wall, kb / 1024, out


def rows(scratch: Path, n_chars: int = 10_000, n_clips: int = 20_000) -> list[str]:
    env = dict(os.environ, DATAGEN_CACHE=str(scratch / "cache"))
    t = time.perf_counter()
    manifest = farm(scratch / "farm", n_chars, n_clips)
    made = time.perf_counter() - t
    wall, rss, out = timed_plan(manifest, env)
    pairs = int(out.split("total: ")[1].split()[0])
    wall_l, rss_l, _ = timed_plan(manifest, env, "--list", str(scratch / "pairs.parquet"))
    grown = farm(scratch / "grown", n_chars, n_clips, grow=0.01)
    g = json.loads(subprocess.run([sys.executable, "-c", GROWTH_SCRIPT, str(manifest), str(grown)], env=env,
                                  capture_output=True, text=True, check=True).stdout)
    ok = lambda b: "met" if b else "missed"  # noqa: E731
    size = f"{n_chars:,} characters x {n_clips:,} BVH clips"
    return [
        f"| plan, {size} -> {pairs:,} pairs (farm made in {made:.0f} s) | {wall:.1f} s wall, {rss:.0f} MiB peak "
        f"| <= 60 s, <= 1024 MiB | {ok(wall <= 60 and rss <= 1024)} |",
        f"| plan --list of the same ({(scratch / 'pairs.parquet').stat().st_size / 2**20:.0f} MiB Parquet) "
        f"| {wall_l:.1f} s wall, {rss_l:.0f} MiB peak | - | - |",
        f"| growth: 1 % more characters and clips, {g['pairs']:,} pairs in {g['shards']:,} shards "
        f"| {100 * g['kept']:.2f} % pair ids kept, {100 * g['same']:.2f} % shards unchanged | >= 98 %, >= 95 % "
        f"| {ok(g['kept'] >= 0.98 and g['same'] >= 0.95)} |",
    ]


def estimate_rows(scratch: Path) -> list[str]:
    """``datagen plan``'s bytes estimate against what a build of the same manifest writes:
    ``manifests/realdata.toml`` when ``../shared/realdata`` is there, else the demo."""
    from datagen.manifest import load_manifest
    from datagen.plan import make_plan
    from datagen.plan.cli import estimate_pair_bytes

    manifest = ROOT / "manifests" / ("realdata.toml" if REALDATA.is_dir() else "demo.toml")
    env = dict(os.environ, DATAGEN_CACHE=str(scratch / "cache"))
    out = scratch / "estimate"
    subprocess.run([sys.executable, "-m", "datagen.cli", "build", str(manifest), "--out", str(out), "--jobs", "2",
                    "--quiet"], env=env, check=True, capture_output=True)
    os.environ["DATAGEN_CACHE"] = env["DATAGEN_CACHE"]
    m = load_manifest(manifest)
    plan = make_plan(m)
    want = sum(sh.n_pairs * estimate_pair_bytes(m.geometry, m.eval_for(sh.split)) for sh in plan.shards)
    index = json.loads((out / "index.json").read_text())
    got = sum(s["bytes"] for s in index["shards"])
    err = want / got - 1
    return [f"| bytes estimate of `datagen plan` vs a build of {manifest.name} ({index['rows']} pairs) "
            f"| {want / 2**20:.1f} vs {got / 2**20:.1f} MiB ({err:+.1%}) | within 10 % "
            f"| {'met' if abs(err) <= 0.10 else 'missed'} |"]


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--chars", type=int, default=10_000)
    ap.add_argument("--clips", type=int, default=20_000)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        print("\n".join(rows(Path(tmp), args.chars, args.clips)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
