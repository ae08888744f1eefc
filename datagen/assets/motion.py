"""The in-memory motion clip (BVH or retargeted) and the pose type that drives a character."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(slots=True, eq=False)
class Motion:
    """A skeletal motion clip in the clip's own units and frame.

    Attributes
    ----------
    name : str
      Display name (the file stem).
    joint_names : list[str], length k
      Joint names as in the file (End Sites excluded).
    parents : (k,) int32
      Parent index, -1 for the root(s); topologically ordered.
    offsets : (k, 3) float64
      Rest local translation of each joint (BVH OFFSET).
    rotations : (t, k, 4) float64
      Local joint rotation per frame, unit quaternion w first.
    translations : (t, k, 3) float64
      Local joint translation per frame: the OFFSET, replaced by the position channels for
      every joint that has them (not only the root).
    frame_time : float
      Seconds per frame.
    channels : list[tuple[str, ...]], length k
      Channel names per joint in file order (e.g. ``("Xposition", ..., "Zrotation", ...)``).
    end_sites : dict[int, (3,) float64]
      End Site offsets keyed by their parent joint index.
    source : str
    sha256 : str
    """

    name: str
    joint_names: list[str]
    parents: np.ndarray
    offsets: np.ndarray
    rotations: np.ndarray
    translations: np.ndarray
    frame_time: float
    channels: list[tuple[str, ...]] = field(default_factory=list)
    end_sites: dict = field(default_factory=dict)
    source: str = ""
    sha256: str = ""

    @property
    def n_frames(self) -> int:
        return int(self.rotations.shape[0])

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)


@dataclass(slots=True, eq=False)
class Pose:
    """Poses of one character, batched: what skinning consumes.

    Attributes
    ----------
    rotations : (p, k, 4) float64
      Local rotation of each character joint, unit quaternion w first, applied on top of the
      joint's **bind-pose** local rotation (identity = bind pose).
    root_translation : (p, 3) float64
      World-space offset added to the root joint's translation (zeros = in place).
    local : (p, k, 4, 4) float64 or None
      The joints' local transforms the rotations apply to (relative to the parent joint's
      posed world transform; roots to ``Character.base``), in place of the bind-pose locals:
      a character's own animation clip (``clips.clip_pose``). None = the bind pose.
    """

    rotations: np.ndarray
    root_translation: np.ndarray
    local: np.ndarray | None = None

    @property
    def n_poses(self) -> int:
        return int(self.rotations.shape[0])
