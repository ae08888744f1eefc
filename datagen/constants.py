"""Defaults and tolerances in one place (the paper's parameters unless noted)."""

# --- alpha wrap (fractions of the posed source's bounding-box diagonal) -------------------
WRAP_ALPHA = 0.02
WRAP_OFFSET = 0.001

# --- pair synthesis -----------------------------------------------------------------------
N_POINTS = 32768          # surface samples per mesh
N_ANCHORS = 4096          # FPS anchors on the source
N_COMPLETION = 512        # far anchors on the clean target
CYLINDER_RADIUS_RATIO = 0.25   # bone cylinder radius / bone length
EXTENT = 0.95             # source and target fit in [-EXTENT, EXTENT]^3 after normalization

# --- loaders --------------------------------------------------------------------------------
MAX_INFLUENCES = 8        # dense top-N skin influences kept per vertex
WEIGHT_SUM_TOLERANCE = 0.01   # rows whose weight sum is off by more than this are counted
MAX_BVH_FRAMES = 10_000_000   # a BVH claiming more frames fails before allocating
MAX_ASSET_BYTES = 2 << 30     # refuse asset files larger than 2 GiB

# --- geometric tolerances -------------------------------------------------------------------
EPS_LENGTH = 1e-12        # below this a length counts as zero (normalization guards)
EPS_WEIGHT = 1e-12        # below this a weight sum counts as zero

# --- outer surface (geometry/outer.py) ------------------------------------------------------
OUTER_PROBE_EPS = 1e-3    # probe offset along the normal, fraction of the bbox diagonal

# --- evaluation ground truth and scoring (datagen/eval/; 3DShape2VecSet's protocol) ----------
EVAL_SURFACE = 50000      # outer-surface samples per target (CD, F-score)
EVAL_VOLUME = 50000       # uniform points in [-1, 1]^3 per target (IoU, SDF-RMSE)
EVAL_NEAR_SIGMAS = (0.005, 0.05)   # near-surface noise, normalized units (half the points each)
EVAL_OVERSAMPLE = 1.5     # first draw of outer candidates on a target, x the count (characters hide ~1/3)
EVAL_PRED_OVERSAMPLE = 1.05  # the same on a prediction (mostly one closed surface); later draws: the keep rate
EVAL_TAU = 0.02           # F-score threshold, normalized units (strict <)
EVAL_PRED_SAMPLES = 50000  # area samples of a predicted mesh
WINDING_EXACT_MARGIN = 0.1    # fast winding numbers this close to 0.5 are recomputed exactly
