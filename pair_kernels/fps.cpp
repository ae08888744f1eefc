#include "fps.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

namespace pair_kernels {
namespace {

constexpr int kLeafSize = 16;
constexpr double kInf = std::numeric_limits<double>::infinity();

// Distance semantics: T the coordinate type; dist() exactly as the plain loop computes it.
struct Float32Squared {
  using T = float;
  using D = float;  // stored distance
  static float dist(float dx, float dy, float dz) {
    float u = dx * dx;
    u += dy * dy;
    u += dz * dz;
    return u;
  }
  // below dist() of any point whose exact squared distance is >= box2 (the rounding of three
  // differences, products and sums is a relative error < 8 * 2^-24)
  static double lower(double box2) { return box2 * (1.0 - 1e-6); }
};

struct Float64Euclidean {
  using T = double;
  using D = double;
  static double squared(double dx, double dy, double dz) { return dx * dx + dy * dy + dz * dz; }
  static double dist(double dx, double dy, double dz) { return std::sqrt(squared(dx, dy, dz)); }
  static double lower(double box2) { return std::sqrt(box2) * (1.0 - 1e-12); }
};

// the 10 low bits of x spread to every third bit (bit b -> bit 3b)
inline std::uint32_t spread3(std::uint32_t x) {
  x &= 0x3ffu;
  x = (x | (x << 16)) & 0x30000ffu;
  x = (x | (x << 8)) & 0x300f00fu;
  x = (x | (x << 4)) & 0x30c30c3u;
  x = (x | (x << 2)) & 0x9249249u;
  return x;
}

template <class T>
inline double box_sq(const T* q, const T* lo, const T* hi) {
  double s = 0.0;
  for (int c = 0; c < 3; ++c) {
    double v = q[c];
    double e = v < lo[c] ? double(lo[c]) - v : (v > hi[c] ? v - double(hi[c]) : 0.0);
    s += e * e;
  }
  return s;
}

template <class T>
inline double box_gap_sq(const T* alo, const T* ahi, const T* blo, const T* bhi) {
  double s = 0.0;
  for (int c = 0; c < 3; ++c) {
    double e = std::max({0.0, double(alo[c]) - bhi[c], double(blo[c]) - ahi[c]});
    s += e * e;
  }
  return s;
}

// A kd-tree over points: Morton order of the points' bounding box (10 bits per axis, ties by
// input index), each node split where its range's highest differing code bit changes (the
// middle of an octree cell along x, y, z in turn; halves of a range of equal codes), leaves of
// at most kLeafSize points, tight boxes. Points are stored in tree order, one array per
// coordinate; the tree depends only on the coordinates.
template <class T>
struct KdTree {
  struct Node {
    T lo[3], hi[3];
    std::int64_t begin, end;
    std::int32_t left, right;  // -1 for leaves
  };
  std::vector<T> xyz[3];
  std::vector<std::int64_t> index;  // tree slot -> input index
  std::vector<Node> nodes;

  KdTree(const T* points, std::int64_t n) : index(n) {
    for (int c = 0; c < 3; ++c) xyz[c].resize(n);
    if (n == 0) return;
    double lo[3] = {kInf, kInf, kInf}, hi[3] = {-kInf, -kInf, -kInf};
    for (std::int64_t i = 0; i < n; ++i)
      for (int c = 0; c < 3; ++c) lo[c] = std::min(lo[c], double(points[3 * i + c])), hi[c] = std::max(hi[c], double(points[3 * i + c]));
    std::vector<std::uint32_t> code(n), code_tmp(n);
    std::vector<std::int64_t> tmp(n);
    for (std::int64_t i = 0; i < n; ++i) {
      std::uint32_t key = 0;
      for (int c = 0; c < 3; ++c) {
        double span = hi[c] - lo[c];
        std::uint32_t cell = span > 0 ? static_cast<std::uint32_t>(std::min(1023.0, (points[3 * i + c] - lo[c]) / span * 1024.0)) : 0;
        key |= spread3(cell) << (2 - c);  // x the most significant
      }
      code[i] = key, index[i] = i;
    }
    for (int shift = 0; shift < 30; shift += 10) {  // stable radix sort, 10 bits a pass
      std::vector<std::int64_t> count(1025, 0);
      for (std::int64_t i = 0; i < n; ++i) ++count[((code[i] >> shift) & 1023u) + 1];
      for (int b = 0; b < 1024; ++b) count[b + 1] += count[b];
      for (std::int64_t i = 0; i < n; ++i) {
        std::int64_t at = count[(code[i] >> shift) & 1023u]++;
        code_tmp[at] = code[i], tmp[at] = index[i];
      }
      code.swap(code_tmp), index.swap(tmp);
    }
    for (std::int64_t i = 0; i < n; ++i)
      for (int c = 0; c < 3; ++c) xyz[c][i] = points[3 * index[i] + c];
    nodes.reserve(4 * (n / kLeafSize + 1));
    build(code, 0, n, 29);
  }

