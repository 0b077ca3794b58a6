#pragma once
// Internal pieces of the CPU convolution shared by conv.cpp and conv_avx512.cpp (not public API).
//
// The implicit GEMM: conv.cpp's column matrix of one image,
//     col[r][q] = x[c, oy*sh - ph + ki, ox - pw + kj]    (0 outside the image)
//     r = (c*kh + ki)*kw + kj in [0, C*kh*kw),  q = oy*Wo + ox in [0, Ho*Wo),
// is never written out. The packed GEMM driver (gemm_detail::gemm_packed) asks its B-packing routine
// for k x 32 micropanels; the two routines below build them straight from the image, so the column
// matrix only ever exists one cache-resident micropanel at a time. They need unit column strides in
// the image and in the convolution (x.stride(3) == 1, sw == 1): then each 16-pixel vector is one or a
// few masked contiguous loads (masked-off lanes are the zero padding and never fault).
#include <cstdint>

#include "kernels/cpu/gemm_internal.h"

namespace vigt::cpu::conv_detail {

// One image [C, H, W] (row stride row_stride, plane stride plane_stride, column stride 1, elements)
// seen as its column matrix for a conv with kernel kh x kw, row stride sh (column stride 1) and
// padding ph, pw, whose output plane is ho x wo.
struct ImplicitImage {
  const float* base = nullptr;
  int64_t c = 0, h = 0, w = 0;
  int64_t plane_stride = 0, row_stride = 0;
  int64_t kh = 1, kw = 1, sh = 1, ph = 0, pw = 0;
  int64_t ho = 0, wo = 0;
};

// Largest kernel width the packers handle (they keep one lane mask per kernel column); wider kernels
// take conv.cpp's explicit im2col path.
inline constexpr int64_t kImplicitMaxKw = 16;

// PackPanel routines (gemm_internal.h) for the 12 x 32 AVX-512 kernel. g.b is not a matrix here but
// points at an ImplicitImage (the driver hands g.b only to the packer); the other B fields are unused.
//   pack_col_avx512:   B = col,   k x n = (C*kh*kw) x (Ho*Wo): dst[p*32 + j] = col[p0 + p][j0 + j]
//                      (conv2d forward; the input gradient of a stride-1 conv as a conv of grad_out)
//   pack_col_t_avx512: B = col^T, k x n = (Ho*Wo) x (C*kh*kw): dst[p*32 + j] = col[j0 + j][p0 + p]
//                      (the weight gradient grad_out x col^T)
// Lanes j >= nv are zero.
void pack_col_avx512(const gemm_detail::GemmArgs<float>& g, int64_t j0, int64_t nv, int64_t p0, int64_t kc, float* dst);
void pack_col_t_avx512(const gemm_detail::GemmArgs<float>& g, int64_t j0, int64_t nv, int64_t p0, int64_t kc, float* dst);

}  // namespace vigt::cpu::conv_detail
