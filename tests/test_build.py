"""`datagen build`: byte determinism across worker counts and engines, failure isolation (bad
assets, crashing and hanging pairs), validation of the output. Resume after kill -9, locks and
exit codes: tests/test_resume.py."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from datagen.cli import main as cli
from datagen.shards.writer import FAILURES_PATH

SMALL_GEOMETRY = """
[geometry]
n_points = 2048
n_anchors = 256
n_completion = 64
"""


def manifest(tmp_path: Path, body: str, name="m.toml") -> Path:
    p = tmp_path / name
    p.write_text(body + SMALL_GEOMETRY)
    return p


DEMO_LIKE = """
[dataset]
seed = 11
[characters]
procedural = { count = 2, seed = 1 }
[motions]
procedural = true
[splits.test]
characters = { last = 1 }
motions = { last = 1 }
[splits.train]
characters = "rest"
motions = "rest"
[pairs]
targets_per_source = 2
source_frames = { mode = "stride", count = 1, stride = 10, start = 5 }
finger_prob = 0.5
[shards]
pairs_per_shard = 4
"""


@pytest.fixture(autouse=True)
def cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("DATAGEN_CACHE", str(tmp_path_factory.getbasetemp() / "datagen-cache"))


def shard_bytes(out: Path) -> dict[str, bytes]:
    return {p.relative_to(out).as_posix(): p.read_bytes() for p in sorted(out.rglob("shard-*.parquet"))}


def test_jobs_1_and_2_give_identical_bytes_and_validate(tmp_path):
    m = manifest(tmp_path, DEMO_LIKE)
    assert cli(["build", str(m), "--out", str(tmp_path / "a"), "--jobs", "1", "--quiet"]) == 0
    assert cli(["build", str(m), "--out", str(tmp_path / "b"), "--jobs", "2", "--quiet"]) == 0
    a, b = shard_bytes(tmp_path / "a"), shard_bytes(tmp_path / "b")
    assert len(a) >= 3 and a == b
    assert cli(["validate", str(tmp_path / "a")]) == 0
    index = json.loads((tmp_path / "a" / "index.json").read_text())
    assert sum(s["rows"] for s in index["shards"]) == index["rows"] > 0
    # rows of one source are adjacent; metadata names the manifest, project and CGAL versions
    t = pq.read_table(tmp_path / "a" / index["shards"][0]["path"])
    meta = json.loads(t.schema.metadata[b"datagen"])
    assert {"params_hash", "cgal_version", "datagen_version", "schema_version"} <= set(meta)
    # re-running the same command skips the complete shards (by their markers) and changes nothing
    before = {p: p.stat().st_mtime_ns for p in (tmp_path / "a").rglob("shard-*.parquet")}
    assert cli(["build", str(m), "--out", str(tmp_path / "a"), "--quiet"]) == 0
    assert before == {p: p.stat().st_mtime_ns for p in (tmp_path / "a").rglob("shard-*.parquet")}
    # a corrupted shard is rebuilt, to the same bytes
    victim = sorted((tmp_path / "a").rglob("shard-*.parquet"))[0]
    victim.write_bytes(victim.read_bytes()[:100])
    assert cli(["build", str(m), "--out", str(tmp_path / "a"), "--quiet"]) == 0
    assert shard_bytes(tmp_path / "a") == b


def test_dask_local_cluster_gives_identical_bytes(tmp_path):
    distributed = pytest.importorskip("dask.distributed", reason="dask[distributed] is a dev extra")
    m = manifest(tmp_path, DEMO_LIKE)
    assert cli(["build", str(m), "--out", str(tmp_path / "local"), "--quiet"]) == 0
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        assert cli(["build", str(m), "--out", str(tmp_path / "dask"), "--backend", "dask",
                    "--scheduler", cluster.scheduler_address, "--quiet"]) == 0
    assert shard_bytes(tmp_path / "local") == shard_bytes(tmp_path / "dask")


def _nan_weights_glb(src: Path, dst: Path) -> None:
    """Copy a GLB and overwrite the first vertex's WEIGHTS_0 with NaN."""
    import struct

    data = bytearray(src.read_bytes())
    jlen = struct.unpack_from("<I", data, 12)[0]
    doc = json.loads(data[20:20 + jlen])
    bin_start = 20 + jlen + 8
    acc = doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"]["WEIGHTS_0"]]
    view = doc["bufferViews"][acc["bufferView"]]
    off = bin_start + view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    struct.pack_into("<ffff", data, off, *([float("nan")] * 4))
    dst.write_bytes(bytes(data))


