// The per-ISA block size tables (see gemm_block_sizes.h for how each number was chosen).
#include "kernels/cpu/gemm_block_sizes.h"

#include <stdexcept>

namespace vigt::cpu {
namespace {

struct Override {
  bool active = false;
  int64_t kc = 0, mc = 0, nc = 0;
};
Override& override_state() {
  static Override state;
  return state;
}

int64_t round_up(int64_t x, int64_t to) { return (x + to - 1) / to * to; }

GemmBlockSizes apply_override(GemmBlockSizes bs) {
  const Override& o = override_state();
  if (!o.active) return bs;
  bs.kc = o.kc;
  bs.mc = round_up(o.mc, bs.mr);
  bs.nc = round_up(o.nc, bs.nr);
  return bs;
}

}  // namespace

GemmBlockSizes sgemm_block_sizes(Isa isa) {
  switch (isa) {
    //                                      mr  nr   kc   mc    nc
    case Isa::avx512: return apply_override({12, 32, 1024, 120, 1536});
    case Isa::avx2: return apply_override({6, 16, 256, 168, 4080});
    case Isa::scalar: return sgemm_portable_block_sizes();
  }
  throw std::invalid_argument("kernels/cpu/gemm_block_sizes.cpp: unknown ISA");
}

// 4 x 8 floats in SSE2 registers: B micropanel 256 x 8 x 4 B = 8 KiB in L1, A block 192 x 256 x 4 B in L2.
GemmBlockSizes sgemm_portable_block_sizes() { return apply_override({4, 8, 256, 192, 4096}); }
// 4 x 4 doubles: B micropanel 256 x 4 x 8 B = 8 KiB, A block 128 x 256 x 8 B = 256 KiB.
GemmBlockSizes dgemm_block_sizes() { return apply_override({4, 4, 256, 128, 4096}); }

// AVX-512 12 x 16 doubles: same byte footprints as the float table (KC halved: 512 x 16 x 8 B = 64 KiB
// B micropanel, A block 120 x 512 x 8 B = 480 KiB in L2).
GemmBlockSizes dgemm_block_sizes(Isa isa) {
  if (isa == Isa::avx512) return apply_override({12, 16, 512, 120, 1536});
  return dgemm_block_sizes();
}

GemmBlockSizeOverride::GemmBlockSizeOverride(int64_t kc, int64_t mc, int64_t nc) {
  if (kc < 1 || mc < 1 || nc < 1)
    throw std::invalid_argument("kernels/cpu/gemm_block_sizes.cpp: GemmBlockSizeOverride needs positive sizes");
  override_state() = {true, kc, mc, nc};
}
GemmBlockSizeOverride::~GemmBlockSizeOverride() { override_state() = {}; }

}  // namespace vigt::cpu
