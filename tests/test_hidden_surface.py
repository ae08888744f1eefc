"""Hidden inner surface out of the training targets, the completion anchors and the audit (issue 16).

Synthetic characters made of closed boxes (exact inside tests are analytic): a big box with a
small one inside it (hidden) and a third box on a second joint that a pose swings half into the
big one (hidden per pose only); a sphere touching a box (nothing hidden). Xbot (real data) for
the acceptance figures.
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from datagen.assets.character import Character
from datagen.assets.motion import Pose
from datagen.audit import metrics as M
from datagen.geometry import outer
from datagen.geometry.transforms import apply, axis_angle_to_quat
from datagen.pair import PairParams, Skinner, make_pair, make_source
from datagen.poses import identity_pose

from conftest import realdata_file

SMALL = dict(n_points=4096, n_anchors=256, n_completion=128)
PIVOT = np.array([1.625, -0.375, 0.0])  # joint 1: 90 deg about +Z takes box C from x = 2 to x = 1.25


def _character(parts: list[tuple[trimesh.Trimesh, int]], name: str) -> Character:
    """A two-joint rigid character: each part bound to one joint (root at the origin, joint 1 at PIVOT)."""
    m = trimesh.util.concatenate([p for p, _ in parts])
    joint = np.concatenate([np.full(len(p.vertices), j, np.int32) for p, j in parts])
    g = np.stack([np.eye(4), np.eye(4)])
    g[1, :3, 3] = PIVOT
    return Character(name=name, vertices=np.asarray(m.vertices, np.float64), faces=np.asarray(m.faces, np.int32),
                     joint_names=["root", "arm"], parents=np.array([-1, 0], np.int32), bind_global=g,
                     inverse_bind=np.linalg.inv(g), skin_joints=joint[:, None], skin_weights=np.ones((len(joint), 1)),
                     rest_translation=g[:, :3, 3].copy(), rest_rotation=np.tile([1.0, 0, 0, 0], (2, 1)),
                     rest_scale=np.ones((2, 3)), base=np.stack([np.eye(4), np.eye(4)]), joint_nodes=np.arange(2))


def _box(size, centre=(0.0, 0.0, 0.0)) -> trimesh.Trimesh:
    b = trimesh.creation.box(np.broadcast_to(size, 3))
    b.apply_translation(centre)
    return b


@pytest.fixture(scope="module")
def boxes():
    """A (2 m cube) holding B (0.5 m, hidden) on the root; C (1 m) beside A on joint 1."""
    return _character([(_box(2.0), 0), (_box(0.5), 0), (_box(1.0, (2.0, 0, 0)), 1)], "boxes")


@pytest.fixture(scope="module")
def sphere_box():
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    sphere.apply_translation([1.0, 0, 0])  # tangent to the face x = 0.5
    return _character([(_box(1.0), 0), (sphere, 0)], "sphere_box")


def _swung(c: Character) -> Pose:
    pose = identity_pose(c.n_joints)
    pose.rotations[0, 1] = axis_angle_to_quat([0, 0, 1.0], np.pi / 2)
    return pose


def _pairs(c: Character, target: Pose, surfaces=("outer",)):
    """(skinner, [record per target_surface]) from one rest-pose source."""
    params = PairParams(**SMALL)
    sk = Skinner(c, params.skinning)
    rng = np.random.default_rng(0)
    src = make_source(sk, identity_pose(c.n_joints), params, rng)
    ids = dict(pair_id="p", split="train", character=c.name, source_motion="rest", source_frame=-1,
               target_motion="m", target_frame=0)
    return sk, [make_pair(sk, src, target, PairParams(**SMALL, target_surface=s), np.random.default_rng(1), ids)
                for s in surfaces]


def _asset(rec, pts: np.ndarray) -> np.ndarray:
    return apply(rec.to_asset, np.asarray(pts, np.float64))


def _where(p: np.ndarray) -> dict[str, np.ndarray]:
    """Which box of the swung pose (C at x in [0.75, 1.75]) each point lies on, and whether it is
    hidden there (strictly inside another box by more than 1 mm)."""
    inf = np.abs(p).max(axis=1)
    on_b = np.abs(inf - 0.25) < 1e-6
    on_c = ~on_b & (np.abs(inf - 1.0) > 1e-6)
    in_a = (np.abs(p) < 1.0 - 1e-3).all(axis=1)
    c_local = p - [1.25, 0, 0]
    in_c = (np.abs(c_local) < 0.5 - 1e-3).all(axis=1)
    return {"B": on_b, "C": on_c, "hidden": on_b | (on_c & in_a) | (~on_b & ~on_c & in_c)}


# ------------------------------------------------------------------------------------- targets
def test_targets_and_completion_skip_nested_and_posed_hidden_surface(boxes):
    sk, (rec,) = _pairs(boxes, _swung(boxes))
    assert outer.hidden_area_fraction(boxes.vertices, boxes.faces, sk.hidden_faces()) == pytest.approx(1.5 / 31.5)
    pts = _asset(rec, rec.target_points[:, :3])
    where = _where(pts)
    assert not where["hidden"].any(), f"{where['hidden'].sum()} target points on hidden surface"
    assert not _where(_asset(rec, rec.completion_anchors))["hidden"].any()
    # area-uniform on the outer surface: A keeps 24 - 1 m^2, C 6 - 2 m^2 (its face and strips inside A)
    frac_c, n = where["C"].mean(), len(pts)
    assert abs(frac_c - 4 / 27) < 4 * np.sqrt(4 / 27 * 23 / 27 / n), frac_c
    # on the surface, normals unit
    n_t = rec.target_points[:, 3:].astype(np.float64)
    assert np.allclose(np.linalg.norm(n_t, axis=1), 1.0, atol=1e-6)


def test_all_surface_keeps_todays_targets(boxes):
    """target_surface = "all": the hidden surface is sampled (the test above can fail)."""
    _, (rec,) = _pairs(boxes, _swung(boxes), ("all",))
    where = _where(_asset(rec, rec.target_points[:, :3]))
    assert where["B"].mean() == pytest.approx(1.5 / 31.5, abs=0.02)
    assert where["hidden"].mean() > 0.05


def test_nothing_hidden_takes_todays_path_bit_for_bit(sphere_box):
    """A sphere touching a box hides nothing: "outer" gives exactly the "all" records."""
    sk, (a, b) = _pairs(sphere_box, identity_pose(sphere_box.n_joints), ("outer", "all"))
    assert not sk.hidden_faces().any()
    for name, value in a.as_dict().items():
        if isinstance(value, np.ndarray):
            assert value.tobytes() == getattr(b, name).tobytes(), name


def test_procedural_character_unchanged():
    from datagen.assets.procedural import generate_character

    c = generate_character(0)
    pose = identity_pose(c.n_joints)
    pose.rotations[0, c.joint_index("mixamorig:LeftArm")] = axis_angle_to_quat([0, 0, 1.0], 1.2)
    sk, (a, b) = _pairs(c, pose, ("outer", "all"))
    assert not sk.hidden_faces().any()  # touching surfaces (armpits) stay outer
    assert a.target_points.tobytes() == b.target_points.tobytes()
    assert a.completion_anchors.tobytes() == b.completion_anchors.tobytes()


def test_sample_outer_rejects_what_the_pose_hides():
    a, b = _box(1.0), _box(1.0, (0.5, 0, 0))  # overlap x in [0, 0.5]: 1/6 of each box inside the other
    m = trimesh.util.concatenate([a, b])
    pts, nrm = outer.sample_outer(m.vertices, m.faces, 6000, np.random.default_rng(0))
    assert pts.shape == nrm.shape == (6000, 3)
    inside_b = (np.abs(pts - [0.5, 0, 0]) < 0.5 - 1e-3).all(axis=1)
    inside_a = (np.abs(pts) < 0.5 - 1e-3).all(axis=1)
    assert not (inside_a | inside_b).any()
    again, _ = outer.sample_outer(m.vertices, m.faces, 6000, np.random.default_rng(0))
    assert again.tobytes() == pts.tobytes()
    with pytest.raises(ValueError, match="hidden"):  # only the inner box's faces to draw on
        nested = trimesh.util.concatenate([_box(2.0), _box(0.5)])
        outer.sample_outer(nested.vertices, nested.faces, 10, np.random.default_rng(0), sample_faces=nested.faces[12:])


def test_manifest_and_shard_metadata_record_the_target_surface(tmp_path):
    import pyarrow as pa

    from datagen.errors import ConfigError
    from datagen.manifest import load_manifest
    from datagen.shards.schema import META_KEY, SchemaMeta, arrow_schema, schema_metadata

    text = "[characters]\nprocedural = { count = 1 }\n[motions]\nprocedural = true\n"
    (tmp_path / "a.toml").write_text(text)
    assert load_manifest(tmp_path / "a.toml").geometry["target_surface"] == "outer"
    (tmp_path / "b.toml").write_text(text + '[geometry]\ntarget_surface = "inner"\n')
    with pytest.raises(ConfigError, match="target_surface"):
        load_manifest(tmp_path / "b.toml")
    meta = SchemaMeta(16, 4, 4, target_surface="all")
    assert schema_metadata(meta.schema())["target_surface"] == "all"
    assert SchemaMeta.from_schema(meta.schema()) == meta
    old = schema_metadata(arrow_schema(16, 4, 4))
    del old["target_surface"]  # a shard written before the key: today's behaviour, "all"
    import json

    legacy = pa.schema([], metadata={META_KEY: json.dumps(old).encode()})
    assert SchemaMeta.from_schema(legacy).target_surface == "all"
    with pytest.raises(ValueError, match="target_surface"):
        arrow_schema(16, 4, 4, target_surface="inner")


# --------------------------------------------------------------------------------------- audit
def _audit(c: Character, pose: Pose, outer_only: bool):
    from datagen.wrap import wrap_mesh

    sk = Skinner(c, "lbs")
    v = sk.vertices(sk.globals(pose))[0]
    w = wrap_mesh(v, c.faces)
    tau = M.audit_tau(v, 0.001)
    return v, w, tau, M.audit_source(v, c.faces, w.vertices, w.faces, c.skin_joints, c.skin_weights, c.parents,
                                     c.joint_names, tau, outer=outer_only)


def test_audit_counts_outer_surface_of_nested_and_swung_boxes(boxes):
    v, w, tau, a = _audit(boxes, _swung(boxes), True)
    _, _, _, every = _audit(boxes, _swung(boxes), False)
    m, e = a.metrics, every.metrics
    assert m["outer_only"] and not e["outer_only"]
    # the hidden surface, B (1.5 m^2), A's face in C (1 m^2), C's face and sides in A (1 + 1 m^2),
    # lies deeper than tau (2 cm) under the wrap: all-surface fused, not outer fused
    assert m["fused_all_area_cm2"] == e["fused_area_cm2"]
    assert e["fused_area_cm2"] - m["fused_area_cm2"] == pytest.approx(4.5e4, rel=0.01)
    # outer fused: the concave creases where C leaves A (4 m long), which the wrap rounds over
    assert 0 < m["fused_area_cm2"] < 4 * 0.2 * 1e4
    # bridges and bone pairs are outer by construction: the same with and without the outer test
    assert m["bridged_area_cm2"] == e["bridged_area_cm2"] and m["fused_pairs"] == e["fused_pairs"]
    assert m["hausdorff_clean_to_wrap_cm"] < 5 * tau * 100 < e["hausdorff_clean_to_wrap_cm"]
    assert m["fused_frac"] < e["fused_frac"] and m["self_contact_score"] < e["self_contact_score"]
    # target side: every target face exposed (no anchors nearby); outer counts the 27 m^2 outer area
    far = np.array([[100.0, 100.0, 100.0]])
    t = M.audit_target(v, boxes.faces, far, np.zeros(4), tau, 0.0, outer=True).metrics
    assert t["exposed_all_area_cm2"] == pytest.approx(31.5e4, rel=1e-6)
    assert t["exposed_area_cm2"] == pytest.approx(27e4, rel=0.01) and t["exposed_frac"] == pytest.approx(1.0, abs=0.01)


def test_audit_of_a_sphere_touching_a_box_is_unchanged(sphere_box):
    """Nothing hidden: the report passes outer=False (no hidden face at the bind pose), and even
    the outer test per pose only drops the few points whose probe lands in the other part at the
    contact (within sqrt(2 R eps) of it)."""
    assert not Skinner(sphere_box, "lbs").hidden_faces().any()
    pose = identity_pose(sphere_box.n_joints)
    _, _, _, a = _audit(sphere_box, pose, True)
    _, _, _, b = _audit(sphere_box, pose, False)
    m, e = a.metrics, b.metrics
    assert e["fused_area_cm2"] == e["fused_all_area_cm2"] > 0  # the crevice at the contact is fused
    eps = outer.probe_eps(sphere_box.vertices)
    contact_discs = 2 * np.pi * 2 * 0.5 * eps * 1e4  # both sides, cm^2
    assert e["fused_area_cm2"] - contact_discs <= m["fused_area_cm2"] <= e["fused_area_cm2"]
    assert m["bridged_area_cm2"] == e["bridged_area_cm2"] and m["fused_pairs"] == e["fused_pairs"]


# ------------------------------------------------------------------------------ real data: Xbot
def _independent_outer_fused_cm2(v, f, wv, wf, tau, n=60000, seed=0) -> float:
    """Outer clean surface farther than tau from the wrap, by plain numpy + libigl: area-uniform
    samples, exact distances to the wrap, fast winding number 1e-3 of the diagonal outside."""
    import igl

    v = np.asarray(v, np.float64)
    f = np.asarray(f, np.int64)
    rng = np.random.default_rng(seed)
    tri = v[f]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    face = rng.choice(len(f), n, p=area / area.sum())
    u, s = rng.random(n), rng.random(n)
    r = np.sqrt(u)
    p = (1 - r)[:, None] * tri[face, 0] + (r * (1 - s))[:, None] * tri[face, 1] + (r * s)[:, None] * tri[face, 2]
    normal = cross[face] / (2 * area[face, None])
    d2, _, _ = igl.point_mesh_squared_distance(p, np.asarray(wv, np.float64), np.asarray(wf, np.int64))
    eps = 1e-3 * np.linalg.norm(v.max(0) - v.min(0))
    outside = igl.fast_winding_number(v, f, p + eps * normal) <= 0.5
    return float(area.sum() * np.mean((np.sqrt(d2) > tau) & outside) * 1e4)


def test_xbot_rest_fused_area_matches_an_independent_outer_measure():
    from datagen.assets.loader import load_character

    c = load_character(realdata_file("Xbot.glb"))
    v, w, tau, a = _audit(c, identity_pose(c.n_joints), True)
    m = a.metrics
    ref = _independent_outer_fused_cm2(v, c.faces, w.vertices, w.faces, tau)
    assert abs(m["fused_area_cm2"] - ref) < 0.2 * ref, (m["fused_area_cm2"], ref)
    assert m["fused_all_area_cm2"] > 2.5 * m["fused_area_cm2"]  # 12,207 vs ~3,700 cm^2 (issue 16)


def test_xbot_realdata_pair_targets_on_outer_surface():
    """An Xbot pair of realdata.toml, clip to clip: < 1 % of the target points and of the completion anchors
    on hidden surface by the per-pose test (today 35.9 % and 86.5 %); exact winding on a subset."""
    from datagen.geometry.correspond import MeshQuery
    from datagen.geometry.sampling import face_areas_normals
    from datagen.inputs import ShardInputs, pair_rng, source_rng
    from datagen.manifest import load_manifest
    from datagen.plan import make_plan

    from conftest import ROOT

    realdata_file("Xbot.glb")
    plan = make_plan(load_manifest(ROOT / "manifests" / "realdata.toml"))
    m = plan.manifest
    shard, spec, pair = next((sh, s, p) for sh in plan.shards for s in sh.sources for p in s.pairs
                             if p.character == "Xbot.glb" and "rest" not in (p.source.motion, p.target.motion))
    inputs = ShardInputs(shard.sources, plan.characters, plan.motions, m.pairs, m.motions)
    params = PairParams.from_manifest(m.geometry, m.pairs["skinning"])
    sk = inputs.skinner(spec.character, params.skinning)
    rng = source_rng(m.seed, shard.split, spec.source_id)
    src = make_source(sk, inputs.pose(spec.character, spec.source, rng), params, rng)
    prng = pair_rng(m.seed, pair.pair_id)
    tpose = inputs.pose(spec.character, pair.target, prng)
    rec = make_pair(sk, src, tpose, params, prng, pair.record_ids())
    v, f = sk.vertices(sk.globals(tpose))[0], sk.character.faces
    pts = _asset(rec, rec.target_points[:, :3])
    rot = rec.to_asset[:3, :3] / np.cbrt(np.linalg.det(rec.to_asset[:3, :3]))
    nrm = rec.target_points[:, 3:].astype(np.float64) @ rot.T
    anchors = _asset(rec, rec.completion_anchors)
    a_nrm = face_areas_normals(v, f)[1][MeshQuery(v, f).closest(anchors)[1]]
    hidden_t = 1 - outer.outer_mask(v, f, pts, nrm).mean()
    hidden_c = 1 - outer.outer_mask(v, f, anchors, a_nrm).mean()
    assert hidden_t < 0.01 and hidden_c < 0.01, (hidden_t, hidden_c)
    sub = np.random.default_rng(0).choice(len(pts), 300, replace=False)
    assert outer.outer_mask(v, f, pts[sub], nrm[sub], exact=True).mean() > 0.99
    assert outer.outer_mask(v, f, anchors[:100], a_nrm[:100], exact=True).mean() > 0.99


def test_inspect_reports_the_hidden_surface(capsys):
    from argparse import Namespace

    from datagen.assets.inspect import cmd_inspect, describe_character

    d = describe_character(str(realdata_file("Xbot.glb")))
    assert 0.29 < d["hidden_area_frac"] < 0.33 and d["hidden_faces"] > 16000  # issue 16: 31 %, 40.7 % of faces
    cmd_inspect(Namespace(path=str(realdata_file("CesiumMan.glb")), json=False))
    assert "hidden surface: 0.0% of the area (0 of 4672 faces" in capsys.readouterr().out
