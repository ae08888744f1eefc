"""The character cache (issue 24): the per-character work of the bind pose (closed parts, hidden
faces, the simplified wrap input, the closest-point hierarchy) and loaded characters kept in
``$DATAGEN_CACHE/characters``.

A synthetic character of overlapping closed parts (a faceted sphere holding a small one, hidden,
and a third on a second joint half inside it) exercises every entry; Xbot (real data) the loader
and a real ``datagen build``.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import trimesh

from datagen import cache, pair
from datagen.assets import fbx, gltf, loader
from datagen.assets.character import Character
from datagen.assets.procedural import write_character
from datagen.geometry import correspond, outer
from datagen.pair import CHARACTER_KIND, PairParams, Skinner, make_pair, make_source
from datagen.poses import identity_pose

from conftest import ROOT, realdata_file

SMALL = dict(n_points=2048, n_anchors=128, n_completion=64, wrap_simplify_faces=1000)
IDS = dict(pair_id="p", split="train", character="spheres", source_motion="rest", source_frame=-1,
           target_motion="rest", target_frame=0)


@pytest.fixture(autouse=True)
def cache_dir(tmp_path, monkeypatch) -> Path:
    root = tmp_path / "cache"
    monkeypatch.setenv("DATAGEN_CACHE", str(root))
    return root


def _faceted_sphere(radius: float, centre) -> trimesh.Trimesh:
    """An icosahedron's faces split in four twice (1280 faces, flat within each of the 20 x 4)."""
    base = trimesh.creation.icosphere(1, radius=radius)
    v, f = trimesh.remesh.subdivide(*trimesh.remesh.subdivide(base.vertices, base.faces))
    return trimesh.Trimesh(np.asarray(v) + centre, f, process=False)


def _spheres() -> Character:
    """A (r 1) holding B (r 0.3, hidden) on the root; C (r 0.5, half inside A) on joint 1."""
    parts = [(_faceted_sphere(1.0, (0, 0, 0)), 0), (_faceted_sphere(0.3, (0, 0, 0)), 0),
             (_faceted_sphere(0.5, (1.1, 0, 0)), 1)]
    m = trimesh.util.concatenate([p for p, _ in parts])
    joint = np.concatenate([np.full(len(p.vertices), j, np.int32) for p, j in parts])
    g = np.stack([np.eye(4), np.eye(4)])
    g[1, :3, 3] = (1.0, 0, 0)
    return Character(name="spheres", vertices=np.asarray(m.vertices, np.float64), faces=np.asarray(m.faces, np.int32),
                     joint_names=["root", "arm"], parents=np.array([-1, 0], np.int32), bind_global=g,
                     inverse_bind=np.linalg.inv(g), skin_joints=joint[:, None], skin_weights=np.ones((len(joint), 1)),
                     rest_translation=g[:, :3, 3].copy(), rest_rotation=np.tile([1.0, 0, 0, 0], (2, 1)),
                     rest_scale=np.ones((2, 3)), base=np.stack([np.eye(4), np.eye(4)]), joint_nodes=np.arange(2))


@pytest.fixture(scope="module")
def spheres() -> Character:
    return _spheres()


def _record(sk: Skinner, **changes):
    """One pair (rest source, C swung 40 degrees) of ``sk`` with SMALL params and ``changes``."""
    from datagen.geometry.transforms import axis_angle_to_quat

    params = PairParams(**{**SMALL, **changes})
    rng = np.random.default_rng(0)
    src = make_source(sk, identity_pose(sk.character.n_joints), params, rng)
    target = identity_pose(sk.character.n_joints)
    target.rotations[0, 1] = axis_angle_to_quat([0, 0, 1.0], np.radians(40))
    return make_pair(sk, src, target, params, np.random.default_rng(1), IDS)


