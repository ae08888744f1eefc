# Built from the top-level CMakeLists.txt (which finds Python and nanobind).
# CGAL >= 6 is header-only. `make setup` (scripts/setup-cgal.sh) unpacks one into
# third_party/cgal when the system's is older; a CMAKE_PREFIX_PATH given by the user wins.
set(CGAL_DO_NOT_WARN_ABOUT_CMAKE_BUILD_TYPE TRUE)
find_package(CGAL 6.0 REQUIRED
  HINTS ${CMAKE_CURRENT_SOURCE_DIR}/../third_party/cgal/usr/lib/x86_64-linux-gnu/cmake/CGAL
        ${CMAKE_CURRENT_SOURCE_DIR}/../third_party/cgal/usr/lib/aarch64-linux-gnu/cmake/CGAL)
message(STATUS "cgal_wrap: CGAL ${CGAL_VERSION} from ${CGAL_DIR}")

add_library(alpha_wrap_core STATIC alpha_wrap.cpp)
# the oracle (oracle.hpp) traverses the project's triangle hierarchy (pair_kernels/mesh_query)
target_link_libraries(alpha_wrap_core PUBLIC CGAL::CGAL PRIVATE pair_kernels_core)
set_target_properties(alpha_wrap_core PROPERTIES POSITION_INDEPENDENT_CODE ON)
target_compile_definitions(alpha_wrap_core PRIVATE $<$<CONFIG:Release>:NDEBUG>)

nanobind_add_module(_cgal_wrap NB_STATIC module.cpp)
target_link_libraries(_cgal_wrap PRIVATE alpha_wrap_core)
install(TARGETS _cgal_wrap LIBRARY DESTINATION cgal_wrap)
