vigt_test(test_kernels SOURCES test_gemm.cpp DEPS vigt_kernels_cpu LABELS kernels)
vigt_test(test_conv_kernels SOURCES test_conv.cpp DEPS vigt_kernels_cpu LABELS kernels)
vigt_test(test_elementwise_kernels SOURCES test_elementwise_kernels.cpp DEPS vigt_kernels_cpu LABELS kernels)
vigt_test(test_layer_norm_kernels SOURCES test_layer_norm_kernels.cpp DEPS vigt_kernels_cpu LABELS kernels)
