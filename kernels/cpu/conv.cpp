// conv2d / conv_transpose2d as im2col + GEMM; see conv.h for shapes and the NCHW argument.
//
// im2col turns image n into col [C*kh*kw, Ho*Wo], row r = (c, ki, kj), column p = (oy, ox):
//     col[r][p] = x[n, c, oy*sh - ph + ki, ox*sw - pw + kj]   (0 outside the image)
// so conv2d is one GEMM per image, out[n] = W x col, and its two backward products are
//     grad_W += grad_out[n] x col^T           (sum over images, in order)
//     grad_col = W^T x grad_out[n], then col2im: x-gradient[n, c, iy, ix] += grad_col[r][p]
// col2im is the adjoint scatter of im2col. It runs one channel plane per thread (a plane is touched
// only by the rows of its own channel), each in a fixed (ki, kj, oy, ox) order: deterministic, no
// atomics. conv_transpose2d is conv2d's input-gradient with the roles swapped: its forward is
// "W^T x then col2im" and its backward is "im2col then W x" - the same two helpers.
// Derivation: docs/derivations/conv2d.md
#include "kernels/cpu/conv.h"

#include <omp.h>

#include <algorithm>
#include <cstdlib>
#include <new>
#include <stdexcept>
#include <string>
#include <type_traits>

#include "kernels/cpu/conv_internal.h"
#include "kernels/cpu/cpu_features.h"
#include "kernels/cpu/gemm.h"
#include "kernels/cpu/gemm_block_sizes.h"
#include "tensor/view.h"