  std::int32_t build(const std::vector<std::uint32_t>& code, std::int64_t begin, std::int64_t end, int bit) {
    std::int64_t split = -1;
    while (end - begin > kLeafSize && split < 0) {
      if (bit < 0) {
        split = begin + (end - begin) / 2;
        break;
      }
      std::uint32_t mask = 1u << bit;
      auto it = std::partition_point(code.begin() + begin, code.begin() + end, [mask](std::uint32_t k) { return !(k & mask); });
      std::int64_t s = it - code.begin();
      if (s > begin && s < end) split = s;
      --bit;
    }
    std::int32_t id = static_cast<std::int32_t>(nodes.size());
    nodes.push_back(Node{{}, {}, begin, end, -1, -1});
    if (split < 0) {
      for (int c = 0; c < 3; ++c) {
        T l = xyz[c][begin], h = l;
        for (std::int64_t i = begin + 1; i < end; ++i) l = std::min(l, xyz[c][i]), h = std::max(h, xyz[c][i]);
        nodes[id].lo[c] = l, nodes[id].hi[c] = h;
      }
      return id;
    }
    std::int32_t left = build(code, begin, split, bit);
    std::int32_t right = build(code, split, end, bit);
    Node& nd = nodes[id];
    nd.left = left, nd.right = right;
    for (int c = 0; c < 3; ++c)
      nd.lo[c] = std::min(nodes[left].lo[c], nodes[right].lo[c]), nd.hi[c] = std::max(nodes[left].hi[c], nodes[right].hi[c]);
    return id;
  }
};

// The cloud's tree plus the current distance of every point and, per node, the largest one
// (lowest input index among equals).
template <class D>
class FpsTree {
 public:
  using T = typename D::T;
  using V = typename D::D;

  FpsTree(const T* points, std::int64_t n)
      : tree_(points, n), d_(n, std::numeric_limits<V>::infinity()), best_(tree_.nodes.size(), kInf),
        arg_(tree_.nodes.size()) {
    for (std::size_t id = tree_.nodes.size(); id-- > 0;) {
      const auto& nd = tree_.nodes[id];
      if (nd.left < 0) arg_[id] = *std::min_element(tree_.index.begin() + nd.begin, tree_.index.begin() + nd.end);
      else arg_[id] = std::min(arg_[nd.left], arg_[nd.right]);
    }
  }

  const KdTree<T>& tree() const { return tree_; }
  double best() const { return best_[0]; }
  std::int64_t arg() const { return arg_[0]; }

  // d = min(d, dist(point, q)) for every point
  void update(const T* q) { update(0, q); }

  // tree slot of input point j
  std::int64_t slot(std::int64_t j) {
    if (slot_.empty()) {
      slot_.resize(d_.size());
      for (std::size_t i = 0; i < d_.size(); ++i) slot_[tree_.index[i]] = static_cast<std::int64_t>(i);
    }
    return slot_[j];
  }

  // d of input point j = value, maxima refreshed on its path
  void set(std::int64_t j, V value) {
    d_[slot(j)] = value;
    set_path(0, slot(j));
  }

