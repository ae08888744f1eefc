"""The worker -> consumer shared-memory transport: values survive pickling, the ownership bytes
gate reuse (a segment is never rewritten while either side holds it), and every fallback."""

from __future__ import annotations

import pickle
import types

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="the transport needs torch (the [torch] extra)")

from datagen import worker_shm  # noqa: E402

pytestmark = pytest.mark.skipif(not worker_shm.available(), reason="needs Linux memfd and /proc (worker_shm.available())")


@pytest.fixture
def in_worker(monkeypatch):
    """``share`` behaves as in a DataLoader worker; a fresh pool for this test."""
    monkeypatch.setattr(worker_shm, "get_worker_info", lambda: types.SimpleNamespace(id=0, num_workers=1))
    monkeypatch.setattr(worker_shm, "_POOL", None)


def _sample(rng):
    return {
        "points": rng.standard_normal((50, 6)).astype(np.float16),
        "rigid": torch.from_numpy(rng.standard_normal((3, 4, 4)).astype(np.float32)),
        "idx": np.arange(7, dtype=np.int32),
        "frame": np.int32(12),
        "bones": [torch.ones(2, 3), torch.zeros(4, 3)],
        "empty": np.zeros((0, 3), np.float32),
        "names": ["hips", "spine"],
        "pair_id": "c|a:0|b:1|lbs",
    }


def _check(got, src, cast_f16):
    assert isinstance(got["points"], torch.Tensor) and got["points"].shape == (50, 6)
    assert got["points"].dtype == (torch.float32 if cast_f16 else torch.float16)
    np.testing.assert_array_equal(got["points"].numpy(), src["points"].astype(got["points"].numpy().dtype))
    assert torch.equal(got["rigid"], src["rigid"])
    assert got["idx"].dtype == torch.int32 and got["idx"].tolist() == list(range(7))
    assert got["frame"].shape == () and int(got["frame"]) == 12
    assert [b.shape for b in got["bones"]] == [(2, 3), (4, 3)] and torch.equal(got["bones"][0], torch.ones(2, 3))
    assert got["empty"].shape == (0, 3)
    assert got["names"] == ["hips", "spine"] and got["pair_id"] == src["pair_id"]


