#pragma once
// The CPU allocator: 64-byte-aligned blocks from a caching pool.
//
// Why a pool: on our machines a freshly mapped page costs ~10 us to fault in (0.4 GB/s), so an
// engine that mallocs a new activation buffer per op spends more time in the kernel's page-fault
// handler than in its GEMMs. Freed blocks go back to a free list keyed by size class and are handed
// out again; the memory stays mapped and warm. Large blocks are madvise'd for transparent huge pages.
#include <cstddef>
#include <cstdint>

namespace vigt {

struct AllocatorStats {
  size_t current_bytes = 0;  // bytes handed out and not yet freed (by size class)
  size_t peak_bytes = 0;     // maximum of current_bytes since start or reset_peak()
  size_t cached_bytes = 0;   // bytes held in the free lists, ready for reuse
  uint64_t allocations = 0;  // calls to allocate()
  uint64_t pool_hits = 0;    // of which served from the free lists
};

class CpuAllocator {
 public:
  static constexpr size_t kAlignment = 64;

  static CpuAllocator& instance();

  void* allocate(size_t nbytes);
  void deallocate(void* ptr, size_t nbytes);

  AllocatorStats stats() const;
  void reset_peak();
  void empty_cache();  // returns every cached block to the system

  // The size class a request is rounded up to: 4 classes per power of two, so at most 25 % slack.
  static size_t size_class(size_t nbytes);

 private:
  CpuAllocator() = default;
  ~CpuAllocator();
  struct Pool;
  Pool* pool();
};

}  // namespace vigt
