"""The peer pipelines of bench/pair.py, and the dense (subdivided) characters of its dense case.

The peer is the pipeline a user assembles from the usual libraries on the same inputs, making the
same arrays (a ``PairRecord`` per pair, the shard schema): pymeshlab's ``generate_alpha_wrap``
(same alpha and offset, fractions of the bounding-box diagonal), ``trimesh.sample.sample_surface``,
``trimesh.proximity.closest_point`` for the correspondences (the naive peer) or libigl's
``point_mesh_squared_distance`` (its AABB tree: the competent peer), barycentric coordinates by
``trimesh.triangles.points_to_barycentric``, ``fpsample``'s bucket FPS, the targets on the outer
surface by rejection with libigl's ``fast_winding_number`` (its default accuracy) on the faces not
hidden at the bind pose, the anchor transfer by numpy SVD (Kabsch), an in-place numpy
continuation (distances to the seeds by scipy's cKDTree, then argmax / minimum over every point),
and ``pyarrow.parquet.write_table`` with its defaults. Skinning, bones, cylinders and the
canonical frame are the project's numpy functions (what a user would write the same way).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from datagen.assets.motion import Pose
from datagen.geometry import correspond, cylinders, normalize, outer
from datagen.geometry.transforms import apply, kabsch
from datagen.pair import PairParams, Skinner, StageTimer
from datagen.record import PairRecord

KDLINE_HEIGHT = 7  # fpsample's bucket tree height (2**7 leaves), as QuickFPS suggests for ~32k points


def peer_hidden_faces(c) -> np.ndarray:
    """(f,) bool faces hidden at the bind pose, by libigl's fast winding number at the contact probe
    (the decision the peer makes once per character, as ours)."""
    import igl

    v, f = np.asarray(c.vertices, np.float64), np.asarray(c.faces, np.int64)
    tri = v[f]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(n, axis=1)
    ok = length > 0
    n[ok] /= length[ok, None]
    probes = tri.mean(axis=1) + outer.contact_eps(v) * n
    return ok & (np.asarray(igl.fast_winding_number(v, f, probes)) > 0.5)


def _wrap(v, f, params: PairParams):
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(np.asarray(v, np.float64), np.asarray(f, np.int32)))
    ms.generate_alpha_wrap(alpha=pymeshlab.PercentageValue(100 * params.alpha),
                           offset=pymeshlab.PercentageValue(100 * params.offset))
    m = ms.current_mesh()
    return np.asarray(m.vertex_matrix(), np.float64), np.asarray(m.face_matrix(), np.int64)


def _sample(v, f, n: int, seed: int):
    import trimesh

    mesh = trimesh.Trimesh(v, f, process=False)
    pts, face = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return np.asarray(pts), np.asarray(mesh.face_normals)[face]


def _outer_sample(v, f, keep_faces, n: int, seed: int):
    """n samples on the outer surface: trimesh samples of the bind-outer faces, kept where libigl's
    fast winding number 1e-3 of the diagonal outside is <= 0.5, in rounds."""
    import igl

    eps = outer.probe_eps(v)
    pts, nrm, kept, rnd = [], [], 0, 0
    while kept < n:
        p, q = _sample(v, f[keep_faces], int((n - kept) * 1.15) + 16, seed + rnd)
        ok = np.asarray(igl.fast_winding_number(np.asarray(v, np.float64), np.asarray(f, np.int64), p + eps * q)) <= 0.5
        pts.append(p[ok])
        nrm.append(q[ok])
        kept += int(ok.sum())
        rnd += 1
    return np.concatenate(pts)[:n], np.concatenate(nrm)[:n]


def _continuation(points, seeds, m: int):
    from scipy.spatial import cKDTree

    d = np.asarray(cKDTree(seeds).query(points)[0], np.float64)
    idx, dist = np.empty(m, np.int64), np.empty(m)
    for i in range(m):
        j = int(np.argmax(d))
        idx[i], dist[i] = j, d[j]
        np.minimum(d, np.linalg.norm(points - points[j], axis=1), out=d)
        d[j] = -1.0
    return idx, dist


def _rotations(tri_s, tri_t):
    def frame(tri):
        c = tri - tri.mean(axis=1, keepdims=True)
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        length = np.linalg.norm(n, axis=1, keepdims=True)
        n = n / np.where(length == 0, 1.0, length) * np.sqrt(length)
        return np.concatenate([c, n[:, None]], axis=1)

    return kabsch(frame(tri_s), frame(tri_t))


def _closest_trimesh(v, faces, pts):
    import trimesh

    clean = trimesh.Trimesh(v, faces, process=False)
    cp, _, tri = trimesh.proximity.closest_point(clean, pts)
    return tri, trimesh.triangles.points_to_barycentric(clean.triangles[tri], cp)


def _closest_igl(v, faces, pts):
    import igl
    import trimesh

    _, tri, cp = igl.point_mesh_squared_distance(np.asarray(pts, np.float64), np.asarray(v, np.float64), faces)
    tri = np.asarray(tri, np.int64)
    return tri, trimesh.triangles.points_to_barycentric(np.asarray(v, np.float64)[faces[tri]], np.asarray(cp))


CLOSEST = {"trimesh": _closest_trimesh, "igl": _closest_igl}


def peer_pairs(c, poses, params: PairParams, hidden: np.ndarray, seed: int, ids_of,
               closest: str = "trimesh") -> tuple[dict, list]:
    """The peer pipeline for one source (poses[0]) and its targets (poses[1:]): CPU seconds per
    stage and the PairRecords. ``ids_of(i)`` gives the identity fields of target i. ``closest``:
    the correspondences' closest points by trimesh (``trimesh.proximity.closest_point``, the naive
    peer) or libigl (``igl.point_mesh_squared_distance``, its AABB tree: the competent peer)."""
    import fpsample

    t = StageTimer(clock=time.process_time)
    sk = Skinner(c, params.skinning)
    faces = np.asarray(c.faces, np.int64)
    rng = np.random.default_rng(seed)

    def pose(i):
        return Pose(poses.rotations[i:i + 1].copy(), poses.root_translation[i:i + 1].copy())

    with t("skin"):
        g = sk.globals(pose(0))[0]
        v = sk.vertices(g[None])[0]
    with t("wrap"):
        wv, wf = _wrap(v, faces, params)
    with t("sample"):
        pts, nrm = _sample(wv, wf, params.n_points, seed)
    with t("correspond"):
        tri, bary = CLOSEST[closest](v, faces, pts)
        bone = correspond.blend_skin(c.skin_joints, c.skin_weights, faces, tri, bary, c.n_joints, top=1)[0][:, 0]
    with t("fps"):
        start = int(rng.integers(params.n_points))
        anchor_idx = np.asarray(fpsample.bucket_fps_kdline_sampling(pts.astype(np.float32), params.n_anchors,
                                                                     KDLINE_HEIGHT, start_idx=start), np.int32)
    with t("cylinders"):
        bones = cylinders.bones(g, c.parents, c.bind_global)
        radius = cylinders.bone_radius(bones, params.radius_ratio)
        proj = cylinders.project_to_cylinders(pts, bones, radius, bone, g[:, :3, :3])
    targets = []
    frame = normalize.canonical_frame(g[:, :3, 3], c.joint_names)
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for i in range(1, len(poses.rotations)):
        with t("skin"):
            g_t = sk.globals(pose(i))[0]
            v_t = sk.vertices(g_t[None])[0]
        with t("sample"):
            tpts, tnrm = _outer_sample(v_t, faces, ~hidden, params.n_points, seed + 1000 * i)
        with t("target"):
            rigid = cylinders.bone_rigid(g, g_t)
            proj_t = np.einsum("nij,nj->ni", rigid[bone][:, :3, :3], proj) + rigid[bone][:, :3, 3]
            bones_t = cylinders.transform_bones(rigid, bones)
            fa, ba = tri[anchor_idx], bary[anchor_idx]
            tri_s, tri_t = v[faces[fa]], v_t[faces[fa]]
            on_s, on_t = np.einsum("ac,aci->ai", ba, tri_s), np.einsum("ac,aci->ai", ba, tri_t)
            anchors_t = on_t + np.einsum("aij,aj->ai", _rotations(tri_s, tri_t), pts[anchor_idx] - on_s)
            # one frame for the source and all its targets, as the shards store a source once
            sets = np.concatenate([wv, v, v_t, proj, proj_t, anchors_t, bones.reshape(-1, 3), bones_t.reshape(-1, 3)])
            q = sets @ frame[:3, :3].T + frame[:3, 3]
            lo, hi = np.minimum(lo, q.min(axis=0)), np.maximum(hi, q.max(axis=0))
            targets.append((i, tpts, tnrm, rigid, proj_t, bones_t, anchors_t))
    records = []
    with t("target"):
        s = params.extent / (float(np.max(hi - lo)) / 2)
        n_mat = np.diag([s, s, s, 1.0]) @ frame
        n_mat[:3, 3] -= s * 0.5 * (lo + hi)
        rot_n = n_mat[:3, :3] / s
        n_inv = np.linalg.inv(n_mat)

        def pts6(p, nn):
            return np.concatenate([apply(n_mat, p), nn @ rot_n.T], axis=1).astype(np.float32)

        shared = dict(skinning=params.skinning, source_points=pts6(pts, nrm), source_bone=bone.astype(np.int32),
                      anchor_idx=anchor_idx, source_proj=apply(n_mat, proj).astype(np.float32),
                      bone_names=list(c.joint_names), bone_parents=np.asarray(c.parents, np.int32),
                      source_bones=apply(n_mat, bones.reshape(-1, 3)).reshape(-1, 6).astype(np.float32),
                      bone_radius=(radius * s).astype(np.float32), to_asset=n_inv, wrap_faces=len(wf))
        for i, tpts, tnrm, rigid, proj_t, bones_t, anchors_t in targets:
            target_points = pts6(tpts, tnrm)
            anchors_n = apply(n_mat, anchors_t)
            comp_idx, comp_dist = _continuation(target_points[:, :3].astype(np.float64), anchors_n, params.n_completion)
            records.append(PairRecord(
                **ids_of(i), **shared, target_proj=apply(n_mat, proj_t).astype(np.float32),
                target_anchors=anchors_n.astype(np.float32), target_points=target_points,
                completion_anchors=target_points[comp_idx, :3].copy(), completion_dist=comp_dist.astype(np.float32),
                target_bones=apply(n_mat, bones_t.reshape(-1, 3)).reshape(-1, 6).astype(np.float32),
                bone_rigid=(n_mat @ rigid @ n_inv).astype(np.float32)))
    return dict(t.seconds), records


def peer_write(records, schema_meta, path) -> float:
    """CPU seconds of ``pyarrow.parquet.write_table`` with its defaults (snappy, dictionaries,
    statistics) of the records' table."""
    import pyarrow.parquet as pq

    from datagen.shards.schema import records_to_table

    t0 = time.process_time()
    pq.write_table(records_to_table(records, schema_meta.schema()), path)
    return time.process_time() - t0


