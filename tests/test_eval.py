"""Evaluation ground truth and `datagen eval` (issue 17): the signed distance, the outer-surface
samples, the metrics on analytic cases, shards with ground truth, the scorer and its baselines."""

from __future__ import annotations

import os
import tomllib
from argparse import Namespace
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import trimesh

from datagen.eval import metrics as M
from datagen.eval import truth
from datagen.geometry import outer
from datagen.geometry.correspond import MeshQuery
from datagen.geometry.transforms import apply

pytestmark = pytest.mark.timeout(600)


def _box_sdf(p, centre, half):
    """Exact signed distance of an axis-aligned box (negative inside)."""
    q = np.abs(p - centre) - half  # (q, 3)
    return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)


def _two_boxes():
    a, b = trimesh.creation.box((1, 1, 1)), trimesh.creation.box((1, 1, 1))
    b.apply_translation([0.5, 0.2, 0])  # overlap: x in [0, 0.5], y in [-0.3, 0.5]
    return trimesh.util.concatenate([a, b]), [(np.zeros(3), 0.5), (np.array([0.5, 0.2, 0]), 0.5)]


# ------------------------------------------------------------------------------ ground truth
def test_unit_sphere_sdf_is_norm_minus_one_and_inside_is_exact():
    s = trimesh.creation.icosphere(subdivisions=6, radius=1.0)  # facets within 5e-5 of the sphere
    gt = truth.ground_truth(s.vertices, s.faces, truth.TruthParams(surface=2000, volume=4000, near=1000),
                            np.random.default_rng(0))
    p = gt["eval_volume"].astype(np.float64)
    assert gt["eval_volume"].shape == (4000, 3) and gt["eval_volume"].dtype == np.float32
    assert np.abs(p).max() <= 1.0 and np.abs(p).min(axis=0).max() < 0.01  # uniform over [-1, 1]^3
    r = np.linalg.norm(p, axis=1)
    assert np.abs(gt["eval_sdf"] - (r - 1)).max() < 1e-4
    # exact: outside the band where the mesh and the sphere differ, inside iff |p| < 1
    band = np.abs(r - 1) < 1e-4
    assert band.sum() <= 5 and np.array_equal(gt["eval_inside"][~band], r[~band] < 1)
    assert np.array_equal(gt["eval_inside"], gt["eval_sdf"] < 0)
    near = gt["eval_near"].astype(np.float64)  # (m, 3): outer samples + noise, two scales
    radial = np.linalg.norm(near, axis=1) - 1
    assert 0.003 < radial[:500].std() < 0.007 and 0.035 < radial[500:].std() < 0.065
    assert np.abs(gt["eval_near_sdf"] - radial).max() < 1e-4
    band = np.abs(radial) < 1e-4
    assert band.sum() <= 25 and np.array_equal(gt["eval_near_inside"][~band], radial[~band] < 0)
    assert np.abs(np.linalg.norm(gt["eval_surface"][:, :3], axis=1) - 1).max() < 1e-3
    assert np.abs(np.linalg.norm(gt["eval_surface"][:, 3:], axis=1) - 1).max() < 1e-5


def test_overlapping_boxes_sdf_magnitude_is_the_unsigned_distance():
    m, boxes = _two_boxes()
    gt = truth.ground_truth(m.vertices, m.faces, truth.TruthParams(surface=100, volume=20000),
                            np.random.default_rng(1))
    p = gt["eval_volume"].astype(np.float64)
    per_box = np.stack([_box_sdf(p, c, h) for c, h in boxes])  # (2, q)
    inside = (per_box < 0).any(axis=0)
    dist = np.abs(per_box).min(axis=0)  # to the nearest surface of either box, hidden faces included
    assert np.abs(np.abs(gt["eval_sdf"]) - dist).max() < 1e-6
    assert np.array_equal(gt["eval_inside"], inside)
    both = (per_box < 0).all(axis=0)  # winding number 2: (1 - 2w) d would be -3 d here
    assert both.sum() > 500
    assert np.abs(gt["eval_sdf"][both] + dist[both]).max() < 1e-6


