#include "transfer.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <utility>

namespace pair_kernels {
namespace {

// frame points of a triangle (rows: corners minus their mean, then the scaled normal)
void frame(const double* t, double f[4][3]) {
  for (int c = 0; c < 3; ++c) {
    double mean = (t[c] + t[3 + c] + t[6 + c]) / 3.0;
    for (int k = 0; k < 3; ++k) f[k][c] = t[3 * k + c] - mean;
  }
  double e0[3] = {t[3] - t[0], t[4] - t[1], t[5] - t[2]};
  double e1[3] = {t[6] - t[0], t[7] - t[1], t[8] - t[2]};
  double n[3] = {e0[1] * e1[2] - e0[2] * e1[1], e0[2] * e1[0] - e0[0] * e1[2], e0[0] * e1[1] - e0[1] * e1[0]};
  double len = std::sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]);
  double s = len > 0 ? std::sqrt(len) / len : 0.0;
  for (int c = 0; c < 3; ++c) f[3][c] = n[c] * s;
}

// eigenvector of the largest eigenvalue of a symmetric 4x4 matrix (cyclic Jacobi)
void top_eigenvector(double a[4][4], double out[4]) {
  double v[4][4] = {{1, 0, 0, 0}, {0, 1, 0, 0}, {0, 0, 1, 0}, {0, 0, 0, 1}};
  for (int sweep = 0; sweep < 32; ++sweep) {
    double off = 0.0, diag = 0.0;
    for (int p = 0; p < 4; ++p) {
      diag += a[p][p] * a[p][p];
      for (int q = p + 1; q < 4; ++q) off += a[p][q] * a[p][q];
    }
    if (off <= 1e-36 * diag || off == 0.0) break;
    for (int p = 0; p < 3; ++p)
      for (int q = p + 1; q < 4; ++q) {
        if (a[p][q] == 0.0) continue;
        double theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
        double t = (theta >= 0 ? 1.0 : -1.0) / (std::fabs(theta) + std::sqrt(theta * theta + 1.0));
        double c = 1.0 / std::sqrt(t * t + 1.0), s = t * c;
        for (int k = 0; k < 4; ++k) {  // A <- A J (columns p, q)
          double akp = a[k][p], akq = a[k][q];
          a[k][p] = c * akp - s * akq, a[k][q] = s * akp + c * akq;
        }
        for (int k = 0; k < 4; ++k) {  // A <- J^T A (rows p, q)
          double apk = a[p][k], aqk = a[q][k];
          a[p][k] = c * apk - s * aqk, a[q][k] = s * apk + c * aqk;
        }
        for (int k = 0; k < 4; ++k) {
          double vkp = v[k][p], vkq = v[k][q];
          v[k][p] = c * vkp - s * vkq, v[k][q] = s * vkp + c * vkq;
        }
      }
  }
  int best = 0;
  for (int p = 1; p < 4; ++p)
    if (a[p][p] > a[best][best]) best = p;
  for (int k = 0; k < 4; ++k) out[k] = v[k][best];
}

inline double det3(const double m[3][3]) {
  return m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0]) +
         m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
}

// The rotation factor of the polar decomposition of x (det x > 0), by Higham's scaled Newton
// iteration x <- (g x + x^-T / g) / 2; false when it does not settle (then Horn's eigenvector).
bool polar_rotation(double x[3][3]) {
  for (int it = 0; it < 40; ++it) {
    double d = det3(x);
    if (!(d > 0.0)) return false;
    double cof[3][3];  // cofactors: x^-T = cof / det
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) {
        int r1 = (r + 1) % 3, r2 = (r + 2) % 3, c1 = (c + 1) % 3, c2 = (c + 2) % 3;
        cof[r][c] = x[r1][c1] * x[r2][c2] - x[r1][c2] * x[r2][c1];
      }
    double nx = 0.0, ni = 0.0;
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) nx += x[r][c] * x[r][c], ni += cof[r][c] * cof[r][c];
    ni /= d * d;
    double g = it < 6 ? std::sqrt(std::sqrt(ni / nx)) : 1.0;  // scaling while far, then plain Newton
    double change = 0.0;
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) {
        double v = 0.5 * (g * x[r][c] + cof[r][c] / (g * d));
        change += (v - x[r][c]) * (v - x[r][c]);
        x[r][c] = v;
      }
    if (it >= 6 && change <= 1e-30) return true;
  }
  return false;
}

}  // namespace

