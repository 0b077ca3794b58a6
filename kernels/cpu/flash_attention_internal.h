#pragma once
// Internal pieces of the fused attention (flash_attention.cpp drives, the per-ISA files supply the
// tile primitives). Not part of the public API in flash_attention.h.
#include <cstdint>

namespace vigt::cpu::flash_detail {

// The three tile primitives one ISA provides. Every one computes each output element with one fixed
// sequence of operations that depends only on the element's own inputs (no dependence on where the
// tile grid put it), which keeps results independent of the thread split.
template <typename T>
struct TileOps {
  // C[m, n] = (accumulate ? C : 0) + sum_{p < k} A(i, p) * B(p, j), one FMA chain per element in p order.
  //   A(i, p) = a[i*rs_a + p*cs_a] (any strides: row-major rs_a = lda, cs_a = 1; transposed rs_a = 1),
  //   B(p, j) = b[p*ldb + j] (rows contiguous), C(i, j) = c[i*ldc + j].
  void (*gemm)(int64_t m, int64_t n, int64_t k, const T* a, int64_t rs_a, int64_t cs_a, const T* b, int64_t ldb, T* c,
               int64_t ldc, bool accumulate);
  // One online-softmax step of the forward on a score tile:
  //   s [rows, cols] (row stride lds >= cols rounded up to 16): raw scores q.k in; P = exp(scale*s - m_new) out,
  //     0 for padded keys and in the columns [cols, round16(cols)) (which it may write);
  //   pad: cols bytes, nonzero = padded key (null: none);
  //   row_max [rows] (T, -inf initially), row_sum [rows] (double, 0 initially): the running m and l;
  //   out [rows, dv] (row stride ld_out): the partial output, rescaled by exp(m_old - m_new) where m grows.
  // A row with no valid key so far keeps m = -inf, l = 0 and gets P = 0.
  void (*softmax_step)(int64_t rows, int64_t cols, T* s, int64_t lds, const uint8_t* pad, T scale, T* row_max,
                       double* row_sum, T* out, int64_t ld_out, int64_t dv);
  // The backward's elementwise part on a tile: s [rows, cols] raw scores in, P = exp(scale*s - lse_i) out
  // (0 where padded); dp [rows, cols] (row stride lddp) dO.V in, dS * scale = P * (dP - di_i) * scale out.
  // Columns [cols, round16(cols)) of both get 0. lse [rows], di [rows]: per-row LSE and rowsum(dO * O).
  // Packs rows [0, lk) of x (row stride rs, width w, contiguous) transposed, in blocks of `block` keys:
  // dst[jb*w*block + c*block + j] = x[(jb*block + j)*rs + c]. Columns of a partial last block past lk up
  // to the next multiple of 16 are zero; the rest of it is never read.
  void (*pack_transposed)(const T* x, int64_t rs, int64_t lk, int64_t w, T* dst, int64_t block);
  void (*softmax_grad)(int64_t rows, int64_t cols, T* s, int64_t lds, T* dp, int64_t lddp, const uint8_t* pad, T scale,
                       const T* lse, const T* di);
};

// AVX-512 float primitives (flash_attention_avx512.cpp); only called when active_isa() is avx512.
TileOps<float> tile_ops_avx512();

}  // namespace vigt::cpu::flash_detail
