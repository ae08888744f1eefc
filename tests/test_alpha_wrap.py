"""cgal_wrap.alpha_wrap: validity (manifold3d), enclosure, distance bound, agreement with
pymeshlab's generate_alpha_wrap, and every bad-input error."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

import cgal_wrap
from cgal_wrap import alpha_wrap
from datagen.wrap import capsule_figure as capsule_soup

ALPHA, OFFSET = 0.02, 0.001


def non_manifold() -> tuple[np.ndarray, np.ndarray]:
    """Two cubes sharing one edge (a non-manifold edge) plus a dangling fin triangle."""
    a = trimesh.creation.box()
    b = trimesh.creation.box()
    b.apply_translation([1.0, 1.0, 0.0])
    v = np.concatenate([a.vertices, b.vertices, [[0.5, 0.5, 0.5], [0.5, 1.5, 0.5], [0.5, 0.5, 1.5]]])
    f = np.concatenate([a.faces, b.faces + 8, [[16, 17, 18]]])
    return v, f


CASES = {
    "sphere": lambda: (trimesh.creation.icosphere(3).vertices, trimesh.creation.icosphere(3).faces),
    "cube": lambda: (trimesh.creation.box().vertices, trimesh.creation.box().faces),
    "capsule_soup": capsule_soup,
    "non_manifold": non_manifold,
}


def diag(v: np.ndarray) -> float:
    return float(np.linalg.norm(v.max(0) - v.min(0)))


def assert_valid_manifold(v: np.ndarray, f: np.ndarray) -> "manifold3d.Manifold":
    import manifold3d

    m = manifold3d.Manifold(manifold3d.Mesh(vert_properties=v.astype(np.float32),
                                            tri_verts=f.astype(np.uint32)))
    assert m.status() == manifold3d.Error.NoError, m.status()
    assert m.num_tri() == len(f)
    t = trimesh.Trimesh(v, f, process=False)
    assert t.is_watertight and t.is_winding_consistent
    assert t.volume > 0, "wrap must be outward-oriented (positive volume)"
    return m


@pytest.fixture(scope="module", params=sorted(CASES))
def case(request):
    v, f = CASES[request.param]()
    wv, wf = alpha_wrap(v, f, ALPHA, OFFSET)
    return request.param, np.asarray(v, float), np.asarray(f), wv, wf


def test_output_types(case):
    _, _, _, wv, wf = case
    assert wv.dtype == np.float64 and wv.shape[1] == 3
    assert wf.dtype == np.int32 and wf.shape[1] == 3
    assert wf.min() >= 0 and wf.max() < len(wv)


def test_watertight_2manifold(case):
    _, _, _, wv, wf = case
    assert_valid_manifold(wv, wf)


def test_encloses_input(case):
    import igl

    _, v, f, wv, wf = case
    d = diag(v)
    # libigl: negative inside (winding number sign), exact unsigned distance
    s, _, _ = igl.signed_distance(v, wv, wf.astype(np.int64))[:3]
    inside_or_near = (s < 0) | (np.abs(s) <= OFFSET * d * 1.01)
    assert inside_or_near.all(), f"{(~inside_or_near).sum()} input vertices outside the wrap"


def test_wrap_close_to_input(case):
    import igl

    _, v, f, wv, wf = case
    d = diag(v)
    pts, _ = trimesh.sample.sample_surface(trimesh.Trimesh(wv, wf, process=False), 5000, seed=0)
    pts = np.concatenate([pts, wv])
    sq, _, _ = igl.point_mesh_squared_distance(pts, v, np.asarray(f, np.int64))
    assert np.sqrt(sq).max() <= (ALPHA + OFFSET) * d


def test_agrees_with_pymeshlab(case):
    import igl
    import pymeshlab

    name, v, f, wv, wf = case
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(v, np.asarray(f, np.int32)))
    ms.generate_alpha_wrap(alpha=pymeshlab.PercentageValue(100 * ALPHA),
                           offset=pymeshlab.PercentageValue(100 * OFFSET))
    ref = ms.current_mesh()
    rv, rf = ref.vertex_matrix(), ref.face_matrix().astype(np.int64)
    d = diag(v)

    def one_sided(a_v, a_f, b_v, b_f):
        pts, _ = trimesh.sample.sample_surface(trimesh.Trimesh(a_v, a_f, process=False), 4000, seed=1)
        pts = np.concatenate([pts, a_v])
        return np.sqrt(igl.point_mesh_squared_distance(pts, b_v, b_f)[0]).max()

    hausdorff = max(one_sided(wv, wf, rv, rf), one_sided(rv, rf, wv, wf.astype(np.int64)))
    assert hausdorff < ALPHA * d, f"{name}: Hausdorff {hausdorff / d:.4f} of the diagonal"
    ours = trimesh.Trimesh(wv, wf, process=False).volume
    theirs = abs(trimesh.Trimesh(rv, rf, process=False).volume)
    assert abs(ours - theirs) <= 0.01 * theirs, f"{name}: volume {ours} vs pymeshlab {theirs}"


def sliver_soup() -> tuple[np.ndarray, np.ndarray]:
    """Nearly flat and needle triangles, a degenerate one, crossing faces: the cases where
    floating-point pruning could go wrong."""
    rng = np.random.default_rng(3)
    v = rng.uniform(-1, 1, (60, 3))
    v[20:40, 2] = 1e-9 * rng.standard_normal(20)          # almost coplanar patch
    v[40:60] = v[:20] + 1e-7 * rng.standard_normal((20, 3))  # needles next to the first vertices
    f = np.concatenate([rng.integers(0, 60, (120, 3)), [[0, 40, 41], [1, 1, 2], [20, 21, 22]]])
    f = f[(f[:, 0] != f[:, 1]) | (f[:, 1] != f[:, 2])]
    return v, f


@pytest.mark.parametrize("name, scale", [("capsule_soup", 1.0), ("non_manifold", 1.0), ("slivers", 1.0),
                                         ("capsule_soup", 1e-6), ("capsule_soup", 1e6), ("xbot", 1.0)])
def test_bvh_oracle_answers_as_cgal(name, scale):
    """Every query of a wrap put to both oracles: the same intersection answers, closest points
    at the same distance up to rounding, at any scale."""
    if name == "slivers":
        v, f = sliver_soup()
    elif name == "xbot":
        from conftest import realdata_file
        from datagen.assets.loader import load_character

        c = load_character(realdata_file("Xbot.glb"))
        v, f = c.vertices, c.faces
    else:
        v, f = CASES[name]()
    v = np.asarray(v, float) * scale
    a = cgal_wrap.oracle_agreement(v, f, ALPHA, OFFSET)
    assert a["cells"] > 100 and a["balls"] > 100 and a["closest"] > 10, a
    assert a["cells_differ"] == 0 and a["balls_differ"] == 0 and not a["bbox_differ"], a
    assert a["closest_gap"] <= 1e-12 * diag(np.asarray(v, float)), a


def test_imported_hierarchy_gives_the_same_wrap():
    """A hierarchy built in another pose (the pipeline's, refitted per pose) gives the wrap the
    oracle's own does; a degenerate face far away is skipped by both (and by the bounding box)."""
    from datagen.geometry.correspond import MeshQuery

    v, f = capsule_soup()
    n = len(v)
    v2 = np.concatenate([v, [[10.0, 10.0, 10.0], [11.0, 11.0, 11.0]]])
    f2 = np.concatenate([f, [[n, n, n + 1]]])  # collinear: degenerate
    h = MeshQuery(v2 * 1.1 + 0.2, f2).structure()
    ref = alpha_wrap(v, f, ALPHA * diag(v), OFFSET * diag(v), relative=False)
    for kwargs in ({}, {"hierarchy": h}):
        out = alpha_wrap(v2, f2, ALPHA * diag(v), OFFSET * diag(v), relative=False, **kwargs)
        np.testing.assert_array_equal(out[0], ref[0])
        np.testing.assert_array_equal(out[1], ref[1])
    with pytest.raises(ValueError, match="hierarchy"):
        alpha_wrap(v2, f2, hierarchy={"order": np.zeros(len(f2), np.int32), "nodes": h["nodes"]})
    with pytest.raises(ValueError, match="hierarchy"):
        alpha_wrap(v, f, hierarchy=h)  # a hierarchy of other faces


def test_both_oracles_wrap_validly():
    v, f = capsule_soup()
    for oracle in ("bvh", "aabb"):
        wv, wf = alpha_wrap(v, f, ALPHA, OFFSET, oracle=oracle)
        assert_valid_manifold(wv, wf)
    with pytest.raises(ValueError, match="oracle must be"):
        alpha_wrap(v, f, oracle="kd")


def test_relative_equals_absolute():
    v, f = capsule_soup()
    d = diag(v)
    a = alpha_wrap(v, f, ALPHA, OFFSET, relative=True)
    b = alpha_wrap(v, f, ALPHA * d, OFFSET * d, relative=False)
    np.testing.assert_allclose(a[0], b[0], atol=1e-9 * d)
    np.testing.assert_array_equal(a[1], b[1])


def test_dtypes_accepted_and_deterministic():
    v, f = capsule_soup()
    ref = alpha_wrap(v, f)
    for vd in (np.float64, np.float32):
        for fd in (np.int32, np.int64, np.uint32, np.uint64, np.int16, np.uint16):
            out = alpha_wrap(v.astype(vd), f.astype(fd))
            assert len(out[1]) > 0
            if vd == np.float64:
                np.testing.assert_array_equal(out[0], ref[0])
                np.testing.assert_array_equal(out[1], ref[1])


def test_thread_pool_gives_same_result():
    from concurrent.futures import ThreadPoolExecutor

    v, f = capsule_soup()
    ref = alpha_wrap(v, f)
    with ThreadPoolExecutor(2) as pool:
        outs = list(pool.map(lambda _: alpha_wrap(v, f), range(4)))
    for out in outs:
        np.testing.assert_array_equal(out[0], ref[0])


def test_cgal_version_recorded():
    major = int(cgal_wrap.CGAL_VERSION.split(".")[0])
    assert major >= 6, cgal_wrap.CGAL_VERSION


TRI = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])


