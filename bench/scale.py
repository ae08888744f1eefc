"""``datagen build`` scaling: pairs per second with 1 and 2 local workers and a 2-worker Dask
LocalCluster, byte identity of their outputs, and peak RSS per worker; then the paper's size
(``paper_scale``, also alone with ``--paper``).

Manifests: ``manifests/demo.toml`` (52 pairs in 10 shards of up to 8) and a larger variant
written to a temporary folder (the demo with up to 4 source frames per clip instead of 2),
to show how the fixed costs (start-up, planning, the engine's start) amortize. Each build is the real command line
(``datagen build MANIFEST --out FRESH_TMP_DIR ... --quiet``) in a subprocess; ``DATAGEN_CACHE``
points at a temporary cache that ``datagen plan`` fills first, so the procedural characters and
clips are generated once, before any timing. Configurations run alternately ``--reps`` times
(other work on the machine hits all of them) and the best wall time of each is reported.

RSS: a psutil thread samples the build's process tree every ``SAMPLE_S``. A *worker* is the
process running ``run_for_shard`` (the build itself on the local engine, whose babysitters are
threads; a Dask worker otherwise) together with its shard child (``python -m datagen.executors.child``, where the
pairs are computed); its peak is the largest sampled sum of the two. ``ru_maxrss`` of
``RUSAGE_CHILDREN`` (largest single descendant over all builds) is reported as a cross-check.

Byte identity: sha256 of every ``.parquet`` file of each output (shards and ``failures.parquet``),
compared across every run of a manifest.

Usage: ``python bench/scale.py [--reps N] [--demo-only] [--paper]``.
"""

from __future__ import annotations

import argparse
import hashlib
import itertools
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import psutil

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench._results import write_section  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "manifests" / "demo.toml"
CACHE_ENV = "DATAGEN_CACHE"
SAMPLE_S = 0.05
QUIET_BUSY = 0.25       # before a run: wait until under this fraction of all cores is busy
CHILD_MARK = "datagen.executors.child"
CONFIGS = (  # label, extra build arguments
    ("local, 1 worker", ["--jobs", "1"]),
    ("local, 2 workers", ["--jobs", "2"]),
    ("Dask LocalCluster, 2 workers", ["--backend", "dask", "--jobs", "2"]),
)
# the larger variant: (demo line, replacement); each must match exactly once
LARGE_EDITS = (
    ('source_frames = { mode = "stride", count = 2, stride = 20, start = 5 }',
     'source_frames = { mode = "stride", count = 4, stride = 20, start = 5 }'),
)

# targets (issue 7), never loosened
MIN_SPEEDUP_2 = 1.7     # 2 local workers vs 1
MAX_DASK_LOSS = 0.10    # Dask pairs/s at least (1 - this) x local 2 workers
MAX_WORKER_RSS_MB = 1536.0


def datagen_command(*args: str) -> list[str]:
    """The ``datagen`` CLI in this interpreter (what the console script runs)."""
    return [sys.executable, "-c", "import sys; from datagen.cli import main; sys.exit(main())", *args]


def large_manifest(folder: Path) -> Path:
    """Write the larger demo variant into ``folder``; ValueError if demo.toml changed shape."""
    text = DEMO.read_text()
    for old, new in LARGE_EDITS:
        if text.count(old) != 1:
            raise ValueError(f"{DEMO}: expected the line {old!r} exactly once, found it {text.count(old)} times")
        text = text.replace(old, new)
    path = folder / "demo_large.toml"
    path.write_text(text)
    return path


def plan_pairs(manifest: Path, env: dict) -> tuple[int, float]:
    """Fill the procedural cache with ``datagen plan`` (untimed work); (pairs planned, seconds)."""
    t0 = time.perf_counter()
    out = subprocess.run(datagen_command("plan", str(manifest)), env=env, capture_output=True, text=True, check=True)
    seconds = time.perf_counter() - t0
    total = [line for line in out.stdout.splitlines() if line.strip().startswith("total:")]
    if not total:
        raise RuntimeError(f"datagen plan {manifest}: no 'total:' line in {out.stdout!r}")
    return int(total[0].split()[1]), seconds


