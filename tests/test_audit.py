"""The alpha-wrap defect audit (issue 8): metrics, the report in headless Chromium, stress selection."""

from __future__ import annotations

import os
import subprocess
import tomllib
from argparse import Namespace
from pathlib import Path

import numpy as np
import pytest

from browser import chromium
from datagen.audit import metrics as M

pytestmark = pytest.mark.timeout(600)

ARM = ("Arm", "ForeArm", "Hand")                # arm bones (fingers excluded)
TORSO = ("Hips", "Spine", "Spine1", "Spine2")


def _short(name: str) -> str:
    return name.rsplit(":", 1)[-1]


def _is_arm(name: str) -> bool:
    s = _short(name)
    return any(s == side + b for side in ("Left", "Right") for b in ARM)


def _arm_torso_pairs(audit, names) -> list[tuple[str, str]]:
    out = []
    for a, b, _ in audit.pairs:
        na, nb = names[a], names[b]
        if (_is_arm(na) and _short(nb) in TORSO) or (_is_arm(nb) and _short(na) in TORSO):
            out.append((_short(na), _short(nb)))
    return out


def _fused_area_on(character, vertices, audit, wanted) -> float:
    """Fused area (asset units^2) of the clean faces whose dominant joint satisfies ``wanted``."""
    from datagen.geometry.correspond import dominant_joint

    f = np.arange(len(character.faces))
    bone = dominant_joint(character.skin_joints, character.skin_weights, character.faces, f,
                          np.full((len(f), 3), 1 / 3), character.n_joints)
    area = M.face_areas(vertices, character.faces) * audit.clean_far
    keep = np.array([wanted(character.joint_names[b]) for b in bone])
    return float(area[keep].sum())


# ------------------------------------------------------------------- procedural character poses
@pytest.fixture(scope="module")
def posed():
    """A procedural character (arms resting close to the torso) at rest and with arms raised."""
    from datagen.assets.procedural import generate_character
    from datagen.geometry.transforms import axis_angle_to_quat
    from datagen.pair import Skinner
    from datagen.poses import identity_pose
    from datagen.wrap import wrap_mesh

    c = generate_character(0)
    sk = Skinner(c, "lbs")
    rest = identity_pose(c.n_joints)
    raised = identity_pose(c.n_joints)
    rot = c.bind_global[:, :3, :3]
    # +100 deg about the forward axis (+Z) lifts the left arm (+X side) from ~70 deg below the
    # horizontal to ~30 deg above it; mirrored for the right arm. (At ~150 deg the upper arms
    # reach the neck: a different, real self-contact the audit reports as Neck-Arm pairs.)
    for side, sign in (("Left", 1.0), ("Right", -1.0)):
        j = c.joint_index(f"mixamorig:{side}Arm")
        raised.rotations[0, j] = axis_angle_to_quat(rot[j].T @ np.array([0.0, 0.0, 1.0]), np.radians(100.0) * sign)
    out = {"character": c}
    for name, pose in (("rest", rest), ("raised", raised)):
        v = sk.vertices(sk.globals(pose))[0]
        w = wrap_mesh(v, c.faces)
        tau = M.audit_tau(v, 0.001)
        a = M.audit_source(v, c.faces, w.vertices, w.faces, c.skin_joints, c.skin_weights, c.parents,
                           c.joint_names, tau, c.unit_meters)
        out[name] = (v, w, a)
    return out


def test_rest_pose_fuses_arms_to_torso(posed):
    c = posed["character"]
    v, w, a = posed["rest"]
    m = a.metrics
    assert m["fused_area_cm2"] > 0 and m["bridged_area_cm2"] > 0
    assert m["wrap_watertight"] and m["wrap_manifold"] and m["wrap_components"] == 1
    pairs = _arm_torso_pairs(a, c.joint_names)
    sides = {p[0][:4] if _is_arm("x:" + p[0]) else p[1][:4] for p in pairs}
    assert sides == {"Left", "Righ"}, f"expected arm-torso pairs on both sides, got {pairs}"
    assert "Spine" in m["fused_pairs"] and "Arm" in m["fused_pairs"]
    assert m["fused_pairs"].count("cm^2") == m["n_fused_pairs"] > 0
    arm_torso = _fused_area_on(c, v, a, lambda n: _is_arm(n) or _short(n) in TORSO)
    assert arm_torso * 1e4 > 100.0, f"arm/torso fused area {arm_torso * 1e4:.0f} cm^2"


