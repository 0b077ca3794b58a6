#pragma once
// Block sizes of the packed GEMM, one row per ISA (BLIS keeps one such table per architecture in
// config/<arch>/bli_cntx_init_<arch>.c).
//
// MR x NR is the register tile of the microkernel and is fixed by its code. The cache blocks follow
// BLIS's rules for the loop order JC -> PC -> IC -> JR -> IR, on Zen 5 (L1d 48 KiB, L2 1 MiB per core,
// L3 32 MiB shared):
//   KC: the packed B micropanel KC x NR stays in L1 while the IR loop streams A micropanels past it
//       (avx512: 256 x 32 x 4 B = 32 KiB, leaving 16 KiB for the 12 KiB A micropanel and C lines).
//   MC: the packed A block MC x KC stays in L2 (avx512: 480 x 256 x 4 B = 480 KiB, half of L2).
//   NC: the packed B panel KC x NC lives in L3, shared by the threads (avx512: 256 x 3072 x 4 B = 3 MiB).
// MC is a multiple of MR and NC a multiple of NR, so the threads' tiles line up with one global grid.
#include <cstdint>

#include "kernels/cpu/cpu_features.h"

namespace vigt::cpu {

struct GemmBlockSizes {
  int mr = 0;  // microkernel rows
  int nr = 0;  // microkernel columns
  int64_t kc = 0, mc = 0, nc = 0;
};

// The float table: simd variant for `isa` (Isa::scalar gives the portable microkernel's sizes).
GemmBlockSizes sgemm_block_sizes(Isa isa);
// The portable (packed variant) microkernel's sizes for float and for double.
GemmBlockSizes sgemm_portable_block_sizes();
GemmBlockSizes dgemm_block_sizes();

// Tests only: replaces KC, MC and NC of every table while alive, so that small matrices cross every
// block boundary (MR and NR stay those of the kernels). Not thread-safe; never used by the library.
class GemmBlockSizeOverride {
 public:
  GemmBlockSizeOverride(int64_t kc, int64_t mc, int64_t nc);
  ~GemmBlockSizeOverride();
  GemmBlockSizeOverride(const GemmBlockSizeOverride&) = delete;
  GemmBlockSizeOverride& operator=(const GemmBlockSizeOverride&) = delete;
};

}  // namespace vigt::cpu
