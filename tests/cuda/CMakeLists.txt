if(TARGET vigt_kernels_cuda)
  vigt_test(test_cuda SOURCES test_cuda_runtime.cpp DEPS vigt_kernels_cuda LABELS cuda)
endif()
