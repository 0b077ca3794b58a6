#pragma once
// Block sizes of the packed GEMM, one row per ISA (BLIS keeps one such table per architecture in
// config/<arch>/bli_cntx_init_<arch>.c).
//
// MR x NR is the register tile of the microkernel and is fixed by its code. The cache blocks, for the
// loop order JC -> PC -> IC -> JR -> IR, on Zen 5 (L1d 48 KiB, L2 1 MiB per core, L3 32 MiB shared):
//   KC: how much of k one pass over C covers. Each pass reads and writes every C tile once, so a larger
//       KC means fewer C round trips; measured at 1024^3 (bench/NOTES.md) KC 256 -> 1024 gains 10-14 %.
//       BLIS would keep the KC x NR B micropanel in L1 (KC 256 = 32 KiB); at KC = 1024 it is 128 KiB
//       and lives in L2, which is fine here: the kernel needs 128 B of B per 12-cycle k step, a small
//       fraction of the L2 -> L1 bandwidth (64 B/cycle).
//   MC: the packed A block MC x KC stays in L2 next to that micropanel (avx512: 120 x 1024 x 4 B =
//       480 KiB + 128 KiB).
//   NC: the packed B panel KC x NC lives in L3, shared by the threads (avx512: 1024 x 1536 x 4 B = 6 MiB).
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
GemmBlockSizes dgemm_block_sizes();          // portable 4 x 4 kernel
GemmBlockSizes dgemm_block_sizes(Isa isa);   // the kernel dgemm uses for `isa`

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
