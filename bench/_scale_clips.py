"""The clip library at the paper's scale (issue 24): what loading and retargeting clips costs
per pair once the machine's clip cache and retarget cache are warm, against the rest of a pair.

Clips: 40 distinct files in a scratch folder, so that a content cache cannot collapse them:
20 BVH files derived from the ``../shared/realdata`` BVHs (the first value of the first frame
moved by ``(i + 1) * 1e-4``), and 20 copies of ``Samba_Dancing.fbx`` (a Mixamo download with
its skin and one take) that differ in their 16-byte ``FileId``; the copies are checked to list
and sample exactly as the original. Characters: Xbot.glb, Y_Bot.fbx, Soldier.glb, bitmoji.glb.
Pairs: 64 sources with 2 targets each (128 pairs, 192 clip uses: each clip used ~5 times), in 8
shards of 16 pairs laid out so that a clip's uses fall in different shards (no shard reuses
another's load). Each shard runs ``ShardInputs.pose`` for its sources and targets in a fresh
process with one BLAS thread (as a build's shard child does), timing the ``load_motion`` and
``retarget`` stages in CPU seconds of the process and its children (the FBX decoder runs in a
child process). Cold: all shards once with an empty ``$DATAGEN_CACHE``; warm: all shards again.
The rest of a pair: ``make_source`` (wrap included) over its 2 targets plus ``make_pair``, on 2
sources of the same plan (4 pairs), the paper's geometry (``manifests/realdata.toml``), same
clock. The machine may be shared: compare shares of one run, not absolute seconds.

    python bench/_scale_clips.py [--scratch DIR]
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "realdata"
CHARACTERS = ("Xbot.glb", "Y_Bot.fbx", "Soldier.glb", "bitmoji.glb")
SAMBA = "Samba_Dancing.fbx"
SAMBA_CLIP = "mixamo.com"
N_BVH = N_FBX = 20
SOURCES, TARGETS, PER_SHARD = 64, 2, 16  # pairs per shard
REST_SOURCES = 2  # sources (with their targets) timed for the rest of a pair
MAX_SHARE = 0.10  # target: load + retarget at most this share of the per-pair cost, warm
ISSUE_REST_S = 0.410 - 0.182  # the rest of a pair as issue 24 measured it (0.182 of 0.410 s was clips)
THREADS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def make_clips(folder: Path) -> tuple[list[Path], list[Path]]:
    """Write the 20 BVH and 20 FBX clips into ``folder`` -> (bvh paths, fbx paths)."""
    folder.mkdir(parents=True, exist_ok=True)
    sources = sorted((SHARED / "motions").glob("*.bvh"))
    bvhs = []
    for i in range(N_BVH):
        src = sources[i % len(sources)]
        text = src.read_text(encoding="latin-1")
        head = re.search(r"Frame\s+Time\s*:[^\n]*\n\s*", text)
        value = re.match(r"\S+", text[head.end():])
        moved = repr(float(value.group()) + (i + 1) * 1e-4)
        out = folder / f"clip{i:02d}_{src.name}"
        out.write_text(text[:head.end()] + moved + text[head.end() + value.end():], encoding="latin-1")
        bvhs.append(out)
    data = (SHARED / "characters" / SAMBA).read_bytes()
    at = data.index(b"FileIdR\x10\x00\x00\x00") + 11  # the 16 raw bytes of the FileId property
    fbxs = []
    for i in range(N_FBX):
        out = folder / f"samba{i:02d}.fbx"
        out.write_bytes(data[:at] + hashlib.sha256(f"copy {i}".encode()).digest()[:16] + data[at + 16:])
        fbxs.append(out)
    return bvhs, fbxs


def plan(bvhs: list[Path], fbxs: list[Path]) -> tuple[dict, dict, list[list[dict]]]:
    """(characters {id: path}, motions {id: path or path#clip}, shards [[SourceSpec dict]]):
    use ``u`` of the 192 takes clip ``u % 40``, so a shard's 24 uses are 24 distinct clips."""
    from datagen.assets.bvh import bvh_frame_count
    from datagen.plan import PairSpec, PoseRef, SourceSpec

    characters = {name: str(SHARED / "characters" / name) for name in CHARACTERS}
    motions = {p.stem: str(p) for p in bvhs} | {p.stem: f"{p}#{SAMBA_CLIP}" for p in fbxs}
    frames = {p.stem: bvh_frame_count(p) for p in bvhs} | {p.stem: samba_frames() for p in fbxs}
    ids = list(motions)
    shards: list[list[dict]] = [[] for _ in range(SOURCES * TARGETS // PER_SHARD)]
    for i in range(SOURCES):
        uses = [3 * i + j for j in range(1 + TARGETS)]
        poses = [PoseRef(ids[u % len(ids)], (37 * u + 11) % frames[ids[u % len(ids)]]) for u in uses]
        character = CHARACTERS[i % len(CHARACTERS)]
        pairs = [PairSpec(f"{character}|{poses[0]}|{t}|lbs|{j}", "train", character, poses[0], t, j)
                 for j, t in enumerate(poses[1:])]
        shards[i * TARGETS // PER_SHARD].append(SourceSpec("train", character, poses[0], pairs).to_dict())
    return characters, motions, shards


def samba_frames() -> int:
    from datagen.assets.clips import list_clips

    return dict(list_clips(SHARED / "characters" / SAMBA))[SAMBA_CLIP]


def cpu_clock() -> float:
    """CPU seconds of this process and its finished children."""
    import resource

    return sum(r.ru_utime + r.ru_stime for r in (resource.getrusage(resource.RUSAGE_SELF),
                                                  resource.getrusage(resource.RUSAGE_CHILDREN)))


PAIRS_CFG = {"finger_prob": 0.0, "twist_deg": 0.0}
MOTIONS_CFG = {"joint_map": {}, "root_translation": "drop", "fps": 0.0}


def shard_stages(task: dict) -> dict:
    """Child side: every pose of one shard through ``ShardInputs`` -> {stage: CPU seconds}."""
    import numpy as np

    from datagen.inputs import ShardInputs
    from datagen.pair import StageTimer
    from datagen.plan import SourceSpec

    sources = [SourceSpec.from_dict(d) for d in task["sources"]]
    timer = StageTimer(clock=cpu_clock)
    inputs = ShardInputs(sources, task["characters"], task["motions"], PAIRS_CFG, MOTIONS_CFG, timer=timer)
    rng = np.random.default_rng(0)
    for s in sources:
        inputs.pose(s.character, s.source, rng)
        for p in s.pairs:
            inputs.pose(s.character, p.target, rng)
    return {k: timer.seconds.get(k, 0.0) for k in ("load_motion", "retarget")}


def rest_per_pair(task: dict) -> float:
    """Child side: CPU seconds per pair of ``make_source`` / targets + ``make_pair`` on the
    task's sources (poses from the warm cache)."""
    import numpy as np

    from datagen.inputs import ShardInputs, pair_rng, source_rng
    from datagen.manifest import load_manifest
    from datagen.pair import PairParams, make_pair, make_source
    from datagen.plan import SourceSpec

    m = load_manifest(ROOT / "manifests" / "realdata.toml")
    params = PairParams.from_manifest(m.geometry, "lbs")
    sources = [SourceSpec.from_dict(d) for d in task["sources"]]
    inputs = ShardInputs(sources, task["characters"], task["motions"], PAIRS_CFG, MOTIONS_CFG)
    seconds, pairs = 0.0, 0
    for s in sources:
        skinner = inputs.skinner(s.character, "lbs")
        rng = source_rng(0, "train", s.source_id)
        pose = inputs.pose(s.character, s.source, rng)
        t = cpu_clock()
        src = make_source(skinner, pose, params, rng)
        seconds += cpu_clock() - t
        for p in s.pairs:
            rng = pair_rng(0, p.pair_id)
            pose = inputs.pose(s.character, p.target, rng)
            t = cpu_clock()
            make_pair(skinner, src, pose, params, rng, p.record_ids())
            seconds += cpu_clock() - t
            pairs += 1
    return seconds / max(pairs, 1)


def run_child(mode: str, task: dict, cache_dir: Path) -> object:
    """Run this script's ``--child MODE`` on ``task`` in a fresh process (one BLAS thread,
    ``DATAGEN_CACHE=cache_dir``) -> its JSON answer."""
    with tempfile.NamedTemporaryFile("w", suffix=".json", delete=False) as f:
        json.dump(task, f)
    env = dict(os.environ, DATAGEN_CACHE=str(cache_dir), **{v: "1" for v in THREADS})
    try:
        out = subprocess.run([sys.executable, __file__, "--child", mode, f.name], env=env, capture_output=True,
                             text=True, check=False)
    finally:
        os.unlink(f.name)
    if out.returncode != 0:
        raise RuntimeError(f"bench child {mode} failed: {out.stderr.strip()[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


@contextlib.contextmanager
def cache_at(folder: Path):
    """``$DATAGEN_CACHE`` set to ``folder`` in this process for the block."""
    old = os.environ.get("DATAGEN_CACHE")
    os.environ["DATAGEN_CACHE"] = str(folder)
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("DATAGEN_CACHE")
        else:
            os.environ["DATAGEN_CACHE"] = old


def verify_copies(fbxs: list[Path]) -> str:
    """Each FBX copy (after the passes: from the cache) lists and samples as the original."""
    import numpy as np

    from datagen import cache
    from datagen.assets.clip_cache import load_samples
    from datagen.assets.clips import list_clips

    original = SHARED / "characters" / SAMBA
    listing = list_clips(original)
    ref = load_samples(original, SAMBA_CLIP, [0, 100])
    digests = {cache.file_digest(p) for p in fbxs} | {cache.file_digest(original)}
    same = all(list_clips(p) == listing and np.array_equal(load_samples(p, SAMBA_CLIP, [0, 100]).world, ref.world)
               for p in fbxs)
    if len(digests) != len(fbxs) + 1 or not same:
        raise RuntimeError(f"the FBX copies are not distinct clips of {SAMBA} ({len(digests)} digests, same={same})")
    return f"{len(fbxs)} copies, {len(digests)} distinct digests, listing and samples equal to {SAMBA}'s"


def rows(scratch: Path) -> list[str]:
    """Markdown rows ``| what | value | target | verdict |`` of the clip library benchmark."""
    if not SHARED.is_dir():
        return [f"| clip library (issue 24) | {SHARED} is absent | - | - |"]
    scratch = Path(scratch)
    cache_dir = scratch / "cache"  # the shards' machine cache, empty before the cold pass
    shutil.rmtree(cache_dir, ignore_errors=True)
    bvhs, fbxs = make_clips(scratch / "clips")
    with cache_at(scratch / "cache-plan"):  # the original Samba's listing, out of the shards' cache
        characters, motions, shards = plan(bvhs, fbxs)
    n_pairs = SOURCES * TARGETS
    passes = {}
    for name in ("cold", "warm"):
        stages = [run_child("shard", {"sources": s, "characters": characters, "motions": motions}, cache_dir)
                  for s in shards]
        passes[name] = {k: sum(st[k] for st in stages) / n_pairs for k in ("load_motion", "retarget")}
    with cache_at(cache_dir):
        checked = verify_copies(fbxs)
    rest = run_child("rest", {"sources": shards[0][:REST_SOURCES], "characters": characters, "motions": motions},
                     cache_dir)
    uses = SOURCES * (1 + TARGETS) / (N_BVH + N_FBX)
    out = []
    for name, st in passes.items():
        cost = st["load_motion"] + st["retarget"]
        share, issue_share = cost / (cost + rest), cost / (cost + ISSUE_REST_S)
        target = f"<= {MAX_SHARE:.0%}" if name == "warm" else "-"
        verdict = ("**met**" if max(share, issue_share) <= MAX_SHARE else "**MISSED**") if name == "warm" else "-"
        out.append(f"| clip library, {name} cache ({N_BVH} BVH + {N_FBX} Mixamo FBX clips, {n_pairs} pairs in "
                   f"{len(shards)} shards, {uses:.1f} uses per clip, each in another shard): load + retarget per "
                   f"pair | {cost * 1e3:.1f} ms (load {st['load_motion'] * 1e3:.1f}, retarget "
                   f"{st['retarget'] * 1e3:.1f}) = {share:.1%} of the per-pair cost ({issue_share:.1%} with the "
                   f"issue's {ISSUE_REST_S:.3f} s rest) | {target} | {verdict} |")
    out.append(f"| clip library: rest of a pair (make_source / {TARGETS} targets + make_pair, "
               f"{REST_SOURCES * TARGETS} pairs) | {rest:.3f} s | - | - |")
    out.append(f"| clip library: FBX copies | {checked} | distinct, same clip | **met** |")
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scratch", type=Path, help="working folder (default: a temporary one)")
    ap.add_argument("--child", nargs=2, metavar=("MODE", "TASK"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    sys.path.insert(0, str(ROOT))
    if args.child:
        mode, task = args.child
        fn = {"shard": shard_stages, "rest": rest_per_pair}[mode]
        print(json.dumps(fn(json.loads(Path(task).read_text()))))
        return 0
    with tempfile.TemporaryDirectory(prefix="bench-clips-") as tmp:
        table = rows(args.scratch or Path(tmp))
    print("\n".join(["| what | value | target | verdict |", "|---|---|---|---|", *table]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