def _assert_same(a, b) -> None:
    """Two dataclass instances (records, characters) field by field: arrays of one dtype, shape
    and value, everything else equal."""
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert isinstance(y, np.ndarray) and x.dtype == y.dtype and x.shape == y.shape, f.name
            assert np.array_equal(x, y), f.name
        else:
            assert x == y and type(x) is type(y), f.name


def _entries(root: Path) -> list[Path]:
    return sorted((root / CHARACTER_KIND).glob("*/*.arrays"))


@pytest.fixture
def counted(monkeypatch) -> dict[str, int]:
    """Calls of the per-character computations (and of the glTF / FBX readers) from now on;
    "tree": closest-point hierarchies built (not made from a structure)."""
    calls = {"parts": 0, "hidden": 0, "simplify": 0, "tree": 0, "gltf": 0, "fbx": 0}

    def count(name, fn):
        def wrapped(*a, **k):
            calls[name] += 1
            return fn(*a, **k)
        return wrapped

    parts_init, query_init = outer.ClosedParts.__init__, correspond.MeshQuery.__init__

    def tree_init(self, vertices, faces, structure=None):
        calls["tree"] += structure is None
        query_init(self, vertices, faces, structure)

    monkeypatch.setattr(outer.ClosedParts, "__init__", count("parts", parts_init))
    monkeypatch.setattr(correspond.MeshQuery, "__init__", tree_init)
    monkeypatch.setattr(outer, "bind_hidden_faces", count("hidden", outer.bind_hidden_faces))
    monkeypatch.setattr(pair, "simplified_input", count("simplify", pair.simplified_input))
    monkeypatch.setattr(gltf, "load_gltf", count("gltf", gltf.load_gltf))
    monkeypatch.setattr(fbx, "load_fbx", count("fbx", fbx.load_fbx))
    return calls


# ---------------------------------------------------------------------------- warm == cold == none
def test_warm_records_are_the_cold_and_uncached_ones_bit_for_bit(spheres, cache_dir, counted):
    plain = Skinner(spheres, "lbs")
    assert plain.hidden_faces().any() and plain.wrap_input(SMALL["wrap_simplify_faces"], PairParams().offset)
    rec_plain = _record(plain)
    assert not _entries(cache_dir)
    rec_cold = _record(Skinner(spheres, "lbs", cache=True))
    assert len(_entries(cache_dir)) == 4  # closed parts, hidden faces, wrap input, closest-point tree
    before = dict(counted)
    warm = Skinner(spheres, "lbs", cache=True)
    rec_warm = _record(warm)
    assert counted == before, "a warm Skinner recomputed per-character work"
    _assert_same(rec_plain, rec_cold)
    _assert_same(rec_plain, rec_warm)
    # and the cached objects themselves
    assert np.array_equal(warm.hidden_faces(), plain.hidden_faces())
    for name in ("rep", "closed", "part", "open", "closed_faces", "_dup"):
        a, b = getattr(warm.outer_parts(), name), getattr(plain.outer_parts(), name)
        assert a.dtype == b.dtype and np.array_equal(a, b), name
    posed = spheres.vertices * 1.1 + np.sin(spheres.vertices)  # any pose: a refit of the bind-pose tree
    warm_query, plain_query = warm.mesh_query(posed), plain.mesh_query(posed)
    queries = np.random.default_rng(2).normal(size=(3000, 3))
    for a, b in zip(warm_query.closest(queries), plain_query.closest(queries)):
        assert a.dtype == b.dtype and np.array_equal(a, b)
    for name, a in plain_query.structure().items():
        assert np.array_equal(warm_query.structure()[name], a), name
    # a DQS Skinner shares the entries (none depends on the skinning method)
    _record(Skinner(spheres, "dqs", cache=True), skinning="dqs")
    assert counted == before


