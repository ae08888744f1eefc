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

# --- animation clips (glTF animations, FBX takes; assets/clips.py) ---------------------------
CLIP_FPS = 30.0           # sampling rate of a clip whose keys sit on no regular grid
KEY_TIME_TOL = 1e-4       # seconds: key times closer than this count as one key
MAX_CLIP_FRAMES = 10_000_000  # a clip longer than this many frames at its sampling rate fails

# --- geometric tolerances -------------------------------------------------------------------
EPS_LENGTH = 1e-12        # below this a length counts as zero (normalization guards)
EPS_WEIGHT = 1e-12        # below this a weight sum counts as zero

# --- outer surface (geometry/outer.py) ------------------------------------------------------
OUTER_PROBE_EPS = 1e-3    # probe offset along the normal, fraction of the bbox diagonal
