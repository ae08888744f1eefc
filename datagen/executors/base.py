"""The unit of work (a shard), its isolated execution, and ``datagen build``.

``run_for_shard(task)`` is what every engine runs. It builds one shard in a **child process**
(``python -m datagen.executors.child``) and babysits it: the child appends each pair id to a
journal before computing it, so when the child dies (a segfault in native code) or a pair runs
past ``pair_timeout``, the pair in flight is recorded as failed and the shard is rebuilt without
it. A shard is written to a temporary name and renamed when complete; its failures file and then
its completion marker (sha256, rows) are written after the rename; ``index.json`` last. Re-running
the same command skips shards whose marker verifies and rebuilds the rest.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from ..errors import ConfigError

WORK_DIR = ".work"   # journals and per-shard failure lists, inside the output folder
POLL_SECONDS = 0.1
MAX_ATTEMPTS = 50    # child restarts per shard (each restart excludes one more bad pair)


@dataclass(slots=True)
class ShardTask:
    """Everything a worker needs to build one shard (plain data: JSON- and pickle-able)."""

    name: str                      # "<split>/shard-00000.parquet"
    out_dir: str
    sources: list[dict]            # SourceSpec as dicts (see manifest.py)
    characters: dict[str, str]     # id -> path, for the characters this shard uses
    motions: dict[str, str]        # id -> path, for the clips this shard uses
    pairs_cfg: dict                # manifest [pairs]
    motions_cfg: dict              # manifest [motions]
    strict_weights: bool
    geometry: dict                 # manifest [geometry]
    seed: int
    manifest_hash: str
    pair_timeout: float = 300.0
    exclude: dict[str, dict] = field(default_factory=dict)  # pair id -> failure row (crash/timeout)
    failpoints: str = ""           # test-only: the coordinator's DATAGEN_FAILPOINT (see child.py)
    eval: dict | None = None       # ground truth of this shard's split (Manifest.eval_for), None: none

    @property
    def path(self) -> Path:
        return Path(self.out_dir) / self.name

    @property
    def n_pairs(self) -> int:
        return sum(len(s["pairs"]) for s in self.sources)

    def work_file(self, suffix: str) -> Path:
        return Path(self.out_dir) / WORK_DIR / (self.name.replace("/", "__") + suffix)


@dataclass(slots=True)
class ShardResult:
    name: str
    rows: int
    bytes: int
    sha256: str
    failures: list[dict]
    seconds: dict[str, float]      # stage -> seconds summed over the shard's pairs
    skipped: bool = False          # complete already (marker verified), not rebuilt


def failures_file(task: ShardTask) -> Path:
    return task.work_file(".failures.json")


def journal_file(task: ShardTask) -> Path:
    return task.work_file(".journal")


def completed_result(task: ShardTask) -> ShardResult | None:
    """The result of an already complete shard (marker verifies by hash), else None."""
    from ..shards.writer import valid_marker

    mark = valid_marker(task.path)  # None for a missing shard too
    if mark is None:
        return None
    ff = failures_file(task)
    fails = json.loads(ff.read_text())["failures"] if ff.exists() else []
    return ShardResult(task.name, int(mark["rows"]), int(mark["bytes"]), mark["sha256"], fails, {}, True)


def split_completed(tasks: list[ShardTask], on_result=None) -> tuple[list[ShardResult], list[ShardTask]]:
    """(results of the already complete shards, reported to ``on_result``; the tasks to run).
    Engines call it first, so that complete shards start no worker."""
    results, todo = [], []
    for t in tasks:
        done = completed_result(t)
        if done is None:
            todo.append(t)
            continue
        results.append(done)
        if on_result:
            on_result(done)
    return results, todo


def run_for_shard(task: ShardTask) -> ShardResult:
    """Build one shard with crash and timeout isolation (see module docstring). Engine-agnostic."""
    done = completed_result(task)
    if done is not None:
        return done
    journal = journal_file(task)
    journal.parent.mkdir(parents=True, exist_ok=True)
    task_file = task.work_file(".task.json")
    out_file, err_file = task.work_file(".stdout"), task.work_file(".stderr")
    for _ in range(MAX_ATTEMPTS):
        journal.write_text("")
        task_file.write_text(json.dumps(asdict(task)))
        # the child's output goes to files, not pipes: a chatty child can never block on a full pipe
        with open(out_file, "wb") as fo, open(err_file, "wb") as fe:
            proc = subprocess.Popen([sys.executable, "-m", "datagen.executors.child", str(task_file)],
                                    stdout=fo, stderr=fe)
        started, current = time.monotonic(), None
        while proc.poll() is None:
            time.sleep(POLL_SECONDS)
            lines = journal.read_text().splitlines()
            if lines and lines[-1] != current:
                current, started = lines[-1], time.monotonic()
            if current is not None and time.monotonic() - started > task.pair_timeout:
                proc.kill()
                proc.wait()
                _exclude(task, current, "timeout", "PairTimeout",
                         f"exceeded --pair-timeout {task.pair_timeout:g} s")
                break
        else:
            out, err = out_file.read_text(errors="replace"), err_file.read_text(errors="replace")
            if proc.returncode == 0:
                result = ShardResult(**json.loads(out.strip().splitlines()[-1]))
                for f in (task_file, journal, out_file, err_file):
                    f.unlink(missing_ok=True)
                return result
            lines = journal.read_text().splitlines()
            if not lines or lines[-1].startswith("fatal"):  # not a pair's fault (bad install, disk full, ...)
                raise RuntimeError(f"shard {task.name}: worker failed (exit {proc.returncode}): {err.strip()[-2000:]}")
            _exclude(task, lines[-1], "crash", "WorkerCrash",
                     f"worker process died (exit {proc.returncode}) while building it")
    raise RuntimeError(f"shard {task.name}: gave up after {MAX_ATTEMPTS} worker restarts")


def _exclude(task: ShardTask, journal_line: str, stage: str, exc: str, message: str) -> None:
    """Record the pair (or every pair of the source) a journal line names as failed."""
    kind, ident = journal_line.split(" ", 1)
    split = task.name.split("/", 1)[0]
    if kind == "pair":
        ids = [ident]
    else:  # the source itself: all its pairs fail
        from ..manifest import SourceSpec

        ids = [p["pair_id"] for s in task.sources if SourceSpec.from_dict(s).source_id == ident for p in s["pairs"]]
    for pid in ids:
        task.exclude[pid] = {"pair_id": pid, "split": split, "stage": stage, "exception": exc,
                             "message": f"{kind} {message}"}


# ------------------------------------------------------------------------------------- build
def make_tasks(plan, out_dir: str, pair_timeout: float) -> list[ShardTask]:
    """One ShardTask per planned shard (deterministic shard -> pairs assignment)."""
    m, manifest_hash = plan.manifest, plan.manifest_hash
    tasks = []
    for sh in plan.shards:
        chars = sorted({s.character for s in sh.sources})
        clips = sorted({r.motion for s in sh.sources for r in [s.source, *(p.target for p in s.pairs)]
                        if r.motion != "rest"})
        tasks.append(ShardTask(
            name=sh.name, out_dir=str(out_dir),
            sources=[asdict(s) for s in sh.sources],
            characters={c: plan.characters[c] for c in chars},
            motions={c: plan.motions[c] for c in clips},
            pairs_cfg=m.pairs, motions_cfg=m.motions, strict_weights=m.characters["strict_weights"],
            geometry=m.geometry, seed=m.seed, manifest_hash=manifest_hash, pair_timeout=pair_timeout,
            failpoints=os.environ.get("DATAGEN_FAILPOINT", ""), eval=m.eval_for(sh.split)))
    return tasks


def cmd_build(args) -> int:
    from ..manifest import load_manifest, make_plan
    from .progress import Progress, summary_table

    if args.jobs < 1:
        raise ConfigError(f"--jobs must be >= 1, got {args.jobs}")
    if args.pair_timeout <= 0:
        raise ConfigError(f"--pair-timeout must be > 0, got {args.pair_timeout}")
    if args.scheduler and args.backend != "dask":
        raise ConfigError("--scheduler needs --backend dask")
    plan = make_plan(load_manifest(args.manifest))
    return build(plan, Path(args.out), jobs=args.jobs, backend=args.backend, scheduler=args.scheduler,
                 pair_timeout=args.pair_timeout, force=args.force, quiet=args.quiet,
                 progress_cls=Progress, summary=summary_table)


def build(plan, out: Path, jobs: int = 1, backend: str = "local", scheduler: str | None = None,
          pair_timeout: float = 300.0, force: bool = False, quiet: bool = True, progress_cls=None,
          summary=None) -> int:
    """Build every shard of ``plan`` into ``out``; returns the exit status (0, or 3 if pairs failed)."""
    from ..shards.writer import ShardInfo, atomic_write_bytes, marker_path, temp_files, write_failures, write_index

    for tmp in temp_files(out):  # leftovers of a killed run: never visible as shards
        tmp.unlink(missing_ok=True)
    out.mkdir(parents=True, exist_ok=True)
    # what built this folder (the audit reads it)
    atomic_write_bytes(out / "build.json", json.dumps({"manifest": str(plan.manifest.path),
                                                       "manifest_hash": plan.manifest_hash}, indent=1).encode())
    tasks = make_tasks(plan, str(out), pair_timeout)
    if force:
        for t in tasks:
            marker_path(t.path).unlink(missing_ok=True)
    progress = progress_cls(sum(t.n_pairs for t in tasks), out / WORK_DIR, quiet) if progress_cls else None
    if backend == "dask":
        from .dask import run_dask
        results = run_dask(tasks, scheduler=scheduler, jobs=jobs, on_result=progress and progress.shard_done)
    else:
        from .local import run_local
        results = run_local(tasks, jobs=jobs, on_result=progress and progress.shard_done)
    if progress:
        progress.close()
    results.sort(key=lambda r: r.name)
    failures = [f for r in results for f in r.failures]
    fpath = write_failures(out / "failures.parquet", failures)
    by_split: dict[str, list] = {}
    for r in results:
        by_split.setdefault(r.name.split("/", 1)[0], []).append(ShardInfo(r.rows, r.bytes, r.sha256, out / r.name))
    write_index(out, by_split, fpath.path)
    if summary is not None:
        print(summary(results, plan), file=sys.stderr if quiet else sys.stdout)
    return 3 if failures else 0
