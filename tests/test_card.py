"""The output folder opens as it is: the dataset card (Hugging Face convention), `datasets`,
polars and DuckDB read every split and row; the failures table is out of every data glob."""

from __future__ import annotations

import json

import pyarrow.parquet as pq
import pytest
import yaml

from datagen.cli import main as cli
from datagen.shards.schema import SCHEMA_VERSION, duckdb_pairs_sql, pair_columns
from datagen.shards.writer import FAILURES_PATH

from test_build import DEMO_LIKE, manifest


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("card")
    mp = tmp / "m.toml"
    mp.write_text(DEMO_LIKE + "[geometry]\nn_points = 512\nn_anchors = 64\nn_completion = 16\nwrap = false\n")
    out = tmp / "out"
    assert cli(["build", str(mp), "--out", str(out), "--quiet"]) == 0
    return out, json.loads((out / "index.json").read_text())


def _front_matter(text: str) -> dict:
    assert text.startswith("---\n")
    return yaml.safe_load(text.split("---\n", 2)[1])


def test_card_front_matter_lists_every_split(built):
    out, index = built
    text = (out / "README.md").read_text()
    meta = _front_matter(text)
    (config,) = meta["configs"]
    assert {d["split"]: d["path"] for d in config["data_files"]} == {s: f"{s}/*.parquet" for s in index["splits"]}
    for split, rows in index["splits"].items():
        assert f"| {split} | {rows} |" in text
    assert f"schema version: {SCHEMA_VERSION}" in text and "[dataset]" in text and "| `source_points` |" in text
    assert "procedural (datagen" in text  # the procedural assets are listed as generated


def test_failures_table_is_out_of_the_data_globs(built):
    out, index = built
    assert index["failures"] == FAILURES_PATH and (out / FAILURES_PATH).is_file()
    assert not list(out.glob("*.parquet")) and not [p for p in out.glob("*/*.parquet") if "failures" in p.name]


def test_datasets_polars_duckdb_read_every_row(built, tmp_path, monkeypatch):
    datasets = pytest.importorskip("datasets", reason="datasets is a dev extra (pip install .[dev]); skipped without it")
    polars = pytest.importorskip("polars", reason="polars is a dev extra (pip install .[dev]); skipped without it")
    duckdb = pytest.importorskip("duckdb", reason="duckdb is a dev extra (pip install .[dev]); skipped without it")
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("HF_DATASETS_OFFLINE", "1")
    out, index = built
    ds = datasets.load_dataset(str(out), cache_dir=str(tmp_path / "hf"))  # one row per source
    assert {k: sum(map(len, v["pair_id"])) for k, v in ds.items()} == index["splits"]
    ids = [pid for row in ds["train"]["pair_id"] for pid in row]
    assert sorted(ids) == sorted(set(ids))
    total = index["rows"]
    text = (out / "README.md").read_text()
    pairs = pair_columns(pq.read_schema(next(out.glob("train/*.parquet"))))
    assert f"explode({pairs})" in text  # the card's polars one-liner: one row per pair
    assert polars.scan_parquet(f"{out}/*/*.parquet").explode(pairs).select(polars.len()).collect().item() == total
    sql = duckdb_pairs_sql(f"{out}/*/*.parquet")
    assert duckdb_pairs_sql("OUT/*/*.parquet") in text  # the card's DuckDB one-liner
    assert duckdb.sql(f"SELECT count(*), count(DISTINCT pair_id) FROM ({sql})").fetchall()[0] == (total, total)


