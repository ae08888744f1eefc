"""The clip library at scale (issue 24): the machine's clip cache (``assets.clip_cache``), the
retarget map cache (``retarget.retarget_map``), and the planner's cheap frame counts
(``bvh.bvh_frame_count``, ``clips.list_clips``). Whatever comes from a cache is bit-identical to
decoding and mapping afresh; a corrupt entry is rebuilt, never trusted."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings

from datagen import cache
from datagen.assets import bvh, clip_cache, clips, retarget
from datagen.assets.bvh import bvh_frame_count, read_bvh, write_bvh
from datagen.assets.clip_cache import load_bvh, load_samples
from datagen.assets.clips import list_clips, read_clip_file, sample_clip
from datagen.assets.loader import load_character
from datagen.assets.procedural import generate_motions, write_character
from datagen.errors import MotionError
from datagen.inputs import ShardInputs
from datagen.pair import PairParams, Skinner, make_pair, make_source
from datagen.plan import PairSpec, PoseRef, SourceSpec

from conftest import MOTIONS, ROOT, realdata_file
from test_bvh import _OPS, BAD, SMALL, _mutate
from test_clips import animated

# BAD cases whose error is in the data lines, which bvh_frame_count does not read
DATA_ERRORS = {"short line", "long line", "missing frame, long file", "extra frame",
               "not a number", "nan", "overflow", "hex"}
MOTIONS_CFG = {"joint_map": {}, "root_translation": "keep", "fps": 0.0}
PAIRS_CFG = {"finger_prob": 0.0, "twist_deg": 0.0}


@pytest.fixture(autouse=True)
def fresh_cache(tmp_path, monkeypatch):
    """Every test on its own empty machine cache, with nothing memoized in the process."""
    monkeypatch.setenv(cache.CACHE_ENV, str(tmp_path / "cache"))
    retarget._MAPS.clear()
    cache._DIGESTS.clear()
    yield tmp_path / "cache"
    retarget._MAPS.clear()
    cache._DIGESTS.clear()


@pytest.fixture(scope="module")
def procedural(tmp_path_factory):
    """A procedural character file and its five clips as BVH files."""
    folder = tmp_path_factory.mktemp("procedural")
    path = folder / "proc.glb"
    ch = write_character(path, 3)
    motions = {}
    for m in generate_motions(ch):
        motions[m.name] = folder / f"{m.name}.bvh"
        write_bvh(m, motions[m.name])
    return path, motions


def assert_same_motion(a, b):
    for f in ("name", "joint_names", "frame_time", "channels", "source", "sha256"):
        assert getattr(a, f) == getattr(b, f), f
    for f in ("parents", "offsets", "rotations", "translations"):
        x, y = getattr(a, f), getattr(b, f)
        assert x.dtype == y.dtype and x.shape == y.shape and np.array_equal(x, y), f
    assert a.end_sites.keys() == b.end_sites.keys()
    assert all(np.array_equal(a.end_sites[j], b.end_sites[j]) for j in a.end_sites)


def assert_same_samples(a, b):
    assert a.fps == b.fps and a.clip.ident == b.clip.ident
    assert np.array_equal(a.times, b.times) and a.world.dtype == b.world.dtype and np.array_equal(a.world, b.world)
    assert a.file.joint_names == b.file.joint_names and a.file.sha256 == b.file.sha256
    for f in ("node_ids", "parents", "rest"):
        assert np.array_equal(getattr(a.file, f), getattr(b.file, f)), f
    assert [(c.ident, c.start, c.end, c.keys, c.key_rate, c.ignored) for c in a.file.clips] == \
           [(c.ident, c.start, c.end, c.keys, c.key_rate, c.ignored) for c in b.file.clips]


def assert_same_pose(a, b):
    assert np.array_equal(a.rotations, b.rotations) and np.array_equal(a.root_translation, b.root_translation)
    assert (a.local is None) == (b.local is None)
    assert a.local is None or np.array_equal(a.local, b.local)


def entries(folder: Path, kind: str) -> list[Path]:
    return sorted((folder / kind).rglob("*.arrays"))


def counting(mp: pytest.MonkeyPatch, module, name: str) -> list:
    """Replace ``module.name`` (through ``mp``) by a wrapper that records its calls; the list of
    calls."""
    calls, fn = [], getattr(module, name)

    def wrapper(*args, **kwargs):
        calls.append(args)
        return fn(*args, **kwargs)

    mp.setattr(module, name, wrapper)
    return calls


# --- the clip cache -----------------------------------------------------------------------------
def test_bvh_from_the_cache_is_bit_identical(procedural, monkeypatch):
    _, motions = procedural
    for path in motions.values():
        cold = load_bvh(path)
        with monkeypatch.context() as mp:
            parsed = counting(mp, clip_cache, "read_bvh")
            warm = load_bvh(path)
        assert not parsed, "a warm load parsed the file"
        ref = read_bvh(path)
        assert_same_motion(cold, ref)
        assert_same_motion(warm, ref)


def test_real_bvh_from_the_cache_is_bit_identical(realdata):
    for path in sorted(MOTIONS.glob("*.bvh")):
        load_bvh(path)
        assert_same_motion(load_bvh(path), read_bvh(path))


@pytest.mark.parametrize("decode_all", [True, False])
def test_gltf_samples_from_the_cache_are_bit_identical(tmp_path, monkeypatch, decode_all):
    """Every clip at its own rate and at 500 fps (16 blocks), frames across blocks; a miss decodes
    the whole clip, or (past ``CLIP_DECODE_ALL``) only the blocks asked for."""
    if not decode_all:
        monkeypatch.setattr(clips, "CLIP_DECODE_ALL", 0)
    path = tmp_path / "anim.glb"
    animated().glb(path)
    rng = np.random.default_rng(0)
    for c in read_clip_file(path).clips:
        for fps in (None, 500.0):
            n = c.n_frames(fps)
            for frames in ([0], sorted(rng.choice(n, size=min(n, 6), replace=False).tolist()), [n - 1, 0, n - 1]):
                ref = sample_clip(path, c.ident, frames=frames, fps=fps)
                assert_same_samples(load_samples(path, c.ident, frames, fps), ref)  # cold, or some blocks
                assert_same_samples(load_samples(path, c.ident, frames, fps), ref)  # warm


def test_fbx_take_from_the_cache_is_bit_identical(monkeypatch):
    path = realdata_file("Samba_Dancing.fbx")
    frames = [0, 63, 64, 300, 546]
    ref = sample_clip(path, "mixamo.com", frames=frames)
    assert_same_samples(load_samples(path, "mixamo.com", frames), ref)
    decoded = counting(monkeypatch, clip_cache, "sample_blocks")
    assert_same_samples(load_samples(path, "mixamo.com", frames), ref)
    assert list_clips(path) == [("mixamo.com", 547)]
    assert not decoded, "a warm load ran the FBX decoder"


def test_sample_errors_are_the_decoders(tmp_path):
    path = tmp_path / "anim.glb"
    animated().glb(path)
    for args, kind in (((path, "nope", [0]), MotionError), ((path, "walk", [10 ** 6]), MotionError),
                       ((path, "walk", [0.5]), ValueError), ((tmp_path / "missing.glb", None, [0]), OSError)):
        with pytest.raises(kind) as ours:
            load_samples(*args)
        with pytest.raises(kind) as theirs:
            sample_clip(args[0], args[1], frames=args[2])
        assert str(ours.value) == str(theirs.value)


# --- poses and records ---------------------------------------------------------------------------
def _sources(character: str, poses: list[tuple[str, int]]) -> list[SourceSpec]:
    src = PoseRef(*poses[0])
    pairs = [PairSpec(f"{character}|{src}|{PoseRef(*t)}|lbs|{i}", "train", character, src, PoseRef(*t), i)
             for i, t in enumerate(poses[1:])]
    return [SourceSpec("train", character, src, pairs)]


def _uncached_pose(c, motion_path: str, frame: int):
    """A pose as the code did it before the caches: parse, map, transfer."""
    m = read_bvh(motion_path)
    return retarget.apply_map(retarget.build_map(m, c), m, np.array([frame]), MOTIONS_CFG["root_translation"])


def test_shard_poses_and_records_are_bit_identical_with_the_caches(procedural):
    """Poses through ``ShardInputs`` (cold caches, then warm ones in a new shard) are the ones
    parse + map + transfer give, and so are the records made from them."""
    char_path, motions = procedural
    names = sorted(motions)
    sources = _sources("proc", [(names[0], 5), (names[1], 7), (names[2], 20)])
    paths = {n: str(p) for n, p in motions.items()}
    c = load_character(char_path)
    refs_of = [sources[0].source, *(p.target for p in sources[0].pairs)]
    refs = [_uncached_pose(c, paths[r.motion], r.frame) for r in refs_of]
    for _ in ("cold", "warm"):
        retarget._MAPS.clear()  # a new shard process
        inputs = ShardInputs(sources, {"proc": str(char_path)}, paths, PAIRS_CFG, MOTIONS_CFG)
        rng = np.random.default_rng(0)
        poses = [inputs.pose("proc", r, rng) for r in refs_of]
        for got, ref in zip(poses, refs):
            assert_same_pose(got, ref)
    params = PairParams(n_points=2048, n_anchors=256, n_completion=64)
    sk = Skinner(c, params.skinning)
    records = []
    for pose_set in (poses, refs):
        src = make_source(sk, pose_set[0], params, np.random.default_rng(1))
        ids = sources[0].pairs[0].record_ids()
        records.append(make_pair(sk, src, pose_set[1], params, np.random.default_rng(2), ids))
    for name in type(records[0]).__slots__:
        a, b = getattr(records[0], name), getattr(records[1], name)
        assert (np.array_equal(a, b) if isinstance(a, np.ndarray) else a == b), name


def test_real_clip_poses_are_bit_identical_with_the_caches(realdata):
    """Xbot posed by BVH clips, a Mixamo FBX take (retargeted) and its own glTF clip."""
    xbot = str(realdata / "characters" / "Xbot.glb")
    motions = {"cmu": str(realdata / "motions" / "cmu_01_01.bvh"),
               "bandai": str(realdata / "motions" / "bandai1_kick_normal_001.bvh"),
               "samba": f"{realdata / 'characters' / 'Samba_Dancing.fbx'}#mixamo.com",
               "walk": f"{xbot}#walk"}
    sources = _sources("xbot", [("cmu", 100), ("bandai", 30), ("samba", 200), ("walk", 10)])
    refs = None
    for _ in ("cold", "warm"):
        retarget._MAPS.clear()  # a new shard process
        inputs = ShardInputs(sources, {"xbot": xbot}, motions, PAIRS_CFG, MOTIONS_CFG)
        if refs is None:  # the decoders themselves (the shard samples frame 0 too), maps built afresh
            c = inputs.character("xbot")
            sm = clips.clip_motion(sample_clip(realdata / "characters" / "Samba_Dancing.fbx", "mixamo.com",
                                               frames=[0, 200]))
            refs = [_uncached_pose(c, motions["cmu"], 100), _uncached_pose(c, motions["bandai"], 30),
                    retarget.apply_map(retarget.build_map(sm, c), sm, np.array([1]), "keep"),
                    clips.clip_pose(c, sample_clip(xbot, "walk", frames=[0, 10]).take([1]), root="keep")]
        rng = np.random.default_rng(0)
        got = [inputs.pose("xbot", r, rng) for r in [sources[0].source, *(p.target for p in sources[0].pairs)]]
        for g, r in zip(got, refs):
            assert_same_pose(g, r)


def test_retarget_maps_from_the_caches_are_bit_identical(realdata):
    """Maps built, memoized and read back from disk transfer alike, for BVH skeletons (Bandai's
    zero pose is degenerate: its map is keyed by frame 0 too) and a Mixamo take."""
    chars = [load_character(realdata / "characters" / n) for n in ("Xbot.glb", "Y_Bot.fbx", "CesiumMan.glb")]
    ms = [read_bvh(realdata / "motions" / n) for n in ("cmu_walk_delfem2.bvh", "bandai2_wave-both-hands_normal_001.bvh",
                                                      "bandai1_bow_normal_001.bvh", "mocapbank_test.bvh")]
    ms.append(clips.clip_motion(sample_clip(realdata / "characters" / "Samba_Dancing.fbx", "mixamo.com",
                                            frames=[0, 50, 51])))
    for c in chars:
        for m in ms:
            idx = np.arange(min(m.n_frames, 3))
            ref = retarget.apply_map(retarget.build_map(m, c), m, idx, "keep")
            assert_same_pose(retarget.retarget(m, c, frames=idx, root="keep"), ref)  # built and stored
            assert_same_pose(retarget.retarget(m, c, frames=idx, root="keep"), ref)  # memoized
            retarget._MAPS.clear()
            assert_same_pose(retarget.retarget(m, c, frames=idx, root="keep"), ref)  # from disk
            if m.name.startswith("bandai"):
                assert retarget.retarget_map(m, c).frames_read.tolist() == [0]


# --- entries that cannot be trusted ---------------------------------------------------------------
def _damage(path: Path, how: str) -> None:
    data = bytearray(path.read_bytes())
    if how == "truncate":
        path.write_bytes(data[: len(data) // 2])
    else:  # one bit of the payload
        data[len(data) // 2] ^= 0x10
        path.write_bytes(bytes(data))


@pytest.mark.parametrize("how", ["truncate", "flip"])
def test_corrupt_entries_are_rebuilt_never_trusted(procedural, tmp_path, fresh_cache, how):
    char_path, motions = procedural
    path = motions[sorted(motions)[0]]
    glb = tmp_path / "anim.glb"
    animated().glb(glb)
    c = load_character(char_path)
    m = read_bvh(path)
    pose = retarget.retarget(m, c, frames=[3], root="keep")
    load_bvh(path)
    ref = sample_clip(glb, "walk", frames=[0, 30], fps=500.0)
    load_samples(glb, "walk", [0, 30], 500.0)
    damaged = entries(fresh_cache, "clips") + entries(fresh_cache, "retarget")
    assert len(damaged) >= 4
    for p in damaged:
        _damage(p, how)
    retarget._MAPS.clear()
    assert_same_motion(load_bvh(path), m)
    assert_same_samples(load_samples(glb, "walk", [0, 30], 500.0), ref)
    assert_same_pose(retarget.retarget(m, c, frames=[3], root="keep"), pose)
    for p in damaged:  # rebuilt: each entry verifies again
        kind, key = p.parent.parent.name, p.name.split(".")[0]
        assert cache.load(kind, key) is not None, p


_FILLER = """
import os, sys, time
import numpy as np
from datagen import cache
from datagen.assets.clip_cache import load_bvh
from datagen.assets.bvh import read_bvh
path, go = sys.argv[1], sys.argv[2]
while not os.path.exists(go):
    time.sleep(0.001)
