"""Procedural rigged humanoids and BVH clips on the same skeleton: the project's embedded default.

``generate_character(seed)`` builds one :class:`~datagen.assets.character.Character` (a Mixamo
skeleton, a watertight mesh and smooth skin weights); ``write_character(path, seed)`` writes it
as a GLB that the regular loader reads; ``generate_motions(character)`` builds BVH clips on the
same skeleton; ``cmd_assets`` is ``datagen assets --out DIR --characters N --seed S``.

Conventions
-----------
* World frame: Y up, meters, the character faces +Z (Mixamo), its left is +X, feet on y = 0.
* Skeleton: Mixamo joint names with the ``mixamorig:`` prefix, 3 segments per finger plus a
  ``*4`` fingertip end joint, ``HeadTop_End`` and ``*Toe_End`` end joints (65 joints). End
  joints carry no skin weight; they only give the last bones a tail.
* Joint frames at rest: **every joint's rest local rotation is the identity** and its rest
  local translation is the offset from its parent, so the rest global transforms are pure
  translations and ``inverse_bind[j] = translate(-head_j)``. A bone points along its child's
  local offset. Joint world positions are quantized to multiples of 2^-20 m so that offsets,
  node translations and float32 inverse bind matrices are all exact.
* Rest pose: A-pose, upper arms 65-75 deg below horizontal, forearms a little steeper; the
  shoulder joint's x is placed by bisection so that the arm (upper arm beyond 50 % of its
  length, and the forearm) is 0.4-0.7 % of the height from the hard union of the trunk
  primitives (an upper bound of the gap to the smooth surface). The armpit closes at about
  half the upper arm; below it arm and torso are separate surfaces 1-2 % of the height apart,
  so a 2 % alpha wrap fuses them. Legs slightly apart (3-5 deg).
* Hands: palm faces the thigh (medial), fingers run along the hand axis, thumb in front (+Z)
  on the palm side. The hand frame is derivable from the joints alone (:func:`hand_frame`)::

      axis    a = normalize(Middle1 - Hand)                         (wrist -> knuckles)
      lateral l = normalize(Index1 - Pinky1) made orthogonal to a   (toward the thumb side)
      palm    n = s * normalize(a x l), s = +1 for Left, -1 for Right

  ``n`` points from the hand joint toward the palm side (for the left hand, toward -X at
  rest); the thumb's first joint lies on that side of the (a, l) plane. Finger flexion bends
  a fingertip toward ``n``: a flexion by angle ``+t`` is a rotation by ``t`` about
  ``f x n`` where ``f`` is the finger segment's direction (:func:`finger_flexion_axes`).
* Mesh: smooth union (polynomial smooth-min) of tapered capsules ("round cones") and a
  rounded box for each palm, polygonized with libigl's marching cubes on two grids: the body
  at ``GRID_BODY`` x height and each hand (palm, wrist stub, fingers) at ``GRID_HAND`` x
  height; the three closed pieces are fused with a manifold3d boolean union, so the result
  is one watertight, 2-manifold, outward-oriented mesh (checked).
* Skin weights: every surface vertex is owned by the primitive whose surface is nearest; the
  owner's *region* lists the bones allowed to influence it (so an arm resting near the torso
  never takes torso weights, and fingers only take their own finger's joints). Within the
  region a bone's weight is ``1 / (d + eps)^4`` with ``d`` the distance to its bone segment
  (head -> tail); the weights are then diffused ``WEIGHT_SMOOTH_ITERS`` times over the mesh
  edges (which never cross a gap), cut to the top 4 and renormalized.
"""

from __future__ import annotations

import argparse
import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from ..geometry.manifold import to_manifold
from ..geometry.sampling import vertex_normals
from .character import Character
from .motion import Motion
from .weights import top_n

# --- module constants (procedural defaults; not shared tolerances) -----------------------------
PREFIX = "mixamorig:"
GRID_BODY = 0.0062       # body marching-cubes spacing, fraction of the height
GRID_HAND = 0.0021       # hand marching-cubes spacing, fraction of the height
SIMPLIFY_TOL = 0.0006    # manifold3d simplification tolerance, fraction of the height
QUANTUM = 2.0 ** -20     # joint positions are multiples of this (meters), exact in float32
WEIGHT_SMOOTH_ITERS = 6  # mesh-Laplacian diffusion steps on the skin weights
N_INFLUENCES = 4         # influences per vertex written to JOINTS_0 / WEIGHTS_0
FPS = 30.0               # frame rate of the generated clips

FINGERS = ("Thumb", "Index", "Middle", "Ring", "Pinky")
SIDES = ("Left", "Right")


# ================================================================================================
# skeleton
# ================================================================================================

def mixamo_skeleton() -> tuple[list[str], np.ndarray]:
    """Joint names (``mixamorig:`` prefixed, depth-first Mixamo order) and parents (k,) int32."""
    names: list[str] = []
    parents: list[int] = []

    def add(name: str, parent: str | None) -> None:
        names.append(PREFIX + name)
        parents.append(-1 if parent is None else names.index(PREFIX + parent))

    add("Hips", None)
    for a, b in (("Spine", "Hips"), ("Spine1", "Spine"), ("Spine2", "Spine1"), ("Neck", "Spine2"),
                 ("Head", "Neck"), ("HeadTop_End", "Head")):
        add(a, b)
    for side in SIDES:
        add(f"{side}Shoulder", "Spine2")
        add(f"{side}Arm", f"{side}Shoulder")
        add(f"{side}ForeArm", f"{side}Arm")
        add(f"{side}Hand", f"{side}ForeArm")
        for f in FINGERS:
            parent = f"{side}Hand"
            for s in range(1, 5):
                add(f"{side}Hand{f}{s}", parent)
                parent = f"{side}Hand{f}{s}"
    for side in SIDES:
        add(f"{side}UpLeg", "Hips")
        add(f"{side}Leg", f"{side}UpLeg")
        add(f"{side}Foot", f"{side}Leg")
        add(f"{side}ToeBase", f"{side}Foot")
        add(f"{side}Toe_End", f"{side}ToeBase")
    return names, np.asarray(parents, dtype=np.int32)


