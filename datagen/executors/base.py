"""The unit of work (a shard), its isolated execution, and ``datagen build``.

``run_for_shard(task)`` is what every engine runs: the *babysitter* of one shard. It holds the
shard's lock (``OUT/.work/<shard>.lock``, see ``lock.py``) for the whole life of the shard, so a
second builder of the same shard (a concurrent ``datagen build``, a task that a dead Dask client
left on a worker) waits for it, then finds the shard complete and skips it. It builds the shard
in a **child process** (``python -m datagen.executors.child SHARD``) that dies with it (see
``child.py``), and stops the child when the engine cancels or loses the task (``should_stop``).
The child appends each source and pair id to the shard's journal before computing it, so when
the child dies (a segfault in native code) or a pair runs past ``pair_timeout``, the pair in
flight is recorded as failed and the shard is rebuilt without it.

A shard is written to a temporary name and renamed when complete, then its completion marker
(sha256, rows, failed pairs, task hash, the file's identity); ``index.json`` last, by the build
that finds every shard of the plan complete. The task hash (the build parameters' hash, the
shard's pair list and input paths, schema version, the code's fingerprint) is in the marker and in the file's metadata: a rerun skips
a shard when its marker names the same task hash and ``os.stat`` of the file still shows the
identity it recorded (no byte of the shard is read; ``--verify`` re-hashes too), and rebuilds the
others. ``--part I/N`` builds the plan's shards I, I+N, I+2N, ... only (a job array's element).

The journal ``OUT/.work/<shard>.journal`` logs every build of the shard, one event a line:
``build <pid>@<host> task <hash>``, ``attempt <n>``, then the child's ``source <id>``,
``pair <id>``, ``write`` or ``fatal <reason>``, ``excluded <pair id> crash|timeout``, and last
``done <sha256>``, ``stopped`` (cancelled) or ``error <reason>``.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import re
import selectors
import socket
import subprocess
import sys
import time
from collections.abc import Iterable, Sequence
from contextlib import nullcontext
from dataclasses import asdict, dataclass, field
from pathlib import Path

from ..errors import ConfigError
from .lock import LockTimeout, LockUnsupported, exclusive, probe

WORK_DIR = ".work"   # journals and locks, inside the output folder
FOLDER_LOCK = "build.lock"  # held while the folder-level files (build.json, index.json, ...) change
POLL_SECONDS = 0.1
MAX_ATTEMPTS = 50    # child restarts per shard (each restart excludes one more bad pair)
PARENT_ENV = "DATAGEN_BABYSITTER_PID"  # tells the child which process it must not outlive
OUTPUT_KEEP = 1 << 24  # bytes of the child's stdout kept (its report is the last line)
#: errors of the environment, not of one shard: they end the build (exit 1), a rerun resumes it
ENV_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EACCES, errno.EPERM, errno.EROFS})


@dataclass(slots=True)
class ShardTask:
    """Everything a worker needs to build one shard (plain data: JSON- and pickle-able)."""

    name: str                      # "<split>/shard-<12 hex>.parquet"
    out_dir: str
    sources: list[dict]            # SourceSpec.to_dict() of its sources (see plan/specs.py)
    characters: dict[str, str]     # id -> path, for the characters this shard uses
    motions: dict[str, str]        # id -> path, for the clips this shard uses
    pairs_cfg: dict                # manifest [pairs]
    motions_cfg: dict              # manifest [motions]
    strict_weights: bool
    geometry: dict                 # manifest [geometry]
    seed: int
    params_hash: str               # the build parameters (plan.Plan.params_hash)
    task_hash: str = ""            # what the shard is built from (see task_hash())
    pair_timeout: float = 300.0
    lock: bool = True              # take the shard's lock (False: --no-lock)
    lock_timeout: float | None = None  # seconds to wait for a held lock (None: no limit)
    force: bool = False            # rebuild even when complete
    verify: bool = False           # complete only when the file also re-hashes to its marker's sha256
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
        return work_file(self.out_dir, self.name, suffix)


@dataclass(slots=True)
class ShardResult:
    name: str
    rows: int
    bytes: int
    sha256: str
    failures: list[dict]
    seconds: dict[str, float]      # stage -> seconds summed over the shard's pairs
    skipped: bool = False          # complete already (marker verified), not rebuilt
    task_hash: str = ""


@dataclass(slots=True)
class ShardError:
    """A shard that could not be built this time (nothing of it is visible; a rerun retries it)."""

    name: str
    message: str
    environment: bool              # disk full, permission denied, locks: the build ends

    def __str__(self) -> str:
        return f"shard {self.name}: {self.message}"


class ShardFailure(Exception):
    """Raised inside the babysitter: the shard cannot be built (becomes a ShardError)."""

    def __init__(self, message: str, environment: bool = False):
        super().__init__(message)
        self.environment = environment


class ShardCancelled(Exception):
    """The engine cancelled or lost the task; the babysitter stopped its child."""


def work_file(out_dir: str | os.PathLike, name: str, suffix: str) -> Path:
    """``OUT/.work/<split>__<shard><suffix>``: a shard's journal, lock, child log."""
    return Path(out_dir) / WORK_DIR / (name.replace("/", "__") + suffix)


