# Runtime, device tensors, autograd on the device; built in every configuration (a build without
# nvcc links kernels/cuda/stub) so that CI shows each case skipping with a message.
vigt_test(test_cuda SOURCES test_cuda_runtime.cpp test_cuda_tensor.cpp DEPS vigt_autograd vigt_kernels_cuda LABELS cuda)
# Large-size CUDA-vs-CPU parity through the op harness's comparison (tests/ops/op_harness.cpp).
vigt_test(test_cuda_ops SOURCES test_cuda_ops_large.cpp ${VIGT_TESTS_DIR}/ops/op_harness.cpp DEPS vigt_autograd LABELS cuda)
# The fused attention (kernels/cuda/attention.h, a plain C++ header: built everywhere, skipping without a GPU).
vigt_test(test_cuda_attention SOURCES test_cuda_attention.cpp DEPS vigt_autograd vigt_kernels_cuda LABELS cuda)
# The GEMM test needs the CUDA headers, so only a CUDA build has it (kernels/cuda/gemm.h).
if(VIGT_HAVE_CUDA)
  vigt_test(test_cuda_gemm SOURCES test_cuda_gemm.cpp DEPS vigt_kernels_cuda LABELS cuda)
endif()
