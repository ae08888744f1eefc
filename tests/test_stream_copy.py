"""datagen._stream_copy: the non-temporal copy and float16 -> float32 cast the worker transport
uses, on both paths (SIMD where the CPU has it, portable), against numpy."""

from __future__ import annotations

import numpy as np
import pytest

from datagen import _stream_copy

PATHS = [pytest.param(True, id="simd"), pytest.param(False, id="portable")]


@pytest.mark.parametrize("simd", PATHS)
def test_half_to_float_is_exact_for_every_half(simd):
    bits = np.arange(1 << 16, dtype=np.uint16)  # every float16: zeros, subnormals, normals, inf, NaN
    ref = bits.view(np.float16).astype(np.float32)
    out = np.full(bits.size, -1.0, np.float32)
    _stream_copy.half_to_float(out, bits, simd=simd)
    nan = np.isnan(ref)
    np.testing.assert_array_equal(out.view(np.uint32)[~nan], ref.view(np.uint32)[~nan])
    assert np.isnan(out[nan]).all() and (np.signbit(out[nan]) == np.signbit(ref[nan])).all()


@pytest.mark.parametrize("simd", PATHS)
@pytest.mark.parametrize("n", [0, 1, 7, 31, 32, 129, 1000, 65536 + 13])
@pytest.mark.parametrize("shift", [0, 1, 3])
def test_copy_and_cast_at_any_length_and_alignment(simd, n, shift):
    """Lengths around the vector widths, destinations off the 32-byte boundary (head and tail)."""
    rng = np.random.default_rng(n)
    src = rng.integers(0, 256, n + 5, dtype=np.uint8)[5:]
    dst = np.zeros(n + 64, np.uint8)
    _stream_copy.copy(dst[shift:shift + n], src, simd=simd)
    np.testing.assert_array_equal(dst[shift:shift + n], src)
    assert not dst[:shift].any() and not dst[shift + n:].any()  # nothing written outside

    half = rng.standard_normal(n).astype(np.float16)
    out = np.zeros(n + 16, np.float32)
    _stream_copy.half_to_float(out[shift:shift + n], half.view(np.uint16), simd=simd)
    np.testing.assert_array_equal(out[shift:shift + n], half.astype(np.float32))
    assert not out[:shift].any() and not out[shift + n:].any()


def test_bad_arguments_are_errors_not_conversions():
    with pytest.raises(ValueError, match="dst has 3 elements, src 4"):
        _stream_copy.copy(np.zeros(3, np.uint8), np.zeros(4, np.uint8))
    buf = np.zeros(16, np.uint8)
    with pytest.raises(ValueError, match="overlap"):
        _stream_copy.copy(buf[2:10], buf[:8])
    with pytest.raises(TypeError):  # float16 must be passed as its bits: no silent copy-convert
        _stream_copy.half_to_float(np.zeros(4, np.float32), np.zeros(4, np.float16))
    with pytest.raises(TypeError):  # the destination is written in place: it must be contiguous
        _stream_copy.copy(np.zeros(8, np.uint8)[::2], np.zeros(4, np.uint8))