  // the distances in tree order, to initialise or lower; then refresh_all() / refresh_slot()
  std::vector<V>& distances() { return d_; }
  void refresh_slot(std::int64_t slot) { set_path(0, slot); }
  void refresh_all() {
    for (std::size_t id = tree_.nodes.size(); id-- > 0;) {
      if (tree_.nodes[id].left < 0) refresh_leaf(static_cast<std::int32_t>(id));
      else combine(static_cast<std::int32_t>(id));
    }
  }

 private:
  void refresh_leaf(std::int32_t id) {
    const auto& nd = tree_.nodes[id];
    double best = -kInf;
    std::int64_t arg = 0;
    for (std::int64_t i = nd.begin; i < nd.end; ++i) {
      double v = d_[i];
      std::int64_t o = tree_.index[i];
      if (v > best || (v == best && o < arg)) best = v, arg = o;
    }
    best_[id] = best, arg_[id] = arg;
  }

  void combine(std::int32_t id) {
    const auto& nd = tree_.nodes[id];
    std::int32_t a = nd.left, b = nd.right;
    bool take_a = best_[a] > best_[b] || (best_[a] == best_[b] && arg_[a] < arg_[b]);
    best_[id] = take_a ? best_[a] : best_[b];
    arg_[id] = take_a ? arg_[a] : arg_[b];
  }

  void set_path(std::int32_t id, std::int64_t slot) {
    const auto& nd = tree_.nodes[id];
    if (nd.left < 0) return refresh_leaf(id);
    set_path(slot < tree_.nodes[nd.left].end ? nd.left : nd.right, slot);
    combine(id);
  }

  void update(std::int32_t id, const T* q) {
    const auto& nd = tree_.nodes[id];
    if (D::lower(box_sq(q, nd.lo, nd.hi)) >= best_[id]) return;  // no point here can get closer
    if (nd.left < 0) {
      const T *x = tree_.xyz[0].data(), *y = tree_.xyz[1].data(), *z = tree_.xyz[2].data();
      V* d = d_.data();
      T qx = q[0], qy = q[1], qz = q[2];
      bool changed = false;
      for (std::int64_t i = nd.begin; i < nd.end; ++i) {  // branch-free: vectorizes
        V v = D::dist(x[i] - qx, y[i] - qy, z[i] - qz);
        changed |= v < d[i];
        d[i] = v < d[i] ? v : d[i];
      }
      if (changed) refresh_leaf(id);
      return;
    }
    update(nd.left, q);
    update(nd.right, q);
    combine(id);
  }

