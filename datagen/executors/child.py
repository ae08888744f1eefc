"""Child-process entry of ``run_for_shard``: ``python -m datagen.executors.child TASK.json``.

Builds one shard: loads the characters and clips it needs, retargets, synthesizes every pair
(source work once per source), writes the shard atomically, then its failures file and its
completion marker, and prints a ShardResult as one JSON line. Before each source and pair it
appends ``source <id>`` / ``pair <id>`` to the journal, so the parent can attribute a crash or a
hang; an error of the shard itself (writing it, say) appends ``fatal``. A test-only failpoint,
``DATAGEN_FAILPOINT="<pair id>=crash;<pair id>=hang"`` in the environment of ``datagen build``
(carried to every worker in the task), makes the named pairs kill the process (SIGSEGV) or hang.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import time

def _failpoints(spec: str) -> dict[str, str]:
    out = {}
    for item in spec.split(";"):
        if "=" in item:
            pid, action = item.rsplit("=", 1)
            out[pid] = action
    return out


def _trigger(action: str) -> None:
    if action == "crash":
        os.kill(os.getpid(), signal.SIGSEGV)
    elif action == "hang":
        while True:
            time.sleep(3600)


class _Journal:
    def __init__(self, path):
        self.fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)

    def mark(self, line: str) -> None:
        os.write(self.fd, (line + "\n").encode())


def build_shard(task, journal=None) -> dict:
    """Compute and write one shard. Returns the ShardResult fields as a dict."""
    from ..inputs import ShardInputs, pair_rng, source_rng
    from ..manifest import SourceSpec
    from ..pair import PairParams, StageTimer, make_pair, make_source
    from ..shards.schema import SchemaMeta
    from ..shards.writer import atomic_write_bytes, write_marker, write_shard
    from .base import failures_file

    journal = journal or _Journal(os.devnull)
    fail_at = _failpoints(task.failpoints)
    geo = task.geometry
    params = PairParams.from_manifest(geo, task.pairs_cfg["skinning"], task.eval)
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
            for p in live:
                fail(p, timer.current or "source", e)
            continue
        for p in live:
            journal.mark("pair " + p.pair_id)
            if p.pair_id in fail_at:
                _trigger(fail_at[p.pair_id])
            try:
                rng = pair_rng(task.seed, p.pair_id)
                tgt_pose = inputs.pose(s.character, p.target, rng)
                records.append(make_pair(skinner, src, tgt_pose, params, rng, p.record_ids(), timer))
            except Exception as e:
                fail(p, timer.current or "pair", e)

    meta = SchemaMeta(geo["n_points"], geo["n_anchors"], geo["n_completion"], geo["point_dtype"],
                      task.manifest_hash, params.eval and params.eval.config())
    with timer("write"):
        info = write_shard(records, task.path, meta)
    failures.sort(key=lambda f: f["pair_id"])
    atomic_write_bytes(failures_file(task), json.dumps({"failures": failures}).encode())
    write_marker(task.path, info)  # last: the shard is complete
    return {"name": task.name, "rows": info.rows, "bytes": info.bytes, "sha256": info.sha256,
            "failures": failures, "seconds": timer.seconds}


def main(argv: list[str]) -> int:
    from .base import ShardTask, journal_file

    task = ShardTask(**json.loads(open(argv[0]).read()))
    journal = _Journal(journal_file(task))
    try:
        result = build_shard(task, journal)
    except BaseException:  # per-pair errors are caught inside: this one is the shard's own
        journal.mark("fatal")
        raise
    sys.stdout.write(json.dumps(result) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
