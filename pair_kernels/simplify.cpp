#include "simplify.hpp"

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <utility>

namespace pair_kernels {
namespace {

constexpr double kMinNormalDot = 0.5;  // a moved face's normal turns by at most 60 degrees
constexpr double kMinArea2 = 1e-24;    // a moved face's (2 area)^2 / (longest edge)^4 at least this

using Vec = std::array<double, 3>;
using Quadric = std::array<double, 10>;  // xx xy xz xw yy yz yw zz zw ww of the plane quadric

Vec sub(const Vec& a, const Vec& b) { return {a[0] - b[0], a[1] - b[1], a[2] - b[2]}; }
Vec cross(const Vec& a, const Vec& b) { return {a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]}; }
double dot(const Vec& a, const Vec& b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }

// squared distance of p to the planes summed in q
double error(const Quadric& q, const Vec& p) {
  const double x = p[0], y = p[1], z = p[2];
  return q[0] * x * x + 2 * q[1] * x * y + 2 * q[2] * x * z + 2 * q[3] * x + q[4] * y * y + 2 * q[5] * y * z +
         2 * q[6] * y + q[7] * z * z + 2 * q[8] * z + q[9];
}

// unit normal of triangle (a, b, c) and its shape quality (2 area)^2 / (longest edge)^4 (0 for a
// degenerate triangle)
Vec unit_normal(const Vec& a, const Vec& b, const Vec& c, double* quality) {
  Vec n = cross(sub(b, a), sub(c, a));
  const double n2 = dot(n, n);
  const double e = std::max({dot(sub(b, a), sub(b, a)), dot(sub(c, b), sub(c, b)), dot(sub(a, c), sub(a, c))});
  *quality = e > 0 ? n2 / (e * e) : 0.0;
  if (n2 > 0) {
    const double s = 1.0 / std::sqrt(n2);
    n = {n[0] * s, n[1] * s, n[2] * s};
  }
  return n;
}

class Collapser {
 public:
  Collapser(const double* vertices, std::int64_t n_vertices, const std::int64_t* faces, std::int64_t n_faces,
            const std::int32_t* joints, const double* weights, std::int64_t n_influences)
      : pos_(n_vertices), quadric_(n_vertices, Quadric{}), locked_(n_vertices, 0), faces_of_(n_vertices),
        tri_(n_faces), normal_(n_faces), dead_(n_faces, 0), dirty_(n_faces, 0), spread_(n_vertices, 0.0),
        skin_start_(n_vertices + 1, 0) {
    // each vertex's skin as (joint, weight) sorted by joint, repeated joints summed, zeros dropped
    std::vector<std::pair<std::int32_t, double>> w;
    for (std::int64_t i = 0; i < n_vertices; ++i) {
      w.clear();
      for (std::int64_t k = 0; k < n_influences; ++k)
        if (weights[i * n_influences + k] != 0) w.emplace_back(joints[i * n_influences + k], weights[i * n_influences + k]);
      std::sort(w.begin(), w.end());
      for (std::size_t k = 0; k < w.size(); ++k) {
        if (static_cast<std::int64_t>(skin_.size()) > skin_start_[i] && skin_.back().first == w[k].first)
          skin_.back().second += w[k].second;
        else
          skin_.push_back(w[k]);
      }
      skin_start_[i + 1] = static_cast<std::int64_t>(skin_.size());
    }
    for (std::int64_t i = 0; i < n_vertices; ++i) pos_[i] = {vertices[3 * i], vertices[3 * i + 1], vertices[3 * i + 2]};
    for (std::int64_t t = 0; t < n_faces; ++t) {
      for (int k = 0; k < 3; ++k) {
        const std::int64_t v = faces[3 * t + k];
        if (v < 0 || v >= n_vertices) throw std::invalid_argument("face index out of range");
        tri_[t][k] = v;
      }
      double quality;
      const Vec n = unit_normal(pos_[tri_[t][0]], pos_[tri_[t][1]], pos_[tri_[t][2]], &quality);
      normal_[t] = n;
      if (!(quality > kMinArea2) || tri_[t][0] == tri_[t][1] || tri_[t][1] == tri_[t][2] || tri_[t][2] == tri_[t][0]) {
        for (std::int64_t v : tri_[t]) locked_[v] = 1;  // degenerate: left as it is
        continue;
      }
      const double w = -dot(n, pos_[tri_[t][0]]);
      const Quadric q = {n[0] * n[0], n[0] * n[1], n[0] * n[2], n[0] * w, n[1] * n[1], n[1] * n[2], n[1] * w,
                         n[2] * n[2], n[2] * w, w * w};
      for (std::int64_t v : tri_[t])
        for (int k = 0; k < 10; ++k) quadric_[v][k] += q[k];
    }
    for (std::int64_t t = 0; t < n_faces; ++t)
      for (std::int64_t v : tri_[t]) faces_of_[v].push_back(t);
    lock_non_manifold();
  }

