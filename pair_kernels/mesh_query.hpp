// Exact closest points on a triangle mesh: a bounding-volume hierarchy over the triangles, built
// once for a mesh's connectivity (binned surface-area heuristic on the first vertex positions)
// and refitted to each new set of vertex positions (a posed character) in linear time. Its
// structure (triangle order and nodes, not the bounds: a refit recomputes them) can be exported
// and imported, so that a hierarchy built once serves other processes.
#pragma once

#include <cstdint>
#include <vector>

namespace pair_kernels {

class TriangleBVH {
 public:
  // faces: f*3 vertex indices into a vertex array of n_vertices rows; vertices: n_vertices*3.
  TriangleBVH(const double* vertices, std::int64_t n_vertices, const std::int64_t* faces, std::int64_t n_faces);

  // The hierarchy whose structure (structure() of a TriangleBVH of these faces, built on any
  // positions) is given, fitted to vertices: the same object as that one refitted to them.
  // order: n_faces slot -> face; nodes: n_nodes*2 (first, count) as in Node below.
  // std::invalid_argument when they are not such a structure (order not a permutation of the
  // faces; nodes not depth-first with leaves of 1..4 triangles in slot order, or deeper than a
  // built hierarchy can be).
  TriangleBVH(const double* vertices, std::int64_t n_vertices, const std::int64_t* faces, std::int64_t n_faces,
              const std::int32_t* order, const std::int32_t* nodes, std::int64_t n_nodes);

  // new vertex positions (same count), bounds recomputed bottom-up; the hierarchy is kept
  void refit(const double* vertices);

  // For each query q: the face f minimising (squared distance to f, f) (so the lowest face
  // index among exact ties), its closest point and squared distance. Queries are processed in
  // Morton order of their bounding box (coherent traversals); results do not depend on it.
  // bary (optional, n*3): the barycentric coordinates of each closest point in its face (as
  // barycentric() below).
  void closest(const double* queries, std::int64_t n, std::int64_t* face, double* point, double* sq,
               double* bary = nullptr) const;

  std::int64_t n_vertices() const { return n_vertices_; }
  std::int64_t n_faces() const { return n_faces_; }
  std::int64_t n_nodes() const { return static_cast<std::int64_t>(nodes_.size()); }

  // The structure: order (n_faces) slot -> face; nodes (n_nodes*2) (first, count) per node.
  void structure(std::int32_t* order, std::int32_t* nodes) const;

  // The closest point of one query (as closest() for one query). hint: a slot whose triangle
  // bounds the search first (a neighbouring query's), or -1. skip (optional, n_faces by slot):
  // slots whose triangles are not searched. Returns the squared distance and writes the point,
  // its face and its slot.
  double nearest(const double* q, std::int32_t hint, double* point, std::int64_t* face, std::int32_t* slot,
                 const std::uint8_t* skip = nullptr) const;

  // Read-only layout for other traversals (the alpha wrap's oracle): nodes depth-first from the
  // root 0, an inner node's children at id + 1 and `first`; a leaf's triangles are the slots
  // [first, first + count), corners at triangles()[9 * slot ...], faces order()[slot].
  struct Node {
    double lo[3], hi[3];
    std::int32_t first;  // leaf: first slot; inner: right child (left is this + 1)
    std::int32_t count;  // leaf: triangle count; inner: 0
  };
  const std::vector<Node>& nodes() const { return nodes_; }
  const std::vector<std::int32_t>& order() const { return order_; }
  const double* triangles() const { return tri_.data(); }

 private:
  struct Prim {  // a triangle's bounds while building, kept in slot order
    double centroid[3], lo[3], hi[3];
    std::int32_t face;
  };
  std::int32_t build(std::vector<Prim>& prims, std::int32_t begin, std::int32_t end, int depth);
  void load_triangles(const double* vertices);
  void check_structure() const;

  std::int64_t n_vertices_, n_faces_;
  std::vector<std::int64_t> faces_;   // f*3
  std::vector<std::int32_t> order_;   // slot -> face
  std::vector<double> tri_;           // slot*9: corners in slot order
  std::vector<Node> nodes_;           // depth-first: parents before children
};

// Closest point of p on triangle (a, b, c), Ericson's Voronoi-region walk; a degenerate triangle
// (no interior region) gives the closest point on its three edges. Writes the point, returns the
// squared distance.
double closest_on_triangle(const double* p, const double* a, const double* b, const double* c, double* out);

// Barycentric coordinates of p (a point on, or projected onto the plane of, triangle abc),
// clipped to >= 0 and renormalized; a degenerate triangle (area below 1e-14 of the squared
// longest edge) uses the projection onto its longest edge. out: 3 doubles.
void barycentric(const double* p, const double* a, const double* b, const double* c, double* out);

}  // namespace pair_kernels
