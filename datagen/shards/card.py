"""The dataset card: ``OUT/README.md`` of a built shard folder, in the Hugging Face convention.

YAML front matter with ``configs`` (one ``data_files`` entry per split, ``<split>/*.parquet``), so
``datasets.load_dataset(OUT)`` returns the manifest's splits as they are; then what a reader of the
folder needs: schema version, rows per split, the manifest (hash and text), the tool, CGAL and
pyarrow versions, the source assets with the licence files found next to them, how to read the
shards with pyarrow / polars / DuckDB / datasets, and the fields table from ``record.FIELDS``.

The card is text made from the plan and the index only (no clock, no host names), so the same
build gives the same card.
"""

from __future__ import annotations

import json
import re
from collections import Counter
from pathlib import Path

import pyarrow as pa

from .. import __version__
from ..record import FIELDS
from .schema import SCHEMA_VERSION, cgal_version

CARD_NAME = "README.md"
#: files next to an asset that count as its licence (LICENSE*, LICENCE*, COPYING*, NOTICE*)
_LICENCE_RE = re.compile(r"^(licen[cs]e|copying|notice)", re.I)


def _yaml_str(s: str) -> str:
    """A YAML double-quoted scalar (JSON strings are valid YAML)."""
    return json.dumps(str(s))


def _folder_licences(folder: Path) -> list[str]:
    """Licence files in ``folder`` (names only, sorted)."""
    try:
        return sorted(q.name for q in folder.iterdir() if _LICENCE_RE.match(q.name) and q.is_file())
    except OSError:
        return []


def licence_files(asset: str | Path, folders: dict[Path, list[str]] | None = None) -> list[str]:
    """Licence files in the folder of ``asset`` (names only, sorted), those naming the asset's
    stem first. ``folders``: folder -> its licence files, filled and reused across calls (one
    listing per folder, not per asset, for a card of 30,000 assets in one folder)."""
    p = Path(asset)
    folders = {} if folders is None else folders
    if p.parent not in folders:
        folders[p.parent] = _folder_licences(p.parent)
    stem = p.stem.lower()
    return sorted(folders[p.parent], key=lambda n: (stem not in n.lower(), n))


def _assets_section(plan, procedural_root: Path | None) -> list[str]:
    lines = ["## Source assets", "",
             "| kind | id | file | licence files next to it |", "|---|---|---|---|"]
    folders: dict[Path, list[str]] = {}
    for kind, items in (("character", plan.characters), ("motion", plan.motions)):
        for ident, path in items.items():
            if procedural_root is not None and Path(path).resolve().is_relative_to(procedural_root):
                lines.append(f"| {kind} | `{ident}` | procedural (datagen {__version__}) | generated, no third-party licence |")
                continue
            lic = ", ".join(f"`{n}`" for n in licence_files(path, folders)) or "none found: check the source's terms"
            lines.append(f"| {kind} | `{ident}` | `{Path(path).name}` | {lic} |")
    return lines


def _fields_section(schema: pa.Schema | None) -> list[str]:
    lines = ["## Fields", "", "One row per (character, source pose, target pose) pair. Coordinates are in the "
             "pair's normalized frame (`to_asset` maps them back to the asset's); arrays are flat "
             "`fixed_size_list` columns with their shape in the field metadata.", "",
             "| column | type | shape | meaning |", "|---|---|---|---|"]
    names = schema.names if schema is not None else list(FIELDS)
    for name in names:
        spec = FIELDS.get(name)
        if spec is None:
            continue
        dtype = spec.dtype
        if schema is not None:
            md = schema.field(name).metadata or {}
            dtype = md.get(b"dtype", dtype.encode()).decode()
        shape = "(" + ", ".join(map(str, spec.shape)) + ("," if len(spec.shape) == 1 else "") + ")" if spec.shape else "scalar"
        lines.append(f"| `{name}` | {dtype} | {shape} | {spec.doc} |")
    return lines