  // passes over the faces until one collapses nothing
  void run(double max_error, double max_weight_change) {
    const double limit = max_error * max_error;
    const std::int64_t n_faces = static_cast<std::int64_t>(tri_.size());
    for (bool any = true; any;) {
      any = false;
      std::fill(dirty_.begin(), dirty_.end(), 0);
      for (std::int64_t t = 0; t < n_faces; ++t) {
        if (dead_[t] || dirty_[t]) continue;
        for (int j = 0; j < 3; ++j) {
          const std::int64_t a = tri_[t][j], b = tri_[t][(j + 1) % 3];
          Quadric q;
          for (int k = 0; k < 10; ++k) q[k] = quadric_[a][k] + quadric_[b][k];
          const double inf = std::numeric_limits<double>::infinity();
          const double e_ab = locked_[a] ? inf : error(q, pos_[b]);  // a removed, b kept
          const double e_ba = locked_[b] ? inf : error(q, pos_[a]);
          std::int64_t rem = a, keep = b;
          double e = e_ab;
          if (e_ba < e_ab) rem = b, keep = a, e = e_ba;
          if (!(e <= limit)) continue;
          if (try_collapse(rem, keep, max_weight_change) ||
              (e_ab <= limit && e_ba <= limit && try_collapse(keep, rem, max_weight_change))) {
            any = true;
            break;
          }
        }
      }
    }
  }

  Simplified result() const {
    Simplified out;
    std::vector<std::int64_t> index(pos_.size(), -1);
    for (std::size_t t = 0; t < tri_.size(); ++t)
      if (!dead_[t])
        for (std::int64_t v : tri_[t]) index[v] = 0;
    for (std::size_t v = 0; v < pos_.size(); ++v)
      if (index[v] == 0) index[v] = static_cast<std::int64_t>(out.kept.size()), out.kept.push_back(static_cast<std::int64_t>(v));
    for (std::size_t t = 0; t < tri_.size(); ++t)
      if (!dead_[t])
        for (std::int64_t v : tri_[t]) out.faces.push_back(index[v]);
    return out;
  }

 private:
  // vertices on an edge that is not shared by exactly two faces traversing it in opposite
  // directions never move
  void lock_non_manifold() {
    const std::size_t n_faces = tri_.size();
    struct Edge {
      std::int64_t lo, hi;
      int forward;
    };
    std::vector<Edge> edges;
    edges.reserve(3 * n_faces);
    for (std::size_t t = 0; t < n_faces; ++t)
      for (int k = 0; k < 3; ++k) {
        const std::int64_t a = tri_[t][k], b = tri_[t][(k + 1) % 3];
        edges.push_back({std::min(a, b), std::max(a, b), a < b ? 1 : 0});
      }
    std::sort(edges.begin(), edges.end(), [](const Edge& x, const Edge& y) { return x.lo != y.lo ? x.lo < y.lo : x.hi < y.hi; });
    for (std::size_t i = 0; i < edges.size();) {
      std::size_t j = i;
      int forward = 0;
      while (j < edges.size() && edges[j].lo == edges[i].lo && edges[j].hi == edges[i].hi) forward += edges[j++].forward;
      if (j - i != 2 || forward != 1) locked_[edges[i].lo] = locked_[edges[i].hi] = 1;
      i = j;
    }
  }

  // L1 distance of two vertices' skin weights
  double weight_change(std::int64_t a, std::int64_t b) const {
    double d = 0;
    std::int64_t i = skin_start_[a], j = skin_start_[b];
    const std::int64_t ie = skin_start_[a + 1], je = skin_start_[b + 1];
    while (i < ie || j < je) {
      if (j >= je || (i < ie && skin_[i].first < skin_[j].first)) d += std::abs(skin_[i++].second);
      else if (i >= ie || skin_[j].first < skin_[i].first) d += std::abs(skin_[j++].second);
      else d += std::abs(skin_[i++].second - skin_[j++].second);
    }
    return d;
  }