def subdivided(c, times: int):
    """Character ``c`` with every face split in four ``times`` times at its edge midpoints (the same
    surface): a new vertex takes the mean of its edge's skin weights (the two vertices' influences
    merged, the largest ``c.skin_joints.shape[1]`` kept, renormalized)."""
    v, f = np.asarray(c.vertices, np.float64), np.asarray(c.faces, np.int64)
    sj, sw = np.asarray(c.skin_joints, np.int64), np.asarray(c.skin_weights, np.float64)
    k = sj.shape[1]
    for _ in range(times):
        e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)  # (3f, 2)
        uniq, inv = np.unique(e, axis=0, return_inverse=True)
        mid = len(v) + inv.ravel().reshape(3, -1).T  # (f, 3) midpoints of edges 01, 12, 20
        a, b = uniq[:, 0], uniq[:, 1]
        j = np.concatenate([sj[a], sj[b]], axis=1)  # (e, 2k)
        w = 0.5 * np.concatenate([sw[a], sw[b]], axis=1)
        order = np.argsort(j, axis=1, kind="stable")
        j, w = np.take_along_axis(j, order, 1), np.take_along_axis(w, order, 1)
        dup = j[:, 1:] == j[:, :-1]  # a joint appears at most twice (once per end)
        w[:, :-1] += np.where(dup, w[:, 1:], 0.0)
        w[:, 1:][dup] = 0.0
        top = np.argsort(-w, axis=1, kind="stable")[:, :k]
        j, w = np.take_along_axis(j, top, 1), np.take_along_axis(w, top, 1)
        w /= np.where(w.sum(1, keepdims=True) > 0, w.sum(1, keepdims=True), 1.0)
        v = np.concatenate([v, 0.5 * (v[a] + v[b])])
        sj, sw = np.concatenate([sj, j]), np.concatenate([sw, w])
        f = np.concatenate([np.stack([f[:, 0], mid[:, 0], mid[:, 2]], 1), np.stack([mid[:, 0], f[:, 1], mid[:, 1]], 1),
                            np.stack([mid[:, 2], mid[:, 1], f[:, 2]], 1), mid])
    return dataclasses.replace(c, name=f"{c.name}x{4 ** times}", vertices=v, faces=f.astype(np.int32),
                               skin_joints=sj.astype(np.int32), skin_weights=sw)
