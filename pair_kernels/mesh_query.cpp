#include "mesh_query.hpp"

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <stdexcept>

namespace pair_kernels {
namespace {

constexpr int kLeafSize = 4;
constexpr int kBins = 16;
constexpr int kMaxSahDepth = 48;  // below it, median halves: depth < 48 + 31 < the traversal stack
constexpr int kMaxDepth = kMaxSahDepth + 31;  // deepest node of a built hierarchy (< 2^31 faces)
constexpr int kStack = 128;                   // traversal stack: holds depth + 1 entries at most
static_assert(kMaxDepth + 1 < kStack, "the traversal stack must hold the deepest path");
constexpr double kInf = std::numeric_limits<double>::infinity();

inline double dot(const double* a, const double* b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }

inline double segment(const double* p, const double* a, const double* b, double* out) {
  double ab[3] = {b[0] - a[0], b[1] - a[1], b[2] - a[2]};
  double ap[3] = {p[0] - a[0], p[1] - a[1], p[2] - a[2]};
  double len2 = dot(ab, ab);
  double t = len2 > 0.0 ? std::clamp(dot(ap, ab) / len2, 0.0, 1.0) : 0.0;
  double s = 0.0;
  for (int c = 0; c < 3; ++c) {
    out[c] = a[c] + t * ab[c];
    double e = p[c] - out[c];
    s += e * e;
  }
  return s;
}

inline double finish(const double* p, const double* q, double* out) {
  double s = 0.0;
  for (int c = 0; c < 3; ++c) {
    out[c] = q[c];
    double e = p[c] - q[c];
    s += e * e;
  }
  return s;
}

inline double box_sq(const double* q, const double* lo, const double* hi) {
  double s = 0.0;
  for (int c = 0; c < 3; ++c) {
    double e = q[c] < lo[c] ? lo[c] - q[c] : (q[c] > hi[c] ? q[c] - hi[c] : 0.0);
    s += e * e;
  }
  return s;
}

struct Box {
  double lo[3] = {kInf, kInf, kInf}, hi[3] = {-kInf, -kInf, -kInf};
  void add(const double* l, const double* h) {
    for (int c = 0; c < 3; ++c) lo[c] = std::min(lo[c], l[c]), hi[c] = std::max(hi[c], h[c]);
  }
  double area() const {
    double e[3];
    for (int c = 0; c < 3; ++c) e[c] = std::max(hi[c] - lo[c], 0.0);
    return e[0] * e[1] + e[1] * e[2] + e[2] * e[0];
  }
};

}  // namespace

void barycentric(const double* p, const double* a, const double* b, const double* c, double* out) {
  double e0[3], e1[3], ep[3], e2[3];
  for (int k = 0; k < 3; ++k) e0[k] = b[k] - a[k], e1[k] = c[k] - a[k], ep[k] = p[k] - a[k], e2[k] = c[k] - b[k];
  double d00 = dot(e0, e0), d01 = dot(e0, e1), d11 = dot(e1, e1), d20 = dot(ep, e0), d21 = dot(ep, e1);
  double denom = d00 * d11 - d01 * d01, d22 = dot(e2, e2);
  double longest = std::max(std::max(d00, d11), d22);
  if (denom > 1e-14 * longest * longest) {
    double v = (d11 * d20 - d01 * d21) / denom, w = (d00 * d21 - d01 * d20) / denom;
    out[0] = 1.0 - v - w, out[1] = v, out[2] = w;
  } else {  // degenerate: the projection onto the longest edge (first of equals: ab, ac, bc)
    static const int pairs[3][2] = {{0, 1}, {0, 2}, {1, 2}};
    const double* corner[3] = {a, b, c};
    double lens[3] = {d00, d11, d22};
    int pick = 0;
    for (int k = 1; k < 3; ++k)
      if (lens[k] > lens[pick]) pick = k;
    int i = pairs[pick][0], j = pairs[pick][1];
    double seg[3], rel[3];
    for (int k = 0; k < 3; ++k) seg[k] = corner[j][k] - corner[i][k], rel[k] = p[k] - corner[i][k];
    double ll = dot(seg, seg);
    double t = ll > 0 ? std::clamp(dot(rel, seg) / ll, 0.0, 1.0) : 0.0;
    out[0] = out[1] = out[2] = 0.0;
    out[i] = 1.0 - t;
    out[j] += t;
  }
  double sum = 0.0;
  for (int k = 0; k < 3; ++k) out[k] = std::max(out[k], 0.0), sum += out[k];
  for (int k = 0; k < 3; ++k) out[k] /= sum;
}

double closest_on_triangle(const double* p, const double* a, const double* b, const double* c, double* out) {
  double ab[3], ac[3], ap[3], bp[3], cp[3];
  for (int k = 0; k < 3; ++k) {
    ab[k] = b[k] - a[k], ac[k] = c[k] - a[k], ap[k] = p[k] - a[k];
    bp[k] = p[k] - b[k], cp[k] = p[k] - c[k];
  }
  double d1 = dot(ab, ap), d2 = dot(ac, ap);
  if (d1 <= 0.0 && d2 <= 0.0) return finish(p, a, out);
  double d3 = dot(ab, bp), d4 = dot(ac, bp);
  if (d3 >= 0.0 && d4 <= d3) return finish(p, b, out);
  double d5 = dot(ab, cp), d6 = dot(ac, cp);
  if (d6 >= 0.0 && d5 <= d6) return finish(p, c, out);
  double vc = d1 * d4 - d3 * d2, vb = d5 * d2 - d1 * d6, va = d3 * d6 - d5 * d4;
  if (!(va + vb + vc > 0.0)) {  // degenerate: no interior, the nearest of the three edges
    double t[3], best = segment(p, a, b, out), s;
    if ((s = segment(p, a, c, t)) < best) best = s, std::copy(t, t + 3, out);
    if ((s = segment(p, b, c, t)) < best) best = s, std::copy(t, t + 3, out);
    return best;
  }
  double q[3];
  if (vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0) {
    double v = d1 / (d1 - d3);
    for (int k = 0; k < 3; ++k) q[k] = a[k] + v * ab[k];
    return finish(p, q, out);
  }
  if (vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0) {
    double w = d2 / (d2 - d6);
    for (int k = 0; k < 3; ++k) q[k] = a[k] + w * ac[k];
    return finish(p, q, out);
  }
  if (va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0) {
    double w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
    for (int k = 0; k < 3; ++k) q[k] = b[k] + w * (c[k] - b[k]);
    return finish(p, q, out);
  }
  double denom = 1.0 / (va + vb + vc);
  double v = vb * denom, w = vc * denom;
  for (int k = 0; k < 3; ++k) q[k] = a[k] + ab[k] * v + ac[k] * w;
  return finish(p, q, out);
}

TriangleBVH::TriangleBVH(const double* vertices, std::int64_t n_vertices, const std::int64_t* faces,
                         std::int64_t n_faces)
    : n_vertices_(n_vertices), n_faces_(n_faces), faces_(faces, faces + 3 * n_faces) {
  if (n_faces < 1) throw std::invalid_argument("mesh has no faces");
  if (n_faces > std::numeric_limits<std::int32_t>::max() / 2) throw std::invalid_argument("too many faces");
  std::vector<Prim> prims(n_faces);
  for (std::int64_t f = 0; f < n_faces; ++f) {
    Prim& p = prims[f];
    p.face = static_cast<std::int32_t>(f);
    for (int c = 0; c < 3; ++c) {
      double x = vertices[3 * faces[3 * f] + c], y = vertices[3 * faces[3 * f + 1] + c],
             z = vertices[3 * faces[3 * f + 2] + c];
      p.lo[c] = std::min({x, y, z});
      p.hi[c] = std::max({x, y, z});
      p.centroid[c] = 0.5 * (p.lo[c] + p.hi[c]);
    }
  }
  nodes_.reserve(2 * n_faces / kLeafSize + 2);
  build(prims, 0, static_cast<std::int32_t>(n_faces), 0);
  order_.resize(n_faces);
  for (std::int64_t s = 0; s < n_faces; ++s) order_[s] = prims[s].face;
  tri_.resize(9 * n_faces);
  refit(vertices);
}

TriangleBVH::TriangleBVH(const double* vertices, std::int64_t n_vertices, const std::int64_t* faces,
                         std::int64_t n_faces, const std::int32_t* order, const std::int32_t* nodes,
                         std::int64_t n_nodes)
    : n_vertices_(n_vertices), n_faces_(n_faces), faces_(faces, faces + 3 * n_faces), order_(order, order + n_faces) {
  if (n_faces < 1) throw std::invalid_argument("mesh has no faces");
  if (n_faces > std::numeric_limits<std::int32_t>::max() / 2) throw std::invalid_argument("too many faces");
  if (n_nodes < 1 || n_nodes > 2 * n_faces) throw std::invalid_argument("structure: node count outside [1, 2 faces]");
  nodes_.resize(n_nodes);
  for (std::int64_t i = 0; i < n_nodes; ++i) nodes_[i].first = nodes[2 * i], nodes_[i].count = nodes[2 * i + 1];
  check_structure();
  tri_.resize(9 * n_faces);
  refit(vertices);
}

void TriangleBVH::check_structure() const {
  std::vector<bool> seen(n_faces_, false);
  for (std::int32_t f : order_) {
    if (f < 0 || f >= n_faces_ || seen[f]) throw std::invalid_argument("structure: order is not a permutation of the faces");
    seen[f] = true;
  }
  // depth-first from the root: nodes must come in id order, leaves in slot order
  std::int64_t next_node = 0, next_slot = 0, n_nodes = static_cast<std::int64_t>(nodes_.size());
  std::vector<std::pair<std::int32_t, int>> todo = {{0, 0}};  // (node, depth)
  while (!todo.empty()) {
    auto [id, depth] = todo.back();
    todo.pop_back();
    if (id != next_node++ || id >= n_nodes) throw std::invalid_argument("structure: nodes are not depth-first");
    if (depth > kMaxDepth) throw std::invalid_argument("structure: deeper than a built hierarchy");
    const Node& nd = nodes_[id];
    if (nd.count < 0 || nd.count > kLeafSize) throw std::invalid_argument("structure: a count outside [0, 4]");
    if (nd.count > 0) {
      if (nd.first != next_slot) throw std::invalid_argument("structure: leaves out of slot order");
      next_slot += nd.count;
      continue;
    }
    if (nd.first <= id + 1 || nd.first >= n_nodes)
      throw std::invalid_argument("structure: an inner node's right child is out of range");
    todo.push_back({nd.first, depth + 1});
    todo.push_back({id + 1, depth + 1});
  }
  if (next_node != n_nodes || next_slot != n_faces_)
    throw std::invalid_argument("structure: nodes or slots not covered once");
}

void TriangleBVH::structure(std::int32_t* order, std::int32_t* nodes) const {
  std::copy(order_.begin(), order_.end(), order);
  for (std::size_t i = 0; i < nodes_.size(); ++i) nodes[2 * i] = nodes_[i].first, nodes[2 * i + 1] = nodes_[i].count;
}

std::int32_t TriangleBVH::build(std::vector<Prim>& prims, std::int32_t begin, std::int32_t end, int depth) {
  std::int32_t id = static_cast<std::int32_t>(nodes_.size());
  nodes_.push_back(Node{});
  std::int32_t count = end - begin;
  if (count <= kLeafSize) {
    nodes_[id].first = begin;
    nodes_[id].count = count;
    return id;
  }
  double clo[3] = {kInf, kInf, kInf}, chi[3] = {-kInf, -kInf, -kInf};
  for (std::int32_t i = begin; i < end; ++i)
    for (int c = 0; c < 3; ++c) {
      double v = prims[i].centroid[c];
      clo[c] = std::min(clo[c], v), chi[c] = std::max(chi[c], v);
    }
  // binned SAH over the three axes (one pass over the triangles, in slot order); ties -> the
  // first axis / lowest bin (deterministic)
  std::array<std::array<Box, kBins>, 3> bins;
  std::array<std::array<std::int32_t, kBins>, 3> n{};
  double scale[3];
  for (int axis = 0; axis < 3; ++axis) {
    double extent = chi[axis] - clo[axis];
    scale[axis] = extent > 0.0 ? kBins / extent : 0.0;
  }
  for (std::int32_t i = begin; i < end; ++i) {
    const Prim& p = prims[i];
    for (int axis = 0; axis < 3; ++axis) {
      if (!(scale[axis] > 0.0)) continue;
      int b = std::min(kBins - 1, static_cast<int>((p.centroid[axis] - clo[axis]) * scale[axis]));
      bins[axis][b].add(p.lo, p.hi);
      ++n[axis][b];
    }
  }
  double best_cost = kInf;
  int best_axis = -1, best_bin = -1;
  for (int axis = 0; axis < 3; ++axis) {
    if (!(scale[axis] > 0.0)) continue;
    std::array<double, kBins> left_cost{};
    Box acc;
    std::int32_t acc_n = 0;
    for (int b = 0; b < kBins - 1; ++b) {
      acc.add(bins[axis][b].lo, bins[axis][b].hi);
      acc_n += n[axis][b];
      left_cost[b] = acc_n ? acc.area() * acc_n : 0.0;
    }
    acc = Box{};
    acc_n = 0;
    for (int b = kBins - 1; b > 0; --b) {
      acc.add(bins[axis][b].lo, bins[axis][b].hi);
      acc_n += n[axis][b];
      double cost = left_cost[b - 1] + acc.area() * acc_n;
      std::int32_t left_n = count - acc_n;
      if (left_n > 0 && acc_n > 0 && cost < best_cost) best_cost = cost, best_axis = axis, best_bin = b;
    }
  }
  std::int32_t mid;
  if (best_axis < 0 || depth >= kMaxSahDepth) {  // centroids at one point, or deep: halves
    mid = begin + count / 2;
  } else {
    double lo_axis = clo[best_axis], s = scale[best_axis];
    auto it = std::stable_partition(prims.begin() + begin, prims.begin() + end, [&](const Prim& p) {
      return std::min(kBins - 1, static_cast<int>((p.centroid[best_axis] - lo_axis) * s)) < best_bin;
    });
    mid = static_cast<std::int32_t>(it - prims.begin());
  }
  build(prims, begin, mid, depth + 1);
  std::int32_t right = build(prims, mid, end, depth + 1);
  nodes_[id].first = right;
  nodes_[id].count = 0;
  return id;
}

void TriangleBVH::load_triangles(const double* vertices) {
  for (std::int64_t s = 0; s < n_faces_; ++s) {
    const std::int64_t* f = &faces_[3 * order_[s]];
    double* t = &tri_[9 * s];
    for (int k = 0; k < 3; ++k)
      for (int c = 0; c < 3; ++c) t[3 * k + c] = vertices[3 * f[k] + c];
  }
}

void TriangleBVH::refit(const double* vertices) {
  load_triangles(vertices);
  for (std::int64_t i = static_cast<std::int64_t>(nodes_.size()) - 1; i >= 0; --i) {
    Node& nd = nodes_[i];
    for (int c = 0; c < 3; ++c) nd.lo[c] = kInf, nd.hi[c] = -kInf;
    if (nd.count > 0) {
      for (std::int32_t s = nd.first; s < nd.first + nd.count; ++s)
        for (int k = 0; k < 3; ++k)
          for (int c = 0; c < 3; ++c) {
            double v = tri_[9 * s + 3 * k + c];
            nd.lo[c] = std::min(nd.lo[c], v), nd.hi[c] = std::max(nd.hi[c], v);
          }
    } else {
      const Node& a = nodes_[i + 1];
      const Node& b = nodes_[nd.first];
      for (int c = 0; c < 3; ++c) nd.lo[c] = std::min(a.lo[c], b.lo[c]), nd.hi[c] = std::max(a.hi[c], b.hi[c]);
    }
  }
}

void TriangleBVH::closest(const double* queries, std::int64_t n, std::int64_t* face, double* point,
                          double* sq, double* bary) const {
  if (n == 0) return;
  // Morton order of the queries' bounding box, 10 bits per axis
  double qlo[3] = {kInf, kInf, kInf}, qhi[3] = {-kInf, -kInf, -kInf};
  for (std::int64_t i = 0; i < n; ++i)
    for (int c = 0; c < 3; ++c) qlo[c] = std::min(qlo[c], queries[3 * i + c]), qhi[c] = std::max(qhi[c], queries[3 * i + c]);
  std::vector<std::pair<std::uint32_t, std::int64_t>> keys(n);
  for (std::int64_t i = 0; i < n; ++i) {
    std::uint32_t code = 0;
    std::uint32_t cell[3];
    for (int c = 0; c < 3; ++c) {
      double span = std::max(qhi[c] - qlo[c], 1e-300);
      cell[c] = static_cast<std::uint32_t>(std::clamp((queries[3 * i + c] - qlo[c]) / span, 0.0, 1.0) * 1023.0);
    }
    for (int b = 0; b < 10; ++b)
      for (int c = 0; c < 3; ++c) code |= ((cell[c] >> b) & 1u) << (3 * b + c);
    keys[i] = {code, i};
  }
  std::sort(keys.begin(), keys.end());

  std::int32_t prev = -1;
  for (const auto& key : keys) {
    std::int64_t i = key.second;
    double bp[3];
    sq[i] = nearest(queries + 3 * i, prev, bp, &face[i], &prev);
    if (bary) {
      const double* t = &tri_[9 * prev];
      barycentric(bp, t, t + 3, t + 6, bary + 3 * i);
    }
    std::copy(bp, bp + 3, point + 3 * i);
  }
}

double TriangleBVH::nearest(const double* q, std::int32_t hint, double* point, std::int64_t* face,
                            std::int32_t* slot, const std::uint8_t* skip) const {
  std::pair<std::int32_t, double> stack[kStack];  // (node, squared distance to its box)
  double best = kInf, tmp[3], bp[3] = {0, 0, 0};
  std::int64_t best_face = std::numeric_limits<std::int64_t>::max();
  std::int32_t best_slot = -1;
  if (hint >= 0) {  // a neighbour's face: an upper bound that prunes most of the tree
    best = closest_on_triangle(q, &tri_[9 * hint], &tri_[9 * hint + 3], &tri_[9 * hint + 6], bp);
    best_face = order_[hint];
    best_slot = hint;
  }
  int top = 0;
  stack[top++] = {0, box_sq(q, nodes_[0].lo, nodes_[0].hi)};
  while (top) {
    auto [id, dd] = stack[--top];
    if (dd > best) continue;
    const Node& nd = nodes_[id];
    if (nd.count > 0) {
      for (std::int32_t s = nd.first; s < nd.first + nd.count; ++s) {
        if (skip && skip[s]) continue;
        const double* t = &tri_[9 * s];
        double d = closest_on_triangle(q, t, t + 3, t + 6, tmp);
        std::int64_t f = order_[s];
        if (d < best || (d == best && f < best_face)) {
          best = d, best_face = f, best_slot = s;
          std::copy(tmp, tmp + 3, bp);
        }
      }
      continue;
    }
    std::int32_t a = id + 1, b = nd.first;
    double da = box_sq(q, nodes_[a].lo, nodes_[a].hi), db = box_sq(q, nodes_[b].lo, nodes_[b].hi);
    if (da > db) std::swap(a, b), std::swap(da, db);
    if (db <= best) stack[top++] = {b, db};  // farther child last out
    if (da <= best) stack[top++] = {a, da};
  }
  std::copy(bp, bp + 3, point);
  *face = best_face;
  *slot = best_slot;
  return best;
}

}  // namespace pair_kernels
