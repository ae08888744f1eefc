// nanobind bindings of the pair-synthesis kernels (datagen._pair_kernels). Argument checks, array
// allocation and GIL release only; the algorithms live in the .cpp/.hpp files beside this one.
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/pair.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/tuple.h>

#include <cstdint>
#include <string>
#include <tuple>

#include "crossing.hpp"
#include "fps.hpp"
#include "mesh_query.hpp"
#include "sampling.hpp"
#include "simplify.hpp"
#include "transfer.hpp"

namespace nb = nanobind;
using namespace pair_kernels;

namespace {

template <typename T, nb::ssize_t... Shape>
using In = nb::ndarray<const T, nb::shape<Shape...>, nb::c_contig, nb::device::cpu>;
template <typename T>
using Out = nb::ndarray<nb::numpy, T>;

template <typename T>
Out<T> empty(std::initializer_list<std::size_t> shape) {
  std::size_t n = 1;
  for (auto s : shape) n *= s;
  T* data = new T[n > 0 ? n : 1];
  nb::capsule owner(data, [](void* p) noexcept { delete[] static_cast<T*>(p); });
  return Out<T>(data, shape.size(), shape.begin(), owner);
}

[[noreturn]] void fail(const std::string& what) { throw nb::value_error(what.c_str()); }

void check_faces(const In<std::int64_t, -1, 3>& faces, std::int64_t n_vertices) {
  const std::int64_t* f = faces.data();
  for (std::size_t i = 0; i < 3 * faces.shape(0); ++i)
    if (f[i] < 0 || f[i] >= n_vertices)
      fail("faces: index " + std::to_string(f[i]) + " outside [0, " + std::to_string(n_vertices) + ")");
}

template <class I>
void check_index(const I* idx, std::size_t n, std::int64_t bound, const char* name, const char* bound_name) {
  for (std::size_t i = 0; i < n; ++i)
    if (idx[i] < 0 || idx[i] >= bound)
      fail(std::string(name) + ": index " + std::to_string(idx[i]) + " outside [0, " + bound_name + "=" +
           std::to_string(bound) + ")");
}

}  // namespace

