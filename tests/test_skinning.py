"""Skinning: FK, LBS, DQS on synthetic rigs (always) and against Blender 4.2 (../shared/oracle)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.linalg
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from datagen.assets.character import Character
from datagen.assets.motion import Pose
from datagen.geometry import skinning as sk
from datagen.geometry.transforms import (apply, axis_angle_to_quat, matrix_to_quat, quat_mul,
                                         quat_normalize, quat_to_matrix, trs_to_matrix)

from conftest import CHARACTERS, ORACLE

try:
    import torch
except ImportError:  # torch is an optional extra
    torch = None

needs_torch = pytest.mark.skipif(torch is None, reason="torch is not installed (optional extra)")


# ------------------------------------------------------------------------------------------
# synthetic rigs
# ------------------------------------------------------------------------------------------
def cylinder(radius=0.2, length=2.0, rings=41, sections=48):
    """Closed cylinder along +Y from 0 to ``length`` -> vertices (v, 3) float64, faces (f, 3) int64."""
    y = np.linspace(0.0, length, rings)
    a = np.linspace(0.0, 2 * np.pi, sections, endpoint=False)
    ring = np.stack([radius * np.cos(a), np.zeros_like(a), -radius * np.sin(a)], axis=1)  # (s, 3)
    side = (ring[None] + y[:, None, None] * np.array([0.0, 1.0, 0.0])).reshape(-1, 3)  # (r s, 3)
    verts = np.concatenate([side, [[0.0, 0.0, 0.0], [0.0, length, 0.0]]])
    i = np.arange(rings - 1)[:, None] * sections
    j = np.arange(sections)[None]
    a0, a1 = i + j, i + (j + 1) % sections
    b0, b1 = a0 + sections, a1 + sections
    faces = np.concatenate([np.stack([a0, a1, b1], -1).reshape(-1, 3), np.stack([a0, b1, b0], -1).reshape(-1, 3)])
    bottom, top = len(side), len(side) + 1
    jj = np.arange(sections)
    cap0 = np.stack([np.full(sections, bottom), (jj + 1) % sections, jj], 1)
    last = (rings - 1) * sections
    cap1 = np.stack([np.full(sections, top), last + jj, last + (jj + 1) % sections], 1)
    faces = np.concatenate([faces, cap0, cap1])
    mesh = trimesh.Trimesh(verts, faces, process=False)
    if mesh.volume < 0:
        faces = faces[:, ::-1]
    return verts, faces


def two_joint_cylinder():
    """Cylinder with joints at y=0 (root) and y=1 (distal), smooth weights over y in [0.5, 1.5]."""
    verts, faces = cylinder()
    u = np.clip((verts[:, 1] - 0.5) / 1.0, 0.0, 1.0)
    w1 = u * u * (3 - 2 * u)  # smoothstep
    joints = np.tile(np.array([0, 1]), (len(verts), 1))
    weights = np.stack([1 - w1, w1], axis=1)
    bind = np.stack([np.eye(4), trs_to_matrix([0, 1, 0], [1, 0, 0, 0], [1, 1, 1])])
    return verts, faces, joints, weights, bind


def volume(verts, faces):
    return float(trimesh.Trimesh(verts, faces, process=False).volume)


def random_rig(rng, v=300, k=6, n=4, scale=False):
    """Random vertices, influences and skin matrices (p=3); optional non-uniform joint scale."""
    verts = rng.normal(size=(v, 3))
    joints = rng.integers(0, k, size=(v, n))
    weights = rng.random((v, n)) + 0.05
    q = quat_normalize(rng.normal(size=(3, k, 4)))
    s = rng.uniform(0.5, 1.8, size=(3, k, 3)) if scale else np.ones((3, k, 3))
    mats = trs_to_matrix(rng.normal(size=(3, k, 3)), q, s)
    return verts, joints, weights, mats


def chain_character(k=5, seed=0, scaled=False) -> Character:
    """A small chain/branch skeleton character with rest == bind, for FK tests."""
    rng = np.random.default_rng(seed)
    parents = np.array([-1, 0, 1, 1, 3][:k], dtype=np.int32)
    t = rng.normal(size=(k, 3))
    r = quat_normalize(rng.normal(size=(k, 4)))
    s = rng.uniform(0.7, 1.3, size=(k, 3)) if scaled else np.ones((k, 3))
    base = np.broadcast_to(trs_to_matrix([0.1, 0.2, 0.3], quat_normalize([1, 0.2, 0, 0]), [0.5, 0.5, 0.5]), (k, 4, 4)).copy()
    g = sk.forward_kinematics(parents, t, r, s, base)[0]
    inner = parents >= 0
    base[inner] = g[parents[inner]]  # Character.base: each joint's scene parent at rest
    verts = rng.normal(size=(50, 3))
    return Character(name="chain", vertices=verts, faces=np.zeros((0, 3), np.int32), joint_names=[f"j{i}" for i in range(k)],
                     parents=parents, bind_global=g, inverse_bind=np.linalg.inv(g), skin_joints=rng.integers(0, k, (50, 2)).astype(np.int32),
                     skin_weights=np.full((50, 2), 0.5), rest_translation=t, rest_rotation=r, rest_scale=s, base=base,
                     joint_nodes=np.arange(10, 10 + k))


# ------------------------------------------------------------------------------------------
# textbook DQS, written independently (per vertex, scipy polar, transforms.matrix_to_quat)
# ------------------------------------------------------------------------------------------
def dqs_reference(verts, joints, weights, mats):
    """Kavan 2008 DQS with two-phase scale, one vertex at a time. mats : (k, 4, 4) -> (v, 3)."""
    k = len(mats)
    rot, pol, q0, qe = [], [], [], []
    for m in mats:
        r, p = scipy.linalg.polar(m[:3, :3])  # A = U H
        if np.linalg.det(r) < 0:  # mirror: R = -U, P = -H
            r, p = -r, -p
        rot.append(r), pol.append(p)
        with np.errstate(divide="ignore", invalid="ignore"):  # matrix_to_quat's unused branches
            q = matrix_to_quat(r)
        q0.append(q)
        qe.append(0.5 * quat_mul(np.concatenate([[0.0], m[:3, 3]]), q))
    out = np.empty_like(verts)
    for i, x in enumerate(verts):
        jj, slot = np.unique(joints[i], return_inverse=True)  # merge slots naming one joint
        w = np.bincount(slot, weights=weights[i], minlength=len(jj)) / weights[i].sum()
        order = np.lexsort((jj, -w))  # largest weight first, ties to the smaller joint
        piv = q0[jj[order[0]]]
        xs = sum(w[a] * pol[jj[a]] for a in range(len(jj))) @ x
        b0, be = np.zeros(4), np.zeros(4)
        for a in range(len(jj)):
            sign = 1.0 if np.dot(q0[jj[a]], piv) >= 0 else -1.0
            b0 += sign * w[a] * q0[jj[a]]
            be += sign * w[a] * qe[jj[a]]
        nb = np.linalg.norm(b0)
        c0, ce = b0 / nb, be / nb
        # t = 2 (ce c0*), projected onto the rotation; rotate xs by c0
        tq = 2.0 * quat_mul(ce, c0 * [1, -1, -1, -1])
        out[i] = quat_to_matrix(c0) @ xs + tq[1:]
    return out


# ------------------------------------------------------------------------------------------
# forward kinematics
# ------------------------------------------------------------------------------------------
def test_forward_kinematics_matches_per_joint_loop():
    rng = np.random.default_rng(1)
    parents = np.array([-1, 0, 1, 2, 1, 4, 0, 6, -1, 8])
    k = len(parents)
    t, q, s = rng.normal(size=(4, k, 3)), quat_normalize(rng.normal(size=(4, k, 4))), rng.uniform(0.5, 2, (k, 3))
    base = trs_to_matrix(rng.normal(size=(k, 3)), quat_normalize(rng.normal(size=(k, 4))), np.ones((k, 3)))
    g = sk.forward_kinematics(parents, t, q, s, base)
    assert g.shape == (4, k, 4, 4)
    for b in range(4):
        for j in range(k):
            local = trs_to_matrix(t[b, j], q[b, j], s[j])
            want = (base[j] if parents[j] < 0 else g[b, parents[j]]) @ local
            np.testing.assert_allclose(g[b, j], want, atol=1e-12)


def test_forward_kinematics_rejects_unordered_parents():
    with pytest.raises(ValueError, match=r"parents\[1\] = 2"):
        sk.forward_kinematics([-1, 2, 0], np.zeros((3, 3)), np.tile([1.0, 0, 0, 0], (3, 1)), np.ones((3, 3)),
                              np.broadcast_to(np.eye(4), (3, 4, 4)))


@pytest.mark.parametrize("scaled", [False, True])
@pytest.mark.parametrize("rest", ["bind", "scene"])
def test_identity_pose_gives_bind_global(rest, scaled):
    c = chain_character(scaled=scaled)
    ident = Pose(rotations=np.tile([1.0, 0, 0, 0], (2, c.n_joints, 1)), root_translation=np.zeros((2, 3)))
    g = sk.character_pose_globals(c, ident, rest=rest)
    np.testing.assert_allclose(g, np.broadcast_to(c.bind_global, g.shape), atol=1e-9)


def test_bind_and_scene_agree_when_rest_is_bind():
    c = chain_character(seed=3)
    rng = np.random.default_rng(3)
    pose = Pose(rotations=quat_normalize(rng.normal(size=(3, c.n_joints, 4))), root_translation=np.zeros((3, 3)))
    np.testing.assert_allclose(sk.character_pose_globals(c, pose, "bind"), sk.character_pose_globals(c, pose, "scene"),
                               atol=1e-9)


def test_root_translation_semantics():
    c = chain_character(seed=4)
    rt = np.array([[0.3, -0.2, 0.5]])
    pose = Pose(rotations=np.tile([1.0, 0, 0, 0], (1, c.n_joints, 1)), root_translation=rt)
    g_bind = sk.character_pose_globals(c, pose, "bind")  # world offset: every joint moves by rt
    np.testing.assert_allclose(g_bind[0, :, :3, 3] - c.bind_global[:, :3, 3], np.broadcast_to(rt, (c.n_joints, 3)), atol=1e-12)
    g_scene = sk.character_pose_globals(c, pose, "scene")  # local offset: moved by base's linear part
    shift = c.base[0, :3, :3] @ rt[0]
    np.testing.assert_allclose(g_scene[0, :, :3, 3] - c.bind_global[:, :3, 3], np.broadcast_to(shift, (c.n_joints, 3)), atol=1e-12)


def test_pose_shape_errors():
    c = chain_character()
    with pytest.raises(ValueError, match="pose.rotations"):
        sk.character_pose_globals(c, Pose(np.zeros((1, 3, 4)), np.zeros((1, 3))))
    with pytest.raises(ValueError, match="rest must be"):
        sk.character_pose_globals(c, Pose(np.tile([1.0, 0, 0, 0], (1, 5, 1)), np.zeros((1, 3))), rest="tpose")


# ------------------------------------------------------------------------------------------
# LBS / DQS on arrays
# ------------------------------------------------------------------------------------------
def test_lbs_matches_einsum_peer_and_skinner_reuse():
    rng = np.random.default_rng(0)
    verts, joints, weights, mats = random_rig(rng, scale=True)
    want = sk.lbs_einsum(verts, joints, weights / weights.sum(1, keepdims=True), mats)
    np.testing.assert_allclose(sk.lbs(verts, joints, weights, mats), want, atol=1e-12)
    op = sk.LinearBlendSkinner(verts, joints, weights, mats.shape[1])
    np.testing.assert_allclose(op(mats[1]), want[1], atol=1e-12)  # unbatched -> (v, 3)
    assert op(mats[1]).shape == (len(verts), 3)


def test_duplicate_joint_slots_are_summed():
    rng = np.random.default_rng(5)
    verts, joints, weights, mats = random_rig(rng, n=4)
    joints[:, 1] = joints[:, 0]
    merged_w = np.stack([weights[:, 0] + weights[:, 1], weights[:, 2], weights[:, 3]], 1)
    merged_j = joints[:, [0, 2, 3]]
    for f in (sk.lbs, sk.dqs):
        np.testing.assert_allclose(f(verts, joints, weights, mats), f(verts, merged_j, merged_w, mats), atol=1e-12)


def test_lbs_normals_are_cofactor_transformed():
    rng = np.random.default_rng(2)
    verts, joints, weights, mats = random_rig(rng, scale=True)
    normals = quat_normalize(np.concatenate([np.zeros((len(verts), 1)), rng.normal(size=(len(verts), 3))], 1))[:, 1:]
    _, n = sk.lbs(verts, joints, weights, mats, normals=normals)
    w = weights / weights.sum(1, keepdims=True)
    a = np.einsum("vn,pvnij->pvij", w, mats[:, joints][..., :3, :3])  # (p, v, 3, 3)
    want = np.einsum("pvji,vj->pvi", np.linalg.inv(a), normals)  # A^-T n
    want *= np.sign(np.linalg.det(a))[..., None]
    want /= np.linalg.norm(want, axis=-1, keepdims=True)
    np.testing.assert_allclose(n, want, atol=1e-9)


def test_zero_weight_row_is_an_error():
    rng = np.random.default_rng(0)
    verts, joints, weights, mats = random_rig(rng)
    weights[7] = 0.0
    for f in (sk.lbs, sk.dqs):
        with pytest.raises(ValueError, match=r"summing to zero \(first: \[7\]\)"):
            f(verts, joints, weights, mats)


def test_joint_index_out_of_range_is_an_error():
    rng = np.random.default_rng(0)
    verts, joints, weights, mats = random_rig(rng)
    joints[3, 2] = 99
    with pytest.raises(ValueError, match=r"vertex 3 .* expected values in \[0, 6\)"):
        sk.lbs(verts, joints, weights, mats)


def test_dqs_matches_textbook_reference_with_scale():
    rng = np.random.default_rng(7)
    verts, joints, weights, mats = random_rig(rng, v=120, scale=True)
    mats[:, 2, :3, 0] *= -1  # a mirrored joint
    got = sk.dqs(verts, joints, weights, mats)
    for b in range(len(mats)):
        np.testing.assert_allclose(got[b], dqs_reference(verts, joints, weights, mats[b]), atol=1e-10)


def test_dqs_normals_rigid_rotate_like_positions():
    rng = np.random.default_rng(8)
    verts, joints, weights, mats = random_rig(rng)
    normals = rng.normal(size=verts.shape)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    eps = 1e-6
    p0 = sk.dqs(verts, joints, weights, mats)
    p1, n = sk.dqs(verts + eps * normals, joints, weights, mats, normals=normals)
    # for one vertex the blended map is rigid, so a tiny step along n moves along n'
    single = sk.dqs(verts, joints[:, :1], weights[:, :1], mats)
    step = (sk.dqs(verts + eps * normals, joints[:, :1], weights[:, :1], mats) - single) / eps
    _, n1 = sk.dqs(verts, joints[:, :1], weights[:, :1], mats, normals=normals)
    np.testing.assert_allclose(step, n1, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1.0, atol=1e-12)
    assert p0.shape == p1.shape == n.shape


def test_twist_candy_wrapper():
    """Two-joint cylinder, distal joint twisted 150 degrees about the bone axis."""
    verts, faces, joints, weights, bind = two_joint_cylinder()
    twist = trs_to_matrix([0, 1, 0], axis_angle_to_quat([0, 1, 0], np.radians(150)), [1, 1, 1])
    mats = sk.skin_matrices(np.stack([bind[0], twist]), np.linalg.inv(bind))
    v0 = volume(verts, faces)
    v_lbs = volume(sk.lbs(verts, joints, weights, mats), faces) / v0
    v_dqs = volume(sk.dqs(verts, joints, weights, mats), faces) / v0
    print(f"twist 150: LBS keeps {100 * v_lbs:.2f} % of the volume, DQS {100 * v_dqs:.2f} %")
    assert v_lbs < 0.90
    assert v_dqs >= 0.995


# ------------------------------------------------------------------------------------------
# properties
# ------------------------------------------------------------------------------------------
seeds = st.integers(0, 2**32 - 1)
METHODS = pytest.mark.parametrize("method", ["lbs", "dqs"])


@METHODS
@settings(max_examples=25, deadline=None)
@given(seed=seeds)
def test_same_rigid_transform_moves_mesh_rigidly(method, seed):
    rng = np.random.default_rng(seed)
    verts, joints, weights, _ = random_rig(rng, v=60)
    rigid = trs_to_matrix(rng.normal(size=3), quat_normalize(rng.normal(size=4)), np.ones(3))
    got = getattr(sk, method)(verts, joints, weights, np.broadcast_to(rigid, (6, 4, 4)))
    np.testing.assert_allclose(got, apply(rigid, verts), atol=1e-10)


@settings(max_examples=25, deadline=None)
@given(seed=seeds, scaled=st.booleans())
def test_dqs_single_influence_equals_lbs(seed, scaled):
    rng = np.random.default_rng(seed)
    verts, joints, weights, mats = random_rig(rng, v=60, n=1, scale=scaled)
    np.testing.assert_allclose(sk.dqs(verts, joints, weights, mats), sk.lbs(verts, joints, weights, mats), atol=1e-10)


@METHODS
@settings(max_examples=25, deadline=None)
@given(seed=seeds)
def test_identity_pose_is_noop(method, seed):
    rng = np.random.default_rng(seed)
    verts, joints, weights, _ = random_rig(rng, v=60)
    got = getattr(sk, method)(verts, joints, weights, np.broadcast_to(np.eye(4), (2, 6, 4, 4)))
    np.testing.assert_allclose(got, np.broadcast_to(verts, got.shape), atol=1e-12)


@METHODS
@settings(max_examples=25, deadline=None)
@given(seed=seeds, scaled=st.booleans())
def test_permuting_influence_slots_changes_nothing(method, seed, scaled):
    rng = np.random.default_rng(seed)
    verts, joints, weights, mats = random_rig(rng, v=60, scale=scaled)
    weights[::3, 1] = weights[::3, 0]  # ties for the largest weight
    perm = np.argsort(rng.random(joints.shape), axis=1)  # a different permutation per vertex
    f = getattr(sk, method)
    np.testing.assert_allclose(f(verts, np.take_along_axis(joints, perm, 1), np.take_along_axis(weights, perm, 1), mats),
                               f(verts, joints, weights, mats), atol=1e-12)


# ------------------------------------------------------------------------------------------
# torch adapter
# ------------------------------------------------------------------------------------------
@needs_torch
@pytest.mark.parametrize("method", ["lbs", "dqs"])
@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_torch_matches_numpy(method, dtype):
    rng = np.random.default_rng(11)
    verts, joints, weights, mats = random_rig(rng, scale=True)
    normals = rng.normal(size=verts.shape)
    want, want_n = getattr(sk, method)(verts, joints, weights, mats, normals=normals)
    tdt = getattr(torch, dtype)
    got, got_n = getattr(sk, method)(torch.tensor(verts, dtype=tdt), torch.tensor(joints), torch.tensor(weights),
                                     torch.tensor(mats, dtype=tdt), normals=torch.tensor(normals, dtype=tdt))
    assert isinstance(got, torch.Tensor) and got.dtype == tdt
    tol = 1e-10 if dtype == "float64" else 2e-4
    np.testing.assert_allclose(got.numpy(), want, atol=tol * np.abs(want).max())
    np.testing.assert_allclose(got_n.numpy(), want_n, atol=tol * 10)


@needs_torch
def test_torch_gradients_flow_through_skin_matrices():
    rng = np.random.default_rng(12)
    verts, joints, weights, mats = random_rig(rng)
    m = torch.tensor(mats, requires_grad=True)
    op = sk.LinearBlendSkinner(torch.tensor(verts), joints, weights, mats.shape[1])
    (op(m) ** 2).sum().backward()
    assert m.grad is not None and torch.isfinite(m.grad).all() and m.grad.abs().sum() > 0
    m.grad = None
    (sk.dqs(torch.tensor(verts), joints, weights, m) ** 2).sum().backward()
    assert torch.isfinite(m.grad).all() and m.grad.abs().sum() > 0


# ------------------------------------------------------------------------------------------
# Blender 4.2 references (../shared/oracle) and real characters
# ------------------------------------------------------------------------------------------
def _load(path):
    loader = pytest.importorskip("datagen.assets.loader", reason="datagen.assets.loader is not available")
    return loader.load_character(path)


def _pose_case(character_path, pose_path):
    from datagen.assets.pose_io import read_pose_json

    c = _load(character_path)
    pose = read_pose_json(pose_path, c)
    mats = sk.skin_matrices(sk.character_pose_globals(c, pose, rest="scene"), c.inverse_bind)[0]
    return c, mats


def _oracle_cases():
    if not (ORACLE / "index.json").exists():
        return [pytest.param(None, marks=pytest.mark.skip(reason="../shared/oracle is absent (Blender references)"))]
    return [pytest.param(e, id=e["pose"][:-5]) for e in json.loads((ORACLE / "index.json").read_text())]


@pytest.mark.parametrize("entry", _oracle_cases())
def test_blender_oracle(entry):
    c, mats = _pose_case(CHARACTERS / entry["character"], ORACLE / entry["pose"])
    ref = np.load(ORACLE / entry["reference"])
    n, valid, diag = len(ref["lbs"]), ref["valid"], entry["bbox_diagonal"]
    for method in ("lbs", "dqs"):
        got = getattr(sk, method)(c.vertices[:n], c.skin_joints[:n], c.skin_weights[:n], mats)
        err = np.abs(got[valid] - ref[method][valid]).max() / diag
        print(f"{entry['pose']}: {method} max error {err:.2e} of the bbox diagonal")
        assert err <= 1e-5, f"{method} differs from Blender by {err:.2e} of the diagonal"


def _synthetic(name, pose):
    d = ORACLE / "synthetic"
    if not (d / f"{name}.glb").exists():
        pytest.skip(reason="../shared/oracle/synthetic is absent (Blender references)")
    c, mats = _pose_case(d / f"{name}.glb", d / f"{pose}.json")
    ref = np.load(d / f"{name}_{pose}_blender.npz")
    n, valid = len(ref["lbs"]), ref["valid"]
    diag = float(np.linalg.norm(np.ptp(ref["rest"], axis=0)))
    out = {m: getattr(sk, m)(c.vertices[:n], c.skin_joints[:n], c.skin_weights[:n], mats) for m in ("lbs", "dqs")}
    err = {m: np.abs(out[m][valid] - ref[m][valid]).max() / diag for m in out}
    return c, mats, ref, out, err


def test_blender_synthetic_nasty():
    _, _, _, _, err = _synthetic("nasty", "random_0")
    print(f"nasty.glb: LBS {err['lbs']:.2e}, DQS {err['dqs']:.2e} of the diagonal")
    assert err["lbs"] <= 1e-5 and err["dqs"] <= 1e-5


def test_blender_synthetic_twist_volume():
    c, _, ref, out, err = _synthetic("twist", "twist150")
    assert err["lbs"] <= 1e-5 and err["dqs"] <= 1e-5
    v0 = volume(c.vertices, c.faces)
    ratios = {m: volume(out[m], c.faces) / v0 for m in out}
    print(f"twist.glb: LBS {100 * ratios['lbs']:.2f} %, DQS {100 * ratios['dqs']:.2f} % of the rest volume")
    assert abs(ratios["lbs"] - 0.808) < 0.005 and abs(ratios["dqs"] - 0.9987) < 0.002


@pytest.mark.parametrize("name,pose", [("tri", "tri"), ("scaled", "random_0")])
def test_blender_dqs_differences_are_reported(name, pose):
    """Blender's DQS is not textbook on these rigs: we assert the textbook result and record
    how far Blender is from it (LBS must still match Blender)."""
    c, mats, ref, out, err = _synthetic(name, pose)
    n = len(ref["lbs"])
    want = dqs_reference(c.vertices[:n], c.skin_joints[:n], c.skin_weights[:n], mats)
    np.testing.assert_allclose(out["dqs"], want, atol=1e-9 * np.abs(want).max())
    print(f"{name}.glb: Blender DQS deviates from textbook DQS by {err['dqs']:.3e} of the diagonal "
          f"(LBS agrees to {err['lbs']:.1e})")
    assert err["lbs"] <= 1e-5
    assert err["dqs"] > 1e-4, "Blender's DQS was expected to differ here (see ../shared/oracle/README.md)"


def _real_characters():
    if not CHARACTERS.is_dir():
        return [pytest.param(None, marks=pytest.mark.skip(reason="../shared/realdata is absent"))]
    files = sorted(p for p in CHARACTERS.iterdir() if p.suffix.lower() in (".glb", ".gltf", ".fbx"))
    return [pytest.param(p, id=p.name) for p in files]


@pytest.mark.parametrize("path", _real_characters())
def test_bind_pose_gives_rest_mesh(path):
    c = _load(path)
    ident = Pose(rotations=np.tile([1.0, 0, 0, 0], (1, c.n_joints, 1)), root_translation=np.zeros((1, 3)))
    mats = sk.skin_matrices(sk.character_pose_globals(c, ident, rest="bind"), c.inverse_bind)[0]
    diag = float(np.linalg.norm(np.ptp(c.vertices, axis=0)))
    for method in ("lbs", "dqs"):
        got = getattr(sk, method)(c.vertices, c.skin_joints, c.skin_weights, mats)
        err = np.abs(got - c.vertices).max() / diag
        assert err <= 1e-6, f"{path.name}: {method} at bind pose moves vertices by {err:.2e} of the diagonal"


@pytest.mark.skipif(torch is None or not torch.cuda.is_available(), reason="needs torch with a CUDA device")
@pytest.mark.parametrize("method", ["lbs", "dqs"])
def test_torch_cuda_matches_numpy(method):
    rng = np.random.default_rng(13)
    verts, joints, weights, mats = random_rig(rng, scale=True)
    normals = rng.normal(size=verts.shape)
    want, want_n = getattr(sk, method)(verts, joints, weights, mats, normals=normals)
    dev = torch.device("cuda")
    got, got_n = getattr(sk, method)(torch.tensor(verts, device=dev), joints, weights, torch.tensor(mats, device=dev),
                                     normals=torch.tensor(normals, device=dev))
    assert got.device.type == "cuda"
    np.testing.assert_allclose(got.cpu().numpy(), want, atol=1e-10 * np.abs(want).max())
    np.testing.assert_allclose(got_n.cpu().numpy(), want_n, atol=1e-9)


def test_smoothed_weights_are_normalized_and_coarser():
    from datagen.assets.procedural import generate_character
    from datagen.geometry.skinning import smoothed_weights

    c = generate_character(2)
    j0, w0 = smoothed_weights(c.skin_joints, c.skin_weights, c.faces, c.n_joints, 0)
    dense = lambda j, w: np.stack([np.bincount(np.repeat(np.arange(len(j)), j.shape[1]) * c.n_joints  # noqa: E731
                                               + j.ravel(), w.ravel(), len(j) * c.n_joints)]).reshape(len(j), -1)
    ref = dense(c.skin_joints, c.skin_weights.astype(np.float64))
    ref /= ref.sum(1, keepdims=True)
    np.testing.assert_allclose(dense(j0, w0.astype(np.float64)), ref, atol=1e-6)  # 0 iterations: the weights
    j, w = smoothed_weights(c.skin_joints, c.skin_weights, c.faces, c.n_joints, 10)
    assert j.shape == c.skin_joints.shape and np.allclose(w.sum(1), 1, atol=1e-5) and (w >= 0).all()
    assert (dense(j, w.astype(np.float64)).max(1) < ref.max(1) - 1e-6).mean() > 0.05  # blurred somewhere
