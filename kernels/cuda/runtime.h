#pragma once
// The CUDA runtime of the engine: device discovery, checked CUDA calls, and a caching device
// allocator that the tensor layer uses for Device::cuda storage (tensor/storage.h hooks).
//
// init() registers the allocator and the host<->device copy with the tensor layer; until it runs,
// a CUDA tensor is refused with a clear error. CPU-only builds do not have this library at all.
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

struct DeviceAllocatorStats {
  size_t current_bytes = 0, peak_bytes = 0, cached_bytes = 0;
};
DeviceAllocatorStats allocator_stats();
void empty_cache();

// Throws CudaError naming the call, the file:line and CUDA's message when `status` is not success.
void check(int status, const char* call, const char* file, int line);

}  // namespace vigt::cuda

#define VIGT_CUDA_CHECK(call) ::vigt::cuda::check(int(call), #call, __FILE__, __LINE__)
