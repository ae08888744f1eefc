"""Planning at scale: keyed draws, sampled sources, content-defined shards, growth, --list."""

from __future__ import annotations

import os

import numpy as np
import pytest

from datagen.errors import ConfigError
from datagen.manifest import load_manifest
from datagen.plan import draw, make_plan

pytestmark = pytest.mark.usefixtures("cache_dir")


@pytest.fixture
def cache_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("DATAGEN_CACHE", str(tmp_path / "cache"))


@pytest.fixture(scope="module")
def clip_files(tmp_path_factory):
    """The procedural BVH clips and one character file (the plan reads clip headers only)."""
    from datagen.assets.procedural import write_assets

    folder = tmp_path_factory.mktemp("proc")
    write_assets(folder, 1, 0)
    return sorted((folder / "motions").glob("*.bvh")), folder / "characters" / "proc_0.glb"


def farm(root, clip_files, n_chars: int, n_clips: int, seed: int = 0, extra: tuple[int, int] = (0, 0)):
    """A symlink farm of ``n_chars`` characters and ``n_clips`` clips with random names (plus
    ``extra`` more of each, with names anywhere in the sorted order)."""
    clips, character = clip_files
    rng = np.random.default_rng(seed)
    names = lambda n: [f"{x:016x}" for x in rng.integers(0, 2**63, n)]  # noqa: E731
    chars, motions = names(n_chars), names(n_clips)
    more_c, more_m = names(extra[0]), names(extra[1])
    for sub, ids, target in (("chars", chars + more_c, None), ("motions", motions + more_m, None)):
        (root / sub).mkdir(parents=True, exist_ok=True)
        for i, name in enumerate(ids):
            src = character if sub == "chars" else clips[i % len(clips)]
            os.symlink(src, root / sub / (name + src.suffix))
    return root


def sampled_manifest(root, sources: int = 2, per_shard: int = 16, extra: str = "") -> str:
    text = f"""
[characters]
globs = ["{root}/chars/*.glb"]
[motions]
globs = ["{root}/motions/*.bvh"]
[pairs]
targets_per_source = 4
sources_per_character = {sources}
source_frames = {{ mode = "random", count = 2 }}
{extra}
[shards]
pairs_per_shard = {per_shard}
"""
    path = root / "m.toml"
    path.write_text(text)
    return str(path)


def test_rendezvous_slots_are_distinct_and_keep_their_items_when_the_pool_grows():
    items = draw.hash64_array(0, [f"clip{i}" for i in range(500)], "clip")
    keys = np.array([draw.hash64(1, "slot", j) for j in range(5)], np.uint64)
    a = draw.rendezvous(keys, items)
    assert len(set(a.tolist())) == 5
    np.testing.assert_array_equal(a, draw.rendezvous(keys, items))
    grown = np.concatenate([items, draw.hash64_array(0, [f"new{i}" for i in range(50)], "clip")])
    b = draw.rendezvous(keys, grown)
    for j in range(5):  # a slot changes only to an item that was not there before
        assert b[j] == a[j] or b[j] >= 500 or a[j] in b[:j]
    assert len(draw.rendezvous(keys, items[:3])) == 3  # a small pool: every item, once


def test_uniforms_depend_on_identity_only():
    a = draw.uniforms(3, "x", 1, n=8)
    np.testing.assert_array_equal(a[:4], draw.uniforms(3, "x", 1, n=4))
    assert ((a >= 0) & (a < 1)).all() and not np.allclose(a, draw.uniforms(3, "x", 2, n=8))


def test_select_frames():
    from datagen.plan.sources import select_frames

    stride = {"mode": "stride", "count": 4, "stride": 30, "start": 0}
    assert select_frames(100, stride, None).tolist() == [0, 30, 60, 90]
    assert select_frames(70, {**stride, "start": 5}, None).tolist() == [5, 35, 65]
    u = draw.uniforms(0, "frames", "c", "clip", n=10)
    r = select_frames(10, {**stride, "mode": "random"}, u)
    assert len(set(r.tolist())) == 4 and r.max() < 10 and r.tolist() == sorted(np.argsort(u)[:4].tolist())
    assert select_frames(3, {**stride, "mode": "random"}, u[:3]).tolist() == [0, 1, 2]


def test_sampled_sources_draw_n_clips_per_character(tmp_path, clip_files):
    root = farm(tmp_path, clip_files, 30, 200)
    plan = make_plan(load_manifest(sampled_manifest(root, sources=3)))
    by_char: dict[str, set] = {}  # the clips a character's sources and targets use: the ones it drew
    for p in plan.pairs():
        by_char.setdefault(p.character, set()).update({p.source.motion, p.target.motion} - {"rest"})
        if p.target.motion != "rest":
            assert 0 <= p.target.frame < plan.motion_frames[p.target.motion]
    assert len(by_char) == 30 and all(len(v) <= 3 for v in by_char.values())
    assert sum(len(v) == 3 for v in by_char.values()) >= 25
    used = {m for v in by_char.values() for m in v}
    assert len(used) > 60, "clips spread over the pool"
    for sh in plan.shards:
        assert sh.n_pairs <= 16
    chars = [s.character for sh in plan.shards for s in sh.sources]
    assert chars == sorted(chars), "shards hold a split's characters in order"


