cmake_minimum_required(VERSION 3.25)
project(vigt LANGUAGES CXX VERSION 0.1)

# One library per layer; the arrows point down only:
#   vigt -> nn -> autograd -> kernels_cpu (+ kernels_cuda) -> tensor;   data -> tensor
set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

set(VIGT_CUDA AUTO CACHE STRING "Build the CUDA backend: AUTO (when nvcc is found), ON or OFF")
set_property(CACHE VIGT_CUDA PROPERTY STRINGS AUTO ON OFF)
option(VIGT_SANITIZE "Build with AddressSanitizer + UndefinedBehaviorSanitizer" OFF)
option(VIGT_FUZZ "Build the libFuzzer targets fuzz_<reader> of tests/fuzz (clang only; docs/reliability.md)" OFF)
option(VIGT_BUILD_TESTS "Build the tests" ON)
option(VIGT_BUILD_BENCH "Build the benchmarks" ON)
set(VIGT_SHARED_DIR "${CMAKE_SOURCE_DIR}/../shared" CACHE PATH
    "Where shared/ (docs, fixtures, sample data) lives; the VIGT_SHARED environment variable overrides it at run time")

include(cmake/VigtWarnings.cmake)
include(cmake/VigtCuda.cmake)

find_package(OpenMP REQUIRED)
find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(nlohmann_json 3 REQUIRED)
find_package(Threads REQUIRED)

if(VIGT_SANITIZE)
  add_compile_options(-fsanitize=address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=undefined)
  add_link_options(-fsanitize=address,undefined)
endif()
if(VIGT_FUZZ)
  if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
    message(FATAL_ERROR "VIGT_FUZZ=ON needs clang (libFuzzer): -DCMAKE_CXX_COMPILER=clang++")
  endif()
  # Coverage instrumentation everywhere, libFuzzer's main only in the fuzz_* executables.
  add_compile_options(-fsanitize=fuzzer-no-link,address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=undefined)
  add_link_options(-fsanitize=address,undefined)
endif()

add_subdirectory(tensor)
add_subdirectory(kernels/cpu)
add_subdirectory(kernels/cuda)
add_subdirectory(autograd)
add_subdirectory(nn)
add_subdirectory(vigt)
add_subdirectory(data)

if(VIGT_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
add_subdirectory(examples)
if(VIGT_BUILD_BENCH)
  add_subdirectory(bench)
endif()
