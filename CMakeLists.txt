# The project's native extensions, built by scikit-build-core (`pip install .`, `make setup`).
cmake_minimum_required(VERSION 3.18...3.31)
project(datagen_native LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(Python 3.9 COMPONENTS Interpreter Development.Module REQUIRED)
execute_process(COMMAND "${Python_EXECUTABLE}" -m nanobind --cmake_dir
                OUTPUT_STRIP_TRAILING_WHITESPACE OUTPUT_VARIABLE nanobind_ROOT)
find_package(nanobind CONFIG REQUIRED)

add_subdirectory(cgal_wrap)    # alpha wrapping (CGAL >= 6): the cgal_wrap package
add_subdirectory(stream_copy)  # datagen._stream_copy
add_subdirectory(pair_kernels) # datagen._pair_kernels