@pytest.mark.parametrize("name", ["procedural", "Xbot.glb", "Y_Bot.fbx"])
def test_a_cached_load_is_the_loaded_character(name, tmp_path, cache_dir, counted):
    if name == "procedural":
        path = tmp_path / "proc.glb"
        write_character(path, 3)
    else:
        path = realdata_file(name)
    plain = loader.load_character(path)
    cold = loader.load_character(path, cache=True)
    assert len(_entries(cache_dir)) == 1
    reads = counted["gltf"] + counted["fbx"]
    warm = loader.load_character(path, cache=True)
    assert counted["gltf"] + counted["fbx"] == reads
    _assert_same(plain, cold)
    _assert_same(plain, warm)
    # the same bytes under another name: the entry, with the new file's name and path
    other = tmp_path / f"renamed{path.suffix}"
    other.write_bytes(path.read_bytes())
    moved = loader.load_character(other, cache=True)
    assert counted["gltf"] + counted["fbx"] == reads
    assert (moved.name, moved.source) == ("renamed", str(other))
    _assert_same(dataclasses.replace(plain, name="renamed", source=str(other)), moved)


def test_a_gltf_naming_other_files_is_always_read(tmp_path, cache_dir, counted):
    """A .glb whose buffer is a file beside it: its bytes alone do not say what it loads to."""
    glb = tmp_path / "proc.glb"
    write_character(glb, 3)
    data = glb.read_bytes()
    n = int.from_bytes(data[12:16], "little")
    doc = json.loads(data[20:20 + n])
    binary = data[20 + n + 8:]
    (tmp_path / "proc.bin").write_bytes(binary)
    doc["buffers"] = [{"uri": "proc.bin", "byteLength": len(binary)}]
    js = json.dumps(doc).encode()
    js += b" " * (-len(js) % 4)
    ext = tmp_path / "external.glb"
    ext.write_bytes(data[:8] + (20 + len(js)).to_bytes(4, "little") + len(js).to_bytes(4, "little")
                    + data[16:20] + js)
    _assert_same(dataclasses.replace(loader.load_character(glb), name="external", source=str(ext),
                                     sha256=cache.file_digest(ext)), loader.load_character(ext))
    for _ in range(2):
        loader.load_character(ext, cache=True)
    assert counted["gltf"] == 4
    assert not _entries(cache_dir)