def test_eval_surface_lies_on_the_mesh_and_outside_every_other_part():
    m, boxes = _two_boxes()
    params = truth.TruthParams(surface=20000, volume=0)
    gt = truth.ground_truth(m.vertices, m.faces, params, np.random.default_rng(2))
    assert set(gt) == {"eval_surface"}
    pts = gt["eval_surface"][:, :3].astype(np.float64)
    nrm = gt["eval_surface"][:, 3:].astype(np.float64)
    diag = float(np.linalg.norm(np.ptp(m.vertices, axis=0)))
    assert MeshQuery(m.vertices, m.faces).closest(pts)[3].max() < 1e-6 * diag
    probes = pts + outer.probe_eps(m.vertices) * nrm
    in_any = np.stack([_box_sdf(probes, c, h) < 0 for c, h in boxes]).any(axis=0)
    assert not in_any.any()  # none lies inside another part
    # "all" keeps the hidden samples: the faces of each box inside the other (x = 0, x = 0.5 walls ...)
    allp = truth.ground_truth(m.vertices, m.faces, truth.TruthParams(20000, 0, 0, "all"), np.random.default_rng(2))
    s = allp["eval_surface"].astype(np.float64)
    hidden = np.stack([_box_sdf(s[:, :3] + outer.probe_eps(m.vertices) * s[:, 3:], c, h) < 0
                       for c, h in boxes]).any(axis=0)
    assert 0.15 < hidden.mean() < 0.25


def test_winding_number_decided_agrees_with_exact_on_an_open_sheet():
    sheet = trimesh.creation.box((1, 1, 1))
    sheet.update_faces(sheet.face_normals[:, 2] < 0.5)  # open: the top removed, w ~ 0.5 near the hole
    q = np.random.default_rng(3).uniform(-0.7, 0.7, (3000, 3))
    w = outer.winding_number_decided(sheet.vertices, sheet.faces, q)
    exact = outer.winding_number(sheet.vertices, sheet.faces, q, exact=True)
    assert np.array_equal(w > 0.5, exact > 0.5)
    ambiguous = np.abs(exact - 0.5) < 0.1
    assert ambiguous.sum() > 50 and np.abs(w - exact)[ambiguous].max() < 1e-12  # recomputed exactly


def test_sign_agrees_with_exact_winding_number_on_a_real_character():
    from conftest import realdata_file

    from datagen.assets.loader import load_character

    c = load_character(realdata_file("Xbot.glb"))
    v = np.asarray(c.vertices, np.float64)
    v = (v - v.mean(axis=0)) / np.abs(v - v.mean(axis=0)).max() * 0.95
    gt = truth.ground_truth(v, c.faces, truth.TruthParams(surface=0, volume=1000, near=1000), np.random.default_rng(4))
    q = np.concatenate([gt["eval_volume"], gt["eval_near"]]).astype(np.float64)  # (2000, 3)
    inside = np.concatenate([gt["eval_inside"], gt["eval_near_inside"]])
    exact = outer.winding_number(v, c.faces, q, exact=True) > 0.5
    assert inside.sum() > 300  # near-surface points are about half inside
    assert (inside == exact).mean() >= 0.999


def test_truth_params_and_nested_parts():
    with pytest.raises(ValueError, match="surface_mode"):
        truth.TruthParams(surface_mode="inner")
    with pytest.raises(ValueError, match="near"):
        truth.TruthParams(near=-1)
    big, small = trimesh.creation.box((2, 2, 2)), trimesh.creation.box((1.5, 1.5, 1.5))  # 36 % of the area inside
    m = trimesh.util.concatenate([big, small])
    pts, nrm, w = truth.surface_samples(m.vertices, m.faces, 5000, np.random.default_rng(0), queries=np.zeros((1, 3)))
    assert pts.shape == nrm.shape == (5000, 3) and w == pytest.approx([2.0], abs=1e-3)
    assert np.allclose(np.abs(pts).max(axis=1), 1.0)  # every sample on the big box


