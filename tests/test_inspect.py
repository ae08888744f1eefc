"""``datagen inspect``: counts of every real file against SOURCES.md, JSON shape, bad files."""

from __future__ import annotations

import json
import re

import pytest

from conftest import CHARACTERS, MOTIONS, REALDATA
from datagen.cli import main

# Joints per SOURCES.md "Skins / joints", as unique joints: Soldier "2 / 49+2" is 49 (the visor
# skin's Neck/Head are also in the body skin), RobotExpressive "2 / 43+43" is 43 (identical
# joint lists), RecursiveSkeletons "84 / 10 each (840 unique)" is 840, the FBX files count bones.
JOINTS = {"RiggedSimple.glb": 2, "RiggedFigure.glb": 19, "CesiumMan.glb": 19, "Fox.glb": 24,
          "RecursiveSkeletons.glb": 840, "SimpleSkin.gltf": 2, "Soldier.glb": 49, "Xbot.glb": 67,
          "RobotExpressive.glb": 43, "Y_Bot.fbx": 65, "Samba_Dancing.fbx": 67, "bitmoji.glb": 64,
          "delfem2_rig_transfer_from_bvh.glb": 31}


def sources_rows(section: str) -> dict[str, dict[str, str]]:
    """Rows of a SOURCES.md table (characters or motions) keyed by file name."""
    text = (REALDATA / "SOURCES.md").read_text()
    body = text.split(f"## {section}", 1)[1].split("\n## ", 1)[0]
    lines = [ln for ln in body.splitlines() if ln.startswith("|")]
    header = [h.strip() for h in lines[0].strip("|").split("|")]
    rows = {}
    for ln in lines[2:]:
        cells = [c.strip() for c in ln.strip("|").split("|")]
        rows[cells[0].rsplit("/", 1)[-1]] = dict(zip(header, cells))
    return rows


def run_json(capsys, path) -> dict:
    assert main(["inspect", "--json", str(path)]) == 0
    out = capsys.readouterr().out
    return json.loads(out)  # exactly one JSON object


@pytest.mark.parametrize("name", sorted(JOINTS))
def test_character_counts_match_sources(capsys, name):
    if not (CHARACTERS / name).exists():
        pytest.skip(reason=f"../shared/realdata has no {name} (real-data tests run only beside a shared/ checkout)")
    row = sources_rows("Characters")[name]
    v, f = (int(x) for x in re.findall(r"\d+", row["Vertices / tris"])[:2])
    d = run_json(capsys, CHARACTERS / name)
    assert d["kind"] == "character"
    assert (d["vertices"], d["faces"], d["joints"]) == (v, f, JOINTS[name])
    assert len(d["joint_names"]) == d["joints"] and d["unit_meters"] == 1.0 and d["up_axis"] == "+Y"
    assert d["sha256"] == row["sha256"].strip("`")


def test_motion_counts_match_sources(capsys):
    pytest.importorskip("datagen.assets.bvh", reason="the BVH reader (datagen.assets.bvh) is not there yet")
    if not MOTIONS.is_dir():
        pytest.skip(reason="../shared/realdata is absent (real-data tests run only beside a shared/ checkout)")
    rows = sources_rows("Motions")
    assert rows
    for name, row in rows.items():
        d = run_json(capsys, MOTIONS / name)
        joints = int(re.match(r"\d+", row["Joints (+End Sites)"]).group())
        assert d["kind"] == "motion" and d["joints"] == joints and d["frames"] == int(row["Frames"]), name
        assert d["frame_time"] == pytest.approx(float(row["Frame time (fps)"].split()[0]), rel=1e-6), name


def test_text_output_and_bad_files(capsys, tmp_path):
    bad = tmp_path / "broken.glb"
    bad.write_bytes(b"glTF\x02\x00\x00\x00\xff\xff\x00\x00")
    assert main(["inspect", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "broken.glb" in err and "truncated" in err and "Traceback" not in err
    (tmp_path / "x.obj").write_text("v 0 0 0\n")
    assert main(["inspect", "--json", str(tmp_path / "x.obj")]) == 2
    assert ".obj" in capsys.readouterr().err
    assert main(["inspect", str(tmp_path / "missing.glb")]) == 2
    assert "missing.glb" in capsys.readouterr().err
    if (CHARACTERS / "SimpleSkin.gltf").exists():
        assert main(["inspect", str(CHARACTERS / "SimpleSkin.gltf")]) == 0
        out = capsys.readouterr().out
        assert "10 vertices" in out and "2 joints" in out


# --- the height of a humanoid as loaded ----------------------------------------------------------------
def scaled_rig(path, height_m: float, seed: int = 3):
    """A procedural humanoid GLB scaled (on its root joints' scale) to ``height_m`` tall."""
    import numpy as np

    from datagen.assets.loader import load_character
    from datagen.assets.procedural import write_character
    from test_vrm import read_glb, write_glb

    src = path.with_name(f"unscaled-{path.name}")
    write_character(src, seed)
    c = load_character(src)
    f = height_m / float(np.ptp(c.vertices[:, 1]))
    doc, binchunk = read_glb(src)
    for r in doc["scenes"][0]["nodes"]:
        if "mesh" not in doc["nodes"][r]:
            doc["nodes"][r]["scale"] = [f, f, f]
    src.unlink()
    return write_glb(path, doc, binchunk)


def test_a_humanoid_28_m_tall_is_warned_about(capsys, tmp_path):
    big, ok = scaled_rig(tmp_path / "giant.glb", 28.0), scaled_rig(tmp_path / "person.glb", 1.7)
    d = run_json(capsys, big)
    assert d["height_m"] == pytest.approx(28.0, rel=1e-6)
    assert d["warnings"] == [f"{big}: humanoid 28 m tall as loaded, outside 0.5-2.6 m; check the file's units "
                             "(unit metadata, armature scale)"]
    assert main(["inspect", str(big)]) == 0
    out = capsys.readouterr().out
    assert f"  warning: {big}: humanoid 28 m tall" in out and "height: 28 m (humanoid, as loaded)" in out
    d = run_json(capsys, ok)
    assert d["height_m"] == pytest.approx(1.7, rel=1e-6) and d["warnings"] == []
    # not a humanoid: no height, no warning, whatever its size
    if (CHARACTERS / "RiggedSimple.glb").exists():
        d = run_json(capsys, CHARACTERS / "RiggedSimple.glb")
        assert d["height_m"] is None and d["warnings"] == []

    # the plan warns about it too (stdout), naming the file and the height
    m = tmp_path / "m.toml"
    m.write_text(f'[dataset]\nname = "h"\nseed = 0\n[characters]\nglobs = ["{tmp_path}/*.glb"]\n'
                 "[motions]\nprocedural = true\n")
    assert main(["plan", str(m)]) == 0
    out = capsys.readouterr().out
    assert f"warning: character giant.glb ({big}) is a humanoid 28 m tall as loaded, outside 0.5-2.6 m" in out
    assert "person.glb" not in out
