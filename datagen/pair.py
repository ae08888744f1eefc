"""One source and its targets -> pair records: the stages of pair synthesis in order.

Stages (paper sections 3.2, 3.4, 3.5; supplement A.2, B.1), each a pure function elsewhere:

1. skin source and target poses (``geometry/skinning.py``, LBS or DQS); the target stays clean;
2. one similarity ``N`` per source (``geometry/normalize.py``): hips frame of the source pose,
   then centre and scale so the source and all its targets fit in ``[-extent, extent]^3``
   (so a source's arrays are the same in each of its pairs, and shards store them once);
3. alpha-wrap the posed source (``wrap.py``), unless ``wrap = false`` (the clean ablation); a
   dense mesh (``wrap_simplify_faces``) is wrapped as its bind-pose simplification posed
   (:meth:`Skinner.wrap_input`), within a quarter offset of the posed mesh;
4. sample points + unit face normals on the wrapped source and on the clean target
   (``geometry/sampling.py``); with ``target_surface = "outer"`` the target is sampled on its
   outer surface (:func:`sample_target`);
5. skin weights of each source point from its exact closest point on the posed clean source
   (``geometry/correspond.py``); ``source_bone`` = joint of largest blended weight;
6. exact FPS anchors on the source points, start index from the source's seed (``geometry/fps.py``);
7. bones (head, tail) and cylinder projections (``geometry/cylinders.py``);
8. bone-wise rigid motion source -> target, applied to projections and bones;
9. ``target_anchors``: each anchor's closest point on the posed source (same triangle, same
   barycentric coordinates) carried to the target pose by the same skinning, plus the
   anchor's offset from that point rotated with the triangle;
10. completion anchors: FPS continuation over the clean target points seeded with the
    target anchors; ``completion_dist`` their distance at selection;
11. evaluation ground truth on the clean target, when the pair's split asks for it
    (``eval/truth.py``).

Everything up to stage 9 runs in the asset's world coordinates (``make_source``, then
``make_target`` per target); ``make_pairs`` applies the source's ``N`` at the end
(``to_asset = inv(N)``). The source work (stages 3-7) is done once per source and reused for all
its targets.
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

from . import _pair_kernels, cache, constants
from .assets.character import Character
from .assets.motion import Pose
from .eval import truth
from .fingerprint import fingerprint
from .geometry import correspond, cylinders, fps, normalize, outer, sampling, skinning
from .geometry.transforms import apply
from .record import PairRecord
from .wrap import simplified_input, wrap_mesh


@dataclass(slots=True, frozen=True)
class PairParams:
    """Counts and geometric parameters of pair synthesis (manifest ``[geometry]`` + skinning)."""

    n_points: int = constants.N_POINTS
    n_anchors: int = constants.N_ANCHORS
    n_completion: int = constants.N_COMPLETION
    alpha: float = constants.WRAP_ALPHA
    offset: float = constants.WRAP_OFFSET
    wrap: bool = True
    wrap_simplify_faces: int = constants.WRAP_SIMPLIFY_FACES  # simplified wrap input from this many faces; 0: never
    radius_ratio: float = constants.CYLINDER_RADIUS_RATIO
    extent: float = constants.EXTENT
    skinning: str = "lbs"
    target_surface: str = "outer"
    projection: str = "cylinder"  # "cylinder": onto the bone's cylinder; "line": onto its segment
    bone_noise: float = 0.0  # source joints off by N(0, (bone_noise * bone length)^2) per axis
    bone_assign: str = "weights"  # a point's bone: "weights" (the skin's) or "smoothed" (coarse ones)
    eval: truth.TruthParams | None = None  # ground truth (stage 11); None: none

    @classmethod
    def from_manifest(cls, geometry: dict, skinning: str, eval: dict | None = None,
                      pairs: dict | None = None) -> "PairParams":
        """``eval``: ``Manifest.eval_for(split)``; ``pairs``: the manifest's [pairs] (skeleton noise)."""
        keys = ("n_points", "n_anchors", "n_completion", "alpha", "offset", "wrap", "wrap_simplify_faces",
                "radius_ratio", "extent", "target_surface", "projection")
        noise = {k: pairs[k] for k in ("bone_noise", "bone_assign")} if pairs else {}
        return cls(**{k: geometry[k] for k in keys}, skinning=skinning, eval=truth.TruthParams.from_config(eval),
                   **noise)


