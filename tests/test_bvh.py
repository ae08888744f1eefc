"""BVH reader, writer and FK: synthetic clips with known answers, the real clips against bvhio,
bad input, and a fuzz test that the reader raises nothing but MotionError."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from datagen.assets.bvh import (chain_fk, euler_to_quat_fast, format_bvh, global_positions,
                                global_transforms, parse_bvh, read_bvh, write_bvh, zero_pose_positions)
from datagen.constants import MAX_BVH_FRAMES
from datagen.errors import MotionError
from datagen.geometry.transforms import euler_to_quat, quat_conj, quat_mul, quat_to_matrix
from tests.conftest import realdata_file

# Three joints; LeftLeg carries 6 channels whose positions differ from its OFFSET (Bandai-style);
# Spine has a different rotation order from the root.
SMALL = """HIERARCHY
ROOT Hips
{
  OFFSET 0 90 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Spine
  {
    OFFSET 0 10 0
    CHANNELS 3 Zrotation Yrotation Xrotation
    End Site
    {
      OFFSET 0 20 0
    }
  }
  JOINT LeftLeg
  {
    OFFSET 10 0 0
    CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 -40 0
    }
  }
}
MOTION
Frames: 3
Frame Time: 0.0333333
1 90 2 0 0 0 0 0 0 12 0 0 0 0 0
1.5 91 2 10 20 30 5 -5 45 11 -1 0 -30 0 10
2 92 2 90 0 0 0 90 0 11 -1 0 0 0 -90
"""
SECOND_DATA_LINE = 29
VALUES = np.array([[1, 90, 2, 0, 0, 0, 0, 0, 0, 12, 0, 0, 0, 0, 0],
                   [1.5, 91, 2, 10, 20, 30, 5, -5, 45, 11, -1, 0, -30, 0, 10],
                   [2, 92, 2, 90, 0, 0, 0, 90, 0, 11, -1, 0, 0, 0, -90]], dtype=np.float64)

REAL_CLIPS = ["threejs_pirouette.bvh", "cmu_01_01.bvh", "cmu_walk_delfem2.bvh", "dme_example_cmuskel.bvh",
              "mixamo_test_freebvh.bvh", "mocapbank_test.bvh", "bandai2_raise-up-both-hands_normal_001.bvh",
              "bandai2_wave-both-hands_normal_001.bvh", "bandai1_bow_normal_001.bvh",
              "bandai1_kick_normal_001.bvh", "bandai1_dance-short_normal_001.bvh"]
# Joint and frame counts from ../shared/realdata/SOURCES.md
COUNTS = {"threejs_pirouette.bvh": (43, 592), "cmu_01_01.bvh": (31, 2752), "cmu_walk_delfem2.bvh": (31, 344),
          "dme_example_cmuskel.bvh": (31, 278), "mixamo_test_freebvh.bvh": (55, 69),
          "mocapbank_test.bvh": (19, 455), "bandai2_raise-up-both-hands_normal_001.bvh": (22, 51),
          "bandai2_wave-both-hands_normal_001.bvh": (22, 201), "bandai1_bow_normal_001.bvh": (22, 138),
          "bandai1_kick_normal_001.bvh": (22, 358), "bandai1_dance-short_normal_001.bvh": (22, 1901)}


def _rotation_error_deg(qa: np.ndarray, qb: np.ndarray) -> float:
    """Largest angle (degrees) between unit quaternions qa, qb : (..., 4)."""
    d = quat_mul(quat_conj(qa), qb)  # relative rotation; atan2 keeps small angles accurate
    angle = 2 * np.arctan2(np.linalg.norm(d[..., 1:], axis=-1), np.abs(d[..., 0]))
    return float(np.degrees(angle).max(initial=0.0))


# --- parsing -------------------------------------------------------------------------------

def test_small_clip_structure_and_channels():
    m = parse_bvh(SMALL)
    assert m.joint_names == ["Hips", "Spine", "LeftLeg"]
    assert m.parents.tolist() == [-1, 0, 0]
    assert m.n_frames == 3 and m.frame_time == pytest.approx(0.0333333)
    np.testing.assert_array_equal(m.offsets, [[0, 90, 0], [0, 10, 0], [10, 0, 0]])
    assert m.channels[1] == ("Zrotation", "Yrotation", "Xrotation")
    assert sorted(m.end_sites) == [1, 2]
    np.testing.assert_array_equal(m.end_sites[2], [0, -40, 0])
    # position channels replace the OFFSET, for the root and for LeftLeg
    np.testing.assert_array_equal(m.translations[:, 0], VALUES[:, 0:3])
    np.testing.assert_array_equal(m.translations[:, 2], VALUES[:, 9:12])
    np.testing.assert_array_equal(m.translations[:, 1], np.tile([0, 10, 0], (3, 1)))
    # per-joint rotation order
    np.testing.assert_allclose(m.rotations[:, 0], euler_to_quat(VALUES[:, 3:6], "ZXY"), atol=1e-15)
    np.testing.assert_allclose(m.rotations[:, 1], euler_to_quat(VALUES[:, 6:9], "ZYX"), atol=1e-15)
    np.testing.assert_allclose(m.rotations[:, 2], euler_to_quat(VALUES[:, 12:15], "ZXY"), atol=1e-15)


def test_fk_known_positions():
    m = parse_bvh(SMALL)
    g = global_positions(m)
    # frame 0: no rotations; LeftLeg sits at root + its position channels (12, 0, 0), not + OFFSET
    np.testing.assert_allclose(g[0], [[1, 90, 2], [1, 100, 2], [13, 90, 2]], atol=1e-12)
    # frame 2: root Zrotation 90 turns local +X into world +Y and +Y into -X
    np.testing.assert_allclose(g[2, 1], [2 - 10, 92, 2], atol=1e-12)
    np.testing.assert_allclose(g[2, 2], [2 + 1, 92 + 11, 2], atol=1e-12)
    tr = global_transforms(m)
    np.testing.assert_allclose(tr[..., :3, 3], g, atol=1e-12)
    r = tr[..., :3, :3]
    np.testing.assert_allclose(r @ np.swapaxes(r, -1, -2), np.broadcast_to(np.eye(3), r.shape), atol=1e-12)
    np.testing.assert_allclose(zero_pose_positions(m), [[0, 90, 0], [0, 100, 0], [10, 90, 0]])


def test_chain_fk_matches_matrix_product():
    rng = np.random.default_rng(3)
    parents = np.array([-1, 0, 1, 1, 0, 4])
    q = rng.normal(size=(5, 6, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    t = rng.normal(size=(5, 6, 3))
    r, p = chain_fk(parents, q, t)
    local = np.zeros((5, 6, 4, 4))
    local[..., :3, :3] = quat_to_matrix(q)
    local[..., :3, 3] = t
    local[..., 3, 3] = 1
    world = local.copy()
    for j in range(1, 6):
        world[:, j] = world[:, parents[j]] @ local[:, j]
    np.testing.assert_allclose(r, world[..., :3, :3], atol=1e-12)
    np.testing.assert_allclose(p, world[..., :3, 3], atol=1e-12)


@pytest.mark.parametrize("order", ["ZXY", "ZYX", "XYZ", "YZX", "Z", "XY"])
def test_fast_euler_matches_transforms(order):
    a = np.random.default_rng(1).uniform(-720, 720, size=(40, 3, len(order)))
    np.testing.assert_allclose(euler_to_quat_fast(a, order), euler_to_quat(a, order), atol=1e-14)


def test_whitespace_variants_parse_the_same():
    base = parse_bvh(SMALL)
    variants = [
        SMALL.replace("\n", "\r\n"),
        SMALL.replace(" ", "\t").replace("Frames:\t3", "Frames:\t\t3"),
        SMALL.replace("\n", "\r"),  # classic Mac line ends
        SMALL.replace("Frame Time: 0.0333333", "Frame Time: .0333333"),
        SMALL.replace("ROOT Hips\n{", "ROOT Hips{").replace("  }\n  JOINT", "  }JOINT"),
        SMALL.replace("\n1 90 2", "\n\n  1 90 2   ").replace("-90\n", "-90\n\n\n"),
    ]
    for text in variants:
        m = parse_bvh(text)
        assert m.joint_names == base.joint_names
        np.testing.assert_array_equal(m.translations, base.translations)
        np.testing.assert_array_equal(m.rotations, base.rotations)
        assert m.frame_time == pytest.approx(base.frame_time)


def test_names_with_spaces_and_partial_channels():
    text = SMALL.replace("JOINT Spine", "JOINT Upper Spine").replace(
        "CHANNELS 3 Zrotation Yrotation Xrotation", "CHANNELS 1 Yposition")
    lines = text.split("\n")
    start = lines.index("Frame Time: 0.0333333") + 1
    for i in range(3):  # drop two of Spine's three columns: keep column 6 as Yposition
        row = lines[start + i].split()
        lines[start + i] = " ".join(row[:7] + row[9:])
    m = parse_bvh("\n".join(lines))
    assert m.joint_names[1] == "Upper Spine"
    np.testing.assert_array_equal(m.translations[:, 1, 1], VALUES[:, 6])  # Y replaced
    np.testing.assert_array_equal(m.translations[:, 1, [0, 2]], 0.0)  # X, Z from the OFFSET
    np.testing.assert_array_equal(m.rotations[:, 1], np.tile([1.0, 0, 0, 0], (3, 1)))


def test_read_bvh_names_file_and_hash(tmp_path):
    p = tmp_path / "walk.bvh"
    p.write_text(SMALL)
    m = read_bvh(p)
    assert m.name == "walk" and m.source == str(p)
    assert m.sha256 == hashlib.sha256(SMALL.encode()).hexdigest()
    with pytest.raises(MotionError, match="cannot read"):
        read_bvh(tmp_path / "absent.bvh")


# --- bad input -----------------------------------------------------------------------------

BAD = {
    "short line": (SMALL.replace("-30 0 10", "-30 0"), rf"line {SECOND_DATA_LINE}: 14 values, expected 15"),
    "long line": (SMALL.replace("-30 0 10", "-30 0 10 7"), rf"line {SECOND_DATA_LINE}: 16 values"),
    "missing frame": (SMALL.replace("2 92 2 90 0 0 0 90 0 11 -1 0 0 0 -90\n", ""), "Frames: 3"),
    "missing frame, long file": (SMALL.replace("Frames: 3", "Frames: 4") + "\n" * 200, "3 frames of data, expected Frames: 4"),
    "extra frame": (SMALL + "2 92 2 90 0 0 0 90 0 11 -1 0 0 0 -90\n", "4 frames of data, expected Frames: 3"),
    "not a number": (SMALL.replace("-30 0 10", "-30 abc 10"), rf"line {SECOND_DATA_LINE}: 'abc' is not a finite"),
    "nan": (SMALL.replace("-30 0 10", "-30 nan 10"), "'nan' is not a finite"),
    "overflow": (SMALL.replace("-30 0 10", "-30 1e999 10"), "'1e999' is not a finite"),
    "hex": (SMALL.replace("-30 0 10", "-30 0x1 10"), "'0x1' is not a finite"),
    "bad channel": (SMALL.replace("Yrotation Xrotation\n", "Yrotation Wrotation\n"), "line 9: .*'Wrotation' is not a channel"),
    "channel count": (SMALL.replace("CHANNELS 3 Zrotation", "CHANNELS 4 Zrotation"), "CHANNELS said 4"),
    "channel count 7": (SMALL.replace("CHANNELS 3 Zrotation", "CHANNELS 7 Zrotation"), "expected 0..6"),
    "repeated channel": (SMALL.replace("Zrotation Yrotation Xrotation", "Zrotation Zrotation Xrotation"), "repeated"),
    "no offset": (SMALL.replace("    OFFSET 0 10 0\n", ""), "'Spine' has no OFFSET"),
    "bad offset": (SMALL.replace("OFFSET 0 10 0", "OFFSET 0 ten 0"), "line 8: OFFSET: 'ten' is not a number"),
    "unclosed": (SMALL.replace("}\nMOTION", "MOTION"), "'Hips' is not closed"),
    "extra brace": (SMALL.replace("}\nMOTION", "}\n}\nMOTION"), "without an open joint"),
    "no motion": (SMALL.replace("MOTION", "MOTON"), "no MOTION section"),
    "no hierarchy": (SMALL.replace("HIERARCHY", "HIERARCH"), "must start with HIERARCHY"),
    "no root": ("HIERARCHY\nMOTION\nFrames: 0\nFrame Time: 0.1\n", "no ROOT"),
    "nested root": (SMALL.replace("JOINT Spine", "ROOT Spine"), "ROOT inside a joint"),
    "no frame time": (SMALL.replace("Frame Time: 0.0333333\n", ""), "'Frame Time: T'"),
    "zero frame time": (SMALL.replace("Frame Time: 0.0333333", "Frame Time: 0"), "must be positive"),
    "negative frames": (SMALL.replace("Frames: 3", "Frames: -3"), "outside 0.."),
    "float frames": (SMALL.replace("Frames: 3", "Frames: 3.5"), "'3.5' is not an integer"),
    "billion frames": (SMALL.replace("Frames: 3", "Frames: 1000000000"), f"outside 0..{MAX_BVH_FRAMES}"),
    "million frames, tiny file": (SMALL.replace("Frames: 3", "Frames: 1000000"), "needs at least 29999999 bytes"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_input_raises_motion_error_naming_file_and_line(case):
    text, pattern = BAD[case]
    with pytest.raises(MotionError, match=pattern) as info:
        parse_bvh(text, path="clip.bvh")
    assert info.value.path == "clip.bvh"
    assert str(info.value).startswith("clip.bvh: ")


def test_zero_frames_is_a_valid_empty_clip():
    m = parse_bvh(SMALL[: SMALL.index("Frames")] + "Frames: 0\nFrame Time: 0.1\n")
    assert m.n_frames == 0 and m.rotations.shape == (0, 3, 4)
    assert global_positions(m).shape == (0, 3, 3)


def _mutate(text: str, ops) -> str:
    for kind, pos, length, payload in ops:
        pos = pos % (len(text) + 1)
        if kind == "delete":
            text = text[:pos] + text[pos + length:]
        elif kind == "insert":
            text = text[:pos] + payload + text[pos:]
        elif kind == "replace":
            text = text[:pos] + payload + text[pos + length:]
        elif kind == "truncate":
            text = text[:pos]
        else:  # duplicate a slice
            text = text[:pos] + text[pos:pos + length] * 2 + text[pos + length:]
    return text


_PAYLOAD = st.one_of(
    st.sampled_from(["{", "}", "\n", "\r\n", "\t", " ", "-", ".", "e", "0", "9", "nan", "inf", "1e400",
                     "ROOT", "JOINT X", "End Site", "OFFSET", "CHANNELS", "CHANNELS 6", "CHANNELS 9",
                     "Xposition", "Zrotation", "MOTION", "Frames:", "Frames: 99999999", "Frame Time:",
                     "Frames: -1", "\x00", "\xe9", "\u2003", "999999999999999999999"]),
    st.text(max_size=6))
_OPS = st.lists(st.tuples(st.sampled_from(["delete", "insert", "replace", "truncate", "duplicate"]),
                          st.integers(0, len(SMALL)), st.integers(0, 40), _PAYLOAD), min_size=1, max_size=4)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_OPS)
def test_fuzz_reader_raises_only_motion_error(ops):
    text = _mutate(SMALL, ops)
    try:
        m = parse_bvh(text, path="fuzz.bvh")
    except MotionError as e:
        assert e.path == "fuzz.bvh" and e.reason
        return
    # whatever parses is a consistent clip
    k = m.n_joints
    assert m.rotations.shape == (m.n_frames, k, 4) and m.translations.shape == (m.n_frames, k, 3)
    assert np.isfinite(m.rotations).all() and np.isfinite(m.translations).all()
    np.testing.assert_allclose(np.linalg.norm(m.rotations, axis=-1), 1.0, atol=1e-9)
    assert np.isfinite(global_positions(m)).all()


def test_fuzz_reader_on_files(tmp_path):
    """read_bvh adds I/O: binary junk, an empty file and a directory are MotionErrors too."""
    for name, data in {"junk.bvh": bytes(range(256)) * 4, "empty.bvh": b"",
                       "latin.bvh": SMALL.replace("Spine", "Sp\xefne").encode("latin-1")}.items():
        (tmp_path / name).write_bytes(data)
        try:
            m = read_bvh(tmp_path / name)
            assert name == "latin.bvh" and m.joint_names[1] == "Sp\xefne"
        except MotionError as e:
            assert name != "latin.bvh", e
    with pytest.raises(MotionError):
        read_bvh(tmp_path)


# --- writing -------------------------------------------------------------------------------

def _assert_round_trip(m, precision: int):
    text = format_bvh(m, precision)
    back = parse_bvh(text)
    assert back.joint_names == m.joint_names
    np.testing.assert_array_equal(back.parents, m.parents)
    half = 0.5 * 10.0 ** -precision * (1 + 1e-9)
    scale = max(1.0, float(np.abs(m.translations).max(initial=1.0)))
    tol = half + 4e-16 * scale  # printed rounding + float formatting
    assert np.abs(back.offsets - m.offsets).max(initial=0) <= tol
    assert np.abs(back.translations - m.translations).max(initial=0) <= tol
    for j, site in m.end_sites.items():
        assert np.abs(back.end_sites[j] - site).max() <= tol
    # three Euler angles each off by <= half a printed unit (degrees) -> rotation within 3 * half
    assert _rotation_error_deg(back.rotations, m.rotations) <= 3 * half + 1e-9
    assert back.frame_time == pytest.approx(m.frame_time, rel=1e-9)
    # the printed text is a fixed point after one round trip (up to rounding ties)
    again = format_bvh(back, precision).split("\n")
    first = text.split("\n")
    assert len(again) == len(first)
    differing = sum(a != b for a, b in zip(again, first))
    assert differing <= max(1, len(first) // 100)
    return back


@pytest.mark.parametrize("precision", [6, 3])
def test_round_trip_small(tmp_path, precision):
    m = parse_bvh(SMALL)
    p = tmp_path / "out.bvh"
    write_bvh(m, p, precision=precision)
    back = read_bvh(p)
    _assert_round_trip(m, precision)
    np.testing.assert_allclose(global_positions(back), global_positions(m), atol=1e-2 * 10.0 ** -precision * 100)


def test_round_trip_writes_missing_channels():
    """A clip whose Spine translation leaves its OFFSET and has no channels for it gains them."""
    m = parse_bvh(SMALL)
    m.translations[:, 1, 0] += np.array([0.0, 0.25, 0.5])
    m.channels[1] = ("Zrotation",)  # cannot hold a general rotation either
    back = parse_bvh(format_bvh(m))
    assert back.channels[1] == ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")
    np.testing.assert_allclose(back.translations, m.translations, atol=1e-6)
    assert _rotation_error_deg(back.rotations, m.rotations) < 3e-6


@pytest.mark.parametrize("name", ["threejs_pirouette.bvh", "bandai2_raise-up-both-hands_normal_001.bvh",
                                  "mixamo_test_freebvh.bvh"])
def test_round_trip_real(name):
    m = read_bvh(realdata_file(name))
    back = _assert_round_trip(m, 6)
    # FK of the round trip: within the rotation error times the skeleton size
    extent = float(np.ptp(global_positions(m)[0], axis=0).max())
    np.testing.assert_allclose(global_positions(back), global_positions(m), atol=1e-6 * extent)


# --- real clips ----------------------------------------------------------------------------

@pytest.mark.parametrize("name", REAL_CLIPS)
def test_real_clip_counts(name):
    m = read_bvh(realdata_file(name))
    assert (m.n_joints, m.n_frames) == COUNTS[name]
    assert np.isfinite(m.rotations).all()


@pytest.mark.parametrize("name", REAL_CLIPS)
def test_fk_matches_bvhio(name):
    """bvhio (float32, slow) is right on every clip: compare a few frames of every joint."""
    bvhio = pytest.importorskip("bvhio", reason="bvhio is the FK oracle")
    path = realdata_file(name)
    m = read_bvh(path)
    g = global_positions(m)
    root = bvhio.readAsHierarchy(str(path))
    joints = {j.Name: j for j, _, _ in root.layout()}
    extent = float(np.ptp(g.reshape(-1, 3), axis=0).max())
    for f in sorted({0, 1, m.n_frames // 2, m.n_frames - 1}):
        root.loadPose(f)
        ref = np.array([list(joints[n].PositionWorld) for n in m.joint_names], dtype=np.float64)
        np.testing.assert_allclose(g[f], ref, atol=2e-6 * extent, err_msg=f"{name} frame {f}")


def test_pirouette_mixed_orders():
    m = read_bvh(realdata_file("threejs_pirouette.bvh"))
    orders = {"".join(c[0] for c in ch if c.endswith("rotation")) for ch in m.channels}
    assert orders == {"ZYX", "ZXY"}
    assert "".join(c[0] for c in m.channels[0] if c.endswith("rotation")) == "ZYX"


def test_bandai_positions_replace_offsets():
    """Non-root position channels equal the OFFSETs; adding them would double every bone."""
    m = read_bvh(realdata_file("bandai1_bow_normal_001.bvh"))
    assert all(len(c) == 6 for c in m.channels)
    hips = m.joint_names.index("Hips")
    legs = [m.joint_names.index(n) for n in ("UpperLeg_L", "LowerLeg_L", "Foot_L")]
    np.testing.assert_allclose(m.translations[:, legs], np.broadcast_to(m.offsets[legs], (m.n_frames, 3, 3)),
                               atol=1e-4)
    g = global_positions(m)
    bone = np.linalg.norm(g[:, legs[1]] - g[:, legs[0]], axis=-1)  # thigh length per frame
    np.testing.assert_allclose(bone, np.linalg.norm(m.offsets[legs[1]]), rtol=1e-4)
    # the hips carry the root motion from their own position channels (93.99 at frame 0)
    assert abs(g[0, hips, 1] - 93.9915) < 1e-3
