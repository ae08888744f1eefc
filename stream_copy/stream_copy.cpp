#include "stream_copy.hpp"

#include <cstring>

#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
#include <immintrin.h>
#define STREAM_COPY_X86 1
#endif

namespace stream_copy {
namespace {

float half_bits_to_float(std::uint16_t h) noexcept {
  const std::uint32_t sign = static_cast<std::uint32_t>(h & 0x8000u) << 16;
  const std::uint32_t exponent = (h >> 10) & 0x1fu;
  std::uint32_t mantissa = h & 0x3ffu;
  std::uint32_t bits;
  if (exponent == 0x1fu) {
    bits = sign | 0x7f800000u | (mantissa << 13);  // inf, NaN (payload kept)
  } else if (exponent != 0) {
    bits = sign | ((exponent + 112u) << 23) | (mantissa << 13);  // rebias 15 -> 127
  } else if (mantissa == 0) {
    bits = sign;  // +-0
  } else {  // subnormal: shift the leading 1 up to the implicit bit
    std::uint32_t shifts = 0;
    while (!(mantissa & 0x400u)) {
      mantissa <<= 1;
      ++shifts;
    }
    bits = sign | ((113u - shifts) << 23) | ((mantissa & 0x3ffu) << 13);
  }
  float f;
  std::memcpy(&f, &bits, sizeof f);
  return f;
}

#ifdef STREAM_COPY_X86
__attribute__((target("avx2,f16c"))) void copy_avx2(char* dst, const char* src, std::size_t n) noexcept {
  std::size_t head = (32 - (reinterpret_cast<std::uintptr_t>(dst) & 31)) & 31;  // to a 32-byte boundary
  if (head > n) head = n;
  std::memcpy(dst, src, head);
  dst += head;
  src += head;
  n -= head;
  std::size_t i = 0;
  for (; i + 128 <= n; i += 128) {
    const __m256i a = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(src + i));
    const __m256i b = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(src + i + 32));
    const __m256i c = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(src + i + 64));
    const __m256i d = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(src + i + 96));
    _mm256_stream_si256(reinterpret_cast<__m256i*>(dst + i), a);
    _mm256_stream_si256(reinterpret_cast<__m256i*>(dst + i + 32), b);
    _mm256_stream_si256(reinterpret_cast<__m256i*>(dst + i + 64), c);
    _mm256_stream_si256(reinterpret_cast<__m256i*>(dst + i + 96), d);
  }
  for (; i + 32 <= n; i += 32)
    _mm256_stream_si256(reinterpret_cast<__m256i*>(dst + i),
                        _mm256_loadu_si256(reinterpret_cast<const __m256i*>(src + i)));
  std::memcpy(dst + i, src + i, n - i);
  _mm_sfence();  // streaming stores are weakly ordered: complete them before the segment is handed on
}

__attribute__((target("avx2,f16c"))) void half_to_float_f16c(float* dst, const std::uint16_t* src,
                                                              std::size_t n) noexcept {
  std::size_t i = 0;
  for (; i < n && (reinterpret_cast<std::uintptr_t>(dst + i) & 31); ++i)
    dst[i] = _cvtsh_ss(src[i]);  // to a 32-byte boundary (never reached if dst is not 4-byte aligned)
  for (; i + 16 <= n; i += 16) {
    const __m128i a = _mm_loadu_si128(reinterpret_cast<const __m128i*>(src + i));
    const __m128i b = _mm_loadu_si128(reinterpret_cast<const __m128i*>(src + i + 8));
    _mm256_stream_ps(dst + i, _mm256_cvtph_ps(a));
    _mm256_stream_ps(dst + i + 8, _mm256_cvtph_ps(b));
  }
  for (; i < n; ++i) dst[i] = _cvtsh_ss(src[i]);
  _mm_sfence();
}
#endif

}  // namespace

bool accelerated() noexcept {
#ifdef STREAM_COPY_X86
  static const bool has = __builtin_cpu_supports("avx2") && __builtin_cpu_supports("f16c");
  return has;
#else
  return false;
#endif
}

void copy(void* dst, const void* src, std::size_t nbytes, bool simd) noexcept {
#ifdef STREAM_COPY_X86
  if (simd && accelerated()) {
    copy_avx2(static_cast<char*>(dst), static_cast<const char*>(src), nbytes);
    return;
  }
#endif
  (void)simd;
  std::memcpy(dst, src, nbytes);
}

void half_to_float(float* dst, const std::uint16_t* src, std::size_t n, bool simd) noexcept {
#ifdef STREAM_COPY_X86
  if (simd && accelerated()) {
    half_to_float_f16c(dst, src, n);
    return;
  }
#endif
  (void)simd;
  for (std::size_t i = 0; i < n; ++i) dst[i] = half_bits_to_float(src[i]);
}

void byte_stream_join(void* dst, const void* src, std::size_t n, std::size_t width) noexcept {
  auto* d = static_cast<unsigned char*>(dst);
  const auto* s = static_cast<const unsigned char*>(src);
#if defined(__BYTE_ORDER__) && __BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__
  if (width == 4) {  // float32 / int32, the shards' case: gcc vectorizes the shifts and ors
    const unsigned char *s0 = s, *s1 = s + n, *s2 = s + 2 * n, *s3 = s + 3 * n;
    for (std::size_t i = 0; i < n; ++i) {
      const std::uint32_t v = static_cast<std::uint32_t>(s0[i]) | static_cast<std::uint32_t>(s1[i]) << 8 |
                              static_cast<std::uint32_t>(s2[i]) << 16 | static_cast<std::uint32_t>(s3[i]) << 24;
      std::memcpy(d + 4 * i, &v, 4);  // little-endian: byte b of v is stream b
    }
    return;
  }
#endif
  for (std::size_t b = 0; b < width; ++b) {
    const unsigned char* sb = s + b * n;
    for (std::size_t i = 0; i < n; ++i) d[i * width + b] = sb[i];
  }
}

}  // namespace stream_copy
