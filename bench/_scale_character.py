"""The character cache at the paper's scale (issue 24): what a shard costs per pair for a 49k-face
and a 786k-face character, first build (cold cache) and second build (warm cache).

Characters: Xbot.glb from ../shared/realdata (49112 faces) and Xbot with every face split in four
twice (785792 faces; ``bench.pair_peer.subdivided``, the dense mesh of bench/pair.py), written as a
GLB into the scratch folder so that it is loaded like any asset. Each is the only character of a
manifest with ``mixamo_test_freebvh.bvh``: 2 sources x 4 targets = one shard of 8 pairs, the
paper's geometry. Each build is ``datagen build MANIFEST --out FRESH --jobs 1`` (in this process:
its only child processes are the shard builders, fresh interpreters as in every build) with
``DATAGEN_CACHE`` a fresh folder for the first build and the same folder for the second; one BLAS /
OpenMP thread. The cost of a shard is the CPU seconds of its builder process (``RUSAGE_CHILDREN``:
interpreter start, imports, loads, per-character work, pairs, the write), divided by its 8 pairs;
best of ``REPS`` repetitions (the two characters alternately, each a first and a second build
with a fresh cache). Every build of a character must write the same bytes. Also, in this process,
what a warm shard still does per character: build the skinning operator (not cached) and make the
closest-point hierarchy from its cached structure (``MeshQuery(..., structure)``; a cold shard
builds it).

``rows(scratch)`` returns the markdown rows ``| what | value | target | verdict |`` (bench/scale.py
puts them in its section); ``python bench/_scale_character.py`` prints them.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.pair import CLIP, XBOT  # noqa: E402
from bench.pair_peer import subdivided  # noqa: E402

DENSE_LEVEL = 2  # Xbot's faces split in four this many times: 786k faces
REPS = 3
PAIRS = 8  # 2 sources x 4 targets, one shard
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
MAX_STEADY_RATIO = 2.0  # target (issue 24): 786k faces per pair <= 2x the 49k ones, second build

MANIFEST = """
[dataset]
name = "scale-character"
seed = 0
[characters]
globs = [{character!r}]
[motions]
globs = [{clip!r}]
[pairs]
targets_per_source = 4
source_frames = {{ mode = "stride", count = 2, stride = 30, start = 10 }}
[shards]
pairs_per_shard = {pairs}
"""


def write_glb(c, path: Path) -> Path:
    """Write character ``c`` as a GLB (``gltf_write.encode_skinned_glb``): joints' local TRS from
    its bind pose, so the file loads back at the same bind pose (float32 positions)."""
    from datagen.assets.gltf_write import encode_skinned_glb
    from datagen.assets.procedural import vertex_normals
    from datagen.geometry.transforms import matrix_to_trs

    parents = np.asarray(c.parents)
    local = np.array(c.bind_global, dtype=np.float64)  # (k, 4, 4): roots keep their world transform
    child = parents >= 0
    local[child] = np.linalg.solve(c.bind_global[parents[child]], c.bind_global[child])
    t, q, s = matrix_to_trs(local)
    path.write_bytes(encode_skinned_glb(
        vertices=c.vertices, normals=vertex_normals(c.vertices, c.faces), faces=c.faces, joint_names=c.joint_names,
        parents=parents, translations=t, rotations=q, scales=s, inverse_bind=c.inverse_bind,
        skin_joints=c.skin_joints, skin_weights=c.skin_weights, mesh_name=path.stem))
    return path


def children_cpu() -> float:
    """CPU seconds (user + system) of this process's finished child processes so far."""
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def shard_digests(out: Path) -> dict[str, str]:
    """sha256 of every shard file of a build output, by path inside it."""
    return {p.relative_to(out).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(out.rglob("shard-*.parquet"))}


def build_cost(manifest: Path, out: Path, cache_dir: Path) -> tuple[float, dict[str, str]]:
    """``datagen build manifest --out out --jobs 1`` with ``DATAGEN_CACHE=cache_dir`` and one
    BLAS/OpenMP thread: (CPU seconds of its shard builders, shard digests). Its summary (stderr)
    is kept out of the output; RuntimeError with its end when the build fails."""
    from datagen.cli import main as cli

    saved = {v: os.environ.get(v) for v in ("DATAGEN_CACHE", *THREAD_VARS)}
    os.environ.update({"DATAGEN_CACHE": str(cache_dir), **{v: "1" for v in THREAD_VARS}})
    log = io.StringIO()
    try:
        before = children_cpu()
        with contextlib.redirect_stderr(log):
            code = cli(["build", str(manifest), "--out", str(out), "--jobs", "1", "--quiet"])
        cpu = children_cpu() - before
    finally:
        for v, old in saved.items():
            if old is None:
                os.environ.pop(v, None)
            else:
                os.environ[v] = old
    if code != 0:
        raise RuntimeError(f"datagen build {manifest} --out {out}: exit status {code}: {log.getvalue()[-2000:]}")
    digests = shard_digests(out)
    if len(digests) != 1:
        raise RuntimeError(f"{manifest}: {len(digests)} shards built, expected one of {PAIRS} pairs")
    return cpu, digests