@pytest.mark.parametrize("vertices, faces, kwargs, match", [
    (np.zeros((3, 2)), [[0, 1, 2]], {}, r"vertices must have shape \(n, 3\)"),
    (np.zeros(9), [[0, 1, 2]], {}, r"vertices must have shape \(n, 3\)"),
    (TRI, [[0, 1]], {}, r"faces must have shape \(m, 3\)"),
    (TRI, [[0.0, 1.0, 2.0]], {}, "faces must be an integer array"),
    (np.array([["a", "b", "c"]] * 3), [[0, 1, 2]], {}, "vertices must be a float array"),
    (np.where(np.eye(3) == 1, np.nan, 0.0), [[0, 1, 2]], {}, r"vertices\[0, 0\] is not finite"),
    (np.where(np.eye(3) == 1, np.inf, 0.0), [[0, 1, 2]], {}, "is not finite"),
    (TRI, [[0, 1, 3]], {}, r"faces\[0, 2\] = 3 is out of range \[0, 3\)"),
    (TRI, [[0, -1, 2]], {}, r"faces\[0, 1\] = -1 is out of range"),
    (np.zeros((0, 3)), np.zeros((0, 3), int), {}, "empty input"),
    (TRI, np.zeros((0, 3), int), {}, "empty input"),
    (TRI, [[0, 1, 2]], {"alpha": 0.0}, "alpha must be a finite value > 0"),
    (TRI, [[0, 1, 2]], {"alpha": -1.0}, "alpha must be a finite value > 0"),
    (TRI, [[0, 1, 2]], {"offset": 0.0}, "offset must be a finite value > 0"),
    (TRI, [[0, 1, 2]], {"offset": float("nan")}, "offset must be a finite value > 0"),
    (np.ones((3, 3)), [[0, 1, 2]], {}, "bounding box is degenerate"),
    (np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]]), [[0, 1, 2]], {}, "all 1 faces are degenerate"),
])
def test_bad_input_raises_value_error(vertices, faces, kwargs, match):
    with pytest.raises(ValueError, match=match):
        alpha_wrap(vertices, faces, **kwargs)


def test_uint64_index_out_of_range():
    with pytest.raises(ValueError, match="out of range"):
        alpha_wrap(TRI, np.array([[0, 1, 2**63]], dtype=np.uint64))


def test_cli_wrap(tmp_path, capsys):
    from datagen.cli import main

    v, f = capsule_soup()
    src = tmp_path / "soup.ply"
    trimesh.Trimesh(v, f, process=False).export(src)
    out = tmp_path / "wrap.ply"
    assert main(["wrap", str(src), "-o", str(out)]) == 0
    msg = capsys.readouterr().out
    assert "faces in" in msg and "faces out" in msg and " s " in msg
    w = trimesh.load(out, process=False)
    assert w.is_watertight
    assert main(["wrap", str(tmp_path / "missing.ply"), "-o", str(out)]) != 0
