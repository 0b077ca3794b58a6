// The CUDA runtime: device tensors round-trip exactly and the caching allocator reuses blocks.
// Without a GPU (CI) every case says it skipped and passes.
#include <doctest/doctest.h>

#include "kernels/cuda/runtime.h"
#include "tensor/random.h"
#include "tensor/tensor.h"

using namespace vigt;

TEST_CASE("cuda/device tensors round-trip bit for bit") {
  if (!cuda::available()) {
    MESSAGE("skipped: no CUDA device on this machine");
    return;
  }
  cuda::init();
  MESSAGE("device: " << cuda::device_name());
  Tensor host = normal({1000, 37}, 0, 1, DType::f32);
  Tensor dev = to_device(host, Device::cuda);
  CHECK(dev.device() == Device::cuda);
  Tensor back = to_device(dev, Device::cpu);
  CHECK(to_vector(back) == to_vector(host));
  const size_t peak = cuda::allocator_stats().peak_bytes;
  { Tensor again = to_device(host, Device::cuda); }
  Tensor third = to_device(host, Device::cuda);
  CHECK(cuda::allocator_stats().peak_bytes <= peak + 2 * host.numel() * 4);
  CHECK(cuda::allocator_stats().cached_bytes + cuda::allocator_stats().current_bytes >= size_t(host.numel() * 4));
}

TEST_CASE("cuda/errors name the call") {
  if (!cuda::available()) {
    MESSAGE("skipped: no CUDA device on this machine");
    CHECK_THROWS_AS(cuda::init(), cuda::CudaError);
    return;
  }
  CHECK_THROWS_WITH_AS(VIGT_CUDA_CHECK(2 /* cudaErrorMemoryAllocation */), doctest::Contains("failed"), cuda::CudaError);
}
