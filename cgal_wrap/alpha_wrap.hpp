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

// How often the bvh oracle answered a wrap's queries otherwise than CGAL's (Oracle::checked):
// intersection tests must agree exactly; closest points may differ between exact ties, by their
// distances at most closest_gap.
struct Agreement {
  std::int64_t cells = 0, cells_differ = 0, balls = 0, balls_differ = 0, closest = 0;
  double closest_gap = 0.0;
  bool bbox_differ = false;  // the input's bounding box (the wrap's scaffolding starts from it)
};

// A wrap result: k vertices (x, y, z interleaved) and l triangles (i, j, k interleaved).
struct Wrap {
  std::vector<double> vertices;      // (k * 3,)
  std::vector<std::int32_t> faces;   // (l * 3,)
  Agreement agreement;               // Oracle::checked only
};

// Input error: the message names the bad value and what was expected.
struct InputError {
  std::string message;
};

// Who answers the wrap's questions about the input: `bvh` (oracle.hpp: the project's hierarchy,
// pruned by floating-point tests, CGAL's exact predicates on the triangles left), or `aabb`
// (CGAL's own Triangle_soup_oracle: its AABB tree, exact tests at every node), the reference;
// `checked`: aabb's answers, every query also put to bvh and their agreement counted.
enum class Oracle { bvh, aabb, checked };

// The structure of a pair_kernels::TriangleBVH built on these faces (in any pose): order (m),
// nodes (n_nodes * 2). Given, the bvh oracle fits it to the vertices instead of building one.
struct Hierarchy {
  const std::int32_t* order;
  const std::int32_t* nodes;
  std::int64_t n_nodes;
};

// Wrap the soup (vertices: n x 3 row-major, faces: m x 3 row-major) at `alpha` and `offset`.
// With `relative`, both are fractions of the input bounding-box diagonal. Validates all input
// (finite coordinates, face indices in [0, n), a non-degenerate bounding box) before wrapping
// and throws InputError otherwise. Thread-safe; touches no global state.
template <typename Scalar, typename Index>
Wrap alpha_wrap(const Scalar* vertices, std::size_t n, const Index* faces, std::size_t m,
                double alpha, double offset, bool relative, Oracle oracle = Oracle::bvh,
                const Hierarchy* hierarchy = nullptr);

// The CGAL version the extension was compiled against, e.g. "6.0.1".
const char* cgal_version();

}  // namespace cgal_wrap
