"""Manifest validation (unknown keys and bad values name the key), deterministic pair enumeration."""

from __future__ import annotations

import numpy as np
import pytest

from datagen.errors import ConfigError
from datagen.manifest import derive_rng, load_manifest
from datagen.plan import make_plan

BASE = """
[characters]
procedural = { count = 2, seed = 3 }
[motions]
procedural = true
"""


def write(tmp_path, text, name="m.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize("extra, match", [
    ("[bogus]\nx = 1\n", r"unknown section\(s\) \['bogus'\]"),
    ("[pairs]\ntarget_per_source = 4\n", r"unknown key pairs.target_per_source; allowed: .*targets_per_source"),
    ("[pairs]\nskinning = \"lbx\"\n", r"pairs.skinning must be one of \('lbs', 'dqs'\), got 'lbx'"),
    ("[pairs]\nfinger_prob = 1.5\n", r"pairs.finger_prob must be in \[0, 1\], got 1.5"),
    ("[pairs]\ntargets_per_source = \"4\"\n", r"pairs.targets_per_source must be int, got '4'"),
    ("[geometry]\nn_points = 0\n", r"geometry.n_points must be > 0, got 0"),
    ("[geometry]\nn_anchors = 100000\n", r"geometry.n_anchors \(100000\) and n_completion .* must not exceed n_points"),
    ("[geometry]\npoint_dtype = \"float64\"\n", r"geometry.point_dtype must be one of"),
    ("[geometry]\nprojection = \"plane\"\n", r"geometry.projection must be one of \('cylinder', 'line'\)"),
    ("[pairs]\nbone_noise = -0.1\n", r"pairs.bone_noise must be >= 0"),
    ("[pairs]\nbone_assign = \"mean\"\n", r"pairs.bone_assign must be one of \('weights', 'smoothed'\)"),
    ("[geometry]\nwrap = 1\n", r"geometry.wrap must be bool, got 1"),
    ("[geometry]\nwrap_simplify_faces = -1\n", r"geometry.wrap_simplify_faces must be >= 0, got -1"),
    ("[splits.test]\ncharacters = { middle = 2 }\n", r"splits.test.characters must be \"rest\""),
    ("[pairs]\nsource_frames = { mode = \"every\" }\n", r"pairs.source_frames.mode must be one of"),
])
def test_bad_manifest_names_key(tmp_path, extra, match):
    with pytest.raises(ConfigError, match=match):
        load_manifest(write(tmp_path, BASE + extra))


def test_missing_inputs_and_bad_toml(tmp_path):
    with pytest.raises(ConfigError, match=r"\[characters\] needs globs or procedural"):
        load_manifest(write(tmp_path, "[motions]\nprocedural = true\n"))
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_manifest(write(tmp_path, "[pairs\n"))
    with pytest.raises(ConfigError, match="does not exist"):
        load_manifest(tmp_path / "nope.toml")


def test_derive_rng_depends_only_on_identity():
    a = derive_rng(7, "pair", "x|y").random(4)
    b = derive_rng(7, "pair", "x|y").random(4)
    c = derive_rng(7, "pair", "x|z").random(4)
    d = derive_rng(8, "pair", "x|y").random(4)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c) and not np.allclose(a, d)


def test_shipped_manifests_validate():
    from pathlib import Path

    for p in sorted((Path(__file__).resolve().parents[1] / "manifests").glob("*.toml")):
        load_manifest(p)


def test_plan_is_deterministic_and_splits_disjoint(tmp_path, monkeypatch):
    monkeypatch.setenv("DATAGEN_CACHE", str(tmp_path / "cache"))
    text = BASE + """
[splits.test]
characters = { last = 1 }
motions = { last = 1 }
[splits.train]
characters = "rest"
motions = "rest"
[pairs]
targets_per_source = 3
source_frames = { mode = "random", count = 2 }
[shards]
pairs_per_shard = 5
"""
    p = write(tmp_path, text)
    a, b = make_plan(load_manifest(p)), make_plan(load_manifest(p))
    assert [s.name for s in a.shards] == [s.name for s in b.shards]
    assert [x.pair_id for x in a.pairs()] == [x.pair_id for x in b.pairs()]
    ids = [x.pair_id for x in a.pairs()]
    assert len(ids) == len(set(ids)), "pair ids must be unique"
    train_chars = {x.character for x in a.pairs() if x.split == "train"}
    test_chars = {x.character for x in a.pairs() if x.split == "test"}
    assert train_chars and test_chars and not train_chars & test_chars
    test_clips = {r.motion for x in a.pairs() if x.split == "test" for r in (x.source, x.target)} - {"rest"}
    train_clips = {r.motion for x in a.pairs() if x.split == "train" for r in (x.source, x.target)} - {"rest"}
    assert not test_clips & train_clips
    for sh in a.shards:  # a source is never split across shards; shards hold <= pairs_per_shard
        assert len(sh.pair_ids) <= 5 or len(sh.sources) == 1
    assert a.manifest_hash == b.manifest_hash


