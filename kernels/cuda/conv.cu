// Convolutions as im2col / col2im + GEMM; see conv.h. Derivation: docs/derivations/conv2d.md.
//
// Geometry of one "image side" (H, W) and one "column side" (Ho, Wo):
//   col[n][(c, ky, kx)][(oy, ox)] = img[n][c][oy * sh - ph + ky][ox * sw - pw + kx]  (0 outside)
// im2col fills col from img; col2im is its adjoint, img[n][c][y][x] = sum over taps (ky, kx) with
// oy = (y + ph - ky) / sh, ox = (x + pw - kx) / sw exact and in range of col[...][(c, ky, kx)][(oy, ox)].
#include <cuda_bf16.h>

#include <algorithm>

#include "kernels/cuda/conv.h"
#include "kernels/cuda/copy.h"
#include "kernels/cuda/elementwise.h"
#include "kernels/cuda/int_divider.h"
#include "kernels/cuda/launch.cuh"
#include "kernels/cuda/linalg.h"
#include "kernels/cuda/reduce.h"
#include "tensor/view.h"

namespace vigt::cuda {

namespace {

struct ColGeometry {
  int64_t c, h, w, ho, wo, kh, kw, sh, sw, ph, pw;
};

// The conversion on the way into a column buffer: f32 -> bf16 rounds to nearest even (BF16 autocast).
template <typename To, typename From>
__device__ __forceinline__ To convert_to(From v) { return To(v); }
template <>
__device__ __forceinline__ __nv_bfloat16 convert_to<__nv_bfloat16, float>(float v) { return __float2bfloat16_rn(v); }

// Both kernels run on a 2-D grid: y walks the planes (im2col: the rows (n, c, ky, kx) of col;
// col2im: the planes (n, c) of img), x the positions inside a plane, in 32-bit arithmetic (a plane
// has far fewer than 2^31 elements). The first version gave each thread one element of a flat
// 64-bit index: ~8 int64 divisions (each a ~40-instruction routine) per element, and for the
// paper's 3x3 convolutions at 512 x 512 im2col ran at 0.2 TB/s (6.7 ms of a 95 ms forward; ncu).
// Now a thread takes kIm2colRun consecutive positions of one row: one division for the first, then
// increments, and for bf16 columns one 16-byte store.
constexpr int kIm2colRun = 8;

template <typename To>
struct alignas(16) ColRun {  // kIm2colRun outputs, stored with one vector store where alignment allows
  To v[kIm2colRun];
};

// img [count, C, H, W] of Ti (strides is0..is3), col [count, C*kh*kw, Ho*Wo] of To, contiguous.
template <typename Ti, typename To>
__global__ void im2col_kernel(ColGeometry g, int32_t rows, const Ti* img, int64_t is0, int64_t is1, int64_t is2, int64_t is3, To* col) {
  const int32_t k = int32_t(g.c * g.kh * g.kw), kw = int32_t(g.kw), kh = int32_t(g.kh);
  const int32_t wo = int32_t(g.wo), p = int32_t(g.ho * g.wo), h = int32_t(g.h), w = int32_t(g.w);
  const int32_t sh = int32_t(g.sh), sw = int32_t(g.sw), ph = int32_t(g.ph), pw = int32_t(g.pw);
  const bool vector_store = sizeof(To) * kIm2colRun == 16 && p % kIm2colRun == 0;
  for (int32_t r = blockIdx.y; r < rows; r += gridDim.y) {
    const int32_t n = r / k, row = r - n * k;
    const int32_t kx = row % kw, ky = (row / kw) % kh, c = row / (kw * kh);
    const Ti* plane = img + int64_t(n) * is0 + int64_t(c) * is1;
    To* out = col + int64_t(r) * p;
    for (int32_t pos0 = (blockIdx.x * blockDim.x + threadIdx.x) * kIm2colRun; pos0 < p; pos0 += gridDim.x * blockDim.x * kIm2colRun) {
      int32_t oy = pos0 / wo, ox = pos0 - oy * wo;
      ColRun<To> run;
#pragma unroll
      for (int j = 0; j < kIm2colRun; ++j) {
        const int32_t y = oy * sh - ph + ky, x = ox * sw - pw + kx;
        run.v[j] = (pos0 + j < p && y >= 0 && y < h && x >= 0 && x < w) ? convert_to<To>(plane[int64_t(y) * is2 + int64_t(x) * is3]) : convert_to<To>(Ti(0.0f));
        if (++ox == wo) ox = 0, ++oy;
      }
      if (vector_store) {
        *reinterpret_cast<uint4*>(out + pos0) = *reinterpret_cast<const uint4*>(&run);
      } else {
#pragma unroll
        for (int j = 0; j < kIm2colRun; ++j)
          if (pos0 + j < p) out[pos0 + j] = run.v[j];
      }
    }
  }
}

// BF16 autocast's forward columns, from a channels-last bf16 copy of x, in pixel-major order:
//   colt[n][(oy, ox)][(ky, kx, c)] = x_cl[n][oy * sh - ph + ky][ox * sw - pw + kx][c]  (0 outside)
// x_cl [count, H, W, C] bf16 contiguous, colt [count, Ho*Wo, kh*kw*C] bf16 contiguous, C % 8 == 0.
// Each thread moves one 16-byte chunk (8 channels) at a time, chunk i of colt in order, so the
// stores are contiguous across a warp and the loads contiguous within a tap's C channels; the index
// arithmetic is one 32-bit multiply-high per level, once per 8 values. (im2col_kernel above reads
// f32 NCHW and converts value by value: 0.67 TB/s at the DPT's 512 x 512 map, session 13.) The GEMM
// reads colt transposed ([K, P] with K fastest, a K-major TMA operand) against the weight reordered
// to [O, (ky, kx, c)].
__global__ void im2col_channels_last_kernel(ColGeometry g, int64_t chunks, detail::IntDivider per_pixel, detail::IntDivider per_tap,
                                            detail::IntDivider div_kw, detail::IntDivider div_wo, detail::IntDivider div_p,
                                            const uint4* __restrict__ x_cl, uint4* __restrict__ colt) {
  const int32_t h = int32_t(g.h), w = int32_t(g.w), c8 = int32_t(g.c / 8);
  for (int64_t i = int64_t(blockIdx.x) * blockDim.x + threadIdx.x; i < chunks; i += int64_t(gridDim.x) * blockDim.x) {
    const uint32_t ii = uint32_t(i);
    const uint32_t np = per_pixel.quotient(ii), in_pixel = ii - np * per_pixel.divisor;  // (n, p); (tap, chunk)
    const uint32_t tap = per_tap.quotient(in_pixel), chunk = in_pixel - tap * per_tap.divisor;
    const uint32_t ky = div_kw.quotient(tap), kx = tap - ky * div_kw.divisor;
    const uint32_t n = div_p.quotient(np), pix = np - n * div_p.divisor;
    const uint32_t oy = div_wo.quotient(pix), ox = pix - oy * div_wo.divisor;
    const int32_t y = int32_t(oy) * int32_t(g.sh) - int32_t(g.ph) + int32_t(ky), x = int32_t(ox) * int32_t(g.sw) - int32_t(g.pw) + int32_t(kx);
    uint4 v = make_uint4(0, 0, 0, 0);
    if (y >= 0 && y < h && x >= 0 && x < w) v = x_cl[((int64_t(n) * h + y) * w + x) * c8 + chunk];
    colt[i] = v;
  }
}

// img [count, C, H, W] contiguous (written) from col [count, C*kh*kw, Ho*Wo] contiguous.
template <typename T>
__global__ void col2im_kernel(ColGeometry g, int64_t count, const T* col, T* img) {
  const int64_t k = g.c * g.kh * g.kw;
  const int32_t planes = int32_t(count * g.c), channels = int32_t(g.c);
  const int32_t p = int32_t(g.ho * g.wo), w = int32_t(g.w), plane = int32_t(g.h * g.w), ho = int32_t(g.ho), wo = int32_t(g.wo);
  const int32_t kh = int32_t(g.kh), kw = int32_t(g.kw), sh = int32_t(g.sh), sw = int32_t(g.sw), ph = int32_t(g.ph), pw = int32_t(g.pw);
  for (int32_t q = blockIdx.y; q < planes; q += gridDim.y) {
    const int32_t n = q / channels, c = q - n * channels;
    const T* taps = col + (int64_t(n) * k + int64_t(c) * kh * kw) * p;  // the kh * kw rows of channel c
    T* out = img + int64_t(q) * plane;
    for (int32_t i = blockIdx.x * blockDim.x + threadIdx.x; i < plane; i += gridDim.x * blockDim.x) {
      const int32_t y = i / w, x = i - y * w;
      T acc = T(0);
      for (int32_t ky = 0; ky < kh; ++ky) {
        const int32_t ty = y + ph - ky;
        if (ty < 0 || ty % sh != 0 || ty / sh >= ho) continue;
        for (int32_t kx = 0; kx < kw; ++kx) {
          const int32_t tx = x + pw - kx;
          if (tx < 0 || tx % sw != 0 || tx / sw >= wo) continue;
          acc += taps[int64_t(ky * kw + kx) * p + (ty / sh) * wo + tx / sw];
        }
      }
      out[i] = acc;
    }
  }
}

// The 2-D grid of both kernels: x covers a plane of `plane` elements, y the planes (grid-stride
// loops take what the limits leave).
dim3 plane_grid(int64_t plane, int64_t planes) {
  const int64_t bx = (plane + detail::kThreads - 1) / detail::kThreads;
  return dim3(unsigned(std::max<int64_t>(1, std::min<int64_t>(bx, 4096))), unsigned(std::max<int64_t>(1, std::min<int64_t>(planes, 65535))));
}

void check_plane(int64_t extent) {
  if (extent >= (int64_t(1) << 30))
    throw std::invalid_argument("kernels/cuda/conv.cu: " + std::to_string(extent) + " planes or elements in one are beyond the kernels' 32-bit indices");
}

ColGeometry col_geometry(int64_t c, int64_t h, int64_t w, int64_t ho, int64_t wo, const Conv2dGeometry& g) {
  return {c, h, w, ho, wo, g.kh, g.kw, g.sh, g.sw, g.ph, g.pw};
}

// Images per group: the column buffer of one group stays under 256 MiB (at least one image).
int64_t group_size(int64_t n, int64_t col_elems_per_image, size_t elem) {
  const int64_t budget = int64_t(256) << 20;
  return std::max<int64_t>(1, std::min<int64_t>(n, budget / std::max<int64_t>(1, col_elems_per_image * int64_t(elem))));
}

template <typename Ti, typename To>
void im2col_typed(const ColGeometry& g, const Tensor& img, const Tensor& col) {
  const int64_t rows = img.size(0) * g.c * g.kh * g.kw;
  check_plane(std::max({g.ho * g.wo, g.h * g.w, rows}));
  const dim3 grid = plane_grid((g.ho * g.wo + kIm2colRun - 1) / kIm2colRun, rows);
  im2col_kernel<Ti, To><<<grid, detail::kThreads>>>(g, int32_t(rows), static_cast<const Ti*>(img.raw_data()), img.stride(0), img.stride(1), img.stride(2),
                                                    img.stride(3), static_cast<To*>(col.raw_data()));
  detail::check_launch("im2col");
}

// col's dtype may be bf16 for an f32 img (the conversion happens here, not in a pass of its own).
void im2col(const ColGeometry& g, const Tensor& img, const Tensor& col) {
  if (col.dtype() == DType::bf16 && img.dtype() == DType::f32) return im2col_typed<float, __nv_bfloat16>(g, img, col);
  if (col.dtype() == DType::bf16 && img.dtype() == DType::bf16) return im2col_typed<__nv_bfloat16, __nv_bfloat16>(g, img, col);
  if (col.dtype() != img.dtype()) throw std::invalid_argument(std::string("kernels/cuda/conv.cu: im2col from ") + dtype_name(img.dtype()) + " into " + dtype_name(col.dtype()));
  VIGT_CUDA_DISPATCH_FLOATING(img.dtype(), "im2col", [&] { im2col_typed<scalar_t, scalar_t>(g, img, col); });
}

void col2im(const ColGeometry& g, const Tensor& col, const Tensor& img) {
  check_plane(std::max({g.ho * g.wo, g.h * g.w, img.size(0) * g.c}));
  VIGT_CUDA_DISPATCH_FLOATING(img.dtype(), "col2im", [&] {
    col2im_kernel<scalar_t><<<plane_grid(g.h * g.w, img.size(0) * g.c), detail::kThreads>>>(g, img.size(0), col.data<scalar_t>(), img.data<scalar_t>());
    detail::check_launch("col2im");
  });
}

// [O, K] view of a weight tensor whose leading dim is O (conv2d's w [O, C, kh, kw]) or, transposed,
// [C*?...]: every weight here is handed over as a plain 2-D matrix view.
Tensor as_matrix(const Tensor& t, int64_t rows) {
  const Tensor c = t.is_contiguous() ? t : contiguous_copy(t);
  return view::reshape_view(c, {rows, c.numel() / std::max<int64_t>(rows, 1)});
}

// out [N, O, P] = bias broadcast (or nothing) - the GEMMs then add into it with beta = 1.
double init_with_bias(const Tensor& out3, const Tensor& bias) {
  if (!bias.defined()) return 0.0;
  copy_into(out3, view::expand(view::reshape_view(bias.is_contiguous() ? bias : contiguous_copy(bias), {1, bias.numel(), 1}), out3.shape()));
  return 1.0;
}

void sum_bias_grad(const Tensor& grad_out, const Tensor& grad_bias) {
  // [N, O, Ho, Wo] -> [1, O, 1, 1], the reduce kernel's keepdim layout.
  cuda::reduce(ReduceOp::sum, grad_out, {0, 2, 3}, view::reshape_view(grad_bias, {1, grad_bias.numel(), 1, 1}));
}

// The products' dtype is w's; every other tensor (x, out, bias, gradients) shares x's dtype, which is
// w's except for BF16 autocast: bf16 w with f32 x (autograd/autocast.h), where the products read bf16
// copies of x / grad_out (converted by im2col, or cast) and write f32.
DType check(const char* op, const Tensor& w, std::initializer_list<const Tensor*> ts) {
  detail::require_cuda(op, ts);
  detail::require_cuda(op, {&w});
  const Tensor& first = **ts.begin();
  for (const Tensor* t : ts) {
    if (t->defined() && t->dtype() != first.dtype())
      throw std::invalid_argument(std::string("kernels/cuda/conv.cu: ") + op + ": dtypes differ (" + dtype_name(first.dtype()) + " and " + dtype_name(t->dtype()) + ")");
  }
  if (w.dtype() != first.dtype() && !(w.dtype() == DType::bf16 && first.dtype() == DType::f32))
    throw std::invalid_argument(std::string("kernels/cuda/conv.cu: ") + op + ": a " + dtype_name(w.dtype()) + " weight with " + dtype_name(first.dtype()) + " x");
  if (first.dim() != 4) throw std::invalid_argument(std::string("kernels/cuda/conv.cu: ") + op + ": x must be [N, C, H, W], got " + shape_str(first.shape()));
  return w.dtype();
}

// t in the products' dtype (no copy when it already is).
Tensor in_compute_type(const Tensor& t, DType compute) { return t.dtype() == compute ? t : cast(t, compute); }

// A 1x1 convolution with stride 1 and no padding: col == x, so the products read x (as [N, C, H*W],
// in the products' dtype) directly.
bool is_pointwise(const Conv2dGeometry& g) { return g.kh == 1 && g.kw == 1 && g.sh == 1 && g.sw == 1 && g.ph == 0 && g.pw == 0; }

Tensor pointwise_columns(const Tensor& x, DType compute) {
  const Tensor xc = x.is_contiguous() ? x : contiguous_copy(x);
  return in_compute_type(view::reshape_view(xc, {x.size(0), x.size(1), x.size(2) * x.size(3)}), compute);
}

// The BF16 autocast forward through channels-last columns (im2col_channels_last_kernel): x f32, w
// bf16, C % 8 == 0 (16-byte chunks, and TMA's 16-byte row rule for K = kh * kw * C). out3 [N, O, P]
// already holds the bias when beta is 1. False: not taken (the f32-NCHW im2col then runs).
bool conv_forward_channels_last(const Tensor& x, const Tensor& w, const ColGeometry& cg, const Tensor& out3, double beta) {
  if (x.dtype() != DType::f32 || w.dtype() != DType::bf16 || cg.c % 8 != 0) return false;
  const int64_t n = x.size(0), o = w.size(0), p = cg.ho * cg.wo, k = cg.c * cg.kh * cg.kw;
  if (n == 0 || p == 0) return false;
  // x as bf16 channels-last: one tiled-transpose cast (kernels/cuda/copy.cu), 6 bytes a value.
  Tensor x_cl = empty({n, cg.h, cg.w, cg.c}, DType::bf16, Device::cuda);
  copy_into(view::permute(x_cl, {0, 3, 1, 2}), x);
  Tensor w_r = empty({o, cg.kh, cg.kw, cg.c}, DType::bf16, Device::cuda);  // [O, (ky, kx, c)]
  copy_into(view::permute(w_r, {0, 3, 1, 2}), w);
  const Tensor wm = view::reshape_view(w_r, {o, k});
  const int64_t group = group_size(n, k * p, 2);
  if (group * p * (k / 8) >= detail::kNarrowIndexLimit) return false;  // 32-bit chunk indices (a 32 GiB image)
  for (int64_t n0 = 0; n0 < n; n0 += group) {
    const int64_t cnt = std::min(group, n - n0);
    Tensor colt = empty({cnt, p, k}, DType::bf16, Device::cuda);
    const int64_t chunks = cnt * p * (k / 8);
    const uint4* src = reinterpret_cast<const uint4*>(static_cast<const __nv_bfloat16*>(x_cl.raw_data()) + n0 * cg.h * cg.w * cg.c);
    im2col_channels_last_kernel<<<detail::grid_for(chunks), detail::kThreads>>>(
        cg, chunks, detail::IntDivider(uint64_t(k / 8)), detail::IntDivider(uint64_t(cg.c / 8)), detail::IntDivider(uint64_t(cg.kw)),
        detail::IntDivider(uint64_t(cg.wo)), detail::IntDivider(uint64_t(p)), src, static_cast<uint4*>(colt.raw_data()));
    detail::check_launch("im2col_channels_last_kernel");
    bmm(view::expand(wm, {cnt, o, k}), view::transpose(colt, 1, 2), view::narrow(out3, 0, n0, cnt), beta);
  }
  return true;
}

}  // namespace

void conv2d_forward(const Tensor& x, const Tensor& w, const Tensor& bias, const Conv2dGeometry& g, const Tensor& out) {
  const DType ct = check("conv2d", w, {&x, &bias, &out});
  const int64_t n = x.size(0), c = x.size(1), o = w.size(0), ho = out.size(2), wo = out.size(3), p = ho * wo, k = c * g.kh * g.kw;
  if (out.numel() == 0) return;
  const Tensor out3 = view::reshape_view(out, {n, o, p});
  const double beta = init_with_bias(out3, bias);
  const Tensor wm = as_matrix(w, o);  // [O, K]
  if (is_pointwise(g)) {  // x [N, C, H*W] is the column matrix itself: no im2col pass, no buffer
    bmm(view::expand(wm, {n, o, k}), pointwise_columns(x, ct), out3, beta);
    return;
  }
  const ColGeometry cg = col_geometry(c, x.size(2), x.size(3), ho, wo, g);
  if (conv_forward_channels_last(x, w, cg, out3, beta)) return;
  const int64_t group = group_size(n, k * p, dtype_size(ct));
  for (int64_t n0 = 0; n0 < n; n0 += group) {
    const int64_t cnt = std::min(group, n - n0);
    Tensor col = empty({cnt, k, p}, ct, Device::cuda);
    im2col(cg, view::narrow(x, 0, n0, cnt), col);
    bmm(view::expand(wm, {cnt, o, k}), col, view::narrow(out3, 0, n0, cnt), beta);
  }
}

void conv2d_backward(const Tensor& grad_out, const Tensor& x, const Tensor& w, const Conv2dGeometry& g, const Tensor& grad_x,
                     const Tensor& grad_w, const Tensor& grad_bias) {
  const DType ct = check("conv2d_backward", w, {&x, &grad_out, &grad_x, &grad_w, &grad_bias});
  const int64_t n = x.size(0), c = x.size(1), o = w.size(0), ho = grad_out.size(2), wo = grad_out.size(3), p = ho * wo, k = c * g.kh * g.kw;
  if (grad_bias.defined()) sum_bias_grad(grad_out, grad_bias);
  const Tensor g3 = in_compute_type(view::reshape_view(grad_out.is_contiguous() ? grad_out : contiguous_copy(grad_out), {n, o, p}), ct);
  const Tensor wm = as_matrix(w, o);
  const ColGeometry cg = col_geometry(c, x.size(2), x.size(3), ho, wo, g);
  const int64_t group = group_size(n, k * p, x.element_size());
  if (grad_w.defined()) cuda::fill(grad_w, 0.0);
  const Tensor gwm = grad_w.defined() ? view::reshape_view(grad_w, {o, k}) : Tensor();
  if (is_pointwise(g)) {  // the columns are x itself, and grad_x is W^T G without col2im
    if (grad_w.defined()) {
      const Tensor cols = pointwise_columns(x, ct);  // [N, C, P]
      for (int64_t i = 0; i < n; ++i) bmm(view::select(g3, 0, i), view::transpose(view::select(cols, 0, i), 0, 1), gwm, 1.0);
    }
    if (grad_x.defined()) bmm(view::expand(view::transpose(wm, 0, 1), {n, k, o}), g3, view::reshape_view(grad_x, {n, c, p}), 0.0);
    return;
  }
  for (int64_t n0 = 0; n0 < n; n0 += group) {
    const int64_t cnt = std::min(group, n - n0);
    Tensor col = empty({cnt, k, p}, ct, Device::cuda);  // im2col(x), the products' operand
    if (grad_w.defined()) {
      im2col(cg, view::narrow(x, 0, n0, cnt), col);
      for (int64_t i = 0; i < cnt; ++i)  // images in order: grad_w += G[n] col[n]^T
        bmm(view::select(g3, 0, n0 + i), view::transpose(view::select(col, 0, i), 0, 1), gwm, 1.0);
    }
    if (grad_x.defined()) {
      const Tensor col_x = ct == x.dtype() ? col : empty({cnt, k, p}, x.dtype(), Device::cuda);  // a product's result: x's dtype
      bmm(view::expand(view::transpose(wm, 0, 1), {cnt, k, o}), view::narrow(g3, 0, n0, cnt), col_x, 0.0);  // col = W^T G
      col2im(cg, col_x, view::narrow(grad_x, 0, n0, cnt));
    }
  }
}

void conv_transpose2d_forward(const Tensor& x, const Tensor& w, const Tensor& bias, const Conv2dGeometry& g, const Tensor& out) {
  const DType ct = check("conv_transpose2d", w, {&x, &bias, &out});
  // w [C, O, kh, kw] as [C, O*kh*kw]; col [N, O*kh*kw, H*W] = W^T x[n], then col2im into out.
  const int64_t n = x.size(0), c = x.size(1), o = w.size(1), h = x.size(2), wd = x.size(3), k = o * g.kh * g.kw, p = h * wd;
  if (out.numel() == 0) return;
  const Tensor wm = as_matrix(w, c);  // [C, K]
  const ColGeometry cg = col_geometry(o, out.size(2), out.size(3), h, wd, g);
  const Tensor x3 = in_compute_type(view::reshape_view(x.is_contiguous() ? x : contiguous_copy(x), {n, c, p}), ct);
  const int64_t group = group_size(n, k * p, x.element_size());
  for (int64_t n0 = 0; n0 < n; n0 += group) {
    const int64_t cnt = std::min(group, n - n0);
    Tensor col = empty({cnt, k, p}, x.dtype(), Device::cuda);  // a product's result: x's dtype
    bmm(view::expand(view::transpose(wm, 0, 1), {cnt, k, c}), view::narrow(x3, 0, n0, cnt), col, 0.0);
    col2im(cg, col, view::narrow(out, 0, n0, cnt));
  }
  if (bias.defined()) {
    const Tensor out3 = view::reshape_view(out, {n, o, out.size(2) * out.size(3)});
    const Tensor b = view::expand(view::reshape_view(bias.is_contiguous() ? bias : contiguous_copy(bias), {1, o, 1}), out3.shape());
    cuda::binary(cpu::BinaryOp::add, out3, b, out3);
  }
}

void conv_transpose2d_backward(const Tensor& grad_out, const Tensor& x, const Tensor& w, const Conv2dGeometry& g, const Tensor& grad_x,
                               const Tensor& grad_w, const Tensor& grad_bias) {
  const DType ct = check("conv_transpose2d_backward", w, {&x, &grad_out, &grad_x, &grad_w, &grad_bias});
  const int64_t n = x.size(0), c = x.size(1), o = w.size(1), h = x.size(2), wd = x.size(3), k = o * g.kh * g.kw, p = h * wd;
  if (grad_bias.defined()) sum_bias_grad(grad_out, grad_bias);
  const Tensor wm = as_matrix(w, c);  // [C, K]
  // The adjoint of col2im is im2col of grad_out, over the conv geometry (out plane -> x plane).
  const ColGeometry cg = col_geometry(o, grad_out.size(2), grad_out.size(3), h, wd, g);
  const Tensor x3 = in_compute_type(view::reshape_view(x.is_contiguous() ? x : contiguous_copy(x), {n, c, p}), ct);
  const int64_t group = group_size(n, k * p, dtype_size(ct));
  if (grad_w.defined()) cuda::fill(grad_w, 0.0);
  const Tensor gwm = grad_w.defined() ? view::reshape_view(grad_w, {c, k}) : Tensor();
  for (int64_t n0 = 0; n0 < n; n0 += group) {
    const int64_t cnt = std::min(group, n - n0);
    Tensor col = empty({cnt, k, p}, ct, Device::cuda);  // im2col(grad_out), the products' operand
    im2col(cg, view::narrow(grad_out, 0, n0, cnt), col);  // col [cnt, O*kh*kw, H*W]
    if (grad_x.defined())
      bmm(view::expand(wm, {cnt, c, k}), col, view::reshape_view(view::narrow(grad_x, 0, n0, cnt), {cnt, c, p}), 0.0);  // gx[n] = W col[n]
    if (grad_w.defined())
      for (int64_t i = 0; i < cnt; ++i)  // grad_w += x[n] col[n]^T, images in order
        bmm(view::select(x3, 0, n0 + i), view::transpose(view::select(col, 0, i), 0, 1), gwm, 1.0);
  }
}

}  // namespace vigt::cuda