void triangle_rotations(const double* src, const double* tgt, std::int64_t m, double* out) {
  for (std::int64_t i = 0; i < m; ++i) {
    double a[4][3], b[4][3];
    frame(src + 9 * i, a);
    frame(tgt + 9 * i, b);
    double s[3][3] = {};  // s[i][j] = sum_k a_k[i] b_k[j]
    for (int k = 0; k < 4; ++k)
      for (int r = 0; r < 3; ++r)
        for (int c = 0; c < 3; ++c) s[r][c] += a[k][r] * b[k][c];
    // R = V U^T for s = U S V^T: the rotation factor of s^T when det s > 0 (no reflection to
    // correct); the iteration is cheap, Horn's 4x4 eigenvector handles the rest
    double x[3][3], scale = 0.0;
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) x[r][c] = s[c][r], scale = std::max(scale, std::fabs(s[c][r]));
    double* r = out + 9 * i;
    if (scale > 0.0 && det3(x) > 1e-9 * scale * scale * scale && polar_rotation(x)) {
      for (int row = 0; row < 3; ++row)
        for (int c = 0; c < 3; ++c) r[3 * row + c] = x[row][c];
      continue;
    }
    double n[4][4] = {
        {s[0][0] + s[1][1] + s[2][2], s[1][2] - s[2][1], s[2][0] - s[0][2], s[0][1] - s[1][0]},
        {s[1][2] - s[2][1], s[0][0] - s[1][1] - s[2][2], s[0][1] + s[1][0], s[2][0] + s[0][2]},
        {s[2][0] - s[0][2], s[0][1] + s[1][0], -s[0][0] + s[1][1] - s[2][2], s[1][2] + s[2][1]},
        {s[0][1] - s[1][0], s[2][0] + s[0][2], s[1][2] + s[2][1], -s[0][0] - s[1][1] + s[2][2]}};
    double q[4];
    top_eigenvector(n, q);
    double norm = std::sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
    double w = q[0] / norm, qx = q[1] / norm, y = q[2] / norm, z = q[3] / norm;
    r[0] = 1 - 2 * (y * y + z * z), r[1] = 2 * (qx * y - w * z), r[2] = 2 * (qx * z + w * y);
    r[3] = 2 * (qx * y + w * z), r[4] = 1 - 2 * (qx * qx + z * z), r[5] = 2 * (y * z - w * qx);
    r[6] = 2 * (qx * z - w * y), r[7] = 2 * (y * z + w * qx), r[8] = 1 - 2 * (qx * qx + y * y);
  }
}

void dominant_joint(const std::int64_t* joints, const double* weights, std::int64_t k, const std::int64_t* faces,
                    const std::int64_t* face_idx, const double* bary, std::int64_t n, double tol, std::int32_t* out) {
  constexpr int kMax = 3 * 64;
  std::int64_t js[kMax];
  double sums[kMax];
  for (std::int64_t i = 0; i < n; ++i) {
    int used = 0;
    const std::int64_t* f = faces + 3 * face_idx[i];
    for (int c = 0; c < 3; ++c) {
      double b = bary[3 * i + c];
      for (std::int64_t slot = 0; slot < k; ++slot) {
        std::int64_t j = joints[f[c] * k + slot];
        double w = weights[f[c] * k + slot] * b;
        int at = 0;
        while (at < used && js[at] != j) ++at;
        if (at == used) js[used] = j, sums[used++] = w;
        else sums[at] += w;
      }
    }
    double top = sums[0];
    for (int a = 1; a < used; ++a) top = std::max(top, sums[a]);
    std::int64_t pick = -1;
    for (int a = 0; a < used; ++a)
      if (sums[a] >= top - tol && (pick < 0 || js[a] < pick)) pick = js[a];
    out[i] = static_cast<std::int32_t>(pick);
  }
}

template <class T, class P, class I>
void transform(const double* mats, const I* idx, const P* points, std::int64_t n, T* out) {
  for (std::int64_t i = 0; i < n; ++i) {
    const double* m = mats + (idx ? 16 * static_cast<std::int64_t>(idx[i]) : 0);
    const double p[3] = {static_cast<double>(points[3 * i]), static_cast<double>(points[3 * i + 1]),
                         static_cast<double>(points[3 * i + 2])};
    for (int r = 0; r < 3; ++r)
      out[3 * i + r] = static_cast<T>(m[4 * r] * p[0] + m[4 * r + 1] * p[1] + m[4 * r + 2] * p[2] + m[4 * r + 3]);
  }
}
template void transform<double>(const double*, const std::int64_t*, const double*, std::int64_t, double*);
template void transform<float>(const double*, const std::int64_t*, const double*, std::int64_t, float*);
template void transform<float, float, std::int32_t>(const double*, const std::int32_t*, const float*, std::int64_t,
                                                    float*);

void transformed_bounds(const double* m, const double* points, std::int64_t n, double* lo, double* hi) {
  for (int r = 0; r < 3; ++r) lo[r] = std::numeric_limits<double>::infinity(), hi[r] = -lo[r];
  for (std::int64_t i = 0; i < n; ++i) {
    const double* p = points + 3 * i;
    for (int r = 0; r < 3; ++r) {
      double v = m[4 * r] * p[0] + m[4 * r + 1] * p[1] + m[4 * r + 2] * p[2] + m[4 * r + 3];
      lo[r] = std::min(lo[r], v), hi[r] = std::max(hi[r], v);
    }
  }
}

}  // namespace pair_kernels
