"""Skin weights repaired, not refused: NaN / inf / negative entries are dropped and their rows
renormalized, rows left empty take their nearest weighted vertex's row, the counts are on the
character (``Character.weight_repairs``, the load report) and in ``datagen inspect``;
``strict`` (a manifest's ``strict_weights = true``) refuses with the file and the count."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest

from datagen.assets.loader import load_character
from datagen.assets.weights import clean_weights
from datagen.cli import main
from datagen.errors import SkinError
from tests.conftest import realdata_file

FULL_NAN = 3      # rows whose every slot becomes NaN: filled from a neighbour
PARTIAL_NAN = 3   # rows whose largest slot becomes NaN (one more slot stays positive): renormalized


def _glb_chunks(data: bytes) -> tuple[dict, int]:
    """(JSON document, offset of the BIN chunk's data) of a GLB file's bytes."""
    n = struct.unpack("<I", data[12:16])[0]
    doc = json.loads(data[20:20 + n])
    return doc, 20 + n + 8


def _pick_vertices(c) -> tuple[np.ndarray, np.ndarray]:
    """Vertices to poke: ``FULL_NAN`` whose nearest other vertex is unambiguous (the second nearest
    is 1.5 times as far, so any exact search agrees), and ``PARTIAL_NAN`` with two or more
    influences, all 50+ vertices apart (none is another's nearest weighted vertex)."""
    v = c.vertices
    n_live = (c.skin_weights > 0).sum(axis=1)
    full, partial = [], []
    for i in range(0, len(v), 53):
        d = np.linalg.norm(v - v[i], axis=1)
        d[i] = np.inf
        d1, d2 = np.partition(d, 1)[:2]
        if len(full) < FULL_NAN and d1 > 0 and d2 > 1.5 * d1:
            full.append(i)
        elif len(partial) < PARTIAL_NAN and n_live[i] >= 2:
            partial.append(i)
    assert len(full) == FULL_NAN and len(partial) == PARTIAL_NAN
    return np.array(full), np.array(partial)


@pytest.fixture(scope="module")
def poked(tmp_path_factory):
    """CesiumMan.glb with NaN skin weights on 6 vertices (file bytes patched), the original
    character, and the poked vertices."""
    src = realdata_file("CesiumMan.glb")
    original = load_character(src)
    full, partial = _pick_vertices(original)
    data = bytearray(src.read_bytes())
    doc, bin0 = _glb_chunks(bytes(data))
    acc = doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"]["WEIGHTS_0"]]
    view = doc["bufferViews"][acc["bufferView"]]
    assert acc["componentType"] == 5126 and acc["type"] == "VEC4"
    start = bin0 + view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    stride = view.get("byteStride", 16)
    for i in np.concatenate([full, partial]):
        at = start + int(i) * stride
        w = np.frombuffer(bytes(data[at:at + 16]), dtype="<f4").copy()
        if i in full:
            w[:] = np.nan
        else:
            w[int(np.argmax(w))] = np.nan
        data[at:at + 16] = w.astype("<f4").tobytes()
    path = tmp_path_factory.mktemp("nan") / "CesiumMan_nan.glb"
    path.write_bytes(bytes(data))
    return path, original, full, partial


def test_nan_rows_are_repaired_and_counted(poked):
    path, original, full, partial = poked
    c = load_character(path)
    n_dropped = 4 * FULL_NAN + PARTIAL_NAN
    assert c.weight_repairs == {"entries_dropped": n_dropped, "rows_renormalized": PARTIAL_NAN,
                                "rows_filled": FULL_NAN}
    r = c.report
    assert (r["weights_entries_nonfinite"], r["weights_entries_negative"]) == (n_dropped, 0)
    assert (r["weights_rows_repaired"], r["weights_rows_emptied"]) == (FULL_NAN + PARTIAL_NAN, FULL_NAN)
    assert np.isfinite(c.skin_weights).all() and (c.skin_weights >= 0).all()
    assert np.allclose(c.skin_weights.sum(axis=1), 1.0, atol=1e-12)
    poked_rows = np.concatenate([full, partial])
    others = np.setdiff1d(np.arange(len(c.vertices)), poked_rows)
    assert np.array_equal(c.skin_weights[others], original.skin_weights[others])  # nothing else moves
    assert np.array_equal(c.skin_joints[others], original.skin_joints[others])
    for i in full:  # the nearest weighted vertex, by an exhaustive search
        d = np.linalg.norm(original.vertices - original.vertices[i], axis=1)
        d[poked_rows] = np.inf
        near = int(np.argmin(d))
        assert np.array_equal(c.skin_weights[i], c.skin_weights[near]), i
        assert np.array_equal(c.skin_joints[i], c.skin_joints[near]), i
    for i in partial:  # what is left of the row (the largest weight was poked), normalized
        before = {int(j): float(x) for j, x in zip(original.skin_joints[i], original.skin_weights[i]) if x > 0}
        del before[max(before, key=before.get)]
        want = {j: x / sum(before.values()) for j, x in before.items()}
        got = {int(j): float(x) for j, x in zip(c.skin_joints[i], c.skin_weights[i]) if x > 0}
        assert got.keys() == want.keys() and np.allclose([got[j] for j in want], list(want.values())), (i, got, want)


def test_strict_weights_refuses_naming_the_file_and_the_count(poked):
    path = poked[0]
    n_dropped = 4 * FULL_NAN + PARTIAL_NAN
    with pytest.raises(SkinError) as e:
        load_character(path, strict=True)
    msg = str(e.value)
    assert str(path) in msg and f"strict: {n_dropped} skin weights are NaN, inf or negative" in msg
    assert f"on {FULL_NAN + PARTIAL_NAN} vertices" in msg
    # the manifest's strict_weights reaches the loader (a build's character stage)
    from datagen.inputs import ShardInputs

    inputs = ShardInputs([], {"c": str(path)}, {}, {}, {}, strict_weights=True)
    with pytest.raises(SkinError, match=f"strict: {n_dropped} skin weights"):
        inputs.character("c")
    assert ShardInputs([], {"c": str(path)}, {}, {}, {}).character("c").weight_repairs["rows_filled"] == FULL_NAN


def test_inspect_reports_the_repairs(poked, capsys):
    path = poked[0]
    assert main(["inspect", "--json", str(path)]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["weight_repairs"] == {"entries_dropped": 4 * FULL_NAN + PARTIAL_NAN,
                                   "rows_renormalized": PARTIAL_NAN, "rows_filled": FULL_NAN}
    assert d["weight_sum_range"][0] == pytest.approx(1.0) and d["weight_sum_range"][1] == pytest.approx(1.0)
    assert main(["inspect", str(path)]) == 0
    out = capsys.readouterr().out
    assert (f"weight repairs: {4 * FULL_NAN + PARTIAL_NAN} NaN / inf / negative weights dropped, "
            f"{PARTIAL_NAN} rows renormalized, {FULL_NAN} rows filled from the nearest weighted vertex") in out


def test_clean_weights_drops_nonfinite_and_negative_entries():
    v = np.array([[0.0, 0, 0], [1.0, 0, 0], [5.0, 0, 0], [5.1, 0, 0], [9.0, 0, 0]])
    j = np.array([[0, 1, 2], [1, 2, 0], [2, 0, 0], [0, 1, 0], [1, 2, 0]])
    w = np.array([[0.5, np.nan, 0.25],      # NaN dropped: 0.5, 0.25 -> 2/3, 1/3
                  [0.6, -0.2, 0.2],          # negative dropped: 0.6, 0.2 -> 0.75, 0.25
                  [np.inf, -np.inf, 0.0],    # emptied: takes vertex 3's row (nearest weighted)
                  [0.3, 0.7, 0.0],
                  [np.nan, np.nan, np.nan]])  # emptied: nearest weighted is vertex 3 (4 away), not 2
    tj, tw, rep = clean_weights(j, w, v, n_joints=3, path="x.glb")
    assert (rep["entries_dropped"], rep["entries_nonfinite"], rep["entries_negative"]) == (7, 6, 1)
    assert (rep["rows_repaired"], rep["rows_renormalized"], rep["rows_emptied"]) == (4, 2, 2)
    assert rep["rows_zero_filled"] == 2 and rep["rows_off_1pct"] == 0  # repaired rows count as repairs only
    assert np.allclose(tw.sum(axis=1), 1.0)
    assert tj[0, :2].tolist() == [0, 2] and np.allclose(tw[0, :2], [2 / 3, 1 / 3])
    assert tj[1, :2].tolist() == [1, 0] and np.allclose(tw[1, :2], [0.75, 0.25])
    for i in (2, 4):
        assert np.array_equal(tj[i], tj[3]) and np.array_equal(tw[i], tw[3])
    again = clean_weights(j, w, v, n_joints=3, path="x.glb")  # deterministic
    assert all(np.array_equal(a, b) for a, b in zip((tj, tw), again[:2])) and again[2] == rep
    with pytest.raises(SkinError, match=r"x\.glb: strict: 7 skin weights are NaN, inf or negative \(6 NaN or inf, "
                                        r"1 negative\) on 4 vertices \(first at vertex 0"):
        clean_weights(j, w, v, n_joints=3, strict=True, path="x.glb")
    with pytest.raises(SkinError, match="no vertex carries any skin weight"):  # nothing left to fill from
        clean_weights(j[:1], np.full((1, 3), np.nan), v[:1], n_joints=3, path="x.glb")


def test_plan_and_card_name_the_repairs(poked, tmp_path, capsys, monkeypatch):
    """The card lists the repaired character with its counts; ``plan`` (which loads nothing)
    says it once the facts are known, and counts it as not checked before."""
    from types import SimpleNamespace

    from datagen.shards.card import _warnings_section

    monkeypatch.setenv("DATAGEN_CACHE", str(tmp_path / "cache"))  # nothing known of the file yet
    path = poked[0]
    m = tmp_path / "m.toml"
    m.write_text(f'[dataset]\nname = "w"\nseed = 0\n[characters]\nglobs = ["{path}"]\n[motions]\nprocedural = true\n')
    assert main(["plan", str(m)]) == 0
    assert "1 character(s) not checked yet" in capsys.readouterr().out
    text = (f"{4 * FULL_NAN + PARTIAL_NAN} NaN / inf / negative weights dropped, {PARTIAL_NAN} rows renormalized, "
            f"{FULL_NAN} rows filled from the nearest weighted vertex")
    plan = SimpleNamespace(characters={"c": str(path)}, motions={},
                           manifest=SimpleNamespace(characters={"strict_weights": False}))
    assert _warnings_section(plan, None) == ["## Warnings", "", f"- character `c` (`{path.name}`): skin weights "
                                             f"repaired: {text}", ""]
    assert main(["plan", str(m)]) == 0
    out = capsys.readouterr().out
    assert f"repaired: character {path.name} ({path}): {text}" in out and "not checked yet" not in out