@pytest.mark.skipif(worker_shm._stream_copy is None, reason="no AVX2 + F16C here: copies go through numpy / torch")
def test_large_arrays_take_the_streaming_copy(in_worker, monkeypatch):
    """Arrays of STREAM_MIN_BYTES or more (samples and stacked batches) go through the
    non-temporal kernels, cast included, and arrive intact; smaller ones are copied as before."""
    calls = []
    for name in ("copy", "half_to_float"):
        kernel = getattr(worker_shm._stream_copy, name)
        monkeypatch.setattr(worker_shm._stream_copy, name,
                            lambda dst, src, _k=kernel, _n=name: calls.append(_n) or _k(dst, src))
    rng = np.random.default_rng(0)
    n = worker_shm.STREAM_MIN_BYTES // 12 + 5  # (n, 6) float16 -> float32 crosses the threshold
    src = {"points": rng.standard_normal((n, 6)).astype(np.float16),
           "bone": rng.integers(0, 60, worker_shm.STREAM_MIN_BYTES // 4 + 3).astype(np.int32),
           "small": np.arange(5, dtype=np.float32)}
    got = pickle.loads(pickle.dumps(worker_shm.share(src, {np.float16: np.float32})))
    assert sorted(calls) == ["copy", "half_to_float"]
    np.testing.assert_array_equal(got["points"].numpy(), src["points"].astype(np.float32))
    np.testing.assert_array_equal(got["bone"].numpy(), src["bone"])
    assert got["small"].tolist() == list(range(5))
    parts = [torch.from_numpy(rng.standard_normal((n, 6)).astype(np.float32)) for _ in range(3)]
    calls.clear()
    got = pickle.loads(pickle.dumps(worker_shm.share({"x": worker_shm.Stack(parts)})))
    assert calls == ["copy"] * 3 and torch.equal(got["x"], torch.stack(parts))


def test_outside_a_worker_share_returns_its_input():
    s = {"x": np.ones(3, np.float32)}
    assert worker_shm.share(s) is s


def test_round_trip_and_ownership(in_worker):
    src = _sample(np.random.default_rng(0))
    shared = worker_shm.share(src, {np.float16: np.float32})
    assert isinstance(shared, worker_shm.SharedSample)
    _check(shared, src, cast_f16=True)
    seg = shared._seg
    assert seg.flags == (1, 0)
    received = pickle.loads(pickle.dumps(shared))  # what the DataLoader queue does
    assert type(received) is dict
    _check(received, src, cast_f16=True)
    assert seg.flags == (1, 1)
    keep_worker = shared["idx"]
    del shared
    assert seg.flags == (1, 1)  # a worker-side tensor alive holds it too
    del keep_worker
    assert seg.flags == (0, 1)  # the consumer still holds it: not reusable
    other = worker_shm.share(_sample(np.random.default_rng(1)))
    assert other._seg is not seg
    _check(received, src, cast_f16=True)  # untouched by the second sample
    keep = received["rigid"]
    del received
    assert seg.flags == (0, 1)  # one tensor alive is enough to hold the segment
    del keep
    assert seg.flags == (0, 0)
    again = worker_shm.share(_sample(np.random.default_rng(2)))
    assert again._seg is seg  # reused, not a fresh segment


def test_stack_is_written_as_one_tensor(in_worker):
    parts = [torch.full((2, 3), float(i)) for i in range(4)]
    got = pickle.loads(pickle.dumps(worker_shm.share({"x": worker_shm.Stack(parts)})))
    assert got["x"].shape == (4, 2, 3) and torch.equal(got["x"], torch.stack(parts))


def test_changed_sample_is_sent_as_a_plain_dict(in_worker):
    shared = worker_shm.share(_sample(np.random.default_rng(0)))
    seg = shared._seg
    shared["rigid"] = torch.full((3, 4, 4), 7.0)
    got = pickle.loads(pickle.dumps(shared))
    assert torch.equal(got["rigid"], torch.full((3, 4, 4), 7.0))
    assert seg.flags[1] == 0  # the segment was not handed out
    copied = worker_shm.SharedSample.__copy__(worker_shm.share(_sample(np.random.default_rng(0))))
    assert pickle.loads(pickle.dumps(copied))["pair_id"] == "c|a:0|b:1|lbs"  # default_convert's copy


def test_full_pool_and_switch_fall_back(in_worker, monkeypatch):
    monkeypatch.setattr(worker_shm, "MAX_SEGMENTS", 1)
    held = worker_shm.share({"x": np.ones(4, np.float32)})
    s = {"x": np.ones(4, np.float32)}
    assert worker_shm.share(s) is s  # every segment held: torch's transport
    del held
    monkeypatch.setenv(worker_shm.ENV_SWITCH, "0")
    assert not worker_shm.available() and worker_shm.share(s) is s


def test_unmappable_segment_names_the_switch():
    with pytest.raises(RuntimeError, match=worker_shm.ENV_SWITCH):
        worker_shm._rebuild("nope", 2**22 + 1, 3, 0, 1 << 16, {})


def test_byte_order_and_dtypes_without_torch_equivalent(in_worker):
    big = np.arange(6, dtype=">f4").reshape(2, 3)
    odd = np.arange(4, dtype=np.uint16)
    got = pickle.loads(pickle.dumps(worker_shm.share({"big": big, "odd": odd})))
    assert got["big"].dtype == torch.float32 and got["big"].tolist() == big.tolist()
    assert isinstance(got["odd"], np.ndarray) and got["odd"].tolist() == [0, 1, 2, 3]  # sent by pickle
    bf = [torch.ones(2, dtype=torch.bfloat16)] * 3
    got = pickle.loads(pickle.dumps(worker_shm.share({"bf": worker_shm.Stack(bf), "one": bf[0]})))
    assert got["bf"].dtype == torch.bfloat16 and got["bf"].shape == (3, 2) and got["one"].dtype == torch.bfloat16