  KdTree<T> tree_;
  std::vector<V> d_;  // current distance, tree order
  std::vector<double> best_;
  std::vector<std::int64_t> arg_;
  std::vector<std::int64_t> slot_;
};

}  // namespace

void fps_float32(const float* points, std::int64_t n, std::int64_t m, std::int64_t start, std::int64_t* out) {
  FpsTree<Float32Squared> tree(points, n);
  std::int64_t j = start;
  for (std::int64_t i = 0; i < m; ++i) {
    if (i) j = tree.arg();
    out[i] = j;
    tree.update(points + 3 * j);
  }
}

void fps_continue_float64(const double* points, std::int64_t n, const double* seeds, std::int64_t s,
                          std::int64_t m, std::int64_t* idx, double* dist) {
  FpsTree<Float64Euclidean> cloud(points, n);
  // Distances to the nearest seed, lazily. Each point starts at its distance to the nearest seed
  // of the seed-tree leaf reached by descending towards its leaf's centre: an upper bound of its true value,
  // which the picks only lower. When the largest value belongs to a leaf still bounded, that
  // leaf is made exact (the seeds within its largest bound of its box are the candidates; each
  // point takes the nearest) and the choice is made again; a chosen point always holds its exact
  // distance. Leaves far from every seed-free region are never made exact.
  KdTree<double> st(seeds, s);
  const auto& ct = cloud.tree();
  std::vector<double>& d = cloud.distances();
  std::vector<std::int32_t> leaf_of(n);  // slot -> leaf node
  std::vector<char> exact(ct.nodes.size(), 0);
  for (std::size_t id = 0; id < ct.nodes.size(); ++id) {
    const auto& leaf = ct.nodes[id];
    if (leaf.left >= 0) continue;
    for (std::int64_t i = leaf.begin; i < leaf.end; ++i) leaf_of[i] = static_cast<std::int32_t>(id);
    double centre[3];
    for (int c = 0; c < 3; ++c) centre[c] = 0.5 * (leaf.lo[c] + leaf.hi[c]);
    std::int32_t node = 0;
    while (st.nodes[node].left >= 0) {
      const auto &a = st.nodes[st.nodes[node].left], &b = st.nodes[st.nodes[node].right];
      node = box_sq(centre, a.lo, a.hi) <= box_sq(centre, b.lo, b.hi) ? st.nodes[node].left : st.nodes[node].right;
    }
    const std::int64_t g0 = st.nodes[node].begin, g1 = st.nodes[node].end;
    for (std::int64_t i = leaf.begin; i < leaf.end; ++i) {
      double px = ct.xyz[0][i], py = ct.xyz[1][i], pz = ct.xyz[2][i], b = kInf;
      for (std::int64_t k = g0; k < g1; ++k) {
        double v = Float64Euclidean::squared(px - st.xyz[0][k], py - st.xyz[1][k], pz - st.xyz[2][k]);
        b = v < b ? v : b;
      }
      d[i] = std::sqrt(b);
    }
  }
  std::vector<double> cx, cy, cz;
  std::int32_t stack[128];
  auto make_exact = [&](std::int32_t id) {
    const auto& leaf = ct.nodes[id];
    double bound = 0.0;  // squared: every point's current value bounds its nearest seed
    for (std::int64_t i = leaf.begin; i < leaf.end; ++i) bound = std::max(bound, d[i] * d[i]);
    bound *= 1.0 + 1e-12;  // the square of a rounded root
    cx.clear(), cy.clear(), cz.clear();
    int top = 0;
    stack[top++] = 0;
    while (top) {
      const auto& nd = st.nodes[stack[--top]];
      if (box_gap_sq(nd.lo, nd.hi, leaf.lo, leaf.hi) > bound) continue;
      if (nd.left < 0) {
        for (std::int64_t k = nd.begin; k < nd.end; ++k) {
          const double p[3] = {st.xyz[0][k], st.xyz[1][k], st.xyz[2][k]};
          if (box_sq(p, leaf.lo, leaf.hi) <= bound) cx.push_back(p[0]), cy.push_back(p[1]), cz.push_back(p[2]);
        }
        continue;
      }
      stack[top++] = nd.right;
      stack[top++] = nd.left;
    }
    const std::size_t nc = cx.size();
    for (std::int64_t i = leaf.begin; i < leaf.end; ++i) {
      double px = ct.xyz[0][i], py = ct.xyz[1][i], pz = ct.xyz[2][i];
      double b0 = kInf, b1 = kInf;  // two running minima (independent chains)
      std::size_t k = 0;
      for (; k + 1 < nc; k += 2) {
        double v0 = Float64Euclidean::squared(px - cx[k], py - cy[k], pz - cz[k]);
        double v1 = Float64Euclidean::squared(px - cx[k + 1], py - cy[k + 1], pz - cz[k + 1]);
        b0 = v0 < b0 ? v0 : b0;
        b1 = v1 < b1 ? v1 : b1;
      }
      if (k < nc) {
        double v0 = Float64Euclidean::squared(px - cx[k], py - cy[k], pz - cz[k]);
        b0 = v0 < b0 ? v0 : b0;
      }
      d[i] = std::min(d[i], std::sqrt(std::min(b0, b1)));
    }
    exact[id] = 1;
    cloud.refresh_slot(leaf.begin);
  };
  cloud.refresh_all();
  for (std::int64_t i = 0; i < m;) {
    std::int64_t j = cloud.arg();
    std::int32_t leaf = leaf_of[cloud.slot(j)];
    if (!exact[leaf]) {
      make_exact(leaf);
      continue;
    }
    double r = cloud.best();
    idx[i] = j;
    dist[i] = std::max(r, 0.0);
    cloud.set(j, -1.0);  // chosen: never again (distances are >= 0)
    if (r > 0.0) cloud.update(points + 3 * j);
    ++i;
  }
}

}  // namespace pair_kernels