# ------------------------------------------------------------------------------ metrics
def test_chamfer_f_score_and_iou_on_known_sets():
    a = np.random.default_rng(5).uniform(-1, 1, (500, 3))
    r = M.chamfer_f_score(a, a)
    assert r["cd"] == 0 and r["f_score"] == r["precision"] == r["recall"] == 1.0
    b = a + [0.03, 0, 0]  # every point 0.03 away (sets sparse enough that the shift is the NN)
    r = M.chamfer_f_score(a, b, tau=0.02)
    assert r["f_score"] < 0.2 and r["cd"] <= 0.06 + 1e-12
    r = M.chamfer_f_score(a, b, tau=0.0300001)
    assert r["f_score"] == 1.0
    assert M.chamfer_f_score(a[:1], a[:1] + [0.02, 0, 0], tau=0.02)["f_score"] == 0.0  # strict <
    assert M.iou(np.array([1, 1, 0, 0], bool), np.array([1, 0, 1, 0], bool)) == pytest.approx(1 / 3)
    assert M.iou(np.zeros(3, bool), np.zeros(3, bool)) == 1.0
    assert M.sdf_rmse(np.zeros(4), np.array([1.0, -1, 1, -1])) == 1.0
    with pytest.raises(ValueError, match="empty"):
        M.chamfer_f_score(a, a[:0])


def test_sphere_against_its_copy_scaled_by_1_1_gives_the_analytic_cd_and_iou():
    s = trimesh.creation.icosphere(subdivisions=5, radius=0.5)
    gt = truth.ground_truth(s.vertices, s.faces, truth.TruthParams(surface=20000, volume=50000),
                            np.random.default_rng(6))
    r = M.score_mesh(s.vertices * 1.1, s.faces, gt, np.random.default_rng(7))
    assert r["cd"] == pytest.approx(0.1, rel=0.02)  # 0.05 each way
    assert r["iou"] == pytest.approx(1 / 1.331, rel=0.02)  # (0.5 / 0.55)^3
    radius = np.linalg.norm(gt["eval_volume"], axis=1)
    assert r["iou"] == pytest.approx(M.iou(radius < 0.5, radius < 0.55), abs=1e-3)  # the sample's own IoU
    assert r["sdf_rmse"] == pytest.approx(0.05, rel=0.02)  # |p| - 0.55 vs |p| - 0.5 everywhere
    assert r["f_score"] == 0.0  # 0.05 > tau everywhere


def test_load_prediction_reasons(tmp_path):
    from datagen.eval.report import PredictionError, load_prediction, safe_id

    assert safe_id("proc_1|walk.bvh:5|rest:-1|lbs|0") == "proc_1_walk.bvh_5_rest_-1_lbs_0"
    trimesh.PointCloud(np.random.default_rng(0).uniform(size=(20, 3))).export(tmp_path / "cloud.ply")
    (tmp_path / "garbage.ply").write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 99999999\n")
    (tmp_path / "notes.txt").write_text("hello")
    bad = trimesh.creation.box()
    bad.vertices[0] = np.nan
    bad.export(tmp_path / "nan.obj")
    for name, reason in [("cloud.ply", "no triangles"), ("garbage.ply", "unreadable ply"),
                         ("notes.txt", "not a mesh format"), ("nan.obj", "not finite")]:
        with pytest.raises(PredictionError, match=reason):
            load_prediction(tmp_path / name)
    trimesh.creation.box().export(tmp_path / "ok.glb")
    v, f = load_prediction(tmp_path / "ok.glb")
    assert v.shape == (8, 3) and f.shape == (12, 3)


