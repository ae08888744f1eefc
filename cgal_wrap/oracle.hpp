// The alpha wrap's oracle over the project's triangle BVH (pair_kernels/mesh_query).
//
// CGAL's Alpha_wrapper_3 asks its oracle four things about the input: does a Delaunay cell
// (a tetrahedron, some faces marked as next to outside cells) intersect it, does a ball, which is
// its closest point to a point, and where does a segment first reach the offset surface. CGAL's
// own Triangle_soup_oracle answers them with an AABB tree whose every node test is an exact
// (filtered) triangle/box predicate, 4 per node for a cell. Here the hierarchy is pruned by
// conservative floating-point tests (separating planes of the cell, distances to boxes) that only
// ever discard boxes and triangles disjoint from the query, and every triangle that survives them
// is decided by the very predicate CGAL's oracle uses (Alpha_wrap_AABB_geom_traits'
// Do_intersect_3). So both intersection answers are CGAL's, exactly; closest points are the
// hierarchy's (nearest triangle, lowest face among exact ties), equal to CGAL's up to rounding.
#pragma once

#include <CGAL/Alpha_wrap_3/internal/Alpha_wrap_AABB_geom_traits.h>
#include <CGAL/Alpha_wrap_3/internal/offset_intersection.h>
#include <CGAL/Bbox_3.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <memory>
#include <vector>

#include "alpha_wrap.hpp"  // Hierarchy
#include "mesh_query.hpp"

namespace cgal_wrap {

template <typename K>
class BVH_oracle {
 public:
  using Geom_traits = CGAL::Alpha_wraps_3::internal::Alpha_wrap_AABB_geom_traits<K>;
  using FT = typename K::FT;
  using Point_3 = typename K::Point_3;
  using Triangle_3 = typename K::Triangle_3;

  // vertices: n*3, faces: m*3 into them; degenerate: m flags, the faces no query sees (CGAL's
  // oracle skips degenerate triangles), at least one false. hierarchy: null (built here), or the
  // structure of a TriangleBVH of these faces (pair_kernels' import: validated, then fitted to
  // these vertices; std::invalid_argument when it is none). The hierarchy and its triangles are
  // shared between copies (CGAL copies its oracle into the wrapper).
  BVH_oracle(const std::vector<double>& vertices, const std::vector<std::int64_t>& faces,
             const std::vector<std::uint8_t>& degenerate, const Hierarchy* hierarchy = nullptr)
      : data_(std::make_shared<Data>(vertices, faces, degenerate, hierarchy)) {}

  const Geom_traits& geom_traits() const { return gt_; }

  // The input's bounding box (as CGAL's tree gives it: the union of the kept triangles' boxes).
  CGAL::Bbox_3 bbox() const { return data_->bbox; }

  // Does the cell meet the input (CGAL's predicate on each candidate triangle)?
  template <typename GT>
  bool do_intersect(const CGAL::Alpha_wraps_3::internal::Tetrahedron_with_outside_info<GT>& q) const {
    Cell cell(q);
    auto pred = gt_.do_intersect_3_object();
    return any_triangle(
        [&](const double* lo, const double* hi) { return cell.may_meet_box(lo, hi); },
        [&](std::int32_t slot) {
          return cell.may_meet_triangle(data_->bvh.triangles() + 9 * slot) && pred(q, data_->triangle(slot));
        });
  }

  // Does the closed ball meet the input?
  template <typename GT>
  bool do_intersect(const CGAL::Alpha_wraps_3::internal::Ball_3<GT>& ball) const {
    const auto& s = ball.boundary();
    const double c[3] = {CGAL::to_double(s.center().x()), CGAL::to_double(s.center().y()),
                         CGAL::to_double(s.center().z())};
    const double r2 = CGAL::to_double(s.squared_radius());
    const double far = r2 * (1.0 + kRelative) + std::numeric_limits<double>::min();
    auto pred = gt_.do_intersect_3_object();
    return any_triangle(
        [&](const double* lo, const double* hi) { return box_sq(c, lo, hi) <= far; },
        [&](std::int32_t slot) {
          const double* t = data_->bvh.triangles() + 9 * slot;
          double lo[3], hi[3];
          triangle_box(t, lo, hi);
          return box_sq(c, lo, hi) <= far && !plane_farther(t, c, r2) && pred(ball, data_->triangle(slot));
        });
  }

  Point_3 closest_point(const Point_3& p) const {
    double out[3];
    nearest(p, out);
    return Point_3(out[0], out[1], out[2]);
  }

  FT squared_distance(const Point_3& p) const {
    double out[3];
    return nearest(p, out);
  }

