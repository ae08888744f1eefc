# Compiled kernels of pair synthesis (datagen._pair_kernels); no dependencies. The algorithms are
# a static library at the build type's optimization (nanobind builds its module files for size);
# floating-point contraction off, so results do not depend on whether a compiler fuses a*b+c.
add_library(pair_kernels_core STATIC fps.cpp mesh_query.cpp crossing.cpp sampling.cpp simplify.cpp transfer.cpp)
set_target_properties(pair_kernels_core PROPERTIES POSITION_INDEPENDENT_CODE ON)
target_include_directories(pair_kernels_core PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_compile_options(pair_kernels_core PRIVATE $<$<CXX_COMPILER_ID:GNU,Clang,AppleClang>:-ffp-contract=off>)

nanobind_add_module(_pair_kernels NB_STATIC module.cpp)
target_link_libraries(_pair_kernels PRIVATE pair_kernels_core)
install(TARGETS _pair_kernels LIBRARY DESTINATION datagen)
