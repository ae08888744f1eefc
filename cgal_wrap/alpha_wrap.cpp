#include "alpha_wrap.hpp"

#include <CGAL/Alpha_wrap_3/internal/Alpha_wrap_3.h>
#include <CGAL/Alpha_wrap_3/internal/Triangle_soup_oracle.h>
#include <CGAL/Exact_predicates_inexact_constructions_kernel.h>
#include <CGAL/Surface_mesh.h>
#include <CGAL/version.h>

#include "oracle.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <memory>
#include <stdexcept>
#include <type_traits>
#include <unordered_map>

namespace cgal_wrap {
namespace {

using K = CGAL::Exact_predicates_inexact_constructions_kernel;
using Point = K::Point_3;
using Triangle = K::Triangle_3;
using Mesh = CGAL::Surface_mesh<Point>;

using Reference = CGAL::Alpha_wraps_3::internal::Triangle_soup_oracle<K>;

// CGAL's answers, every query also put to the bvh oracle and the two compared.
struct Checked_oracle {
  using Geom_traits = BVH_oracle<K>::Geom_traits;
  std::shared_ptr<const Reference> reference;
  BVH_oracle<K> bvh;
  std::shared_ptr<Agreement> agreement = std::make_shared<Agreement>();

  const Geom_traits& geom_traits() const { return bvh.geom_traits(); }
  CGAL::Bbox_3 bbox() const {
    agreement->bbox_differ |= !(bvh.bbox() == reference->bbox());
    return reference->bbox();
  }
  template <typename Query>
  bool do_intersect(const Query& q) const {
    const bool answer = reference->do_intersect(q);
    const bool differ = bvh.do_intersect(q) != answer;
    if constexpr (std::is_same_v<Query, CGAL::Alpha_wraps_3::internal::Ball_3<K>>) {
      ++agreement->balls, agreement->balls_differ += differ;
    } else {
      ++agreement->cells, agreement->cells_differ += differ;
    }
    return answer;
  }
  Point closest_point(const Point& p) const {
    const Point answer = reference->closest_point(p), other = bvh.closest_point(p);
    ++agreement->closest;
    agreement->closest_gap = std::max(agreement->closest_gap, std::abs(std::sqrt(CGAL::squared_distance(p, answer)) -
                                                                      std::sqrt(CGAL::squared_distance(p, other))));
    return answer;
  }
  K::FT squared_distance(const Point& p) const { return reference->squared_distance(p); }
  bool first_intersection(const Point& p, const Point& q, Point& o, K::FT offset) const {
    return reference->first_intersection(p, q, o, offset);
  }
};

// The wrap of a surface the oracle answers for.
template <typename Oracle>
Mesh wrap_with(const Oracle& oracle, double alpha, double offset) {
  CGAL::Alpha_wraps_3::internal::Alpha_wrapper_3<Oracle> wrapper(oracle);
  Mesh mesh;
  wrapper(alpha, offset, mesh);
  return mesh;
}

// The bvh oracle; InputError when `hierarchy` is no structure of these faces.
BVH_oracle<K> bvh_oracle(const std::vector<double>& vertices, const std::vector<std::int64_t>& faces,
                         const std::vector<std::uint8_t>& degenerate, const Hierarchy* hierarchy) {
  try {
    return BVH_oracle<K>(vertices, faces, degenerate, hierarchy);
  } catch (const std::invalid_argument& e) {
    throw InputError{std::string("hierarchy: ") + e.what() + " (expected the structure of a TriangleBVH of these faces)"};
  }
}

// The one non-template part: all CGAL work happens here, instantiated once per oracle.
// vertices: n*3; faces: m*3 into them; degenerate: m flags (the faces no oracle sees).
Wrap wrap_triangles(const std::vector<double>& vertices, const std::vector<std::int64_t>& faces,
                    const std::vector<std::uint8_t>& degenerate, double alpha, double offset, Oracle oracle,
                    const Hierarchy* hierarchy) {
  Mesh mesh;
  Wrap out;
  if (oracle == Oracle::bvh) {
    mesh = wrap_with(bvh_oracle(vertices, faces, degenerate, hierarchy), alpha, offset);
  } else {
    std::vector<Triangle> triangles;
    triangles.reserve(faces.size() / 3);
    const auto point = [&](std::int64_t v) { return Point(vertices[3 * v], vertices[3 * v + 1], vertices[3 * v + 2]); };
    for (std::size_t f = 0; f < faces.size(); f += 3)
      if (!degenerate[f / 3]) triangles.emplace_back(point(faces[f]), point(faces[f + 1]), point(faces[f + 2]));
    auto reference = std::make_shared<Reference>(alpha);
    reference->add_triangle_soup(triangles);
    if (oracle == Oracle::aabb) {
      mesh = wrap_with(*reference, alpha, offset);
    } else {
      Checked_oracle checked{reference, bvh_oracle(vertices, faces, degenerate, hierarchy)};
      mesh = wrap_with(checked, alpha, offset);
      out.agreement = *checked.agreement;
    }
  }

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
                double alpha, double offset, bool relative, Oracle oracle, const Hierarchy* hierarchy) {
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

  std::vector<double> points(vertices, vertices + 3 * n);
  std::vector<std::int64_t> all(3 * m);
  std::vector<std::uint8_t> degenerate(m);  // CGAL's oracle skips degenerate triangles; so do ours
  std::size_t kept = 0;
  const auto point = [&](std::int64_t v) { return Point(points[3 * v], points[3 * v + 1], points[3 * v + 2]); };
  for (std::size_t f = 0; f < m; ++f) {
    std::int64_t idx[3];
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
      idx[c] = static_cast<std::int64_t>(v);
    }
    std::copy(idx, idx + 3, &all[3 * f]);
    degenerate[f] = Triangle(point(idx[0]), point(idx[1]), point(idx[2])).is_degenerate();
    kept += !degenerate[f];
  }
  if (kept == 0) {
    throw InputError{"all " + std::to_string(m) + " faces are degenerate (zero area)"};
  }
  Wrap out = wrap_triangles(points, all, degenerate, alpha, offset, oracle, hierarchy);
  if (out.faces.empty()) {
    throw InputError{"CGAL returned an empty wrap (alpha " + std::to_string(alpha) + ", offset " +
                     std::to_string(offset) + ")"};
  }
  return out;
}

const char* cgal_version() { return CGAL_STR(CGAL_VERSION); }

#define CGAL_WRAP_INSTANTIATE(S, I)                                                              \
  template Wrap alpha_wrap<S, I>(const S*, std::size_t, const I*, std::size_t, double, double, bool, Oracle, \
                                 const Hierarchy*);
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