def test_explicit_pairs_are_checked(tmp_path, monkeypatch):
    monkeypatch.setenv("DATAGEN_CACHE", str(tmp_path / "cache"))
    plan = make_plan(load_manifest(write(tmp_path, BASE)))
    p = plan.pairs()[0]
    entry = (f'{{ pair_id = "{p.pair_id}", split = "{p.split}", character = "{p.character}", '
             f'source = {{ motion = "{p.source.motion}", frame = {p.source.frame} }}, '
             f'target = {{ motion = "{p.target.motion}", frame = {p.target.frame} }}, target_index = {p.target_index} }}')
    ok = make_plan(load_manifest(write(tmp_path, BASE + f"[pairs]\nexplicit = [{entry}]\n", "ok.toml")))
    assert [x.pair_id for x in ok.pairs()] == [p.pair_id]
    bad = entry.replace(f"target_index = {p.target_index}", f"target_index = {p.target_index + 7}")
    with pytest.raises(ConfigError, match=r"pairs.explicit\[0\].pair_id .* does not match its fields"):
        make_plan(load_manifest(write(tmp_path, BASE + f"[pairs]\nexplicit = [{bad}]\n", "bad.toml")))
    with pytest.raises(ConfigError, match=r"pairs.explicit\[0\] must be"):
        make_plan(load_manifest(write(tmp_path, BASE + "[pairs]\nexplicit = [{ pair_id = \"x\" }]\n", "b2.toml")))


def test_plan_prints_a_core_hour_estimate(tmp_path, monkeypatch, capsys):
    from argparse import Namespace

    from datagen import constants
    from datagen.plan.cli import cmd_plan, estimate_core_hours

    monkeypatch.setenv("DATAGEN_CACHE", str(tmp_path / "cache"))
    p = write(tmp_path, BASE)
    plan = make_plan(load_manifest(p))
    n_src, n_pairs = sum(len(s.sources) for s in plan.shards), len(plan.pairs())
    assert cmd_plan(Namespace(manifest=str(p))) == 0
    out = capsys.readouterr().out
    want = (n_src * constants.COST_SOURCE_SECONDS + n_pairs * constants.COST_PAIR_SECONDS) / 3600
    assert estimate_core_hours(n_src, n_pairs) == pytest.approx(want)
    assert f"~{want:.3g} core-hours ({n_src} sources" in out and "bench/pair.py" in out


def test_globs_that_match_nothing_warn_and_no_input_exits_1(tmp_path, capsys):
    from datagen.cli import main

    (tmp_path / "data").mkdir()
    m = write(tmp_path, """
[characters]
globs = ["data/**/*.glb", "data/**/*.fbx"]
[motions]
globs = ["data/motions/**/*.bvh"]
""")
    assert main(["plan", str(m)]) == 1
    err = capsys.readouterr().err
    for g in ("'data/**/*.glb'", "'data/**/*.fbx'", "'data/motions/**/*.bvh'"):
        assert f"warning: [" in err and g in err, err
    assert "error: no input: found no character and no motion" in err and str(tmp_path / "data") in err
    assert main(["build", str(m), "--out", str(tmp_path / "out")]) == 1
    assert "no input" in capsys.readouterr().err and not (tmp_path / "out").exists()
    # one glob empty, the others not: a warning, and the plan goes on
    (tmp_path / "data" / "c.bvh").write_text("not a bvh")
    m2 = write(tmp_path, """
[characters]
procedural = { count = 1, seed = 0 }
globs = ["data/**/*.glb"]
[motions]
globs = ["data/*.bvh"]
""", "m2.toml")
    assert main(["plan", str(m2)]) == 0
    out = capsys.readouterr()
    assert "warning: [characters] glob 'data/**/*.glb' matched no" in out.err and "unreadable input c.bvh" in out.out
