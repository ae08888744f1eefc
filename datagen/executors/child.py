"""Child-process entry of ``run_for_shard``: ``python -m datagen.executors.child SHARD``.

Reads its ShardTask as one JSON line on stdin and builds the shard: loads the characters and
clips it needs, retargets, synthesizes every pair (source work once per source), writes the
shard atomically, then its completion marker, and prints a ShardResult as one JSON line. Before
each source and pair it appends ``source <id>`` / ``pair <id>`` to the journal (``write`` before
writing the file), so the parent can attribute a crash or a hang; an error of the shard itself
(an environment error such as a full disk, wherever it happens, or a bug) appends ``fatal`` and
is printed as ``{"fatal": {"message", "environment"}}`` (one line; the traceback goes to stderr).

It never outlives its babysitter: on Linux the parent-death signal (``PR_SET_PDEATHSIG``) kills
it when the babysitter's thread dies, and everywhere a thread watching stdin (a pipe the
babysitter holds open) ends it at end of file. SHARD in the command line only names it in ``ps``.

A test-only failpoint, ``DATAGEN_FAILPOINT="<pair id>=crash;<pair id>=hang;<pair id>=enospc"``
in the environment of ``datagen build`` (carried to every worker in the task), makes the named
pairs kill the process (SIGSEGV), hang, or fail as on a full disk.
"""

from __future__ import annotations

import ctypes
import errno
import json
import os
import signal
import sys
import threading
import time
import traceback

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>

def _failpoints(spec: str) -> dict[str, str]:
    out = {}
    for item in spec.split(";"):
        if "=" in item:
            pid, action = item.rsplit("=", 1)
            out[pid] = action
    return out


def _trigger(action: str, path) -> None:
    if action == "crash":
        os.kill(os.getpid(), signal.SIGSEGV)
    elif action == "hang":
        while True:
            time.sleep(3600)
    elif action == "enospc":
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))


class _Journal:
    def __init__(self, path):
        self.fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)

    def mark(self, line: str) -> None:
        os.write(self.fd, (line + "\n").encode())


def build_shard(task, journal=None) -> dict:
    """Compute and write one shard. Returns the ShardResult fields as a dict."""
    from ..inputs import ShardInputs, pair_rng, source_rng
    from ..plan import SourceSpec
    from ..pair import PairParams, StageTimer, make_pairs, make_source, make_target
    from ..shards.schema import SchemaMeta
    from ..shards.writer import temp_path, write_marker, write_shard
    from .base import is_environment_error

    journal = journal or _Journal(os.devnull)
    fail_at = _failpoints(task.failpoints)
    geo = task.geometry
    params = PairParams.from_manifest(geo, task.pairs_cfg["skinning"], task.eval, task.pairs_cfg)
    split = task.name.split("/", 1)[0]
    timer = StageTimer()
    sources = [SourceSpec.from_dict(d) for d in task.sources]
    inputs = ShardInputs(sources, task.characters, task.motions, task.pairs_cfg, task.motions_cfg,
                         task.strict_weights, timer)
    failures = [dict(f) for f in task.exclude.values()]
    records = []

    def fail(pair, stage, exc):
        failures.append({"pair_id": pair.pair_id, "split": split, "stage": stage,
                         "exception": type(exc).__name__, "message": str(exc)[:2000]})

    for s in sources:
        live = [p for p in s.pairs if p.pair_id not in task.exclude]
        if not live:
            continue
        journal.mark("source " + s.source_id)
        try:
            with timer("load_character"):
                inputs.character(s.character)
            skinner = inputs.skinner(s.character, params.skinning)
            rng = source_rng(task.seed, split, s.source_id)
            src = make_source(skinner, inputs.pose(s.character, s.source, rng), params, rng, timer)
        except Exception as e:
            if is_environment_error(e):
                raise
            for p in live:
                fail(p, timer.current or "source", e)
            continue
        targets, made = [], []
        for p in live:
            journal.mark("pair " + p.pair_id)
            try:
                if p.pair_id in fail_at:
                    _trigger(fail_at[p.pair_id], temp_path(task.path))
                rng = pair_rng(task.seed, p.pair_id)
                tgt_pose = inputs.pose(s.character, p.target, rng)
                targets.append(make_target(skinner, src, tgt_pose, params, rng, p.record_ids(), timer))
                made.append(p)
            except Exception as e:
                if is_environment_error(e):  # not the pair's fault: the shard fails, a rerun retries it
                    raise
                fail(p, timer.current or "pair", e)
        try:  # the source's frame holds every target made: its pairs are finished together
            records += make_pairs(skinner, src, targets, params, timer)
        except Exception as e:
            if is_environment_error(e):
                raise
            for p in made:
                fail(p, timer.current or "pair", e)

    meta = SchemaMeta(geo["n_points"], geo["n_anchors"], geo["n_completion"], geo["point_dtype"],
                      task.params_hash, geo["target_surface"], task.task_hash, params.eval and params.eval.config(),
                      geo["projection"])
    journal.mark("write")
    with timer("write"):
        info = write_shard(records, task.path, meta)
    failures.sort(key=lambda f: f["pair_id"])
    write_marker(task.path, info, failures)  # last: the shard is complete
    return {"name": task.name, "rows": info.rows, "bytes": info.bytes, "sha256": info.sha256,
            "failures": failures, "seconds": timer.seconds, "task_hash": task.task_hash}


def _die_with_parent(babysitter_pid: str | None) -> None:
    """End this process when the babysitter that started it dies (see the module docstring)."""
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
        except (OSError, AttributeError):
            pass  # no prctl: the stdin watcher below still ends us
    if babysitter_pid is not None and str(os.getppid()) != babysitter_pid:
        os._exit(1)  # the babysitter died before the signal was armed

    def watch():
        try:
            while os.read(0, 1 << 12):
                pass
        finally:
            os._exit(1)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def main(argv: list[str]) -> int:
    from .base import PARENT_ENV, ShardTask, describe_oserror, is_environment_error, journal_file

    line = sys.stdin.buffer.readline()
    if not line.endswith(b"\n"):
        return 1  # the babysitter is gone
    _die_with_parent(os.environ.get(PARENT_ENV))
    task = ShardTask(**json.loads(line))
    journal = None
    try:
        journal = _Journal(journal_file(task))
        result = build_shard(task, journal)
    except BaseException as e:  # per-pair errors are caught inside: this one is the shard's own
        if isinstance(e, OSError):
            message = describe_oserror(e)
        else:
            message = f"{type(e).__name__}: {' '.join(str(e).split())[:500]} (traceback in {task.work_file('.stderr')})"
        try:
            traceback.print_exc()
        except OSError:  # stderr is a file on the full disk
            pass
        print(json.dumps({"fatal": {"message": message, "environment": is_environment_error(e)}}), flush=True)
        if journal is not None:
            try:
                journal.mark("fatal " + message)
            except OSError:
                pass
        return 1
    sys.stdout.write(json.dumps(result) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
