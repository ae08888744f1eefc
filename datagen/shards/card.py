"""The dataset card: ``OUT/README.md`` of a built shard folder, in the Hugging Face convention.

YAML front matter with ``configs`` (one ``data_files`` entry per split, ``<split>/*.parquet``), so
``datasets.load_dataset(OUT)`` returns the manifest's splits as they are; then what a reader of the
folder needs: schema version, rows per split, the manifest (hash and text), the tool, CGAL and
pyarrow versions, the source assets with their licences (``asset_licences``: the licence files
that name each asset, by its stem in their name or by a ``manifest.json`` / ``SOURCES*`` entry,
and what the file itself states; the folder's other licence files, marked as such, only where
nothing names the asset), warnings (humanoids whose height says their units are off), how to read
the shards with pyarrow / polars / DuckDB / datasets, and the fields table from ``record.FIELDS``.

The card is text made from the plan, the index and the input files only (no clock, no host
names), so the same build gives the same card.
"""

from __future__ import annotations

import json
import re
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

import pyarrow as pa

from .. import __version__
from ..record import FIELDS
from .schema import SCHEMA_VERSION, cgal_version, duckdb_pairs_sql, pair_columns

CARD_NAME = "README.md"
#: files next to an asset that count as its licence (LICENSE*, LICENCE*, COPYING*, NOTICE*)
_LICENCE_RE = re.compile(r"^(licen[cs]e|copying|notice)", re.I)
#: files whose entries name assets and their licences (``manifest.json``, ``SOURCES.md``, ...),
#: looked for in an asset's folder and the folder above it
_LISTING_RE = re.compile(r"^(manifest\.json|sources[^/]*)$", re.I)
#: keys of a listing entry that name its asset, give its licence, list its licence files
_ENTRY_NAMES = ("dest", "file", "filename", "name", "path", "asset")
_ENTRY_LICENCE = ("license", "licence", "license_name", "licenseName", "spdx")
_ENTRY_FILES = ("license_files", "licence_files", "license_file", "licence_file")
FOLDER_LICENCE = "folder licence, not naming the asset"


def _yaml_str(s: str) -> str:
    """A YAML double-quoted scalar (JSON strings are valid YAML)."""
    return json.dumps(str(s))


def _folder_licences(folder: Path) -> list[str]:
    """Licence files in ``folder`` (names only, sorted)."""
    try:
        return sorted(q.name for q in folder.iterdir() if _LICENCE_RE.match(q.name) and q.is_file())
    except OSError:
        return []


def names_asset(entry: str, asset: str | Path) -> bool:
    """Whether a listing's file entry (``CesiumMan.glb``, ``shared/realdata/characters/CesiumMan.glb``)
    names ``asset``: its path components are the last components of the asset's absolute path."""
    parts = [q for q in PurePosixPath(str(entry).strip().strip("`").replace("\\", "/")).parts if q not in (".", "/")]
    whole = Path(asset).absolute().parts
    return bool(parts) and len(parts) <= len(whole) and list(whole[-len(parts):]) == parts


def stem_names(licence: str, asset: str | Path) -> bool:
    """Whether a licence file's name names ``asset`` by its stem, as a whole word
    (``LICENSE-Khronos-CesiumMan.txt`` names ``CesiumMan.glb``, not ``Man.glb``); any case."""
    stem = re.escape(Path(asset).stem.lower())
    return bool(stem) and re.search(rf"(?<![a-z0-9]){stem}(?![a-z0-9])", licence.lower()) is not None


def _text_of(value) -> str:
    if isinstance(value, list):
        return "; ".join(str(v) for v in value if isinstance(v, (str, int, float)))
    return str(value) if isinstance(value, (str, int, float)) else ""


def _json_entries(doc) -> list[dict]:
    """The entries of a JSON listing: a list of objects, an object holding such lists, an object
    keyed by file name, or one entry."""
    if isinstance(doc, list):
        return [e for e in doc if isinstance(e, dict)]
    if not isinstance(doc, dict):
        return []
    if any(k in doc for k in _ENTRY_LICENCE + _ENTRY_FILES):
        return [doc]
    out = []
    for key, value in doc.items():
        if isinstance(value, list):
            out += [e for e in value if isinstance(e, dict)]
        elif isinstance(value, dict):
            out.append({"file": key, **value})
    return out


def _table_entries(text: str) -> list[dict]:
    """The rows of the Markdown tables of ``text`` that have a licence column, as entries
    {"cells": [...], "license": the licence cell}."""
    out, header = [], None
    for line in text.splitlines() + [""]:
        if not line.lstrip().startswith("|"):
            header = None
            continue
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if header is None:
            header = cells
        elif all(set(c) <= set("-: ") for c in cells):
            continue
        else:
            col = next((i for i, h in enumerate(header) if "licen" in h.lower()), None)
            if col is not None and col < len(cells):
                out.append({"cells": cells, "license": cells[col]})
    return out


