# Benchmarks (Google Benchmark). vigt_bench(<name> SOURCES ... DEPS ...) builds one binary; every bench
# binary accepts the usual --benchmark_* flags (--benchmark_format=json, --benchmark_repetitions=5, ...).
find_package(benchmark REQUIRED)

option(VIGT_BENCH_NATIVE "Compile the benchmark binaries (not the libraries) with -march=native, so the Eigen baseline runs at its best" ON)

function(vigt_bench name)
  cmake_parse_arguments(ARG "" "" "SOURCES;DEPS" ${ARGN})
  add_executable(${name} ${ARG_SOURCES})
  target_link_libraries(${name} PRIVATE ${ARG_DEPS} benchmark::benchmark)
  vigt_target_warnings(${name})
  if(VIGT_BENCH_NATIVE)
    target_compile_options(${name} PRIVATE -march=native)
  endif()
endfunction()

# Baselines, each optional: a missing one is reported at configure time and skipped (with a message)
# at run time, never faked.
# oneDNN by library + header, not find_package(dnnl): Debian's dnnl-config.cmake hard-fails without OpenCL.
find_library(VIGT_DNNL_LIBRARY NAMES dnnl)
find_path(VIGT_DNNL_INCLUDE NAMES oneapi/dnnl/dnnl.hpp)
if(VIGT_DNNL_LIBRARY AND VIGT_DNNL_INCLUDE AND NOT TARGET vigt_dnnl)
  add_library(vigt_dnnl INTERFACE)
  target_link_libraries(vigt_dnnl INTERFACE ${VIGT_DNNL_LIBRARY})
  target_include_directories(vigt_dnnl INTERFACE ${VIGT_DNNL_INCLUDE})
endif()
# OpenBLAS's own cblas.h (not netlib's): Debian puts it under openblas-pthread/ or openblas-openmp/.
find_path(VIGT_OPENBLAS_INCLUDE NAMES openblas_config.h
          PATH_SUFFIXES openblas-pthread openblas-openmp openblas x86_64-linux-gnu/openblas-pthread
                        x86_64-linux-gnu/openblas-openmp)
find_library(VIGT_OPENBLAS_LIBRARY NAMES openblas)
if(TARGET vigt_dnnl)
  message(STATUS "bench_gemm: oneDNN baseline enabled")
else()
  message(STATUS "bench_gemm: oneDNN not found (Debian: libdnnl-dev); onednn/* benchmarks skipped")
endif()
if(VIGT_OPENBLAS_INCLUDE AND VIGT_OPENBLAS_LIBRARY)
  message(STATUS "bench_gemm: OpenBLAS baseline enabled (${VIGT_OPENBLAS_LIBRARY})")
else()
  message(STATUS "bench_gemm: OpenBLAS not found (Debian: libopenblas-dev); openblas/* benchmarks skipped")
endif()

vigt_bench(bench_gemm SOURCES bench_gemm.cpp DEPS vigt_kernels_cpu Eigen3::Eigen OpenMP::OpenMP_CXX)
# GCC 12 warns falsely inside Eigen's AVX-512 packet code under -march=native.
target_compile_options(bench_gemm PRIVATE -Wno-maybe-uninitialized)
if(TARGET vigt_dnnl)
  target_link_libraries(bench_gemm PRIVATE vigt_dnnl)
  target_compile_definitions(bench_gemm PRIVATE VIGT_HAVE_DNNL=1)
endif()
if(VIGT_OPENBLAS_INCLUDE AND VIGT_OPENBLAS_LIBRARY)
  target_link_libraries(bench_gemm PRIVATE ${VIGT_OPENBLAS_LIBRARY})
  target_include_directories(bench_gemm PRIVATE ${VIGT_OPENBLAS_INCLUDE})
  target_compile_definitions(bench_gemm PRIVATE VIGT_HAVE_OPENBLAS=1)
endif()
vigt_bench(bench_synth SOURCES bench_synth.cpp DEPS vigt_synth)
vigt_bench(bench_attention SOURCES bench_attention.cpp DEPS vigt_autograd OpenMP::OpenMP_CXX)
vigt_bench(bench_vit_block SOURCES bench_vit_block.cpp DEPS vigt_nn OpenMP::OpenMP_CXX)
vigt_bench(bench_decoder SOURCES bench_decoder.cpp DEPS vigt_autograd OpenMP::OpenMP_CXX)
vigt_bench(bench_render SOURCES bench_render.cpp DEPS vigt_apps)
target_compile_definitions(bench_render PRIVATE VIGT_CONFIGS_DIR="${PROJECT_SOURCE_DIR}/configs")
vigt_bench(bench_conv SOURCES bench_conv.cpp DEPS vigt_kernels_cpu OpenMP::OpenMP_CXX)
if(TARGET vigt_dnnl)
  target_link_libraries(bench_conv PRIVATE vigt_dnnl)
  target_compile_definitions(bench_conv PRIVATE VIGT_HAVE_DNNL=1)
endif()
# CUDA GEMM against cuBLAS (kernels/cuda/gemm.h); needs the CUDA headers, so a CUDA build only.
if(VIGT_HAVE_CUDA)
  vigt_bench(bench_cuda_gemm SOURCES bench_cuda_gemm.cpp DEPS vigt_kernels_cuda)
  vigt_bench(bench_cuda_attention SOURCES bench_cuda_attention.cpp DEPS vigt_autograd vigt_kernels_cuda)
  # Copies, casts and resizes against cudaMemcpy's bandwidth in the same run.
  vigt_bench(bench_cuda_memory SOURCES bench_cuda_memory.cpp DEPS vigt_kernels_cuda)
endif()
if(VIGT_HAVE_CUDA)
  # The whole model on the GPU (paper forward, training steps), the CPU's tiny step beside it.
  vigt_bench(bench_cuda_model SOURCES bench_cuda_model.cpp DEPS vigt_vigt vigt_kernels_cuda)
  target_compile_definitions(bench_cuda_model PRIVATE VIGT_CONFIGS_DIR="${PROJECT_SOURCE_DIR}/configs")
endif()