  bool has(std::int64_t t, std::int64_t v) const { return tri_[t][0] == v || tri_[t][1] == v || tri_[t][2] == v; }

  // the live faces of v (dropping dead ones from its list)
  std::vector<std::int64_t>& live_faces(std::int64_t v) {
    auto& list = faces_of_[v];
    list.erase(std::remove_if(list.begin(), list.end(), [&](std::int64_t t) { return dead_[t] != 0; }), list.end());
    return list;
  }

  void neighbours(std::int64_t v, std::vector<std::int64_t>& out) {
    out.clear();
    for (std::int64_t t : live_faces(v))
      for (std::int64_t u : tri_[t])
        if (u != v) out.push_back(u);
    std::sort(out.begin(), out.end());
    out.erase(std::unique(out.begin(), out.end()), out.end());
  }

  bool try_collapse(std::int64_t rem, std::int64_t keep, double max_weight_change) {
    // the edge has exactly two faces, and the two vertices share exactly their opposite corners
    int shared = 0;
    for (std::int64_t t : live_faces(rem)) shared += has(t, keep);
    if (shared != 2) return false;
    neighbours(rem, nr_);
    neighbours(keep, nk_);
    std::size_t common = 0;
    for (std::size_t i = 0, j = 0; i < nr_.size() && j < nk_.size();) {
      if (nr_[i] < nk_[j]) ++i;
      else if (nk_[j] < nr_[i]) ++j;
      else ++common, ++i, ++j;
    }
    if (common != 2) return false;
    // rem's one-ring, which the moved faces span, is skinned as rem and every vertex it absorbed
    // (within max_weight_change): that surface moves with the same blend in every pose
    for (std::int64_t x : nr_)
      if (!(spread_[rem] + weight_change(rem, x) <= max_weight_change)) return false;
    // the moved faces neither flip nor degenerate
    for (std::int64_t t : faces_of_[rem]) {
      if (has(t, keep)) continue;
      Vec c[3];
      for (int k = 0; k < 3; ++k) c[k] = pos_[tri_[t][k] == rem ? keep : tri_[t][k]];
      double quality;
      const Vec n = unit_normal(c[0], c[1], c[2], &quality);
      if (!(quality > kMinArea2) || dot(n, normal_[t]) < kMinNormalDot) return false;
    }
    for (std::int64_t t : faces_of_[rem]) {
      if (has(t, keep)) {
        dead_[t] = 1;
        continue;
      }
      for (auto& v : tri_[t])
        if (v == rem) v = keep;
      double quality;
      normal_[t] = unit_normal(pos_[tri_[t][0]], pos_[tri_[t][1]], pos_[tri_[t][2]], &quality);
      faces_of_[keep].push_back(t);
    }
    faces_of_[rem].clear();
    for (int k = 0; k < 10; ++k) quadric_[keep][k] += quadric_[rem][k];
    spread_[keep] = std::max(spread_[keep], spread_[rem] + weight_change(rem, keep));
    for (std::int64_t t : live_faces(keep)) dirty_[t] = 1;
    return true;
  }

  std::vector<Vec> pos_;
  std::vector<Quadric> quadric_;
  std::vector<char> locked_;
  std::vector<std::vector<std::int64_t>> faces_of_;
  std::vector<std::array<std::int64_t, 3>> tri_;
  std::vector<Vec> normal_;
  std::vector<char> dead_, dirty_;
  std::vector<std::int64_t> nr_, nk_;
  std::vector<double> spread_;                         // L1 bound of absorbed skins from the vertex's own
  std::vector<std::int64_t> skin_start_;               // CSR over vertices
  std::vector<std::pair<std::int32_t, double>> skin_;  // (joint, weight), by joint
};

}  // namespace

Simplified simplify_bounded(const double* vertices, std::int64_t n_vertices, const std::int64_t* faces,
                            std::int64_t n_faces, const std::int32_t* joints, const double* weights,
                            std::int64_t n_influences, double max_error, double max_weight_change) {
  if (!(max_error >= 0) || !std::isfinite(max_error)) throw std::invalid_argument("max_error must be finite and >= 0");
  if (!(max_weight_change >= 0)) throw std::invalid_argument("max_weight_change must be >= 0");
  Collapser c(vertices, n_vertices, faces, n_faces, joints, weights, n_influences);
  c.run(max_error, max_weight_change);
  return c.result();
}

}  // namespace pair_kernels
