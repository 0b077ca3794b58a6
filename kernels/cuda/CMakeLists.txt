# The CUDA backend. With nvcc (VIGT_HAVE_CUDA, cmake/VigtCuda.cmake) every .cu/.cpp here is built;
# without it the same headers stay and stub/*.cpp answers every entry point with a clear
# "built without CUDA" error (cuda::available() is false), so ops dispatch to the GPU with a
# plain `if`, never an #ifdef, and a CPU-only build links the same way. The CUDA kernels reuse
# kernels/cpu's enums, index validation and (resize) its weights, hence the dependency.
if(VIGT_HAVE_CUDA)
  file(GLOB cuda_sources CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/*.cu" "${CMAKE_CURRENT_SOURCE_DIR}/*.cpp")
  add_library(vigt_kernels_cuda STATIC ${cuda_sources})
  target_link_libraries(vigt_kernels_cuda PUBLIC vigt_kernels_cpu vigt_tensor CUDA::cudart)
  target_compile_definitions(vigt_kernels_cuda PUBLIC VIGT_HAVE_CUDA=1)
  # (CUDA_STANDARD 17: CMake 3.25 does not know nvcc 13 speaks C++20; the headers the .cu files
  # include are C++17.) __device__ lambdas carry each elementwise body into the one strided launcher (launch.cuh).
  target_compile_options(vigt_kernels_cuda PRIVATE $<$<COMPILE_LANGUAGE:CUDA>:--extended-lambda>)
  set_target_properties(vigt_kernels_cuda PROPERTIES CUDA_STANDARD 17 CUDA_SEPARABLE_COMPILATION OFF)
else()
  file(GLOB cuda_stub_sources CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/stub/*.cpp")
  add_library(vigt_kernels_cuda STATIC ${cuda_stub_sources})
  target_link_libraries(vigt_kernels_cuda PUBLIC vigt_kernels_cpu vigt_tensor)
  vigt_target_warnings(vigt_kernels_cuda)
endif()
target_include_directories(vigt_kernels_cuda PUBLIC ${PROJECT_SOURCE_DIR})

# GEMM: the sm_90a object (wgmma) and the optional cuBLAS backend.
include(${CMAKE_CURRENT_SOURCE_DIR}/gemm.cmake)