@dataclass(frozen=True, slots=True)
class BodyParams:
    """Body proportions drawn from a seed (lengths in meters, angles in degrees, factors ~1)."""

    height: float
    leg: float          # hip-joint height / height
    shoulder: float     # shoulder-width factor
    hip: float          # pelvis-width factor
    arm: float          # arm-length factor
    thick: float        # limb-thickness factor
    torso: float        # torso-girth factor
    hand: float         # hand-size factor
    head: float         # head-size factor
    arm_angle: float    # upper arm, degrees below horizontal
    forearm_extra: float  # forearm steeper than the upper arm by this (degrees)
    elbow_bend: float   # forward bend of the forearm at rest (degrees)
    leg_spread: float   # legs apart, degrees from vertical
    arm_gap: float      # target gap between upper-arm and torso surfaces / height


def sample_body(seed: int) -> BodyParams:
    """Draw plausible proportions from ``np.random.default_rng(seed)``."""
    rng = np.random.default_rng(seed)
    u = lambda lo, hi: float(rng.uniform(lo, hi))  # noqa: E731
    return BodyParams(
        height=u(1.5, 1.9), leg=u(0.47, 0.52), shoulder=u(0.92, 1.08), hip=u(0.92, 1.1),
        arm=u(0.94, 1.06), thick=u(0.85, 1.2), torso=u(0.9, 1.15), hand=u(0.9, 1.1),
        head=u(0.93, 1.07), arm_angle=u(65.0, 75.0), forearm_extra=u(2.0, 8.0),
        elbow_bend=u(4.0, 12.0), leg_spread=u(3.0, 5.0), arm_gap=u(0.004, 0.007))


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _quantize(p: np.ndarray) -> np.ndarray:
    return np.round(np.asarray(p, dtype=np.float64) / QUANTUM) * QUANTUM


# ================================================================================================
# signed distance primitives (negative inside), vectorized over points
# ================================================================================================

def sd_round_cone(p: np.ndarray, a: np.ndarray, b: np.ndarray, ra: float, rb: float) -> np.ndarray:
    """Exact signed distance to a tapered capsule (spheres ``(a, ra)``, ``(b, rb)`` and their hull).

    p : (n, 3) float64 points; a, b : (3,) float64 -> (n,) float64 (negative inside).
    """
    ba = b - a
    l2 = float(ba @ ba)
    rr = ra - rb
    a2 = l2 - rr * rr
    il2 = 1.0 / l2
    pa = p - a                                   # (n, 3)
    y = pa @ ba                                  # (n,)
    z = y - l2
    x2 = np.sum((pa * l2 - y[:, None] * ba) ** 2, axis=1)
    y2 = y * y * l2
    z2 = z * z * l2
    k = np.sign(rr) * rr * rr * x2
    d_mid = (np.sqrt(x2 * a2 * il2) + y * rr) * il2 - ra
    d_b = np.sqrt(x2 + z2) * il2 - rb
    d_a = np.sqrt(x2 + y2) * il2 - ra
    return np.where(np.sign(z) * a2 * z2 > k, d_b, np.where(np.sign(y) * a2 * y2 < k, d_a, d_mid))


def sd_round_box(p: np.ndarray, center: np.ndarray, frame: np.ndarray, half: np.ndarray,
                 r: float) -> np.ndarray:
    """Signed distance to a box with rounded edges.

    p : (n, 3) float64; center : (3,); frame : (3, 3) rows = box axes (orthonormal);
    half : (3,) half extents including the rounding radius ``r`` -> (n,) float64.
    """
    q = np.abs((p - center) @ frame.T) - (half - r)        # (n, 3) in box coordinates
    return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0) - r


