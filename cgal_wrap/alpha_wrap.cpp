#include "alpha_wrap.hpp"

#include <CGAL/Alpha_wrap_3/internal/Alpha_wrap_3.h>
#include <CGAL/Alpha_wrap_3/internal/Triangle_soup_oracle.h>
#include <CGAL/Exact_predicates_inexact_constructions_kernel.h>
#include <CGAL/Surface_mesh.h>
#include <CGAL/version.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <type_traits>
#include <unordered_map>

namespace cgal_wrap {
namespace {

using K = CGAL::Exact_predicates_inexact_constructions_kernel;
using Point = K::Point_3;
using Triangle = K::Triangle_3;
using Mesh = CGAL::Surface_mesh<Point>;
using Oracle = CGAL::Alpha_wraps_3::internal::Triangle_soup_oracle<K>;
using Wrapper = CGAL::Alpha_wraps_3::internal::Alpha_wrapper_3<Oracle>;

// The one non-template part: all CGAL work happens here, instantiated once.
Wrap wrap_triangles(const std::vector<Triangle>& triangles, double alpha, double offset) {
  Oracle oracle(alpha);
  oracle.add_triangle_soup(triangles);
  Wrapper wrapper(oracle);
  Mesh mesh;
  wrapper(alpha, offset, mesh);

  Wrap out;
  out.vertices.reserve(3 * mesh.number_of_vertices());
  // Surface_mesh may have holes in its index range after removals: renumber densely.
  std::vector<std::int32_t> index(mesh.num_vertices() + mesh.number_of_removed_vertices(), -1);
  std::int32_t next = 0;
  for (Mesh::Vertex_index v : mesh.vertices()) {
    const Point& p = mesh.point(v);
    out.vertices.insert(out.vertices.end(), {p.x(), p.y(), p.z()});
    index[static_cast<std::size_t>(v)] = next++;
  }
  out.faces.reserve(3 * mesh.number_of_faces());
  for (Mesh::Face_index f : mesh.faces()) {
    for (Mesh::Vertex_index v : CGAL::vertices_around_face(mesh.halfedge(f), mesh)) {
      out.faces.push_back(index[static_cast<std::size_t>(v)]);
    }
  }
  return out;
}

std::string to_string_index(long double v) {
  return std::to_string(static_cast<long long>(v));
}

}  // namespace

template <typename Scalar, typename Index>
Wrap alpha_wrap(const Scalar* vertices, std::size_t n, const Index* faces, std::size_t m,
                double alpha, double offset, bool relative) {
  if (n == 0 || m == 0) {
    throw InputError{"empty input: " + std::to_string(n) + " vertices, " + std::to_string(m) +
                     " faces (expected at least one triangle)"};
  }
  if (!(alpha > 0.0) || !std::isfinite(alpha)) {
    throw InputError{"alpha must be a finite value > 0, got " + std::to_string(alpha)};
  }
  if (!(offset > 0.0) || !std::isfinite(offset)) {
    throw InputError{"offset must be a finite value > 0, got " + std::to_string(offset)};
  }

  double lo[3] = {std::numeric_limits<double>::infinity(), std::numeric_limits<double>::infinity(),
                  std::numeric_limits<double>::infinity()};
  double hi[3] = {-lo[0], -lo[1], -lo[2]};
  for (std::size_t i = 0; i < n; ++i) {
    for (int c = 0; c < 3; ++c) {
      const double x = static_cast<double>(vertices[3 * i + c]);
      if (!std::isfinite(x)) {
        throw InputError{"vertices[" + std::to_string(i) + ", " + std::to_string(c) +
                         "] is not finite (" + std::to_string(x) + ")"};
      }
      lo[c] = std::min(lo[c], x);
      hi[c] = std::max(hi[c], x);
    }
  }
  const double diag = std::sqrt((hi[0] - lo[0]) * (hi[0] - lo[0]) + (hi[1] - lo[1]) * (hi[1] - lo[1]) +
                                (hi[2] - lo[2]) * (hi[2] - lo[2]));
  if (!(diag > 0.0)) {
    throw InputError{"input bounding box is degenerate (all vertices coincide)"};
  }
  if (relative) {
    alpha *= diag;
    offset *= diag;
  }

  std::vector<Triangle> triangles;
  triangles.reserve(m);
  for (std::size_t f = 0; f < m; ++f) {
    std::size_t idx[3];
    for (int c = 0; c < 3; ++c) {
      const Index v = faces[3 * f + c];
      bool bad;
      if constexpr (std::is_signed_v<Index>) {
        bad = v < 0 || static_cast<std::make_unsigned_t<Index>>(v) >= n;
      } else {
        bad = static_cast<std::size_t>(v) >= n;
      }
      if (bad) {
        throw InputError{"faces[" + std::to_string(f) + ", " + std::to_string(c) + "] = " +
                         to_string_index(static_cast<long double>(v)) + " is out of range [0, " +
                         std::to_string(n) + ")"};
      }
      idx[c] = static_cast<std::size_t>(v);
    }
    const Scalar* a = vertices + 3 * idx[0];
    const Scalar* b = vertices + 3 * idx[1];
    const Scalar* c = vertices + 3 * idx[2];
    triangles.emplace_back(Point(a[0], a[1], a[2]), Point(b[0], b[1], b[2]), Point(c[0], c[1], c[2]));
  }
  // Degenerate triangles are skipped by the oracle; all-degenerate input would wrap nothing.
  const bool any = std::any_of(triangles.begin(), triangles.end(),
                               [](const Triangle& t) { return !t.is_degenerate(); });
  if (!any) {
    throw InputError{"all " + std::to_string(m) + " faces are degenerate (zero area)"};
  }
  Wrap out = wrap_triangles(triangles, alpha, offset);
  if (out.faces.empty()) {
    throw InputError{"CGAL returned an empty wrap (alpha " + std::to_string(alpha) + ", offset " +
                     std::to_string(offset) + ")"};
  }
  return out;
}

const char* cgal_version() { return CGAL_STR(CGAL_VERSION); }

#define CGAL_WRAP_INSTANTIATE(S, I)                                                              \
  template Wrap alpha_wrap<S, I>(const S*, std::size_t, const I*, std::size_t, double, double, bool);
CGAL_WRAP_INSTANTIATE(float, std::int32_t)
CGAL_WRAP_INSTANTIATE(float, std::int64_t)
CGAL_WRAP_INSTANTIATE(float, std::uint32_t)
CGAL_WRAP_INSTANTIATE(float, std::uint64_t)
CGAL_WRAP_INSTANTIATE(double, std::int32_t)
CGAL_WRAP_INSTANTIATE(double, std::int64_t)
CGAL_WRAP_INSTANTIATE(double, std::uint32_t)
CGAL_WRAP_INSTANTIATE(double, std::uint64_t)
#undef CGAL_WRAP_INSTANTIATE

}  // namespace cgal_wrap
