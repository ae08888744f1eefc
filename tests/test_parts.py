"""``datagen build --part I/N``: the elements of a job array build disjoint slices of the plan into
one folder, each shard once; the build that finds every shard complete writes index.json and the
card, the same bytes as one plain build. Builds are counted in the shard journals."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from test_resume import DEADLINE, builds_per_shard, shard_names, start_build, temps, tiny, work_name

from datagen.cli import main as cli
from datagen.shards.writer import FAILURES_PATH


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("datagen-cache")


@pytest.fixture(autouse=True)
def _cache(cache, monkeypatch):
    monkeypatch.setenv("DATAGEN_CACHE", str(cache))


@pytest.fixture(scope="module")
def plain(tmp_path_factory, cache):
    """One plain build of the tiny manifest (4 shards): (manifest, folder)."""
    monkeypatch = pytest.MonkeyPatch()
    monkeypatch.setenv("DATAGEN_CACHE", str(cache))
    d = tmp_path_factory.mktemp("plain")
    m = tiny(d / "tiny.toml")
    assert cli(["build", str(m), "--out", str(d / "out"), "--jobs", "2", "--quiet"]) == 0
    monkeypatch.undo()
    return m, d / "out"


def sha256s(out: Path) -> dict[str, str]:
    """sha256 of every shard file of ``out``, by its path in the folder."""
    return {p.relative_to(out).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(out.rglob("shard-*.parquet"))}


def journal_names(shards) -> set[str]:
    return {work_name(n, ".journal") for n in shards}


@pytest.mark.parametrize("bad", ["3/3", "1/0", "-1/2", "a/2", "2", "0/2/1", ""])
def test_part_must_be_i_of_n(plain, tmp_path, capsys, bad):
    m, _ = plain
    assert cli(["build", str(m), "--out", str(tmp_path / "out"), f"--part={bad}"]) == 1
    err = capsys.readouterr().err
    assert f"--part {bad!r}: expected I/N with 0 <= I < N" in err
    assert not (tmp_path / "out").exists()


def test_parts_build_the_plan_once_and_the_last_writes_the_index(plain, tmp_path, capsys):
    m, ref = plain
    out, names, n = tmp_path / "out", shard_names(m), 3
    assert len(names) == 4  # parts of 2, 1 and 1 shards
    for i in range(n):
        assert cli(["build", str(m), "--out", str(out), "--part", f"{i}/{n}", "--quiet"]) == 0
        err = capsys.readouterr().err
        assert set(builds_per_shard(out)) == journal_names(names[j] for j in range(len(names)) if j % n <= i)
        if i < n - 1:
            left = sum(1 for j in range(len(names)) if j % n > i)
            assert f"part {i}/{n} complete ({len(names[i::n])} shards, {len(names[i::n])} built now)" in err
            assert f"{left} of the plan's {len(names)} shards are not complete yet" in err
            assert not (out / "index.json").exists() and not (out / "README.md").exists()
    assert set(builds_per_shard(out).values()) == {1}
    assert sha256s(out) == sha256s(ref)
    for name in ("index.json", "README.md"):
        assert (out / name).read_text() == (ref / name).read_text()
    assert cli(["validate", str(out)]) == 0
    # a last build without --part builds nothing and writes the index again
    (out / "index.json").unlink()
    assert cli(["build", str(m), "--out", str(out), "--quiet"]) == 0
    assert set(builds_per_shard(out).values()) == {1}
    assert (out / "index.json").read_text() == (ref / "index.json").read_text()


def test_concurrent_parts_into_one_folder(plain, tmp_path):
    m, ref = plain
    out = tmp_path / "out"
    procs = [start_build(m, out, "--part", f"{i}/2") for i in range(2)]
    errs = [p.communicate(timeout=DEADLINE)[1].decode() for p in procs]
    assert [p.returncode for p in procs] == [0, 0], errs
    assert builds_per_shard(out) == {name: 1 for name in journal_names(shard_names(m))}
    assert sha256s(out) == sha256s(ref)
    assert json.loads((out / "index.json").read_text()) == json.loads((ref / "index.json").read_text())
    assert not temps(out)
    assert cli(["validate", str(out)]) == 0


def test_failures_of_every_part_reach_the_index(plain, tmp_path, monkeypatch, capsys):
    m, _ = plain
    from datagen.manifest import load_manifest
    from datagen.plan import make_plan

    out = tmp_path / "out"
    victim = make_plan(load_manifest(m)).shards[0].pair_ids[0]  # in part 0/2
    monkeypatch.setenv("DATAGEN_FAILPOINT", f"{victim}=crash")
    assert cli(["build", str(m), "--out", str(out), "--part", "0/2", "--quiet"]) == 3  # its own pair failed
    assert not (out / "index.json").exists()
    monkeypatch.delenv("DATAGEN_FAILPOINT")
    assert cli(["build", str(m), "--out", str(out), "--part", "1/2", "--quiet"]) == 3  # the dataset has one
    fails = pq.read_table(out / FAILURES_PATH).to_pylist()
    assert [(f["pair_id"], f["stage"], f["exception"]) for f in fails] == [(victim, "crash", "WorkerCrash")]
    index = json.loads((out / "index.json").read_text())
    assert index["rows"] == len(shard_names(m)) - 1
    assert cli(["validate", str(out)]) == 0