# ------------------------------------------------------------------------------ never trusted
@pytest.mark.parametrize("damage", ["truncated", "flipped byte", "foreign arrays"])
def test_a_damaged_entry_is_rebuilt_never_trusted(damage, spheres, tmp_path, cache_dir, counted):
    path = tmp_path / "proc.glb"
    write_character(path, 3)
    loader.load_character(path, cache=True)
    rec = _record(Skinner(spheres, "lbs", cache=True))
    entries = _entries(cache_dir)
    assert len(entries) == 5
    for e in entries:
        if damage == "truncated":
            e.write_bytes(e.read_bytes()[:len(e.read_bytes()) // 2])
        elif damage == "flipped byte":
            blob = bytearray(e.read_bytes())
            blob[len(blob) // 2] ^= 0xFF
            e.write_bytes(bytes(blob))
        else:  # verifies, but holds other arrays than its reader expects
            assert cache.store(CHARACTER_KIND, e.stem, {"junk": np.zeros(3)})
    before = dict(counted)
    _assert_same(rec, _record(Skinner(spheres, "lbs", cache=True)))
    _assert_same(loader.load_character(path), loader.load_character(path, cache=True))
    assert {k: counted[k] - before[k] for k in counted} == {"parts": 1, "hidden": 1, "simplify": 1, "tree": 1, "gltf": 2,
                                                             "fbx": 0}
    # rebuilt in place: every entry verifies again and is read from now on
    assert _entries(cache_dir) == entries
    assert all(cache.load(CHARACTER_KIND, e.stem) is not None for e in entries)
    before = dict(counted)
    _record(Skinner(spheres, "lbs", cache=True))
    loader.load_character(path, cache=True)
    assert counted == before


# ----------------------------------------------------------------------------- keys miss
def test_a_changed_input_parameter_or_code_misses(spheres, cache_dir, counted, monkeypatch):
    def work():  # (closed parts, hidden faces, simplified inputs, closest-point trees) computed so far
        return counted["parts"], counted["hidden"], counted["simplify"], counted["tree"]

    _record(Skinner(spheres, "lbs", cache=True))
    assert work() == (1, 1, 1, 1)
    # the wrap's offset: a new simplified input, the parts, hidden faces and tree are still those
    _assert_same(_record(Skinner(spheres, "lbs"), offset=0.004),
                 _record(Skinner(spheres, "lbs", cache=True), offset=0.004))
    assert work() == (2, 2, 3, 2)
    # other skin weights: a new simplified input only
    joints, weights = spheres.skin_joints, spheres.skin_weights
    reweighted = dataclasses.replace(spheres, skin_joints=np.c_[joints, np.zeros_like(joints)],
                                     skin_weights=np.c_[weights * 0.5, weights * 0.5])
    _assert_same(_record(Skinner(reweighted, "lbs")), _record(Skinner(reweighted, "lbs", cache=True)))
    assert work() == (3, 3, 5, 3)
    # moved vertices: everything anew
    moved = dataclasses.replace(spheres, vertices=spheres.vertices * 1.01)
    _assert_same(_record(Skinner(moved, "lbs")), _record(Skinner(moved, "lbs", cache=True)))
    assert work() == (5, 5, 7, 5)
    # the code that computes the entries
    monkeypatch.setattr(pair, "fingerprint", lambda *modules: "edited")
    _record(Skinner(spheres, "lbs", cache=True))
    assert work() == (6, 6, 8, 6)
    assert len(_entries(cache_dir)) == 14


@pytest.mark.parametrize("change", [dict(wrap_simplify_faces=0), dict(wrap_simplify_faces=100_000),
                                    dict(target_surface="all"), dict(wrap=False)])
def test_parameters_that_choose_an_entry_give_the_uncached_records(change, spheres, counted):
    """``wrap_simplify_faces`` and ``target_surface`` decide whether an entry is used, not what it
    holds: with a warm cache the records are those computed without one."""
    _record(Skinner(spheres, "lbs", cache=True))
    _assert_same(_record(Skinner(spheres, "lbs"), **change), _record(Skinner(spheres, "lbs", cache=True), **change))


def test_a_loaded_character_misses_on_strict_bytes_or_reader_code(tmp_path, counted, monkeypatch):
    path = tmp_path / "proc.glb"
    write_character(path, 3)
    loader.load_character(path, cache=True)
    loader.load_character(path, cache=True, strict=True)
    assert counted["gltf"] == 2
    write_character(path, 4)  # other bytes at the same path
    _assert_same(loader.load_character(path), loader.load_character(path, cache=True))
    assert counted["gltf"] == 4
    import datagen.fingerprint

    monkeypatch.setattr(datagen.fingerprint, "fingerprint", lambda *modules: "edited")
    loader.load_character(path, cache=True)
    assert counted["gltf"] == 5


# --------------------------------------------------------------------------- two processes
FILL = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    import numpy as np
    from datagen import cache
    from datagen.assets.loader import load_character
    from datagen.pair import CHARACTER_KIND, Skinner

    glb, go, out = sys.argv[1:4]
    while not Path(go).exists():
        time.sleep(0.001)
    for _ in range(20):  # both fill the same entries at once, then read them back
        sk = Skinner(load_character(glb, cache=True), "lbs", cache=True)
        kept, faces = sk.wrap_input(1000, 0.001)
        arrays = {"hidden": sk.hidden_faces(), "kept": kept, "faces": faces, **sk.outer_parts().arrays(),
                  **sk.mesh_query(sk.character.vertices).structure()}
        for e in sorted(Path(cache.cache_root(), CHARACTER_KIND).glob("*/*.arrays")):
            cache.store(CHARACTER_KIND, e.stem, cache.load(CHARACTER_KIND, e.stem))  # rewrite while the other reads
    np.savez(out, **arrays)
""")


def test_two_processes_filling_one_entry_at_once_are_safe(spheres, tmp_path, cache_dir):
    from datagen.assets.gltf_write import encode_skinned_glb
    from datagen.assets.procedural import vertex_normals

    c = spheres
    glb = tmp_path / "spheres.glb"
    glb.write_bytes(encode_skinned_glb(
        vertices=c.vertices, normals=vertex_normals(c.vertices, c.faces), faces=c.faces, joint_names=c.joint_names,
        parents=c.parents, translations=c.rest_translation, rotations=c.rest_rotation, scales=c.rest_scale,
        inverse_bind=c.inverse_bind, skin_joints=np.c_[c.skin_joints, np.zeros((len(c.vertices), 3), np.int32)],
        skin_weights=np.c_[c.skin_weights, np.zeros((len(c.vertices), 3))]))
    go = tmp_path / "go"
    procs = [subprocess.Popen([sys.executable, "-c", FILL, str(glb), str(go), str(tmp_path / f"out{i}.npz")], cwd=ROOT,
                              stderr=subprocess.PIPE, text=True) for i in range(2)]
    go.touch()
    errors = [p.communicate(timeout=300)[1] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], errors
    sk = Skinner(loader.load_character(glb), "lbs")
    kept, faces = sk.wrap_input(1000, 0.001)
    want = {"hidden": sk.hidden_faces(), "kept": kept, "faces": faces, **sk.outer_parts().arrays(),
            **sk.mesh_query(sk.character.vertices).structure()}
    for i in range(2):
        with np.load(tmp_path / f"out{i}.npz") as got:
            assert set(got.files) == set(want)
            for name, a in want.items():
                assert got[name].dtype == a.dtype and np.array_equal(got[name], a), name
    entries = _entries(cache_dir)
    assert len(entries) == 5 and all(cache.load(CHARACTER_KIND, e.stem) is not None for e in entries)
    assert not [p for p in (cache_dir / CHARACTER_KIND).rglob("*") if p.is_file() and p.suffix != ".arrays"]


# ------------------------------------------------------------------------------ a real build
XBOT_MANIFEST = """
[dataset]
name = "character-cache"
seed = 0
[characters]
globs = [{xbot!r}]
[motions]
globs = [{clip!r}]
[pairs]
targets_per_source = 2
source_frames = {{ mode = "stride", count = 1, stride = 30, start = 10 }}
[geometry]
n_points = 2048
n_anchors = 128
n_completion = 64
wrap_simplify_faces = 40000
[shards]
pairs_per_shard = 8
"""


def test_a_warm_build_writes_the_cold_builds_bytes_and_rewrites_no_entry(tmp_path, cache_dir):
    from datagen.cli import main as cli

    xbot, clip = realdata_file("Xbot.glb"), realdata_file("mixamo_test_freebvh.bvh")
    m = tmp_path / "m.toml"
    m.write_text(XBOT_MANIFEST.format(xbot=str(xbot), clip=str(clip)))
    assert cli(["build", str(m), "--out", str(tmp_path / "cold"), "--quiet"]) == 0
    entries = _entries(cache_dir)
    assert len(entries) == 5  # the loaded character, closed parts, hidden faces, wrap input (49k >= 40k faces), tree
    stamps = {e: e.stat().st_mtime_ns for e in entries}
    assert cli(["build", str(m), "--out", str(tmp_path / "warm"), "--quiet"]) == 0
    assert {e: e.stat().st_mtime_ns for e in _entries(cache_dir)} == stamps

    def shards(out):
        return {p.relative_to(out).as_posix(): p.read_bytes() for p in sorted(out.rglob("shard-*.parquet"))}

    cold, warm = shards(tmp_path / "cold"), shards(tmp_path / "warm")
    assert len(cold) == 1 and cold == warm
