// Resizing as two banded passes with cached per-axis interpolation weights; see resize.h.
#include "kernels/cuda/resize.h"

#include <map>
#include <mutex>
#include <optional>
#include <tuple>

#include "kernels/cuda/int_divider.h"
#include "kernels/cuda/launch.cuh"
#include "tensor/view.h"

namespace vigt::cuda {

namespace {

// One axis as bands: row r of the [rows, cols] matrix is nonzero only in columns
// start[r] .. start[r] + count[r] - 1, whose weights are weights[r, 0 .. count[r]) (width = the
// widest band; the rest of each row of `weights` is zero and never read).
struct Bands {
  Tensor start, count;  // [rows] i32, on the device
  Tensor weights;       // [rows, width], the resized dtype, on the device
  int64_t rows = 0, width = 0;
};

// Key: mode (0 bilinear, 1 bicubic, 2 antialiased bilinear), in, out, align_corners, scale, dtype,
// and whether the bands are of A (forward) or of A^T (backward).
using AxisKey = std::tuple<int, int64_t, int64_t, bool, std::optional<double>, DType, bool>;

// A [out, in] as resp[i][o] = A[o, i]: column i of A is the CPU resize of the unit impulse at i.
Tensor impulse_responses(int mode, const ResizeAxis& axis, DType dtype) {
  // planes [1, in, in, 1]: plane i holds the impulse at row i; the W axis (1 -> 1) is copied.
  Tensor eye = zeros({1, axis.in, axis.in, 1}, dtype);
  for (int64_t i = 0; i < axis.in; ++i) vigt::fill(view::select(view::select(view::select(view::select(eye, 0, 0), 0, i), 0, i), 0, 0), 1.0);
  Tensor resp = empty({1, axis.in, axis.out, 1}, dtype);  // resp[0, i, o, 0] = A[o, i]
  if (mode == 2) {
    cpu::resize_bilinear_antialias_forward(eye, axis.out, 1, resp);
  } else {
    const ResizeAxis unit{1, 1, false, std::nullopt};
    cpu::resize_forward(mode == 0 ? ResizeMode::bilinear : ResizeMode::bicubic, eye, axis, unit, resp);
  }
  return view::reshape_view(resp, {axis.in, axis.out});
}

// The bands of A (transposed = false: rows are outputs) or of A^T (rows are inputs), made once per key
// from the CPU's own weights, so both devices use the same numbers (clamped taps already summed).
const Bands& axis_bands(int mode, const ResizeAxis& axis, DType dtype, bool transposed) {
  static std::mutex mutex;
  static std::map<AxisKey, Bands>* cache = new std::map<AxisKey, Bands>;  // never destroyed: device memory outlives statics
  const AxisKey key{mode, axis.in, axis.out, axis.align_corners, axis.scale_factor, dtype, transposed};
  std::lock_guard<std::mutex> lock(mutex);
  auto it = cache->find(key);
  if (it != cache->end()) return it->second;
  const Tensor resp = cast(impulse_responses(mode, axis, dtype), DType::f64);  // [in, out]
  const double* r = resp.data<double>();
  const int64_t rows = transposed ? axis.in : axis.out, cols = transposed ? axis.out : axis.in;
  auto at = [&](int64_t row, int64_t col) { return transposed ? r[row * axis.out + col] : r[col * axis.out + row]; };
  std::vector<int64_t> first(rows, 0), len(rows, 0);
  int64_t width = 1;
  for (int64_t row = 0; row < rows; ++row) {
    int64_t lo = -1, hi = -1;
    for (int64_t col = 0; col < cols; ++col)
      if (at(row, col) != 0) {
        if (lo < 0) lo = col;
        hi = col;
      }
    if (lo >= 0) first[row] = lo, len[row] = hi - lo + 1;
    width = std::max(width, len[row]);
  }
  Tensor w = zeros({rows, width}, DType::f64), st = empty({rows}, DType::i32), ct = empty({rows}, DType::i32);
  for (int64_t row = 0; row < rows; ++row) {
    st.data<int32_t>()[row] = int32_t(first[row]);
    ct.data<int32_t>()[row] = int32_t(len[row]);
    for (int64_t k = 0; k < len[row]; ++k) w.data<double>()[row * width + k] = at(row, first[row] + k);
  }
  Bands b;
  b.rows = rows;
  b.width = width;
  b.start = to_device(st, Device::cuda);
  b.count = to_device(ct, Device::cuda);
  b.weights = to_device(cast(w, dtype), Device::cuda);  // the CPU's weights were of this dtype: exact
  return cache->emplace(key, std::move(b)).first->second;
}

// One pass along the middle dim of [P, L_in, Q] -> [P, L_out, Q]:
//   out[p, o, q] = sum_{k < count[o]} w[o, k] * in[p * sp + (start[o] + k) * sl + q * sq]
// in: any strides (sp, sl, sq, in elements); out: contiguous; start, count: [L_out] i32; w: [L_out,
// width]. One thread an output, the taps summed in k order in T (f32 or f64). Threads of a warp take
// consecutive q (the H pass: coalesced along the row) or consecutive o (the W pass, Q = 1: neighbouring
// outputs read neighbouring inputs). n = P * L_out * Q < 2^31 (the host checks): 32-bit dividers.
template <typename T>
__global__ void band_pass_kernel(int64_t n, detail::IntDivider div_q, detail::IntDivider div_o, const T* __restrict__ in, int64_t sp, int64_t sl,
                                 int64_t sq, const int32_t* __restrict__ start, const int32_t* __restrict__ count, const T* __restrict__ w,
                                 int64_t width, T* __restrict__ out) {
  for (int64_t i = int64_t(blockIdx.x) * blockDim.x + threadIdx.x; i < n; i += int64_t(gridDim.x) * blockDim.x) {
    const uint32_t po = div_q.quotient(uint32_t(i)), q = uint32_t(i) - po * div_q.divisor;
    const uint32_t p = div_o.quotient(po), o = po - p * div_o.divisor;
    const T* x = in + int64_t(p) * sp + int64_t(start[o]) * sl + int64_t(q) * sq;
    const T* wo = w + int64_t(o) * width;
    T acc = 0;
    for (int k = 0; k < count[o]; ++k) acc += wo[k] * x[int64_t(k) * sl];
    out[i] = acc;
  }
}

void band_pass(const Tensor& in, int64_t p_count, int64_t sp, int64_t sl, int64_t sq, int64_t q_count, const Bands& b, const Tensor& out) {
  const int64_t n = p_count * b.rows * q_count;
  if (n == 0) return;
  if (n >= detail::kNarrowIndexLimit)
    throw std::invalid_argument("kernels/cuda/resize.cu: a resize pass of " + std::to_string(n) + " outputs (at most 2^31 - 1)");
  VIGT_CUDA_DISPATCH_FLOATING(in.dtype(), "resize", [&] {
    band_pass_kernel<scalar_t><<<detail::grid_for(n), detail::kThreads>>>(
        n, detail::IntDivider(uint64_t(q_count)), detail::IntDivider(uint64_t(b.rows)), static_cast<const scalar_t*>(in.raw_data()), sp, sl, sq,
        b.start.data<int32_t>(), b.count.data<int32_t>(), static_cast<const scalar_t*>(b.weights.raw_data()), b.width,
        static_cast<scalar_t*>(out.raw_data()));
    detail::check_launch("band_pass_kernel");
  });
}

void check(const char* op, const Tensor& x, const Tensor& out) {
  if (x.device() != Device::cuda || out.device() != Device::cuda) throw std::invalid_argument(std::string("kernels/cuda/resize.cu: ") + op + ": cuda tensors expected");
  if (x.dim() != 4 || out.dim() != 4 || x.size(0) != out.size(0) || x.size(1) != out.size(1) || x.dtype() != out.dtype())
    throw std::invalid_argument(std::string("kernels/cuda/resize.cu: ") + op + ": x " + shape_str(x.shape()) + " and out " + shape_str(out.shape()) +
                                " must be [N, C, ., .] of one dtype");
  if (!out.is_contiguous()) throw std::invalid_argument(std::string("kernels/cuda/resize.cu: ") + op + ": out must be contiguous");
}

// out [N, C, Ho, Wo] = Ay x[N, C, H, W] Ax^T with the bands of Ax ([Wo, W] rows) and Ay ([Ho, H]):
// the W pass first, as the CPU's antialias, into t [N, C, H, Wo]; x may have any strides.
void apply_separable(const Tensor& x, const Bands& by, const Bands& bx, const Tensor& out) {
  const int64_t n = x.size(0), c = x.size(1), h = x.size(2), ho = out.size(2), wo = out.size(3);
  if (by.rows != ho || bx.rows != wo) throw std::logic_error("kernels/cuda/resize.cu: bands do not match the output");
  const Tensor xc = x.stride(0) == c * x.stride(1) && x.stride(1) == h * x.stride(2) ? x : contiguous_copy(x);  // (n, c, h) as one dim
  Tensor t = empty({n, c, h, wo}, x.dtype(), Device::cuda);
  band_pass(xc, n * c * h, xc.stride(2), xc.stride(3), 0, 1, bx, t);
  band_pass(t, n * c, h * wo, wo, 1, wo, by, out);
}

}  // namespace

void resize_forward(ResizeMode mode, const Tensor& x, const ResizeAxis& ah, const ResizeAxis& aw, const Tensor& out) {
  check("resize_forward", x, out);
  if (x.size(2) != ah.in || x.size(3) != aw.in || out.size(2) != ah.out || out.size(3) != aw.out)
    throw std::invalid_argument("kernels/cuda/resize.cu: resize_forward: shapes " + shape_str(x.shape()) + " -> " + shape_str(out.shape()) + " do not match the axes");
  if (out.numel() == 0) return;
  const int m = mode == ResizeMode::bilinear ? 0 : 1;
  apply_separable(x, axis_bands(m, ah, x.dtype(), false), axis_bands(m, aw, x.dtype(), false), out);
}

void resize_backward(ResizeMode mode, const Tensor& grad_out, const ResizeAxis& ah, const ResizeAxis& aw, const Tensor& grad_x) {
  check("resize_backward", grad_out, grad_x);
  if (grad_x.numel() == 0) return;
  const int m = mode == ResizeMode::bilinear ? 0 : 1;
  // grad_x = Ay^T grad_out Ax: the same passes with the bands of the transposed matrices (a gather:
  // each input's gradient sums the outputs it fed, in order, with no atomics).
  apply_separable(grad_out, axis_bands(m, ah, grad_out.dtype(), true), axis_bands(m, aw, grad_out.dtype(), true), grad_x);
}

void resize_bilinear_antialias_forward(const Tensor& x, int64_t out_h, int64_t out_w, const Tensor& out) {
  check("resize_bilinear_antialias_forward", x, out);
  if (out.size(2) != out_h || out.size(3) != out_w) throw std::invalid_argument("kernels/cuda/resize.cu: antialias: out shape " + shape_str(out.shape()));
  if (out.numel() == 0) return;
  apply_separable(x, axis_bands(2, {x.size(2), out_h, false, std::nullopt}, x.dtype(), false), axis_bands(2, {x.size(3), out_w, false, std::nullopt}, x.dtype(), false), out);
}

void resize_bilinear_antialias_backward(const Tensor& grad_out, const Tensor& grad_x) {
  check("resize_bilinear_antialias_backward", grad_out, grad_x);
  if (grad_x.numel() == 0) return;
  apply_separable(grad_out, axis_bands(2, {grad_x.size(2), grad_out.size(2), false, std::nullopt}, grad_out.dtype(), true),
                  axis_bands(2, {grad_x.size(3), grad_out.size(3), false, std::nullopt}, grad_out.dtype(), true), grad_x);
}

}  // namespace vigt::cuda