NB_MODULE(_pair_kernels, m) {
  m.doc() = "Compiled kernels of pair synthesis (exact FPS, closest points, crossings, sampling, transfer).";

  m.def(
      "fps",
      [](In<float, -1, 3> points, std::int64_t count, std::int64_t start) {
        std::int64_t n = static_cast<std::int64_t>(points.shape(0));
        if (count < 1 || count > n) fail("count must lie in [1, " + std::to_string(n) + "], got " + std::to_string(count));
        if (start < 0 || start >= n) fail("start must lie in [0, " + std::to_string(n) + "), got " + std::to_string(start));
        auto out = empty<std::int64_t>({static_cast<std::size_t>(count)});
        {
          nb::gil_scoped_release release;
          fps_float32(points.data(), n, count, start, out.data());
        }
        return out;
      },
      nb::arg("points"), nb::arg("count"), nb::arg("start"),
      "Exact greedy FPS (float32 squared distances, ties to the lowest index) from points[start] -> (count,) int64.");

  m.def(
      "fps_continue",
      [](In<double, -1, 3> points, In<double, -1, 3> seeds, std::int64_t count) {
        std::int64_t n = static_cast<std::int64_t>(points.shape(0)), s = static_cast<std::int64_t>(seeds.shape(0));
        if (count < 1 || count > n) fail("count must lie in [1, " + std::to_string(n) + "], got " + std::to_string(count));
        if (s < 1) fail("seeds must hold at least one point");
        auto idx = empty<std::int64_t>({static_cast<std::size_t>(count)});
        auto dist = empty<double>({static_cast<std::size_t>(count)});
        {
          nb::gil_scoped_release release;
          fps_continue_float64(points.data(), n, seeds.data(), s, count, idx.data(), dist.data());
        }
        return std::make_pair(idx, dist);
      },
      nb::arg("points"), nb::arg("seeds"), nb::arg("count"),
      "FPS continued from seeds (float64 Euclidean, ties to the lowest index) -> (idx (count,) int64, dist (count,)).");

  nb::class_<TriangleBVH>(m, "TriangleBVH", "Bounding-volume hierarchy over a triangle mesh, refittable.")
      .def(
          "__init__",
          [](TriangleBVH* self, In<double, -1, 3> vertices, In<std::int64_t, -1, 3> faces) {
            std::int64_t nv = static_cast<std::int64_t>(vertices.shape(0));
            check_faces(faces, nv);
            if (faces.shape(0) == 0) fail("mesh has no faces to query");
            nb::gil_scoped_release release;
            new (self) TriangleBVH(vertices.data(), nv, faces.data(), static_cast<std::int64_t>(faces.shape(0)));
          },
          nb::arg("vertices"), nb::arg("faces"))
      .def(
          "__init__",
          [](TriangleBVH* self, In<double, -1, 3> vertices, In<std::int64_t, -1, 3> faces, In<std::int32_t, -1> order,
             In<std::int32_t, -1, 2> nodes) {
            std::int64_t nv = static_cast<std::int64_t>(vertices.shape(0));
            check_faces(faces, nv);
            if (faces.shape(0) == 0) fail("mesh has no faces to query");
            if (order.shape(0) != faces.shape(0)) fail("order must hold one slot per face");
            nb::gil_scoped_release release;  // std::invalid_argument (a foreign structure): ValueError
            new (self) TriangleBVH(vertices.data(), nv, faces.data(), static_cast<std::int64_t>(faces.shape(0)),
                                   order.data(), nodes.data(), static_cast<std::int64_t>(nodes.shape(0)));
          },
          nb::arg("vertices"), nb::arg("faces"), nb::arg("order"), nb::arg("nodes"),
          "The hierarchy of structure() (order (f,) int32, nodes (n, 2) int32) of these faces, fitted to vertices.")
      .def(
          "structure",
          [](const TriangleBVH& self) {
            auto order = empty<std::int32_t>({static_cast<std::size_t>(self.n_faces())});
            auto nodes = empty<std::int32_t>({static_cast<std::size_t>(self.n_nodes()), 2});
            {
              nb::gil_scoped_release release;
              self.structure(order.data(), nodes.data());
            }
            return std::make_pair(order, nodes);
          },
          "The hierarchy without its bounds -> (order (f,) int32 slot -> face, nodes (n, 2) int32 (first, count): "
          "depth-first, an inner node's left child next, count 0 and first its right child; a leaf's first slot "
          "and count).")
      .def(
          "refit",
          [](TriangleBVH& self, In<double, -1, 3> vertices) {
            if (static_cast<std::int64_t>(vertices.shape(0)) != self.n_vertices())
              fail("refit: " + std::to_string(vertices.shape(0)) + " vertices, the mesh has " +
                   std::to_string(self.n_vertices()));
            nb::gil_scoped_release release;
            self.refit(vertices.data());
          },
          nb::arg("vertices"), "New positions of the same vertices (the hierarchy is kept, bounds recomputed).")
      .def(
          "closest",
          [](const TriangleBVH& self, In<double, -1, 3> queries) {
            std::size_t n = queries.shape(0);
            auto face = empty<std::int64_t>({n});
            auto point = empty<double>({n, 3});
            auto sq = empty<double>({n});
            auto bary = empty<double>({n, 3});
            {
              nb::gil_scoped_release release;
              self.closest(queries.data(), static_cast<std::int64_t>(n), face.data(), point.data(), sq.data(),
                           bary.data());
            }
            return std::make_tuple(face, point, sq, bary);
          },
          nb::arg("queries"),
          "Exact closest points -> (face (q,) int64: lowest index among exact ties, point (q, 3), squared distance "
          "(q,), barycentric coordinates (q, 3) in the face).")
      .def_prop_ro("n_vertices", &TriangleBVH::n_vertices)
      .def_prop_ro("n_faces", &TriangleBVH::n_faces);

  nb::class_<CrossingGrid>(m, "CrossingGrid", "Signed ray crossings of closed oriented surfaces (winding numbers).")
      .def(
          "__init__",
          [](CrossingGrid* self, In<double, -1, 3> vertices, In<std::int64_t, -1, 3> faces) {
            std::int64_t nv = static_cast<std::int64_t>(vertices.shape(0));
            check_faces(faces, nv);
            nb::gil_scoped_release release;
            new (self) CrossingGrid(vertices.data(), nv, faces.data(), static_cast<std::int64_t>(faces.shape(0)));
          },
          nb::arg("vertices"), nb::arg("faces"))
      .def(
          "build",
          [](CrossingGrid& self, In<double, -1, 3> vertices, In<std::int64_t, -1, 3> faces, std::int64_t queries) {
            std::int64_t nv = static_cast<std::int64_t>(vertices.shape(0));
            check_faces(faces, nv);
            nb::gil_scoped_release release;
            self.build(vertices.data(), nv, faces.data(), static_cast<std::int64_t>(faces.shape(0)), queries);
          },
          nb::arg("vertices"), nb::arg("faces"), nb::arg("queries") = 0,
          "Rebuild for new vertices and faces (another pose), reusing this grid's buffers; queries > 0: "
          "about how many queries follow (at most about that many cells).")
      .def(
          "winding",
          [](const CrossingGrid& self, In<double, -1, 3> queries) {
            std::size_t n = queries.shape(0);
            auto out = empty<std::int32_t>({n});
            {
              nb::gil_scoped_release release;
              self.winding(queries.data(), static_cast<std::int64_t>(n), out.data());
            }
            return out;
          },
          nb::arg("queries"), "Winding number at each query -> (q,) int32.")
      .def_prop_ro("axis", &CrossingGrid::axis)
      .def_prop_ro("cells", &CrossingGrid::cells)
      .def_prop_ro("entries", &CrossingGrid::entries);

  m.def(
      "simplify_bounded",
      [](In<double, -1, 3> vertices, In<std::int64_t, -1, 3> faces, In<std::int32_t, -1, -1> joints,
         In<double, -1, -1> weights, double max_error, double max_weight_change) {
        const std::int64_t nv = static_cast<std::int64_t>(vertices.shape(0));
        check_faces(faces, nv);
        if (joints.shape(0) != vertices.shape(0) || weights.shape(0) != vertices.shape(0) || joints.shape(1) != weights.shape(1))
          fail("joints and weights must be (v, k), one row per vertex");
        if (!(max_error >= 0) || !(max_weight_change >= 0)) fail("max_error and max_weight_change must be >= 0");
        Simplified s;
        {
          nb::gil_scoped_release release;
          s = simplify_bounded(vertices.data(), nv, faces.data(), static_cast<std::int64_t>(faces.shape(0)), joints.data(),
                               weights.data(), static_cast<std::int64_t>(joints.shape(1)), max_error, max_weight_change);
        }
        auto kept = empty<std::int64_t>({s.kept.size()});
        std::copy(s.kept.begin(), s.kept.end(), kept.data());
        auto out = empty<std::int64_t>({s.faces.size() / 3, 3});
        std::copy(s.faces.begin(), s.faces.end(), out.data());
        return std::make_tuple(kept, out);
      },
      nb::arg("vertices"), nb::arg("faces"), nb::arg("joints"), nb::arg("weights"), nb::arg("max_error"),
      nb::arg("max_weight_change"),
      "Bounded-error half-edge collapses within uniformly skinned regions -> (kept (k,) int64, faces (f', 3) int64 into kept).");

  m.def(
      "barycentric",
      [](In<double, -1, 3> points, In<double, -1, 3> a, In<double, -1, 3> b, In<double, -1, 3> c) {
        std::size_t n = points.shape(0);
        if (a.shape(0) != n || b.shape(0) != n || c.shape(0) != n) fail("points, a, b, c must hold the same rows");
        auto out = empty<double>({n, 3});
        {
          nb::gil_scoped_release release;
          for (std::size_t i = 0; i < n; ++i)
            barycentric(points.data() + 3 * i, a.data() + 3 * i, b.data() + 3 * i, c.data() + 3 * i, out.data() + 3 * i);
        }
        return out;
      },
      nb::arg("points"), nb::arg("a"), nb::arg("b"), nb::arg("c"),
      "Barycentric coordinates of points in triangles (a, b, c) (clipped, renormalized; degenerate: longest edge).");

  m.def(
      "cumulative_areas",
      [](In<double, -1, 3> vertices, In<std::int64_t, -1, 3> faces) {
        check_faces(faces, static_cast<std::int64_t>(vertices.shape(0)));
        auto cum = empty<double>({faces.shape(0)});
        {
          nb::gil_scoped_release release;
          cumulative_areas(vertices.data(), faces.data(), static_cast<std::int64_t>(faces.shape(0)), cum.data());
        }
        return cum;
      },
      nb::arg("vertices"), nb::arg("faces"), "Running sum of the face areas -> (f,) float64.");

  m.def(
      "draw_samples",
      [](In<double, -1, 3> vertices, In<std::int64_t, -1, 3> faces, In<double, -1> cum, In<double, -1> r,
         In<double, -1, 2> uv) {
        check_faces(faces, static_cast<std::int64_t>(vertices.shape(0)));
        std::size_t nf = faces.shape(0), n = r.shape(0);
        if (cum.shape(0) != nf) fail("cum must hold one value per face");
        if (uv.shape(0) != n) fail("r and uv must hold one row per sample");
        if (nf == 0 && n > 0) fail("no faces to sample");
        auto points = empty<double>({n, 3});
        auto normals = empty<double>({n, 3});
        auto face_idx = empty<std::int64_t>({n});
        auto bary = empty<double>({n, 3});
        {
          nb::gil_scoped_release release;
          draw_samples(vertices.data(), faces.data(), static_cast<std::int64_t>(nf), cum.data(), r.data(), uv.data(),
                       static_cast<std::int64_t>(n), points.data(), normals.data(), face_idx.data(), bary.data());
        }
        return std::make_tuple(points, normals, face_idx, bary);
      },
      nb::arg("vertices"), nb::arg("faces"), nb::arg("cum"), nb::arg("r"), nb::arg("uv"),
      "Inverse-CDF area samples from uniforms r (n,) and uv (n, 2) -> (points, normals, face_idx, bary).");

  m.def(
      "triangle_rotations",
      [](In<double, -1, 3, 3> src, In<double, -1, 3, 3> tgt) {
        std::size_t n = src.shape(0);
        if (tgt.shape(0) != n) fail("src and tgt must hold the same number of triangles");
        auto out = empty<double>({n, 3, 3});
        {
          nb::gil_scoped_release release;
          triangle_rotations(src.data(), tgt.data(), static_cast<std::int64_t>(n), out.data());
        }
        return out;
      },
      nb::arg("src"), nb::arg("tgt"), "Least-squares rotation of each source triangle onto its target -> (m, 3, 3).");

  m.def(
      "dominant_joint",
      [](In<std::int64_t, -1, -1> joints, In<double, -1, -1> weights, In<std::int64_t, -1, 3> faces,
         In<std::int64_t, -1> face_idx, In<double, -1, 3> bary, std::int64_t n_joints, double tol) {
        std::size_t nv = joints.shape(0), k = joints.shape(1), n = face_idx.shape(0);
        if (weights.shape(0) != nv || weights.shape(1) != k) fail("joints and weights must have the same shape");
        if (k < 1 || k > 64) fail("influences per vertex must lie in [1, 64], got " + std::to_string(k));
        if (bary.shape(0) != n) fail("face_idx and bary must hold one row per query");
        check_faces(faces, static_cast<std::int64_t>(nv));
        check_index(face_idx.data(), n, static_cast<std::int64_t>(faces.shape(0)), "face_idx", "faces");
        check_index(joints.data(), nv * k, n_joints, "joint indices", "n_joints");
        auto out = empty<std::int32_t>({n});
        {
          nb::gil_scoped_release release;
          dominant_joint(joints.data(), weights.data(), static_cast<std::int64_t>(k), faces.data(), face_idx.data(),
                         bary.data(), static_cast<std::int64_t>(n), tol, out.data());
        }
        return out;
      },
      nb::arg("joints"), nb::arg("weights"), nb::arg("faces"), nb::arg("face_idx"), nb::arg("bary"),
      nb::arg("n_joints"), nb::arg("tol"), "Joint of largest blended weight (ties within tol: lowest) -> (q,) int32.");

  m.def(
      "transform",
      [](In<double, -1, 4, 4> mats, In<double, -1, 3> points, std::optional<In<std::int64_t, -1>> idx, bool float32)
          -> nb::object {
        std::size_t n = points.shape(0);
        const std::int64_t* ip = nullptr;
        if (idx) {
          if (idx->shape(0) != n) fail("idx and points must hold one row per point");
          check_index(idx->data(), n, static_cast<std::int64_t>(mats.shape(0)), "idx", "mats");
          ip = idx->data();
        } else if (mats.shape(0) != 1) {
          fail("without idx, mats must hold one matrix");
        }
        if (float32) {
          auto out = empty<float>({n, 3});
          {
            nb::gil_scoped_release release;
            transform<float>(mats.data(), ip, points.data(), static_cast<std::int64_t>(n), out.data());
          }
          return nb::cast(out);
        }
        auto out = empty<double>({n, 3});
        {
          nb::gil_scoped_release release;
          transform<double>(mats.data(), ip, points.data(), static_cast<std::int64_t>(n), out.data());
        }
        return nb::cast(out);
      },
      nb::arg("mats"), nb::arg("points"), nb::arg("idx") = nb::none(), nb::arg("float32") = false,
      "out[i] = mats[idx[i]] (mats[0] without idx) applied to points[i] -> (n, 3) float64 (float32 when asked).");

  m.def(
      "transform_f32",
      [](In<double, -1, 4, 4> mats, In<float, -1, 3> points, In<std::int32_t, -1> idx) {
        std::size_t n = points.shape(0);
        if (idx.shape(0) != n) fail("idx and points must hold one row per point");
        check_index(idx.data(), n, static_cast<std::int64_t>(mats.shape(0)), "idx", "mats");
        auto out = empty<float>({n, 3});
        {
          nb::gil_scoped_release release;
          transform<float, float, std::int32_t>(mats.data(), idx.data(), points.data(), static_cast<std::int64_t>(n),
                                                out.data());
        }
        return out;
      },
      nb::arg("mats"), nb::arg("points"), nb::arg("idx"),
      "transform(mats, points, idx, float32=True) of float32 points and int32 indices, without widening copies.");

  m.def(
      "transformed_bounds",
      [](In<double, 4, 4> mat, In<double, -1, 3> points) {
        auto out = empty<double>({2, 3});
        {
          nb::gil_scoped_release release;
          transformed_bounds(mat.data(), points.data(), static_cast<std::int64_t>(points.shape(0)), out.data(),
                             out.data() + 3);
        }
        return out;
      },
      nb::arg("mat"), nb::arg("points"), "Bounding box [lo, hi] (2, 3) of mat applied to points (inf/-inf when empty).");
}