# ------------------------------------------------------------------------------ schema, manifest
def test_schema_without_eval_is_unchanged_and_optional_columns_follow_the_sizes():
    from datagen.shards.schema import arrow_schema, schema_metadata
    from datagen.shards.validate import synthetic_record
    from datagen.shards.writer import write_shard
    from datagen.shards.schema import SchemaMeta

    base = arrow_schema(64, 16, 8)
    assert not any(n.startswith("eval_") for n in base.names) and "eval" not in schema_metadata(base)
    assert base.equals(arrow_schema(64, 16, 8, eval=None), check_metadata=True)
    ev = {"surface": 10, "volume": 20, "near": 0, "surface_mode": "outer"}
    with_eval = arrow_schema(64, 16, 8, eval=ev)
    assert with_eval.names[len(base.names):] == ["eval_surface", "eval_volume", "eval_sdf", "eval_inside"]
    assert schema_metadata(with_eval)["eval"] == ev
    assert with_eval.field("eval_inside").type.value_type.value_type == pa.bool_()  # a list per source
    with pytest.raises(ValueError, match="surface_mode"):
        arrow_schema(64, 16, 8, eval={"surface": 1, "volume": 1, "near": 0})
    rec = synthetic_record("a|b", np.random.default_rng(0))
    with pytest.raises(ValueError, match="eval_surface: missing"):
        write_shard([rec], Path("/nonexistent/never.parquet"), SchemaMeta(64, 16, 8, eval=ev))


def test_manifest_eval_section(tmp_path):
    from datagen.errors import ConfigError
    from datagen.manifest import load_manifest

    head = "[characters]\nprocedural = {count = 1}\n[motions]\nprocedural = true\n[splits.test]\n"
    p = tmp_path / "m.toml"
    p.write_text(head + "[eval]\nsplits = [\"test\"]\nnear = 10\n")
    m = load_manifest(p)
    assert m.eval_for("test") == {"surface": 50000, "volume": 50000, "near": 10, "surface_mode": "outer"}
    assert m.eval_for("train") is None
    p.write_text(head + "[eval]\nsplits = [\"test\"]\nsurface = 0\nvolume = 0\n")
    assert load_manifest(p).eval_for("test") is None  # every set off
    for body, msg in [("splits = [\"val\"]", "not among the splits"), ("volume = -1", ">= 0"),
                      ("surface_mode = \"inner\"", "surface_mode"), ("points = 3", "unknown key eval.points")]:
        p.write_text(head + "[eval]\n" + body + "\n")
        with pytest.raises(ConfigError, match=msg):
            load_manifest(p)
    for name in ("train", "demo", "realdata"):
        assert load_manifest(Path(__file__).parents[1] / "manifests" / f"{name}.toml").eval_for("test") is None
    assert load_manifest(Path(__file__).parents[1] / "manifests" / "test_full.toml").eval_for("test") == \
        {"surface": 50000, "volume": 50000, "near": 0, "surface_mode": "outer"}


# ------------------------------------------------------------------------------ shards and the scorer
def only_shard(folder):
    """The one shard file of a split folder."""
    (path,) = sorted(folder.glob("shard-*.parquet"))
    return path


def read(path, columns=None):
    """A shard as one row per pair (``pairs_table``)."""
    from datagen.shards.schema import pairs_table, stored_columns

    return pairs_table(pq.read_table(path, columns=columns and stored_columns(columns)))


