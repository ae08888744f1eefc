// nanobind binding for stream_copy.hpp. Nothing but argument checks and passing lives here.
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>

#include <cstdint>
#include <string>

#include "stream_copy.hpp"

namespace nb = nanobind;

namespace {

template <typename T>
using Out = nb::ndarray<T, nb::ndim<1>, nb::c_contig, nb::device::cpu>;
template <typename T>
using In = nb::ndarray<const T, nb::ndim<1>, nb::c_contig, nb::device::cpu>;

template <typename D, typename S>
void check(const Out<D>& dst, const In<S>& src) {
  if (dst.shape(0) != src.shape(0))
    throw nb::value_error(("dst has " + std::to_string(dst.shape(0)) + " elements, src " +
                           std::to_string(src.shape(0)) + ": expected equal sizes")
                              .c_str());
  const auto* d = reinterpret_cast<const char*>(dst.data());
  const auto* s = reinterpret_cast<const char*>(src.data());
  if (d < s + src.nbytes() && s < d + dst.nbytes()) throw nb::value_error("dst and src overlap");
}

}  // namespace

NB_MODULE(_stream_copy, m) {
  m.def("accelerated", &stream_copy::accelerated,
        "Whether copy / half_to_float use non-temporal AVX2 (+ F16C) stores on this CPU.");
  m.def(
      "copy",
      [](Out<std::uint8_t> dst, In<std::uint8_t> src, bool simd) {
        check(dst, src);
        nb::gil_scoped_release release;
        stream_copy::copy(dst.data(), src.data(), src.nbytes(), simd);
      },
      nb::arg("dst").noconvert(), nb::arg("src").noconvert(), nb::arg("simd") = true,
      "dst[:] = src for 1-D C-contiguous uint8 arrays of equal size that do not overlap; simd=False: memcpy.");
  m.def(
      "half_to_float",
      [](Out<float> dst, In<std::uint16_t> src, bool simd) {
        check(dst, src);
        nb::gil_scoped_release release;
        stream_copy::half_to_float(dst.data(), src.data(), src.shape(0), simd);
      },
      nb::arg("dst").noconvert(), nb::arg("src").noconvert(), nb::arg("simd") = true,
      "dst[:] = float32(src) for src the uint16 bits of float16 values (src.view(np.uint16)), 1-D, "
      "C-contiguous, equal sizes; exact, NaN stays NaN. simd=False: the portable conversion.");
  m.def(
      "byte_stream_join",
      [](Out<std::uint8_t> dst, In<std::uint8_t> src, std::size_t width) {
        check(dst, src);
        if (width == 0 || src.shape(0) % width != 0)
          throw nb::value_error(("width " + std::to_string(width) + " does not divide " +
                                 std::to_string(src.shape(0)) + " bytes: expected a positive divisor")
                                    .c_str());
        nb::gil_scoped_release release;
        stream_copy::byte_stream_join(dst.data(), src.data(), src.shape(0) / width, width);
      },
      nb::arg("dst").noconvert(), nb::arg("src").noconvert(), nb::arg("width"),
      "Parquet's BYTE_STREAM_SPLIT decode: dst[i * width + b] = src[b * n + i] for the n = "
      "src.size // width values of `width` bytes, 1-D C-contiguous uint8 arrays of equal size that do "
      "not overlap.");
}
