# The CUDA backend: built when VIGT_HAVE_CUDA (cmake/VigtCuda.cmake: nvcc found, or VIGT_CUDA=ON).
if(VIGT_HAVE_CUDA)
  file(GLOB cuda_sources CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/*.cu" "${CMAKE_CURRENT_SOURCE_DIR}/*.cpp")
  add_library(vigt_kernels_cuda STATIC ${cuda_sources})
  target_include_directories(vigt_kernels_cuda PUBLIC ${PROJECT_SOURCE_DIR})
  target_link_libraries(vigt_kernels_cuda PUBLIC vigt_tensor CUDA::cudart)
  target_compile_definitions(vigt_kernels_cuda PUBLIC VIGT_HAVE_CUDA=1)
  set_target_properties(vigt_kernels_cuda PROPERTIES CUDA_STANDARD 17 CUDA_SEPARABLE_COMPILATION OFF)
endif()

# GEMM: the sm_90a object (wgmma) and the optional cuBLAS backend.
include(${CMAKE_CURRENT_SOURCE_DIR}/gemm.cmake)