def test_target_clips_widen_the_targets(tmp_path, clip_files):
    root = farm(tmp_path, clip_files, 10, 200)
    plan = make_plan(load_manifest(sampled_manifest(root, sources=1, extra="target_clips = 6")))
    per_char: dict[str, set] = {}
    for p in plan.pairs():
        if p.target.motion != "rest":
            per_char.setdefault(p.character, set()).add(p.target.motion)
    assert max(len(v) for v in per_char.values()) > 1 and all(len(v) <= 6 for v in per_char.values())
    with pytest.raises(ConfigError, match="target_clips needs pairs.sources_per_character"):
        load_manifest(sampled_manifest(root, sources=0, extra="target_clips = 6"))


def test_a_grown_collection_keeps_pairs_and_shards(tmp_path, clip_files):
    """1 % more characters and clips, named anywhere in the sorted order: >= 98 % of the pair ids
    and >= 95 % of the shards (name and pairs) stay."""
    old = make_plan(load_manifest(sampled_manifest(farm(tmp_path / "a", clip_files, 4000, 1000))))
    new = make_plan(load_manifest(sampled_manifest(farm(tmp_path / "b", clip_files, 4000, 1000, extra=(40, 10)))))
    ids_old, ids_new = {p.pair_id for p in old.pairs()}, {p.pair_id for p in new.pairs()}
    kept = len(ids_old & ids_new) / len(ids_old)
    shards_new = {sh.name: sh.pair_ids for sh in new.shards}
    same = sum(shards_new.get(sh.name) == sh.pair_ids for sh in old.shards) / len(old.shards)
    assert kept >= 0.98, kept
    assert same >= 0.95, same
    assert len(ids_new) > len(ids_old)


def test_max_sources_draws_across_characters_stably(tmp_path, clip_files):
    root = farm(tmp_path, clip_files, 40, 30)
    path = sampled_manifest(root, sources=0)
    text = open(path).read().replace("sources_per_character = 0", "") + "[splits.train]\nmax_sources = 50\n"
    open(path, "w").write(text)
    plan = make_plan(load_manifest(path))
    sources = [s for sh in plan.shards for s in sh.sources]
    assert len(sources) == 50
    assert len({s.character for s in sources}) >= 25, "not the first characters in order"
    full = make_plan(load_manifest(path.replace("m.toml", "m.toml")))
    assert [s.source_id for sh in full.shards for s in sh.sources] == [s.source_id for s in sources]


def test_eval_counts_without_splits_are_an_error(tmp_path, clip_files):
    root = farm(tmp_path, clip_files, 2, 2)
    path = sampled_manifest(root)
    open(path, "a").write("[eval]\nsurface = 1000\n")
    with pytest.raises(ConfigError, match=r"\[eval\] sets eval.surface but no splits"):
        load_manifest(path)


def test_plan_list_writes_every_pair(tmp_path, clip_files):
    import pyarrow.parquet as pq

    from datagen.cli import main

    root = farm(tmp_path, clip_files, 5, 20)
    path = sampled_manifest(root)
    assert main(["plan", path, "--list", str(tmp_path / "pairs.parquet")]) == 0
    table = pq.read_table(tmp_path / "pairs.parquet").to_pylist()
    plan = make_plan(load_manifest(path))
    want = [(p.pair_id, sh.name) for sh in plan.shards for p in (q for s in sh.sources for q in s.pairs)]
    assert [(r["pair_id"], r["shard"]) for r in table] == want
    assert {r["character"] for r in table} == set(plan.characters)


