// kernels/cuda/attention.h in a build without CUDA: every call is refused with a clear error.
#include "kernels/cuda/attention.h"
#include "kernels/cuda/runtime.h"

namespace vigt::cuda {

const char* attention_variant_name(AttentionVariant v) {
  return v == AttentionVariant::simt ? "simt" : (v == AttentionVariant::mma ? "mma" : "automatic");
}
bool attention_supports(const AttentionParams&, AttentionVariant) { return false; }
void attention_forward(const AttentionParams&, AttentionVariant) {
  throw CudaError("cuda::attention_forward (kernels/cuda/stub/attention_stub.cpp): vigt was built without CUDA (VIGT_CUDA=OFF or no nvcc)");
}
void attention_backward(const AttentionGradParams&, AttentionVariant) {
  throw CudaError("cuda::attention_backward (kernels/cuda/stub/attention_stub.cpp): vigt was built without CUDA (VIGT_CUDA=OFF or no nvcc)");
}

}  // namespace vigt::cuda