def test_raised_arms_unfuse_arm_and_torso(posed):
    c = posed["character"]
    v0, _, rest = posed["rest"]
    v1, _, up = posed["raised"]
    assert _arm_torso_pairs(up, c.joint_names) == []
    def arm_torso(n):
        return _is_arm(n) or _short(n) in TORSO
    before, after = _fused_area_on(c, v0, rest, arm_torso), _fused_area_on(c, v1, up, arm_torso)
    assert after < 0.15 * before, f"arm/torso fused area {after * 1e4:.0f} vs rest {before * 1e4:.0f} cm^2"
    # what stays (neck and crotch concavities, fingers at the hand) is smaller than the rest pose's
    assert up.metrics["fused_area_cm2"] < rest.metrics["fused_area_cm2"]
    assert up.metrics["self_contact_score"] < rest.metrics["self_contact_score"]


# ----------------------------------------------------------------------------- metric units
def test_quadrature_weights_and_points():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 2, 0], [5, 5, 5]], float)
    f = np.array([[0, 1, 2], [1, 3, 2]])
    pts, fid, w = M.face_quadrature(v, f, 0.3)
    np.testing.assert_allclose(np.bincount(fid, w), M.face_areas(v, f), rtol=1e-12)
    assert np.all(np.diff(fid) >= 0)
    first = pts[fid == 0]  # inside triangle 0: x, y >= 0 and x + y/2 <= 1
    assert len(first) == int(np.ceil(np.sqrt(5) / 0.3)) ** 2
    assert np.all(first[:, 0] > 0) and np.all(first[:, 1] > 0) and np.all(first[:, 0] + first[:, 1] / 2 < 1)


def test_far_area_matches_disc_within_the_documented_band():
    """Area of a triangle farther than tau from a point = triangle minus a disc; the error stays
    inside the band tau (1 +- 1/(k sqrt 3)) for spacing tau / k."""
    from scipy.spatial import cKDTree

    v = np.array([[0, 0, 0], [4, 0, 0], [0, 4, 0]], float)
    f = np.array([[0, 1, 2]])
    p, tau, k = np.array([[1.0, 1.0, 0.0]]), 0.5, 4
    pts, fid, w = M.face_quadrature(v, f, tau / k)
    d, _ = cKDTree(p).query(pts)
    got = M.far_area(d, fid, w, 1, tau)[0]
    band = np.pi * ((tau * (1 + 1 / (k * np.sqrt(3)))) ** 2 - (tau * (1 - 1 / (k * np.sqrt(3)))) ** 2)
    assert abs(got - (8.0 - np.pi * tau ** 2)) <= band
    assert M.far_area(d, fid, w, 1, 10.0)[0] == 0.0


def test_bone_adjacency_rule():
    #        0
    #      1   4
    #     2 3    5
    adj = M.bone_adjacency(np.array([-1, 0, 1, 1, 0, 4]))
    assert adj[0, 1] and adj[1, 2] and adj[2, 3] and adj[1, 4]      # parent/child, siblings
    assert not adj[0, 2] and not adj[2, 5] and not adj[3, 4]         # grandparent, cousins, uncle
    assert np.array_equal(adj, adj.T) and adj.diagonal().all()


def test_fused_pairs_per_component():
    # two separate wrap strips (faces 0-1 and 2-3); strip A anchored on bones 2 and 5 (cousins),
    # strip B on 2 and 3 (siblings: adjacent, not a pair)
    faces = np.array([[0, 1, 2], [1, 3, 2], [10, 11, 12], [11, 13, 12]])
    parents = np.array([-1, 0, 1, 1, 0, 4])
    sf = np.array([0, 0, 1, 2, 3])
    sw = np.array([1.0, 2.0, 3.0, 1.0, 1.0])
    sb = np.array([2, 2, 5, 2, 3])
    pairs = M.fused_bone_pairs(faces, sf, sw, sb, parents)
    assert pairs == [(2, 5, 6.0)]
    assert M.format_pairs(pairs, ["a", "b", "c", "d", "e", "f"], 1e4) == "c-f: 60000 cm^2"
    assert M.fused_bone_pairs(faces, sf, sw, sb, parents, min_area=7.0) == []
    # a bone below MIN_BONE_SHARE of its component does not participate
    assert M.fused_bone_pairs(faces, np.array([0, 1]), np.array([100.0, 1.0]), np.array([2, 5]), parents) == []


