#include "crossing.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>

namespace pair_kernels {
namespace {

// sign of the 2-D edge function of (a, b) at q, ties by simulation of simplicity; returns 0 only
// for a = b (a degenerate edge)
inline int edge_sign(double au, double av, double bu, double bv, double qu, double qv) {
  double e = (au - qu) * (bv - qv) - (av - qv) * (bu - qu);
  if (e > 0) return 1;
  if (e < 0) return -1;
  double d1 = av - bv;  // d e / d qu
  if (d1 != 0) return d1 > 0 ? 1 : -1;
  double d2 = bu - au;  // d e / d qv
  return d2 > 0 ? 1 : (d2 < 0 ? -1 : 0);
}

constexpr std::int64_t kMaxCellsPerAxis = 4096;

}  // namespace

CrossingGrid::CrossingGrid(const double* vertices, std::int64_t n_vertices, const std::int64_t* faces,
                           std::int64_t n_faces) {
  if (n_faces > std::numeric_limits<std::int32_t>::max() / 4) throw std::invalid_argument("too many faces");
  (void)n_vertices;
  // ray axis: the one along which the triangles' projected bounding boxes, relative to the
  // projected bounding box of the mesh, overlap least (expected triangles per grid cell)
  double lo[3], hi[3], proj[3] = {0, 0, 0};
  for (int c = 0; c < 3; ++c) lo[c] = std::numeric_limits<double>::infinity(), hi[c] = -lo[c];
  for (std::int64_t f = 0; f < n_faces; ++f) {
    double e[3];
    for (int c = 0; c < 3; ++c) {
      double x = vertices[3 * faces[3 * f] + c], y = vertices[3 * faces[3 * f + 1] + c],
             z = vertices[3 * faces[3 * f + 2] + c];
      double l = std::min({x, y, z}), h = std::max({x, y, z});
      lo[c] = std::min(lo[c], l), hi[c] = std::max(hi[c], h);
      e[c] = h - l;
    }
    proj[0] += e[1] * e[2], proj[1] += e[2] * e[0], proj[2] += e[0] * e[1];
  }
  axis_ = 2;
  if (n_faces > 0) {
    double best = std::numeric_limits<double>::infinity();
    for (int a = 0; a < 3; ++a) {
      int u = (a + 1) % 3, v = (a + 2) % 3;
      double area = std::max(hi[u] - lo[u], 1e-300) * std::max(hi[v] - lo[v], 1e-300);
      double cost = proj[a] / area;
      if (cost < best) best = cost, axis_ = a;
    }
  }
  u_ = (axis_ + 1) % 3, v_ = (axis_ + 2) % 3;
  tri_.resize(9 * n_faces);
  for (std::int64_t f = 0; f < n_faces; ++f)
    for (int k = 0; k < 3; ++k) {
      const double* p = vertices + 3 * faces[3 * f + k];
      tri_[9 * f + 3 * k] = p[u_], tri_[9 * f + 3 * k + 1] = p[v_], tri_[9 * f + 3 * k + 2] = p[axis_];
    }
  if (n_faces == 0) {
    start_.assign(2, 0);
    return;
  }
  // about two cells per triangle, square cells
  double su = std::max(hi[u_] - lo[u_], 1e-300), sv = std::max(hi[v_] - lo[v_], 1e-300);
  double cell = std::sqrt(su * sv / (2.0 * n_faces));
  nu_ = static_cast<std::int32_t>(std::clamp<std::int64_t>(static_cast<std::int64_t>(su / cell) + 1, 1, kMaxCellsPerAxis));
  nv_ = static_cast<std::int32_t>(std::clamp<std::int64_t>(static_cast<std::int64_t>(sv / cell) + 1, 1, kMaxCellsPerAxis));
  lo_u_ = lo[u_], lo_v_ = lo[v_];
  inv_u_ = nu_ / su, inv_v_ = nv_ / sv;
  auto cu = [&](double x) { return std::clamp<std::int32_t>(static_cast<std::int32_t>((x - lo_u_) * inv_u_), 0, nu_ - 1); };
  auto cv = [&](double x) { return std::clamp<std::int32_t>(static_cast<std::int32_t>((x - lo_v_) * inv_v_), 0, nv_ - 1); };
  std::vector<std::int32_t> range(4 * n_faces);
  std::vector<std::int32_t> count(static_cast<std::size_t>(nu_) * nv_ + 1, 0);
  for (std::int64_t f = 0; f < n_faces; ++f) {
    const double* t = &tri_[9 * f];
    std::int32_t u0 = cu(std::min({t[0], t[3], t[6]})), u1 = cu(std::max({t[0], t[3], t[6]}));
    std::int32_t v0 = cv(std::min({t[1], t[4], t[7]})), v1 = cv(std::max({t[1], t[4], t[7]}));
    range[4 * f] = u0, range[4 * f + 1] = u1, range[4 * f + 2] = v0, range[4 * f + 3] = v1;
    for (std::int32_t i = u0; i <= u1; ++i)
      for (std::int32_t j = v0; j <= v1; ++j) ++count[static_cast<std::size_t>(i) * nv_ + j + 1];
  }
  for (std::size_t c = 1; c < count.size(); ++c) count[c] += count[c - 1];
  start_ = count;
  items_.resize(count.back());
  for (std::int64_t f = 0; f < n_faces; ++f)
    for (std::int32_t i = range[4 * f]; i <= range[4 * f + 1]; ++i)
      for (std::int32_t j = range[4 * f + 2]; j <= range[4 * f + 3]; ++j)
        items_[count[static_cast<std::size_t>(i) * nv_ + j]++] = static_cast<std::int32_t>(f);
}

void CrossingGrid::winding(const double* queries, std::int64_t n, std::int32_t* out) const {
  // queries grouped by cell (counting sort), so that a cell's triangles are read once per group
  const std::size_t n_cells = static_cast<std::size_t>(nu_) * nv_;
  std::vector<std::int64_t> cell_of(n);
  std::vector<std::int32_t> first(n_cells + 2, 0);
  for (std::int64_t i = 0; i < n; ++i) {
    double fu = (queries[3 * i + u_] - lo_u_) * inv_u_, fv = (queries[3 * i + v_] - lo_v_) * inv_v_;
    std::int64_t cell = static_cast<std::int64_t>(n_cells);  // outside the grid: no triangle
    if (!items_.empty() && fu >= 0 && fv >= 0 && fu < nu_ + 1.0 && fv < nv_ + 1.0)
      cell = static_cast<std::int64_t>(std::min<std::int32_t>(static_cast<std::int32_t>(fu), nu_ - 1)) * nv_ +
             std::min<std::int32_t>(static_cast<std::int32_t>(fv), nv_ - 1);
    cell_of[i] = cell;
    ++first[cell + 1];
  }
  for (std::size_t c = 1; c < first.size(); ++c) first[c] += first[c - 1];
  std::vector<std::int64_t> order(n);
  for (std::int64_t i = 0; i < n; ++i) order[first[cell_of[i]]++] = i;
  for (std::int64_t i : order) {
    std::int64_t cell = cell_of[i];
    double qu = queries[3 * i + u_], qv = queries[3 * i + v_], qw = queries[3 * i + axis_];
    std::int32_t w = 0;
    if (cell < static_cast<std::int64_t>(n_cells)) {
      for (std::int32_t k = start_[cell]; k < start_[cell + 1]; ++k) {
        const double* t = &tri_[9 * items_[k]];
        int s = edge_sign(t[0], t[1], t[3], t[4], qu, qv);
        if (s == 0 || edge_sign(t[3], t[4], t[6], t[7], qu, qv) != s || edge_sign(t[6], t[7], t[0], t[1], qu, qv) != s)
          continue;
        // crossing beyond q along +axis: the barycentric mean of the corners' depths vs qw
        double ea = (t[3] - qu) * (t[7] - qv) - (t[4] - qv) * (t[6] - qu);  // (b, c)
        double eb = (t[6] - qu) * (t[1] - qv) - (t[7] - qv) * (t[0] - qu);  // (c, a)
        double ec = (t[0] - qu) * (t[4] - qv) - (t[1] - qv) * (t[3] - qu);  // (a, b)
        double depth = ea * (t[2] - qw) + eb * (t[5] - qw) + ec * (t[8] - qw);
        if (depth * s > 0) w += s;
      }
    }
    out[i] = w;
  }
}

}  // namespace pair_kernels