TINY = """
[dataset]
name = "evaltiny"
seed = 3
[characters]
procedural = { count = 2, seed = 1 }
[motions]
procedural = true
[splits.test]
characters = { last = 1 }
motions = { last = 1 }
TRAIN
[pairs]
targets_per_source = 3
source_frames = { mode = "stride", count = 1, stride = 10, start = 5 }
[geometry]
n_points = 1024
n_anchors = 64
n_completion = 16
[shards]
pairs_per_shard = 8
"""
TRAIN = """[splits.train]
characters = "rest"
motions = "rest"
max_sources = 1"""
EVAL = """
[eval]
splits = ["test"]
surface = 50000
volume = 20000
near = 600
"""


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """The tiny manifest built with ground truth on its test split (not on train), and its test
    split alone without [eval]."""
    from datagen.cli import main as cli

    root = tmp_path_factory.mktemp("eval")
    old = os.environ.get("DATAGEN_CACHE")
    os.environ["DATAGEN_CACHE"] = str(root / "cache")
    try:
        (root / "on.toml").write_text(TINY.replace("TRAIN", TRAIN) + EVAL)
        (root / "off.toml").write_text(TINY.replace("TRAIN", ""))
        for name in ("on", "off"):
            assert cli(["build", str(root / f"{name}.toml"), "--out", str(root / name), "--jobs", "2", "--quiet"]) == 0
        yield root
    finally:
        if old is None:
            os.environ.pop("DATAGEN_CACHE", None)
        else:
            os.environ["DATAGEN_CACHE"] = old


def test_shards_carry_ground_truth_only_where_asked_and_validate(built):
    from datagen.shards.schema import schema_metadata
    from datagen.shards.validate import validate_dir

    assert validate_dir(built / "on") == []
    test = read(only_shard(built / "on" / "test"))
    meta = schema_metadata(test.schema)
    assert meta["eval"] == {"surface": 50000, "volume": 20000, "near": 600, "surface_mode": "outer"}
    assert test.num_rows == 3
    for name, size in [("eval_surface", 300000), ("eval_volume", 60000), ("eval_sdf", 20000),
                       ("eval_inside", 20000), ("eval_near", 1800), ("eval_near_sdf", 600)]:
        assert test.schema.field(name).type.list_size == size
    train = pq.read_schema(only_shard(built / "on" / "train"))
    assert "eval" not in schema_metadata(train) and not any(n.startswith("eval") for n in train.names)


def test_other_readers_read_the_ground_truth(built, tmp_path, monkeypatch):
    import datasets
    import duckdb
    import polars as pl

    from datagen.reader import PairDataset

    path = only_shard(built / "on" / "test")
    want = read(path, ["eval_inside", "eval_sdf"]).to_pylist()
    monkeypatch.setenv("HF_DATASETS_OFFLINE", "1")
    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf"))
    ds = datasets.load_dataset("parquet", data_files=str(path), split="train", cache_dir=str(tmp_path / "hfc"))
    assert ds.num_rows == 1 and ds[0]["eval_inside"][1] == want[1]["eval_inside"]  # one source, 3 targets
    assert pl.read_parquet(path, columns=["eval_inside"])["eval_inside"].to_list()[0][2] == want[2]["eval_inside"]
    [(n, inside)] = duckdb.sql(f"select count(distinct r), sum(b::int) from (select r, unnest(l) as b from (select "
                               f"unnest(pair_id) as r, unnest(eval_inside) as l from '{path}'))").fetchall()
    assert (n, inside) == (3, sum(sum(r["eval_inside"]) for r in want))
    sample = next(iter(PairDataset(built / "on", split="test", columns=["eval_inside", "eval_sdf"], shuffle=False)))
    assert sample["eval_inside"].dtype.is_floating_point is False and sample["eval_inside"].shape == (20000,)
    assert np.array_equal(sample["eval_inside"].numpy(), sample["eval_sdf"].numpy() < 0)


def test_ground_truth_leaves_every_other_column_unchanged(built):
    from datagen.shards.schema import schema_metadata

    on = read(only_shard(built / "on" / "test"))
    off = read(only_shard(built / "off" / "test"))
    assert off.num_rows == 3 and on.select(off.column_names).equals(off)
    m_on, m_off = schema_metadata(on.schema), schema_metadata(off.schema)
    del m_on["eval"]
    assert {**m_on, "params_hash": "", "task_hash": ""} == {**m_off, "params_hash": "", "task_hash": ""}


