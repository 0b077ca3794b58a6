if(TARGET vigt_kernels_cuda)
  vigt_test(test_cuda SOURCES test_cuda_runtime.cpp DEPS vigt_kernels_cuda LABELS cuda)
endif()
# The GEMM test needs the CUDA headers, so only a CUDA build has it (kernels/cuda/gemm.h).
if(VIGT_HAVE_CUDA)
  vigt_test(test_cuda_gemm SOURCES test_cuda_gemm.cpp DEPS vigt_kernels_cuda LABELS cuda)
endif()