class TreeSampler(threading.Thread):
    """Samples RSS over the process tree of ``root`` until ``stop`` is set.

    Keeps: ``worker_mb`` the peak of (process running a shard child + that child), ``child_mb``
    the peak of one shard child, ``tree_mb`` the peak of the whole tree's sum.
    """

    def __init__(self, root: psutil.Process):
        super().__init__(daemon=True)
        self.root, self.stop = root, threading.Event()
        self.worker_mb = self.child_mb = self.tree_mb = 0.0
        self.children_seen: set[int] = set()
        self._cmd: dict[int, str] = {}

    def _cmdline(self, p: psutil.Process) -> str:
        if p.pid not in self._cmd:
            self._cmd[p.pid] = " ".join(p.cmdline())
        return self._cmd[p.pid]

    def sample(self) -> None:
        rss, parent = {}, {}
        try:
            tree = [self.root, *self.root.children(recursive=True)]
        except psutil.Error:  # a process of the tree ended while it was being listed: next sample
            return
        for p in tree:
            try:
                rss[p.pid] = p.memory_info().rss / 2**20
                parent[p.pid] = p.ppid()
                if CHILD_MARK in self._cmdline(p):
                    self.children_seen.add(p.pid)
            except (psutil.NoSuchProcess, psutil.AccessDenied, psutil.ZombieProcess):
                continue
        self.tree_mb = max(self.tree_mb, sum(rss.values()))
        for pid in self.children_seen & rss.keys():
            self.child_mb = max(self.child_mb, rss[pid])
            self.worker_mb = max(self.worker_mb, rss[pid] + rss.get(parent[pid], 0.0))

    def run(self) -> None:
        while not self.stop.is_set():
            self.sample()
            self.stop.wait(SAMPLE_S)


def system_busy_s() -> float:
    """CPU seconds all processes of the machine have used since boot (every non-idle state)."""
    t = psutil.cpu_times()
    return sum(t) - t.idle - getattr(t, "iowait", 0.0)


def children_cpu_s() -> float:
    """User + system CPU seconds of this process's reaped descendants so far."""
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def wait_for_quiet(max_wait_s: float, busy_limit: float = QUIET_BUSY) -> float:
    """Wait (at most ``max_wait_s``) until a 1 s sample shows under ``busy_limit`` of all cores
    busy; returns the last sample (fraction of all cores)."""
    deadline = time.monotonic() + max_wait_s
    while True:
        busy = psutil.cpu_percent(interval=1.0) / 100.0
        if busy < busy_limit or time.monotonic() >= deadline:
            return busy
        time.sleep(2.0)


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def source_digest() -> str:
    """sha256 of the package's Python sources: a build is only comparable with one of the same code
    (other engineers edit the checkout while benchmarks run)."""
    h = hashlib.sha256()
    for path in sorted((ROOT / "datagen").rglob("*.py")):
        h.update(str(path.relative_to(ROOT)).encode() + b"\0" + path.read_bytes())
    return h.hexdigest()


def parquet_hashes(out: Path) -> dict[str, str]:
    """Relative path -> sha256 of every .parquet file under ``out`` (shards, failures)."""
    return {str(p.relative_to(out)): sha256_file(p) for p in sorted(out.rglob("*.parquet"))
            if ".work" not in p.parts}


def run_build(manifest: Path, extra: list[str], env: dict, scratch: Path) -> dict:
    """One ``datagen build`` into a fresh folder: wall seconds, RSS peaks, hashes, load average."""
    out = Path(tempfile.mkdtemp(prefix="out-", dir=scratch))
    cmd = datagen_command("build", str(manifest), "--out", str(out), *extra, "--quiet")
    code = source_digest()
    load = os.getloadavg()[0]
    busy0, ours0 = system_busy_s(), children_cpu_s()
    t0 = time.perf_counter()
    proc = psutil.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    sampler = TreeSampler(proc)
    sampler.start()
    _, err = proc.communicate()
    wall = time.perf_counter() - t0
    ours = children_cpu_s() - ours0
    others = max(0.0, system_busy_s() - busy0 - ours)
    sampler.stop.set()
    sampler.join()
    if source_digest() != code:
        code = "changed during the build"
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} exited {proc.returncode}: {err.strip()[-2000:]}")
    hashes = parquet_hashes(out)
    shard_rows = [int(sh["rows"]) for sh in json.loads((out / "index.json").read_text())["shards"]]
    shutil.rmtree(out)
    return {"wall": wall, "worker_mb": sampler.worker_mb, "child_mb": sampler.child_mb, "tree_mb": sampler.tree_mb,
            "children": len(sampler.children_seen), "hashes": hashes, "load": load, "cpu": ours,
            "shard_rows": shard_rows, "code": code,
            "others": others / wall}


def two_worker_ceiling(shard_rows: list[int]) -> float:
    """Best possible 2-worker speedup from the shard sizes alone (pairs / the smallest
    achievable larger half), i.e. with no fixed costs and equal cost per pair."""
    total = sum(shard_rows)
    best = min(max(sum(c), total - sum(c)) for r in range(len(shard_rows) + 1)
               for c in itertools.combinations(shard_rows, r))
    return total / best