def first_and_second(name: str, character: Path, scratch: Path, rep: int) -> tuple[float, float, list[dict]]:
    """CPU seconds per pair of the first and the second build of ``character``'s manifest (in
    ``scratch / name``, a fresh cache for repetition ``rep``) and the two builds' shard digests."""
    folder = scratch / name
    folder.mkdir(parents=True, exist_ok=True)
    manifest = folder / "manifest.toml"
    manifest.write_text(MANIFEST.format(character=str(character), clip=str(CLIP), pairs=PAIRS))
    cache_dir = folder / f"cache-{rep}"
    (cold, a), (warm, b) = (build_cost(manifest, folder / f"out-{rep}-{which}", cache_dir)
                            for which in ("cold", "warm"))
    print(f"{name}: cold {cold / PAIRS:.3f} s, warm {warm / PAIRS:.3f} s per pair", flush=True)
    return cold / PAIRS, warm / PAIRS, [a, b]


def warm_setup(path: Path) -> tuple[float, float, float]:
    """CPU seconds of per-character work for the character at ``path``: building the skinning
    operator (``pair.Skinner``; every shard does), the closest-point hierarchy made from its
    structure (``correspond.MeshQuery(..., structure)``: what a warm shard does) and built at the
    bind pose (what a cold shard does)."""
    from datagen.assets.loader import load_character
    from datagen.geometry.correspond import MeshQuery
    from datagen.pair import Skinner

    c = load_character(path)
    t0 = time.process_time()
    Skinner(c, "lbs")
    t1 = time.process_time()
    structure = MeshQuery(c.vertices, c.faces).structure()
    t2 = time.process_time()
    MeshQuery(c.vertices, c.faces, structure)
    return t1 - t0, time.process_time() - t2, t2 - t1


def verdict(ok: bool) -> str:
    return "**met**" if ok else "**MISSED**"


def rows(scratch: Path) -> list[str]:
    """Markdown rows ``| what | value | target | verdict |`` (see the module docstring); one row
    saying why when ../shared/realdata lacks Xbot or the clip."""
    from datagen.assets.loader import load_character

    if not (XBOT.exists() and CLIP.exists()):
        return [f"| character cache (issue 24) | skipped: {XBOT} or {CLIP} is absent | | |"]
    xbot = load_character(XBOT)
    dense = subdivided(xbot, DENSE_LEVEL)
    scratch.mkdir(parents=True, exist_ok=True)
    chars = [(f"{xbot.name} ({len(xbot.faces)} faces)", xbot.name, XBOT),
             (f"{xbot.name} subdivided ({len(dense.faces)} faces)", dense.name,
              write_glb(dense, scratch / f"{dense.name}.glb"))]
    runs = {name: [] for _, name, _ in chars}
    for rep in range(REPS):  # the characters alternately: a load spike hits both
        for _, name, path in chars:
            runs[name].append(first_and_second(name, path, scratch, rep))
    costs = [(label, {"cold": min(r[0] for r in runs[name]), "warm": min(r[1] for r in runs[name]),
                      "same": all(d == runs[name][0][2][0] for r in runs[name] for d in r[2])})
             for label, name, _ in chars]
    out = []
    for (label, c), (_, _, path) in zip(costs, chars):
        skin, tree, built = warm_setup(path)
        out.append(f"| {label}: CPU s per pair of a shard of {PAIRS} in a fresh process, first build (cold cache) | "
                   f"{c['cold']:.3f} | - | - |")
        out.append(f"| {label}: the same, second build (warm cache) | {c['warm']:.3f} "
                   f"({c['cold'] / c['warm']:.2f}x less) | - | - |")
        out.append(f"| {label}: first and second builds' shards | "
                   f"{'byte-identical' if c['same'] else 'DIFFER'} | byte-identical | {verdict(c['same'])} |")
        out.append(f"| {label}: per-character work a warm shard still does, CPU s | skinning operator {skin:.2f}, "
                   f"closest-point hierarchy from its cached structure {tree:.2f} (built: {built:.2f}) "
                   f"({(skin + tree) / PAIRS:.3f} per pair) | - | - |")
    (_, base), (_, big) = costs
    steady = big["warm"] / base["warm"]
    out.append(f"| 786k / 49k faces per pair, first build | {big['cold'] / base['cold']:.2f}x | - | - |")
    out.append(f"| 786k / 49k faces per pair, second build (steady state) | {steady:.2f}x | <= {MAX_STEADY_RATIO:g}x | "
               f"{verdict(steady <= MAX_STEADY_RATIO)} |")
    return out


def main() -> int:
    with tempfile.TemporaryDirectory(prefix="bench-scale-character-") as tmp:
        body = rows(Path(tmp))
    print("| what | value | target | verdict |\n|---|---|---|---|\n" + "\n".join(body))
    return 0


if __name__ == "__main__":
    sys.exit(main())
