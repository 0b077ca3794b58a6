#pragma once
// The CUDA runtime of the engine: device discovery, checked CUDA calls, and a caching device
// allocator that the tensor layer uses for Device::cuda storage (tensor/storage.h hooks).
//
// init() registers the allocator and the host<->device copy with the tensor layer; until it runs,
// a CUDA tensor is refused with a clear error. init() also registers the device copy and fill
// (kernels/cuda/copy.h) with the tensor layer. Every kernel runs on the default stream, so
// kernels and host<->device copies are ordered; synchronize() waits for all of them. In a build
// without nvcc this header stays and kernels/cuda/stub/no_cuda.cpp answers: available() is false
// and everything else throws CudaError saying the build has no CUDA.
#include <cstddef>
#include <stdexcept>
#include <string>

namespace vigt::cuda {

struct CudaError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

int device_count();      // 0 when there is no driver or no GPU (never throws)
bool available();        // device_count() > 0
std::string device_name(int device = 0);
// Registers the device allocator with the tensor layer (idempotent). Throws CudaError when no GPU.
void init();
// Whether init() has run in this process (no CUDA tensor can exist before it; false in a CPU-only build).
bool initialized();
// Waits for every queued kernel and copy; throws CudaError for an asynchronous kernel fault.
void synchronize();

struct DeviceAllocatorStats {
  size_t current_bytes = 0, peak_bytes = 0, cached_bytes = 0;
};
// The f32 math mode of the device (off by default, as torch's allow_tf32): when on, f32 matmuls
// (and so linear and the convolutions' GEMMs) run on the TF32 tensor cores and f32 attention on
// its mma variant: inputs rounded to 10 mantissa bits, f32 accumulation, ~1e-3 relative error
// instead of ~K*eps. Off keeps every CUDA op within f32 rounding of the CPU (the parity tests).
void set_allow_tf32(bool on);
bool allow_tf32();

DeviceAllocatorStats allocator_stats();
void empty_cache();

// Throws CudaError naming the call, the file:line and CUDA's message when `status` is not success.
void check(int status, const char* call, const char* file, int line);

}  // namespace vigt::cuda

#define VIGT_CUDA_CHECK(call) ::vigt::cuda::check(int(call), #call, __FILE__, __LINE__)
