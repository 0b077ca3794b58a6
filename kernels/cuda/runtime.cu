#include "kernels/cuda/runtime.h"

#include <cuda_runtime.h>

#include <atomic>
#include <mutex>
#include <unordered_map>
#include <vector>

#include "kernels/cuda/copy.h"
#include "kernels/cuda/workspace.h"
#include "tensor/allocator.h"
#include "tensor/storage.h"

namespace vigt::cuda {

void synchronize() { VIGT_CUDA_CHECK(cudaDeviceSynchronize()); }

void check(int status, const char* call, const char* file, int line) {
  if (status == cudaSuccess) return;
  throw CudaError(std::string(file) + ":" + std::to_string(line) + ": " + call + " failed: " +
                  cudaGetErrorName(cudaError_t(status)) + " (" + cudaGetErrorString(cudaError_t(status)) + ")");
}

int device_count() {
  int n = 0;
  if (cudaGetDeviceCount(&n) != cudaSuccess) {
    cudaGetLastError();  // clear the sticky "no driver" error
    return 0;
  }
  return n;
}

bool available() { return device_count() > 0; }

std::string device_name(int device) {
  cudaDeviceProp prop{};
  VIGT_CUDA_CHECK(cudaGetDeviceProperties(&prop, device));
  return prop.name;
}

namespace {

// Same size classes as the CPU pool: cudaMalloc/cudaFree synchronise the device and cost tens of
// microseconds, so freed blocks are kept for reuse.
struct Pool {
  std::mutex mutex;
  std::unordered_map<size_t, std::vector<void*>> free_blocks;
  DeviceAllocatorStats stats;
};
Pool& pool() {
  static Pool* p = new Pool;  // never destroyed: blocks may be freed during static destruction
  return *p;
}

void* device_allocate(size_t nbytes) {
  const size_t cls = CpuAllocator::size_class(nbytes == 0 ? 1 : nbytes);
  Pool& p = pool();
  {
    std::lock_guard<std::mutex> lock(p.mutex);
    p.stats.current_bytes += cls;
    p.stats.peak_bytes = std::max(p.stats.peak_bytes, p.stats.current_bytes);
    auto it = p.free_blocks.find(cls);
    if (it != p.free_blocks.end() && !it->second.empty()) {
      void* ptr = it->second.back();
      it->second.pop_back();
      p.stats.cached_bytes -= cls;
      return ptr;
    }
  }
  void* ptr = nullptr;
  if (cudaMalloc(&ptr, cls) != cudaSuccess) {
    cudaGetLastError();
    empty_cache();  // the cache may hold enough: give it back and try once more
    cudaError_t st = cudaMalloc(&ptr, cls);
    if (st != cudaSuccess) {
      std::lock_guard<std::mutex> lock(p.mutex);
      p.stats.current_bytes -= cls;
      check(int(st), "cudaMalloc", __FILE__, __LINE__);
    }
  }
  return ptr;
}

void device_deallocate(void* ptr, size_t nbytes) {
  if (!ptr) return;
  const size_t cls = CpuAllocator::size_class(nbytes == 0 ? 1 : nbytes);
  Pool& p = pool();
  std::lock_guard<std::mutex> lock(p.mutex);
  p.stats.current_bytes -= cls;
  p.stats.cached_bytes += cls;
  p.free_blocks[cls].push_back(ptr);
}

void copy(void* dst, Device dst_device, const void* src, Device src_device, size_t nbytes) {
  const cudaMemcpyKind kind = dst_device == Device::cuda ? (src_device == Device::cuda ? cudaMemcpyDeviceToDevice : cudaMemcpyHostToDevice)
                                                         : (src_device == Device::cuda ? cudaMemcpyDeviceToHost : cudaMemcpyHostToHost);
  // cudaMemcpy orders itself after the kernels queued on the default stream, which every kernel
  // here uses, so a device->host copy sees their results.
  VIGT_CUDA_CHECK(cudaMemcpy(dst, src, nbytes, kind));
}

}  // namespace

void* workspace_allocate(size_t nbytes) { return device_allocate(nbytes); }
void workspace_release(void* ptr, size_t nbytes) { device_deallocate(ptr, nbytes); }

namespace {
std::atomic<bool> g_initialized{false};
}  // namespace

void init() {
  static std::once_flag once;
  std::call_once(once, [] {
    if (!available()) throw CudaError("no CUDA device: this machine has no GPU or no driver");
    register_cuda_allocator({device_allocate, device_deallocate, copy});
    register_cuda_tensor_ops({copy_strided, fill});
    g_initialized = true;
  });
}

bool initialized() { return g_initialized; }

namespace {
std::atomic<bool> g_allow_tf32{false};
}
void set_allow_tf32(bool on) { g_allow_tf32 = on; }
bool allow_tf32() { return g_allow_tf32; }

DeviceAllocatorStats allocator_stats() {
  std::lock_guard<std::mutex> lock(pool().mutex);
  return pool().stats;
}

void empty_cache() {
  Pool& p = pool();
  std::lock_guard<std::mutex> lock(p.mutex);
  for (auto& [cls, blocks] : p.free_blocks)
    for (void* ptr : blocks) cudaFree(ptr);
  p.free_blocks.clear();
  p.stats.cached_bytes = 0;
}

}  // namespace vigt::cuda
