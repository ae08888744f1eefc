"""``datagen plan MANIFEST [--list FILE.parquet]``: what a build would produce, nothing built.

Prints the inputs (with a line for each character whose known height is off or whose skin
weights were repaired, as ``inspect`` says: ``input_warning_lines``), pairs, sources and shards per split, the bytes that
will land (the shard schema's columns at the compression ``constants.STORED_FRACTION`` measured
on real shards) and the core-hours (``constants.COST_*``). ``--list`` writes every planned pair (pair_id, split,
shard, character, source and target clip and frame, target index) as one Parquet table.
"""

from __future__ import annotations

import math
import os
import sys

from .. import constants
from ..manifest import load_manifest
from . import make_plan
from .specs import Plan

#: the ``--list`` table's columns
LIST_COLUMNS = ("pair_id", "split", "shard", "character", "source_motion", "source_frame", "target_motion",
                "target_frame", "target_index")


def estimate_pair_bytes(geometry: dict, eval: dict | None = None, n_joints: int = constants.ESTIMATE_JOINTS) -> int:
    """Bytes one pair takes on disk: every column of its shard schema (``eval``: the ground
    truth ``Manifest.eval_for`` gives, None: none) at its stored width and measured
    compression, joint columns for ``n_joints`` joints."""
    from ..record import FIELDS
    from ..shards.schema import _sizes, field_shape, stored_dtype

    sizes = _sizes(geometry["n_points"], geometry["n_anchors"], geometry["n_completion"], eval)
    total = 0.0
    for name, spec in FIELDS.items():
        if spec.optional and sizes[spec.shape[0]] == 0:
            continue
        shape = [n_joints if s == -1 else s for s in field_shape(name, sizes)] if spec.shape else []
        dtype = stored_dtype(name, geometry["point_dtype"])
        width = constants.STRING_BYTES if dtype == "str" else 0.125 if dtype == "bool" else \
            int(dtype[-2:]) // 8 if dtype[-2:].isdigit() else 1
        total += math.prod(shape) * width * constants.STORED_FRACTION.get(name, 1.0)
    return int(total)


def estimate_core_hours(n_sources: int, n_pairs: int, n_eval: int = 0) -> float:
    """Core-hours of a build of ``n_sources`` sources and ``n_pairs`` pairs, ``n_eval`` of them
    with ground truth, by the cost model of ``constants`` (per-stage seconds of bench/pair.py and
    bench/eval.py)."""
    return (n_sources * constants.COST_SOURCE_SECONDS + n_pairs * constants.COST_PAIR_SECONDS
            + n_eval * constants.COST_EVAL_SECONDS) / 3600.0


def check_inputs(plan: Plan) -> None:
    """Warn on stderr about each glob that matched no file; a ``ConfigError`` naming them when
    the manifest found no character or no motion at all (nothing could be built)."""
    from ..errors import ConfigError

    for section, pattern, where in plan.empty_globs:
        print(f"warning: [{section}] glob {pattern!r} matched no file (looked for {where})", file=sys.stderr)
    missing = [what for what, found in (("character", plan.characters), ("motion", plan.motions)) if not found]
    if missing:
        why = (f"expected files at {', '.join(where for _, _, where in plan.empty_globs)}" if plan.empty_globs
               else "the files found hold no clip that moves a node")
        raise ConfigError(f"no input: found no {' and no '.join(missing)} ({why})")


def input_warning_lines(plan: Plan) -> list[str]:
    """One warning per character of the plan that is a humanoid outside
    ``assets.inspect.HUMANOID_HEIGHT_M`` as loaded (units off), naming its id, file and height,
    and one per character whose skin weights were repaired. The plan loads no character (its
    cost follows the pairs, not the collection): the facts are those the machine's cache knows
    (``inspect``, a build's card), and a line counts the characters not checked yet. Procedural
    characters are generated in range."""
    from ..assets.inspect import HUMANOID_HEIGHT_M, input_warnings, repair_text
    from .collect import procedural_dir

    lo, hi = HUMANOID_HEIGHT_M
    heights, repairs, unknown = input_warnings(plan.characters, procedural_dir(plan.manifest),
                                               plan.manifest.characters["strict_weights"], load=False)
    lines = [f"warning: character {ident} ({path}) is a humanoid {h:.3g} m tall as loaded, outside {lo:g}-{hi:g} m; "
             "check its units (unit metadata, armature scale)" for ident, path, h in heights]
    lines += [f"repaired: character {ident} ({path}): {repair_text(r)}" for ident, path, r in repairs]
    if unknown:
        lines.append(f"{unknown} character(s) not checked yet (height, skin weights): `datagen inspect` or a "
                     "build's card checks them")
    return lines


