// Bilinear / bicubic resize and antialiased bilinear downscale; see resize.h for the index rules.
//
// Both plain modes are separable: each output pixel (oh, ow) reads a small tap set rows(oh) x
// cols(ow) with weights wy * wx, so the per-axis taps are computed once per call (Ho + Wo entries)
// and every plane reuses them. Forward:  out = sum_i wy_i * (sum_j wx_j * x[row_i, col_j]), the
// inner sum over W first, in PyTorch's order. Backward is the transpose: each output gradient is
// spread onto the same taps with the same weights.
//
// Bicubic weights (Keys' cubic convolution, A = -0.75, PyTorch's get_cubic_upsample_coefficients),
// for the fractional offset t of the source coordinate from its floor:
//   w0 = k2(t + 1), w1 = k1(t), w2 = k1(1 - t), w3 = k2(2 - t)
//   k1(d) = ((A + 2) d - (A + 3)) d^2 + 1            for |d| <= 1
//   k2(d) = ((A d - 5A) d + 8A) d - 4A                for 1 < |d| < 2
// Derivation: docs/derivations/bilinear_resize.md
#include "kernels/cpu/resize.h"

#include <omp.h>

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>
#include <vector>

namespace vigt::cpu {

namespace {

constexpr int64_t kParallelElems = 1 << 14;

template <typename T>
struct Taps {
  int64_t idx[4];
  T w[4];
};

// PyTorch's area_pixel_compute_scale, in the tensor's dtype.
template <typename T>
T source_scale(const ResizeAxis& a) {
  if (a.align_corners) return a.out > 1 ? T(a.in - 1) / T(a.out - 1) : T(0);
  if (a.scale_factor && *a.scale_factor > 0) return T(1.0 / *a.scale_factor);
  return T(a.in) / T(a.out);
}

// PyTorch's area_pixel_compute_source_index.
template <typename T>
T source_index(T scale, int64_t i, bool align_corners, bool cubic) {
  if (align_corners) return scale * T(i);
  const T src = scale * (T(i) + T(0.5)) - T(0.5);
  return (!cubic && src < T(0)) ? T(0) : src;
}

// PyTorch's guard_index_and_lambda: floor, kept <= in - 1, and the fraction kept in [0, 1].
template <typename T>
void floor_and_fraction(T src, int64_t in, int64_t& i0, T& frac) {
  i0 = std::min(int64_t(std::floor(src)), in - 1);
  frac = std::min(std::max(src - T(i0), T(0)), T(1));
}

template <typename T>
std::vector<Taps<T>> axis_taps(ResizeMode mode, const ResizeAxis& a) {
  std::vector<Taps<T>> taps(size_t(a.out));
  const T scale = source_scale<T>(a);
  for (int64_t i = 0; i < a.out; ++i) {
    Taps<T>& t = taps[size_t(i)];
    if (mode == ResizeMode::bilinear) {
      if (a.in == a.out) {  // PyTorch's CPU kernel copies an axis whose size does not change
        t.idx[0] = t.idx[1] = i;
        t.w[0] = T(1), t.w[1] = T(0);
        continue;
      }
      int64_t i0;
      T l1;
      floor_and_fraction(source_index(scale, i, a.align_corners, false), a.in, i0, l1);
      t.idx[0] = i0;
      t.idx[1] = i0 + (i0 < a.in - 1 ? 1 : 0);
      t.w[0] = T(1) - l1;
      t.w[1] = l1;
    } else {
      int64_t i0;
      T f;
      floor_and_fraction(source_index(scale, i, a.align_corners, true), a.in, i0, f);
      const T A = T(-0.75);
      auto k1 = [A](T d) { return ((A + T(2)) * d - (A + T(3))) * d * d + T(1); };
      auto k2 = [A](T d) { return ((A * d - T(5) * A) * d + T(8) * A) * d - T(4) * A; };
      t.w[0] = k2(f + T(1));
      t.w[1] = k1(f);
      t.w[2] = k1(T(1) - f);
      t.w[3] = k2(T(2) - f);
      for (int j = 0; j < 4; ++j) t.idx[j] = std::clamp<int64_t>(i0 - 1 + j, 0, a.in - 1);
    }
  }
  return taps;
}

// Offset of plane p = n * C + c of a [N, C, ...] tensor with any strides.
inline int64_t plane_offset(const Tensor& t, int64_t p) { return (p / t.size(1)) * t.stride(0) + (p % t.size(1)) * t.stride(1); }

void check_4d(const Tensor& t, const Shape& expected, const char* what, bool need_contiguous) {
  if (t.shape() != expected || (need_contiguous && !t.is_contiguous()))
    throw std::invalid_argument(std::string("kernels/cpu/resize.cpp: ") + what + " must be " + (need_contiguous ? "a contiguous " : "") +
                                shape_str(expected) + ", got " + shape_str(t.shape()));
}

void check_axes(const Tensor& x4, const ResizeAxis& ah, const ResizeAxis& aw, const char* op) {
  if (x4.dim() != 4 || x4.size(2) != ah.in || x4.size(3) != aw.in || ah.out < 1 || aw.out < 1 || ah.in < 1 || aw.in < 1)
    throw std::invalid_argument(std::string("kernels/cpu/resize.cpp: ") + op + ": tensor " + shape_str(x4.shape()) + " does not match a resize " +
                                std::to_string(ah.in) + "x" + std::to_string(aw.in) + " -> " + std::to_string(ah.out) + "x" + std::to_string(aw.out));
}

template <typename T, int K>
void forward_typed(const Tensor& x, const std::vector<Taps<T>>& th, const std::vector<Taps<T>>& tw, const Tensor& out) {
  const int64_t planes = x.size(0) * x.size(1), ho = out.size(2), wo = out.size(3);
  const int64_t sh = x.stride(2), sw = x.stride(3);
  const T* xp = x.data<T>();
  T* op = out.data<T>();
  auto row = [&](int64_t r) {  // r = plane * Ho + oh
    const int64_t p = r / ho, oh = r % ho;
    const T* plane = xp + plane_offset(x, p);
    const Taps<T>& ty = th[size_t(oh)];
    T* dst = op + r * wo;
    for (int64_t ow = 0; ow < wo; ++ow) {
      const Taps<T>& tx = tw[size_t(ow)];
      T acc = T(0);
      for (int i = 0; i < K; ++i) {
        const T* src = plane + ty.idx[i] * sh;
        T t = src[tx.idx[0] * sw] * tx.w[0];
        for (int j = 1; j < K; ++j) t += src[tx.idx[j] * sw] * tx.w[j];
        acc = i == 0 ? t * ty.w[0] : acc + t * ty.w[i];
      }
      dst[ow] = acc;
    }
  };
  const int64_t rows = planes * ho;
  if (rows * wo >= kParallelElems && rows > 1 && !omp_in_parallel()) {
#pragma omp parallel for schedule(static)
    for (int64_t r = 0; r < rows; ++r) row(r);
  } else {
    for (int64_t r = 0; r < rows; ++r) row(r);
  }
}

template <typename T, int K>
void backward_typed(const Tensor& gy, const std::vector<Taps<T>>& th, const std::vector<Taps<T>>& tw, const Tensor& gx) {
  const int64_t planes = gx.size(0) * gx.size(1), h = gx.size(2), w = gx.size(3), ho = gy.size(2), wo = gy.size(3);
  const int64_t gsh = gy.stride(2), gsw = gy.stride(3);
  const T* gp = gy.data<T>();
  T* xp = gx.data<T>();
  auto plane = [&](int64_t p) {
    T* dst = xp + p * h * w;
    std::fill(dst, dst + h * w, T(0));
    const T* src = gp + plane_offset(gy, p);
    for (int64_t oh = 0; oh < ho; ++oh) {
      const Taps<T>& ty = th[size_t(oh)];
      for (int64_t ow = 0; ow < wo; ++ow) {
        const Taps<T>& tx = tw[size_t(ow)];
        const T g = src[oh * gsh + ow * gsw];
        for (int i = 0; i < K; ++i) {
          T* d = dst + ty.idx[i] * w;
          const T gi = g * ty.w[i];
          for (int j = 0; j < K; ++j) d[tx.idx[j]] += gi * tx.w[j];
        }
      }
    }
  };
  if (planes * ho * wo >= kParallelElems && planes > 1 && !omp_in_parallel()) {
#pragma omp parallel for schedule(static)
    for (int64_t p = 0; p < planes; ++p) plane(p);
  } else {
    for (int64_t p = 0; p < planes; ++p) plane(p);
  }
}

// --- antialiased bilinear --------------------------------------------------------------------------

// Per output index: the first input index, the tap count and max_taps weights (PyTorch's
// _compute_indices_min_size_weights_aa with the triangle filter, align_corners false). The mixed
// float/double arithmetic mirrors PyTorch's expressions (center and support are computed in double
// and stored in the dtype) so the tap ranges match at the boundaries.
template <typename T>
struct AaAxis {
  int64_t max_taps = 0;
  std::vector<int64_t> first, count;
  std::vector<T> w;  // out * max_taps
};

template <typename T>
AaAxis<T> aa_axis(int64_t in, int64_t out) {
  AaAxis<T> a;
  const T scale = T(in) / T(out);
  const T support = scale >= T(1) ? T(1.0 * double(scale)) : T(1.0);  // (interp_size / 2) * scale, interp_size = 2
  a.max_taps = int64_t(std::ceil(double(support))) * 2 + 1;
  const T invscale = scale >= T(1) ? T(1.0 / double(scale)) : T(1);
  a.first.resize(size_t(out));
  a.count.resize(size_t(out));
  a.w.assign(size_t(out * a.max_taps), T(0));
  for (int64_t i = 0; i < out; ++i) {
    const T center = T(double(scale) * (double(i) + 0.5));
    const int64_t xmin = std::max<int64_t>(int64_t(double(center - support) + 0.5), 0);
    int64_t xsize = std::min<int64_t>(int64_t(double(center + support) + 0.5), in) - xmin;
    xsize = std::clamp<int64_t>(xsize, 0, a.max_taps);
    T* w = a.w.data() + i * a.max_taps;
    T total = T(0);
    for (int64_t j = 0; j < xsize; ++j) {
      T d = T((double(T(double(j + xmin)) - center) + 0.5) * double(invscale));
      d = std::abs(d);
      w[j] = d < T(1) ? T(1) - d : T(0);
      total += w[j];
    }
    if (total != T(0))
      for (int64_t j = 0; j < xsize; ++j) w[j] /= total;
    a.first[size_t(i)] = xmin;
    a.count[size_t(i)] = xsize;
  }
  return a;
}

// One separable pass over a stack of planes: dst[p][r][c] = sum_j w[.][j] * src[p][...], filtering
// along columns (axis 1) or rows (axis 0). src has strides (plane via plane_offset, row, col);
// dst is contiguous [planes, rows_out, cols_out].
template <typename T>
void aa_pass(const T* src, const Tensor& src_t, int64_t s_row, int64_t s_col, int64_t planes, int64_t rows_out, int64_t cols_out,
             int axis, const AaAxis<T>& a, T* dst) {
  auto row = [&](int64_t r) {  // r = plane * rows_out + ro
    const int64_t p = r / rows_out, ro = r % rows_out;
    const T* base = src + plane_offset(src_t, p);
    T* d = dst + r * cols_out;
    for (int64_t co = 0; co < cols_out; ++co) {
      const int64_t o = axis == 1 ? co : ro;  // the filtered output index
      const T* w = a.w.data() + o * a.max_taps;
      const int64_t first = a.first[size_t(o)], n = a.count[size_t(o)];
      const T* s = axis == 1 ? base + ro * s_row + first * s_col : base + first * s_row + co * s_col;
      const int64_t step = axis == 1 ? s_col : s_row;
      T acc = n > 0 ? s[0] * w[0] : T(0);
      for (int64_t j = 1; j < n; ++j) acc += s[j * step] * w[j];
      d[co] = acc;
    }
  };
  const int64_t rows = planes * rows_out;
  if (rows * cols_out >= kParallelElems && rows > 1 && !omp_in_parallel()) {
#pragma omp parallel for schedule(static)
    for (int64_t r = 0; r < rows; ++r) row(r);
  } else {
    for (int64_t r = 0; r < rows; ++r) row(r);
  }
}

template <typename T>
void aa_forward_typed(const Tensor& x, int64_t ho, int64_t wo, const Tensor& out) {
  const int64_t n = x.size(0), c = x.size(1), h = x.size(2), w = x.size(3), planes = n * c;
  if (h == ho && w == wo) { copy_into(out, x); return; }
  Tensor src = x;
  if (w != wo) {
    const AaAxis<T> a = aa_axis<T>(w, wo);
    // The W pass writes straight into out when it is the only pass.
    Tensor dst = h == ho ? out : empty({n, c, h, wo}, x.dtype());
    aa_pass<T>(x.data<T>(), x, x.stride(2), x.stride(3), planes, h, wo, 1, a, dst.data<T>());
    src = dst;
  }
  if (h != ho) {
    const AaAxis<T> a = aa_axis<T>(h, ho);
    aa_pass<T>(src.data<T>(), src, src.stride(2), src.stride(3), planes, ho, wo, 0, a, out.data<T>());
  }
}

// The adjoint of aa_forward_typed: forward is out = V (x W^T) per plane (the W pass first), so
// grad_x = (V^T g) W. Each adjoint pass scatters one output row or column into the inputs its taps
// read, serially in output order within a plane; planes run in parallel - no atomics, fixed order.
template <typename T>
void aa_backward_typed(const Tensor& g, int64_t h, int64_t w, const Tensor& grad_x) {
  const int64_t n = g.size(0), c = g.size(1), ho = g.size(2), wo = g.size(3), planes = n * c;
  Tensor gc = contiguous_copy(g);
  Tensor rows_done = gc;  // [n, c, h, wo] after undoing the H pass
  if (h != ho) {
    const AaAxis<T> a = aa_axis<T>(h, ho);
    rows_done = zeros({n, c, h, wo}, g.dtype());
    const T* src = gc.data<T>();
    T* dst = rows_done.data<T>();
#pragma omp parallel for schedule(static) if (planes * h * wo >= kParallelElems && !omp_in_parallel())
    for (int64_t p = 0; p < planes; ++p)
      for (int64_t o = 0; o < ho; ++o) {
        const T* wt = a.w.data() + o * a.max_taps;
        const T* srow = src + (p * ho + o) * wo;
        for (int64_t j = 0; j < a.count[size_t(o)]; ++j) {
          T* drow = dst + (p * h + a.first[size_t(o)] + j) * wo;
          for (int64_t col = 0; col < wo; ++col) drow[col] += wt[j] * srow[col];
        }
      }
  }
  Tensor result = rows_done;  // [n, c, h, w]
  if (w != wo) {
    const AaAxis<T> a = aa_axis<T>(w, wo);
    result = zeros({n, c, h, w}, g.dtype());
    const T* src = rows_done.data<T>();
    T* dst = result.data<T>();
#pragma omp parallel for schedule(static) if (planes * h * w >= kParallelElems && !omp_in_parallel())
    for (int64_t r = 0; r < planes * h; ++r)
      for (int64_t o = 0; o < wo; ++o) {
        const T* wt = a.w.data() + o * a.max_taps;
        const T v = src[r * wo + o];
        T* drow = dst + r * w + a.first[size_t(o)];
        for (int64_t j = 0; j < a.count[size_t(o)]; ++j) drow[j] += wt[j] * v;
      }
  }
  copy_into(grad_x, result);
}

}  // namespace

int64_t resize_output_size(int64_t in, double scale_factor) {
  if (!(scale_factor > 0)) throw std::invalid_argument("interpolate: scale_factor must be positive, got " + std::to_string(scale_factor));
  return int64_t(std::floor(double(in) * scale_factor));
}

void resize_forward(ResizeMode mode, const Tensor& x, const ResizeAxis& ah, const ResizeAxis& aw, const Tensor& out) {
  check_axes(x, ah, aw, "resize_forward");
  check_4d(out, {x.size(0), x.size(1), ah.out, aw.out}, "resize output", true);
  VIGT_DISPATCH_FLOATING(x.dtype(), "interpolate", [&] {
    const auto th = axis_taps<scalar_t>(mode, ah), tw = axis_taps<scalar_t>(mode, aw);
    if (mode == ResizeMode::bilinear) forward_typed<scalar_t, 2>(x, th, tw, out);
    else forward_typed<scalar_t, 4>(x, th, tw, out);
  });
}

void resize_backward(ResizeMode mode, const Tensor& grad_out, const ResizeAxis& ah, const ResizeAxis& aw, const Tensor& grad_x) {
  check_axes(grad_x, ah, aw, "resize_backward");
  check_4d(grad_x, grad_x.shape(), "resize grad_x", true);
  check_4d(grad_out, {grad_x.size(0), grad_x.size(1), ah.out, aw.out}, "resize grad_out", false);
  VIGT_DISPATCH_FLOATING(grad_x.dtype(), "interpolate_backward", [&] {
    const auto th = axis_taps<scalar_t>(mode, ah), tw = axis_taps<scalar_t>(mode, aw);
    if (mode == ResizeMode::bilinear) backward_typed<scalar_t, 2>(grad_out, th, tw, grad_x);
    else backward_typed<scalar_t, 4>(grad_out, th, tw, grad_x);
  });
}

void resize_bilinear_antialias_forward(const Tensor& x, int64_t out_h, int64_t out_w, const Tensor& out) {
  if (x.dim() != 4 || out_h < 1 || out_w < 1)
    throw std::invalid_argument("kernels/cpu/resize.cpp: antialiased bilinear: x must be [N, C, H, W] and the size positive, got " +
                                shape_str(x.shape()) + " -> " + std::to_string(out_h) + "x" + std::to_string(out_w));
  check_4d(out, {x.size(0), x.size(1), out_h, out_w}, "antialiased resize output", true);
  VIGT_DISPATCH_FLOATING(x.dtype(), "interpolate_bilinear_antialias", [&] { aa_forward_typed<scalar_t>(x, out_h, out_w, out); });
}

void resize_bilinear_antialias_backward(const Tensor& grad_out, const Tensor& grad_x) {
  if (grad_out.dim() != 4 || grad_x.dim() != 4 || grad_out.size(0) != grad_x.size(0) || grad_out.size(1) != grad_x.size(1))
    throw std::invalid_argument("kernels/cpu/resize.cpp: antialiased bilinear backward: grad_out " + shape_str(grad_out.shape()) +
                                " does not match grad_x " + shape_str(grad_x.shape()));
  VIGT_DISPATCH_FLOATING(grad_x.dtype(), "interpolate_bilinear_antialias_backward",
                         [&] { aa_backward_typed<scalar_t>(grad_out, grad_x.size(2), grad_x.size(3), grad_x); });
}

}  // namespace vigt::cpu