namespace vigt::cpu {

namespace {

// Below this many column elements im2col/col2im stay on the calling thread (fork cost ~ a few us).
constexpr int64_t kParallelElems = 1 << 15;

void gemm(Trans ta, Trans tb, int64_t m, int64_t n, int64_t k, float alpha, const float* a, int64_t lda,
          const float* b, int64_t ldb, float beta, float* c, int64_t ldc) {
  sgemm(ta, tb, m, n, k, alpha, a, lda, b, ldb, beta, c, ldc);
}
void gemm(Trans ta, Trans tb, int64_t m, int64_t n, int64_t k, double alpha, const double* a, int64_t lda,
          const double* b, int64_t ldb, double beta, double* c, int64_t ldc) {
  dgemm(ta, tb, m, n, k, alpha, a, lda, b, ldb, beta, c, ldc);
}

// The output columns ox whose input column ix = ox*s - p + k lies in [0, size): [lo, hi).
void valid_range(int64_t size, int64_t out, int64_t s, int64_t p, int64_t k, int64_t& lo, int64_t& hi) {
  const int64_t a = p - k;  // ox*s >= a
  lo = a <= 0 ? 0 : (a + s - 1) / s;
  const int64_t b = size - 1 + p - k;  // ox*s <= b
  hi = b < 0 ? 0 : std::min(out, b / s + 1);
  if (hi < lo) hi = lo;
}

// A plane stack [C, H, W] read through arbitrary strides.
template <typename T>
struct PlaneView {
  const T* base;
  int64_t c, h, w;     // sizes
  int64_t sc, sh, sw;  // strides in elements
};

template <typename T>
PlaneView<T> image_view(const Tensor& t, int64_t n) {
  return {t.data<T>() + n * t.stride(0), t.size(1), t.size(2), t.size(3), t.stride(1), t.stride(2), t.stride(3)};
}

// col [C*kh*kw, Ho*Wo] (contiguous) from one image.
template <typename T>
void im2col(const PlaneView<T>& x, const Conv2dGeometry& g, int64_t ho, int64_t wo, T* col) {
  const int64_t rows = x.c * g.kh * g.kw, cols = ho * wo;
  auto row = [&](int64_t r) {
    const int64_t c = r / (g.kh * g.kw), ki = (r / g.kw) % g.kh, kj = r % g.kw;
    T* dst = col + r * cols;
    int64_t lo, hi;
    valid_range(x.w, wo, g.sw, g.pw, kj, lo, hi);
    const T* plane = x.base + c * x.sc;
    for (int64_t oy = 0; oy < ho; ++oy) {
      T* d = dst + oy * wo;
      const int64_t iy = oy * g.sh - g.ph + ki;
      if (iy < 0 || iy >= x.h) { std::fill(d, d + wo, T(0)); continue; }
      std::fill(d, d + lo, T(0));
      const T* src = plane + iy * x.sh + (lo * g.sw - g.pw + kj) * x.sw;
      const int64_t step = g.sw * x.sw;
      for (int64_t ox = lo; ox < hi; ++ox, src += step) d[ox] = *src;
      std::fill(d + hi, d + wo, T(0));
    }
  };
  if (rows * cols >= kParallelElems && rows > 1 && !omp_in_parallel()) {
#pragma omp parallel for schedule(static)
    for (int64_t r = 0; r < rows; ++r) row(r);
  } else {
    for (int64_t r = 0; r < rows; ++r) row(r);
  }
}

// plane [C, H, W] (contiguous) += col2im(col); the adjoint of im2col. One channel per thread.
template <typename T>
void col2im(const T* col, int64_t c_count, int64_t h, int64_t w, const Conv2dGeometry& g, int64_t ho, int64_t wo, T* plane) {
  const int64_t cols = ho * wo;
  auto channel = [&](int64_t c) {
    T* dst = plane + c * h * w;
    for (int64_t ki = 0; ki < g.kh; ++ki) {
      for (int64_t kj = 0; kj < g.kw; ++kj) {
        const T* src = col + ((c * g.kh + ki) * g.kw + kj) * cols;
        int64_t lo, hi;
        valid_range(w, wo, g.sw, g.pw, kj, lo, hi);
        for (int64_t oy = 0; oy < ho; ++oy) {
          const int64_t iy = oy * g.sh - g.ph + ki;
          if (iy < 0 || iy >= h) continue;
          T* d = dst + iy * w + (lo * g.sw - g.pw + kj);
          const T* s = src + oy * wo;
          for (int64_t ox = lo; ox < hi; ++ox, d += g.sw) *d += s[ox];
        }
      }
    }
  };
  if (c_count * g.kh * g.kw * cols >= kParallelElems && c_count > 1 && !omp_in_parallel()) {
#pragma omp parallel for schedule(static)
    for (int64_t c = 0; c < c_count; ++c) channel(c);
  } else {
    for (int64_t c = 0; c < c_count; ++c) channel(c);
  }
}

// ---------------------------------------------------------------------------------------------
// The implicit GEMM (float, AVX-512; see conv_internal.h). The product runs through the GEMM's own
// packed driver with only the B packing swapped, so it inherits the GEMM's blocking, its M-or-N thread
// split and its determinism (K is never split; every C element is summed in one fixed order).

// gemm.cpp's thread rule: one thread below ~4 MFLOP (a fork/join costs a few us), and at least ~2 MFLOP
// per thread.
int conv_gemm_threads(int64_t m, int64_t n, int64_t k) {
  if (omp_in_parallel()) return 1;
  const double flops = 2.0 * double(m) * double(n) * double(k);
  if (flops < 4.0e6) return 1;
  return std::max(1, std::min<int>(omp_get_max_threads(), int(flops / 2.0e6)));
}

// Whether an image with these strides can be packed implicitly for this geometry.
bool implicit_ok(const Conv2dGeometry& g, int64_t x_col_stride) {
  return active_isa() == Isa::avx512 && g.sw == 1 && x_col_stride == 1 && g.kw <= conv_detail::kImplicitMaxKw;
}

// Products whose whole packed B (k x n) is at most this many floats (256 KiB, L2-resident) and whose k
// fits the no-pack kernel take the small path: all of B packed once into k x 32 panels, then the GEMM's
// no-pack kernel, which reads A (the weights, or grad_out) in place. The packed driver would also pack A
// for every product, which for the tiny DPT's 8x8 and 16x16 maps costs as much as packing B.
constexpr int64_t kSmallPanelFloats = int64_t(1) << 16;

// Per-thread buffer for the small path's panels, grown geometrically and reused (no per-call allocation).
float* small_panels(size_t floats) {
  struct Buffer {
    float* data = nullptr;
    size_t size = 0;
    ~Buffer() { std::free(data); }
  };
  thread_local Buffer buf;
  if (floats > buf.size) {
    const size_t want = std::max(floats, buf.size * 2);
    void* p = std::aligned_alloc(64, (want * sizeof(float) + 63) / 64 * 64);
    if (!p) throw std::bad_alloc();
    std::free(buf.data);
    buf.data = static_cast<float*>(p);
    buf.size = want;
  }
  return buf.data;
}

conv_detail::ImplicitImage implicit_image(const float* base, int64_t c, int64_t h, int64_t w, int64_t plane_stride,
                                          int64_t row_stride, const Conv2dGeometry& g, int64_t ho, int64_t wo) {
  conv_detail::ImplicitImage im;
  im.base = base, im.c = c, im.h = h, im.w = w, im.plane_stride = plane_stride, im.row_stride = row_stride;
  im.kh = g.kh, im.kw = g.kw, im.sh = g.sh, im.ph = g.ph, im.pw = g.pw, im.ho = ho, im.wo = wo;
  return im;
}

// C [m, n] (row stride ldc) = A [m, k] (row-major, row stride lda) x B + beta C, with B [k, n] the
// panels `pack_b` builds from `im`.
void implicit_gemm(int64_t m, int64_t n, int64_t k, const float* a, int64_t lda, const conv_detail::ImplicitImage& im,
                   gemm_detail::PackPanel<float> pack_b, float beta, float* c, int64_t ldc) {
  if (m == 0 || n == 0) return;
  gemm_detail::GemmArgs<float> ga;
  ga.m = m, ga.n = n, ga.k = k, ga.alpha = 1.0f, ga.beta = beta, ga.c = c, ga.ldc = ldc;
  ga.a = a, ga.rs_a = lda, ga.cs_a = 1;
  ga.b = reinterpret_cast<const float*>(&im);  // read only by pack_b (conv_internal.h)
  const int threads = conv_gemm_threads(m, n, k);
  const int64_t strips = (n + 31) / 32;
  if (k <= gemm_detail::kDirectMaxK && strips * 32 * k <= kSmallPanelFloats) {
    float* panels = small_panels(size_t(strips * 32 * k + gemm_detail::kPackSlack));
    for (int64_t s = 0; s < strips; ++s) pack_b(ga, s * 32, std::min<int64_t>(32, n - s * 32), 0, k, panels + s * 32 * k);
    const int64_t tiles = (m + 11) / 12;  // the no-pack kernel's 12-row tiles, split as in gemm.cpp
    if (threads <= 1 || tiles < 2) {
      gemm_detail::sgemm_direct_avx512(ga, 0, m, panels);
      return;
    }
#pragma omp parallel num_threads(threads)
    {
      const int rank = omp_get_thread_num(), team = omp_get_num_threads();
      const int64_t t0 = tiles * rank / team, t1 = tiles * (rank + 1) / team;
      if (t1 > t0) gemm_detail::sgemm_direct_avx512(ga, t0 * 12, std::min(m, t1 * 12), panels);
    }
    return;
  }
  gemm_detail::PackedKernel<float> pk;
  pk.kernel = gemm_detail::sgemm_ukernel_avx512;
  pk.bs = sgemm_block_sizes(Isa::avx512);
  pk.pack_a = gemm_detail::sgemm_pack_a_avx512;
  pk.pack_b = pack_b;
  gemm_detail::gemm_packed(ga, pk, threads);
}

// Rows of out [N, O, P] (contiguous) set to bias[o], or to 0 without a bias: the GEMM then
// accumulates onto it with beta = 1, which saves a separate pass over the output.
template <typename T>
void fill_bias(const Tensor& bias, int64_t n_img, int64_t o_count, int64_t p, T* out) {
  for (int64_t n = 0; n < n_img; ++n)
    for (int64_t o = 0; o < o_count; ++o) {
      const T v = bias.defined() ? bias.data<T>()[o * bias.stride(0)] : T(0);
      std::fill(out + (n * o_count + o) * p, out + (n * o_count + o + 1) * p, v);
    }
}

// grad_bias[o] = sum over n, p of grad_out[n, o, p] (contiguous), accumulated in double in a fixed order:
// 8 interleaved partial sums (lane i % 8) combined pairwise at the end. One chain would cost the add
// latency (4 cycles) per element, ~0.6 ms for a 32 x 128^2 gradient; 8 chains let the adds overlap.
template <typename T>
void bias_grad(const T* gy, int64_t n_img, int64_t o_count, int64_t p, const Tensor& grad_bias) {
  T* gb = grad_bias.data<T>();
  for (int64_t o = 0; o < o_count; ++o) {
    double s[8] = {0, 0, 0, 0, 0, 0, 0, 0};
    for (int64_t n = 0; n < n_img; ++n) {
      const T* row = gy + (n * o_count + o) * p;
      int64_t i = 0;
      for (; i + 8 <= p; i += 8)
        for (int l = 0; l < 8; ++l) s[l] += double(row[i + l]);
      for (; i < p; ++i) s[i % 8] += double(row[i]);
    }
    gb[o] = T(((s[0] + s[1]) + (s[2] + s[3])) + ((s[4] + s[5]) + (s[6] + s[7])));
  }
}

// Whether each x[n, c] plane is one contiguous run of H*W pixels, so x[n] can be a GEMM operand
// [C, H*W] with row stride stride(1) (a 1x1 conv's column matrix is x[n] itself).
bool planes_are_rows(const Tensor& x) {
  const int64_t hw = x.size(2) * x.size(3);
  return x.stride(3) == 1 && x.stride(2) == x.size(3) && x.stride(1) >= hw;
}

bool is_pointwise(const Conv2dGeometry& g) { return g.kh == 1 && g.kw == 1 && g.sh == 1 && g.sw == 1 && g.ph == 0 && g.pw == 0; }

void check_out(const Tensor& t, const Shape& expected, const char* what) {
  if (t.shape() != expected || !t.is_contiguous())
    throw std::invalid_argument(std::string("kernels/cpu/conv.cpp: ") + what + " must be a contiguous " + shape_str(expected) + " tensor, got " +
                                shape_str(t.shape()) + (t.is_contiguous() ? "" : " (strided)"));
}

template <typename T>
void conv2d_forward_typed(const Tensor& x_in, const Tensor& w_in, const Tensor& bias, const Conv2dGeometry& g, const Tensor& out) {
  const int64_t n_img = x_in.size(0), c = x_in.size(1), h = x_in.size(2), w = x_in.size(3), o = w_in.size(0);
  int64_t ho, wo;
  conv2d_output_size(g, h, w, ho, wo, "conv2d");
  check_out(out, {n_img, o, ho, wo}, "conv2d output");
  const int64_t k = c * g.kh * g.kw, p = ho * wo;
  const Tensor wc = contiguous_copy(w_in);
  T* op = out.data<T>();
  if constexpr (std::is_same_v<T, float>) {
    if (!is_pointwise(g) && implicit_ok(g, x_in.stride(3))) {
      // With a bias the GEMM accumulates onto it (beta = 1); without, it writes C directly.
      if (bias.defined()) fill_bias<T>(bias, n_img, o, p, op);
      for (int64_t n = 0; n < n_img; ++n) {
        const conv_detail::ImplicitImage im =
            implicit_image(x_in.data<float>() + n * x_in.stride(0), c, h, w, x_in.stride(1), x_in.stride(2), g, ho, wo);
        implicit_gemm(o, p, k, wc.data<float>(), k, im, conv_detail::pack_col_avx512, bias.defined() ? 1.0f : 0.0f, op + n * o * p, p);
      }
      return;
    }
  }
  fill_bias<T>(bias, n_img, o, p, op);
  if (is_pointwise(g)) {
    // col would be x[n] itself: multiply it in place when its rows are contiguous pixel runs.
    const Tensor x = planes_are_rows(x_in) ? x_in : contiguous_copy(x_in);
    for (int64_t n = 0; n < n_img; ++n)
      gemm(Trans::no, Trans::no, o, p, k, T(1), wc.data<T>(), k, x.data<T>() + n * x.stride(0), x.stride(1), T(1), op + n * o * p, p);
    return;
  }
  Tensor col = empty({k, p}, x_in.dtype());  // the workspace, reused by every image (pool-cached)
  for (int64_t n = 0; n < n_img; ++n) {
    im2col(image_view<T>(x_in, n), g, ho, wo, col.data<T>());
    gemm(Trans::no, Trans::no, o, p, k, T(1), wc.data<T>(), k, col.data<T>(), p, T(1), op + n * o * p, p);
  }
}

template <typename T>
void conv2d_backward_typed(const Tensor& gy_in, const Tensor& x_in, const Tensor& w_in, const Conv2dGeometry& g,
                           const Tensor& gx, const Tensor& gw, const Tensor& gb) {
  const int64_t n_img = x_in.size(0), c = x_in.size(1), h = x_in.size(2), w = x_in.size(3), o = w_in.size(0);
  int64_t ho, wo;
  conv2d_output_size(g, h, w, ho, wo, "conv2d_backward");
  if (gy_in.shape() != Shape{n_img, o, ho, wo})
    throw std::invalid_argument("kernels/cpu/conv.cpp: conv2d_backward: grad_out " + shape_str(gy_in.shape()) + ", expected " + shape_str({n_img, o, ho, wo}));
  const int64_t k = c * g.kh * g.kw, p = ho * wo;
  const Tensor gyc = contiguous_copy(gy_in);
  const T* gy = gyc.data<T>();
  if (gb.defined()) { check_out(gb, {o}, "conv2d grad_bias"); bias_grad<T>(gy, n_img, o, p, gb); }
  if (!gx.defined() && !gw.defined()) return;
  if (gx.defined()) check_out(gx, x_in.shape(), "conv2d grad_x");
  if (gw.defined()) check_out(gw, w_in.shape(), "conv2d grad_w");
  const Tensor wc = contiguous_copy(w_in);
  const bool pointwise = is_pointwise(g);
  const Tensor x = pointwise && !planes_are_rows(x_in) ? contiguous_copy(x_in) : x_in;
  // Implicit GEMM (float, AVX-512): grad_w = grad_out[n] x col^T with col^T packed from x; and, for a
  // stride-1 conv, grad_x = the stride-1 conv of grad_out with the flipped, transposed kernel
  //   wf[c, o, a, b] = w[o, c, kh-1-a, kw-1-b],  padding (kh-1-ph, kw-1-pw),
  // which maps grad_out's Ho x Wo back onto H x W: grad_x[c, iy, ix] = sum w[o,c,i,j] gy[o, iy+ph-i, ix+pw-j].
  bool implicit_gw = false, implicit_gx = false;
  if constexpr (std::is_same_v<T, float>) {
    implicit_gw = !pointwise && implicit_ok(g, x.stride(3));
    implicit_gx = !pointwise && implicit_ok(g, 1) && g.sh == 1 && g.ph <= g.kh - 1 && g.pw <= g.kw - 1;
  }
  const bool need_col = !pointwise && ((gw.defined() && !implicit_gw) || (gx.defined() && !implicit_gx));
  Tensor col = need_col ? empty({k, p}, x_in.dtype()) : Tensor();
  Tensor wf;  // [C, O*kh*kw], the flipped kernel of the implicit input gradient
  Conv2dGeometry gf;
  if (gx.defined() && implicit_gx) {
    const int64_t kk = g.kh * g.kw, ok = o * kk;
    wf = empty({c, ok}, x_in.dtype());
    const T* src = wc.data<T>();
    T* dst = wf.data<T>();
    for (int64_t ci = 0; ci < c; ++ci)
      for (int64_t oi = 0; oi < o; ++oi)
        for (int64_t t = 0; t < kk; ++t) dst[ci * ok + oi * kk + t] = src[(oi * c + ci) * kk + (kk - 1 - t)];
    gf.kh = g.kh, gf.kw = g.kw, gf.ph = g.kh - 1 - g.ph, gf.pw = g.kw - 1 - g.pw;
  }
  for (int64_t n = 0; n < n_img; ++n) {
    const T* gyn = gy + n * o * p;
    if (gw.defined()) {
      if constexpr (std::is_same_v<T, float>) {
        if (implicit_gw) {
          const conv_detail::ImplicitImage im =
              implicit_image(x.data<float>() + n * x.stride(0), c, h, w, x.stride(1), x.stride(2), g, ho, wo);
          implicit_gemm(o, k, p, gyn, p, im, conv_detail::pack_col_t_avx512, n == 0 ? 0.0f : 1.0f, gw.data<float>(), k);
        }
      }
      if (!implicit_gw) {
        const T* b = pointwise ? x.data<T>() + n * x.stride(0) : col.data<T>();
        const int64_t ldb = pointwise ? x.stride(1) : p;
        if (!pointwise) im2col(image_view<T>(x, n), g, ho, wo, col.data<T>());
        gemm(Trans::no, Trans::yes, o, k, p, T(1), gyn, p, b, ldb, n == 0 ? T(0) : T(1), gw.data<T>(), k);
      }
    }
    if (gx.defined()) {
      T* gxn = gx.data<T>() + n * c * h * w;
      if constexpr (std::is_same_v<T, float>) {
        if (implicit_gx) {
          const conv_detail::ImplicitImage im = implicit_image(gyn, o, ho, wo, p, wo, gf, h, w);
          implicit_gemm(c, h * w, o * g.kh * g.kw, wf.data<float>(), o * g.kh * g.kw, im, conv_detail::pack_col_avx512, 0.0f, gxn, h * w);
        }
      }
      if (implicit_gx) continue;
      if (pointwise) {
        gemm(Trans::yes, Trans::no, k, p, o, T(1), wc.data<T>(), k, gyn, p, T(0), gxn, p);
      } else {
        gemm(Trans::yes, Trans::no, k, p, o, T(1), wc.data<T>(), k, gyn, p, T(0), col.data<T>(), p);
        std::fill(gxn, gxn + c * h * w, T(0));
        col2im(col.data<T>(), c, h, w, g, ho, wo, gxn);
      }
    }
  }
}

// The conv2d geometry that maps the transposed conv's output [Ho, Wo] back onto x's [H, W].
void check_transpose_geometry(const Conv2dGeometry& g, int64_t h, int64_t w, int64_t ho, int64_t wo, const char* op) {
  int64_t h2, w2;
  conv2d_output_size(g, ho, wo, h2, w2, op);
  if (h2 != h || w2 != w)
    throw std::invalid_argument(std::string("kernels/cpu/conv.cpp: ") + op + ": output " + std::to_string(ho) + "x" + std::to_string(wo) +
                                " does not map back onto the input " + std::to_string(h) + "x" + std::to_string(w) + " (output_padding >= stride?)");
}

template <typename T>
void conv_transpose2d_forward_typed(const Tensor& x_in, const Tensor& w_in, const Tensor& bias, const Conv2dGeometry& g, const Tensor& out) {
  const int64_t n_img = x_in.size(0), c = x_in.size(1), h = x_in.size(2), w = x_in.size(3), o = w_in.size(1);
  const int64_t ho = out.size(2), wo = out.size(3);
  check_out(out, {n_img, o, ho, wo}, "conv_transpose2d output");
  check_transpose_geometry(g, h, w, ho, wo, "conv_transpose2d");
  const int64_t kk = o * g.kh * g.kw, hw = h * w, po = ho * wo;
  const Tensor wc = contiguous_copy(w_in);  // [C, O*kh*kw]
  const Tensor x = contiguous_copy(x_in);   // [N, C, H*W] rows for the GEMM
  T* op = out.data<T>();
  fill_bias<T>(bias, n_img, o, po, op);
  if (is_pointwise(g)) {
    for (int64_t n = 0; n < n_img; ++n)
      gemm(Trans::yes, Trans::no, o, hw, c, T(1), wc.data<T>(), kk, x.data<T>() + n * c * hw, hw, T(1), op + n * o * po, po);
    return;
  }
  Tensor col = empty({kk, hw}, x_in.dtype());
  for (int64_t n = 0; n < n_img; ++n) {
    gemm(Trans::yes, Trans::no, kk, hw, c, T(1), wc.data<T>(), kk, x.data<T>() + n * c * hw, hw, T(0), col.data<T>(), hw);
    col2im(col.data<T>(), o, ho, wo, g, h, w, op + n * o * po);
  }
}

template <typename T>
void conv_transpose2d_backward_typed(const Tensor& gy, const Tensor& x_in, const Tensor& w_in, const Conv2dGeometry& g,
                                     const Tensor& gx, const Tensor& gw, const Tensor& gb) {
  const int64_t n_img = x_in.size(0), c = x_in.size(1), h = x_in.size(2), w = x_in.size(3), o = w_in.size(1);
  if (gy.dim() != 4 || gy.size(0) != n_img || gy.size(1) != o)
    throw std::invalid_argument("kernels/cpu/conv.cpp: conv_transpose2d_backward: grad_out " + shape_str(gy.shape()) + " does not match x " +
                                shape_str(x_in.shape()) + " and w " + shape_str(w_in.shape()));
  const int64_t ho = gy.size(2), wo = gy.size(3);
  check_transpose_geometry(g, h, w, ho, wo, "conv_transpose2d_backward");
  const int64_t kk = o * g.kh * g.kw, hw = h * w, po = ho * wo;
  if (gb.defined()) {
    check_out(gb, {o}, "conv_transpose2d grad_bias");
    const Tensor gyc = contiguous_copy(gy);
    bias_grad<T>(gyc.data<T>(), n_img, o, po, gb);
  }
  if (!gx.defined() && !gw.defined()) return;
  if (gx.defined()) check_out(gx, x_in.shape(), "conv_transpose2d grad_x");
  if (gw.defined()) check_out(gw, w_in.shape(), "conv_transpose2d grad_w");
  const Tensor wc = contiguous_copy(w_in);
  const Tensor x = gw.defined() ? contiguous_copy(x_in) : Tensor();
  Tensor col = empty({kk, hw}, x_in.dtype());
  for (int64_t n = 0; n < n_img; ++n) {
    im2col(image_view<T>(gy, n), g, h, w, col.data<T>());  // [O*kh*kw, H*W]
    if (gx.defined())
      gemm(Trans::no, Trans::no, c, hw, kk, T(1), wc.data<T>(), kk, col.data<T>(), hw, T(0), gx.data<T>() + n * c * hw, hw);
    if (gw.defined())
      gemm(Trans::no, Trans::yes, c, kk, hw, T(1), x.data<T>() + n * c * hw, hw, col.data<T>(), hw, n == 0 ? T(0) : T(1), gw.data<T>(), kk);
  }
}

}  // namespace

void conv2d_output_size(const Conv2dGeometry& g, int64_t h, int64_t w, int64_t& ho, int64_t& wo, const char* op) {
  if (g.kh < 1 || g.kw < 1 || g.sh < 1 || g.sw < 1 || g.ph < 0 || g.pw < 0)
    throw std::invalid_argument(std::string(op) + ": kernel and stride must be >= 1 and padding >= 0, got kernel " + std::to_string(g.kh) + "x" +
                                std::to_string(g.kw) + " stride " + std::to_string(g.sh) + "x" + std::to_string(g.sw) + " padding " +
                                std::to_string(g.ph) + "x" + std::to_string(g.pw));
  const int64_t eh = h + 2 * g.ph - g.kh, ew = w + 2 * g.pw - g.kw;
  if (h < 1 || w < 1 || eh < 0 || ew < 0)
    throw std::invalid_argument(std::string(op) + ": kernel " + std::to_string(g.kh) + "x" + std::to_string(g.kw) + " does not fit the input " +
                                std::to_string(h) + "x" + std::to_string(w) + " padded by " + std::to_string(g.ph) + "x" + std::to_string(g.pw));
  ho = eh / g.sh + 1;
  wo = ew / g.sw + 1;
}

void conv2d_forward(const Tensor& x, const Tensor& w, const Tensor& bias, const Conv2dGeometry& g, const Tensor& out) {
  VIGT_DISPATCH_FLOATING(x.dtype(), "conv2d", [&] { conv2d_forward_typed<scalar_t>(x, w, bias, g, out); });
}

void conv2d_backward(const Tensor& grad_out, const Tensor& x, const Tensor& w, const Conv2dGeometry& g,
                     const Tensor& grad_x, const Tensor& grad_w, const Tensor& grad_bias) {
  VIGT_DISPATCH_FLOATING(x.dtype(), "conv2d_backward", [&] { conv2d_backward_typed<scalar_t>(grad_out, x, w, g, grad_x, grad_w, grad_bias); });
}

void conv_transpose2d_forward(const Tensor& x, const Tensor& w, const Tensor& bias, const Conv2dGeometry& g, const Tensor& out) {
  VIGT_DISPATCH_FLOATING(x.dtype(), "conv_transpose2d", [&] { conv_transpose2d_forward_typed<scalar_t>(x, w, bias, g, out); });
}

void conv_transpose2d_backward(const Tensor& grad_out, const Tensor& x, const Tensor& w, const Conv2dGeometry& g,
                               const Tensor& grad_x, const Tensor& grad_w, const Tensor& grad_bias) {
  VIGT_DISPATCH_FLOATING(x.dtype(), "conv_transpose2d_backward",
                         [&] { conv_transpose2d_backward_typed<scalar_t>(grad_out, x, w, g, grad_x, grad_w, grad_bias); });
}

}  // namespace vigt::cpu
