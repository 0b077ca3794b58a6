#include "tensor/storage.h"

#include <stdexcept>

#include "tensor/allocator.h"

namespace vigt {

namespace {
DeviceAllocatorHooks& cuda_hooks() {
  static DeviceAllocatorHooks hooks;
  return hooks;
}
}  // namespace

void register_cuda_allocator(DeviceAllocatorHooks hooks) { cuda_hooks() = std::move(hooks); }

const DeviceAllocatorHooks* cuda_allocator() {
  return cuda_hooks().allocate ? &cuda_hooks() : nullptr;
}

std::shared_ptr<Storage> Storage::allocate(size_t nbytes, Device device) {
  if (device == Device::cpu) {
    void* p = CpuAllocator::instance().allocate(nbytes);
    return std::make_shared<Storage>(p, nbytes, device,
                                     [](void* d, size_t n) { CpuAllocator::instance().deallocate(d, n); });
  }
  const DeviceAllocatorHooks* hooks = cuda_allocator();
  if (!hooks) throw std::runtime_error("cuda tensor requested, but this build has no CUDA backend (VIGT_CUDA=OFF or no GPU)");
  void* p = hooks->allocate(nbytes);
  auto free_fn = hooks->deallocate;
  return std::make_shared<Storage>(p, nbytes, device, [free_fn](void* d, size_t n) { free_fn(d, n); });
}

std::shared_ptr<Storage> Storage::wrap(void* data, size_t nbytes, Device device, Deleter deleter) {
  return std::make_shared<Storage>(data, nbytes, device, std::move(deleter));
}

Storage::~Storage() {
  if (deleter_) deleter_(data_, nbytes_);
}

}  // namespace vigt