def test_validate_reports_bad_ground_truth(built, tmp_path):
    from datagen.shards.validate import validate_shard

    table = pq.read_table(only_shard(built / "on" / "test"))

    def edited(name, edit):  # the column with its flat per-pair values edited
        col = table.column(name).combine_chunks()  # list<fixed_size_list>: the source's targets
        vals = col.values.values.to_numpy(zero_copy_only=False).copy()
        edit(vals)
        inner = pa.FixedSizeListArray.from_arrays(pa.array(vals, col.type.value_type.value_type),
                                                  type=col.type.value_type)
        return pa.ListArray.from_arrays(col.offsets, inner, type=col.type)

    t2 = table
    for name, edit in (("eval_inside", lambda v: v.__setitem__(7, not v[7])),  # pair 0, point 7
                       ("eval_near_sdf", lambda v: v.__setitem__(600 + 5, np.nan))):  # pair 1
        t2 = t2.set_column(t2.schema.get_field_index(name), t2.schema.field(name), edited(name, edit))
    pq.write_table(t2, tmp_path / "bad.parquet")
    got = {(p.row, p.column, p.check) for p in validate_shard(tmp_path / "bad.parquet")}
    assert got == {(0, "eval_inside", "eval_sign"), (1, "eval_near_sdf", "finite")}  # NaN: no sign problem
    pq.write_table(table.drop_columns(["eval_sdf"]), tmp_path / "short.parquet")
    got = {(p.column, p.check, p.message) for p in validate_shard(tmp_path / "short.parquet")}
    assert ("eval_sdf", "schema", "column missing") in got


def _targets(built) -> dict:
    """pair id -> its clean target mesh in the pair's normalized frame (as the clean-target baseline)."""
    from datagen.audit.report import load_build
    from datagen.eval.report import baseline_meshes
    from datagen.geometry.normalize import similarity_inverse
    from datagen.geometry.transforms import apply

    rows = read(only_shard(built / "on" / "test"), ["pair_id", "to_asset"]).to_pylist()
    name = "test/" + only_shard(built / "on" / "test").name
    meshes = baseline_meshes(load_build(built / "on")[0], name, {r["pair_id"] for r in rows},
                             "clean-target")
    return {r["pair_id"]: (apply(similarity_inverse(np.reshape(r["to_asset"], (4, 4))), meshes[r["pair_id"]][0]),
                           meshes[r["pair_id"]][1]) for r in rows}


def test_clean_target_baseline_scores_the_ceiling_and_source_scores_worse(built):
    from datagen.eval.report import evaluate, read_ground_truth

    rows, views, notes = evaluate(built / "on", baseline="clean-target")
    assert [r["status"] for r in rows] == ["scored"] * 3 and notes == []
    gts = {g["pair_id"]: g for _, _, gs in read_ground_truth(built / "on", "test") for g in gs}
    for r in rows:
        assert r["f_score"] == 1.0 and r["iou"] >= 0.999 and r["sdf_rmse"] < 1e-3
    # the two-sample floor: CD of another independent 50k outer sampling of the target
    r = rows[0]
    pts, _, _ = truth.surface_samples(*_targets(built)[r["pair_id"]], 50000, np.random.default_rng(99))
    floor = M.chamfer_f_score(gts[r["pair_id"]]["eval_surface"][:, :3], pts)["cd"]
    assert r["cd"] == pytest.approx(floor, rel=0.05)
    assert len(views) == 3 and views[0].row["cd"] >= views[-1].row["cd"]
    src, _, _ = evaluate(built / "on", baseline="source", n_samples=10000)
    assert np.mean([r["cd"] for r in src]) > np.mean([r["cd"] for r in rows])
    assert np.mean([r["iou"] for r in src]) < np.mean([r["iou"] for r in rows])