@dataclass(slots=True)
class StageTimer:
    """Seconds per stage, and the stage running now (so a failure can name its stage); ``clock``
    is wall time by default (``time.process_time`` for CPU seconds on a shared machine)."""

    seconds: dict = field(default_factory=dict)
    current: str = ""
    clock: object = time.perf_counter

    @contextmanager
    def __call__(self, stage: str):
        self.current = stage
        t0 = self.clock()
        try:
            yield
        finally:
            self.seconds[stage] = self.seconds.get(stage, 0.0) + self.clock() - t0


CHARACTER_KIND = "characters"  # the cache's folder of per-character work (``datagen.cache``)
#: what computes each per-character entry: (modules fingerprinted, libraries versioned)
_PARTS_CODE = (("datagen.geometry.outer",), ("numpy", "scipy"))
_HIDDEN_CODE = (("datagen.geometry.outer", "datagen._pair_kernels", "datagen.constants"), ("numpy", "scipy", "libigl"))
_WRAP_INPUT_CODE = (("datagen.wrap", "datagen._pair_kernels", "datagen.constants"), ("numpy",))
_TREE_CODE = (("datagen.geometry.correspond", "datagen._pair_kernels"), ())


class Skinner:
    """Poses one character with one skinning method (the skinning operator is built once per mesh).

    ``cache``: the per-character work of the bind pose (:meth:`outer_parts`, :meth:`hidden_faces`,
    :meth:`wrap_input`, the closest-point hierarchy of :meth:`mesh_query`) is read from the
    machine's cache (``$DATAGEN_CACHE/characters``) when an entry is there, else computed and
    stored, so that later processes posing the same character (a build's other shards) skip it;
    the values are the same either way. An entry is keyed by the content of the arrays it is
    computed from (``cache.array_digest``), what the call passes, the fingerprint of the modules
    that compute it and the versions of the libraries they use (:meth:`_entry`).
    """

    def __init__(self, character: Character, method: str, cache: bool = False):
        if method not in ("lbs", "dqs"):
            raise ValueError(f"skinning must be 'lbs' or 'dqs', got {method!r}")
        self.character, self.method, self.cache = character, method, cache
        c = character
        op = skinning.LinearBlendSkinner if method == "lbs" else skinning.DualQuaternionSkinner
        self._op = op(c.vertices, c.skin_joints, c.skin_weights, c.n_joints)  # built once per mesh
        self._hidden: np.ndarray | None = None
        self._parts: outer.ClosedParts | None = None
        self._query: correspond.MeshQuery | None = None
        self._hierarchy: dict[str, np.ndarray] | None = None
        self._coarse: tuple[np.ndarray, np.ndarray] | None = None
        self._grid = None
        self._wrap_input: tuple | None = None
        self._sample_faces: np.ndarray | None = None
        self._frame_joints: tuple | None = None
        self._digests: dict[str, str] = {}

    def globals(self, pose: Pose) -> np.ndarray:
        """(p, k, 4, 4) joint world transforms of the poses (deltas on the bind pose)."""
        return skinning.character_pose_globals(self.character, pose, rest="bind")

    def vertices(self, globals_: np.ndarray) -> np.ndarray:
        """globals_ (p, k, 4, 4) -> posed vertices (p, v, 3) float64."""
        mats = skinning.skin_matrices(globals_, self.character.inverse_bind)
        return np.ascontiguousarray(self._op(mats))

    def _entry(self, what: str, inputs: tuple[str, ...], code: tuple, build, spec: dict, *params
               ) -> dict[str, np.ndarray]:
        """The arrays of per-character work ``what``: ``build()`` (arrays conforming to ``spec``,
        see ``cache.conforms``), through the machine's cache when ``self.cache``, keyed by the
        digests of the character's ``inputs`` ("mesh": vertices and faces, "skin": skin joints and
        weights), ``params`` (what the call passes) and ``code`` (modules, libraries: their
        ``fingerprint`` and ``cache.versions``)."""
        if not self.cache:
            return build()
        c = self.character
        for name in inputs:
            if name not in self._digests:
                arrays = {"mesh": (c.vertices, c.faces), "skin": (c.skin_joints, c.skin_weights)}[name]
                self._digests[name] = cache.array_digest(*arrays)
        modules, libraries = code
        key = cache.make_key(what, *(self._digests[n] for n in inputs), *params, fingerprint(*modules),
                             cache.versions(*libraries))
        return cache.fetch(CHARACTER_KIND, key, build, spec)

    def hidden_faces(self) -> np.ndarray:
        """(f,) bool: the character's faces on hidden inner surface at the bind pose
        (``outer.bind_hidden_faces`` with :meth:`outer_parts`), computed on first use and kept."""
        if self._hidden is None:
            c = self.character
            self._hidden = self._entry(
                "bind_hidden_faces", ("mesh",), _HIDDEN_CODE,
                lambda: {"hidden": outer.bind_hidden_faces(c.vertices, c.faces, self.outer_parts())},
                {"hidden": ("b", (len(c.faces),))})["hidden"]
        return self._hidden

    def outer_parts(self) -> outer.ClosedParts:
        """The character's closed parts (``outer.ClosedParts`` of the bind pose), found on first use."""
        if self._parts is None:
            c = self.character
            arrays = self._entry("closed_parts", ("mesh",), _PARTS_CODE,
                                 lambda: outer.ClosedParts(c.vertices, c.faces).arrays(),
                                 {"rep": ("i", (len(c.vertices),)), "closed": ("i", (None,)), "part": ("i", (None,))})
            self._parts = outer.ClosedParts.from_arrays(c.faces, arrays)
        return self._parts

    def wrap_input(self, min_faces: int, offset: float) -> tuple[np.ndarray, np.ndarray] | None:
        """The simplified wrap input (``wrap.simplified_input`` at the bind pose: kept vertices
        (k,) int64, faces (f', 3) int64 into them), found on first use and kept; None when the
        mesh has fewer than ``min_faces`` faces or ``min_faces`` is 0 (the mesh itself is wrapped)."""
        c = self.character
        if not min_faces or len(c.faces) < min_faces:
            return None
        if self._wrap_input is None or self._wrap_input[0] != offset:
            def build():
                kept, faces = simplified_input(c.vertices, c.faces, c.skin_joints, c.skin_weights, offset)
                return {"kept": kept, "faces": faces}

            arrays = self._entry("wrap_input", ("mesh", "skin"), _WRAP_INPUT_CODE, build,
                                 {"kept": ("i", (None,)), "faces": ("i", (None, 3))}, float(offset))
            self._wrap_input = (offset, (arrays["kept"], arrays["faces"]))
        return self._wrap_input[1]

    def sample_faces(self) -> np.ndarray:
        """(s, 3) int64 the faces the targets are drawn on: those not hidden at the bind pose
        (:meth:`hidden_faces`), found once."""
        if self._sample_faces is None:
            self._sample_faces = np.ascontiguousarray(self.character.faces[~self.hidden_faces()], dtype=np.int64)
        return self._sample_faces

    def crossing_grid(self):
        """The ``pair_kernels.CrossingGrid`` that this character's outer tests rebuild pose after
        pose (its buffers reused: a Skinner serves one thread)."""
        if self._grid is None:
            self._grid = _pair_kernels.CrossingGrid(np.zeros((0, 3)), np.zeros((0, 3), np.int64))
        return self._grid

    def frame_joints(self) -> tuple[int | None, int | None, int | None]:
        """(hips, left thigh, right thigh) joint indices of the canonical frame, found once: the
        humanoid labels retargeting uses (``retarget.humanoid_labels``: names, else the skeleton's
        shape), None where they place none (``normalize.canonical_frame`` then looks by name)."""
        if self._frame_joints is None:
            from .assets.retarget import character_rests, humanoid_labels

            c = self.character
            canonical = humanoid_labels(list(c.joint_names), character_rests(c)).canonical
            self._frame_joints = tuple(canonical.index(x) if x in canonical else None
                                       for x in ("hips", "l_thigh", "r_thigh"))
        return self._frame_joints

    def coarse_weights(self) -> tuple[np.ndarray, np.ndarray]:
        """Skin weights as a skeleton extractor's coarse ones: the character's weights averaged
        over mesh neighbours ``constants.COARSE_WEIGHT_ITERATIONS`` times, top
        ``constants.MAX_INFLUENCES`` per vertex renormalized. Returns (joints (v, m) int, weights
        (v, m) float32) as ``Character.skin_joints`` / ``skin_weights``; computed once."""
        if self._coarse is None:
            c = self.character
            self._coarse = skinning.smoothed_weights(c.skin_joints, c.skin_weights, c.faces, c.n_joints,
                                                     constants.COARSE_WEIGHT_ITERATIONS)
        return self._coarse

    def mesh_query(self, vertices: np.ndarray) -> correspond.MeshQuery:
        """Closest points on the mesh posed as ``vertices`` (v, 3): the hierarchy built at the bind
        pose (its structure, ``MeshQuery.structure``, is a cache entry) on first use, refitted to
        each pose (one query object: a Skinner serves one thread)."""
        if self._query is not None:
            return self._query.refit(vertices)
        c = self.character
        built = []  # the query built at the bind pose, when the structure is not read

        def build():
            built.append(correspond.MeshQuery(c.vertices, c.faces))
            return built[0].structure()

        structure = self._entry("closest_point_tree", ("mesh",), _TREE_CODE, build,
                                {"order": ("i", (len(c.faces),)), "nodes": ("i", (None, 2))})
        if not built:
            try:
                self._query = correspond.MeshQuery(vertices, c.faces, structure)
                return self._query
            except ValueError:  # an entry that verifies but is no valid tree (a bug's): never trusted
                build()
        self._query = built[0].refit(vertices)
        return self._query

    def mesh_hierarchy(self) -> dict[str, np.ndarray]:
        """The structure of ``mesh_query``'s hierarchy (pose-independent: ``MeshQuery.structure``),
        exported once, for the wrap's oracle to refit."""
        if self._hierarchy is None:
            query = self._query if self._query is not None else self.mesh_query(self.character.vertices)
            self._hierarchy = query.structure()
        return self._hierarchy


