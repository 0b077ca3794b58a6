vigt_layer_library(vigt_kernels_cpu DIRS . DEPS vigt_tensor OpenMP::OpenMP_CXX)