def test_eval_cli_scores_lists_missing_and_records_failures(built, tmp_path):
    from datagen.audit.report import load_build
    from datagen.cli import main as cli
    from datagen.eval.report import baseline_meshes, evaluate, safe_id

    ids = read(only_shard(built / "on" / "test"), ["pair_id"]).column("pair_id").to_pylist()
    plan, _ = load_build(built / "on")
    meshes = baseline_meshes(plan, "test/" + only_shard(built / "on" / "test").name, set(ids), "clean-target")
    pred = tmp_path / "pred"
    pred.mkdir()
    trimesh.Trimesh(*meshes[ids[0]], process=False).export(pred / f"{safe_id(ids[0])}.ply")  # asset frame
    (pred / f"{safe_id(ids[1])}.obj").write_text("v 0 0 0\nv 1 0 0\nf 1 2 7\n")  # a face past the vertices
    (pred / "nobody.ply").write_bytes(b"")
    out = tmp_path / "out"
    assert cli(["eval", str(pred), "--gt", str(built / "on"), "--out", str(out), "--frame", "asset", "--quiet"]) == 3
    rows = {r["pair_id"]: r for r in pq.read_table(out / "metrics.parquet").to_pylist()}
    assert [rows[i]["status"] for i in ids] == ["scored", "failed", "missing"]
    assert rows[ids[0]]["f_score"] == 1.0 and rows[ids[0]]["iou"] >= 0.999
    assert rows[ids[1]]["cd"] is None and rows[ids[1]]["reason"].startswith(f"{safe_id(ids[1])}.obj: unreadable obj")
    assert rows[ids[2]]["cd"] is None and rows[ids[2]]["reason"].startswith("no ")
    assert (out / "missing.txt").read_text() == ids[2] + "\n"
    summary = (out / "summary.csv").read_text().splitlines()
    assert summary[0].startswith("subset,pairs,scored,missing,failed,cd_mean") and summary[1].startswith("full,3,1,1,1,")
    page = (out / "report.html").read_text()
    assert "Plotly.newPlot" in page and ids[2] in page and "1 failed pairs" in page
    _, _, notes = evaluate(built / "on", pred_dir=pred, n_samples=2000, n_worst=0)  # forgot --frame asset
    assert any("--frame asset" in n for n in notes) and any("nobody" in n for n in notes)
    assert cli(["eval", str(pred), "--gt", str(built / "on"), "--out", str(out), "--baseline", "source"]) == 1
    assert cli(["eval", str(pred), "--gt", str(built / "off"), "--out", str(out)]) == 1  # no ground truth


def test_stress_manifest_builds_with_ground_truth_and_is_flagged(built, tmp_path, monkeypatch):
    from datagen.audit.report import cmd_select_stress
    from datagen.cli import main as cli
    from datagen.eval.report import evaluate, stress_ids, summarize
    from datagen.shards.validate import validate_dir

    monkeypatch.setenv("DATAGEN_CACHE", str(built / "cache"))
    stress = tmp_path / "stress.toml"
    assert cmd_select_stress(Namespace(manifest=str(built / "on.toml"), count=1, out=str(stress))) == 0
    doc = tomllib.loads(stress.read_text())
    assert doc["eval"]["splits"] == ["test"] and doc["eval"]["near"] == 600
    assert cli(["build", str(stress), "--out", str(tmp_path / "s"), "--quiet"]) == 0
    assert validate_dir(tmp_path / "s") == []
    one = read(only_shard(tmp_path / "s" / "test")).to_pylist()
    assert len(one) == 1
    full = {r["pair_id"]: r for r in read(only_shard(built / "on" / "test")).to_pylist()}
    # the same pair, the same draws: alone in its source here, so in a frame of its own (the
    # full build's source frame holds its 3 targets); its surface samples are equal in asset
    # coordinates (the volume and near-surface sets are drawn in the frame's units)
    ref = full[one[0]["pair_id"]]
    for col in ("eval_surface", "target_points"):
        got, want = (apply(np.reshape(r["to_asset"], (4, 4)), np.reshape(r[col], (-1, 6))[:, :3]) for r in (one[0], ref))
        np.testing.assert_allclose(got, want, atol=2e-6 * np.abs(want).max(), err_msg=col)
    flagged = stress_ids(str(stress))
    rows, _, _ = evaluate(built / "on", baseline="clean-target", stress=flagged, n_samples=5000, n_worst=0)
    assert [r["pair_id"] for r in rows if r["stress"]] == [one[0]["pair_id"]]
    sub = {d["subset"]: d for d in summarize(rows)}
    assert sub["stress"]["pairs"] == sub["stress"]["scored"] == 1 and sub["full"]["pairs"] == 3
    assert sub["stress"]["iou_mean"] >= 0.999