@dataclass(slots=True, eq=False)
class Source:
    """Stages 3-7 of one (character, source pose), in asset coordinates.

    globals (k, 4, 4); vertices (v, 3) posed clean source; wrap_vertices/wrap_faces the wrap
    (the clean mesh itself when wrap is off); points, normals (n, 3) samples on the wrap;
    face_idx (n,), bary (n, 3) their closest points on the clean source; bone (n,) int32;
    anchor_idx (a,) int32; bones (k, 6); radius (k,); proj (n, 3); frame (4, 4) the canonical
    frame of the source pose and frame_box (2, 3) the bounds in it of the source's own point
    sets (what every pair's normalization shares); exact: None, or when the stored skeleton is
    not the paper's (lines, noise, coarse bones) its (proj (n, 3), bone (n,), bones (k, 6)),
    which bound every pair's frame instead, so the points do not depend on the variant.
    """

    globals: np.ndarray
    vertices: np.ndarray
    wrap_vertices: np.ndarray
    wrap_faces: np.ndarray
    wrap_seconds: float
    points: np.ndarray
    normals: np.ndarray
    face_idx: np.ndarray
    bary: np.ndarray
    bone: np.ndarray
    anchor_idx: np.ndarray
    bones: np.ndarray
    radius: np.ndarray
    proj: np.ndarray
    frame: np.ndarray
    frame_box: np.ndarray
    exact: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None


