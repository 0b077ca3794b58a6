vigt_test(test_kernels SOURCES test_gemm.cpp DEPS vigt_kernels_cpu LABELS kernels)
