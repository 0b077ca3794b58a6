// The caching pool: aligned, reuses freed blocks, counts current and peak bytes.
#include <doctest/doctest.h>

#include <cstdint>

#include "tensor/allocator.h"
#include "tensor/tensor.h"

using namespace vigt;

TEST_CASE("allocator/alignment and size classes") {
  auto& a = CpuAllocator::instance();
  for (size_t n : {1, 63, 64, 100, 1000, 4097, 1 << 20}) {
    void* p = a.allocate(n);
    CHECK(reinterpret_cast<uintptr_t>(p) % CpuAllocator::kAlignment == 0);
    CHECK(CpuAllocator::size_class(n) >= n);
    CHECK(double(CpuAllocator::size_class(n)) <= std::max(1.25 * double(n), 64.0 * ((n + 63) / 64)));
    a.deallocate(p, n);
  }
}

TEST_CASE("allocator/reuses freed blocks and tracks peak") {
  auto& a = CpuAllocator::instance();
  a.empty_cache();
  a.reset_peak();
  const AllocatorStats s0 = a.stats();
  void* p = nullptr;
  {
    Tensor t = empty({1000, 1000});  // 4 MB
    p = t.raw_data();
    const AllocatorStats s1 = a.stats();
    CHECK(s1.current_bytes >= s0.current_bytes + 4000000);
    CHECK(s1.peak_bytes >= s1.current_bytes);
  }
  const AllocatorStats s2 = a.stats();
  CHECK(s2.current_bytes == s0.current_bytes);
  CHECK(s2.cached_bytes >= 4000000);
  Tensor again = empty({1000, 1000});
  CHECK(again.raw_data() == p);  // same block handed out again, already faulted in
  CHECK(a.stats().pool_hits > s0.pool_hits);
  const size_t peak = a.stats().peak_bytes;
  CHECK(peak >= s0.current_bytes + 4000000);
}