def source_mesh(skinner: Skinner, pose: Pose, params: PairParams, timer: StageTimer | None = None):
    """Stages 1 (source side) and 3: the skinned source and its wrap (the clean mesh itself when
    wrap is off). ``pose`` holds one pose -> (globals (k, 4, 4), vertices (v, 3), wrap vertices,
    wrap faces, wrap seconds)."""
    timer = timer or StageTimer()
    c = skinner.character
    with timer("skin"):
        g = skinner.globals(pose)[0]  # (k, 4, 4)
        verts = skinner.vertices(g[None])[0]  # (v, 3)
    with timer("wrap"):
        if params.wrap:
            simple = skinner.wrap_input(params.wrap_simplify_faces, params.offset)
            if simple is None:  # the mesh's own hierarchy (built once per character), refitted
                w = wrap_mesh(verts, c.faces, params.alpha, params.offset, hierarchy=skinner.mesh_hierarchy())
            else:  # the dense mesh's simplified input, alpha and offset of the mesh's own diagonal
                kept, faces = simple
                diag = float(np.linalg.norm(verts.max(axis=0) - verts.min(axis=0)))
                w = wrap_mesh(verts[kept], faces, params.alpha * diag, params.offset * diag, relative=False)
            return g, verts, w.vertices, w.faces, w.seconds
    return g, verts, verts, c.faces, 0.0


