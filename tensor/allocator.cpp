#include "tensor/allocator.h"

#include <sys/mman.h>

#include <cstdlib>
#include <mutex>
#include <new>
#include <unordered_map>
#include <vector>

namespace vigt {

struct CpuAllocator::Pool {
  std::mutex mutex;
  std::unordered_map<size_t, std::vector<void*>> free_blocks;  // size class -> cached blocks
  AllocatorStats stats;
  // At exit the cached blocks go back to the system (so leak checkers see no lost memory).
  ~Pool() {
    for (auto& [cls, blocks] : free_blocks)
      for (void* ptr : blocks) std::free(ptr);
  }
};

CpuAllocator& CpuAllocator::instance() {
  static CpuAllocator allocator;
  return allocator;
}

CpuAllocator::Pool* CpuAllocator::pool() {
  static Pool pool;
  return &pool;
}

CpuAllocator::~CpuAllocator() = default;

size_t CpuAllocator::size_class(size_t nbytes) {
  if (nbytes <= 256) return (nbytes + kAlignment - 1) / kAlignment * kAlignment;
  // Round up to the next multiple of a quarter of the enclosing power of two.
  size_t pow2 = 1;
  while (pow2 * 2 < nbytes) pow2 *= 2;  // pow2 < nbytes <= 2 * pow2
  const size_t step = pow2 / 4;
  return (nbytes + step - 1) / step * step;
}

void* CpuAllocator::allocate(size_t nbytes) {
  const size_t cls = size_class(nbytes == 0 ? 1 : nbytes);
  Pool& p = *pool();
  {
    std::lock_guard<std::mutex> lock(p.mutex);
    p.stats.allocations++;
    p.stats.current_bytes += cls;
    if (p.stats.current_bytes > p.stats.peak_bytes) p.stats.peak_bytes = p.stats.current_bytes;
    auto it = p.free_blocks.find(cls);
    if (it != p.free_blocks.end() && !it->second.empty()) {
      void* ptr = it->second.back();
      it->second.pop_back();
      p.stats.cached_bytes -= cls;
      p.stats.pool_hits++;
      return ptr;
    }
  }
  void* ptr = std::aligned_alloc(kAlignment, cls);
  if (!ptr) {
    // The cache may hold enough memory: give it back and try once more before failing.
    empty_cache();
    ptr = std::aligned_alloc(kAlignment, cls);
    if (!ptr) {
      std::lock_guard<std::mutex> lock(p.mutex);
      p.stats.current_bytes -= cls;
      throw std::bad_alloc();
    }
  }
  constexpr size_t kHugePage = size_t(2) << 20;
  if (cls >= kHugePage) madvise(ptr, cls, MADV_HUGEPAGE);
  return ptr;
}

void CpuAllocator::deallocate(void* ptr, size_t nbytes) {
  if (!ptr) return;
  const size_t cls = size_class(nbytes == 0 ? 1 : nbytes);
  Pool& p = *pool();
  std::lock_guard<std::mutex> lock(p.mutex);
  p.stats.current_bytes -= cls;
  p.stats.cached_bytes += cls;
  p.free_blocks[cls].push_back(ptr);
}

AllocatorStats CpuAllocator::stats() const {
  Pool& p = *const_cast<CpuAllocator*>(this)->pool();
  std::lock_guard<std::mutex> lock(p.mutex);
  return p.stats;
}

void CpuAllocator::reset_peak() {
  Pool& p = *pool();
  std::lock_guard<std::mutex> lock(p.mutex);
  p.stats.peak_bytes = p.stats.current_bytes;
}

void CpuAllocator::empty_cache() {
  Pool& p = *pool();
  std::lock_guard<std::mutex> lock(p.mutex);
  for (auto& [cls, blocks] : p.free_blocks)
    for (void* ptr : blocks) std::free(ptr);
  p.free_blocks.clear();
  p.stats.cached_bytes = 0;
}

}  // namespace vigt