def _listing_entries(path: Path) -> list[dict]:
    """The entries of one listing file (JSON, else Markdown tables); [] when unreadable."""
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError:
        return []
    if path.suffix.lower() == ".json":
        try:
            return _json_entries(json.loads(text))
        except ValueError:
            return []
    return _table_entries(text)


@dataclass
class AssetLicence:
    """What says under which terms an asset may be used (``asset_licences``).

    files : licence files naming the asset (its stem in their name, then those its listing
      entries name), names only. listed : "<listing files>: <licence>" of each licence text the
      listing entries naming the asset give. states : what the asset file itself states (``inspect.asset_statements``).
    folder : the folder's licence files, only when no file and no listing names the asset.
    """

    files: list[str] = field(default_factory=list)
    listed: list[str] = field(default_factory=list)
    states: list[str] = field(default_factory=list)
    folder: list[str] = field(default_factory=list)

    def text(self) -> str:
        """The card's cell: the parts found, or "none found: check the source's terms"."""
        parts = []
        if self.files:
            parts.append(", ".join(f"`{n}`" for n in self.files))
        parts += self.listed
        if self.states:
            parts.append("the file states: " + "; ".join(self.states))
        if self.folder:
            parts.append(", ".join(f"`{n}`" for n in self.folder) + f" ({FOLDER_LICENCE})")
        return _cell("; ".join(parts) or "none found: check the source's terms")


def _cell(text: str) -> str:
    """Text safe in a Markdown table cell (one line, ``|`` escaped)."""
    return " ".join(str(text).split()).replace("|", "\\|")


def _entry_keys(entry: dict) -> list[str]:
    """The strings of a listing entry that may name an asset file."""
    keys = [entry.get(k) for k in _ENTRY_NAMES] + list(entry.get("cells", []))
    return [k for k in keys if isinstance(k, str)]


def _indexed(entries: list[dict]) -> tuple[list[dict], dict[str, list[int]]]:
    """(entries, file name -> the indices of the entries with a key ending in it, in order): what
    ``names_asset`` can match, looked up per asset instead of scanning every entry."""
    by_file: dict[str, list[int]] = {}
    for i, e in enumerate(entries):
        for k in _entry_keys(e):
            last = PurePosixPath(k.strip().strip("`").replace("\\", "/")).name
            if last and i not in by_file.setdefault(last, [])[-1:]:
                by_file[last].append(i)
    return entries, by_file


def asset_licences(asset: str | Path, memo: dict | None = None) -> AssetLicence:
    """The licences of ``asset`` (a file; ``FILE#CLIP`` is its file): the licence files in its
    folder that name it by stem (``stem_names``), the entries of the ``manifest.json`` /
    ``SOURCES*`` listings in its folder and the folder above that name it (``names_asset``: their
    licence text and licence files), what the file itself states (``inspect.asset_statements``:
    glTF ``asset.copyright``, VRM ``meta``, FBX document info), and the folder's licence files
    only when nothing names the asset (``AssetLicence.folder``, marked "folder licence, not
    naming the asset"). ``memo``: listings and statements read once per folder / file, reused
    across calls (a card of 30,000 assets lists each folder once)."""
    from ..assets.clips import split_clip_ref
    from ..assets.inspect import asset_statements

    memo = {} if memo is None else memo
    p = Path(split_clip_ref(str(asset))[0])
    folder = p.parent
    if ("licences", folder) not in memo:
        memo["licences", folder] = _folder_licences(folder)
    lic = AssetLicence()
    lic.files = [n for n in memo["licences", folder] if stem_names(n, p)]
    said: dict[str, list[str]] = {}  # licence text -> the listings saying it
    for where in dict.fromkeys((folder, folder.parent)):
        if ("listings", where) not in memo:
            try:
                names = sorted(q.name for q in where.iterdir() if _LISTING_RE.match(q.name) and q.is_file())
            except OSError:
                names = []
            memo["listings", where] = [(n, *_indexed(_listing_entries(where / n))) for n in names]
        for name, entries, by_file in memo["listings", where]:
            label = name if where == folder else f"../{name}"
            for i in by_file.get(p.name, ()):  # the entries whose names end in the asset's file name
                e = entries[i]
                if not any(names_asset(k, p) for k in _entry_keys(e)):
                    continue
                text = next((_text_of(e[k]) for k in _ENTRY_LICENCE if _text_of(e.get(k))), "")
                if text and label not in said.setdefault(text, []):
                    said[text].append(label)
                for k in _ENTRY_FILES:
                    got = e.get(k)
                    for n in [got] if isinstance(got, str) else got if isinstance(got, list) else []:
                        if isinstance(n, str) and n and n not in lic.files:
                            lic.files.append(n)
    lic.listed = [f"{', '.join(labels)}: {text}" for text, labels in said.items()]
    if ("states", p) not in memo:
        memo["states", p] = asset_statements(p)
    lic.states = list(memo["states", p])
    if not lic.files and not lic.listed:
        lic.folder = list(memo["licences", folder])
    return lic