def test_wrap_validity_of_closed_open_and_torus():
    import trimesh

    box = trimesh.creation.box()
    ok = M.wrap_validity(box.vertices, box.faces)
    assert ok["watertight"] and ok["manifold"] and ok["genus"] == 0 and ok["components"] == 1
    assert ok["volume"] == pytest.approx(1.0)
    opened = M.wrap_validity(box.vertices, box.faces[1:])
    assert not opened["watertight"] and not opened["manifold"] and opened["genus"] == -1
    torus = trimesh.creation.torus(1.0, 0.3)
    assert M.wrap_validity(torus.vertices, torus.faces)["genus"] == 1


def test_exposure_counts_only_uncovered_surface():
    import trimesh

    box = trimesh.creation.box(extents=(1, 1, 1))
    top = box.vertices[:, 2].max()
    pts, _, _ = M.face_quadrature(box.vertices, box.faces, 0.05)
    anchors = pts[pts[:, 2] < top - 1e-9]  # every face but the top (z = 0.5) carries anchors
    exposed, exposed_all, gap = M.exposed_area(box.vertices, box.faces, anchors, 0.1, 0.02)
    assert 0.5 < exposed.sum() < 1.0  # the top's interior (1 m^2 minus a rim) and nothing else
    np.testing.assert_array_equal(exposed, exposed_all)  # one closed box: all outer
    normal = M.face_areas(box.vertices, box.faces)
    on_top = np.abs(box.vertices[box.faces][:, :, 2] - top).max(axis=1) < 1e-9
    assert exposed[~on_top].sum() == 0 and gap == pytest.approx(0.5, abs=0.05)
    assert exposed[on_top].sum() <= normal[on_top].sum()
    assert M.covering_radius(pts, pts) == 0.0


def test_score_formula_and_ranking():
    from datagen.audit.report import rank_pairs

    assert M.self_contact_score(0.1, 0.05, 3) == pytest.approx(0.15 + 3 * M.PAIR_WEIGHT)
    rows = [{"pair_id": p, "self_contact_score": s} for p, s in [("b", 0.2), ("a", 0.2), ("c", 0.5), ("d", 0.1)]]
    assert [r["pair_id"] for r in rank_pairs(rows, 3)] == ["c", "a", "b"]


# --------------------------------------------------------------------------------- end to end
TINY = """
[dataset]
name = "tiny"
seed = 3
[characters]
procedural = { count = 1, seed = 0 }
[motions]
procedural = true
[splits.test]
characters = "rest"
motions = { names = ["crouch"] }
[pairs]
targets_per_source = 2
source_frames = { mode = "stride", count = 1, stride = 10, start = 25 }
rest_source_prob = 0.0
rest_target_prob = 0.0
finger_prob = 0.5
[geometry]
n_points = 2048
n_anchors = 256
n_completion = 64
[shards]
pairs_per_shard = 8
"""


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A one-source, two-pair manifest on the procedural assets, audited from the manifest."""
    from datagen.audit.report import cmd_audit

    root = tmp_path_factory.mktemp("audit")
    old = os.environ.get("DATAGEN_CACHE")
    os.environ["DATAGEN_CACHE"] = str(root / "cache")
    try:
        manifest = root / "manifests" / "tiny.toml"
        manifest.parent.mkdir()
        manifest.write_text(TINY)
        assert cmd_audit(Namespace(source=str(manifest), out=str(root / "audit"))) == 0
        yield {"root": root, "manifest": manifest, "out": root / "audit"}
    finally:
        if old is None:
            os.environ.pop("DATAGEN_CACHE", None)
        else:
            os.environ["DATAGEN_CACHE"] = old


def test_audit_parquet_has_one_row_per_pair(tiny):
    import pyarrow.parquet as pq

    t = pq.read_table(tiny["out"] / "audit.parquet").to_pylist()
    assert len(t) == 2 and len({r["pair_id"] for r in t}) == 2 and len({r["source_id"] for r in t}) == 1
    for r in t:
        assert r["split"] == "test" and r["source_motion"] == "crouch" and r["source_frame"] == 25
        assert r["fused_area_cm2"] > 0 and r["wrap_watertight"]
        # a procedural character hides nothing at the bind pose: every surface counts, as before
        assert not r["outer_only"] and r["fused_all_area_cm2"] == r["fused_area_cm2"]
        assert r["exposed_all_area_cm2"] == r["exposed_area_cm2"]
        assert 0 <= r["exposed_frac"] <= 1 and 0 <= r["n_completion_far"] <= r["n_completion_far_tau"] <= 64
        assert r["self_contact_score"] == pytest.approx(
            M.self_contact_score(r["fused_frac"], r["bridged_frac"], r["n_fused_pairs"]))
        assert r["audit_source_seconds"] > 0 and r["wrap_seconds"] > 0
    assert t[0]["fused_area_cm2"] == t[1]["fused_area_cm2"]  # source metrics repeated per pair


def test_audit_of_built_shards_matches_the_manifest_audit(tiny, tmp_path, monkeypatch):
    """Shard mode reads target anchors from the shards and recomputes the geometry: the result
    must equal the manifest mode's (same poses, same wrap), and build.json is required."""
    import pyarrow.parquet as pq

    from datagen.audit.report import cmd_audit
    from datagen.errors import ConfigError
    from datagen.executors.base import build
    from datagen.manifest import load_manifest
    from datagen.plan import make_plan

    monkeypatch.setenv("DATAGEN_CACHE", str(tiny["root"] / "cache"))
    shards = tmp_path / "shards"
    shards.mkdir()
    assert build(make_plan(load_manifest(tiny["manifest"])), shards, jobs=1) == 0
    assert cmd_audit(Namespace(source=str(shards), out=str(tmp_path / "a"))) == 0
    a = {r["pair_id"]: r for r in pq.read_table(tmp_path / "a" / "audit.parquet").to_pylist()}
    b = {r["pair_id"]: r for r in pq.read_table(tiny["out"] / "audit.parquet").to_pylist()}
    assert a.keys() == b.keys()
    for pid in a:
        for key in ("fused_area_cm2", "bridged_area_cm2", "exposed_area_cm2", "n_completion_far"):
            assert a[pid][key] == pytest.approx(b[pid][key], rel=1e-5), (pid, key)
        assert a[pid]["fused_pairs"] == b[pid]["fused_pairs"]
    (shards / "build.json").unlink()
    with pytest.raises(ConfigError, match="build.json"):
        cmd_audit(Namespace(source=str(shards), out=str(tmp_path / "b")))


