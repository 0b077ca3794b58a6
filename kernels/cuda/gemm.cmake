# The GEMM's build rules, included from kernels/cuda/CMakeLists.txt after vigt_kernels_cuda exists.
# gemm_wgmma_sm90a.cu uses Hopper-only instructions (wgmma): it is built for sm_90a alone, as an object
# library whose objects join vigt_kernels_cuda; at run time the dispatcher uses it only on a 9.0 device.
# cuBLAS (GemmVariant::cublas, the benchmark's baseline) is linked when the toolkit has it.
if(VIGT_HAVE_CUDA)
  get_target_property(vigt_cuda_srcs vigt_kernels_cuda SOURCES)
  set(vigt_sm90a_srcs ${vigt_cuda_srcs})
  list(FILTER vigt_sm90a_srcs INCLUDE REGEX "_sm90a\\.cu$")
  list(FILTER vigt_cuda_srcs EXCLUDE REGEX "_sm90a\\.cu$")
  set_target_properties(vigt_kernels_cuda PROPERTIES SOURCES "${vigt_cuda_srcs}")
  if(vigt_sm90a_srcs)
    add_library(vigt_kernels_cuda_sm90a OBJECT ${vigt_sm90a_srcs})
    target_include_directories(vigt_kernels_cuda_sm90a PRIVATE ${PROJECT_SOURCE_DIR})
    target_link_libraries(vigt_kernels_cuda_sm90a PRIVATE vigt_tensor CUDA::cudart)
    set_target_properties(vigt_kernels_cuda_sm90a PROPERTIES CUDA_STANDARD 17 CUDA_ARCHITECTURES 90a)
    target_compile_definitions(vigt_kernels_cuda_sm90a PRIVATE VIGT_GEMM_SM90A_OBJECT=1)
    target_sources(vigt_kernels_cuda PRIVATE $<TARGET_OBJECTS:vigt_kernels_cuda_sm90a>)
  endif()
  if(TARGET CUDA::cublas)
    target_link_libraries(vigt_kernels_cuda PUBLIC CUDA::cublas)
    set_source_files_properties(${CMAKE_CURRENT_SOURCE_DIR}/gemm.cu PROPERTIES COMPILE_DEFINITIONS VIGT_HAVE_CUBLAS=1)
  endif()
endif()
