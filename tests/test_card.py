"""The output folder opens as it is: the dataset card (Hugging Face convention), `datasets`,
polars and DuckDB read every split and row; the failures table is out of every data glob."""

from __future__ import annotations

import json

import pytest
import yaml

from datagen.cli import main as cli
from datagen.shards.card import licence_files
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
    assert "schema version: 1" in text and "[dataset]" in text and "| `source_points` |" in text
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
    ds = datasets.load_dataset(str(out), cache_dir=str(tmp_path / "hf"))
    assert {k: v.num_rows for k, v in ds.items()} == index["splits"]
    assert sorted(ds["train"]["pair_id"]) == sorted(set(ds["train"]["pair_id"]))
    total = index["rows"]
    assert polars.scan_parquet(f"{out}/*/*.parquet").select(polars.len()).collect().item() == total
    assert duckdb.sql(f"SELECT count(*) FROM read_parquet('{out}/*/*.parquet')").fetchall()[0][0] == total


def test_licence_files_next_to_an_asset(tmp_path):
    for name in ("Fox.glb", "LICENSE-Fox.txt", "LICENSE-other.txt", "COPYING", "readme.txt"):
        (tmp_path / name).write_text("x")
    assert licence_files(tmp_path / "Fox.glb") == ["LICENSE-Fox.txt", "COPYING", "LICENSE-other.txt"]
