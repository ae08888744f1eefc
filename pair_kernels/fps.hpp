// Exact greedy farthest-point sampling over a point cloud, with a kd-tree whose nodes keep the
// largest current distance of their points: a new pick only visits the nodes it can bring
// closer (Eldar et al. 1997, as in QuickFPS), every distance is computed exactly as the plain
// loop computes it, and ties go to the lowest point index, so the result equals the loop's.
#pragma once

#include <cstdint>
#include <vector>

namespace pair_kernels {

// Greedy FPS from points[start] with squared float32 distances (x, y, z differences squared and
// summed in that order in float32, as numpy's float32 loop): out[0] = start, out[i] the point of
// largest distance to out[0..i) (lowest index on ties). points: n*3 floats.
void fps_float32(const float* points, std::int64_t n, std::int64_t m, std::int64_t start, std::int64_t* out);

// FPS continued from seeds outside the cloud, float64 Euclidean distances sqrt(dx^2+dy^2+dz^2):
// idx[i] is the point farthest from the seeds and idx[0..i) (lowest index on ties), dist[i] that
// distance (0 once every point is chosen or at distance 0). points: n*3, seeds: s*3 doubles.
void fps_continue_float64(const double* points, std::int64_t n, const double* seeds, std::int64_t s,
                          std::int64_t m, std::int64_t* idx, double* dist);

}  // namespace pair_kernels
