vigt_layer_library(vigt_autograd DIRS . ops DEPS vigt_kernels_cpu vigt_kernels_cuda)
