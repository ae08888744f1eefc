"""Child-process entry of ``run_for_shard``: ``python -m datagen.executors.child TASK.json``.

Builds one shard: loads the characters and clips it needs, retargets, synthesizes every pair
(source work once per source), writes the shard atomically, then its failures file and its
completion marker, and prints a ShardResult as one JSON line. Before each source and pair it
appends ``source <id>`` / ``pair <id>`` to the journal, so the parent can attribute a crash or a
hang. A test-only failpoint, ``DATAGEN_FAILPOINT="<pair id>=crash;<pair id>=hang"``, makes the
named pairs kill the process (SIGSEGV) or hang.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import time

FAILPOINT_ENV = "DATAGEN_FAILPOINT"


def _failpoints() -> dict[str, str]:
    out = {}
    for item in os.environ.get(FAILPOINT_ENV, "").split(";"):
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
    from ..assets.bvh import read_bvh
    from ..assets.loader import load_character
    from ..assets.motion import Pose
    from ..assets.retarget import retarget
    from ..manifest import derive_rng
    from ..pair import PairParams, Skinner, StageTimer, make_pair, make_source
    from ..poses import apply_finger_pose, apply_twist, finger_pose, identity_pose, twist_pose
    from ..shards.schema import SchemaMeta
    from ..shards.writer import write_marker, write_shard
    from .base import failures_file

    journal = journal or _Journal(os.devnull)
    fail_at = _failpoints()
    geo, pairs_cfg = task.geometry, task.pairs_cfg
    params = PairParams.from_manifest(geo, pairs_cfg["skinning"])
    split = task.name.split("/", 1)[0]
    timer = StageTimer()
    characters: dict = {}
    motions: dict = {}
    poses: dict = {}  # (character, motion) -> Pose of every frame needed
    failures = [dict(f) for f in task.exclude.values()]
    records = []

    def fail(pair, stage, exc):
        failures.append({"pair_id": pair["pair_id"], "split": split, "stage": stage,
                         "exception": type(exc).__name__, "message": str(exc)[:2000]})

    # frames needed per (character, clip), so each clip is retargeted once
    needed: dict[tuple[str, str], set[int]] = {}
    for s in task.sources:
        for ref in [s["source"], *(p["target"] for p in s["pairs"])]:
            if ref["motion"] != "rest":
                needed.setdefault((s["character"], ref["motion"]), set()).add(int(ref["frame"]))

    def character(cid):
        if cid not in characters:
            try:
                characters[cid] = load_character(task.characters[cid], strict=task.strict_weights)
            except Exception as e:  # recorded per pair below
                characters[cid] = e
        return characters[cid]

    def pose_for(cid, ref, rng):
        c = characters[cid]
        if ref["motion"] == "rest":
            pose = identity_pose(c.n_joints)
        else:
            key = (cid, ref["motion"])
            if key not in poses:
                mid = ref["motion"]
                if mid not in motions:
                    with timer("load_motion"):
                        motions[mid] = read_bvh(task.motions[mid])
                frames = sorted(needed[key])
                with timer("retarget"):
                    p = retarget(motions[mid], c, frames=frames, joint_map=task.motions_cfg["joint_map"] or None,
                                 root=task.motions_cfg["root_translation"])
                poses[key] = (frames, p)
            frames, p = poses[key]
            i = frames.index(int(ref["frame"]))
            pose = Pose(p.rotations[i:i + 1].copy(), p.root_translation[i:i + 1].copy())
        if rng.random() < pairs_cfg["finger_prob"]:
            apply_finger_pose(pose, finger_pose(c, rng))
        if pairs_cfg["twist_deg"] > 0:
            apply_twist(pose, twist_pose(c, rng, pairs_cfg["twist_deg"]))
        return pose

    for s in task.sources:
        cid = s["character"]
        live = [p for p in s["pairs"] if p["pair_id"] not in task.exclude]
        if not live:
            continue
        source_id = f"{cid}|{s['source']['motion']}:{s['source']['frame']}"
        journal.mark("source " + source_id)
        timer.current = "load_character"
        c = character(cid)
        if isinstance(c, Exception):
            for p in live:
                fail(p, "load_character", c)
            continue
        try:
            skinner = Skinner(c, params.skinning)
            rng = derive_rng(task.seed, "source", split, source_id)
            src_pose = pose_for(cid, s["source"], rng)
            src = make_source(skinner, src_pose, params, rng, timer)
        except Exception as e:
            for p in live:
                fail(p, timer.current or "source", e)
            continue
        for p in live:
            journal.mark("pair " + p["pair_id"])
            if p["pair_id"] in fail_at:
                _trigger(fail_at[p["pair_id"]])
            try:
                rng = derive_rng(task.seed, "pair", p["pair_id"])
                tgt_pose = pose_for(cid, p["target"], rng)
                ids = {"pair_id": p["pair_id"], "split": split, "character": cid,
                       "source_motion": s["source"]["motion"], "source_frame": int(s["source"]["frame"]),
                       "target_motion": p["target"]["motion"], "target_frame": int(p["target"]["frame"])}
                records.append(make_pair(skinner, src, tgt_pose, params, rng, ids, timer))
            except Exception as e:
                fail(p, timer.current or "pair", e)

    meta = SchemaMeta(geo["n_points"], geo["n_anchors"], geo["n_completion"], geo["point_dtype"],
                      task.manifest_hash)
    with timer("write"):
        info = write_shard(records, task.path, meta)
    failures.sort(key=lambda f: f["pair_id"])
    ff = failures_file(task)
    tmp = ff.with_name(ff.name + ".tmp")
    tmp.write_text(json.dumps({"failures": failures}))
    os.replace(tmp, ff)
    write_marker(task.path, info)  # last: the shard is complete
    return {"name": task.name, "rows": info.rows, "bytes": info.bytes, "sha256": info.sha256,
            "failures": failures, "seconds": timer.seconds}


def main(argv: list[str]) -> int:
    from .base import ShardTask, journal_file

    task = ShardTask(**json.loads(open(argv[0]).read()))
    result = build_shard(task, _Journal(journal_file(task)))
    sys.stdout.write(json.dumps(result) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