def test_select_stress_writes_a_resolved_manifest(tiny, monkeypatch):
    from datagen.audit.report import cmd_select_stress

    monkeypatch.setenv("DATAGEN_CACHE", str(tiny["root"] / "cache"))
    out = tiny["root"] / "out" / "stress.toml"
    assert cmd_select_stress(Namespace(manifest=str(tiny["manifest"]), count=1, out=str(out))) == 0
    doc = tomllib.loads(out.read_text())
    explicit = doc["pairs"]["explicit"]
    assert len(explicit) == 1
    # both pairs share the source (equal scores): the tie goes to the smaller pair id
    e = explicit[0]
    import pyarrow.parquet as pq

    ids = sorted(r["pair_id"] for r in pq.read_table(tiny["out"] / "audit.parquet").to_pylist())
    assert e["pair_id"] == ids[0] and e["split"] == "test" and e["source"] == {"motion": "crouch", "frame": 25}
    assert doc["dataset"]["name"] == "tiny_stress" and doc["characters"]["procedural"] == {"count": 1, "seed": 0}
    assert doc["geometry"]["n_points"] == 2048 and "test" in doc["splits"]
    first = out.read_text()
    cmd_select_stress(Namespace(manifest=str(tiny["manifest"]), count=1, out=str(out)))
    assert out.read_text() == first  # deterministic


# ------------------------------------------------------------------------------ the HTML report
def test_report_renders_in_headless_chromium(tiny, tmp_path):
    import matplotlib.image

    report = tiny["out"] / "report.html"
    text = report.read_text()
    assert "http://" not in text.split("<script", 1)[0]  # nothing fetched: plotly is embedded
    assert text.count('id="view-0"') == 1 and "cm²" in text and "class='sortable'" in text
    assert "data:image/png;base64," in text
    exe = chromium()
    shot = tmp_path / "shot.png"
    cmd = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--use-gl=swiftshader",
           "--enable-unsafe-swiftshader", "--virtual-time-budget=10000", f"--screenshot={shot}",
           "--window-size=1280,2000", "--disable-background-networking", "--disable-component-update",
           "--disable-sync", "--no-first-run", f"--user-data-dir={tmp_path / 'profile'}",
           "--enable-logging=stderr", "--v=0", report.as_uri()]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    log = proc.stdout + proc.stderr
    assert shot.exists(), f"no screenshot (exit {proc.returncode}): {log[-2000:]}"
    bad = [ln for ln in log.splitlines() if "Uncaught" in ln or "ERROR:CONSOLE" in ln]
    assert not bad, "console errors:\n" + "\n".join(bad)
    img = matplotlib.image.imread(str(shot))[..., :3]  # (2000, 1280, 3) float in [0, 1]
    assert img.shape[:2] == (2000, 1280)
    # the first 3D view sits below the summary; the page is white elsewhere there
    region = img[350:900, 40:1240]
    assert region.std() > 0.05, "3D view region is blank"
    # the rendered meshes: many mid-grey shaded pixels (the legend swatches are a few hundred)
    grey = (np.abs(region - region.mean(axis=2, keepdims=True)).max(axis=2) < 0.03) & \
        (region.mean(axis=2) > 0.2) & (region.mean(axis=2) < 0.85)
    assert grey.sum() > 5000, f"only {int(grey.sum())} mesh-grey pixels in the 3D view region"


