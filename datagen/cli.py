"""``datagen`` command line. Each subcommand's work lives in its own module (imported lazily,
so ``datagen --help`` and ``datagen wrap`` do not pay for what they do not use)."""

from __future__ import annotations

import argparse
import importlib
import sys

from .errors import ConfigError, DatagenError

# subcommand -> (module, handler); a handler takes the parsed args and returns an exit code
_HANDLERS = {
    "wrap": ("datagen.wrap", "cmd_wrap"),
    "inspect": ("datagen.assets.inspect", "cmd_inspect"),
    "pose": ("datagen.assets.pose_io", "cmd_pose"),
    "assets": ("datagen.assets.procedural", "cmd_assets"),
    "plan": ("datagen.plan.cli", "cmd_plan"),
    "build": ("datagen.executors.base", "cmd_build"),
    "validate": ("datagen.shards.validate", "cmd_validate"),
    "audit": ("datagen.audit.report", "cmd_audit"),
    "select-stress": ("datagen.audit.report", "cmd_select_stress"),
    "show": ("datagen.show", "cmd_show"),
    "eval": ("datagen.eval.report", "cmd_eval"),
}


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="datagen", description="Training-data synthesis for latent 3D character posing models.")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    s = sub.add_parser("wrap", help="alpha-wrap a mesh file (any format trimesh reads)")
    s.add_argument("mesh")
    s.add_argument("-o", "--out", required=True, help="output mesh (.ply, .obj, .stl, .glb)")
    s.add_argument("--alpha", type=float, default=None, help="alpha (default 0.02 relative)")
    s.add_argument("--offset", type=float, default=None, help="offset (default 0.001 relative)")
    s.add_argument("--absolute", action="store_true",
                   help="alpha and offset in mesh units instead of bbox-diagonal fractions")

    s = sub.add_parser("inspect", help="describe a character or motion file")
    s.add_argument("path")
    s.add_argument("--json", action="store_true", help="print exactly one JSON object")

    s = sub.add_parser("pose", help="pose a character and write the skinned mesh")
    s.add_argument("character")
    g = s.add_mutually_exclusive_group(required=True)
    g.add_argument("--motion", metavar="FILE[#CLIP]",
                   help="a BVH clip, glTF animation or FBX take (name or index; default the first): the "
                        "character's own clips apply directly, other files' are retargeted")
    g.add_argument("--pose", help="POSE.json or inline JSON: joint name or '#<node>' -> quaternion [w, x, y, z] "
                                  "on the scene-graph rest ({} = that rest)")
    t = s.add_mutually_exclusive_group()
    t.add_argument("--frame", type=int, default=None, help="frame of --motion (default 0)")
    t.add_argument("--time", type=float, default=None, metavar="SECONDS",
                   help="time of --motion in the clip's own seconds, with the clip's interpolation")
    s.add_argument("--skinning", choices=("lbs", "dqs"), default="lbs")
    s.add_argument("-o", "--out", required=True, help="OUT.ply | .obj | .glb | .npz")

    s = sub.add_parser("assets", help="write procedural rigged characters and BVH clips")
    s.add_argument("--out", required=True)
    s.add_argument("--characters", type=int, default=4)
    s.add_argument("--seed", type=int, default=0)

    s = sub.add_parser("plan", help="print what a manifest would build, without building")
    s.add_argument("manifest")
    s.add_argument("--list", metavar="FILE.parquet", default=None,
                   help="write every planned pair (pair_id, split, shard, character, source/target clip and frame)")

    s = sub.add_parser("build", help="build the shards of a manifest")
    s.add_argument("manifest")
    s.add_argument("--out", required=True)
    s.add_argument("--jobs", type=int, default=1)
    s.add_argument("--backend", choices=("local", "dask"), default="local")
    s.add_argument("--scheduler", default=None, help="dask scheduler address tcp://HOST:PORT")
    s.add_argument("--pair-timeout", type=float, default=300.0)
    s.add_argument("--force", action="store_true",
                   help="rebuild complete shards too (and a folder that holds another dataset)")
    s.add_argument("--lock-timeout", type=float, default=None, metavar="SECONDS",
                   help="how long to wait for a shard another build is building (default: no limit)")
    s.add_argument("--no-lock", action="store_true",
                   help="take no shard locks (a file system without flock; only one build may write the folder)")
    s.add_argument("--part", default=None, metavar="I/N",
                   help="build only the plan's shards I, I+N, I+2N, ... (0 <= I < N: one element of a job array); "
                        "the build that finds every shard complete writes index.json")
    s.add_argument("--verify", action="store_true",
                   help="re-hash complete shards (sha256 against their markers, --jobs threads) and rebuild those "
                        "that differ (without it a shard is complete when its marker matches the file's stat)")
    s.add_argument("--quiet", action="store_true")

    s = sub.add_parser("validate", help="check shards against the schema and invariants")
    s.add_argument("dir")
    s.add_argument("--jobs", type=int, default=1, help="threads hashing the shards (default 1)")

    s = sub.add_parser("audit", help="alpha-wrap defect audit of shards or a manifest")
    s.add_argument("source", help="SHARD_DIR or MANIFEST")
    s.add_argument("--out", required=True)

    s = sub.add_parser("show", help="one pair on an offline HTML page (points, anchors, cylinders)")
    s.add_argument("dir", help="SHARD_DIR")
    s.add_argument("--pair", required=True, help="the pair id (pair_id column)")
    s.add_argument("-o", "--out", required=True, help="OUT.html")

    s = sub.add_parser("select-stress", help="pick the K pairs with the highest self-contact score")
    s.add_argument("manifest")
    s.add_argument("--count", type=int, default=30)
    s.add_argument("-o", "--out", required=True)

    s = sub.add_parser("eval", help="score predicted meshes against test shards' ground truth (CD, F, IoU, SDF-RMSE)")
    s.add_argument("pred_dir", nargs="?", help="PRED_DIR: one mesh per pair, <safe_id>.<ext>")
    s.add_argument("--gt", required=True, help="SHARD_DIR built with [eval] ground truth")
    s.add_argument("--out", required=True)
    s.add_argument("--split", default="test")
    s.add_argument("--tau", type=float, default=0.02, help="F-score threshold, normalized units (default 0.02)")
    s.add_argument("--frame", choices=("normalized", "asset"), default="normalized",
                   help="coordinates of the predictions (asset: mapped with inv(to_asset))")
    s.add_argument("--stress", default=None, help="MANIFEST whose pairs are the stress subset")
    s.add_argument("--baseline", choices=("clean-target", "source"), default=None,
                   help="score a built-in baseline instead of PRED_DIR")
    s.add_argument("--quiet", action="store_true")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    module, name = _HANDLERS[args.command]
    try:
        handler = getattr(importlib.import_module(module), name)
        return int(handler(args) or 0)
    except ConfigError as e:
        print(f"datagen {args.command}: error: {e}", file=sys.stderr)
        return 1
    except (DatagenError, FileNotFoundError, IsADirectoryError, PermissionError) as e:
        print(f"datagen {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
