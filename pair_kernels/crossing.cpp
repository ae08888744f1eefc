#include "crossing.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>

namespace pair_kernels {
namespace {

// sign of the 2-D edge function E = (a - q) x (b - q) of edge (a, b) at q: the same two products
// for the edge reversed, so exactly negated; exactly 0 when q is a corner (the differences
// vanish). Ties by simulation of simplicity (q moved by (d, d^2), d -> 0+: the sign of
// dE/dqu = av - bv, else of dE/dqv = bu - au); 0 only for a degenerate edge.
inline int edge_sign(const double* a, const double* b, double qu, double qv, double* value) {
  double v = (a[0] - qu) * (b[1] - qv) - (a[1] - qv) * (b[0] - qu);
  *value = v;
  if (v > 0) return 1;
  if (v < 0) return -1;
  double d1 = a[1] - b[1];
  if (d1 != 0) return d1 > 0 ? 1 : -1;
  double d2 = b[0] - a[0];
  return d2 > 0 ? 1 : (d2 < 0 ? -1 : 0);
}

// per triangle: projected box (4), projected corners a, b, c (6), their depths along the ray (3),
// bounds of the depth of its depth bucket and every later one, for a ray along +axis and -axis (2)
constexpr int kStride = 15;
constexpr std::int64_t kDepthBuckets = 1024;
// per triangle and ray direction, in depth-bucket order: its slot and cell range (4)
constexpr std::int64_t kSorted = 5;

constexpr std::int64_t kMaxCellsPerAxis = 4096;
constexpr std::int64_t kMaxEntriesPerFace = 64;

}  // namespace

CrossingGrid::CrossingGrid(const double* vertices, std::int64_t n_vertices, const std::int64_t* faces,
                           std::int64_t n_faces) {
  build(vertices, n_vertices, faces, n_faces);
}

void CrossingGrid::build(const double* vertices, std::int64_t n_vertices, const std::int64_t* faces, std::int64_t n_faces,
                         std::int64_t queries) {
  if (n_faces > std::numeric_limits<std::int32_t>::max() / kMaxEntriesPerFace) throw std::invalid_argument("too many faces");
  (void)n_vertices;
  std::vector<double>& box = scratch_.box;
  std::vector<std::int32_t>& range = scratch_.range;
  // per face its bounding box (lo x y z, hi x y z); the ray axis: the one along which the
  // triangles' projected boxes, relative to the mesh's projected box, overlap least (expected
  // triangles per grid cell)
  box.resize(6 * n_faces);
  double lo[3], hi[3], proj[3] = {0, 0, 0};
  for (int c = 0; c < 3; ++c) lo[c] = std::numeric_limits<double>::infinity(), hi[c] = -lo[c];
  for (std::int64_t f = 0; f < n_faces; ++f) {
    const double *a = vertices + 3 * faces[3 * f], *b = vertices + 3 * faces[3 * f + 1], *c3 = vertices + 3 * faces[3 * f + 2];
    double* bx = &box[6 * f];
    double e[3];
    for (int c = 0; c < 3; ++c) {
      double l = std::min({a[c], b[c], c3[c]}), h = std::max({a[c], b[c], c3[c]});
      bx[c] = l, bx[3 + c] = h;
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
  if (n_faces == 0) {
    nu_ = nv_ = 1;
    start_.assign(2, 0);
    items_.clear(), items_back_.clear(), tri_.clear(), mid_.assign(1, 0.0);
    return;
  }
  // about one cell per four triangles (at most one per query when told how many), square cells;
  // coarser while the cell lists would exceed kMaxEntriesPerFace entries per triangle (large
  // overlapping triangles)
  double su = std::max(hi[u_] - lo[u_], 1e-300), sv = std::max(hi[v_] - lo[v_], 1e-300);
  double n_cells_wanted = 0.25 * static_cast<double>(n_faces);
  if (queries > 0) n_cells_wanted = std::min(n_cells_wanted, static_cast<double>(queries));
  double cell = std::sqrt(su * sv / std::max(n_cells_wanted, 1.0));
  auto cu = [&](double x) { return std::clamp<std::int32_t>(static_cast<std::int32_t>((x - lo_u_) * inv_u_), 0, nu_ - 1); };
  auto cv = [&](double x) { return std::clamp<std::int32_t>(static_cast<std::int32_t>((x - lo_v_) * inv_v_), 0, nv_ - 1); };
  lo_u_ = lo[u_], lo_v_ = lo[v_];
  // cell range of each triangle's projected box
  range.resize(4 * n_faces);
  for (;;) {
    nu_ = static_cast<std::int32_t>(std::clamp<std::int64_t>(static_cast<std::int64_t>(su / cell) + 1, 1, kMaxCellsPerAxis));
    nv_ = static_cast<std::int32_t>(std::clamp<std::int64_t>(static_cast<std::int64_t>(sv / cell) + 1, 1, kMaxCellsPerAxis));
    inv_u_ = nu_ / su, inv_v_ = nv_ / sv;
    std::int64_t entries = 0;
    for (std::int64_t f = 0; f < n_faces; ++f) {
      const double* bx = &box[6 * f];
      std::int32_t* r = &range[4 * f];
      r[0] = cu(bx[u_]), r[1] = cu(bx[3 + u_]), r[2] = cv(bx[v_]), r[3] = cv(bx[3 + v_]);
      entries += std::int64_t(r[1] - r[0] + 1) * (r[3] - r[2] + 1);
    }
    if (entries <= kMaxEntriesPerFace * n_faces || (nu_ == 1 && nv_ == 1)) break;
    cell *= 2.0;
  }
  const std::size_t n_cells = static_cast<std::size_t>(nu_) * nv_;
  // triangles stored in the order of their first cell, so that a cell's triangles lie close
  // together in memory; per cell its depth range along the ray axis
  std::vector<std::int32_t>&count = scratch_.count, &first = scratch_.first;
  std::vector<double>&cell_lo = scratch_.cell_lo, &cell_hi = scratch_.cell_hi;
  count.assign(n_cells + 1, 0), first.assign(n_cells + 1, 0);
  cell_lo.assign(n_cells, std::numeric_limits<double>::infinity()), cell_hi.assign(n_cells, -std::numeric_limits<double>::infinity());
  for (std::int64_t f = 0; f < n_faces; ++f) {
    const std::int32_t* r = &range[4 * f];
    const double wl = box[6 * f + axis_], wh = box[6 * f + 3 + axis_];
    ++first[static_cast<std::size_t>(r[0]) * nv_ + r[2] + 1];
    for (std::int32_t i = r[0]; i <= r[1]; ++i)
      for (std::int32_t j = r[2]; j <= r[3]; ++j) {
        const std::size_t c = static_cast<std::size_t>(i) * nv_ + j;
        ++count[c + 1];
        cell_lo[c] = std::min(cell_lo[c], wl), cell_hi[c] = std::max(cell_hi[c], wh);
      }
  }
  for (std::size_t c = 1; c <= n_cells; ++c) count[c] += count[c - 1], first[c] += first[c - 1];
  mid_.resize(n_cells);
  for (std::size_t c = 0; c < n_cells; ++c) mid_[c] = count[c + 1] > count[c] ? 0.5 * (cell_lo[c] + cell_hi[c]) : 0.0;
  std::vector<std::int32_t>& slot = scratch_.slot;
  slot.resize(n_faces);
  for (std::int64_t f = 0; f < n_faces; ++f)
    slot[f] = first[static_cast<std::size_t>(range[4 * f]) * nv_ + range[4 * f + 2]]++;
  // each cell lists its triangles twice, for a ray along +axis by decreasing farthest depth and
  // for a ray along -axis by increasing nearest depth (counting sorts on kDepthBuckets buckets):
  // a query stops at the first triangle whose bucket, and every later one, lies wholly behind
  // it; t[13] and t[14] hold those bounds
  const std::int32_t n_buckets = static_cast<std::int32_t>(std::clamp<std::int64_t>(n_faces, 1, kDepthBuckets));
  const double w_lo = lo[axis_], w_scale = hi[axis_] > lo[axis_] ? n_buckets / (hi[axis_] - lo[axis_]) : 0.0;
  std::vector<std::int32_t>&bucket = scratch_.bucket, &bucket_first = scratch_.bucket_first, &sorted = scratch_.sorted,
                            &next = scratch_.next;
  std::vector<double>& reach = scratch_.reach;
  bucket.resize(2 * n_faces), bucket_first.resize(2 * (n_buckets + 1)), reach.resize(2 * n_buckets);
  sorted.resize(2 * kSorted * n_faces);
  for (int dir = 0; dir < 2; ++dir) {  // 0: +axis, farthest first; 1: -axis, nearest first
    std::int32_t* bucket_d = &bucket[dir * n_faces];
    std::int32_t* first_d = &bucket_first[dir * (n_buckets + 1)];
    double* reach_d = &reach[dir * n_buckets];
    const double sign = dir == 0 ? 1.0 : -1.0;
    std::fill(first_d, first_d + n_buckets + 1, 0);
    std::fill(reach_d, reach_d + n_buckets, -std::numeric_limits<double>::infinity());
    for (std::int64_t f = 0; f < n_faces; ++f) {
      const double w = box[6 * f + (dir == 0 ? 3 : 0) + axis_];
      std::int32_t b = std::clamp<std::int32_t>(static_cast<std::int32_t>((w - w_lo) * w_scale), 0, n_buckets - 1);
      if (dir == 0) b = n_buckets - 1 - b;
      bucket_d[f] = b, reach_d[b] = std::max(reach_d[b], sign * w);
      ++first_d[b + 1];
    }
    for (std::int32_t b = n_buckets - 1; b > 0; --b) reach_d[b - 1] = std::max(reach_d[b - 1], reach_d[b]);  // and every later bucket
    for (std::int32_t b = 0; b < n_buckets; ++b) first_d[b + 1] += first_d[b];
    for (std::int64_t f = 0; f < n_faces; ++f) {  // what the cell lists need, in bucket order (read in order below)
      std::int32_t* o = &sorted[kSorted * (dir * n_faces + first_d[bucket_d[f]]++)];
      o[0] = slot[f];
      std::copy(&range[4 * f], &range[4 * f + 4], o + 1);
    }
  }
  tri_.resize(kStride * n_faces);
  for (std::int64_t f = 0; f < n_faces; ++f) {
    double pu[3], pv[3], pw[3];
    for (int k = 0; k < 3; ++k) {
      const double* p = vertices + 3 * faces[3 * f + k];
      pu[k] = p[u_], pv[k] = p[v_], pw[k] = p[axis_];
    }
    const double* bx = &box[6 * f];
    double* t = &tri_[kStride * static_cast<std::size_t>(slot[f])];
    t[0] = bx[u_], t[1] = bx[3 + u_], t[2] = bx[v_], t[3] = bx[3 + v_];
    for (int k = 0; k < 3; ++k) t[4 + 2 * k] = pu[k], t[5 + 2 * k] = pv[k], t[10 + k] = pw[k];
    t[13] = reach[bucket[f]], t[14] = -reach[n_buckets + bucket[n_faces + f]];
  }
  start_ = count;
  for (int dir = 0; dir < 2; ++dir) {
    std::vector<std::int32_t>& items = dir == 0 ? items_ : items_back_;
    items.resize(count.back());
    next.assign(start_.begin(), start_.end() - 1);
    for (std::int64_t k = 0; k < n_faces; ++k) {
      const std::int32_t* o = &sorted[kSorted * (dir * n_faces + k)];
      const std::int32_t* r = o + 1;
      for (std::int32_t i = r[0]; i <= r[1]; ++i)
        for (std::int32_t j = r[2]; j <= r[3]; ++j) items[next[static_cast<std::size_t>(i) * nv_ + j]++] = o[0];
    }
  }
}

void CrossingGrid::winding(const double* queries, std::int64_t n, std::int32_t* out) const {
  // queries grouped by cell (counting sort, coordinates copied in that order), so that the cells
  // and their triangles are read in memory order
  const std::size_t n_cells = static_cast<std::size_t>(nu_) * nv_;
  struct Query {
    double u, v, w;
    std::int64_t cell, index;
  };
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
  std::vector<Query> sorted(n);
  for (std::int64_t i = 0; i < n; ++i)
    sorted[first[cell_of[i]]++] = Query{queries[3 * i + u_], queries[3 * i + v_], queries[3 * i + axis_], cell_of[i], i};
  for (const Query& q : sorted) {
    std::int32_t w = 0;
    if (q.cell < static_cast<std::int64_t>(n_cells)) {
      const double qu = q.u, qv = q.v, qw = q.w;
      // the ray along +axis or -axis, whichever crosses less of the cell's depth range; for a
      // closed surface both count the same crossings (those on the whole line sum to 0)
      const bool forward = qw >= mid_[q.cell];
      const std::int32_t* items = forward ? items_.data() : items_back_.data();
      for (std::int32_t k = start_[q.cell]; k < start_[q.cell + 1]; ++k) {
        const double* t = &tri_[kStride * static_cast<std::size_t>(items[k])];
        if (forward ? t[13] <= qw : t[14] >= qw) break;  // this and every later triangle lie behind q along the ray
        if (qu < t[0] || qu > t[1] || qv < t[2] || qv > t[3]) continue;  // outside the projected box
        double ec, ea, eb;  // edges (a, b), (b, c), (c, a): weights of c, a, b
        int s = edge_sign(t + 4, t + 6, qu, qv, &ec);
        if (s == 0 || edge_sign(t + 6, t + 8, qu, qv, &ea) != s || edge_sign(t + 8, t + 4, qu, qv, &eb) != s) continue;
        // crossing on the ray: the barycentric mean of the corners' depths vs qw
        double depth = ea * (t[10] - qw) + eb * (t[11] - qw) + ec * (t[12] - qw);
        if (forward ? depth * s > 0 : depth * s < 0) w += forward ? s : -s;
      }
    }
    out[q.index] = w;
  }
}

}  // namespace pair_kernels