def make_source(skinner: Skinner, pose: Pose, params: PairParams, rng: np.random.Generator,
                timer: StageTimer | None = None) -> Source:
    """Stages 1 (source side) and 3-7. ``pose`` holds one pose."""
    timer = timer or StageTimer()
    c = skinner.character
    g, verts, wv, wf, secs = source_mesh(skinner, pose, params, timer)
    with timer("sample"):
        pts, nrm, _, _ = sampling.sample_surface(wv, wf, params.n_points, rng)
    with timer("correspond"):
        _, face_idx, bary, _ = skinner.mesh_query(verts).closest(pts)
        bone = correspond.dominant_joint(c.skin_joints, c.skin_weights, c.faces, face_idx, bary, c.n_joints)
    with timer("fps"):
        start = int(rng.integers(params.n_points))
        anchor_idx = fps.farthest_point_sampling(pts, params.n_anchors, start).astype(np.int32)
    with timer("cylinders"):
        bones = cylinders.bones(g, c.parents, c.bind_global)
        radius = cylinders.bone_radius(bones, params.radius_ratio)
        proj = cylinders.project_to_cylinders(pts, bones, radius, bone, g[:, :3, :3])
        frame = normalize.canonical_frame(g[:, :3, 3], c.joint_names, *skinner.frame_joints())
        # the exact cylinders bound the frame whatever is stored, so the points are those of the
        # paper's build under every projection, skeleton noise and bone assignment
        box = normalize.frame_bounds(frame, [wv, verts, proj, bones.reshape(-1, 3)])
        exact = None if params.projection == "cylinder" and not params.bone_noise and params.bone_assign == "weights" \
            else (proj, bone, bones)
        if params.bone_assign == "smoothed":
            bone = correspond.dominant_joint(*skinner.coarse_weights(), c.faces, face_idx, bary, c.n_joints)
        if params.bone_noise > 0:  # its own stream, spawned: the source's draws stay as they are
            noise = np.random.default_rng(rng.bit_generator.seed_seq.spawn(1)[0])
            bones = cylinders.jitter_bones(bones, c.parents, params.bone_noise, noise, c.bind_global[:, :3, 3])
            radius = cylinders.bone_radius(bones, params.radius_ratio)
        if params.projection == "line":  # on the segments
            proj = cylinders.project_to_segments(pts, bones, bone)
        elif params.bone_noise > 0 or params.bone_assign == "smoothed":
            proj = cylinders.project_to_cylinders(pts, bones, radius, bone, g[:, :3, :3])
    return Source(g, verts, wv, np.asarray(wf), secs, pts, nrm, face_idx, bary, bone, anchor_idx,
                  bones, radius, proj, frame, box, exact)


def _triangle_rotations(src_tri: np.ndarray, tgt_tri: np.ndarray) -> np.ndarray:
    """Rotation taking each source triangle to its target triangle: the least-squares (Kabsch)
    rotation between the centred corners plus the unit normal in edge-length units
    (``pair_kernels/transfer.cpp``: the polar factor, Horn's quaternion where the frames are
    reflected or degenerate). src_tri, tgt_tri : (m, 3, 3) -> (m, 3, 3)."""
    return np.asarray(_pair_kernels.triangle_rotations(np.ascontiguousarray(src_tri, dtype=np.float64),
                                                      np.ascontiguousarray(tgt_tri, dtype=np.float64)))