arrays = {"x": np.arange(200_000, dtype=np.float64)}
for _ in range(30):
    assert cache.store("race", "ab" * 32, arrays)
    got = cache.load("race", "ab" * 32)
    assert got is not None and np.array_equal(got["x"], arrays["x"])
m, ref = load_bvh(path), read_bvh(path)
assert np.array_equal(m.rotations, ref.rotations) and np.array_equal(m.translations, ref.translations)
print("ok")
"""


def test_two_processes_filling_one_entry_both_succeed(procedural, tmp_path, fresh_cache):
    _, motions = procedural
    path = motions[sorted(motions)[-1]]
    go = tmp_path / "go"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    procs = [subprocess.Popen([sys.executable, "-c", _FILLER, str(path), str(go)], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(2)]
    go.touch()
    outs = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [err for _, err in outs]
    assert all(out.strip() == "ok" for out, _ in outs)
    for kind in ("race", "clips"):
        files = entries(fresh_cache, kind)
        assert files and all(cache.load(kind, p.name.split(".")[0]) is not None for p in files)
    assert not [p for p in fresh_cache.rglob("*") if ".tmp-" in p.name], "a temporary file was left"


def test_a_changed_decoder_or_mapper_misses(procedural, monkeypatch, fresh_cache):
    char_path, motions = procedural
    path = motions[sorted(motions)[0]]
    load_bvh(path)
    parsed = counting(monkeypatch, clip_cache, "read_bvh")
    monkeypatch.setattr(clip_cache, "bvh_decoder", lambda: "another decoder")
    assert_same_motion(load_bvh(path), read_bvh(path))
    assert len(parsed) == 1 and len(entries(fresh_cache, "clips")) == 2

    c, m = load_character(char_path), read_bvh(path)
    retarget.retarget(m, c, frames=[0])
    retarget._MAPS.clear()
    built = counting(monkeypatch, retarget, "build_map")
    retarget.retarget(m, c, frames=[0])
    assert not built
    monkeypatch.setattr(retarget, "map_code", lambda: "another mapper")
    retarget._MAPS.clear()
    retarget.retarget(m, c, frames=[0])
    assert len(built) == 1


def test_file_digest_is_memoized_by_the_files_identity(tmp_path, fresh_cache):
    path = tmp_path / "big.bin"
    path.write_bytes(os.urandom(cache.DIGEST_MEMO_MIN_BYTES))
    real = cache.file_digest(path)
    key = cache.make_key("digest", *cache.file_identity(path))
    assert cache.load("digests", key) is not None
    cache.store("digests", key, {"sha256": np.zeros(32, np.uint8)})  # the memo, not the bytes, answers now
    cache._DIGESTS.clear()
    assert cache.file_digest(path) == "00" * 32
    os.utime(path, ns=(1, 1))  # a new identity: hashed again
    assert cache.file_digest(path) == real


# --- plan-time frame counts -------------------------------------------------------------------------
def _variants(tmp_path: Path) -> list[Path]:
    """SMALL in several encodings and line ends, and with a hierarchy longer than one read."""
    long = SMALL.replace("JOINT Spine", "JOINT " + "S" * 40_000 + "pine")
    texts = {"small": SMALL, "crlf": SMALL.replace("\n", "\r\n"), "cr": SMALL.replace("\n", "\r"),
             "tabs": SMALL.replace(" ", "\t"), "utf8": SMALL.replace("Spine", "Sp\u00efne\u00c5"),
             "long": long, "empty": SMALL.replace("Frames: 3", "Frames: 0").split("1 90 2")[0]}
    out = []
    for name, text in texts.items():
        for enc in ("utf-8", "latin-1"):
            p = tmp_path / f"{name}-{enc}.bvh"
            p.write_bytes(text.encode(enc))
            out.append(p)
    return out


@pytest.mark.parametrize("block", [1, 7, bvh._HEAD_BLOCK])
def test_bvh_frame_count_agrees_with_the_parse(tmp_path, procedural, monkeypatch, block):
    """Whatever the first read's size (1 byte: every prefix boundary)."""
    monkeypatch.setattr(bvh, "_HEAD_BLOCK", block)
    for path in _variants(tmp_path) + list(procedural[1].values()):
        assert bvh_frame_count(path) == read_bvh(path).n_frames, path.name