  // The first point of segment pq at distance `offset` from the input: CGAL's dichotomic search
  // (Lipschitz bound 1) over this oracle's distances, at CGAL's default precision.
  bool first_intersection(const Point_3& p, const Point_3& q, Point_3& o, const FT offset,
                          const FT precision) const {
    Distance distance{this};
    CGAL::Alpha_wraps_3::internal::Offset_intersection<K, Distance> search(distance, offset, precision, 1);
    return search.first_intersection(p, q, o);
  }
  bool first_intersection(const Point_3& p, const Point_3& q, Point_3& o, const FT offset) const {
    return first_intersection(p, q, o, offset, 1e-2 * offset);
  }

 private:
  // Slack of the conservative tests, relative to the magnitudes involved: rounding errors of
  // the few operations each test makes are below 1e-14 of them, so a margin of 1e-10 only ever
  // keeps a candidate that a sharper test would discard, never the reverse.
  static constexpr double kRelative = 1e-10;

  struct Distance {
    const BVH_oracle* oracle;
    FT operator()(const Point_3& p) const { return std::sqrt(CGAL::to_double(oracle->squared_distance(p))); }
  };

  static pair_kernels::TriangleBVH make_bvh(const std::vector<double>& v, const std::vector<std::int64_t>& f,
                                            const Hierarchy* h) {
    const auto nv = static_cast<std::int64_t>(v.size() / 3), nf = static_cast<std::int64_t>(f.size() / 3);
    if (h == nullptr) return pair_kernels::TriangleBVH(v.data(), nv, f.data(), nf);
    return pair_kernels::TriangleBVH(v.data(), nv, f.data(), nf, h->order, h->nodes, h->n_nodes);
  }

  struct Data {
    pair_kernels::TriangleBVH bvh;
    std::vector<std::uint8_t> skip;  // by slot: a degenerate face
    CGAL::Bbox_3 bbox;

    Data(const std::vector<double>& v, const std::vector<std::int64_t>& f, const std::vector<std::uint8_t>& degenerate,
         const Hierarchy* h)
        : bvh(make_bvh(v, f, h)) {
      const std::size_t m = f.size() / 3;
      skip.resize(m);
      for (std::size_t s = 0; s < m; ++s) {
        skip[s] = degenerate[bvh.order()[s]];
        if (!skip[s]) bbox += triangle(static_cast<std::int32_t>(s)).bbox();
      }
    }
    // the triangle of a slot, for the exact predicates (its corners as the hierarchy holds them)
    Triangle_3 triangle(std::int32_t slot) const {
      const double* t = bvh.triangles() + 9 * slot;
      return Triangle_3(Point_3(t[0], t[1], t[2]), Point_3(t[3], t[4], t[5]), Point_3(t[6], t[7], t[8]));
    }
  };

  // the squared distance of p to the input; out: its closest point (3 doubles)
  double nearest(const Point_3& p, double* out) const {
    const double q[3] = {CGAL::to_double(p.x()), CGAL::to_double(p.y()), CGAL::to_double(p.z())};
    std::int64_t face;
    std::int32_t slot;
    return data_->bvh.nearest(q, -1, out, &face, &slot, data_->skip.data());
  }

