// AVX-512 pieces of the float GEMM: the 12 x 32 packed microkernel and the no-pack path.
// Built with -mavx512f -mavx512bw -mavx512vl -mavx512dq -mfma (kernels/cpu/CMakeLists.txt) and only
// called when active_isa() is avx512.
//
// Why 12 x 32: 24 zmm accumulators (of 32 registers) + 2 B vectors + 1 broadcast. Per k step the tile
// does 24 FMAs = 12 cycles on Zen 5's two 512-bit FMA pipes, against 2 vector loads + 12 broadcasts
// (14 loads, under 2 per cycle), and 24 independent chains hide the 4-cycle FMA latency (8 needed).
// GCC 12 flags its own shuffle intrinsics (they start from an undefined vector) as (maybe-)uninitialized
// when inlined into transpose16: a known false positive, silenced for this file only (as in
// flash_attention_avx512.cpp).
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#pragma GCC diagnostic ignored "-Wuninitialized"
#include <immintrin.h>

#include <algorithm>

#include "kernels/cpu/gemm_internal.h"
#include "kernels/cpu/simd_avx512.h"

namespace vigt::cpu::gemm_detail {

using avx512::lane_mask;
using avx512::transpose16;

namespace {

constexpr int kMR = 12;
constexpr int kNR = 32;

// C rows [0, rows) = alpha * acc + beta * C, masked to the valid columns. Full-width vectors use plain
// loads and stores (masked stores are slower on Zen); the arithmetic is the same for full and edge tiles,
// so an element's rounding never depends on its position in the grid.
// masks[v]: the valid lanes of vector v (columns 16v .. 16v + 15 of the tile).
template <int MR, int NV>
__attribute__((always_inline)) inline void store_tile(__m512 (&acc)[MR][NV], float alpha, float beta, float* c, int64_t ldc, int rows,
                       const __mmask16 (&masks)[NV], const float* bias = nullptr) {
  const __m512 va = _mm512_set1_ps(alpha), vb = _mm512_set1_ps(beta);
  bool full = true;
  for (int v = 0; v < NV; ++v) full = full && masks[v] == 0xFFFF;
  if (bias) {
    // The linear layer's bias, added after alpha/beta (the same rounding as a bias copied into C and
    // accumulated with beta = 1). Loaded once per tile, masked to the valid columns.
    __m512 bv[NV];
#pragma GCC unroll 4
    for (int v = 0; v < NV; ++v) bv[v] = _mm512_maskz_loadu_ps(masks[v], bias + 16 * v);
#pragma GCC unroll 12
    for (int i = 0; i < MR; ++i) {
      if (i >= rows) break;
#pragma GCC unroll 4
      for (int v = 0; v < NV; ++v) {
        float* p = c + i * ldc + 16 * v;
        const __m512 scaled = _mm512_mul_ps(va, acc[i][v]);
        if (full) {
          const __m512 out = beta == 0.0f ? scaled : _mm512_fmadd_ps(vb, _mm512_loadu_ps(p), scaled);
          _mm512_storeu_ps(p, _mm512_add_ps(out, bv[v]));
        } else {
          const __m512 out = beta == 0.0f ? scaled : _mm512_fmadd_ps(vb, _mm512_maskz_loadu_ps(masks[v], p), scaled);
          _mm512_mask_storeu_ps(p, masks[v], _mm512_add_ps(out, bv[v]));
        }
      }
    }
  } else if (full && beta == 0.0f) {
#pragma GCC unroll 12
    for (int i = 0; i < MR; ++i) {
      if (i >= rows) break;
#pragma GCC unroll 4
      for (int v = 0; v < NV; ++v) _mm512_storeu_ps(c + i * ldc + 16 * v, _mm512_mul_ps(va, acc[i][v]));
    }
  } else if (full) {
#pragma GCC unroll 12
    for (int i = 0; i < MR; ++i) {
      if (i >= rows) break;
#pragma GCC unroll 4
      for (int v = 0; v < NV; ++v) {
        float* p = c + i * ldc + 16 * v;
        _mm512_storeu_ps(p, _mm512_fmadd_ps(vb, _mm512_loadu_ps(p), _mm512_mul_ps(va, acc[i][v])));
      }
    }
  } else {
    // Unrolled with constant indices like the branches above: a runtime index into acc would force
    // GCC to keep acc in memory, and it then stores every accumulator in every k iteration.
#pragma GCC unroll 12
    for (int i = 0; i < MR; ++i) {
      if (i >= rows) break;
#pragma GCC unroll 4
      for (int v = 0; v < NV; ++v) {
        float* p = c + i * ldc + 16 * v;
        const __m512 scaled = _mm512_mul_ps(va, acc[i][v]);
        const __m512 out = beta == 0.0f ? scaled : _mm512_fmadd_ps(vb, _mm512_maskz_loadu_ps(masks[v], p), scaled);
        _mm512_mask_storeu_ps(p, masks[v], out);
      }
    }
  }
}

}  // namespace

// Packed 12 x 32 microkernel; arguments as MicroKernel in gemm_internal.h (a: k x 12, b: k x 32).
void sgemm_ukernel_avx512(int64_t k, const float* a, const float* b, float alpha, float beta, float* c,
                          int64_t ldc, int m_valid, int n_valid, const float* bias) {
  // The C tile (24 lines, often in L3 or DRAM) is touched only after the k loop. Fetching it into L1
  // at the start does not work: the A micropanel streaming through L1 evicts it again before the end.
  // So: into L2 now, into L1 kCTail steps before the end.
  constexpr int64_t kCTail = 24;
  constexpr int64_t kBAhead = 16;
  for (int i = 0; i < m_valid; ++i) {
    _mm_prefetch(reinterpret_cast<const char*>(c + i * ldc), _MM_HINT_T1);
    _mm_prefetch(reinterpret_cast<const char*>(c + i * ldc + 16), _MM_HINT_T1);
  }
  __m512 acc[kMR][2];
#pragma GCC unroll 12
  for (int i = 0; i < kMR; ++i) acc[i][0] = acc[i][1] = _mm512_setzero_ps();
  auto step = [&](int64_t p) {
    // The B micropanel (k x 32, 128 KiB at KC = 1024) is re-read from L2 by every A micropanel, two lines
    // a step; L1's own prefetchers do not run that far ahead (+3 % at 1024^3 here, bench/NOTES.md session 14).
    _mm_prefetch(reinterpret_cast<const char*>(b + (p + kBAhead) * kNR), _MM_HINT_T0);
    _mm_prefetch(reinterpret_cast<const char*>(b + (p + kBAhead) * kNR + 16), _MM_HINT_T0);
    const __m512 b0 = _mm512_load_ps(b + p * kNR);
    const __m512 b1 = _mm512_load_ps(b + p * kNR + 16);
#pragma GCC unroll 12
    for (int i = 0; i < kMR; ++i) {
      const __m512 ai = _mm512_set1_ps(a[p * kMR + i]);
      acc[i][0] = _mm512_fmadd_ps(ai, b0, acc[i][0]);
      acc[i][1] = _mm512_fmadd_ps(ai, b1, acc[i][1]);
    }
  };
  const int64_t k_main = std::max<int64_t>(0, k - kCTail);
  for (int64_t p = 0; p < k_main; ++p) step(p);
  for (int i = 0; i < m_valid; ++i) {
    _mm_prefetch(reinterpret_cast<const char*>(c + i * ldc), _MM_HINT_T0);
    _mm_prefetch(reinterpret_cast<const char*>(c + i * ldc + 16), _MM_HINT_T0);
  }
  for (int64_t p = k_main; p < k; ++p) step(p);
  const __mmask16 masks[2] = {lane_mask(n_valid), lane_mask(n_valid - 16)};
  store_tile<kMR, 2>(acc, alpha, beta, c, ldc, m_valid, masks, bias);
}

// Double-precision 12 x 16 packed microkernel (8 doubles per zmm; same register budget and reasoning as
// the float one). a: k x 12, b: k x 16; arguments as MicroKernel in gemm_internal.h. Edge tiles use
// masked stores; full tiles plain ones.
void dgemm_ukernel_avx512(int64_t k, const double* a, const double* b, double alpha, double beta, double* c,
                          int64_t ldc, int m_valid, int n_valid, const double* bias) {
  constexpr int kRows = 12, kCols = 16;
  for (int i = 0; i < m_valid; ++i) {
    _mm_prefetch(reinterpret_cast<const char*>(c + i * ldc), _MM_HINT_T1);
    _mm_prefetch(reinterpret_cast<const char*>(c + i * ldc + 8), _MM_HINT_T1);
  }
  __m512d acc[kRows][2];
#pragma GCC unroll 12
  for (int i = 0; i < kRows; ++i) acc[i][0] = acc[i][1] = _mm512_setzero_pd();
  for (int64_t p = 0; p < k; ++p) {
    const __m512d b0 = _mm512_load_pd(b + p * kCols);
    const __m512d b1 = _mm512_load_pd(b + p * kCols + 8);
#pragma GCC unroll 12
    for (int i = 0; i < kRows; ++i) {
      const __m512d ai = _mm512_set1_pd(a[p * kRows + i]);
      acc[i][0] = _mm512_fmadd_pd(ai, b0, acc[i][0]);
      acc[i][1] = _mm512_fmadd_pd(ai, b1, acc[i][1]);
    }
  }
  const __m512d va = _mm512_set1_pd(alpha), vb = _mm512_set1_pd(beta);
  const __mmask8 masks[2] = {
      __mmask8(n_valid >= 8 ? 0xFF : (1u << std::max(0, n_valid)) - 1u),
      __mmask8(n_valid >= 16 ? 0xFF : n_valid <= 8 ? 0u : (1u << (n_valid - 8)) - 1u)};
#pragma GCC unroll 12
  for (int i = 0; i < kRows; ++i) {
    if (i >= m_valid) break;
#pragma GCC unroll 2
    for (int v = 0; v < 2; ++v) {
      double* p = c + i * ldc + 8 * v;
      const __m512d scaled = _mm512_mul_pd(va, acc[i][v]);
      const __m512d bv = bias ? _mm512_maskz_loadu_pd(masks[v], bias + 8 * v) : _mm512_setzero_pd();
      if (masks[v] == 0xFF) {
        const __m512d out = beta == 0.0 ? scaled : _mm512_fmadd_pd(vb, _mm512_loadu_pd(p), scaled);
        _mm512_storeu_pd(p, bias ? _mm512_add_pd(out, bv) : out);
      } else {
        const __m512d out = beta == 0.0 ? scaled : _mm512_fmadd_pd(vb, _mm512_maskz_loadu_pd(masks[v], p), scaled);
        _mm512_mask_storeu_pd(p, masks[v], bias ? _mm512_add_pd(out, bv) : out);
      }
    }
  }
}

// ---------------------------------------------------------------------------------------------
// Packing. The transposing cases (A stored m x k, B stored n x k) read 16 source rows x 16 k as 16
// vectors and transpose them in registers (3 shuffle stages, 64 shuffles per 256 floats) instead of
// gathering one float at a time; the contiguous cases are masked vector copies.
namespace {

// dst[p*stride + i] = src[i*ld + p] for i < rows (<= 16), p < kc, with lanes rows..15 zero. Every store
// is a full 16-lane vector (masked stores are slow on Zen): with stride 12 (an A micropanel) each store
// spills 4 lanes into the next k's slot, which the next store overwrites, so the last one writes 4 floats
// past the panel - into the next panel, packed later, or into the buffer's slack (kPackSlack).
void pack_transposed(const float* src, int64_t ld, int rows, int64_t kc, float* dst, int64_t stride) {
  for (int64_t p0 = 0; p0 < kc; p0 += 16) {
    const int kv = int(std::min<int64_t>(16, kc - p0));
    const __mmask16 lm = lane_mask(kv);
    __m512 r[16];
#pragma GCC unroll 16
    for (int i = 0; i < 16; ++i) r[i] = i < rows ? _mm512_maskz_loadu_ps(lm, src + i * ld + p0) : _mm512_setzero_ps();
    transpose16(r);
    if (kv == 16) {
#pragma GCC unroll 16
      for (int j = 0; j < 16; ++j) _mm512_storeu_ps(dst + (p0 + j) * stride, r[j]);
    } else {
      for (int j = 0; j < kv; ++j) _mm512_storeu_ps(dst + (p0 + j) * stride, r[j]);
    }
  }
}

}  // namespace

// A micropanel (12 rows) for the 12 x 32 kernel; arguments as PackPanel in gemm_internal.h. Writes up to
// 4 floats past the panel (see pack_transposed).
void sgemm_pack_a_avx512(const GemmArgs<float>& g, int64_t i0, int64_t mv, int64_t p0, int64_t kc, float* dst) {
  if (g.cs_a == 1) {  // A stored m x k: transpose 12 rows x 16 k at a time
    pack_transposed(g.a + i0 * g.rs_a + p0, g.rs_a, int(mv), kc, dst, kMR);
    return;
  }
  // A stored k x m (rs_a == 1): each k gives 12 consecutive floats. (Strides come from gemm.h's
  // transposes, so one of rs_a, cs_a is always 1.)
  const __mmask16 lm = lane_mask(int(mv));
  const float* src = g.a + i0 * g.rs_a + p0 * g.cs_a;
  for (int64_t p = 0; p < kc; ++p) _mm512_storeu_ps(dst + p * kMR, _mm512_maskz_loadu_ps(lm, src + p * g.cs_a));
}

// B micropanel (32 columns); arguments as PackPanel in gemm_internal.h.
void sgemm_pack_b_avx512(const GemmArgs<float>& g, int64_t j0, int64_t nv, int64_t p0, int64_t kc, float* dst) {
  if (g.cs_b == 1) {  // B stored k x n: each k gives 32 consecutive floats
    const __mmask16 m0 = lane_mask(int(nv)), m1 = lane_mask(int(nv) - 16);
    const float* src = g.b + p0 * g.rs_b + j0;
    for (int64_t p = 0; p < kc; ++p) {
      _mm512_store_ps(dst + p * kNR, _mm512_maskz_loadu_ps(m0, src + p * g.rs_b));
      _mm512_store_ps(dst + p * kNR + 16, _mm512_maskz_loadu_ps(m1, src + p * g.rs_b + 16));
    }
    return;
  }
  // B stored n x k (rs_b == 1): two 16-column halves, each a transpose of 16 stored rows. The first
  // half's spill-free stores (stride 32 >= 16) need no slack.
  const float* src = g.b + p0 * g.rs_b + j0 * g.cs_b;
  pack_transposed(src, g.cs_b, int(std::min<int64_t>(16, nv)), kc, dst, kNR);
  pack_transposed(src + 16 * g.cs_b, g.cs_b, int(std::max<int64_t>(0, nv - 16)), kc, dst + 16, kNR);
}

// ---------------------------------------------------------------------------------------------
// No-pack path: for small and skinny products (decoder widths 16-64, per-head attention, 64^3 batches)
// packing costs as much as the math. A is read in place (broadcasts through its strides), B rows are
// read with vector loads, one register tile over the whole k (k <= kDirectMaxK, so the strip of B stays
// in L1/L2 while the row tiles pass over it). Each element of C is one FMA chain over p = 0 .. k-1, so
// the tile shape (and the thread split) never changes a result.
//
// Two tile shapes, both 24 accumulators: 6 x 64 for n > 32 and m >= 48, else 12 x 32. Per k step the
// 6 x 64 tile loads 4 B vectors + 6 broadcasts (10 loads per 24 FMAs, against 14 for 12 x 32) and reads
// each B row whole (256 contiguous bytes at n = 64), which the prefetchers stream better than the
// 12 x 32 tile's two half rows. 96 batched 64^3 products (bench/NOTES.md, session 15): 116 -> 136 GFLOP/s.
namespace {

constexpr int kWideRows = 6;   // rows of the 6 x 64 tile
constexpr int kWideCols = 64;
constexpr int64_t kWideMinRows = 48;

// Where the tile's B rows are: columns [0, 32) of row p at lo + p*ldb, columns [32, 64) at hi + p*ldb
// (B in place: hi = lo + 32; B packed: the next 32-column panel).
struct DirectB {
  const float* lo;
  const float* hi;
  int64_t ldb;
};

// ROWS x (16*NV) tile at C(i0, j0), NV in 1..4; vectors 0 .. NV-2 are full, the last one has `last`
// valid lanes. A_CONTIG_K: op(A) rows are contiguous in k (cs_a == 1); otherwise columns are
// (rs_a == 1) or general strides.
// next: up to k lines of g.prefetch_next this tile fetches into L2, one per k step (null: none).
template <int ROWS, int NV, bool A_CONTIG_K>
void direct_tile(const GemmArgs<float>& g, int64_t i0, int64_t j0, DirectB bsrc, __mmask16 last, const char* next,
                 int64_t next_lines) {
  __m512 acc[ROWS][NV];
#pragma GCC unroll 12
  for (int i = 0; i < ROWS; ++i) {
#pragma GCC unroll 4
    for (int v = 0; v < NV; ++v) acc[i][v] = _mm512_setzero_ps();
  }
  // Everything the loop needs in locals, and one explicit statement per accumulator: otherwise GCC
  // keeps acc in memory and stores all of it every iteration.
  const float* a = g.a + i0 * g.rs_a;
  const float* lo = bsrc.lo;
  const float* hi = bsrc.hi;
  const int64_t rs_a = g.rs_a, cs_a = g.cs_a, k = g.k, ldb = bsrc.ldb;
  // Only the last vector can be partial: the others load unmasked (a masked load costs this loop ~3 %).
  auto load = [last](int v, const float* src) {
    return v == NV - 1 ? _mm512_maskz_loadu_ps(last, src) : _mm512_loadu_ps(src);
  };
  // The tile's C lines are fetched into L1 while the k loop runs, one line per k step: batches of
  // small products (96 x 64^3, 4.7 MB, outside L2) otherwise stall on C's write misses at the store
  // (Zen 5: +5 %), but all ROWS x NV lines at once fill the core's miss buffers ahead of the A and B
  // loads (Intel Xeon here: 8 % slower than no prefetch at all; one a step: 5 % faster than none).
  // A read prefetch (prefetcht0): that is what was measured - GCC compiled the _m_prefetchw this
  // once called to prefetcht0 without -mprfchw, and clang does not declare it without that flag.
  float* const c_tile = g.c + i0 * g.ldc + j0;
  const int64_t c_lines = std::min<int64_t>(k, ROWS * NV);
  for (int64_t p = 0; p < k; ++p) {
    if (p < c_lines) _mm_prefetch(reinterpret_cast<const char*>(c_tile + (p / NV) * g.ldc + 16 * (p % NV)), _MM_HINT_T0);
    if (p < next_lines) _mm_prefetch(next + 64 * p, _MM_HINT_T1);
    const __m512 b0 = load(0, lo);
    const __m512 b1 = NV > 1 ? load(1, lo + 16) : b0;
    const __m512 b2 = NV > 2 ? load(2, hi) : b0;
    const __m512 b3 = NV > 3 ? load(3, hi + 16) : b0;
#pragma GCC unroll 12
    for (int i = 0; i < ROWS; ++i) {
      const __m512 ai = _mm512_set1_ps(A_CONTIG_K ? a[i * rs_a + p] : a[i * rs_a + p * cs_a]);
      acc[i][0] = _mm512_fmadd_ps(ai, b0, acc[i][0]);
      if constexpr (NV > 1) acc[i][1] = _mm512_fmadd_ps(ai, b1, acc[i][1]);
      if constexpr (NV > 2) acc[i][2] = _mm512_fmadd_ps(ai, b2, acc[i][2]);
      if constexpr (NV > 3) acc[i][3] = _mm512_fmadd_ps(ai, b3, acc[i][3]);
    }
    lo += ldb;
    hi += ldb;
  }
  __mmask16 masks[NV];
  for (int v = 0; v < NV; ++v) masks[v] = v == NV - 1 ? last : __mmask16(0xFFFF);
  store_tile<ROWS, NV>(acc, g.alpha, g.beta, g.c + i0 * g.ldc + j0, g.ldc, ROWS, masks, g.bias ? g.bias + j0 : nullptr);
}

template <int NV, bool A_CONTIG_K>
void direct_rows(const GemmArgs<float>& g, int rows, int64_t i0, int64_t j0, DirectB bsrc, __mmask16 last,
                 const char* next, int64_t next_lines) {
  if constexpr (NV <= 2) {  // up to 12 rows
    switch (rows) {
      case 12: return direct_tile<12, NV, A_CONTIG_K>(g, i0, j0, bsrc, last, next, next_lines);
      case 11: return direct_tile<11, NV, A_CONTIG_K>(g, i0, j0, bsrc, last, next, next_lines);
      case 10: return direct_tile<10, NV, A_CONTIG_K>(g, i0, j0, bsrc, last, next, next_lines);
      case 9: return direct_tile<9, NV, A_CONTIG_K>(g, i0, j0, bsrc, last, next, next_lines);
      case 8: return direct_tile<8, NV, A_CONTIG_K>(g, i0, j0, bsrc, last, next, next_lines);
      case 7: return direct_tile<7, NV, A_CONTIG_K>(g, i0, j0, bsrc, last, next, next_lines);
      default: break;
    }
  }
  switch (rows) {  // up to kWideRows rows
    case 6: return direct_tile<6, NV, A_CONTIG_K>(g, i0, j0, bsrc, last, next, next_lines);
    case 5: return direct_tile<5, NV, A_CONTIG_K>(g, i0, j0, bsrc, last, next, next_lines);
    case 4: return direct_tile<4, NV, A_CONTIG_K>(g, i0, j0, bsrc, last, next, next_lines);
    case 3: return direct_tile<3, NV, A_CONTIG_K>(g, i0, j0, bsrc, last, next, next_lines);
    case 2: return direct_tile<2, NV, A_CONTIG_K>(g, i0, j0, bsrc, last, next, next_lines);
    default: return direct_tile<1, NV, A_CONTIG_K>(g, i0, j0, bsrc, last, next, next_lines);
  }
}

// Row tiles outer, column strips inner: the strip of A (tile rows x k) is read from memory once and then
// from L1 for the remaining strips, while B (k x n, at most kDirectMaxK x ... small here) stays in L1/L2.
template <bool A_CONTIG_K>
void direct_range(const GemmArgs<float>& g, int64_t m_begin, int64_t m_end, const float* b_panels) {
  // The wide tile needs rows to pay: its B strip is re-read once per 6 rows instead of once per 12, and
  // at few rows with many columns B outgrows L1 (32 x 288 x 64: B is 72 KiB), so that re-reading comes
  // from L2 (5 % slower wide there, bench/NOTES.md session 15).
  const bool wide = g.n > kNR && g.m >= kWideMinRows;
  const int64_t tile_rows = wide ? kWideRows : kMR, strip_cols = wide ? kWideCols : kNR;
  // Skinny products (n <= 32) stream A from memory at ~1 byte per 8-16 flops; fetching the next row
  // tile into L2 while this one computes keeps that off the critical path (65536 x 16 x 64: +5 %). With
  // the wide tile the burst of prefetches only competes with B's and C's misses (65536 x 64 x 64 and
  // 96 batched 64^3: 3-4 % slower with it), so it is left out there.
  const bool prefetch_a = A_CONTIG_K && !wide;
  const int64_t lines_per_row = (g.k + 15) / 16;
  // The batch's next B, fetched into L2 while this product computes: the first row tile of every product
  // otherwise waits for its B from L3 (96 batched 64^3: +4 %, bench/NOTES.md session 15).
  const int64_t next_total = g.prefetch_next ? (g.prefetch_next_bytes + 63) / 64 : 0;
  int64_t next_done = 0;
  for (int64_t i0 = m_begin; i0 < m_end; i0 += tile_rows) {
    const int rows = int(std::min<int64_t>(tile_rows, m_end - i0));
    if (prefetch_a && i0 + tile_rows < m_end) {
      const int64_t next_rows = std::min<int64_t>(tile_rows, m_end - i0 - tile_rows);
      for (int64_t i = 0; i < next_rows; ++i) {
        const float* row = g.a + (i0 + tile_rows + i) * g.rs_a;
        for (int64_t l = 0; l < lines_per_row; ++l)
          _mm_prefetch(reinterpret_cast<const char*>(row + 16 * l), _MM_HINT_T1);
      }
    }
    for (int64_t j0 = 0; j0 < g.n; j0 += strip_cols) {
      const int nv = int(std::min<int64_t>(strip_cols, g.n - j0));
      const __mmask16 last = lane_mask(nv - 16 * ((nv - 1) / 16));
      // Panels are 32 columns wide, one after another (k x 32 each), so panel j0 / 32 starts at j0 * k.
      const DirectB bsrc = b_panels ? DirectB{b_panels + j0 * g.k, b_panels + (j0 + kNR) * g.k, kNR}
                                    : DirectB{g.b + j0, g.b + j0 + kNR, g.rs_b};
      // Each tile takes the next k lines of the prefetch hint, so it is spread over the first tiles.
      const int64_t next_lines = std::clamp<int64_t>(next_total - next_done, 0, g.k);
      const char* next = next_lines > 0 ? static_cast<const char*>(g.prefetch_next) + 64 * next_done : nullptr;
      next_done += next_lines;
      switch ((nv + 15) / 16) {
        case 4: direct_rows<4, A_CONTIG_K>(g, rows, i0, j0, bsrc, last, next, next_lines); break;
        case 3: direct_rows<3, A_CONTIG_K>(g, rows, i0, j0, bsrc, last, next, next_lines); break;
        case 2: direct_rows<2, A_CONTIG_K>(g, rows, i0, j0, bsrc, last, next, next_lines); break;
        default: direct_rows<1, A_CONTIG_K>(g, rows, i0, j0, bsrc, last, next, next_lines); break;
      }
    }
  }
}

}  // namespace

void sgemm_direct_avx512(const GemmArgs<float>& g, int64_t m_begin, int64_t m_end, const float* b_panels) {
  if (g.cs_a == 1)
    direct_range<true>(g, m_begin, m_end, b_panels);
  else
    direct_range<false>(g, m_begin, m_end, b_panels);
}

}  // namespace vigt::cpu::gemm_detail
