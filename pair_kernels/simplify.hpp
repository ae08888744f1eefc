// Bounded-error simplification of a triangle mesh by half-edge collapses (the wrap's input on
// dense meshes).
//
// A half-edge collapse a -> b removes vertex a and moves its faces onto b, so the simplified
// mesh's vertices are a subset of the input's: in any pose, the simplified mesh is the posed
// input's own vertices, with no new skinning. A collapse is taken when its quadric error (the sum
// of squared distances of b to the planes of the input faces merged into a and b, Garland and
// Heckbert 1997) is at most max_error^2; so every kept vertex lies within max_error of the plane of
// every input face it absorbed. A vertex is removed only where its one-ring is skinned as it and
// every vertex it absorbed (weights within max_weight_change, L1 over joints): that surface moves
// with one blend in every pose, so the bound holds in every pose up to the blend's stretch.
// Collapses that would flip or degenerate a face (its normal turning by more than 60 degrees) or
// break the link condition are refused; vertices on a border or on a non-manifold or
// inconsistently oriented edge never move, so holes and part borders are kept exactly. Passes over
// the faces collapse what they can until a pass collapses nothing (in the faces' order:
// deterministic).
#pragma once

#include <cstdint>
#include <vector>

namespace pair_kernels {

struct Simplified {
  std::vector<std::int64_t> kept;   // the input vertices kept, increasing
  std::vector<std::int64_t> faces;  // (f' * 3) indices into kept
};

// vertices: n_vertices*3; faces: n_faces*3 indices; joints, weights: n_vertices*n_influences
// (each vertex's joints and their weights; a joint may repeat, weights of 0 are ignored)
Simplified simplify_bounded(const double* vertices, std::int64_t n_vertices, const std::int64_t* faces,
                            std::int64_t n_faces, const std::int32_t* joints, const double* weights,
                            std::int64_t n_influences, double max_error, double max_weight_change);

}  // namespace pair_kernels
