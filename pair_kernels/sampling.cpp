#include "sampling.hpp"

#include <algorithm>
#include <cmath>
#include <vector>

namespace pair_kernels {
namespace {

inline void cross(const double* a, const double* b, const double* c, double* out) {
  double e0[3] = {b[0] - a[0], b[1] - a[1], b[2] - a[2]};
  double e1[3] = {c[0] - a[0], c[1] - a[1], c[2] - a[2]};
  out[0] = e0[1] * e1[2] - e0[2] * e1[1];
  out[1] = e0[2] * e1[0] - e0[0] * e1[2];
  out[2] = e0[0] * e1[1] - e0[1] * e1[0];
}

inline double length(const double* x) { return std::sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2]); }

}  // namespace

double cumulative_areas(const double* vertices, const std::int64_t* faces, std::int64_t n_faces, double* cum) {
  double total = 0.0, x[3];
  for (std::int64_t f = 0; f < n_faces; ++f) {
    const std::int64_t* t = faces + 3 * f;
    cross(vertices + 3 * t[0], vertices + 3 * t[1], vertices + 3 * t[2], x);
    total += 0.5 * length(x);
    cum[f] = total;
  }
  return total;
}

void draw_samples(const double* vertices, const std::int64_t* faces, std::int64_t n_faces, const double* cum,
                  const double* r, const double* uv, std::int64_t n, double* points, double* normals,
                  std::int64_t* face_idx, double* bary) {
  double total = n_faces ? cum[n_faces - 1] : 0.0;
  // guide table (Chen & Asau): guide[k] = first face whose running sum exceeds k * total / K, a
  // lower bound of the answer for any target in bucket k, so the search starts there
  const std::int64_t buckets = std::max<std::int64_t>(1, std::min<std::int64_t>(n_faces, n));
  std::vector<std::int64_t> guide(buckets + 1);
  for (std::int64_t k = 0, f = 0; k <= buckets; ++k) {
    double edge = total * (static_cast<double>(k) / buckets);
    while (f < n_faces && !(cum[f] > edge)) ++f;
    guide[k] = f;
  }
  for (std::int64_t i = 0; i < n; ++i) {
    double target = r[i] * total;
    // first cum > target lies in [guide[k], guide[k + 1]] for target's bucket k; one bucket of
    // slack on each side covers the rounding of r * K and of the edges
    std::int64_t k = std::min<std::int64_t>(buckets - 1, static_cast<std::int64_t>(r[i] * buckets));
    std::int64_t lo = guide[std::max<std::int64_t>(k - 1, 0)], hi = guide[std::min(k + 2, buckets)];
    std::int64_t f = std::upper_bound(cum + lo, cum + std::min(n_faces, hi + 1), target) - cum;
    f = std::min(f, n_faces - 1);
    double u = uv[2 * i], v = uv[2 * i + 1];
    if (u + v > 1.0) u = 1.0 - u, v = 1.0 - v;
    double b0 = 1.0 - u - v;
    const std::int64_t* t = faces + 3 * f;
    const double *a = vertices + 3 * t[0], *b = vertices + 3 * t[1], *c = vertices + 3 * t[2];
    double x[3];
    cross(a, b, c, x);
    double twice = length(x);
    for (int k = 0; k < 3; ++k) {
      points[3 * i + k] = b0 * a[k] + u * b[k] + v * c[k];
      normals[3 * i + k] = twice > 0 ? x[k] / twice : 0.0;
    }
    face_idx[i] = f;
    bary[3 * i] = b0, bary[3 * i + 1] = u, bary[3 * i + 2] = v;
  }
}

}  // namespace pair_kernels
