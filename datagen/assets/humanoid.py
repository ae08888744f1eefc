"""Humanoid joints from a skeleton's tree and rest geometry, without joint names.

``find_humanoid(parents, positions, up, active, skin)`` labels joints with the canonical vocabulary
of ``skeleton_maps`` (``hips``, ``chest``, ``l_forearm``, ``r_index2`` ...) from the shape of
the skeleton alone, or says why the skeleton is not an upright humanoid:

1. **Hips**: the two lowest leaves (toes, ankles) that lie in different branches and well below
   the joint where those branches meet; that joint, or the nearest joint above it with a
   branch going up (a pelvis that holds both legs), is the hips.
2. **Spine to head**: the path from the hips to the highest leaf of the up branch (the longest
   upward chain). The spine must stand within ``MAX_SPINE_LEAN_DEG`` of ``up``.
3. **Arms**: the two branches leaving that path with the longest reach; the chest is where they
   leave it, the joints between the hips and the chest are ``spine``, ``spine1``, those between
   the chest and the head ``neck``, ``neck1``. The head is the top leaf, or its parent when the
   top leaf has siblings (eyes, jaw, a head-top end).
4. **Hands** are the outermost joints of the arm chains where finger chains branch (the chain's
   end when none do); **ankles** the first leg joints near the ground. Between the chain's
   start and its hand (ankle), the upper arm / thigh and the elbow / knee are the pair of joints
   that splits it into two straight, equally long bones (each twist joint inside a bone keeps
   it straight; a clavicle or a pelvis bone bends it or unbalances it). The joint before the
   upper arm is the clavicle, the one before the thigh the ``hip`` (CMU ``LHipJoint``), the
   joints after the ankle the toe and the toe end. In an arm chain without finger chains (whose
   end may be a hand, or an elbow), the upper arm is a joint at least as far from the spine as
   the thighs are (``SHOULDER_OUT``; a clavicle starts nearer), and a chain whose joints from
   there on cannot make two bones ends at the elbow (a rig without a hand joint: upper arm and
   forearm placed, the hand not); a leg chain without an ankle ends at the knee.
5. **Fingers**: each chain leaving the hand; the thumb is the one that leaves at the widest
   angle from the forearm, the others are index, middle, ring, pinky from the thumb's side (as
   many as there are: a three-finger gripper is thumb, index, middle). A hand with one chain or
   none places no finger; each side on its own.
6. **Left and right** from the facing: forward is the side the toes point to (the eyes and the
   knees' bend vote too, for feet without toes; when those say nothing, the feet's skin, which
   reaches forward of the ankles, ``skin``), left is ``up x forward``.

Everything is relative to the skeleton's height, so units do not matter. Leaves of joints that
deform nothing can be left out with ``active`` (a character's unweighted end joints such as
Mixamo's ``HeadTop_End``).

Partial humanoids are mapped as far as they go: no neck, one or two spine joints, an extra root
above the hips, arms of two joints, fingers on one side only. What is not placed is listed in
``missing`` (core joints) and left to the caller (retargeting keeps unplaced joints at their rest
rotation).

Limits: the rest must stand (T-pose, A-pose; not sitting, not arms above the head); a head-top
end joint that counts (weighted, or in a clip) and has no siblings is read as the head (its
parent as ``neck1``); quadrupeds, props and single chains are refused, never half mapped; an
arm without finger chains on a rig whose shoulder joints lie nearer the spine than its thigh
joints would be read from its first joint beyond that distance.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import combinations
from typing import NamedTuple

import numpy as np

from ..constants import EPS_LENGTH

SIDES = ("l", "r")
FINGERS = ("thumb", "index", "middle", "ring", "pinky")
# Joints a skeleton's names must identify for the names alone to be trusted (else the shape
# fills in), and the joints ``missing`` reports.
CORE = ("hips", "chest", "head") + tuple(f"{s}_{j}" for s in SIDES for j in (
    "upperarm", "forearm", "hand", "thigh", "shin", "foot"))
# Labels that belong together: the shape's labels of a group are used only where they agree
# with every name label of that group (see retarget.humanoid_labels).
GROUPS = {"trunk": ("hips", "spine", "spine1", "chest", "neck", "neck1", "head")}
for _s in SIDES:
    GROUPS[f"{_s}_arm"] = tuple(f"{_s}_{j}" for j in ("clavicle", "upperarm", "forearm", "hand")) + tuple(
        f"{_s}_{f}{i}" for f in FINGERS for i in range(1, 5))
    GROUPS[f"{_s}_leg"] = tuple(f"{_s}_{j}" for j in ("hip", "thigh", "shin", "foot", "toe", "toe_end"))

MIN_JOINTS = 9               # hips, chest, head, two arms and two legs of two bones
LOWEST_LEAVES = 24           # leaf pairs looked at for the feet: the lowest this many leaves
MIN_LEG_DROP = 0.25          # the hips lie this fraction of the height above both feet
MIN_SPINE_RISE = 0.25        # the up branch rises this fraction of the hips' height above them
PELVIS_HOPS = 3              # joints walked up from where the legs meet to find the spine
MAX_SPINE_LEAN_DEG = 45.0    # hips -> head against the up axis
MIN_ARM_REACH = 0.12         # an arm reaches this fraction of the height from the spine
HAND_MIN_FRACTION = 0.5      # finger chains branch beyond this fraction of the arm's length
ANKLE_HEIGHT = 0.15          # ankles lie within this fraction of the hips' height above the ground
BEND_WEIGHT = 2.0            # limb split score: imbalance + BEND_WEIGHT * bend
MIN_FACING = 0.01            # facing evidence below this fraction of the height: left/right unknown
# an upper arm lies this many times the thighs' distance from the spine, or more (shared rigs and
# clips: upper arms 1.26 .. 2.2 times, clavicles 0.07 .. 0.76 times)
SHOULDER_OUT = 1.0
ZERO_BONE = 1e-3             # a bone shorter than this fraction of the height has no direction


class Skeleton(NamedTuple):
    """The arguments of ``find_humanoid`` for one rest pose: parents (k,) int, positions (k, 3)
    float64, up (3,) float64 or None (+Y), active (k,) bool or None (all), skin (k, 3) float64
    or None (the centre of the mesh each joint moves, NaN where none; a character's)."""

    parents: np.ndarray
    positions: np.ndarray
    up: np.ndarray | None = None
    active: np.ndarray | None = None
    skin: np.ndarray | None = None


@dataclass
class Humanoid:
    """What ``find_humanoid`` found.

    labels : {canonical name: joint index}; empty when refused.
    missing : canonical names of ``CORE`` that were not placed (every one when refused).
    reason : None, or why the skeleton is not an upright humanoid (then labels is empty).
    """

    labels: dict[str, int] = field(default_factory=dict)
    missing: tuple[str, ...] = ()
    reason: str | None = None


class _Refused(Exception):
    """The skeleton is not an upright humanoid; the message says why."""


def find_humanoid(parents: np.ndarray, positions: np.ndarray, up: np.ndarray | None = None,
                  active: np.ndarray | None = None, skin: np.ndarray | None = None,
                  names: list[str] | None = None) -> Humanoid:
    """Label the humanoid joints of a skeleton from its tree and rest geometry.

    parents : (k,) int, -1 for roots, topologically ordered (parents before children).
    positions : (k, 3) float64 rest-pose joint world positions.
    up : (3,) float64 the world up axis (default +Y).
    active : (k,) bool, joints that count as leaves and chain ends (default all); branching is
      read from the whole tree.
    skin : (k, 3) float64, the centre of the rest mesh each joint moves (NaN where none), or
      None; read only for the facing of a skeleton whose joints do not show it.
    names : k joint names, only to name joints in ``reason`` (default ``#<index>``).
    Returns a ``Humanoid``; a skeleton that is not an upright humanoid comes back with
    ``reason`` set and no labels, never with a guess. A partial humanoid comes back with what
    it has (``missing`` lists the core joints it lacks).
    """
    parents = np.asarray(parents, dtype=np.int64)
    pos = np.asarray(positions, dtype=np.float64)
    k = len(parents)
    if pos.shape != (k, 3):
        raise ValueError(f"positions must be ({k}, 3), got {pos.shape}")
    if np.any((parents >= np.arange(k)) | (parents < -1)):
        raise ValueError("parents must be topologically ordered (-1 <= parents[j] < j)")
    up = np.array([0.0, 1.0, 0.0]) if up is None else np.asarray(up, dtype=np.float64)
    up = up / max(float(np.linalg.norm(up)), EPS_LENGTH)
    active = np.ones(k, dtype=bool) if active is None else np.asarray(active, dtype=bool)
    if skin is not None:
        skin = np.asarray(skin, dtype=np.float64)
        if skin.shape != (k, 3):
            raise ValueError(f"skin must be ({k}, 3), got {skin.shape}")
    try:
        labels = _Finder(parents, pos, up, active, names, skin).run()
    except _Refused as e:
        return Humanoid({}, CORE, str(e))
    return Humanoid(labels, tuple(c for c in CORE if c not in labels), None)


class _Finder:
    def __init__(self, parents, pos, up, active, names, skin=None):
        self.parents, self.pos, self.up, self.skin = parents, pos, up, skin
        self.names = list(names) if names is not None else [f"#{j}" for j in range(len(parents))]
        k = len(parents)
        self.kids: list[list[int]] = [[] for _ in range(k)]
        for j, p in enumerate(parents):
            if p >= 0:
                self.kids[p].append(j)
        # active: the joint or one of its descendants is active (children come after parents)
        live = active.copy()
        for j in range(k - 1, -1, -1):
            if live[j] and parents[j] >= 0:
                live[parents[j]] = True
        self.live = live
        self.depth = np.zeros(k, dtype=np.int64)
        for j in range(k):
            if parents[j] >= 0:
                self.depth[j] = self.depth[parents[j]] + 1
        self.h = pos @ up  # (k,) heights
        n_live = int(live.sum())
        if n_live < MIN_JOINTS:
            raise _Refused(f"it has {n_live} joint{'s' * (n_live != 1)}; a humanoid needs at least {MIN_JOINTS}")
        self.ground = float(self.h[live].min())
        self.height = float(self.h[live].max()) - self.ground
        if self.height <= EPS_LENGTH:
            raise _Refused("its joints span no height along the up axis")
        self.leaves = [j for j in range(k) if live[j] and not any(live[c] for c in self.kids[j])]
        self.top = np.where(live, self.h, -np.inf)  # (k,) highest live height in each subtree
        for j in range(k - 1, 0, -1):
            if parents[j] >= 0:
                self.top[parents[j]] = max(self.top[parents[j]], self.top[j])

    # --- tree helpers ---------------------------------------------------------------------
    def path(self, a: int, b: int) -> list[int]:
        """Joints from ancestor ``a`` (excluded) down to ``b`` (included)."""
        out = []
        while b != a:
            out.append(b)
            b = int(self.parents[b])
        return out[::-1]

    def lca(self, a: int, b: int) -> int:
        while self.depth[a] > self.depth[b]:
            a = int(self.parents[a])
        while self.depth[b] > self.depth[a]:
            b = int(self.parents[b])
        while a != b:
            a, b = int(self.parents[a]), int(self.parents[b])
        return a

    def below(self, j: int, a: int) -> bool:
        """True when ``j`` is ``a`` or one of its descendants."""
        while j >= 0 and self.depth[j] >= self.depth[a]:
            if j == a:
                return True
            j = int(self.parents[j])
        return False

    def subtree(self, j: int) -> list[int]:
        out, stack = [], [j]
        while stack:
            c = stack.pop()
            out.append(c)
            stack.extend(self.kids[c])
        return out

    def horizontal(self, v: np.ndarray) -> np.ndarray:
        return v - (v @ self.up) * self.up

    def off_axis(self, j: int, origin: int, axis: np.ndarray) -> float:
        """Distance of joint ``j`` from the line through joint ``origin`` along unit ``axis``."""
        v = self.pos[j] - self.pos[origin]
        return float(np.linalg.norm(v - (v @ axis) * axis))

    # --- the steps ------------------------------------------------------------------------
    def run(self) -> dict[str, int]:
        hips, feet = self.find_hips()
        spine = self.find_spine(hips, feet)
        lean = np.degrees(np.arccos(np.clip(_unit(self.pos[spine[-1]] - self.pos[hips]) @ self.up, -1, 1)))
        if lean > MAX_SPINE_LEAN_DEG:
            raise _Refused(f"its spine ({self.names[hips]} to {self.names[spine[-1]]}) leans {lean:.0f} degrees "
                           f"from the up axis; an upright humanoid leans at most {MAX_SPINE_LEAN_DEG:.0f}")
        arms = self.find_arms(spine)
        labels: dict[str, int] = {"hips": hips}
        labels |= self.trunk_labels(spine, arms)
        split = self.lca(*feet)
        legs = [self.leg(self.path(split, f)) for f in feet]
        axis = _unit(self.pos[labels["head"]] - self.pos[hips])
        shoulder = SHOULDER_OUT * min(self.off_axis(leg["thigh"], hips, axis) for leg in legs)
        arm_chains = [self.arm(chest_branch, lambda j: self.off_axis(j, hips, axis) >= shoulder)
                      for chest_branch in arms]
        left = self.left_axis(legs, labels)
        legs.sort(key=lambda leg: -float(self.pos[leg["thigh"]] @ left))
        arm_chains.sort(key=lambda arm: -float(self.pos[arm.get("hand", arm["forearm"])] @ left))
        chest = labels["chest"]
        sides = [float((self.pos[a.get("hand", a["forearm"])] - self.pos[chest]) @ left) for a in arm_chains]
        if not (sides[0] > 0 > sides[1]):
            raise _Refused("its two arm chains do not lie on either side of the spine")
        for s, leg, arm in zip(SIDES, legs, arm_chains):
            labels |= {f"{s}_{name}": j for name, j in leg.items()}
            labels |= {f"{s}_{name}": j for name, j in arm.items()}
            labels |= {f"{s}_{name}": j for name, j in self.fingers(arm).items()}
        return labels

    def find_hips(self) -> tuple[int, tuple[int, int]]:
        """The hips and the two foot leaves."""
        lowest = sorted(self.leaves, key=lambda j: (self.h[j], j))[:LOWEST_LEAVES]
        pairs = sorted(combinations(lowest, 2), key=lambda ab: (max(self.h[ab[0]], self.h[ab[1]]), ab))
        for a, b in pairs:
            c = self.lca(a, b)
            if self.h[c] - max(self.h[a], self.h[b]) < MIN_LEG_DROP * self.height:
                continue  # two toes of one foot
            hips = c
            for _ in range(PELVIS_HOPS + 1):
                if self.up_branch(hips, (a, b)) is not None:
                    return hips, (a, b)
                hips = int(self.parents[hips])
                if hips < 0 or abs(self.h[hips] - self.h[c]) > MIN_LEG_DROP * self.height:
                    break
        raise _Refused("no joint has two leg chains reaching down to the ground and a spine going up")

    def up_branch(self, j: int, feet: tuple[int, int]) -> int | None:
        """The child of ``j`` (not holding a foot) that rises highest, if it rises enough."""
        best, rise = None, MIN_SPINE_RISE * (self.h[j] - self.ground)
        for c in self.kids[j]:
            if self.live[c] and not any(self.below(f, c) for f in feet) and self.top[c] - self.h[j] > rise:
                best, rise = c, self.top[c] - self.h[j]
        return best

    def find_spine(self, hips: int, feet: tuple[int, int]) -> list[int]:
        """The path from the hips (excluded) up to the highest leaf of the up branch."""
        branch = self.up_branch(hips, feet)
        leaves = set(self.leaves)
        top = max((x for x in self.subtree(branch) if x in leaves), key=lambda x: (self.h[x], -x))
        return [branch] + self.path(branch, top)

    def find_arms(self, spine: list[int]) -> list[int]:
        """The two branches leaving the spine below its top with the longest reach."""
        on_spine = set(spine)
        reach: list[tuple[float, int]] = []
        for s in spine[:-1]:
            for c in self.kids[s]:
                if c in on_spine or not self.live[c]:
                    continue
                r = max(float(np.linalg.norm(self.pos[x] - self.pos[s])) for x in self.subtree(c) if self.live[x])
                reach.append((r, c))
        reach.sort(reverse=True)
        arms = [c for r, c in reach[:2] if r >= MIN_ARM_REACH * self.height]
        if len(arms) < 2:
            raise _Refused("fewer than two arm chains leave its spine between the hips and the head")
        return arms

    def trunk_labels(self, spine: list[int], arms: list[int]) -> dict[str, int]:
        attach = [spine.index(int(self.parents[a])) for a in arms]
        ci = min(attach)  # the chest: where the (lower) arm leaves the spine
        top = spine[-1]
        p = int(self.parents[top])
        head_i = len(spine) - 1
        if p != spine[ci] and sum(self.live[c] for c in self.kids[p]) >= 2:
            head_i -= 1  # the top leaf is an end beside eyes / jaw
        if head_i <= ci:
            raise _Refused("its spine has no joint above the arms for the head")
        out = {"chest": spine[ci], "head": spine[head_i]}
        for name, j in zip(("spine", "spine1"), spine[:ci]):
            out[name] = j
        for name, j in zip(("neck", "neck1"), spine[ci + 1:head_i]):
            out[name] = j
        return out

    def split_limb(self, chain: list[int], end: int, first: int = 0) -> tuple[int, int] | None:
        """Indices (u, f) into ``chain`` with first <= u < f < end splitting chain[u] ..
        chain[end] into two straight bones of equal length: the smallest imbalance +
        BEND_WEIGHT * bend."""
        p = self.pos[chain]
        best, score = None, np.inf
        for u in range(first, end - 1):
            for f in range(u + 1, end):
                l1, l2 = np.linalg.norm(p[f] - p[u]), np.linalg.norm(p[end] - p[f])
                if min(l1, l2) <= ZERO_BONE * self.height:
                    continue
                s = abs(l1 - l2) / (l1 + l2) + BEND_WEIGHT * max(_bend(p[u:f + 1]), _bend(p[f:end + 1]))
                if s < score - 1e-12:
                    best, score = (u, f), s
        return best

    def leg(self, chain: list[int]) -> dict[str, int]:
        """Leg labels along the chain from where the legs split down to the foot leaf."""
        h0 = self.h[int(self.parents[chain[0]])] - self.ground
        ankle = next((i for i, j in enumerate(chain) if i >= 2 and self.h[j] - self.ground <= ANKLE_HEIGHT * h0), None)
        end = ankle if ankle is not None else len(chain) - 1
        uf = self.split_limb(chain, end)
        if uf is None:
            if ankle is not None or end < 1:
                raise _Refused("a leg chain has no joint for the knee")
            uf = (end - 1, end)  # no foot: the chain ends at the knee
        u, f = uf
        out = {"thigh": chain[u], "shin": chain[f]}
        if u >= 1:
            out["hip"] = chain[u - 1]
        if ankle is not None:
            out["foot"] = chain[ankle]
            for name, j in zip(("toe", "toe_end"), chain[ankle + 1:]):
                out[name] = j
        return out

    def arm(self, root: int, out_at_shoulder=lambda j: True) -> dict[str, int]:
        """Arm labels along the chain from ``root`` (the branch leaving the spine) to the hand,
        or to the elbow when no hand joint is left beyond two bones. ``out_at_shoulder(j)``: the
        joint lies as far from the spine as an upper arm does (joints before the first such one
        are clavicles)."""
        base = self.pos[int(self.parents[root])]
        tip = max((x for x in self.subtree(root) if self.live[x]),
                  key=lambda x: (float(np.linalg.norm(self.pos[x] - base)), -x))
        chain = [root] + self.path(root, tip)
        arc = np.cumsum(np.linalg.norm(np.diff(np.vstack([base, self.pos[chain]]), axis=0), axis=1))  # (m,)
        hand = None  # where finger chains branch
        for i in range(len(chain) - 2, -1, -1):
            if len(self.kids[chain[i]]) >= 2 and arc[i] >= HAND_MIN_FRACTION * arc[-1]:
                hand = i
                break
        end = len(chain) - 1 if hand is None else hand
        uf = anyhow = self.split_limb(chain, end)
        if hand is None:  # the chain's end is a hand, or (no hand joint) an elbow
            first = next((i for i, j in enumerate(chain) if out_at_shoulder(j)), 0)  # the first upper arm candidate
            uf = self.split_limb(chain, end, first) if first else uf
            if uf is None and end - 1 >= first and self.bone_ok(chain[end - 1], chain[end]):
                uf, end = (end - 1, end), None  # it ends at the elbow: upper arm and forearm, no hand
            uf = uf or anyhow  # no two bones beyond the shoulder, nor an elbow end: as the bones say
        if uf is None:
            raise _Refused("an arm chain has no joint for the elbow")
        u, f = uf
        out = {"upperarm": chain[u], "forearm": chain[f]} | ({} if end is None else {"hand": chain[end]})
        if u >= 1:
            out["clavicle"] = chain[u - 1]
        return out

    def bone_ok(self, a: int, b: int) -> bool:
        """The bone from joint ``a`` to ``b`` has a length (more than ``ZERO_BONE`` of the height)."""
        return float(np.linalg.norm(self.pos[b] - self.pos[a])) > ZERO_BONE * self.height

    def left_axis(self, legs: list[dict[str, int]], labels: dict[str, int]) -> np.ndarray:
        """Unit vector to the character's left: ``up x forward``, forward voted by the toes,
        the head's front joints and the knees' bend."""
        lateral = self.horizontal(self.pos[legs[0]["thigh"]] - self.pos[legs[1]["thigh"]])
        if np.linalg.norm(lateral) <= ZERO_BONE * self.height:
            raise _Refused("its two thighs sit at one place: no side to side axis")
        normal = _unit(np.cross(lateral, self.up))  # forward or backward
        votes = 0.0
        for leg in legs:
            if "foot" in leg and "toe" in leg:
                end = leg.get("toe_end", leg["toe"])
                votes += float(self.horizontal(self.pos[end] - self.pos[leg["foot"]]) @ normal)
            if "foot" in leg:
                a, b, knee = self.pos[leg["thigh"]], self.pos[leg["foot"]], self.pos[leg["shin"]]
                d = _unit(b - a)
                votes += float(self.horizontal(knee - a - ((knee - a) @ d) * d) @ normal)
        head = labels["head"]
        front = [c for c in self.kids[head] if self.live[c]]
        if front:
            votes += float(self.horizontal(self.pos[front].mean(axis=0) - self.pos[head]) @ normal)
        if abs(votes) < MIN_FACING * self.height and self.skin is not None:
            for leg in legs:  # no toe joints, straight knees: the feet's mesh reaches forward
                foot = leg.get("foot")
                if foot is not None and leg.get("toe") is None and np.isfinite(self.skin[foot]).all():
                    votes += float(self.horizontal(self.skin[foot] - self.pos[foot]) @ normal)
        if abs(votes) < MIN_FACING * self.height:
            raise _Refused("it does not show which way it faces (no toes, no forward joints on the head, "
                           "straight knees, no foot mesh reaching forward), so left and right are unknown")
        forward = normal if votes > 0 else -normal
        return np.cross(self.up, forward)

    def fingers(self, arm: dict[str, int]) -> dict[str, int]:
        """Finger labels of one hand; {} when the hand has fewer than two chains or the arm
        no hand."""
        if "hand" not in arm:
            return {}
        hand = arm["hand"]
        ph = self.pos[hand]
        axis = _unit(ph - self.pos[arm["forearm"]])
        chains = []
        for c in self.kids[hand]:
            if not self.live[c]:
                continue
            chain = [c]
            while self.kids[chain[-1]]:  # through end joints too (Mixamo's unweighted Index4)
                chain.append(max(self.kids[chain[-1]], key=lambda x: (len(self.subtree(x)), -x)))
            while chain and np.linalg.norm(self.pos[chain[0]] - ph) <= ZERO_BONE * self.height:
                chain = chain[1:]  # a finger base at the wrist (CMU LeftFingerBase)
            if chain and np.linalg.norm(self.pos[chain[-1]] - ph) > ZERO_BONE * self.height:
                chains.append(chain)
        if len(chains) < 2:
            return {}
        dirs = np.stack([_unit(self.pos[ch[-1]] - ph) for ch in chains])  # (n, 3) hand -> tip
        angle = np.degrees(np.arccos(np.clip(dirs @ axis, -1, 1)))
        t = int(np.argmax(angle))
        side = dirs[t] - (dirs[t] @ axis) * axis  # toward the thumb, across the palm
        others = sorted((i for i in range(len(chains)) if i != t), key=lambda i: -float(dirs[i] @ side))
        out = {}
        for name, i in zip(FINGERS, [t] + others):
            for n, j in enumerate(chains[i][:4], start=1):
                out[f"{name}{n}"] = j
        return out


def _unit(v: np.ndarray) -> np.ndarray:
    return v / max(float(np.linalg.norm(v)), EPS_LENGTH)


def _bend(p: np.ndarray) -> float:
    """p : (m, 3) a chain's positions -> the largest distance of its inner joints from the
    segment p[0] -> p[-1], over the segment's length (0 for a straight chain)."""
    if len(p) < 3:
        return 0.0
    d = p[-1] - p[0]
    n = float(np.linalg.norm(d))
    if n <= EPS_LENGTH:
        return np.inf
    d = d / n
    rel = p[1:-1] - p[0]  # (m - 2, 3)
    perp = rel - np.outer(rel @ d, d)
    return float(np.linalg.norm(perp, axis=1).max() / n)