def verdict(ok: bool) -> str:
    return "**met**" if ok else "**MISSED**"


def bench_manifest(name: str, manifest: Path, reps: int, env: dict, scratch: Path, quiet_wait: float
                   ) -> tuple[list[str], list[str]]:
    """Markdown rows (per configuration, and the targets) for one manifest."""
    pairs, plan_s = plan_pairs(manifest, env)
    runs: dict[str, list[dict]] = {label: [] for label, _ in CONFIGS}
    for rep in range(reps):  # alternate the configurations
        for label, extra in CONFIGS:
            before = wait_for_quiet(quiet_wait)
            r = run_build(manifest, extra, env, scratch)
            r["before"] = before
            runs[label].append(r)
            print(f"{name} | {label} | rep {rep}: {r['wall']:.2f} s, cpu {r['cpu']:.1f} s, worker "
                  f"{r['worker_mb']:.0f} MiB, load {r['load']:.2f}, busy before {before:.0%}, others "
                  f"{r['others']:.2f} cores", flush=True)
    best = {label: min(rs, key=lambda r: r["wall"]) for label, rs in runs.items()}
    rate = {label: pairs / b["wall"] for label, b in best.items()}
    reference = runs[CONFIGS[0][0]][0]["hashes"]
    all_runs = [r for rs in runs.values() for r in rs]
    identical = bool(reference) and all(r["hashes"] == reference for r in all_runs)
    codes = {r["code"] for r in all_runs}
    differing = []  # "engine rep i: files that differ from the first build"
    for label, rs in runs.items():
        for i, r in enumerate(rs):
            files = [k for k in sorted(set(r["hashes"]) | set(reference)) if r["hashes"].get(k) != reference.get(k)]
            if files:
                differing.append(f"{label} rep {i}: {', '.join(files)}")
    same_note = "" if identical else f" (vs local 1 worker rep 0: {'; '.join(differing)})"
    if len(codes) > 1:
        same_note += f"; WARNING: the datagen sources changed during these builds ({len(codes)} versions)"

    rows = []
    for label, _ in CONFIGS:
        b, rs = best[label], runs[label]
        peak_worker = max(r["worker_mb"] for r in rs)
        walls = ", ".join(f"{r['wall']:.2f}" for r in rs)
        loads = ", ".join(f"{r['load']:.2f} / {r['others']:.2f}" for r in rs)
        rows.append(f"| {name} ({pairs} pairs) | {label} | {b['wall']:.2f} | {walls} "
                    f"| {rate[label]:.2f} | {rate[label] / rate[CONFIGS[0][0]]:.2f}x | {peak_worker:.0f} | "
                    f"{max(r['child_mb'] for r in rs):.0f} | {max(r['tree_mb'] for r in rs):.0f} | "
                    f"{b['cpu']:.1f} | {loads} |")
    one, two, dask = (rate[label] for label, _ in CONFIGS)
    worker_peak = max(r["worker_mb"] for r in all_runs)
    sizes = all_runs[0]["shard_rows"]
    targets = [
        f"| {name} | 2 local workers vs 1 (shards of {'/'.join(map(str, sorted(sizes)))} pairs: ceiling "
        f"{two_worker_ceiling(sizes):.2f}x) | {two / one:.2f}x | >= {MIN_SPEEDUP_2}x | "
        f"{verdict(two / one >= MIN_SPEEDUP_2)} |",
        f"| {name} | Dask (2) vs local (2), pairs/s | {dask / two:.2f}x ({(dask / two - 1):+.1%}) | >= "
        f"{1 - MAX_DASK_LOSS:.2f}x | {verdict(dask >= (1 - MAX_DASK_LOSS) * two)} |",
        f"| {name} | peak RSS per worker (all runs) | {worker_peak:.0f} MiB | <= {MAX_WORKER_RSS_MB:.0f} MiB | "
        f"{verdict(worker_peak <= MAX_WORKER_RSS_MB)} |",
        f"| {name} | same bytes, every run of every configuration ({len(all_runs)} builds, {len(reference)} parquet "
        f"files) | {'identical' if identical else 'DIFFERENT'}{same_note} | identical | {verdict(identical)} |",
    ]
    print(f"{name}: plan (fills the procedural cache) {plan_s:.1f} s", flush=True)
    return rows, targets