def test_show_page_renders_and_toggles_each_layer(tmp_path, monkeypatch):
    """`datagen show`: one offline page; in headless Chromium every layer's legend entry, clicked
    as a user clicks it, hides that layer (the view changes) and a second click shows it again."""
    from datagen.cli import main as cli
    from datagen.show import LAYERS

    from browser import Browser
    from test_build import DEMO_LIKE

    monkeypatch.setenv("DATAGEN_CACHE", str(tmp_path / "cache"))
    mp = tmp_path / "m.toml"
    mp.write_text(DEMO_LIKE + "[geometry]\nn_points = 2048\nn_anchors = 256\nn_completion = 64\nwrap = false\n")
    shards = tmp_path / "shards"
    assert cli(["build", str(mp), "--out", str(shards), "--quiet"]) == 0
    import pyarrow.parquet as pq

    pid = pq.read_table(next(shards.glob("train/*.parquet")), columns=["pair_id"]).column(0)[0][0].as_py()
    page = tmp_path / "pair.html"
    assert cli(["show", str(shards), "--pair", pid, "-o", str(page)]) == 0
    assert cli(["show", str(shards), "--pair", "nope", "-o", str(page)]) == 1  # names the pair and folder
    text = page.read_text()
    assert "http://" not in text.split("<script", 1)[0] and all(name in text for name in LAYERS)
    (tmp_path / "profile").mkdir()
    with Browser(str(tmp_path / "profile"), 1400, 800) as b:
        b.open(page.as_uri())
        items = "document.querySelectorAll('#pair .legend .traces')"
        assert b.wait_for(f"{items}.length") == len(LAYERS)
        base = b.screenshot()  # (800, 1400, 3)
        views = {0: base[120:640, 20:690], 1: base[120:640, 710:1380]}  # source | target scene
        for v in views.values():
            assert v.std() > 0.05, "a 3D view is blank"
        for i, name in enumerate(LAYERS):
            x, y = b.eval(f"(() => {{ const e = Array.from({items}).find(t => t.textContent.trim() === "
                          f"{name!r}); const r = e.getBoundingClientRect(); "
                          "return [r.x + r.width / 2, r.y + r.height / 2]; })()")
            b.click(x, y)
            b.wait_for(f"document.getElementById('pair').data[{i}].visible === 'legendonly'")
            shot = b.screenshot()
            side = 0 if i < 3 else 1
            region = (slice(120, 640), slice(20, 690)) if side == 0 else (slice(120, 640), slice(710, 1380))
            assert np.abs(shot[region] - base[region]).mean() > 1e-3, f"hiding {name!r} changed nothing"
            b.click(x, y)
            b.wait_for(f"document.getElementById('pair').data[{i}].visible !== 'legendonly'")
        assert not b.errors(), b.errors()


def test_stress_manifest_builds_exactly_its_pairs(tiny, monkeypatch, tmp_path):
    """The resolved manifest loads and plans exactly the chosen pairs, with the same ids."""
    from datagen.audit.report import cmd_select_stress
    from datagen.manifest import load_manifest
    from datagen.plan import make_plan

    monkeypatch.setenv("DATAGEN_CACHE", str(tiny["root"] / "cache"))
    out = tiny["root"] / "out" / "stress2.toml"
    assert cmd_select_stress(Namespace(manifest=str(tiny["manifest"]), count=2, out=str(out))) == 0
    want = [e["pair_id"] for e in tomllib.loads(out.read_text())["pairs"]["explicit"]]
    plan = make_plan(load_manifest(out))
    assert [p.pair_id for p in plan.pairs()] == want
    assert {p.pair_id for p in plan.pairs()} <= {p.pair_id for p in make_plan(load_manifest(tiny["manifest"])).pairs()}