@dataclass(slots=True, eq=False)
class Target:
    """Stages 1 (target side), 4, 8 and 9 of one target pose of a source, in asset coordinates.

    ids : the record's identity fields; rng : the pair's generator (stage 11 draws from it after
    stage 4); globals (k, 4, 4); vertices (v, 3) the posed clean target; points, normals (n, 3)
    its samples; rigid (k, 4, 4) bone motion source -> target; bones (k, 6); anchors (a, 3) the
    carried anchors; box (2, 3) the bounds of its point sets in the source's canonical frame.
    """

    ids: dict
    rng: np.random.Generator
    globals: np.ndarray
    vertices: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    rigid: np.ndarray
    bones: np.ndarray
    anchors: np.ndarray
    box: np.ndarray


def make_target(skinner: Skinner, src: Source, pose: Pose, params: PairParams, rng: np.random.Generator,
                ids: dict, timer: StageTimer | None = None) -> Target:
    """Stages 1 (target side), 4, 8 and 9 for one target ``pose`` (one pose) of ``src``.

    ids : the record's identity fields (pair_id, split, character, source_motion, source_frame,
    target_motion, target_frame).
    """
    timer = timer or StageTimer()
    c = skinner.character
    with timer("skin"):
        g_t = skinner.globals(pose)[0]
        verts_t = skinner.vertices(g_t[None])[0]
    with timer("sample"):
        tpts, tnrm = sample_target(skinner, verts_t, params, rng)
    with timer("target"):
        rigid = cylinders.bone_rigid(src.globals, g_t)  # (k, 4, 4) asset frame
        bones_t = cylinders.transform_bones(rigid, src.bones)  # (k, 6)
        # stage 9: anchors carried by the skinning through their closest source triangle
        fa, ba = src.face_idx[src.anchor_idx], src.bary[src.anchor_idx]
        tri_s = src.vertices[c.faces[fa]]  # (a, 3, 3)
        tri_t = verts_t[c.faces[fa]]
        on_s = np.einsum("ac,aci->ai", ba, tri_s)
        on_t = np.einsum("ac,aci->ai", ba, tri_t)
        rot = _triangle_rotations(tri_s, tri_t)
        anchors_t = on_t + np.einsum("aij,aj->ai", rot, src.points[src.anchor_idx] - on_s)
        # what this target adds to the source's frame bounds: the paper's skeleton (see Source)
        e_proj, e_bone, e_bones = src.exact if src.exact is not None else (src.proj, src.bone, src.bones)
        bound_proj = _pair_kernels.transform(rigid, e_proj, e_bone.astype(np.int64))
        bound_bones = bones_t if src.exact is None else cylinders.transform_bones(rigid, e_bones)
        box = normalize.frame_bounds(src.frame, [verts_t, bound_proj, anchors_t, bound_bones.reshape(-1, 3)])
    return Target(ids, rng, g_t, verts_t, tpts, tnrm, rigid, bones_t, anchors_t, box)