def smin(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth minimum (smooth union) with blend radius ``k``; k <= 0 is ``min``."""
    if k <= 0:
        return np.minimum(a, b)
    h = np.maximum(k - np.abs(a - b), 0.0) / k
    return np.minimum(a, b) - h * h * k * 0.25


@dataclass(frozen=True, slots=True)
class Prim:
    """One limb primitive: its shape, the joint it belongs to and the bones of its skin region.

    kind : "cone" (data = a, b, ra, rb) or "box" (data = center, frame, half, r)
    joint : index of the joint whose bone it models
    region : joint indices allowed to influence vertices it owns
    """

    kind: str
    joint: int
    region: tuple[int, ...]
    data: tuple

    def sdf(self, p: np.ndarray) -> np.ndarray:
        """p : (n, 3) float64 -> (n,) float64 signed distance."""
        if self.kind == "cone":
            return sd_round_cone(p, *self.data)
        return sd_round_box(p, *self.data)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned (lo, hi), each (3,) float64."""
        if self.kind == "cone":
            a, b, ra, rb = self.data
            return np.minimum(a - ra, b - rb), np.maximum(a + ra, b + rb)
        center, frame, half, _ = self.data
        ext = np.abs(frame.T) @ half                          # (3,) half extents in world axes
        return center - ext, center + ext


# ================================================================================================
# skeleton placement and primitives
# ================================================================================================

@dataclass(frozen=True, slots=True)
class Body:
    """Everything the mesher and the skinner need about one procedural body.

    names : list[str] (k,) joint names; parents : (k,) int32; heads : (k, 3) float64 joint world
    positions (quantized); prims : dict name -> Prim; body_tree, hand_trees : composition trees
    (``("smin", k, [children])`` / ``("min", 0, [children])``, leaves are prim names).
    """

    params: BodyParams
    names: list
    parents: np.ndarray
    heads: np.ndarray
    prims: dict
    body_tree: tuple
    hand_trees: tuple


def _mirror(p: np.ndarray) -> np.ndarray:
    return np.asarray(p, dtype=np.float64) * np.array([-1.0, 1.0, 1.0])


def _frame_for_hand(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Left-hand frame from the forearm direction: axis a, lateral l (toward +Z), palm n = a x l."""
    a = _unit(axis)
    z = np.array([0.0, 0.0, 1.0])
    lat = _unit(z - (z @ a) * a)
    return a, lat, np.cross(a, lat)


def _eval_tree(tree, values: dict) -> np.ndarray:
    """Evaluate a composition tree over precomputed per-prim values (name -> (n,) float64)."""
    if isinstance(tree, str):
        return values[tree]
    op, k, children = tree
    out = _eval_tree(children[0], values)
    for child in children[1:]:
        v = _eval_tree(child, values)
        out = np.minimum(out, v) if op == "min" else smin(out, v, k)
    return out


def _tree_leaves(tree) -> list[str]:
    if isinstance(tree, str):
        return [tree]
    return [leaf for c in tree[2] for leaf in _tree_leaves(c)]


def _tree_kmax(tree) -> float:
    """Largest blend radius in a composition tree."""
    if isinstance(tree, str):
        return 0.0
    return max([tree[1]] + [_tree_kmax(c) for c in tree[2]])


def _field(tree, prims: dict, p: np.ndarray, cap: float) -> np.ndarray:
    """Signed field of ``tree`` at points p : (n, 3) float64 -> (n,) float64.

    Each prim is evaluated only inside its bounding box grown by ``cap`` and is ``cap``
    elsewhere (and capped at ``cap``); with ``cap`` above every blend radius plus two grid cells
    this leaves the field unchanged wherever it is below ``cap - max k`` (near the surface).
    """
    values = {}
    for name in dict.fromkeys(_tree_leaves(tree)):
        lo, hi = prims[name].bounds()
        inside = np.all((p >= lo - cap) & (p <= hi + cap), axis=1)      # (n,) bool
        v = np.full(len(p), cap)
        if inside.any():
            v[inside] = np.minimum(prims[name].sdf(p[inside]), cap)
        values[name] = v
    return _eval_tree(tree, values)


def _arm_gap(core_tree, prims: dict, shoulder: np.ndarray, elbow: np.ndarray, wrist: np.ndarray,
             radii: tuple[float, float, float], cap: float) -> float:
    """Smallest surface gap between the arm (upper arm beyond 50 %, forearm) and ``core_tree``.

    shoulder, elbow, wrist : (3,) float64; radii : arm radius at shoulder, elbow, wrist.
    """
    t = np.linspace(0.5, 1.0, 21)
    s = np.linspace(0.0, 1.0, 33)
    pts = np.concatenate([shoulder + t[:, None] * (elbow - shoulder),
                          elbow + s[:, None] * (wrist - elbow)])                    # (54, 3)
    r = np.concatenate([radii[0] + t * (radii[1] - radii[0]), radii[1] + s * (radii[2] - radii[1])])
    return float(np.min(_field(core_tree, prims, pts, cap) - r))


def build_body(params: BodyParams) -> Body:
    """Joint positions and limb primitives for ``params`` (see the module docstring)."""
    H = params.height
    names, parents = mixamo_skeleton()
    idx = {n[len(PREFIX):]: i for i, n in enumerate(names)}
    heads = np.zeros((len(names), 3))
    th, w, hd, hs = params.thick, params.torso, params.head, params.hand

    # --- trunk and head --------------------------------------------------------------------
    y_hip = params.leg * H
    y_sh = 0.812 * H
    heads[idx["Hips"]] = (0.0, y_hip + 0.012 * H, 0.0)
    heads[idx["Spine"]] = (0.0, y_hip + 0.07 * H, -0.004 * H)
    heads[idx["Spine1"]] = (0.0, y_hip + 0.07 * H + 0.4 * (y_sh - y_hip - 0.1 * H), -0.006 * H)
    heads[idx["Spine2"]] = (0.0, y_hip + 0.07 * H + 0.75 * (y_sh - y_hip - 0.1 * H), -0.005 * H)
    heads[idx["Neck"]] = (0.0, y_sh + 0.018 * H, -0.004 * H)
    y_head = 0.875 * H
    heads[idx["Head"]] = (0.0, y_head, 0.004 * H)
    heads[idx["HeadTop_End"]] = (0.0, H, 0.006 * H)

    # --- left leg (mirrored below) -----------------------------------------------------------
    x_hip = 0.05 * H * params.hip
    y_ankle = 0.045 * H
    leg_len = y_hip - y_ankle
    spread = np.radians(params.leg_spread)
    d_leg = np.array([np.sin(spread), -np.cos(spread), 0.0])
    hip_j = np.array([x_hip, y_hip, 0.0])
    knee = hip_j + 0.53 * leg_len / np.cos(spread) * d_leg
    ankle = hip_j + leg_len / np.cos(spread) * d_leg
    ankle[1] = y_ankle
    toe_base = ankle + np.array([0.004 * H, 0.017 * H - y_ankle, 0.085 * H])
    toe_end = toe_base + np.array([0.002 * H, -0.003 * H, 0.045 * H])
    for n, p in (("LeftUpLeg", hip_j), ("LeftLeg", knee), ("LeftFoot", ankle),
                 ("LeftToeBase", toe_base), ("LeftToe_End", toe_end)):
        heads[idx[n]] = p

    # --- primitives of the trunk ---------------------------------------------------------------
    prims: dict[str, Prim] = {}

    def cone(name, joint, region, a, b, ra, rb):
        prims[name] = Prim("cone", idx[joint], tuple(idx[r] for r in region),
                           (np.asarray(a, float), np.asarray(b, float), float(ra), float(rb)))

    torso_region = ("Hips", "Spine", "Spine1", "Spine2", "Neck", "LeftUpLeg", "RightUpLeg")
    y1, y2 = heads[idx["Spine1"], 1], heads[idx["Spine2"], 1]
    cone("pelvis", "Hips", torso_region, (-0.045 * H * params.hip, y_hip + 0.02 * H, -0.004 * H),
         (0.045 * H * params.hip, y_hip + 0.02 * H, -0.004 * H), 0.056 * H * w, 0.056 * H * w)
    for s, sx in (("L", 1.0), ("R", -1.0)):
        cone(f"abdomen{s}", "Spine", torso_region, (sx * 0.03 * H * w, y_hip + 0.05 * H, 0.0),
             (sx * 0.034 * H * w, y1, 0.003 * H), 0.054 * H * w, 0.054 * H * w)
        cone(f"chest{s}", "Spine2", torso_region, (sx * 0.034 * H * w, y1, 0.003 * H),
             (sx * 0.04 * H * params.shoulder, y_sh - 0.035 * H, 0.0), 0.055 * H * w,
             0.057 * H * w)
    cone("neck", "Neck", ("Spine2", "Neck", "Head"), (0.0, y_sh - 0.01 * H, -0.004 * H),
         (0.0, y_head + 0.01 * H, 0.002 * H), 0.033 * H, 0.029 * H)
    r_head = 0.05 * H * hd
    cone("head", "Head", ("Neck", "Head"), (0.0, y_head + 0.035 * H, 0.014 * H),
         (0.0, H - r_head, 0.004 * H), 0.052 * H * hd, r_head)

    # legs (left, then mirror)
    cone("thighL", "LeftUpLeg", ("Hips", "LeftUpLeg", "LeftLeg"), hip_j, knee,
         0.048 * H * th, 0.029 * H * th)
    cone("shinL", "LeftLeg", ("LeftUpLeg", "LeftLeg", "LeftFoot"), knee, ankle,
         0.028 * H * th, 0.0185 * H * th)
    cone("footL", "LeftFoot", ("LeftLeg", "LeftFoot", "LeftToeBase"), ankle, toe_base,
         0.02 * H, 0.0155 * H)
    cone("heelL", "LeftFoot", ("LeftLeg", "LeftFoot", "LeftToeBase"), ankle,
         ankle + np.array([0.0, -0.006 * H, -0.028 * H]), 0.019 * H, 0.018 * H)
    cone("toeL", "LeftToeBase", ("LeftFoot", "LeftToeBase"), toe_base, toe_end - 0.011 * H * _unit(toe_end - toe_base),
         0.0155 * H, 0.011 * H)

    # --- left arm: angles from params, shoulder x by bisection on the arm-torso gap ------------
    sh_root = np.array([0.022 * H, y_sh - 0.006 * H, 0.003 * H])
    up_len, fo_len = 0.186 * H * params.arm, 0.146 * H * params.arm
    th_u, th_f = np.radians(params.arm_angle), np.radians(params.arm_angle + params.forearm_extra)
    bend = np.radians(params.elbow_bend)
    d_up = np.array([np.cos(th_u), -np.sin(th_u), 0.0])
    d_fo = _unit(np.array([np.cos(th_f) * np.cos(bend), -np.sin(th_f) * np.cos(bend), np.sin(bend)]))
    r_sh, r_el, r_wr = 0.03 * H * th, 0.021 * H * th, 0.0145 * H * th
    k_gap = 0.003 * H
    cap = 0.06 * H
    # hard union of the trunk primitives: its distance bounds the smooth surface's from above
    core_noarm = ("min", 0.0, ["pelvis", "abdomenL", "abdomenR", "chestL", "chestR", "thighL"])

    def arm_at(x: float):
        s = np.array([x, y_sh - 0.012 * H, -0.004 * H])
        e = s + up_len * d_up
        return s, e, e + fo_len * d_fo

    lo, hi = 0.06 * H, 0.2 * H
    for _ in range(24):  # gap grows with the shoulder's x: bisection for the target gap
        mid = 0.5 * (lo + hi)
        g = _arm_gap(core_noarm, prims, *arm_at(mid), (r_sh, r_el, r_wr), cap)
        lo, hi = (mid, hi) if g < params.arm_gap * H else (lo, mid)
    shoulder, elbow, wrist = arm_at(0.5 * (lo + hi))
    for n, p in (("LeftShoulder", sh_root), ("LeftArm", shoulder), ("LeftForeArm", elbow),
                 ("LeftHand", wrist)):
        heads[idx[n]] = p

    # --- left hand --------------------------------------------------------------------------
    a, lat, nrm = _frame_for_hand(d_fo)
    palm_len, palm_w, palm_t = 0.056 * H * hs, 0.048 * H * hs, 0.016 * H * hs
    finger_spec = {  # lateral position (x palm_w/2), along (x palm_len), spread, length, radius (x H)
        "Index": (0.7, 1.0, 0.07, 0.044, 0.0047),
        "Middle": (0.23, 1.02, 0.0, 0.048, 0.0049),
        "Ring": (-0.24, 0.98, -0.07, 0.045, 0.0046),
        "Pinky": (-0.7, 0.9, -0.15, 0.036, 0.0041),
    }
    split = np.array([0.0, 0.45, 0.75, 1.0])
    chains = {}
    for f, (lp, al, sp, ln, rad) in finger_spec.items():
        base = wrist + a * palm_len * al + lat * lp * 0.5 * palm_w
        fdir = _unit(a + sp * lat)
        chains[f] = [base + fdir * ln * H * hs * s for s in split]
        chains[f + "_r"] = rad * H * hs
    t_base = wrist + a * 0.2 * palm_len + lat * 0.36 * palm_w + nrm * 0.3 * palm_t
    t_dir = _unit(0.72 * a + 0.6 * lat + 0.35 * nrm)
    t_len = np.array([0.0, 0.026, 0.045, 0.062]) * H * hs
    chains["Thumb"] = [t_base + t_dir * s for s in t_len]
    for f in FINGERS:
        for s in range(4):
            heads[idx[f"LeftHand{f}{s + 1}"]] = chains[f][s]

    # --- mirror the left side onto the right, then quantize ------------------------------------
    for i, n in enumerate(names):
        short = n[len(PREFIX):]
        if short.startswith("Right"):
            heads[i] = _mirror(heads[idx["Left" + short[5:]]])
    heads = _quantize(heads)
    P = {n[len(PREFIX):]: heads[i] for i, n in enumerate(names)}

    # --- arm and hand primitives from the quantized joints (left; mirrored after) --------------
    cone("clavL", "LeftShoulder", ("Spine2", "LeftShoulder", "LeftArm", "Neck"), P["LeftShoulder"],
         P["LeftArm"], 0.028 * H, 0.033 * H * th)
    cone("upperL", "LeftArm", ("LeftShoulder", "LeftArm", "LeftForeArm"), P["LeftArm"],
         P["LeftForeArm"], r_sh, r_el)
    cone("forearmL", "LeftForeArm", ("LeftArm", "LeftForeArm", "LeftHand"), P["LeftForeArm"],
         P["LeftHand"], r_el, r_wr)
    W = P["LeftHand"]
    cone("stubL", "LeftHand", ("LeftForeArm", "LeftHand"), W - a * 0.012 * H, W + a * 0.25 * palm_len,
         0.9 * r_wr, 0.85 * r_wr)
    frame = np.stack([a, lat, nrm])
    prims["palmL"] = Prim("box", idx["LeftHand"],
                          tuple(idx[r] for r in ("LeftForeArm", "LeftHand", "LeftHandThumb1", "LeftHandIndex1",
                                                 "LeftHandMiddle1", "LeftHandRing1", "LeftHandPinky1")),
                          (W + a * palm_len * 0.56, frame, np.array([0.5 * palm_len, 0.5 * palm_w, 0.5 * palm_t]),
                           0.45 * palm_t))
    radii = {"Thumb": (0.0075, 0.0056, 0.005, 0.0045)}
    for f in FINGERS:
        r0 = chains[f + "_r"] if f != "Thumb" else None
        for s in range(1, 4):
            j = f"LeftHand{f}{s}"
            region = [f"LeftHand{f}{s - 1}" if s > 1 else "LeftHand", j] + ([f"LeftHand{f}{s + 1}"] if s < 3 else [])
            if f == "Thumb":
                ra, rb = radii["Thumb"][s - 1] * H * hs, radii["Thumb"][s] * H * hs
            else:
                ra, rb = r0 * (1.0 - 0.08 * (s - 1)), r0 * (1.0 - 0.08 * s)
            b = P[f"LeftHand{f}{s + 1}"]
            if s == 3:  # the tip sphere ends at the end joint
                b = b - rb * _unit(b - P[j])
            cone(f"{f}{s}L", j, region, P[j], b, ra, rb)

    for name in [n for n in prims if n.endswith("L") and n[:-1] + "R" not in prims]:
        pr = prims[name]
        region = tuple(idx[("Right" + names[r][len(PREFIX) + 4:]) if names[r][len(PREFIX):].startswith("Left")
                           else names[r][len(PREFIX):]] for r in pr.region)
        joint = idx["Right" + names[pr.joint][len(PREFIX) + 4:]]
        if pr.kind == "cone":
            a_, b_, ra, rb = pr.data
            data = (_mirror(a_), _mirror(b_), ra, rb)
        else:
            c_, fr, half, r = pr.data
            data = (_mirror(c_), fr * np.array([-1.0, 1.0, 1.0]), half, r)
        prims[name[:-1] + "R"] = Prim(pr.kind, joint, region, data)

    # --- composition ---------------------------------------------------------------------------
    torso = ("smin", 0.03 * H, ["pelvis", "abdomenL", "abdomenR", "chestL", "chestR", "neck", "head"])
    torso_c = ("smin", 0.02 * H, [torso, "clavL", "clavR"])
    legs = [("smin", 0.012 * H, [f"thigh{s}", f"shin{s}", f"foot{s}", f"heel{s}", f"toe{s}"]) for s in "LR"]
    core = ("smin", 0.02 * H, [torso_c, *legs])
    arms = [("smin", 0.012 * H, [f"clav{s}", f"upper{s}", f"forearm{s}"]) for s in "LR"]
    body_tree = ("smin", k_gap, [core, *arms])
    hand_trees = []
    for s in "LR":
        palm = ("smin", 0.006 * H, [f"stub{s}", f"palm{s}"])
        fingers = [("smin", 0.005 * H, [palm, ("smin", 0.002 * H, [f"{f}1{s}", f"{f}2{s}", f"{f}3{s}"])])
                   for f in FINGERS]
        hand_trees.append(("min", 0.0, fingers))
    return Body(params, names, parents, heads, prims, body_tree, tuple(hand_trees))


# ================================================================================================
# mesh
# ================================================================================================

def _polygonize(tree, prims: dict, h: float, cap: float) -> tuple[np.ndarray, np.ndarray]:
    """Marching cubes of the zero set of ``tree`` on a grid of spacing ``h`` (meters).

    Returns vertices (v, 3) float64 and faces (f, 3) int64, outward oriented.
    """
    import igl

    leaves = list(dict.fromkeys(_tree_leaves(tree)))
    lo = np.min([prims[n].bounds()[0] for n in leaves], axis=0) - 2.5 * h
    hi = np.max([prims[n].bounds()[1] for n in leaves], axis=0) + 2.5 * h
    counts = np.ceil((hi - lo) / h).astype(int) + 1                       # (3,) grid points x, y, z
    axes = [lo[i] + h * np.arange(counts[i]) for i in range(3)]
    values = {}
    for name in leaves:  # each prim on the sub-block of the grid its capped field can reach
        plo, phi = prims[name].bounds()
        i0 = np.clip(np.floor((plo - cap - lo) / h).astype(int), 0, counts)
        i1 = np.clip(np.ceil((phi + cap - lo) / h).astype(int) + 1, 0, counts)
        sub = np.stack(np.meshgrid(axes[2][i0[2]:i1[2]], axes[1][i0[1]:i1[1]], axes[0][i0[0]:i1[0]],
                                   indexing="ij"), axis=-1)[..., ::-1]    # (bz, by, bx, 3) xyz
        v = np.full(counts[::-1], cap)                                     # (nz, ny, nx)
        v[i0[2]:i1[2], i0[1]:i1[1], i0[0]:i1[0]] = np.minimum(
            prims[name].sdf(sub.reshape(-1, 3)).reshape(sub.shape[:3]), cap)
        values[name] = v
    s = _eval_tree(tree, values).ravel()                                   # (n,) x fastest
    pts = np.stack(np.meshgrid(axes[2], axes[1], axes[0], indexing="ij"), axis=-1)[..., ::-1].reshape(-1, 3)
    s[s == 0.0] = 1e-12                                                    # no vertex on the surface
    v, f, _ = igl.marching_cubes(s, np.ascontiguousarray(pts), int(counts[0]), int(counts[1]), int(counts[2]), 0.0)
    return v, f


def _orient_outward(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Flip faces (f, 3) if the signed volume of the closed mesh is negative."""
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    vol = np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0
    return f if vol > 0 else f[:, ::-1].copy()


def build_mesh(body: Body) -> tuple[np.ndarray, np.ndarray]:
    """Watertight, 2-manifold, outward mesh of ``body`` -> vertices (v, 3) float64, faces (f, 3) int32.

    Raises ``RuntimeError`` if manifold3d rejects a piece or the union (never expected).
    """
    H = body.params.height
    pieces = [(body.body_tree, GRID_BODY * H)] + [(t, GRID_HAND * H) for t in body.hand_trees]
    out = None
    for tree, h in pieces:
        v, f = _polygonize(tree, body.prims, h, _tree_kmax(tree) + 3.0 * h)
        f = _orient_outward(v, f)
        m = to_manifold(v, f)
        if m is None:
            raise RuntimeError(f"procedural mesh piece ({len(f)} faces) is not a closed 2-manifold")
        out = m if out is None else out + m
    out = out.simplify(SIMPLIFY_TOL * H)  # merges MC slivers; every surface moves < tolerance
    mesh = out.to_mesh()
    v = np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3]
    f = np.asarray(mesh.tri_verts, dtype=np.int32)
    return v, f


# ================================================================================================
# skin weights
# ================================================================================================

def weight_segments(names: list[str], parents: np.ndarray, heads: np.ndarray) -> np.ndarray:
    """Bone segment (head, tail) of each joint for skin weighting -> (k, 2, 3) float64.

    Tail = head of the joint's first child, except ``Hand`` -> ``HandMiddle1`` and ``Spine2`` ->
    ``Neck``; a leaf's segment is degenerate (tail = head; leaves carry no weight here).
    """
    k = len(names)
    seg = np.repeat(heads[:, None, :], 2, axis=1)
    first_child = np.full(k, -1)
    for j in range(k - 1, -1, -1):
        if parents[j] >= 0:
            first_child[parents[j]] = j
    for j in range(k):
        short = names[j][len(PREFIX):]
        c = first_child[j]
        if short.endswith("Hand"):
            c = names.index(names[j] + "Middle1")
        elif short == "Spine2":
            c = names.index(PREFIX + "Neck")
        if c >= 0:
            seg[j, 1] = heads[c]
    return seg


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance of points p : (n, 3) to segments (a, b) : (m, 3) each -> (n, m) float64."""
    ab = b - a                                                        # (m, 3)
    l2 = np.maximum(np.sum(ab * ab, axis=1), 1e-30)                   # (m,)
    t = np.clip(((p[:, None, :] - a[None]) * ab[None]).sum(-1) / l2, 0.0, 1.0)  # (n, m)
    return np.linalg.norm(p[:, None, :] - (a[None] + t[..., None] * ab[None]), axis=-1)


def skin_weights(body: Body, vertices: np.ndarray, faces: np.ndarray,
                 n_influences: int = N_INFLUENCES) -> tuple[np.ndarray, np.ndarray]:
    """Smooth top-n skin weights (see the module docstring for the rule).

    vertices : (v, 3) float64; faces : (f, 3) int -> joints (v, n) int32, weights (v, n) float64
    (rows sum to 1, sorted by decreasing weight, unused slots joint 0 with weight 0).
    """
    import scipy.sparse as sp

    names = list(body.prims)
    k = len(body.names)
    sd = np.stack([body.prims[n].sdf(vertices) for n in names], axis=1)      # (v, p)
    owner = np.argmin(sd, axis=1)                                             # (v,)
    allowed = np.zeros((len(names), k), dtype=bool)                           # (p, k)
    for i, n in enumerate(names):
        allowed[i, list(body.prims[n].region)] = True
    seg = weight_segments(body.names, body.parents, body.heads)
    dist = _segment_distance(vertices, seg[:, 0], seg[:, 1])                  # (v, k)
    w = np.where(allowed[owner], 1.0 / (dist + 1e-4 * body.params.height) ** 4, 0.0)
    w /= w.sum(axis=1, keepdims=True)
    # diffusion over mesh edges: w <- (w + mean of neighbours) / 2
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    adj = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(len(vertices),) * 2).tocsr()
    adj = ((adj + adj.T) > 0).astype(np.float64)
    deg = np.asarray(adj.sum(axis=1)).ravel()
    for _ in range(WEIGHT_SMOOTH_ITERS):
        w = 0.5 * w + 0.5 * (adj @ w) / deg[:, None]
    # top-n, sorted by weight then joint index (deterministic)
    order, wt = top_n(np.broadcast_to(np.arange(k), w.shape), w, n_influences)
    wt /= wt.sum(axis=1, keepdims=True)
    joints = np.where(wt > 0, order, 0).astype(np.int32)
    return joints, wt


# ================================================================================================
# character
# ================================================================================================

def generate_character(seed: int, name: str | None = None) -> Character:
    """A procedural rigged humanoid, exactly as ``write_character`` stores it and the loader reads it.

    Vertices are float32-representable (the GLB stores float32), weights are the float32
    weights renormalized in float64; ``source`` and ``sha256`` are empty until written.
    """
    body = build_body(sample_body(seed))
    v, f = build_mesh(body)
    v = v.astype(np.float32).astype(np.float64)
    joints, weights = skin_weights(body, v, f)
    weights = weights.astype(np.float32).astype(np.float64)
    weights /= weights.sum(axis=1, keepdims=True)
    k = len(body.names)
    heads = body.heads
    eye = np.broadcast_to(np.eye(4), (k, 4, 4))
    bind = eye.copy()
    bind[:, :3, 3] = heads
    inv = eye.copy()
    inv[:, :3, 3] = -heads
    par = body.parents
    local_t = heads - np.where(par[:, None] >= 0, heads[np.maximum(par, 0)], 0.0)  # (k, 3)
    rot = np.zeros((k, 4))
    rot[:, 0] = 1.0
    return Character(
        name=name or f"proc_{seed}", vertices=v, faces=f.astype(np.int32), joint_names=list(body.names),
        parents=par.astype(np.int32), bind_global=bind, inverse_bind=inv, skin_joints=joints,
        skin_weights=weights, rest_translation=local_t, rest_rotation=rot, rest_scale=np.ones((k, 3)),
        base=eye.copy(), joint_nodes=np.arange(k, dtype=np.int64), unit_meters=1.0, up_axis="+Y",
        report={"generator": "datagen.assets.procedural", "seed": int(seed),
                "height_m": float(body.params.height)})


def encode_character(character: Character) -> bytes:
    """GLB bytes of a procedural ``character`` (see :mod:`datagen.assets.gltf_write`)."""
    from .gltf_write import encode_skinned_glb

    return encode_skinned_glb(
        vertices=character.vertices, normals=vertex_normals(character.vertices, character.faces),
        faces=character.faces, joint_names=character.joint_names, parents=character.parents,
        translations=character.rest_translation, rotations=character.rest_rotation,
        scales=character.rest_scale, inverse_bind=character.inverse_bind,
        skin_joints=character.skin_joints, skin_weights=character.skin_weights,
        mesh_name=character.name, generator="datagen procedural")


def write_character(path: str | Path, seed: int, name: str | None = None) -> Character:
    """Generate the character of ``seed`` and write it as GLB to ``path``; returns it (with
    ``source`` and ``sha256`` set). Same seed, same bytes."""
    path = Path(path)
    ch = generate_character(seed, name=name or path.stem)
    data = encode_character(ch)
    path.write_bytes(data)
    ch.source = str(path)
    ch.sha256 = hashlib.sha256(data).hexdigest()
    return ch


def hand_frame(character: Character, side: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rest hand frame of ``side`` ("Left" or "Right") from the joints alone.

    Returns axis a, lateral l, palm normal n, each (3,) float64 unit, orthonormal: a = wrist ->
    middle knuckle, l = pinky -> index knuckle made orthogonal to a, n = s (a x l) with s = +1
    for Left and -1 for Right; n points from the hand joint toward the palm side.
    """
    if side not in SIDES:
        raise ValueError(f"side must be 'Left' or 'Right', got {side!r}")
    pos = character.bind_global[:, :3, 3]
    j = lambda n: pos[character.joint_index(f"{PREFIX}{side}{n}")]  # noqa: E731
    a = _unit(j("HandMiddle1") - j("Hand"))
    lat = j("HandIndex1") - j("HandPinky1")
    lat = _unit(lat - (lat @ a) * a)
    return a, lat, (1.0 if side == "Left" else -1.0) * np.cross(a, lat)


def finger_flexion_axes(character: Character, side: str) -> dict[str, np.ndarray]:
    """Rest flexion axis of every finger joint of ``side``: joint name -> (3,) float64 unit.

    A rotation by +t about the axis (in the joint's rest frame, which is the world frame here)
    bends the segment toward the palm side: axis = normalize(f x n) with f the segment's
    direction (joint -> next joint) and n the palm normal of :func:`hand_frame`.
    """
    _, _, n = hand_frame(character, side)
    pos = character.bind_global[:, :3, 3]
    out = {}
    for f in FINGERS:
        for s in range(1, 4):
            name = f"{PREFIX}{side}Hand{f}{s}"
            seg = pos[character.joint_index(f"{PREFIX}{side}Hand{f}{s + 1}")] - pos[character.joint_index(name)]
            out[name] = _unit(np.cross(_unit(seg), n))
    return out


# ================================================================================================
# motions (local rotations are deltas on the identity rest frames, so BVH zero pose = rest)
# ================================================================================================

def mirror_quat(q: np.ndarray) -> np.ndarray:
    """Rotation conjugated by the reflection x -> -x (left <-> right). q : (..., 4) w first."""
    return np.asarray(q, dtype=np.float64) * np.array([1.0, 1.0, -1.0, -1.0])


def _aa(axis, deg) -> np.ndarray:
    """Axis (3,) and angles (t,) degrees -> (t, 4) quaternions."""
    from ..geometry.transforms import axis_angle_to_quat

    deg = np.asarray(deg, dtype=np.float64)
    return axis_angle_to_quat(np.broadcast_to(np.asarray(axis, float), deg.shape + (3,)), np.radians(deg))


def _ease(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


class _Clip:
    """Frames of local rotations (identity = rest) and root translation under construction."""

    def __init__(self, character: Character, frames: int):
        self.ch = character
        self.t = frames
        self.rot = np.zeros((frames, character.n_joints, 4))
        self.rot[..., 0] = 1.0
        self.root = np.zeros((frames, 3))

    def j(self, short: str) -> int:
        return self.ch.joint_index(PREFIX + short)

    def pos(self, short: str) -> np.ndarray:
        return self.ch.bind_global[self.j(short), :3, 3]

    def set(self, short: str, q: np.ndarray, mirror: bool = True) -> None:
        """Set (t, 4) local rotations of a Left* joint (and the mirrored Right* one)."""
        from ..geometry.transforms import quat_mul

        self.rot[:, self.j(short)] = quat_mul(q, self.rot[:, self.j(short)])
        if mirror and short.startswith("Left"):
            r = self.j("Right" + short[4:])
            self.rot[:, r] = quat_mul(mirror_quat(q), self.rot[:, r])

    def motion(self, name: str) -> Motion:
        ch = self.ch
        k = ch.n_joints
        trans = np.broadcast_to(ch.rest_translation, (self.t, k, 3)).copy()
        trans[:, 0] += self.root
        chans = [("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")] + \
                [("Zrotation", "Xrotation", "Yrotation")] * (k - 1)
        has_child = np.zeros(k, dtype=bool)
        has_child[ch.parents[ch.parents >= 0]] = True
        ends = {int(j): 0.5 * ch.rest_translation[j] for j in np.flatnonzero(~has_child)}
        return Motion(name=name, joint_names=list(ch.joint_names), parents=ch.parents.copy(),
                      offsets=ch.rest_translation.copy(), rotations=self.rot, translations=trans,
                      frame_time=1.0 / FPS, channels=chans, end_sites=ends)


def _two_bone_ik(s: np.ndarray, e: np.ndarray, w: np.ndarray, target: np.ndarray, pole: np.ndarray):
    """Local rotations (arm, forearm), each (4,), putting wrist ``w`` at ``target``.

    s, e, w : (3,) rest shoulder, elbow, wrist (parents unrotated, identity rest frames);
    target : (3,); pole : (3,) direction the elbow should point to.
    """
    from ..geometry.transforms import quat_conj, quat_mul, quat_to_matrix, rotation_between

    l1, l2 = np.linalg.norm(e - s), np.linalg.norm(w - e)
    d = target - s
    dist = np.clip(np.linalg.norm(d), abs(l1 - l2) + 1e-6, l1 + l2 - 1e-6)
    u = d / np.linalg.norm(d)
    v = _unit(pole - (pole @ u) * u)
    cos_a = (l1 * l1 + dist * dist - l2 * l2) / (2 * l1 * dist)
    elbow = s + l1 * (cos_a * u + np.sqrt(max(0.0, 1 - cos_a * cos_a)) * v)
    wrist = s + dist * u
    q_arm = rotation_between(e - s, elbow - s)
    fo_now = quat_to_matrix(q_arm) @ (w - e)
    q_fo_world = quat_mul(rotation_between(fo_now, wrist - elbow), q_arm)
    return q_arm, quat_mul(quat_conj(q_arm), q_fo_world)


def generate_motions(character: Character) -> list[Motion]:
    """Five clips on ``character``'s skeleton (names, offsets), 30 fps, frame rotations are deltas
    on the rest pose: ``arms_raise`` (45 frames, both arms up over the head), ``crouch`` (45),
    ``wrist_twist`` (45, elbows bent, forearm + hand roll up to 120 deg), ``hands_to_face`` (45)
    and ``walk`` (60, two gait cycles, root moving forward along +Z)."""
    from ..geometry.transforms import quat_mul

    clips = []
    X, Y, Z = np.eye(3)

    # --- arms raise ------------------------------------------------------------------------------
    c = _Clip(character, 45)
    s = _ease(np.arange(45) / 30.0)
    up = c.pos("LeftForeArm") - c.pos("LeftArm")
    below = np.degrees(np.arctan2(-up[1], up[0]))          # rest angle below horizontal
    c.set("LeftShoulder", _aa(Z, 15.0 * s))
    c.set("LeftArm", _aa(Z, (below + 85.0 - 15.0) * s))
    clips.append(c.motion("arms_raise"))

    # --- crouch: thighs forward a, knees 2a, feet back a (flat), hips lowered, trunk leans -----
    c = _Clip(character, 45)
    a = 80.0 * np.sin(np.pi * np.arange(45) / 44.0) ** 2
    l1 = np.linalg.norm(c.pos("LeftLeg") - c.pos("LeftUpLeg"))
    l2 = np.linalg.norm(c.pos("LeftFoot") - c.pos("LeftLeg"))
    c.set("LeftUpLeg", _aa(X, -a))
    c.set("LeftLeg", _aa(X, 2.0 * a))
    c.set("LeftFoot", _aa(X, -a))
    ar = np.radians(a)
    c.root[:, 1] = -(l1 + l2) * (1.0 - np.cos(ar))
    c.root[:, 2] = -(l1 - l2) * np.sin(ar)
    c.set("Spine", _aa(X, 0.25 * a), mirror=False)
    c.set("Spine1", _aa(X, 0.15 * a), mirror=False)
    c.set("LeftArm", _aa(X, -0.7 * a))
    clips.append(c.motion("crouch"))

    # --- wrist twist: elbows bent 70 deg, forearm then hand roll about their own axes ----------
    c = _Clip(character, 45)
    f = np.arange(45)
    flex = 70.0 * _ease(f / 10.0)
    twist = 120.0 * np.sin(2 * np.pi * np.clip(f - 8, 0, None) / 36.0) * _ease((f - 8) / 6.0)
    fo_axis = _unit(c.pos("LeftHand") - c.pos("LeftForeArm"))
    hand_axis = _unit(c.pos("LeftHandMiddle1") - c.pos("LeftHand"))
    c.set("LeftForeArm", quat_mul(_aa(np.cross(fo_axis, Z), flex), _aa(fo_axis, 0.6 * twist)))
    c.set("LeftHand", _aa(hand_axis, 0.4 * twist))
    clips.append(c.motion("wrist_twist"))

    # --- hands to the face: 2-bone IK of each wrist toward the cheek ---------------------------
    c = _Clip(character, 45)
    head, top = c.pos("Head"), c.pos("HeadTop_End")
    hgt = top[1]
    cheek = np.array([0.04 * hgt, head[1] + 0.25 * (top[1] - head[1]), head[2] + 0.08 * hgt])
    w0 = c.pos("LeftHand")
    q_arm = np.zeros((45, 4))
    q_fo = np.zeros((45, 4))
    for i, x in enumerate(_ease(np.arange(45) / 32.0)):
        q_arm[i], q_fo[i] = _two_bone_ik(c.pos("LeftArm"), c.pos("LeftForeArm"), w0,
                                         (1 - x) * w0 + x * cheek, np.array([1.0, -1.0, -0.2]))
    c.set("LeftArm", q_arm)
    c.set("LeftForeArm", q_fo)
    clips.append(c.motion("hands_to_face"))

    # --- walk: two gait cycles of 30 frames --------------------------------------------------------
    c = _Clip(character, 60)
    ph = 2 * np.pi * np.arange(60) / 30.0
    leg = c.pos("LeftUpLeg")[1] - c.pos("LeftFoot")[1]
    for side, p in (("Left", ph), ("Right", ph + np.pi)):
        swing = 25.0 * np.sin(p)
        knee = 40.0 * np.maximum(0.0, np.sin(p + np.pi / 3)) ** 2 + 5.0
        c.set(f"{side}UpLeg", _aa(X, -swing), mirror=False)
        c.set(f"{side}Leg", _aa(X, knee), mirror=False)
        c.set(f"{side}Foot", _aa(X, 0.5 * swing - 0.3 * knee), mirror=False)
        c.set(f"{side}Arm", _aa(X, 18.0 * np.sin(p)), mirror=False)
        c.set(f"{side}ForeArm", _aa(X, -15.0 - 10.0 * np.maximum(0.0, -np.sin(p))), mirror=False)
    c.set("Hips", _aa(Y, 5.0 * np.sin(ph)), mirror=False)
    c.root[:, 2] = 2.0 * 2.0 * leg * np.sin(np.radians(25.0)) * np.arange(60) / 30.0
    c.root[:, 1] = -0.02 * leg * (1 - np.cos(2 * ph)) * 0.5
    clips.append(c.motion("walk"))
    return clips


# ================================================================================================
# CLI
# ================================================================================================

def write_assets(out: str | Path, n: int, seed: int, log=None) -> list[Path]:
    """Write ``out/characters/proc_<i>.glb`` (seed ``seed + i``) and ``out/motions/<clip>.bvh``
    (clips on proc_0's skeleton). Deterministic bytes. ``log`` gets one line per file."""
    from .bvh import write_bvh

    if n < 1:
        raise ConfigError(f"--characters must be at least 1, got {n}")
    out = Path(out)
    (out / "characters").mkdir(parents=True, exist_ok=True)
    (out / "motions").mkdir(parents=True, exist_ok=True)
    first, written = None, []
    for i in range(n):
        path = out / "characters" / f"proc_{i}.glb"
        ch = write_character(path, int(seed) + i)
        first = first or ch
        written.append(path)
        if log:
            log(f"{path}: {len(ch.vertices)} vertices, {len(ch.faces)} faces, {ch.n_joints} joints, "
                f"{ch.report['height_m']:.3f} m")
    for m in generate_motions(first):
        path = out / "motions" / f"{m.name}.bvh"
        write_bvh(m, path)
        written.append(path)
        if log:
            log(f"{path}: {m.n_joints} joints, {m.n_frames} frames at {1.0 / m.frame_time:g} fps")
    return written


def cmd_assets(args: argparse.Namespace) -> int:
    """``datagen assets --out DIR --characters N --seed S``: DIR/characters/proc_<i>.glb (seed S + i)
    and DIR/motions/<clip>.bvh on proc_0's skeleton; prints one line per file written."""
    write_assets(args.out, int(args.characters), int(args.seed), log=print)
    return 0
