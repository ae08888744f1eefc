// Alpha wrapping of triangle soups with CGAL (3D Alpha Wrapping, CGAL >= 6).
//
// Pure C++: no Python here. The binding (module.cpp) hands raw, C-contiguous buffers in and
// receives plain vectors back.
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

namespace cgal_wrap {

// A wrap result: k vertices (x, y, z interleaved) and l triangles (i, j, k interleaved).
struct Wrap {
  std::vector<double> vertices;      // (k * 3,)
  std::vector<std::int32_t> faces;   // (l * 3,)
};

// Input error: the message names the bad value and what was expected.
struct InputError {
  std::string message;
};

// Wrap the soup (vertices: n x 3 row-major, faces: m x 3 row-major) at `alpha` and `offset`.
// With `relative`, both are fractions of the input bounding-box diagonal. Validates all input
// (finite coordinates, face indices in [0, n), a non-degenerate bounding box) before wrapping
// and throws InputError otherwise. Thread-safe; touches no global state.
template <typename Scalar, typename Index>
Wrap alpha_wrap(const Scalar* vertices, std::size_t n, const Index* faces, std::size_t m,
                double alpha, double offset, bool relative);

// The CGAL version the extension was compiled against, e.g. "6.0.1".
const char* cgal_version();

}  // namespace cgal_wrap