def make_pairs(skinner: Skinner, src: Source, targets: list[Target], params: PairParams,
               timer: StageTimer | None = None) -> list[PairRecord]:
    """Stages 2, 10 and 11: the records of ``src`` and its ``targets``, in order.

    One similarity ``N`` for the source and all its targets (the source's own point sets and
    every target's, ``Source.frame_box`` and ``Target.box``), so every ``per="source"`` field is
    the same array in each record (stored once per source); ``target_proj`` is
    ``cylinders.carry_projections`` of the stored ``source_proj`` and ``bone_rigid``, as readers
    derive it.
    """
    timer = timer or StageTimer()
    if not targets:
        return []
    c = skinner.character
    with timer("target"):
        box = np.array([np.min([src.frame_box[0], *[t.box[0] for t in targets]], axis=0),
                        np.max([src.frame_box[1], *[t.box[1] for t in targets]], axis=0)])
        n_mat = normalize.normalization(src.frame, [], params.extent, bounds=box)
        scale = float(np.cbrt(np.linalg.det(n_mat[:3, :3])))
        rot_n = np.eye(4)
        rot_n[:3, :3] = n_mat[:3, :3] / scale
        n_inv = normalize.similarity_inverse(n_mat)

        def stored(mat, p):  # (n, 3) float32 of mat applied to p
            return _pair_kernels.transform(mat[None], p, float32=True)

        def pts6(p, nrm):
            return np.concatenate([stored(n_mat, p), stored(rot_n, nrm)], axis=1)

        def bones_n(b):
            return apply(n_mat, b.reshape(-1, 3)).reshape(-1, 6).astype(np.float32)

        shared = {  # the per="source" fields: one array each, in every record of the source
            "skinning": params.skinning, "source_points": pts6(src.points, src.normals),
            "source_bone": src.bone.astype(np.int32), "anchor_idx": src.anchor_idx,
            "source_proj": stored(n_mat, src.proj), "bone_names": list(c.joint_names),
            "bone_parents": np.asarray(c.parents, dtype=np.int32), "source_bones": bones_n(src.bones),
            "bone_radius": (src.radius * scale).astype(np.float32), "to_asset": n_inv,
            "wrap_faces": int(len(src.wrap_faces)) if params.wrap else 0,
        }
    records = []
    for t in targets:
        with timer("target"):
            target_points = pts6(t.points, t.normals)
            anchors_n = apply(n_mat, t.anchors)
            comp_idx, comp_dist = fps.fps_continue(target_points[:, :3].astype(np.float64), anchors_n,
                                                   params.n_completion)
            rigid_n = (n_mat @ t.rigid @ n_inv).astype(np.float32)  # (k, 4, 4) still rigid: N is a similarity
            record = PairRecord(
                **t.ids, **shared,
                target_proj=cylinders.carry_projections(shared["source_proj"], rigid_n, shared["source_bone"]),
                target_anchors=anchors_n.astype(np.float32),
                target_points=target_points,
                completion_anchors=target_points[comp_idx, :3].copy(),
                completion_dist=np.asarray(comp_dist, dtype=np.float32),
                target_bones=bones_n(t.bones),
                bone_rigid=rigid_n,
            )
        if params.eval is not None:
            with timer("eval_truth"):
                truth.attach(record, t.vertices, c.faces, params.eval, t.rng)
        records.append(record)
    return records


def make_pair(skinner: Skinner, src: Source, pose: Pose, params: PairParams, rng: np.random.Generator,
              ids: dict, timer: StageTimer | None = None) -> PairRecord:
    """The record of ``src`` with one target ``pose`` as its only target (``make_target`` then
    ``make_pairs``): the source's frame then bounds this target alone."""
    return make_pairs(skinner, src, [make_target(skinner, src, pose, params, rng, ids, timer)], params, timer)[0]


def sample_target(skinner: Skinner, vertices: np.ndarray, params: PairParams, rng: np.random.Generator
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Stage 4 on the clean target: ``params.n_points`` area-uniform points and unit face normals
    (n, 3) float64 on the posed mesh ``vertices`` (v, 3).

    ``target_surface = "all"``, or a character with no hidden face at the bind pose (one closed
    surface: the procedural ones): ``sampling.sample_surface`` on every face. Otherwise
    (``"outer"``): drawn on the faces not hidden at the bind pose (``Skinner.hidden_faces``, once
    per character), and a draw is kept only where the outer test of this pose says outer
    (``outer.sample_outer``, probe ``outer.probe_eps``): parts slide into each other as the
    character moves (Xbot's shells and plates hide 4-11 % of their bind-pose outer area in the
    realdata poses), and surface in a crevice narrower than the probe under an overlapping part,
    which the FPS continuation would otherwise pick as completion anchors, is dropped too.
    """
    c = skinner.character
    if params.target_surface not in ("outer", "all"):
        raise ValueError(f"target_surface must be 'outer' or 'all', got {params.target_surface!r}")
    hidden = skinner.hidden_faces() if params.target_surface == "outer" else None
    if hidden is None or not hidden.any():
        pts, nrm, _, _ = sampling.sample_surface(vertices, c.faces, params.n_points, rng)
        return pts, nrm
    return outer.sample_outer(vertices, c.faces, params.n_points, rng, sample_faces=skinner.sample_faces(),
                              parts=skinner.outer_parts(), grid=skinner.crossing_grid())
