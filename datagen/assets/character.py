"""The in-memory rigged character every reader produces.

Coordinate frame: everything is in the asset's **world space at the bind pose** (glTF: scene
world space, Y up, file units; FBX: converted to meters and Y up at load). Skinning with
``bind_global`` as the joint transforms returns ``vertices`` unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(slots=True, eq=False)
class Character:
    """A rigged character: mesh, skeleton, inverse binds and skin weights.

    Attributes
    ----------
    name : str
      Display name (the file stem).
    vertices : (v, 3) float64
      Rest (bind-pose) vertices in world space. glTF order: skinned mesh nodes in node-index
      order, their primitives in order, vertices in POSITION accessor order; then meshes bound
      rigidly to a joint node.
    faces : (f, 3) int32
      Triangles into ``vertices``.
    joint_names : list[str], length k
      Unique joint names (glTF: node name, or ``#<node index>`` when unnamed or duplicated).
    parents : (k,) int32
      Parent joint index, -1 for roots; topologically ordered (parents before children, root
      first).
    bind_global : (k, 4, 4) float64
      World transforms of the joints at the bind pose.
    inverse_bind : (k, 4, 4) float64
      Inverse bind matrices in the same world frame: ``bind_global[j] @ inverse_bind[j] == I``.
    skin_joints : (v, n) int32
      Dense top-n influences per vertex (unused slots point at joint 0 with weight 0).
    skin_weights : (v, n) float64
      Influence weights, rows sum to 1.
    rest_translation, rest_rotation, rest_scale : (k, 3), (k, 4) wxyz, (k, 3) float64
      Scene-graph rest local TRS of each joint node (glTF node TRS / decomposed matrix). Pose
      files (``../shared/oracle``) apply rotations on top of these.
    base : (k, 4, 4) float64
      World transform of each joint's scene-graph parent node at rest; FK uses it for roots
      (armature node transforms: scale, axis change).
    joint_nodes : (k,) int64
      Source node index of each joint (glTF node index; FBX element id), for ``#<index>`` names.
    unit_meters : float
      Meters per world unit (glTF: 1.0; the file's own unit otherwise).
    up_axis : str
      World up axis, "+Y" for every reader here.
    source : str
      Path of the file it was loaded from.
    sha256 : str
      Hex digest of that file's bytes.
    report : dict
      Load report: counters for every hygiene fix (normalized rows, rows off by more than 1 %,
      zero rows filled from the nearest weighted vertex, NaN / inf / negative weights dropped,
      ...: ``weights_*``, ``assets/weights.py``), naming convention detected. ``weight_repairs``
      gives the skin repairs in three numbers.
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    joint_names: list[str]
    parents: np.ndarray
    bind_global: np.ndarray
    inverse_bind: np.ndarray
    skin_joints: np.ndarray
    skin_weights: np.ndarray
    rest_translation: np.ndarray
    rest_rotation: np.ndarray
    rest_scale: np.ndarray
    base: np.ndarray
    joint_nodes: np.ndarray
    unit_meters: float = 1.0
    up_axis: str = "+Y"
    source: str = ""
    sha256: str = ""
    report: dict = field(default_factory=dict)

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def weight_repairs(self) -> dict[str, int]:
        """The skin repairs of the load (from ``report``, 0 where a reader reported none):
        ``entries_dropped`` (NaN, inf or negative weights set to 0), ``rows_renormalized`` (rows
        that lost one and were normalized from what was left), ``rows_filled`` (rows with no
        weight left, or none in the file, that took their nearest weighted vertex's row)."""
        r = self.report
        return {"entries_dropped": int(r.get("weights_entries_dropped", 0)),
                "rows_renormalized": int(r.get("weights_rows_renormalized", 0)),
                "rows_filled": int(r.get("weights_rows_zero_filled", 0))}

    def joint_index(self, name: str) -> int:
        """Index of joint ``name``; ``KeyError`` naming the character otherwise."""
        try:
            return self.joint_names.index(name)
        except ValueError:
            raise KeyError(f"{self.name}: no joint named {name!r}") from None
