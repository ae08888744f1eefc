"""Defaults and tolerances in one place (the paper's parameters unless noted)."""

# --- alpha wrap (fractions of the posed source's bounding-box diagonal) -------------------
WRAP_ALPHA = 0.02
WRAP_OFFSET = 0.001
# Dense meshes: the wrap's input is the mesh simplified within WRAP_SIMPLIFY_ERROR offsets of its
# bind pose by half-edge collapses inside regions skinned alike (skin weights within
# WRAP_SIMPLIFY_WEIGHT, L1), when it has at least WRAP_SIMPLIFY_FACES faces (manifest
# geometry.wrap_simplify_faces; 0: never). The wrap moves by ~15 offsets when its input moves by
# 1e-4 offsets (bench/pair.py), so a quarter offset costs it nothing.
WRAP_SIMPLIFY_FACES = 100_000
WRAP_SIMPLIFY_ERROR = 0.25
WRAP_SIMPLIFY_WEIGHT = 1e-3

# --- pair synthesis -----------------------------------------------------------------------
N_POINTS = 32768          # surface samples per mesh
N_ANCHORS = 4096          # FPS anchors on the source
N_COMPLETION = 512        # far anchors on the clean target
CYLINDER_RADIUS_RATIO = 0.25   # bone cylinder radius / bone length
# [pairs] bone_assign = "smoothed": the skin weights averaged over mesh neighbours this many times
# before a point's bone is chosen, as coarse as a skeleton extractor's weights (the paper's MIA)
COARSE_WEIGHT_ITERATIONS = 10
EXTENT = 0.95             # source and target fit in [-EXTENT, EXTENT]^3 after normalization

# --- cost model of `datagen plan` (per-stage CPU seconds of bench/pair.py: Xbot, 49k faces, one
# core of a 2-core x86_64 machine shared with other work (load ~2.5: its wrap took 0.630 s, 0.491
# on a quiet run), Python 3.11; character loading and retargeting, once per shard, are not
# counted) --------------------------------------------------------------
COST_SOURCE_SECONDS = 0.703   # wrap 0.630 + correspond 0.046 + fps 0.013 + cylinders 0.010 + skin, sample
COST_PAIR_SECONDS = 0.057     # target skin 0.002 + outer sample 0.024 + target stage 0.016 + shard write 0.016
COST_EVAL_SECONDS = 0.28      # ground truth per pair with [eval] on (bench/eval.py, Xbot)
COST_MACHINE = "bench/pair.py and bench/eval.py on one core of a 2-core x86_64 machine (Xbot, 49k faces)"

# --- bytes estimate of `datagen plan` (plan/cli.py): stored bytes / raw bytes per column, measured
# on the shards of manifests/realdata.toml (Xbot, Soldier, Y_Bot, CesiumMan, delfem2: 1.81 MiB per
# pair landed; zstd level 1, byte-stream split); the ground truth's by analogy with the point
# columns. bench/scale.py checks the estimate against what a build writes.
ESTIMATE_JOINTS = 67      # joints per character assumed (Mixamo's 65-67)
STRING_BYTES = 40         # raw bytes of one string value (ids, names)
STORED_FRACTION = {
    "source_points": 0.74, "source_bone": 0.12, "anchor_idx": 0.31, "source_proj": 0.75, "target_proj": 0.75,
    "target_anchors": 0.77, "target_points": 0.84, "completion_anchors": 0.93, "completion_dist": 0.65,
    "bone_names": 0.03, "bone_parents": 0.13, "source_bones": 0.54, "target_bones": 0.54, "bone_radius": 0.49,
    "bone_rigid": 0.30, "to_asset": 0.83, "eval_surface": 0.84, "eval_volume": 0.80, "eval_sdf": 0.75,
    "eval_near": 0.77, "eval_near_sdf": 0.75,
}

# --- loaders --------------------------------------------------------------------------------
MAX_INFLUENCES = 8        # dense top-N skin influences kept per vertex
WEIGHT_SUM_TOLERANCE = 0.01   # rows whose weight sum is off by more than this are counted
MAX_BVH_FRAMES = 10_000_000   # a BVH claiming more frames fails before allocating
MAX_ASSET_BYTES = 2 << 30     # refuse asset files larger than 2 GiB

# --- animation clips (glTF animations, FBX takes; assets/clips.py) ---------------------------
CLIP_FPS = 30.0           # sampling rate of a clip whose keys sit on no regular grid
KEY_TIME_TOL = 1e-4       # seconds: key times closer than this count as one key
MAX_CLIP_FRAMES = 10_000_000  # a clip longer than this many frames at its sampling rate fails

# --- geometric tolerances -------------------------------------------------------------------
EPS_LENGTH = 1e-12        # below this a length counts as zero (normalization guards)
EPS_WEIGHT = 1e-12        # below this a weight sum counts as zero

# --- outer surface (geometry/outer.py) ------------------------------------------------------
OUTER_PROBE_EPS = 1e-3    # probe offset along the normal, fraction of the bbox diagonal
# probe offset of the bind-pose hidden-face decision (outer.bind_hidden_faces: where the targets
# are drawn, and whether a character has hidden parts at all), fraction of the bbox diagonal: so
# small that surface merely touching another part stays outer. At OUTER_PROBE_EPS (1.8 mm on a
# human) the procedural characters' armpits and fingers put 1-19 faces on hidden surface (seeds
# 0-15), none at this offset; Xbot's hidden area is 31 % at either (fast winding = exact there).
OUTER_CONTACT_EPS = 1e-6
# Barnes-Hut accuracy of the per-pose outer test (igl.FastWindingNumberBVH; libigl's default 2):
# 4 us a query instead of 16 on Xbot; max |error| 0.11 (Xbot, Y_Bot), 0.19 (Soldier) against the
# exact winding number on 8000 posed samples, where the test thresholds integers at 0.5.
OUTER_FAST_ACCURACY = 1.0
SAMPLE_OUTER_MAX_ROUNDS = 16   # outer.sample_outer gives up (ValueError) after this many rounds

# --- evaluation ground truth and scoring (datagen/eval/; 3DShape2VecSet's protocol) ----------
EVAL_SURFACE = 50000      # outer-surface samples per target (CD, F-score)
EVAL_VOLUME = 50000       # uniform points in [-1, 1]^3 per target (IoU, SDF-RMSE)
EVAL_NEAR_SIGMAS = (0.005, 0.05)   # near-surface noise, normalized units (half the points each)
EVAL_OVERSAMPLE = 1.5     # first draw of outer candidates on a target, x the count (characters hide ~1/3)
EVAL_PRED_OVERSAMPLE = 1.05  # the same on a prediction (mostly one closed surface); later draws: the keep rate
EVAL_TAU = 0.02           # F-score threshold, normalized units (strict <)
EVAL_PRED_SAMPLES = 50000  # area samples of a predicted mesh
WINDING_EXACT_MARGIN = 0.1    # fast winding numbers this close to 0.5 are recomputed exactly
