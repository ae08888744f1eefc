// Winding numbers of closed, consistently oriented triangle surfaces by signed ray crossings.
//
// For a closed oriented surface the winding number at a point q off the surface is the signed
// number of crossings of any ray from q (Jordan-Brouwer): +1 where the surface is left along its
// outward normal, -1 where it is entered. The rays here run along +axis or -axis, the axis chosen
// so that the triangles' projections overlap least; the projections onto the other two axes are
// binned into a uniform grid, so a query tests only the triangles over its cell. A cell lists its
// triangles by depth along the axis, once for each direction, and a query takes the direction
// that crosses less of the cell's depth range and stops at the first triangle of a depth bucket
// lying wholly behind it.
//
// Robustness: a triangle counts when q's projection lies strictly on one side of all three of
// its projected edges. The edge predicate (a - q) x (b - q) is computed from the same two
// products for both triangles that share an edge (so it has the opposite sign in each, exactly,
// in floating point) and is exactly 0 when q's projection is a corner's; a zero is resolved by
// simulation of simplicity (q moved by (d, d^2), d -> 0+), the same for every triangle. A ray
// through an edge or a vertex therefore counts exactly once; triangles parallel to the ray never
// count. The result is the winding number of every query farther from the surface than the
// rounding of the crossing's position along the ray, and off the rounding band (~1e-16 of the
// coordinates) of an edge's projection near a corner's. Both directions give that number: the
// signed crossings of the whole line through q sum to 0 exactly (the edge decisions are shared),
// so they differ only for a query within the rounding of a crossing's position.
#pragma once

#include <cstdint>
#include <vector>

namespace pair_kernels {

class CrossingGrid {
 public:
  // vertices: n_vertices*3; faces: f*3 indices (closed, consistently oriented surfaces: shared
  // edges must use the same vertex indices so both triangles see the same coordinates)
  CrossingGrid(const double* vertices, std::int64_t n_vertices, const std::int64_t* faces, std::int64_t n_faces);

  // the same for new vertices and faces (a mesh in another pose), reusing this grid's buffers: a
  // dense mesh's grid is ~250 B per face, which fresh allocations would page in on every build.
  // queries > 0: about how many queries will follow; the grid then has at most about that many
  // cells (one per four faces otherwise): on a dense mesh a finer grid costs more to build than
  // its queries save
  void build(const double* vertices, std::int64_t n_vertices, const std::int64_t* faces, std::int64_t n_faces,
             std::int64_t queries = 0);

  // winding number at each query (q*3) -> out (q)
  void winding(const double* queries, std::int64_t n, std::int32_t* out) const;

  int axis() const { return axis_; }
  std::int64_t cells() const { return static_cast<std::int64_t>(nu_) * nv_; }
  std::int64_t entries() const { return static_cast<std::int64_t>(items_.size()); }

 private:
  int axis_, u_, v_;  // ray axis, the two projection axes
  std::int32_t nu_ = 1, nv_ = 1;
  double lo_u_ = 0, lo_v_ = 0, inv_u_ = 0, inv_v_ = 0;
  std::vector<double> tri_;            // per triangle (cell order): projected box, edge functions, depths
  std::vector<std::int32_t> start_;    // CSR over cells
  std::vector<std::int32_t> items_;    // triangle ids, farthest first (a ray along +axis)
  std::vector<std::int32_t> items_back_;  // the same, nearest first (a ray along -axis)
  std::vector<double> mid_;            // per cell the middle of its triangles' depths
  struct Scratch {                     // the build's working arrays, kept for the next build
    std::vector<double> box, cell_lo, cell_hi, reach;
    std::vector<std::int32_t> range, count, first, slot, bucket, bucket_first, sorted, next;
  } scratch_;
};

}  // namespace pair_kernels
