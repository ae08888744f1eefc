// Copies for the reader. Into memory that another process reads later (DataLoader workers'
// shared-memory segments): stores bypass the caches (non-temporal) where the CPU has AVX2 and
// F16C, so a cold destination costs no read-for-ownership and does not evict the copier's
// working set. Out of a Parquet page: the byte-stream-split decode (datagen/shards/pages.py).
#pragma once

#include <cstddef>
#include <cstdint>

namespace stream_copy {

// Whether copy / half_to_float take the non-temporal path on this CPU (x86-64 with AVX2 + F16C).
bool accelerated() noexcept;

// dst[0, nbytes) = src[0, nbytes); the ranges must not overlap. simd = false: plain memcpy.
void copy(void* dst, const void* src, std::size_t nbytes, bool simd = true) noexcept;

// dst[i] = float(src[i]) for n IEEE binary16 values (exact; NaN stays NaN). simd = false: the
// portable bit conversion.
void half_to_float(float* dst, const std::uint16_t* src, std::size_t n, bool simd = true) noexcept;

// Parquet's BYTE_STREAM_SPLIT decode: dst[i * width + b] = src[b * n + i] for n values of
// `width` bytes (byte b of every value is stored as stream b). Regular stores: the values are
// read again soon.
void byte_stream_join(void* dst, const void* src, std::size_t n, std::size_t width) noexcept;

}  // namespace stream_copy
