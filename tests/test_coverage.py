"""Every real character yields pairs (issue 18): a manifest over all of ../shared/realdata's
characters with every BVH, FBX and glTF clip there and ``own_clips = true``. Per character, the
sources are tried in plan order until one pair builds (small geometry, no wrap: what is checked
is that poses reach the character, by names, by shape or from its own clips)."""

from __future__ import annotations

import numpy as np
import pytest

from datagen.errors import RetargetError
from datagen.inputs import ShardInputs, pair_rng, source_rng
from datagen.manifest import load_manifest
from datagen.plan import make_plan
from datagen.pair import PairParams, make_pair, make_source

from conftest import CHARACTERS, MOTIONS

MANIFEST = """
[dataset]
name = "coverage"
[characters]
globs = ["{c}/*.glb", "{c}/*.gltf", "{c}/*.fbx"]
[motions]
globs = ["{m}/*.bvh", "{c}/*.fbx", "{c}/*.glb", "{c}/*.gltf"]
own_clips = true
[pairs]
targets_per_source = 1
source_frames = {{ mode = "stride", count = 1, stride = 30, start = 10 }}
rest_source_prob = 0.0
rest_target_prob = 0.0
finger_prob = 0.0
[geometry]
n_points = 256
n_anchors = 32
n_completion = 8
wrap = false
"""


def test_every_real_character_yields_a_pair(tmp_path, monkeypatch):
    if not CHARACTERS.is_dir() or not MOTIONS.is_dir():
        pytest.skip(reason="../shared/realdata is absent (real-data tests run only beside a shared/ checkout)")
    monkeypatch.setenv("DATAGEN_CACHE", str(tmp_path / "cache"))
    mp = tmp_path / "coverage.toml"
    mp.write_text(MANIFEST.format(c=CHARACTERS, m=MOTIONS))
    plan = make_plan(load_manifest(mp))
    m = plan.manifest
    sources = [s for sh in plan.shards for s in sh.sources]
    inputs = ShardInputs(sources, plan.characters, plan.motions, m.pairs, m.motions)
    params = PairParams.from_manifest(m.geometry, "lbs")

    def first_pair(candidates) -> str | None:
        for s in candidates:
            p = s.pairs[0]
            try:
                sk = inputs.skinner(s.character, "lbs")
                rng = source_rng(m.seed, s.split, s.source_id)
                src = make_source(sk, inputs.pose(s.character, s.source, rng), params, rng)
                rng = pair_rng(m.seed, p.pair_id)
                rec = make_pair(sk, src, inputs.pose(s.character, p.target, rng), params, rng, p.record_ids())
            except RetargetError:
                continue
            assert np.isfinite(rec.target_points).all() and np.isfinite(rec.target_anchors).all()
            return p.pair_id
        return None

    built = {c: first_pair(s for s in sources if s.character == c) for c in plan.characters}
    assert [c for c, pid in built.items() if pid is None] == []
    # bitmoji has no clip of its own and no joint name any convention knows: BVH clips reach it
    # through the name-free (skeleton shape) mapping
    bvh = [s for s in sources if s.character == "bitmoji.glb" and s.source.motion.endswith(".bvh")]
    assert bvh and first_pair(bvh) is not None