def _assets_section(plan, procedural_root: Path | None) -> list[str]:
    lines = ["## Source assets", "",
             "| kind | id | file | licence (files naming it, listings, what the file states) |", "|---|---|---|---|"]
    memo: dict = {}
    for kind, items in (("character", plan.characters), ("motion", plan.motions)):
        for ident, path in items.items():
            if procedural_root is not None and Path(path).resolve().is_relative_to(procedural_root):
                lines.append(f"| {kind} | `{ident}` | procedural (datagen {__version__}) | generated, no third-party licence |")
                continue
            lines.append(f"| {kind} | `{ident}` | `{Path(path).name}` | {asset_licences(path, memo).text()} |")
    return lines


def _warnings_section(plan, procedural_root: Path | None) -> list[str]:
    """"## Warnings": each humanoid character whose height as loaded is outside
    ``inspect.HUMANOID_HEIGHT_M`` (its units are off), naming its file and height, and each
    character whose skin weights were repaired, with the counts; [] for none."""
    from ..assets.inspect import HUMANOID_HEIGHT_M, input_warnings, repair_text

    lo, hi = HUMANOID_HEIGHT_M
    heights, repairs, _ = input_warnings(plan.characters, procedural_root, plan.manifest.characters["strict_weights"])
    if not heights and not repairs:
        return []
    return ["## Warnings", ""] + [
        f"- character `{ident}` (`{Path(path).name}`): a humanoid {h:.3g} m tall as loaded, outside "
        f"{lo:g}-{hi:g} m; check its units (unit metadata, armature scale)" for ident, path, h in heights] + [
        f"- character `{ident}` (`{Path(path).name}`): skin weights repaired: {repair_text(r)}"
        for ident, path, r in repairs] + [""]


def _fields_section(schema: pa.Schema | None) -> list[str]:
    lines = ["## Fields", "", "One row per (character, source pose), holding its targets: a sample is one "
             "(character, source pose, target pose) pair. Columns *per source* hold the source's values once; "
             "columns *per pair* are lists with one element per target, in the order of the pairs; *derived* "
             "fields are not stored (the reader computes them from the stored ones, as the builder did). "
             "Coordinates are in the source's normalized frame, shared by its pairs (`to_asset` maps them back "
             "to the asset's); arrays are flat `fixed_size_list` columns with their shape in the field metadata.",
             "", "| column | per | type | shape | meaning |", "|---|---|---|---|---|"]
    names = [n for n in FIELDS if schema is None or n in schema.names or FIELDS[n].per == "derived"]
    for name in names:
        spec = FIELDS.get(name)
        if spec is None:
            continue
        dtype = spec.dtype
        if schema is not None and name in schema.names:
            md = schema.field(name).metadata or {}
            dtype = md.get(b"dtype", dtype.encode()).decode()
        shape = "(" + ", ".join(map(str, spec.shape)) + ("," if len(spec.shape) == 1 else "") + ")" if spec.shape else "scalar"
        lines.append(f"| `{name}` | {spec.per} | {dtype} | {shape} | {spec.doc} |")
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
        "import polars as pl; pl.scan_parquet(\"OUT/*/*.parquet\")       # one row per source (splits of one schema)",
        f"pl.scan_parquet(\"OUT/{next(iter(splits), 'train')}/*.parquet\").explode({pair_columns(schema)})"
        "   # one row per pair",
        f"import duckdb; duckdb.sql(\"{duckdb_pairs_sql('OUT/*/*.parquet', schema)}\")   # one row per pair",
        "from datagen.reader import PairDataset; PairDataset(\"OUT\", split=\"train\", batch_size=8)   # torch, "
        "one sample per pair",
        "```", "",
        *_assets_section(plan, procedural_root), "",
        *_warnings_section(plan, procedural_root),
        "## Manifest", "", f"{fence}toml", manifest_text.rstrip("\n"), fence, "",
        *_fields_section(schema), "",
    ]
    return "\n".join(yaml + lines)