def test_plan_list_equals_what_build_writes(tmp_path):
    import pyarrow.parquet as pq

    from datagen.cli import main

    m = tmp_path / "m.toml"
    m.write_text("""
[characters]
procedural = { count = 2, seed = 0 }
[motions]
procedural = true
[pairs]
targets_per_source = 2
sources_per_character = 2
source_frames = { mode = "random", count = 1 }
[geometry]
n_points = 512
n_anchors = 64
n_completion = 16
wrap = false
[shards]
pairs_per_shard = 4
""")
    assert main(["plan", str(m), "--list", str(tmp_path / "pairs.parquet")]) == 0
    assert main(["build", str(m), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    listed = sorted((r["shard"], r["pair_id"]) for r in pq.read_table(tmp_path / "pairs.parquet").to_pylist())
    built = sorted((f.relative_to(tmp_path / "out").as_posix(), pid)
                   for f in (tmp_path / "out").glob("*/shard-*.parquet")
                   for ids in pq.read_table(f, columns=["pair_id"]).column(0).to_pylist() for pid in ids)
    assert listed == built and len({s for s, _ in built}) > 1


def test_a_grown_collection_rebuilds_only_the_shards_it_changed(tmp_path, clip_files):
    """Characters and clips added to the folders: the rerun builds the shards whose pairs changed
    and skips the others (their task hash names their own inputs and pairs, not the collection)."""
    from datagen.executors.base import build

    clips, _ = clip_files
    chars = sorted((clip_files[1].parent).glob("*.glb"))
    root = tmp_path / "data"
    (root / "chars").mkdir(parents=True)
    (root / "motions").mkdir()
    for i in range(8):
        os.symlink(chars[0], root / "chars" / f"c{i * 10:03d}.glb")
    for i in range(6):
        os.symlink(clips[i % len(clips)], root / "motions" / f"m{i * 10:03d}.bvh")
    extra = 'rest_source_prob = 0.0\n[geometry]\nn_points = 256\nn_anchors = 32\nn_completion = 8\nwrap = false'
    path = sampled_manifest(root, sources=1, per_shard=2, extra=extra)
    text = open(path).read().replace("count = 2", "count = 1").replace("targets_per_source = 4", "targets_per_source = 2")
    open(path, "w").write(text)
    before = make_plan(load_manifest(path))
    assert build(before, tmp_path / "out") == 0
    os.symlink(chars[0], root / "chars" / "c035.glb")
    os.symlink(clips[0], root / "motions" / "m025.bvh")
    after = make_plan(load_manifest(path))
    old = {sh.name: sh.pair_ids for sh in before.shards}
    changed = {sh.name for sh in after.shards if old.get(sh.name) != sh.pair_ids}
    assert 0 < len(changed) < len(after.shards)
    assert build(after, tmp_path / "out") == 0
    builds = {j.name.replace("__", "/").removesuffix(".journal"): j.read_text().splitlines()
              for j in (tmp_path / "out" / ".work").glob("*.journal")}
    rebuilt = {n for n, lines in builds.items() if sum(x.startswith("build ") for x in lines) == 2}
    assert rebuilt == {n for n in changed if n in old}  # the other shards were skipped


def test_the_shipped_dqs_subset_spreads_over_every_character(tmp_path, clip_files):
    """manifests/dqs_finetune.toml on 1000 characters: its 20,000 sources (of ~24,000) come from
    every character, not the first ones in order."""
    from pathlib import Path

    root = farm(tmp_path, clip_files, 1000, 300)
    text = (Path(__file__).resolve().parents[1] / "manifests" / "dqs_finetune.toml").read_text()
    text = text.replace('globs = ["../data/mixamo/characters/*.fbx", "../data/humanrig/**/*.glb"]',
                        f'globs = ["{root}/chars/*.glb"]')
    text = text.replace('globs = ["../data/motions/**/*.bvh", "../data/motions/**/*.fbx"]',
                        f'globs = ["{root}/motions/*.bvh"]')
    (tmp_path / "dqs.toml").write_text(text)
    plan = make_plan(load_manifest(tmp_path / "dqs.toml"))
    train = [s for sh in plan.shards if sh.split == "dqs_train" for s in sh.sources]
    assert len(train) == 20000
    assert len({s.character for s in train}) == 990  # every character but the 10 held out for test


def test_the_ablation_manifests_draw_the_same_pairs(tmp_path):
    """manifests/ablations/: one manifest per row of the paper's table, the same pair ids; a tiny
    build of the noisy-skeleton row validates and its card names the variant."""
    from pathlib import Path

    from datagen.cli import main
    from datagen.shards.card import variant

    folder = Path(__file__).resolve().parents[1] / "manifests" / "ablations"
    manifests = {p.stem: load_manifest(p) for p in sorted(folder.glob("*.toml"))}
    assert set(manifests) == {"full", "lines", "no_wrap", "sdf", "noisy_skeleton"}
    ids = {name: [p.pair_id for p in make_plan(m).pairs()] for name, m in manifests.items()}
    assert all(v == ids["full"] for v in ids.values()) and ids["full"]
    names = {name: variant(m) for name, m in manifests.items()}
    assert "skeleton as lines" in names["lines"] and "no alpha-wrap" in names["no_wrap"]
    assert "ground truth" in names["sdf"] and "train" in names["sdf"] and "noisy skeleton" in names["noisy_skeleton"]
    text = (folder / "noisy_skeleton.toml").read_text().replace("count = 4", "count = 1")
    text = text.replace("wrap = true", "wrap = false\nn_points = 512\nn_anchors = 64\nn_completion = 16")
    (tmp_path / "m.toml").write_text(text)
    assert main(["build", str(tmp_path / "m.toml"), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    assert main(["validate", str(tmp_path / "out")]) == 0
    assert "- variant: skeleton as cylinders; no alpha-wrap; LBS skinning; noisy skeleton" in \
        (tmp_path / "out" / "README.md").read_text()