def write_list(plan: Plan, path: str | os.PathLike, batch: int = 1 << 16) -> int:
    """Write every planned pair as a Parquet table (``LIST_COLUMNS``, plan order), ``batch`` rows
    at a time, to a temporary name renamed when complete; returns the rows."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from ..shards.writer import temp_path

    ints = {"source_frame", "target_frame", "target_index"}
    schema = pa.schema([(c, pa.int32() if c in ints else pa.string()) for c in LIST_COLUMNS])
    path = os.fspath(path)
    tmp = temp_path(path)
    rows: list[tuple] = []
    total = 0
    try:
        with pq.ParquetWriter(tmp, schema, compression="zstd") as w:
            def flush():
                w.write_table(pa.table(dict(zip(LIST_COLUMNS, map(list, zip(*rows))))
                                       if rows else {c: [] for c in LIST_COLUMNS}, schema=schema))
                rows.clear()

            for sh in plan.shards:
                name = sh.name
                for s in sh.sources:
                    rows += [(p.pair_id, p.split, name, p.character, p.source.motion, p.source.frame,
                              p.target.motion, p.target.frame, p.target_index) for p in s.pairs]
                if len(rows) >= batch:
                    total += len(rows)
                    flush()
            total += len(rows)
            flush()
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return total


def cmd_plan(args) -> int:
    plan = make_plan(load_manifest(args.manifest))
    check_inputs(plan)
    m = plan.manifest
    print(f"manifest {m.path} (dataset {m.dataset['name']!r}, seed {m.seed})")
    own = f" ({len(plan.clip_owner)} own clips)" if plan.clip_owner else ""
    print(f"  characters: {len(plan.characters)}   motions: {len(plan.motions)}{own}")
    for ident, reason in plan.input_errors.items():
        print(f"  unreadable input {ident}: {reason}")
    for line in input_warning_lines(plan):
        print(f"  {line}")
    per_pair = estimate_pair_bytes(m.geometry)
    total = total_bytes = n_sources = n_eval = 0
    for split in m.splits:
        shards = [s for s in plan.shards if s.split == split]
        n_src = sum(len(s.sources) for s in shards)
        n_pairs = sum(s.n_pairs for s in shards)
        truth = m.eval_for(split)
        split_bytes = n_pairs * estimate_pair_bytes(m.geometry, truth)
        total, total_bytes, n_sources = total + n_pairs, total_bytes + split_bytes, n_sources + n_src
        n_eval += n_pairs if truth else 0
        print(f"  split {split:>12}: {n_pairs} pairs from {n_src} sources in {len(shards)} shards, "
              f"~{split_bytes / 2**20:.1f} MiB" + (" with ground truth" if truth else ""))
    print(f"  total: {total} pairs, ~{total_bytes / 2**20:.1f} MiB ({per_pair / 2**20:.2f} MiB per pair"
          " without ground truth)")
    print(f"  estimate: ~{estimate_core_hours(n_sources, total, n_eval):.3g} core-hours ({n_sources} sources x "
          f"{constants.COST_SOURCE_SECONDS:g} s + {total} pairs x {constants.COST_PAIR_SECONDS:g} s"
          + (f" + {n_eval} ground truths x {constants.COST_EVAL_SECONDS:g} s" if n_eval else "")
          + f", from {constants.COST_MACHINE})")
    if getattr(args, "list", None):
        rows = write_list(plan, args.list)
        print(f"  list: {rows} pairs -> {args.list}")
    return 0