def paper_scale(scratch: Path) -> None:
    """The section ``scale: the paper's size`` (issue 24): planning 10k characters x 20k clips,
    the coordinator at 60k shards, parts, resume, the clip library and the character cache, each
    measured by its ``bench/_scale_*.py`` module (also runnable alone)."""
    from bench import _scale_character, _scale_clips, _scale_coordinator, _scale_plan

    rows = []
    for name, fn in (("plan", _scale_plan.rows), ("estimate", _scale_plan.estimate_rows),
                     ("coordinator", _scale_coordinator.rows), ("clips", _scale_clips.rows),
                     ("character", _scale_character.rows)):
        folder = scratch / name
        folder.mkdir(parents=True, exist_ok=True)
        t = time.perf_counter()
        rows += fn(folder)
        print(f"paper scale: {name} in {time.perf_counter() - t:.0f} s", flush=True)
    body = "\n".join([
        "Each row from its module: `bench/_scale_plan.py` (plan and growth on its own symlink farm of "
        "real BVH files, the bytes estimate against a build), `_scale_coordinator.py` (60k-shard plans, "
        "the rerun's bytes read, parts), `_scale_clips.py` (40 distinct clips, cold and warm cache), "
        "`_scale_character.py` (Xbot and Xbot subdivided to 786k faces, first and second build). Wall "
        "and CPU seconds on the 2-core machine other engineers share (load in the rows where it matters).",
        "",
        "| what | measured | target | verdict |",
        "|---|---|---|---|",
        *rows,
    ])
    write_section("scale: the paper's size", body, "python bench/scale.py --paper")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=3, help="alternating repetitions per configuration (default 3)")
    ap.add_argument("--demo-only", action="store_true", help="skip the larger variant")
    ap.add_argument("--quiet-wait", type=float, default=30.0,
                    help="before each run wait up to this many seconds for an idle machine (default 30)")
    ap.add_argument("--paper", action="store_true", help="only the paper-size section (issue 24)")
    args = ap.parse_args(argv)
    if args.reps < 1:
        raise SystemExit(f"--reps must be >= 1, got {args.reps}")
    if args.paper:
        with tempfile.TemporaryDirectory(prefix="bench-paper-") as tmp:
            paper_scale(Path(tmp))
        return 0
    rows, targets = [], []
    with tempfile.TemporaryDirectory(prefix="bench-scale-") as tmp:
        scratch = Path(tmp)
        env = dict(os.environ, **{CACHE_ENV: str(scratch / "cache")})
        manifests = [("demo.toml", DEMO)]
        if not args.demo_only:
            manifests.append(("demo x2 variant", large_manifest(scratch)))
        for name, path in manifests:
            r, t = bench_manifest(name, path, args.reps, env, scratch, args.quiet_wait)
            rows += r
            targets += t
    ru_children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
    edits = "; ".join(f"`{new}`" for _, new in LARGE_EDITS)
    body = "\n".join([
        f"`datagen build` as a subprocess into a fresh folder per run, `--quiet`; procedural assets cached "
        f"(`{CACHE_ENV}`) by `datagen plan` before timing; {args.reps} alternating runs per configuration, best "
        f"wall time (process start-up, planning, the engine's start and the index included). Larger variant: demo.toml "
        f"with {edits}. Load average (1 min) at each run's start (it still holds the previous build's own "
        f"load) is in the table (other engineers share this machine); before each run the script waits up "
        f"to {args.quiet_wait:g} s for a 1 s sample under "
        f"{QUIET_BUSY:.0%} of all cores busy. *Other cores busy*: CPU time used during the run by processes "
        f"outside the build, per wall second (0 = the machine was ours; 1 = one of the 2 cores was taken). "
        f"CPU s: user + system of the build's reaped process tree. No thread variables set: each shard child "
        f"is one process computing pairs serially.",
        "",
        "| manifest | engine | best s | all runs s | pairs/s | vs 1 worker | peak worker MiB (runner + shard child) "
        "| peak shard child MiB | peak tree MiB | CPU s of best run | per run: load avg at start / other cores busy |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
        *rows,
        "",
        f"Cross-check: `ru_maxrss` of RUSAGE_CHILDREN (largest single descendant, all builds): {ru_children:.0f} MiB.",
        "",
        "| manifest | target (issue 7) | measured | target | verdict |",
        "|---|---|---|---|---|",
        *targets,
    ])
    write_section("scale", body, "python bench/scale.py" + (f" --reps {args.reps}" if args.reps != 3 else "")
                  + (" --demo-only" if args.demo_only else "")
                  + (f" --quiet-wait {args.quiet_wait:g}" if args.quiet_wait != 30.0 else ""))
    with tempfile.TemporaryDirectory(prefix="bench-paper-") as tmp:
        paper_scale(Path(tmp))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