def journal_file(task: ShardTask) -> Path:
    return task.work_file(".journal")


def describe_oserror(e: OSError) -> str:
    """One line: the path(s), the reason and the errno name, e.g.
    ``OUT/x: No space left on device (ENOSPC)``."""
    paths = " -> ".join(str(p) for p in (e.filename, e.filename2) if p is not None)
    code = errno.errorcode.get(e.errno, f"errno {e.errno}") if e.errno is not None else type(e).__name__
    reason = e.strerror or str(e)
    return f"{paths}: {reason} ({code})" if paths else f"{reason} ({code})"


def is_environment_error(e: BaseException) -> bool:
    return isinstance(e, OSError) and e.errno in ENV_ERRNOS


def task_hash(params_hash: str, name: str, sources: list[dict], inputs: dict[str, str]) -> str:
    """Hash of what one shard is built from: the build parameters (``Plan.params_hash``), the
    shard's name, pair list (``sources`` as the worker gets them) and input files (``inputs``: id
    -> path of its characters and clips, ``shard_inputs``), the schema version and the code
    (``fingerprint.code_fingerprint``: every source file and compiled extension of the package,
    so a rerun after any code change rebuilds what the code made)."""
    from .. import __version__, fingerprint
    from ..shards.schema import SCHEMA_VERSION, cgal_version

    blob = json.dumps({"params_hash": params_hash, "shard": name, "sources": sources, "inputs": inputs,
                       "schema_version": SCHEMA_VERSION, "datagen_version": __version__,
                       "code": fingerprint.code_fingerprint(), "cgal_version": cgal_version()}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()


def shard_inputs(plan, shard) -> dict[str, str]:
    """id -> path of the characters and clips one shard reads (``character:ID``, ``motion:ID``):
    what a shard depends on of the collection, so a grown collection keeps the shards it did not
    change."""
    out = {}
    for s in shard.sources:
        out[f"character:{s.character}"] = plan.characters[s.character]
        for ref in (s.source, *(p.target for p in s.pairs)):
            if ref.motion != "rest":
                out[f"motion:{ref.motion}"] = plan.motions[ref.motion]
    return dict(sorted(out.items()))


def completed_result(out_dir: str | os.PathLike, name: str, task_hash: str, verify: bool = False
                     ) -> ShardResult | None:
    """The result of shard ``name`` when it is complete for ``task_hash`` (its marker names that
    hash and the file's identity, see ``shards.writer.valid_marker``; ``verify``: and its sha256),
    read from the marker, else None."""
    from ..shards.writer import valid_marker

    mark = valid_marker(os.path.join(out_dir, name), task_hash, verify)  # None for a missing shard too
    if mark is None:
        return None
    return ShardResult(name, int(mark["rows"]), int(mark["bytes"]), mark["sha256"], mark["failures"], {},
                       True, task_hash)


def split_completed(tasks: "TaskList", which: Iterable[int], jobs: int = 1, force: bool = False,
                    verify: bool = False) -> tuple[list[ShardResult], list[int]]:
    """(results of the complete shards among ``which``, indices into ``tasks``; the indices of the
    others, in order). Complete by their markers, a stat per shard (``completed_result``);
    ``verify`` re-hashes the complete ones (``jobs`` threads) and counts those that differ as
    incomplete; ``force`` counts every shard as incomplete."""
    from ..shards.writer import sha256_files

    if force:
        return [], list(which)
    done, todo = [], []
    for i in which:
        r = completed_result(tasks.out_dir, tasks.names[i], tasks.hashes[i])
        if r is None:
            todo.append(i)
        else:
            done.append((i, r))
    if verify:
        sums = sha256_files([Path(tasks.out_dir) / r.name for _, r in done], jobs)
        todo = sorted(todo + [i for (i, r), h in zip(done, sums) if h != r.sha256])
        done = [(i, r) for (i, r), h in zip(done, sums) if h == r.sha256]
    return [r for _, r in done], todo


# ------------------------------------------------------------------------------ the babysitter
class _Journal:
    """The babysitter's side of a shard's journal (the child appends through its own descriptor)."""

    def __init__(self, path: Path):
        self.path = path

    def write(self, line: str) -> None:
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            os.write(fd, (line + "\n").encode())
        finally:
            os.close(fd)

    def try_write(self, line: str) -> None:
        """``write``, for the last words of a failed build (the disk may be full)."""
        try:
            self.write(line)
        except OSError:
            pass

    def size(self) -> int:
        return self.path.stat().st_size

    def last_line(self, offset: int) -> str | None:
        """The last complete line written after byte ``offset``, None if none."""
        with open(self.path, "rb") as f:
            f.seek(offset)
            lines = f.read().decode(errors="replace").split("\n")[:-1]
        return lines[-1] if lines else None


def run_for_shard(task: ShardTask, should_stop=None) -> ShardResult | ShardError:
    """Build one shard under its lock, with crash and timeout isolation (see the module
    docstring). ``should_stop()``, polled while the child runs, says the engine gave up on the
    task: the child is killed and ShardCancelled raised. Engine-agnostic."""
    try:
        journal = _Journal(journal_file(task))
        journal.path.parent.mkdir(parents=True, exist_ok=True)

        def waiting(who):
            print(f"datagen build: shard {task.name}: waiting for {who}, which is building it "
                  f"(lock {task.work_file('.lock')})", file=sys.stderr, flush=True)

        lock = exclusive(task.work_file(".lock"), task.lock_timeout, waiting) if task.lock else nullcontext()
        with lock:
            done = None if task.force else completed_result(task.out_dir, task.name, task.task_hash, task.verify)
            if done is not None:
                return done
            journal.write(f"build {os.getpid()}@{socket.gethostname()} task {task.task_hash[:16]}")
            try:
                result = _build_locked(task, journal, should_stop)
            except ShardCancelled:
                journal.try_write("stopped")
                raise
            except ShardFailure as e:
                journal.try_write("error " + str(e))
                return ShardError(task.name, str(e), e.environment)
            except OSError as e:
                journal.try_write("error " + describe_oserror(e))
                raise
            journal.write(f"done {result.sha256}")
            return result
    except (LockTimeout, LockUnsupported) as e:
        return ShardError(task.name, str(e), environment=True)
    except OSError as e:  # the babysitter's own files: journal, lock, child log
        return ShardError(task.name, describe_oserror(e), is_environment_error(e))


def _build_locked(task: ShardTask, journal: _Journal, should_stop) -> ShardResult:
    from ..shards.writer import marker_path, temps_of

    marker = marker_path(task.path)
    marker.unlink(missing_ok=True)  # from here on the shard is incomplete, whatever was there
    for tmp in temps_of(task.path, marker):  # a killed builder's: the lock says it is gone
        tmp.unlink(missing_ok=True)
    for attempt in range(1, MAX_ATTEMPTS + 1):
        journal.write(f"attempt {attempt}")
        result = _attempt(task, journal, should_stop)
        if result is not None:
            return result
    raise ShardFailure(f"gave up after {MAX_ATTEMPTS} worker restarts")


class _Output:
    """Non-blocking reader of the child's stdout (a pipe: it never fills up, nothing on disk)."""

    def __init__(self, pipe):
        self.pipe, self.data = pipe, bytearray()
        self.sel = selectors.DefaultSelector()
        self.sel.register(pipe, selectors.EVENT_READ)
        self.open = True

    def read(self, timeout: float) -> None:
        """Read what arrives within ``timeout`` seconds (sleeps that long after end of file)."""
        if not self.open:
            time.sleep(timeout)
            return
        if self.sel.select(timeout):
            chunk = os.read(self.pipe.fileno(), 1 << 16)
            self.data += chunk
            del self.data[:-OUTPUT_KEEP]  # a library chatting on stdout cannot fill the memory
            if not chunk:
                self.close()

    def read_rest(self) -> None:
        """After the child's exit: what it wrote is in the pipe (a process it left behind
        holding the pipe open cannot make this wait)."""
        while self.open and self.sel.select(0):
            self.read(0)

    def close(self) -> None:
        if self.open:
            self.sel.close()
            self.open = False

    def report(self) -> dict | None:
        """The child's last stdout line as a JSON object (its result or its fatal error)."""
        lines = self.data.decode(errors="replace").strip().splitlines()
        try:
            body = json.loads(lines[-1]) if lines else None
        except ValueError:
            return None
        return body if isinstance(body, dict) else None


def _attempt(task: ShardTask, journal: _Journal, should_stop) -> ShardResult | None:
    """Run the child once: its result, or None after excluding the pair that crashed or hung."""
    err_file = task.work_file(".stderr")
    offset = journal.size()
    with open(err_file, "wb") as fe:
        # own session: a Ctrl-C at the terminal goes to the coordinator, which stops the children
        proc = subprocess.Popen([sys.executable, "-m", "datagen.executors.child", str(task.path)],
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=fe, start_new_session=True,
                                env={**os.environ, PARENT_ENV: str(os.getpid())})
    out = _Output(proc.stdout)
    try:
        try:  # the task, then the pipe stays open: its end of file tells the child we are gone
            proc.stdin.write(json.dumps(asdict(task)).encode() + b"\n")
            proc.stdin.flush()
        except BrokenPipeError:
            pass  # the child died at startup: its exit status and log say why
        current, started = None, time.monotonic()
        while True:
            out.read(POLL_SECONDS)
            if proc.poll() is not None:
                break
            if should_stop is not None and should_stop():
                raise ShardCancelled(task.name)
            line = journal.last_line(offset)
            if line != current:
                current, started = line, time.monotonic()
            if current and current.startswith(("pair ", "source ")) and time.monotonic() - started > task.pair_timeout:
                proc.kill()
                proc.wait()
                _exclude(task, journal, current, "timeout", "PairTimeout",
                         f"exceeded --pair-timeout {task.pair_timeout:g} s")
                return None
        out.read_rest()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        out.close()
        for pipe in (proc.stdin, proc.stdout):
            try:
                pipe.close()
            except OSError:  # BrokenPipeError flushing stdin
                pass
    report = out.report() or {}
    if proc.returncode == 0 and "sha256" in report:
        err_file.unlink(missing_ok=True)
        return ShardResult(**report)
    if "fatal" in report:  # not a pair's fault (disk full, a bug, ...): the shard fails
        raise ShardFailure(report["fatal"]["message"], bool(report["fatal"]["environment"]))
    line = journal.last_line(offset)
    if line and line.startswith(("pair ", "source ")):
        _exclude(task, journal, line, "crash", "WorkerCrash",
                 f"worker process died (exit {proc.returncode}) while building it")
        return None
    log = err_file.read_text(errors="replace").strip().splitlines() if err_file.exists() else []
    raise ShardFailure(f"shard builder exited with status {proc.returncode}"
                       f"{': ' + log[-1][:300] if log else ''} (log: {err_file})")


def _exclude(task: ShardTask, journal: _Journal, journal_line: str, stage: str, exc: str, message: str) -> None:
    """Record the pair (or every pair of the source) a journal line names as failed."""
    kind, ident = journal_line.split(" ", 1)
    split = task.name.split("/", 1)[0]
    if kind == "pair":
        ids = [ident]
    else:  # the source itself: all its pairs fail
        from ..plan import SourceSpec

        ids = [p["pair_id"] for s in task.sources if SourceSpec.from_dict(s).source_id == ident for p in s["pairs"]]
    for pid in ids:
        task.exclude[pid] = {"pair_id": pid, "split": split, "stage": stage, "exception": exc,
                             "message": f"{kind} {message}"}
        journal.write(f"excluded {pid} {stage}")


# ------------------------------------------------------------------------------------- build
def write_card(out: Path, plan, n_failures: int) -> None:
    """The dataset card ``out/README.md`` (``shards/card.py``), after the index."""
    import pyarrow.parquet as pq

    from ..plan import procedural_dir
    from ..shards.card import CARD_NAME, dataset_card
    from ..shards.writer import atomic_write_bytes, read_index

    import pyarrow as pa

    index = read_index(out)
    first = {}  # split -> its first shard: the splits differ in their ground-truth columns
    for s in index["shards"]:
        first.setdefault(s["split"], s["path"])
    schema = pa.unify_schemas([pq.read_schema(out / p) for p in first.values()]) if first else None
    text = dataset_card(plan, index, schema, n_failures, procedural_dir(plan.manifest).resolve())
    atomic_write_bytes(out / CARD_NAME, text.encode())


class TaskList(Sequence):
    """The ShardTask of every planned shard, in ``plan.shards`` order, each made when asked for
    (``tasks[i]``): a task holds its pairs as plain dicts, which for 60,000 shards at once would
    take minutes and gigabytes. ``names``, ``hashes`` (task hashes) and ``n_pairs`` are lists made
    up front, one entry per shard."""

    def __init__(self, plan, out_dir: str, pair_timeout: float, lock: bool = True,
                 lock_timeout: float | None = None, force: bool = False, verify: bool = False):
        self.plan, self.out_dir = plan, str(out_dir)
        self.params_hash = plan.params_hash
        self.options = {"pair_timeout": pair_timeout, "lock": lock, "lock_timeout": lock_timeout, "force": force,
                        "verify": verify, "failpoints": os.environ.get("DATAGEN_FAILPOINT", "")}
        self.names = [sh.name for sh in plan.shards]
        self.hashes = [task_hash(self.params_hash, sh.name, [s.to_dict() for s in sh.sources], shard_inputs(plan, sh))
                       for sh in plan.shards]
        self.n_pairs = [sum(len(s.pairs) for s in sh.sources) for sh in plan.shards]

    def __len__(self) -> int:
        return len(self.names)

    def __getitem__(self, i: int) -> ShardTask:
        plan, m, sh = self.plan, self.plan.manifest, self.plan.shards[i]
        chars = sorted({s.character for s in sh.sources})
        clips = sorted({r.motion for s in sh.sources for r in [s.source, *(p.target for p in s.pairs)]
                        if r.motion != "rest"})
        return ShardTask(
            name=sh.name, out_dir=self.out_dir, sources=[s.to_dict() for s in sh.sources],
            characters={c: plan.characters[c] for c in chars}, motions={c: plan.motions[c] for c in clips},
            pairs_cfg=m.pairs, motions_cfg=m.motions, strict_weights=m.characters["strict_weights"],
            geometry=m.geometry, seed=m.seed, params_hash=self.params_hash, task_hash=self.hashes[i],
            eval=m.eval_for(sh.split), **self.options)


def make_tasks(plan, out_dir: str, pair_timeout: float, lock: bool = True, lock_timeout: float | None = None,
               force: bool = False, verify: bool = False) -> TaskList:
    """The ShardTasks of every planned shard (deterministic shard -> pairs assignment), see TaskList."""
    return TaskList(plan, out_dir, pair_timeout, lock, lock_timeout, force, verify)


def parse_part(text: str) -> tuple[int, int]:
    """``--part I/N`` as (I, N): 0 <= I < N; ConfigError naming the value otherwise."""
    m = re.fullmatch(r"(\d+)/(\d+)", text.strip())
    if m is None or not int(m[1]) < int(m[2]):
        raise ConfigError(f"--part {text!r}: expected I/N with 0 <= I < N (this build's slice I of N, "
                          f"e.g. 0/100 for the first of 100 jobs)")
    return int(m[1]), int(m[2])


def cmd_build(args) -> int:
    from ..manifest import load_manifest
    from ..plan import make_plan
    from ..plan.cli import check_inputs
    from .progress import Progress, summary_table

    if args.jobs < 1:
        raise ConfigError(f"--jobs must be >= 1, got {args.jobs}")
    if args.pair_timeout <= 0:
        raise ConfigError(f"--pair-timeout must be > 0, got {args.pair_timeout}")
    if args.lock_timeout is not None and args.lock_timeout < 0:
        raise ConfigError(f"--lock-timeout must be >= 0 seconds, got {args.lock_timeout}")
    if args.scheduler and args.backend != "dask":
        raise ConfigError("--scheduler needs --backend dask")
    part = parse_part(args.part) if args.part is not None else None
    try:
        plan = make_plan(load_manifest(args.manifest))
        check_inputs(plan)
        return build(plan, Path(args.out), jobs=args.jobs, backend=args.backend, scheduler=args.scheduler,
                     pair_timeout=args.pair_timeout, force=args.force, quiet=args.quiet, lock=not args.no_lock,
                     lock_timeout=args.lock_timeout, progress_cls=Progress, summary=summary_table, part=part,
                     verify=args.verify)
    except (OSError, LockTimeout) as e:  # inputs unreadable, the folder not writable, full, locked too long
        print(f"datagen build: error: {describe_oserror(e) if isinstance(e, OSError) else e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("datagen build: interrupted; complete shards are kept, rerun the same command to resume",
              file=sys.stderr)
        return 130


def _provenance(plan) -> dict:
    """What built a folder: recorded in build.json and index.json, checked by the next build."""
    return {"dataset": plan.manifest.dataset["name"], "manifest": str(plan.manifest.path),
            "manifest_hash": plan.manifest_hash, "params_hash": plan.params_hash}


def _previous_provenance(out: Path) -> dict | None:
    """What the folder was last built from: index.json (a complete build), else build.json."""
    from ..shards.writer import INDEX_NAME

    for name in (INDEX_NAME, "build.json"):
        try:
            body = json.loads((out / name).read_text())
        except (OSError, ValueError):
            continue
        if isinstance(body, dict) and isinstance(body.get("dataset"), str) and body.get("manifest_hash"):
            return body
    return None


def _check_owner(out: Path, plan, force: bool, quiet: bool) -> None:
    """Refuse a folder that holds another dataset (unless ``force``); say when the manifest changed."""
    prev, now = _previous_provenance(out), _provenance(plan)
    if prev is None or prev["manifest_hash"] == now["manifest_hash"]:
        return
    if prev["dataset"] != now["dataset"] and not force:
        raise ConfigError(
            f"{out} holds dataset {prev['dataset']!r} (manifest {prev.get('manifest')}, manifest hash "
            f"{prev['manifest_hash']}), not {now['dataset']!r} (manifest {now['manifest']}, manifest hash "
            f"{now['manifest_hash']}): choose another --out, or pass --force to rebuild the folder")
    if not quiet:
        print(f"datagen build: {out} was built from manifest hash {prev['manifest_hash'][:16]}, now "
              f"{now['manifest_hash'][:16]}: every shard whose task changed is rebuilt", file=sys.stderr)


def _shard_lock(out: Path, name: str, enabled: bool, blocking: bool = True):
    return exclusive(work_file(out, name, ".lock"), blocking=blocking) if enabled else nullcontext(True)


def _temp_owner(out: Path, tmp: Path) -> str | None:
    """The shard whose file a temporary file would become (``train/shard-00000.parquet``), None
    for a folder-level file."""
    from ..shards.writer import MARKER_SUFFIX, SHARD_PATH_RE

    final = tmp.name[1:].rsplit(".tmp-", 1)[0].removesuffix(MARKER_SUFFIX)
    try:
        name = (tmp.parent / final).relative_to(out).as_posix()
    except ValueError:
        return None
    return name if SHARD_PATH_RE.match(name) else None


def _tidy(out: Path, plan_names: set[str], lock: bool) -> None:
    """Remove what killed runs left (temporary files) and the shards of other plans. Run with
    the folder lock held: only files whose writer is gone (whose lock is free) are touched. One
    walk of the folder, ``.work`` (a journal and a lock per shard) not entered."""
    from ..shards.writer import SHARD_PATH_RE, folder_files, marker_path, temps_of

    shards, temps = folder_files(out, skip=(WORK_DIR,))
    for tmp in (out / t for t in temps):
        owner = _temp_owner(out, tmp)
        if owner is None:  # folder-level: written only under the folder lock, which we hold
            tmp.unlink(missing_ok=True)
            continue
        with _shard_lock(out, owner, lock, blocking=False) as taken:
            if taken:
                tmp.unlink(missing_ok=True)
    for name in shards:
        if SHARD_PATH_RE.match(name) and name not in plan_names:
            p = out / name
            with _shard_lock(out, name, lock, blocking=False) as taken:
                if taken:
                    for f in (marker_path(p), p, *temps_of(p, marker_path(p))):
                        f.unlink(missing_ok=True)


def _folder_locker(out: Path, lock: bool, lock_timeout: float | None):
    """A factory of ``with`` contexts holding ``OUT/.work/build.lock`` (held while the folder-level
    files change: build.json, index.json, the card, the failures table, the tidying); checks first
    that the file system has working locks (``nullcontext`` with ``lock=False``)."""
    (out / WORK_DIR).mkdir(parents=True, exist_ok=True)
    if not lock:
        return nullcontext
    path = out / WORK_DIR / FOLDER_LOCK
    probe(path)
    return lambda: exclusive(path, lock_timeout)


def start_build(plan, out: Path, tasks: TaskList, mine, jobs: int = 1, quiet: bool = True, lock: bool = True,
                lock_timeout: float | None = None):
    """The coordinator's start: under the folder lock the folder is claimed (``_check_owner``),
    tidied (``_tidy``) and stamped (``build.json``); then the shards ``mine`` (indices into
    ``tasks``) are split into complete and to build, and ``index.json`` and the card are removed
    when some are to build. Returns (the folder lock's context factory, results of the complete
    shards, indices of the shards to build)."""
    from ..shards.card import CARD_NAME
    from ..shards.writer import INDEX_NAME, atomic_write_bytes

    locked = _folder_locker(out, lock, lock_timeout)
    force, verify = tasks.options["force"], tasks.options["verify"]
    with locked():
        _check_owner(out, plan, force, quiet)
        _tidy(out, set(tasks.names), lock)
        # what built this folder (the audit reads it)
        atomic_write_bytes(out / "build.json", json.dumps(_provenance(plan), indent=1).encode())
    results, todo = split_completed(tasks, mine, jobs, force, verify)
    if todo:
        with locked():
            (out / INDEX_NAME).unlink(missing_ok=True)  # the folder is no longer what it lists
            (out / CARD_NAME).unlink(missing_ok=True)
    return locked, results, todo


def write_outputs(out: Path, plan, results: list[ShardResult]) -> int:
    """Write the failures table (each shard's failed pairs, as its marker holds them),
    ``index.json`` and the card, for ``results``: every shard of the plan, complete. Call it with
    the folder lock held. Returns the number of failed pairs."""
    from ..shards.writer import FAILURES_PATH, ShardInfo, write_failures, write_index

    results = sorted(results, key=lambda r: r.name)
    failures = [f for r in results for f in r.failures]
    fpath = write_failures(out / FAILURES_PATH, failures)
    by_split: dict[str, list] = {}
    for r in results:
        by_split.setdefault(r.name.split("/", 1)[0], []).append(
            ShardInfo(r.rows, r.bytes, r.sha256, out / r.name, r.task_hash))
    write_index(out, by_split, fpath.path, _provenance(plan))
    write_card(out, plan, len(failures))
    return len(failures)


def _run_engine(tasks: TaskList, todo: list[int], backend: str, scheduler: str | None, jobs: int,
                progress) -> list[ShardResult | ShardError]:
    """Build the shards ``todo`` on the engine; their ShardTasks are made as the engine takes them."""
    if not todo:
        return []
    queue = (tasks[i] for i in todo)
    hooks = {"on_result": progress.shard_done, "on_start": progress.shard_started} if progress else {}
    if backend == "dask":
        from .dask import run_dask
        return run_dask(queue, scheduler=scheduler, jobs=jobs, **hooks)
    from .local import run_local
    return run_local(queue, jobs=jobs, **hooks)


def build(plan, out: Path, jobs: int = 1, backend: str = "local", scheduler: str | None = None,
          pair_timeout: float = 300.0, force: bool = False, quiet: bool = True, progress_cls=None,
          summary=None, lock: bool = True, lock_timeout: float | None = None, part: tuple[int, int] | None = None,
          verify: bool = False) -> int:
    """Build the shards of ``plan`` into ``out`` (with ``part=(I, N)``, the shards I, I+N, I+2N,
    ... of ``plan.shards`` only); returns the exit status: 0, 3 if pairs or shards failed, 1 if
    an environment error (disk full, permissions, locks) ended the build. Shards that could not be
    built are named on stderr, one line each; then no index is written. The build that finds
    every shard of the plan complete at its end (by markers) writes the failures table,
    ``index.json`` and the card; a part that finishes before the others says so and writes none.
    ``verify``: complete shards are re-hashed (``jobs`` threads) and rebuilt when they differ."""
    tasks = make_tasks(plan, str(out), pair_timeout, lock, lock_timeout, force, verify)
    mine = range(len(tasks)) if part is None else range(part[0], len(tasks), part[1])
    locked, results, todo = start_build(plan, out, tasks, mine, jobs, quiet, lock, lock_timeout)
    progress = progress_cls(sum(tasks.n_pairs[i] for i in mine), quiet) if progress_cls else None
    try:
        if progress:
            progress.skipped(results)
        results += _run_engine(tasks, todo, backend, scheduler, jobs, progress)
    finally:
        if progress:
            progress.close()
    errors = [r for r in results if isinstance(r, ShardError)]
    results = sorted((r for r in results if isinstance(r, ShardResult)), key=lambda r: r.name)
    label = "" if part is None else f" of part {part[0]}/{part[1]}"
    if errors:
        for e in sorted(errors, key=lambda e: e.name):
            print(f"datagen build: error: {e}", file=sys.stderr)
        print(f"datagen build: {len(results)} of {len(mine)} shards{label} complete (kept, no index.json written); "
              f"{'fix the cause, then ' if any(e.environment for e in errors) else ''}"
              f"rerun the same command to build the rest", file=sys.stderr)
        return 1 if any(e.environment for e in errors) else 3
    rest = [] if part is None else [i for i in range(len(tasks)) if i % part[1] != part[0]]
    with locked():
        others, missing = split_completed(tasks, rest)  # the other parts' shards, by their markers
        failed = sum(len(r.failures) for r in results) if missing else write_outputs(out, plan, results + others)
    if summary is not None:
        print(summary(results, plan), file=sys.stderr if quiet else sys.stdout)
    if missing:
        print(f"datagen build: part {part[0]}/{part[1]} complete ({len(mine)} shards, "
              f"{sum(not r.skipped for r in results)} built now); {len(missing)} of the plan's {len(tasks)} "
              f"shards are not complete yet (other parts), so no index.json yet: the build that finds every "
              f"shard complete writes it", file=sys.stderr)
    return 3 if failed else 0
