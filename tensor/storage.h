#pragma once
// Storage: one block of memory shared by a tensor and all its views.
//
// The version counter lives here, not in the tensor, because an in-place write through any view
// changes what every other view sees; autograd compares it with the version recorded when a tensor
// was saved for backward (see autograd/saved_tensor.h).
#include <atomic>
#include <cstddef>
#include <cstdint>
#include <functional>
#include <memory>

#include "tensor/dtype.h"

namespace vigt {

class Storage {
 public:
  using Deleter = std::function<void(void* data, size_t nbytes)>;

  // Allocates nbytes on `device` (CPU: the caching pool; CUDA: the backend's registered allocator).
  static std::shared_ptr<Storage> allocate(size_t nbytes, Device device);
  // Wraps memory someone else owns (a memory-mapped file, a CUDA buffer); `deleter` frees it.
  static std::shared_ptr<Storage> wrap(void* data, size_t nbytes, Device device, Deleter deleter);

  Storage(void* data, size_t nbytes, Device device, Deleter deleter)
      : data_(data), nbytes_(nbytes), device_(device), deleter_(std::move(deleter)) {}
  ~Storage();
  Storage(const Storage&) = delete;
  Storage& operator=(const Storage&) = delete;

  void* data() const { return data_; }
  size_t nbytes() const { return nbytes_; }
  Device device() const { return device_; }

  uint64_t version() const { return version_.load(std::memory_order_relaxed); }
  void bump_version() { version_.fetch_add(1, std::memory_order_relaxed); }

 private:
  void* data_;
  size_t nbytes_;
  Device device_;
  Deleter deleter_;
  std::atomic<uint64_t> version_{0};
};

// The CUDA backend registers its allocator here at start-up, so the tensor layer can make device
// storage without depending on the CUDA runtime.
struct DeviceAllocatorHooks {
  std::function<void*(size_t)> allocate;
  std::function<void(void*, size_t)> deallocate;
  // Copies nbytes between any two devices: dst_device/src_device tell the direction.
  std::function<void(void* dst, Device dst_device, const void* src, Device src_device, size_t nbytes)> copy;
};
void register_cuda_allocator(DeviceAllocatorHooks hooks);
const DeviceAllocatorHooks* cuda_allocator();  // nullptr when no CUDA backend is linked

}  // namespace vigt