def variant(m) -> str:
    """The data variant a manifest builds, in the words of the paper's ablation table."""
    g, p = m.geometry, m.pairs
    parts = [f"skeleton as {'cylinders' if g['projection'] == 'cylinder' else 'lines'}",
             "alpha-wrapped sources" if g["wrap"] else "no alpha-wrap", f"{p['skinning'].upper()} skinning"]
    if p["bone_noise"] or p["bone_assign"] != "weights":
        parts.append(f"noisy skeleton (joints off by {p['bone_noise']:g} x bone length, "
                     f"bones from {'smoothed' if p['bone_assign'] == 'smoothed' else 'skin'} weights)")
    truth = [s for s in m.splits if m.eval_for(s)]
    if truth:
        sets = [what for key, what in (("surface", "surface"), ("volume", "volume SDF"), ("near", "near-surface SDF"))
                if m.eval[key]]
        parts.append(f"ground truth ({', '.join(sets)} samples) on {', '.join(truth)}")
    return "; ".join(parts)


def dataset_card(plan, index: dict, schema: pa.Schema | None, n_failures: int,
                 procedural_root: Path | None = None) -> str:
    """The card's text.

    plan : ``manifest.Plan`` that was built; index : the ``index.json`` body just written
    (splits, shards, failures path); schema : the Arrow schema of the shards (None when no
    shard was built); n_failures : pairs that failed; procedural_root : folder of the
    procedural assets (listed as generated).
    """
    m = plan.manifest
    splits = index["splits"]
    yaml = ["---", "configs:", "- config_name: default", "  data_files:"]
    for split in splits:
        yaml += [f"  - split: {_yaml_str(split)}", f"    path: {_yaml_str(f'{split}/*.parquet')}"]
    yaml += ["tags:", "- 3d", "- character-posing", "- point-cloud", "- datagen",
             f"pretty_name: {_yaml_str(m.dataset['name'])}", "---", ""]
    manifest_text = m.path.read_text(encoding="utf-8")
    fence = "```"
    while fence in manifest_text:
        fence += "`"
    lines = [
        f"# {m.dataset['name']}", "",
        "Training pairs for latent 3D character posing models, synthesized by "
        f"datagen {__version__} (CGAL {cgal_version()}, pyarrow {pa.__version__}).",
        "", "| split | rows | shards |", "|---|---|---|",
    ]
    shards_of = Counter(s["split"] for s in index["shards"])
    for split, rows in splits.items():
        lines.append(f"| {split} | {rows} | {shards_of[split]} |")
    lines += [
        "", f"- schema version: {SCHEMA_VERSION}",
        f"- manifest: `{m.path.name}`, sha256 of its text `{m.text_sha256}`",
        f"- build hash (manifest and resolved inputs): `{plan.manifest_hash}`",
        f"- parameters hash (what each pair depends on besides its inputs): `{plan.params_hash}`",
        f"- seed: {m.seed}",
        f"- variant: {variant(m)}",
        f"- failed pairs: {n_failures}, listed in `{index['failures']}` (pair id, stage, exception, message)",
        "- `index.json`: every shard with its split, rows, bytes and sha256 (written last)", "",
        "## Reading", "", "```python",
        "import datasets; ds = datasets.load_dataset(\"OUT\")           # the splits above",
        "import polars as pl; pl.scan_parquet(\"OUT/*/*.parquet\")       # every row of every split",
        "import duckdb; duckdb.sql(\"SELECT count(*) FROM read_parquet('OUT/*/*.parquet')\")",
        "from datagen.reader import PairDataset; PairDataset(\"OUT\", split=\"train\")   # torch",
        "```", "",
        *_assets_section(plan, procedural_root), "",
        "## Manifest", "", f"{fence}toml", manifest_text.rstrip("\n"), fence, "",
        *_fields_section(schema), "",
    ]
    return "\n".join(yaml + lines)
