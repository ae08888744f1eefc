"""The pair record: the one type that flows from pair synthesis to the shards (the trainer's contract).

Frames and units: every coordinate is in the **source's normalized canonical frame** (see
``geometry/normalize.py``): a similarity transform ``N`` of the source pose's asset world space
(hips frame when known, centred and scaled so the source and every target built from it fit in
``[-0.95, 0.95]^3``), shared by all pairs of one source, so a source's arrays are the same for
each of its targets and shards store them once (``per="source"`` fields). ``to_asset`` maps
normalized coordinates back to the asset's world coordinates (file units). Normals are unit
vectors in the same frame. Points are stored as ``(x, y, z, nx, ny, nz)``.

Sizes: ``n`` surface points (32768), ``a`` anchors (4096), ``c`` completion anchors (512),
``k`` joints (the character's skeleton).

Evaluation ground truth (``optional`` fields, ``datagen/eval/truth.py``): present only in the
shards of splits the manifest's ``[eval]`` asks for, each set only when its size is not 0 (the
shard's schema metadata records the sizes): ``s`` outer-surface samples (50000), ``u`` uniform
points in ``[-1, 1]^3`` (50000), ``m`` near-surface points (0: off). All on the **clean target
mesh in the same normalized frame**; signed distances are negative inside (generalized winding
number > 0.5), their magnitude the exact unsigned distance to the mesh.

Shards are byte-deterministic, so nothing measured at run time is stored: wrap seconds are
reported in the build summary and by the audit, not in the record.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import NamedTuple

import numpy as np


class FieldSpec(NamedTuple):
    """How one record field is typed: ``kind`` is "str", "int", "float", "array" (fixed shape,
    sizes from the pair parameters) or "joint" (first axis = the skeleton's k); ``shape`` uses
    the symbols n, a, c, k (and s, u, m). An ``optional`` field is a column only when the size
    of its first axis is not 0 (the evaluation ground truth); its record value is None then.
    ``per`` says what the value belongs to: "source" (the same for every target of a source,
    stored once per source), "pair" (one per target) or "derived" (not stored: computed from
    stored fields by the one function the builder uses, ``DERIVED``)."""

    kind: str
    dtype: str
    shape: tuple
    doc: str
    optional: bool = False
    per: str = "pair"


#: Every field, its type and meaning: declared once; ``shards/schema.py`` derives the Arrow
#: schema from it and ``validate`` checks against it.
FIELDS: dict[str, FieldSpec] = {
    "pair_id": FieldSpec("str", "str", (), "unique id: '<character>|<src motion>:<frame>|<tgt motion>:<frame>|<skinning>'"),
    "split": FieldSpec("str", "str", (), "split name (train, test, ...)", per="source"),
    "character": FieldSpec("str", "str", (), "character id (file name or procedural id)", per="source"),
    "source_motion": FieldSpec("str", "str", (), "source clip id, 'rest' for the bind pose", per="source"),
    "source_frame": FieldSpec("int", "int32", (), "source frame index, -1 for the bind pose", per="source"),
    "target_motion": FieldSpec("str", "str", (), "target clip id, 'rest' for the bind pose"),
    "target_frame": FieldSpec("int", "int32", (), "target frame index, -1 for the bind pose"),
    "skinning": FieldSpec("str", "str", (), "'lbs' or 'dqs'", per="source"),
    "source_points": FieldSpec("array", "float32", ("n", 6), "points + unit normals sampled on the wrapped source", per="source"),
    "source_bone": FieldSpec("array", "int32", ("n",), "joint of largest blended skin weight per source point", per="source"),
    "anchor_idx": FieldSpec("array", "int32", ("a",), "FPS order of anchors, indices into source_points", per="source"),
    "source_proj": FieldSpec("array", "float32", ("n", 3), "source points projected on their bone's cylinder", per="source"),
    "target_proj": FieldSpec("array", "float32", ("n", 3), "bone_rigid[source_bone] applied to source_proj (not stored: "
                             "geometry.cylinders.carry_projections of the stored arrays)", per="derived"),
    "target_anchors": FieldSpec("array", "float32", ("a", 3), "anchors carried to the target pose by skinning"),
    "target_points": FieldSpec("array", "float32", ("n", 6), "points + unit normals sampled on the clean target"),
    "completion_anchors": FieldSpec("array", "float32", ("c", 3), "FPS continuation over target_points from target_anchors"),
    "completion_dist": FieldSpec("array", "float32", ("c",), "distance of each completion anchor at selection (non-increasing)"),
    "bone_names": FieldSpec("joint", "str", ("k",), "joint names of the character", per="source"),
    "bone_parents": FieldSpec("joint", "int32", ("k",), "parent joint index, -1 for roots", per="source"),
    "source_bones": FieldSpec("joint", "float32", ("k", 6), "bone (head xyz, tail xyz) in the source pose", per="source"),
    "target_bones": FieldSpec("joint", "float32", ("k", 6), "bone (head xyz, tail xyz) in the target pose"),
    "bone_radius": FieldSpec("joint", "float32", ("k",), "cylinder radius per bone (0.25 x source bone length)", per="source"),
    "bone_rigid": FieldSpec("joint", "float32", ("k", 4, 4), "rigid motion per bone, source -> target, normalized frame"),
    "to_asset": FieldSpec("array", "float64", (4, 4), "normalized frame -> asset world coordinates (source pose)", per="source"),
    "wrap_faces": FieldSpec("int", "int32", (), "face count of the alpha wrap (0 when wrap is off)", per="source"),
    "eval_surface": FieldSpec("array", "float32", ("s", 6), "points + unit normals on the clean target's outer "
                              "surface (or all of it: schema metadata eval.surface_mode)", True),
    "eval_volume": FieldSpec("array", "float32", ("u", 3), "uniform points in [-1, 1]^3", True),
    "eval_sdf": FieldSpec("array", "float32", ("u",), "signed distance of eval_volume to the clean target "
                          "(negative inside: winding number > 0.5; magnitude: exact distance)", True),
    "eval_inside": FieldSpec("array", "bool", ("u",), "eval_sdf < 0", True),
    "eval_near": FieldSpec("array", "float32", ("m", 3), "surface samples as eval_surface plus Gaussian noise (first half "
                           "sigma 0.005, second half 0.05)", True),
    "eval_near_sdf": FieldSpec("array", "float32", ("m",), "signed distance of eval_near (as eval_sdf)", True),
    "eval_near_inside": FieldSpec("array", "bool", ("m",), "eval_near_sdf < 0", True),
}


@dataclass(slots=True, eq=False)
class PairRecord:
    """One (character, source pose, target pose) training pair; see ``FIELDS`` for each field."""

    pair_id: str
    split: str
    character: str
    source_motion: str
    source_frame: int
    target_motion: str
    target_frame: int
    skinning: str
    source_points: np.ndarray
    source_bone: np.ndarray
    anchor_idx: np.ndarray
    source_proj: np.ndarray
    target_proj: np.ndarray
    target_anchors: np.ndarray
    target_points: np.ndarray
    completion_anchors: np.ndarray
    completion_dist: np.ndarray
    bone_names: list
    bone_parents: np.ndarray
    source_bones: np.ndarray
    target_bones: np.ndarray
    bone_radius: np.ndarray
    bone_rigid: np.ndarray
    to_asset: np.ndarray
    wrap_faces: int
    eval_surface: np.ndarray | None = None
    eval_volume: np.ndarray | None = None
    eval_sdf: np.ndarray | None = None
    eval_inside: np.ndarray | None = None
    eval_near: np.ndarray | None = None
    eval_near_sdf: np.ndarray | None = None
    eval_near_inside: np.ndarray | None = None

    def as_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


assert list(FIELDS) == [f.name for f in fields(PairRecord)], "FIELDS and PairRecord disagree"
