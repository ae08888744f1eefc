// Small batched kernels of the anchor transfer and the skin correspondence.
#pragma once

#include <cstdint>

namespace pair_kernels {

// Rotation taking each source triangle to its target triangle: the least-squares rotation
// (Horn's unit quaternion, the Kabsch rotation without reflection) between the frames (three
// centred corners, unit normal times the square root of twice the area). src, tgt: m*9 (corner
// rows); out: m*9 row-major rotations.
void triangle_rotations(const double* src, const double* tgt, std::int64_t m, double* out);

// Joint of largest blended skin weight at each query (weights of the face's corners times the
// barycentric coordinates, summed per joint in corner-then-influence order); weights within tol
// of the row's maximum tie and the lowest joint wins. joints, weights: v*k; faces: f*3.
void dominant_joint(const std::int64_t* joints, const double* weights, std::int64_t k, const std::int64_t* faces,
                    const std::int64_t* face_idx, const double* bary, std::int64_t n, double tol, std::int32_t* out);

// out[i] = mats[idx[i]] (4x4 affine, row-major) applied to points[i]; idx null: mats[0] for all.
// Each coordinate is m[r][0] x + m[r][1] y + m[r][2] z + m[r][3], summed in that order. T is
// the output type (float32 outputs are rounded from the float64 result); P and I the points' and
// indices' types (float32 points are widened exactly, so the result is the float64 one's).
template <class T, class P = double, class I = std::int64_t>
void transform(const double* mats, const I* idx, const P* points, std::int64_t n, T* out);

// the bounding box (lo[3], hi[3]) of transform(m, points) without storing it
void transformed_bounds(const double* m, const double* points, std::int64_t n, double* lo, double* hi);

}  // namespace pair_kernels