def test_faults_are_isolated_and_recorded(tmp_path, monkeypatch):
    from datagen.assets.bvh import read_bvh, write_bvh
    from datagen.assets.procedural import write_character
    from datagen.manifest import load_manifest
    from datagen.plan import make_plan

    bad = tmp_path / "bad"
    (bad / "chars").mkdir(parents=True)
    (bad / "clips").mkdir()
    good = write_character(bad / "good.glb", 2)
    (bad / "chars" / "truncated.glb").write_bytes((bad / "good.glb").read_bytes()[:5000])
    _nan_weights_glb(bad / "good.glb", bad / "chars" / "nan_weights.glb")
    (bad / "good.glb").rename(bad / "chars" / "good.glb")
    body = DEMO_LIKE.split("[splits.test]")[0].replace("procedural = { count = 2, seed = 1 }",
                                                      'globs = ["bad/chars/*.glb"]')
    body += """
[pairs]
targets_per_source = 2
source_frames = { mode = "stride", count = 1, stride = 10, start = 3 }
rest_source_prob = 0.0
[motions.joint_map]
[shards]
pairs_per_shard = 6
"""
    body = body.replace("[motions]\nprocedural = true", '[motions]\nprocedural = true\nglobs = ["bad/clips/*.bvh"]')
    m = manifest(tmp_path, body)
    # a valid BVH whose joints match nothing on the character, by name or by shape (all at one point)
    from datagen.plan import ensure_procedural
    clip = read_bvh(sorted((ensure_procedural(load_manifest(m)) / "motions").glob("*.bvh"))[0])
    clip.joint_names = [f"Unknown{i}" for i in range(clip.n_joints)]
    clip.offsets = np.zeros_like(clip.offsets)
    clip.translations = np.zeros_like(clip.translations)
    write_bvh(clip, bad / "clips" / "zz_unknown_joints.bvh")

    plan = make_plan(load_manifest(m))
    pairs = plan.pairs()
    bad_chars = {"truncated.glb"}  # nan_weights.glb: its NaN rows repaired (not strict_weights)
    expected = {p.pair_id: ("load_character" if p.character in bad_chars else "retarget")
                for p in pairs if p.character in bad_chars
                or "zz_unknown_joints.bvh" in (p.source.motion, p.target.motion)}
    healthy = [p for p in pairs if p.pair_id not in expected]
    assert len(healthy) >= 4, "the manifest must leave healthy pairs"
    crash, hang = healthy[0].pair_id, healthy[-1].pair_id
    expected[crash], expected[hang] = "crash", "timeout"
    monkeypatch.setenv("DATAGEN_FAILPOINT", f"{crash}=crash;{hang}=hang")

    out = tmp_path / "out"
    rc = cli(["build", str(m), "--out", str(out), "--jobs", "2", "--pair-timeout", "10", "--quiet"])
    assert rc == 3
    fails = pq.read_table(out / FAILURES_PATH).to_pylist()
    got = {f["pair_id"]: f["stage"] for f in fails}
    assert got == expected
    reasons = {f["pair_id"]: f for f in fails}
    assert reasons[crash]["exception"] == "WorkerCrash" and reasons[hang]["exception"] == "PairTimeout"
    for f in fails:
        if f["stage"] == "load_character":
            assert f["exception"] in ("AssetFormatError", "SkinError"), f
            assert "truncated.glb" in f["message"]
        if f["stage"] == "retarget":
            assert f["exception"] == "RetargetError"
    rows = {pid for p in out.rglob("shard-*.parquet") for ids in pq.read_table(p, columns=["pair_id"])["pair_id"].to_pylist()
            for pid in ids}
    assert rows == {p.pair_id for p in pairs} - set(expected)
    assert cli(["validate", str(out)]) == 0
    assert not [p for p in out.rglob("*") if ".tmp" in p.name]


def test_build_usage_errors(tmp_path, capsys):
    m = manifest(tmp_path, DEMO_LIKE)
    assert cli(["build", str(m), "--out", str(tmp_path / "o"), "--jobs", "0"]) == 1
    assert "--jobs must be >= 1" in capsys.readouterr().err
    assert cli(["validate", str(tmp_path), "--jobs", "0"]) == 1
    assert "--jobs must be >= 1, got 0" in capsys.readouterr().err
    assert cli(["build", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "o")]) == 1
    bad = manifest(tmp_path, DEMO_LIKE + "\n[extra]\n", name="bad.toml")
    assert cli(["plan", str(bad)]) == 1
