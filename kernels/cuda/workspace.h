#pragma once
// Device scratch for a kernel's workspace (the split-K GEMM's partial products), from the caching pool
// of kernels/cuda/runtime.cu. Every kernel runs on the default stream and a released block is only
// handed out again to a later allocation, whose kernels queue behind the ones already launched: so a
// workspace may be released as soon as the kernels that use it are launched (the usual rule of a
// caching allocator on one stream). A build without CUDA has no workspace (kernels/cuda/stub).
#include <cstddef>

namespace vigt::cuda {

void* workspace_allocate(size_t nbytes);  // throws CudaError when the device is out of memory
void workspace_release(void* ptr, size_t nbytes);

}  // namespace vigt::cuda