  static double dot(const double* a, const double* b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
  static double norm(const double* a) { return std::sqrt(dot(a, a)); }
  static void sub(const double* a, const double* b, double* out) {
    for (int k = 0; k < 3; ++k) out[k] = a[k] - b[k];
  }
  static void cross(const double* a, const double* b, double* out) {
    out[0] = a[1] * b[2] - a[2] * b[1];
    out[1] = a[2] * b[0] - a[0] * b[2];
    out[2] = a[0] * b[1] - a[1] * b[0];
  }
  static double box_sq(const double* q, const double* lo, const double* hi) {
    double s = 0.0;
    for (int k = 0; k < 3; ++k) {
      const double e = q[k] < lo[k] ? lo[k] - q[k] : (q[k] > hi[k] ? q[k] - hi[k] : 0.0);
      s += e * e;
    }
    return s;
  }
  static void triangle_box(const double* t, double* lo, double* hi) {
    for (int k = 0; k < 3; ++k) {
      lo[k] = std::min({t[k], t[3 + k], t[6 + k]});
      hi[k] = std::max({t[k], t[3 + k], t[6 + k]});
    }
  }

  // A plane through a with normal n (not unit), the bound of its computation's error per unit
  // of |x - a|_1, and whether it may be used at all.
  struct Plane {
    double a[3], n[3], error;
    bool usable;

    Plane() = default;
    Plane(const double* p0, const double* p1, const double* p2) {
      double u[3], v[3];
      sub(p1, p0, u);
      sub(p2, p0, v);
      cross(u, v, n);
      std::copy(p0, p0 + 3, a);
      error = kRelative * norm(u) * norm(v);
      usable = error > 0.0;
    }
    // n . (x - a) and its error bound
    double side(const double* x, double* bound) const {
      double d[3];
      sub(x, a, d);
      *bound = error * (std::abs(d[0]) + std::abs(d[1]) + std::abs(d[2]));
      return dot(n, d);
    }
    void flip() {
      for (double& c : n) c = -c;
    }
  };

  // The cell's separating planes: its 4 face planes, normals outward.
  struct Cell {
    double v[4][3], lo[3], hi[3];
    Plane face[4];

    template <typename Q>
    explicit Cell(const Q& q) {
      for (int i = 0; i < 4; ++i) {
        const auto& p = q.m_tet.vertex(i);
        v[i][0] = CGAL::to_double(p.x()), v[i][1] = CGAL::to_double(p.y()), v[i][2] = CGAL::to_double(p.z());
      }
      lo[0] = q.m_bbox.xmin(), lo[1] = q.m_bbox.ymin(), lo[2] = q.m_bbox.zmin();
      hi[0] = q.m_bbox.xmax(), hi[1] = q.m_bbox.ymax(), hi[2] = q.m_bbox.zmax();
      for (int i = 0; i < 4; ++i) {
        Plane& f = face[i];
        f = Plane(v[(i + 1) & 3], v[(i + 2) & 3], v[(i + 3) & 3]);
        double bound;
        const double s = f.side(v[i], &bound);  // the opposite vertex: inside, so s < 0 once outward
        if (!(std::abs(s) > bound)) {
          f.usable = false;  // too flat to tell the sides apart: this plane prunes nothing
        } else if (s > 0.0) {
          f.flip();
        }
      }
    }

    // false only if the box is disjoint from the closed cell
    bool may_meet_box(const double* blo, const double* bhi) const {
      for (int k = 0; k < 3; ++k)
        if (blo[k] > hi[k] || bhi[k] < lo[k]) return false;
      for (const Plane& f : face) {
        if (!f.usable) continue;
        double x[3], bound;  // the box corner farthest into the cell's side of the plane
        for (int k = 0; k < 3; ++k) x[k] = f.n[k] > 0.0 ? blo[k] : bhi[k];
        if (f.side(x, &bound) > bound) return false;
      }
      return true;
    }

    // false only if the triangle (9 doubles) is disjoint from the closed cell
    bool may_meet_triangle(const double* t) const {
      double tlo[3], thi[3];
      triangle_box(t, tlo, thi);
      for (int k = 0; k < 3; ++k)
        if (tlo[k] > hi[k] || thi[k] < lo[k]) return false;
      for (const Plane& f : face) {
        if (!f.usable) continue;
        bool all_out = true;
        for (int c = 0; c < 3 && all_out; ++c) {
          double bound;
          all_out = f.side(t + 3 * c, &bound) > bound;
        }
        if (all_out) return false;
      }
      const Plane own(t, t + 3, t + 6);  // the triangle's plane, the cell's 4 corners on one side?
      if (!own.usable) return true;
      int above = 0, below = 0;
      for (int i = 0; i < 4; ++i) {
        double bound;
        const double s = own.side(v[i], &bound);
        above += s > bound;
        below += s < -bound;
      }
      return above < 4 && below < 4;
    }
  };

  // true only if the triangle's plane is farther than sqrt(r2) from c (so is the triangle)
  static bool plane_farther(const double* t, const double* c, double r2) {
    const Plane own(t, t + 3, t + 6);
    if (!own.usable) return false;
    double bound;
    const double s = std::abs(own.side(c, &bound)) - bound;
    if (!(s > 0.0)) return false;
    const double n = norm(own.n) + own.error * 3.0;  // |n| from above (error per unit length)
    return s * s > r2 * n * n * (1.0 + kRelative);
  }

  // Depth-first over the hierarchy: boxes that may meet the query are opened, triangles that
  // may meet it are tested; the first true test ends the search.
  template <typename BoxTest, typename TriangleTest>
  bool any_triangle(BoxTest box, TriangleTest triangle) const {
    const auto& nodes = data_->bvh.nodes();
    std::int32_t stack[128];  // deeper than any built hierarchy (mesh_query's kStack)
    int top = 0;
    if (box(nodes[0].lo, nodes[0].hi)) stack[top++] = 0;
    while (top) {
      const auto& nd = nodes[stack[--top]];
      if (nd.count > 0) {
        for (std::int32_t s = nd.first; s < nd.first + nd.count; ++s)
          if (!data_->skip[s] && triangle(s)) return true;
        continue;
      }
      const std::int32_t right = nd.first, left = static_cast<std::int32_t>(&nd - nodes.data()) + 1;
      if (box(nodes[right].lo, nodes[right].hi)) stack[top++] = right;
      if (box(nodes[left].lo, nodes[left].hi)) stack[top++] = left;
    }
    return false;
  }

  std::shared_ptr<const Data> data_;
  Geom_traits gt_;
};

}  // namespace cgal_wrap
