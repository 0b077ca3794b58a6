// kernels/cuda/gemm.h in a build without CUDA: every product is refused with a clear error.
#include "kernels/cuda/gemm.h"
#include "kernels/cuda/runtime.h"

namespace vigt::cuda {

void gemm(const GemmParams&, GemmVariant, CUstream_st*) {
  throw CudaError("cuda::gemm (kernels/cuda/stub/gemm_stub.cpp): vigt was built without CUDA (VIGT_CUDA=OFF or no nvcc)");
}
bool gemm_supports(const GemmParams&, GemmVariant) { return false; }
GemmVariant gemm_best_variant(const GemmParams&) { return GemmVariant::register_tiled; }
bool gemm_have_cublas() { return false; }

}  // namespace vigt::cuda
