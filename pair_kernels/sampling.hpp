// Area-uniform surface samples from given uniform variates (the caller's random stream).
#pragma once

#include <cstdint>

namespace pair_kernels {

// Face areas (half the cross product's length, as numpy computes it) and their float64 running
// sum: cum (f). Returns the total.
double cumulative_areas(const double* vertices, const std::int64_t* faces, std::int64_t n_faces, double* cum);

// n samples: face = first face whose running sum exceeds r[i] * total (inverse CDF), the point
// at barycentric (1 - u - v, u, v) after folding (u + v > 1 -> 1 - u, 1 - v) of uv[i]; the unit
// face normal (0 for a zero-area face, which is never chosen).
void draw_samples(const double* vertices, const std::int64_t* faces, std::int64_t n_faces, const double* cum,
                  const double* r, const double* uv, std::int64_t n, double* points, double* normals,
                  std::int64_t* face_idx, double* bary);

}  // namespace pair_kernels
