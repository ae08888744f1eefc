// Copies into memory that another process reads later (DataLoader workers' shared-memory
// segments): stores bypass the caches (non-temporal) where the CPU has AVX2 and F16C, so a
// cold destination costs no read-for-ownership and does not evict the copier's working set.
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

}  // namespace stream_copy