# --- licences per asset, height warnings ---------------------------------------------------------------
def test_licences_that_name_each_asset(tmp_path):
    from types import SimpleNamespace

    from datagen.shards.card import FOLDER_LICENCE, _assets_section, asset_licences
    from test_gltf import Gltf

    g = Gltf()
    g.doc["asset"]["copyright"] = "2024 Jane Doe, CC-BY-4.0"
    g.glb(tmp_path / "alpha.glb")
    for name in ("beta.glb", "gamma.glb"):
        Gltf().glb(tmp_path / name)
    for name in ("LICENSE-alpha.txt", "LICENSE-alphabet.txt", "LICENSE-CC0.txt"):
        (tmp_path / name).write_text("licence text")
    (tmp_path / "manifest.json").write_text(json.dumps([
        {"dest": "beta.glb", "license": "CC0-1.0 (upstream LICENSE.md)", "license_files": ["LICENSE-CC0.txt"]},
        {"dest": "elsewhere/gamma.glb", "license": "MIT"}]))  # another gamma.glb: not this one
    alpha = asset_licences(tmp_path / "alpha.glb")  # named by stem (not by LICENSE-alphabet.txt), states its own
    assert (alpha.files, alpha.listed, alpha.folder) == (["LICENSE-alpha.txt"], [], [])
    assert alpha.states == ["copyright: 2024 Jane Doe, CC-BY-4.0"]
    beta = asset_licences(tmp_path / "beta.glb")  # named by the manifest's entry
    assert (beta.files, beta.listed, beta.folder, beta.states) == (
        ["LICENSE-CC0.txt"], ["manifest.json: CC0-1.0 (upstream LICENSE.md)"], [], [])
    gamma = asset_licences(tmp_path / "gamma.glb")  # named by nothing: the folder's, marked
    assert (gamma.files, gamma.listed) == ([], [])
    assert gamma.folder == ["LICENSE-CC0.txt", "LICENSE-alpha.txt", "LICENSE-alphabet.txt"]
    assert gamma.text().endswith(f"`LICENSE-alphabet.txt` ({FOLDER_LICENCE})")

    # a SOURCES.md table in the folder above, naming the asset by its path and giving a licence column
    sub = tmp_path / "characters"
    sub.mkdir()
    Gltf().glb(sub / "delta.glb")
    (tmp_path / "SOURCES.md").write_text("# Sources\n\n| File | Licence (as stated) | Size |\n|---|---|---|\n"
                                         "| other/characters/delta.glb | GPL | 1 |\n"  # not this delta.glb
                                         f"| {tmp_path.name}/characters/delta.glb | CC-BY-4.0; (c) 2020 X | 12 |\n")
    delta = asset_licences(sub / "delta.glb")
    assert (delta.files, delta.listed, delta.folder) == ([], ["../SOURCES.md: CC-BY-4.0; (c) 2020 X"], [])

    plan = SimpleNamespace(characters={n: str(tmp_path / n) for n in ("alpha.glb", "beta.glb", "gamma.glb")},
                           motions={"delta#0": f"{sub / 'delta.glb'}#0"})
    rows = {r.split(" | ")[1]: r for r in _assets_section(plan, None) if r.startswith("| character") or
            r.startswith("| motion")}
    assert rows["`alpha.glb`"] == ("| character | `alpha.glb` | `alpha.glb` | `LICENSE-alpha.txt`; the file states: "
                                   "copyright: 2024 Jane Doe, CC-BY-4.0 |")
    assert rows["`beta.glb`"] == ("| character | `beta.glb` | `beta.glb` | `LICENSE-CC0.txt`; manifest.json: CC0-1.0 "
                                  "(upstream LICENSE.md) |")
    assert f"({FOLDER_LICENCE})" in rows["`gamma.glb`"]
    assert rows["`delta#0`"] == "| motion | `delta#0` | `delta.glb#0` | ../SOURCES.md: CC-BY-4.0; (c) 2020 X |"


def test_real_licences_and_fbx_document_info(realdata):
    from datagen.shards.card import asset_licences

    cesium = asset_licences(realdata / "characters" / "CesiumMan.glb")
    assert cesium.files[:2] == ["LICENSE-Khronos-CesiumMan-README.txt", "LICENSE-Khronos-CesiumMan.txt"]
    assert "LICENSE-Khronos-CC-BY-TM.txt" in cesium.files and cesium.folder == []  # from manifest.json
    assert any(s.startswith("../SOURCES.md, ../manifest.json: LicenseRef-CC-BY-TM") for s in cesium.listed)
    ybot = asset_licences(realdata / "characters" / "Y_Bot.fbx")
    assert ybot.states == ["Original|ApplicationName: mixamo.com (Mixamo, Inc.)"]
    assert r"Original\|ApplicationName" in ybot.text()  # escaped for the table


def test_card_warns_about_a_humanoid_of_28_m(tmp_path):
    from types import SimpleNamespace

    from datagen.shards.card import _warnings_section
    from test_inspect import scaled_rig

    big, ok = scaled_rig(tmp_path / "giant.glb", 28.0), scaled_rig(tmp_path / "person.glb", 1.7)
    plan = SimpleNamespace(characters={"giant": str(big), "person": str(ok)}, motions={},
                           manifest=SimpleNamespace(characters={"strict_weights": False}))
    assert _warnings_section(plan, None) == [
        "## Warnings", "",
        "- character `giant` (`giant.glb`): a humanoid 28 m tall as loaded, outside 0.5-2.6 m; check its units "
        "(unit metadata, armature scale)", ""]
    assert _warnings_section(plan, tmp_path) == []  # under the procedural folder: not looked at
    plan.characters = {"person": str(ok)}
    assert _warnings_section(plan, None) == []