def test_bvh_frame_count_agrees_on_real_clips(realdata, monkeypatch):
    for block in (5, bvh._HEAD_BLOCK):
        monkeypatch.setattr(bvh, "_HEAD_BLOCK", block)
        for path in sorted(MOTIONS.glob("*.bvh")):
            assert bvh_frame_count(path) == read_bvh(path).n_frames, path.name


@pytest.mark.parametrize("case", sorted(BAD))
def test_bvh_frame_count_refuses_bad_headers(tmp_path, case):
    """A bad header is the parser's error, naming the file; a bad data line is not read."""
    path = tmp_path / "clip.bvh"
    path.write_text(BAD[case][0])
    with pytest.raises(MotionError) as parsed:
        read_bvh(path)
    if case in DATA_ERRORS:
        head = BAD[case][0].split("Frames:")[1].split()[0]
        assert bvh_frame_count(path) == int(head)
        return
    with pytest.raises(MotionError) as counted:
        bvh_frame_count(path)
    assert str(counted.value) == str(parsed.value) and counted.value.path == str(path)


def test_bvh_frame_count_reads_a_bounded_head(tmp_path, monkeypatch):
    monkeypatch.setattr(bvh, "MAX_BVH_HEADER_BYTES", 300)
    path = tmp_path / "long.bvh"
    path.write_text(SMALL.replace("JOINT Spine", "JOINT S" + "p" * 400 + "ine"))
    with pytest.raises(MotionError, match="no complete MOTION header .* first 300 bytes") as e:
        bvh_frame_count(path)
    assert e.value.path == str(path)
    for bad in (tmp_path / "missing.bvh", tmp_path):
        with pytest.raises(MotionError, match="cannot read"):
            bvh_frame_count(bad)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_OPS)