def test_test_full_manifest_builds_with_ground_truth_on_a_real_character(tmp_path, monkeypatch):
    """manifests/test_full.toml as shipped (its [eval], [pairs], [geometry]) over Xbot and one real
    clip instead of data/ (absent here), one source: built, validated, its ceiling scored."""
    from conftest import realdata_file

    from datagen.cli import main as cli
    from datagen.eval.report import evaluate

    xbot, clip = realdata_file("Xbot.glb"), realdata_file("mixamo_test_freebvh.bvh")
    text = (Path(__file__).parents[1] / "manifests" / "test_full.toml").read_text()
    text = text.replace('globs = ["../data/mixamo/characters/*.fbx", "../data/humanrig/**/*.glb"]', f'globs = ["{xbot}"]')
    text = text.replace('globs = ["../data/motions/**/*.bvh", "../data/motions/**/*.fbx"]', f'globs = ["{clip}"]')
    text = text.replace("motions = { last = 25 }\n", "motions = { last = 25 }\nmax_sources = 1\n")
    assert text.count(str(xbot)) == 1 and text.count(str(clip)) == 1 and "max_sources" in text
    (tmp_path / "m.toml").write_text(text)
    monkeypatch.setenv("DATAGEN_CACHE", str(tmp_path / "cache"))
    assert cli(["build", str(tmp_path / "m.toml"), "--out", str(tmp_path / "s"), "--quiet"]) == 0
    assert cli(["validate", str(tmp_path / "s")]) == 0
    table = read(only_shard(tmp_path / "s" / "test"), ["eval_surface", "eval_inside"])
    assert table.num_rows == 1 and len(table.column("eval_surface")[0]) == 50000 * 6
    rows, _, _ = evaluate(tmp_path / "s", baseline="clean-target", n_worst=0)
    # F: 1 up to slivers of outer surface (inner parts poking through the body) far smaller than
    # the sample spacing: 2 of 50k predicted samples have no ground-truth sample within tau here
    assert rows[0]["f_score"] >= 0.9999 and rows[0]["iou"] >= 0.999 and rows[0]["sdf_rmse"] < 1e-3


def test_card_one_liner_reads_splits_with_and_without_ground_truth(built):
    """The card's DuckDB query over every split: one row per pair, the ground truth NULL on the
    split built without it."""
    import duckdb

    from datagen.shards.writer import read_index

    out = built / "on"
    index = read_index(out)
    text = (out / "README.md").read_text()
    assert "union_by_name = true" in text and "UNNEST(eval_sdf) AS eval_sdf" in text
    sql = text.split('duckdb.sql("', 1)[1].split('")', 1)[0].replace("OUT/", f"{out}/")
    rows = duckdb.sql(f"SELECT split, count(*), count(eval_sdf) FROM ({sql}) GROUP BY split ORDER BY split").fetchall()
    assert rows == [("test", index["splits"]["test"], index["splits"]["test"]), ("train", index["splits"]["train"], 0)]
