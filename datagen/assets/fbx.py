"""FBX character reader through ``ufbx``, isolated in a child process.

The ufbx Python binding segfaults when a list is iterated twice, an element outlives its scene,
or the garbage collector tears the scene down in the wrong order. So the extraction runs in a
child interpreter (``python -m datagen.assets.fbx IN OUT``) that materializes every list once
into numpy, writes one ``.npz`` (no pickle) and leaves with ``os._exit``; a crash or hang there
becomes an ``AssetFormatError``. Everything after that is plain numpy in this process.

Frame: ufbx converts to meters and Y up at load (``target_unit_meters=1``, right-handed Y up,
``space_conversion=MODIFY_GEOMETRY``), so ``unit_meters`` is 1.0 (the file's own unit is in the
report as ``file_unit_meters``; ``settings.unit_meters`` keeps saying 0.01: never rescale twice).
Joint world transforms come from ``node_to_world`` (some Mixamo bones ignore their parent's
scale, so chaining local transforms is not enough).

Bind convention, as in the glTF reader: for a skinned mesh node with geometry-to-world ``K``
and clusters with ``geometry_to_bone`` ``B_j``: ``vertices = K @ raw``,
``bind_global[j] = K @ inv(B_j)``, ``inverse_bind[j] = B_j @ inv(K)``, so
``G_j @ inverse_bind[j] @ vertices == G_j @ B_j @ raw`` (ufbx's own skinning). Joints are the bone
nodes plus any cluster's bone node; bones without a cluster keep their scene-graph offset from
their parent's bind. Meshes without a skin deformer below a bone are bound rigidly to it.
Polygons are fan-triangulated here; vertices follow ufbx's vertex (position) indexing.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from ..errors import AssetFormatError, SkinError
from ..geometry.transforms import matrix_to_trs
from .character import Character
from .readers import bind_vs_rest, fill_unbound_binds, joint_at_or_above, read_asset
from .skeleton_maps import detect_convention
from .weights import clean_weights

FBX_TIMEOUT_S = 120.0  # the child extraction is killed (and the asset refused) after this long
_BINARY_MAGIC = b"Kaydara FBX Binary  \x00"


def looks_like_fbx(head: bytes) -> bool:
    """True for a binary FBX magic or an ASCII FBX (``; FBX`` comment / ``FBXHeaderExtension``)."""
    if head.startswith(_BINARY_MAGIC):
        return True
    text = head[:65536].lstrip()
    return text.startswith(b"; FBX") or b"FBXHeaderExtension:" in text[:65536]


def load_fbx(path: str | os.PathLike, strict: bool = False) -> Character:
    """Read a skinned FBX file into a ``Character`` (meters, +Y up, bind pose; see module docstring)."""
    path = os.fspath(path)
    data, sha = read_asset(path)
    if not looks_like_fbx(data[:65536]):
        raise AssetFormatError(path, "not an FBX file (no 'Kaydara FBX Binary' magic and no ASCII FBX header)")
    raw = _extract_in_child(path)
    try:
        return _assemble(raw, path, sha, strict)
    except (TypeError, KeyError, IndexError, ValueError) as e:
        raise AssetFormatError(path, f"inconsistent FBX data ({type(e).__name__}: {e})") from e


def _extract_in_child(path: str, module: str = "datagen.assets.fbx", args: tuple[str, ...] = ()) -> dict:
    """Run a ufbx extraction (``python -m MODULE IN OUT *ARGS``) in a child interpreter -> dict
    of numpy arrays (the clip sampler in ``clips.py`` uses it too)."""
    root = str(Path(__file__).resolve().parents[2])
    env = dict(os.environ)
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    with tempfile.TemporaryDirectory(prefix="datagen-fbx-") as tmp:
        out = os.path.join(tmp, "scene.npz")
        try:
            proc = subprocess.run([sys.executable, "-m", module, os.path.abspath(path), out, *args],
                                  capture_output=True, timeout=FBX_TIMEOUT_S, env=env)
        except subprocess.TimeoutExpired:
            raise AssetFormatError(path, f"FBX extraction took more than {FBX_TIMEOUT_S:g} s") from None
        if proc.returncode != 0 or not os.path.exists(out):
            msg = proc.stderr.decode("utf-8", "replace").strip().splitlines()
            why = msg[-1] if msg else f"exit status {proc.returncode}"
            if proc.returncode < 0:
                why = f"ufbx crashed (signal {-proc.returncode})"
            raise AssetFormatError(path, f"FBX could not be read: {why}")
        with np.load(out, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}


# --- child side ------------------------------------------------------------------------------------
def _m44(m) -> np.ndarray:
    """ufbx Matrix (4 column Vec3) -> (4, 4) float64."""
    a = np.eye(4)
    a[:3, 0], a[:3, 1], a[:3, 2], a[:3, 3] = m.c0, m.c1, m.c2, m.c3
    return a


def _child_main(src: str, out: str) -> None:  # pragma: no cover - runs in the child process
    import ufbx

    from .ufbx_scene import open_scene

    scene, keep, items = open_scene(src, ignore_animation=True)  # keep: every ufbx object until os._exit
    nodes = items(scene.nodes)
    index = {n.element_id: i for i, n in enumerate(nodes)}
    names, parent, world, is_bone, g2w = [], [], [], [], []
    for n in nodes:
        names.append(n.name)
        p = n.parent
        keep.append(p)
        parent.append(index[p.element_id] if p is not None else -1)
        world.append(_m44(n.node_to_world))
        g2w.append(_m44(n.geometry_to_world))
        is_bone.append(n.attrib_type == ufbx.ElementType.BONE)
    res = {"node_parent": np.array(parent, np.int64), "node_world": np.array(world).reshape(-1, 4, 4),
           "node_g2w": np.array(g2w).reshape(-1, 4, 4), "node_is_bone": np.array(is_bone, bool),
           "node_ids": np.array([n.element_id for n in nodes], np.int64)}
    meshes = []
    for i, n in enumerate(nodes):
        mesh = n.mesh
        if mesh is None:
            continue
        keep.append(mesh)
        pos = np.asarray(memoryview(mesh.vertices), dtype=np.float64).reshape(-1, 3).copy()
        vidx = np.fromiter(mesh.vertex_indices, dtype=np.int64, count=mesh.num_indices)
        faces = np.asarray(memoryview(mesh.faces), dtype=np.uint32).reshape(-1, 2).astype(np.int64).copy()
        deformers = items(mesh.skin_deformers)
        rec = {"node": i, "pos": pos, "vidx": vidx, "faces": faces, "n_skins": len(deformers)}
        if deformers:
            clusters = items(deformers[0].clusters)
            bones, g2b, counts, verts, weights = [], [], [], [], []
            for c in clusters:
                b = c.bone_node
                keep.append(b)
                nw = c.num_weights
                bones.append(index[b.element_id] if b is not None else -1)
                g2b.append(_m44(c.geometry_to_bone))
                counts.append(nw)
                verts.append(np.fromiter(c.vertices, dtype=np.int64, count=nw))
                weights.append(np.asarray(memoryview(c.weights), dtype=np.float64).copy() if nw else np.zeros(0))
            rec.update(cl_bone=np.array(bones, np.int64), cl_g2b=np.array(g2b).reshape(-1, 4, 4),
                       cl_count=np.array(counts, np.int64),
                       cl_vert=np.concatenate(verts) if verts else np.zeros(0, np.int64),
                       cl_weight=np.concatenate(weights) if weights else np.zeros(0))
        meshes.append(rec)
    res["mesh_count"] = np.array(len(meshes))
    for k, rec in enumerate(meshes):
        for key, val in rec.items():
            res[f"m{k}_{key}"] = np.asarray(val)
    meta = {"names": names, "file_unit_meters": scene.settings.original_unit_meters,
            "anim_stacks": [s.name for s in items(scene.anim_stacks)]}
    res["meta"] = np.frombuffer(json.dumps(meta).encode("utf-8"), dtype=np.uint8)
    np.savez(out, **res)
    sys.stdout.flush()
    os._exit(0)  # never let the interpreter tear the ufbx scene down


# --- parent side -------------------------------------------------------------------------------------
def fan_triangulate(faces: np.ndarray, vidx: np.ndarray) -> tuple[np.ndarray, int]:
    """Polygons -> triangles. faces : (F, 2) int64 (index_begin, num_indices); vidx : (I,) int64
    corner -> vertex. Returns ((f, 3) int64 vertex triangles, number of faces with < 3 corners)."""
    n = faces[:, 1]
    good = n >= 3
    reps = np.where(good, n - 2, 0)  # triangles per face
    begin = np.repeat(faces[:, 0], reps)  # (f,)
    first = np.repeat(np.cumsum(reps) - reps, reps)
    i = np.arange(len(begin)) - first + 1  # 1 .. n-2 within each face
    corners = np.stack([begin, begin + i, begin + i + 1], axis=1)  # (f, 3)
    if len(corners) and corners.max() >= len(vidx):
        raise ValueError(f"face corner {int(corners.max())} >= {len(vidx)} indices")
    return vidx[corners], int((~good).sum())


def _assemble(raw: dict, path: str, sha: str, strict: bool) -> Character:
    meta = json.loads(bytes(raw["meta"]).decode("utf-8"))
    names_all = meta["names"]
    npar, world, g2w = raw["node_parent"], raw["node_world"], raw["node_g2w"]
    n_nodes = len(npar)
    n_meshes = int(raw["mesh_count"])
    meshes = [{k[len(f"m{i}_"):]: v for k, v in raw.items() if k.startswith(f"m{i}_")} for i in range(n_meshes)]

    is_joint = raw["node_is_bone"].copy()
    for m in meshes:
        if "cl_bone" in m:
            is_joint[m["cl_bone"][m["cl_bone"] >= 0]] = True
    # depth-first order from the roots (children by node index)
    children: list[list[int]] = [[] for _ in range(n_nodes)]
    for i, p in enumerate(npar):
        if p >= 0:
            children[p].append(i)
    order: list[int] = []
    stack = [i for i in range(n_nodes - 1, -1, -1) if npar[i] < 0]
    while stack:
        i = stack.pop()
        order.append(i)
        stack.extend(reversed(children[i]))
    jnodes = [i for i in order if is_joint[i]]
    if not jnodes:
        raise SkinError(path, "no bones: the FBX has no skeleton")
    jindex = {nd: j for j, nd in enumerate(jnodes)}
    k = len(jnodes)
    parents = np.full(k, -1, dtype=np.int32)
    for j, nd in enumerate(jnodes):
        a, _ = joint_at_or_above(npar[nd], npar, jindex)
        parents[j] = jindex[a] if a >= 0 else -1
    rest = world[jnodes]  # (k, 4, 4)

    bind = np.zeros((k, 4, 4))
    bound = np.zeros(k, dtype=bool)
    conflicts, skinned_meshes, extra_skins = 0, 0, 0
    for m in meshes:
        if "cl_bone" not in m:
            continue
        skinned_meshes += 1
        extra_skins += int(m["n_skins"]) - 1
        K = g2w[int(m["node"])]
        for b, g2b in zip(m["cl_bone"], m["cl_g2b"]):
            if b < 0:
                continue
            bg = K @ np.linalg.inv(g2b)
            j = jindex[int(b)]
            if bound[j]:
                conflicts += int(np.abs(bg - bind[j]).max() > 1e-6 * (1.0 + np.abs(bind[j]).max()))
            else:
                bind[j], bound[j] = bg, True
    if not skinned_meshes:
        raise SkinError(path, "no skinned mesh: no mesh has a skin deformer")
    bind = fill_unbound_binds(parents, rest, bind, bound)

    verts, faces, sj, sw = [], [], [], []
    counters = {"rigid_meshes": 0, "unattached_meshes": 0, "skipped_faces": 0, "extra_skin_deformers": extra_skins}
    nv = 0
    skinned_first = [m for m in meshes if "cl_bone" in m] + [m for m in meshes if "cl_bone" not in m]
    for m in skinned_first:
        node = int(m["node"])
        pos = m["pos"]
        n = len(pos)
        if "cl_bone" in m:
            xform = g2w[node]
            counts = m["cl_count"]
            rows = m["cl_vert"]
            if len(rows) and (rows.min() < 0 or rows.max() >= n):
                raise AssetFormatError(path, f"skin cluster of mesh {names_all[node]!r} names vertex "
                                             f"{int(rows.max())}; the mesh has {n}")
            jcol = np.repeat([jindex.get(int(b), 0) for b in m["cl_bone"]], counts)  # (w,)
            wcol = m["cl_weight"].copy()
            wcol[np.repeat(m["cl_bone"] < 0, counts)] = 0.0
            order_w = np.argsort(rows, kind="stable")
            rows, jcol, wcol = rows[order_w], jcol[order_w], wcol[order_w]
            per = np.bincount(rows, minlength=n)  # influences per vertex
            slots = max(int(per.max()) if len(per) else 0, 1)
            slot = np.arange(len(rows)) - np.repeat(np.cumsum(per) - per, per)
            j = np.zeros((n, slots), np.int64)
            w = np.zeros((n, slots))
            j[rows, slot], w[rows, slot] = jcol, wcol
        else:
            a, _ = joint_at_or_above(npar[node], npar, jindex)
            if a < 0:
                counters["unattached_meshes"] += 1
                continue
            J = jindex[a]
            xform = bind[J] @ np.linalg.solve(world[a], g2w[node])
            j, w = np.full((n, 1), J, np.int64), np.ones((n, 1))
            counters["rigid_meshes"] += 1
        try:
            tri, skipped = fan_triangulate(m["faces"], m["vidx"])
        except ValueError as e:
            raise AssetFormatError(path, f"mesh {names_all[node]!r}: {e}") from None
        if len(tri) and tri.max() >= n:
            raise AssetFormatError(path, f"mesh {names_all[node]!r} indexes vertex {int(tri.max())} of {n}")
        counters["skipped_faces"] += skipped
        verts.append(pos @ xform[:3, :3].T + xform[:3, 3])  # (n, 3)
        faces.append(tri + nv)
        sj.append(j)
        sw.append(w)
        nv += n

    vertices = np.concatenate(verts)
    slots = max(x.shape[1] for x in sj)
    raw_j = np.concatenate([np.pad(x, ((0, 0), (0, slots - x.shape[1]))) for x in sj])
    raw_w = np.concatenate([np.pad(x, ((0, 0), (0, slots - x.shape[1]))) for x in sw])
    skin_j, skin_w, wreport = clean_weights(raw_j, raw_w, vertices, k, strict=strict, path=path)

    base = np.stack([world[npar[nd]] if npar[nd] >= 0 else np.eye(4) for nd in jnodes])  # (k, 4, 4)
    local = np.linalg.solve(base, rest)  # (k, 4, 4) so that base @ local == node_to_world
    with np.errstate(divide="ignore", invalid="ignore"):
        rest_t, rest_q, rest_s = matrix_to_trs(local)
    names = _unique([names_all[nd] for nd in jnodes], [int(raw["node_ids"][nd]) for nd in jnodes])
    inverse_bind = np.linalg.inv(bind)
    report = {
        "format": "fbx",
        "naming": detect_convention(names) or "other",
        "skins": skinned_meshes,
        "skin_bind_conflicts": conflicts,
        **counters,
        "bind_vs_scene_rest": bind_vs_rest(rest, inverse_bind, vertices),
        "unit_meters": 1.0,
        "file_unit_meters": float(meta["file_unit_meters"]),
        "up_axis": "+Y",
        "anim_stacks": list(meta["anim_stacks"]),
        **{f"weights_{key}": v for key, v in wreport.items()},
    }
    return Character(
        name=Path(path).stem, vertices=vertices, faces=np.concatenate(faces).astype(np.int32), joint_names=names,
        parents=parents, bind_global=bind, inverse_bind=inverse_bind, skin_joints=skin_j, skin_weights=skin_w,
        rest_translation=rest_t, rest_rotation=rest_q, rest_scale=rest_s, base=base,
        joint_nodes=np.array([raw["node_ids"][nd] for nd in jnodes], dtype=np.int64), unit_meters=1.0,
        up_axis="+Y", source=path, sha256=sha, report=report)


def _unique(names: list[str], ids: list[int]) -> list[str]:
    """Names, or ``#<element id>`` when empty or shared by several joints."""
    count: dict[str, int] = {}
    for n in names:
        count[n] = count.get(n, 0) + 1
    return [n if n and count[n] == 1 and not n.startswith("#") else f"#{i}" for n, i in zip(names, ids)]


if __name__ == "__main__":  # pragma: no cover - the child process entry point
    if len(sys.argv) != 3:
        sys.stderr.write("usage: python -m datagen.assets.fbx IN.fbx OUT.npz\n")
        sys.exit(2)
    _child_main(sys.argv[1], sys.argv[2])
