// nanobind binding for alpha_wrap.hpp. Nothing but argument passing lives here.
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>

#include <nanobind/stl/optional.h>
#include <nanobind/stl/string.h>

#include <cstdint>
#include <optional>
#include <string>
#include <utility>

#include "alpha_wrap.hpp"

namespace nb = nanobind;

namespace {

template <typename T>
nb::ndarray<nb::numpy, T, nb::shape<-1, 3>> to_numpy(std::vector<T>&& data) {
  auto* owned = new std::vector<T>(std::move(data));
  nb::capsule owner(owned, [](void* p) noexcept { delete static_cast<std::vector<T>*>(p); });
  return nb::ndarray<nb::numpy, T, nb::shape<-1, 3>>(owned->data(), {owned->size() / 3, 3}, owner);
}

template <typename Scalar, typename Index>
nb::tuple wrap(nb::ndarray<const Scalar, nb::shape<-1, 3>, nb::c_contig, nb::device::cpu> vertices,
               nb::ndarray<const Index, nb::shape<-1, 3>, nb::c_contig, nb::device::cpu> faces,
               double alpha, double offset, bool relative, const std::string& oracle,
               std::optional<nb::ndarray<const std::int32_t, nb::shape<-1>, nb::c_contig, nb::device::cpu>> order,
               std::optional<nb::ndarray<const std::int32_t, nb::shape<-1, 2>, nb::c_contig, nb::device::cpu>> nodes) {
  cgal_wrap::Oracle kind;
  if (oracle == "bvh") {
    kind = cgal_wrap::Oracle::bvh;
  } else if (oracle == "aabb") {
    kind = cgal_wrap::Oracle::aabb;
  } else if (oracle == "checked") {
    kind = cgal_wrap::Oracle::checked;
  } else {
    throw nb::value_error(("oracle must be 'bvh', 'aabb' or 'checked', got '" + oracle + "'").c_str());
  }
  if (order.has_value() != nodes.has_value()) throw nb::value_error("hierarchy: give both order and nodes, or neither");
  cgal_wrap::Hierarchy hierarchy{};
  if (order) {
    if (order->shape(0) != faces.shape(0)) {
      throw nb::value_error(("hierarchy: order has " + std::to_string(order->shape(0)) + " entries, expected one per face (" +
                             std::to_string(faces.shape(0)) + ")").c_str());
    }
    hierarchy = {order->data(), nodes->data(), static_cast<std::int64_t>(nodes->shape(0))};
  }
  cgal_wrap::Wrap out;
  {
    nb::gil_scoped_release release;  // the whole validation + CGAL call runs without the GIL
    try {
      out = cgal_wrap::alpha_wrap<Scalar, Index>(vertices.data(), vertices.shape(0), faces.data(),
                                                 faces.shape(0), alpha, offset, relative, kind,
                                                 order ? &hierarchy : nullptr);
    } catch (const cgal_wrap::InputError& e) {
      nb::gil_scoped_acquire acquire;
      throw nb::value_error(e.message.c_str());
    }
  }
  const cgal_wrap::Agreement& a = out.agreement;
  nb::dict agreement;
  if (kind == cgal_wrap::Oracle::checked) {
    agreement["cells"] = a.cells, agreement["cells_differ"] = a.cells_differ, agreement["balls"] = a.balls;
    agreement["balls_differ"] = a.balls_differ, agreement["closest"] = a.closest;
    agreement["closest_gap"] = a.closest_gap, agreement["bbox_differ"] = a.bbox_differ;
  }
  return nb::make_tuple(to_numpy(std::move(out.vertices)), to_numpy(std::move(out.faces)), agreement);
}

template <typename Scalar, typename Index>
void bind(nb::module_& m) {
  m.def("_alpha_wrap", &wrap<Scalar, Index>, nb::arg("vertices"), nb::arg("faces"), nb::arg("alpha"),
        nb::arg("offset"), nb::arg("relative"), nb::arg("oracle"), nb::arg("order").none() = nb::none(),
        nb::arg("nodes").none() = nb::none());
}

}  // namespace

NB_MODULE(_cgal_wrap, m) {
  // Exact dtype matches are tried first (no copy); nanobind converts other dtypes on a second pass.
  bind<double, std::int32_t>(m);
  bind<double, std::int64_t>(m);
  bind<double, std::uint32_t>(m);
  bind<double, std::uint64_t>(m);
  bind<float, std::int32_t>(m);
  bind<float, std::int64_t>(m);
  bind<float, std::uint32_t>(m);
  bind<float, std::uint64_t>(m);
  m.attr("CGAL_VERSION") = cgal_wrap::cgal_version();
}