def test_fuzz_bvh_frame_count_agrees_or_refuses(ops):
    text = _mutate(SMALL, ops)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "fuzz.bvh"
        path.write_bytes(text.encode("utf-8", "surrogatepass"))
        try:
            n = read_bvh(path).n_frames
        except MotionError:
            n = None
        try:
            counted = bvh_frame_count(path)
        except MotionError as e:
            assert n is None and e.path == str(path), e
            return
        assert counted == n or n is None


def test_list_clips_answers_from_the_cache(tmp_path, monkeypatch):
    path = tmp_path / "anim.glb"
    animated().glb(path)
    for fps in (None, 24.0):
        want = [(c.ident, c.n_frames(fps)) for c in read_clip_file(path).clips if c.keys]
        with monkeypatch.context() as mp:
            decoded = counting(mp, clips, "read_clip_file")
            assert list_clips(path, fps) == want
        assert len(decoded) == (fps is None)  # decoded (and stored) the first time only
    bad = tmp_path / "bad.glb"
    bad.write_bytes(b"not a glb at all")
    with pytest.raises(Exception) as ours:
        list_clips(bad)
    with pytest.raises(Exception) as theirs:
        read_clip_file(bad)
    assert type(ours.value) is type(theirs.value) and str(ours.value) == str(theirs.value)


def test_list_clips_of_a_mixamo_download_skips_its_empty_take():
    path = realdata_file("Samba_Dancing.fbx")
    assert list_clips(path, 24.0) == [("mixamo.com", read_clip_file(path).clips[1].n_frames(24.0))]

