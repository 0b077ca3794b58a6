// Layer norm kernels; formulas and the determinism argument are in layer_norm.h and
// kernels/cpu/layer_norm.h.
#include "kernels/cuda/launch.cuh"
#include "kernels/cuda/layer_norm.h"

namespace vigt::cuda {

namespace {

using detail::RowIndexer;

constexpr int kRowThreads = 128;
constexpr int64_t kRowChunk = 64;  // rows per partial of the dw/db column sums

[[noreturn]] void fail(const std::string& what) { throw std::invalid_argument("kernels/cuda/layer_norm.cu: " + what); }

void check_vector(const Tensor& t, int64_t c, DType dtype, const char* what) {
  if (!t.defined()) return;
  if (t.dim() != 1 || t.shape()[0] != c) fail(std::string(what) + " has shape " + shape_str(t.shape()) + ", expected [" + std::to_string(c) + "]");
  if (t.dtype() != dtype) fail(std::string(what) + " dtype differs from x");
}

void check_stats(const Tensor& x, const Tensor& mean, const Tensor& rstd) {
  const Shape rows(x.shape().begin(), x.shape().end() - 1);
  for (const Tensor* t : {&mean, &rstd})
    if (t->shape() != rows || !t->is_contiguous() || t->dtype() != x.dtype())
      fail("mean/rstd must be contiguous " + shape_str(rows) + " tensors of x's dtype, got " + shape_str(t->shape()));
}

// p: rows of the last dim for [x, y]; w, b: [C] with strides sw, sb, or null; mean, rstd: [rows]
// contiguous outputs (row r at index r). One block per row.
template <typename T>
__global__ void forward_kernel(RowIndexer<2> p, const T* x, const T* w, int64_t sw, const T* b, int64_t sb, double eps, T* y, T* mean,
                               T* rstd) {
  __shared__ double scratch[kRowThreads];
  const int64_t n = p.len, sx = p.step[0], sy = p.step[1];
  for (int64_t r = blockIdx.x; r < p.rows; r += gridDim.x) {
    int64_t off[2];
    p.offsets(r, off);
    const T* xr = x + off[0];
    T* yr = y + off[1];
    double s = 0;
    for (int64_t i = threadIdx.x; i < n; i += blockDim.x) s += double(xr[i * sx]);
    const double mu = detail::block_sum(s, scratch) / double(n);
    double ss = 0;
    for (int64_t i = threadIdx.x; i < n; i += blockDim.x) {
      const double d = double(xr[i * sx]) - mu;
      ss += d * d;
    }
    const double rs = 1.0 / sqrt(detail::block_sum(ss, scratch) / double(n) + eps);
    if (threadIdx.x == 0) {
      mean[r] = T(mu);
      rstd[r] = T(rs);
    }
    const T mu_t = T(mu), rs_t = T(rs);
    for (int64_t i = threadIdx.x; i < n; i += blockDim.x) {
      T v = (xr[i * sx] - mu_t) * rs_t;
      if (w) v *= w[i * sw];
      if (b) v += b[i * sb];
      yr[i * sy] = v;
    }
  }
}

// p: rows for [g, x, gx]; w: [C] stride sw or null; mean, rstd: the forward's [rows] statistics;
// gx: result, any strides. One block per row.
template <typename T>
__global__ void backward_dx_kernel(RowIndexer<3> p, const T* g, const T* x, const T* w, int64_t sw, const T* mean, const T* rstd, T* gx) {
  __shared__ double scratch[kRowThreads];
  const int64_t n = p.len, sg = p.step[0], sx = p.step[1], sgx = p.step[2];
  for (int64_t r = blockIdx.x; r < p.rows; r += gridDim.x) {
    int64_t off[3];
    p.offsets(r, off);
    const T* gr = g + off[0];
    const T* xr = x + off[1];
    T* gxr = gx + off[2];
    const T mu = mean[r], rs = rstd[r];
    double sum_d = 0, sum_dx = 0;
    for (int64_t i = threadIdx.x; i < n; i += blockDim.x) {
      const T xhat = (xr[i * sx] - mu) * rs;
      const T d = w ? gr[i * sg] * w[i * sw] : gr[i * sg];
      sum_d += double(d);
      sum_dx += double(d) * double(xhat);
    }
    const T mean_d = T(detail::block_sum(sum_d, scratch) / double(n));
    const T mean_dx = T(detail::block_sum(sum_dx, scratch) / double(n));
    for (int64_t i = threadIdx.x; i < n; i += blockDim.x) {
      const T xhat = (xr[i * sx] - mu) * rs;
      const T d = w ? gr[i * sg] * w[i * sw] : gr[i * sg];
      gxr[i * sgx] = rs * (d - mean_d - xhat * mean_dx);
    }
  }
}

// grid (ceil(C / 256), chunks): thread c of chunk k sums column c over rows [k*kRowChunk, ...) in
// order, into pw/pb [chunks, C] (double, row-major); p: rows for [g, x, -]; mean, rstd: [rows].
template <typename T>
__global__ void backward_dwdb_partial(RowIndexer<3> p, const T* g, const T* x, const T* mean, const T* rstd, double* pw, double* pb) {
  const int64_t c = int64_t(blockIdx.x) * blockDim.x + threadIdx.x;
  const int64_t n = p.len;
  if (c >= n) return;
  const int64_t r0 = int64_t(blockIdx.y) * kRowChunk, r1 = min(p.rows, r0 + kRowChunk);
  double aw = 0, ab = 0;
  for (int64_t r = r0; r < r1; ++r) {
    int64_t off[3];
    p.offsets(r, off);
    const T gv = g[off[0] + c * p.step[0]];
    const T xhat = (x[off[1] + c * p.step[1]] - mean[r]) * rstd[r];
    aw += double(gv) * double(xhat);
    ab += double(gv);
  }
  pw[int64_t(blockIdx.y) * n + c] = aw;
  pb[int64_t(blockIdx.y) * n + c] = ab;
}

// gw[c * sgw] / gb[c * sgb] (either null) = sum over k of pw/pb [k, c], k in order; n = C.
template <typename T>
__global__ void backward_dwdb_final(const double* pw, const double* pb, int64_t chunks, int64_t n, T* gw, int64_t sgw, T* gb, int64_t sgb) {
  const int64_t c = int64_t(blockIdx.x) * blockDim.x + threadIdx.x;
  if (c >= n) return;
  double aw = 0, ab = 0;
  for (int64_t k = 0; k < chunks; ++k) {
    aw += pw[k * n + c];
    ab += pb[k * n + c];
  }
  if (gw) gw[c * sgw] = T(aw);
  if (gb) gb[c * sgb] = T(ab);
}

unsigned row_blocks(int64_t rows) { return unsigned(std::max<int64_t>(1, std::min<int64_t>(rows, 65536))); }

}  // namespace

void layer_norm_forward(const Tensor& x, const Tensor& weight, const Tensor& bias, double eps, const Tensor& y,
                        const Tensor& mean, const Tensor& rstd) {
  detail::require_cuda("layer_norm", {&x, &weight, &bias, &y, &mean, &rstd});
  if (x.dim() < 1) fail("layer_norm: x must have at least one dim");
  const int64_t c = x.shape().back();
  if (c == 0) fail("layer_norm: the normalized dim has size 0");
  if (y.shape() != x.shape() || y.dtype() != x.dtype()) fail("layer_norm: y must match x's shape and dtype");
  check_vector(weight, c, x.dtype(), "weight");
  check_vector(bias, c, x.dtype(), "bias");
  check_stats(x, mean, rstd);
  const auto p = detail::make_row_indexer<2>(x.shape(), x.dim() - 1, {&x.strides(), &y.strides()}, "layer_norm");
  if (p.rows == 0) return;
  VIGT_CUDA_DISPATCH_FLOATING(x.dtype(), "layer_norm", [&] {
    using T = scalar_t;
    forward_kernel<T><<<row_blocks(p.rows), kRowThreads>>>(p, x.data<T>(), weight.defined() ? weight.data<T>() : nullptr,
                                                           weight.defined() ? weight.strides()[0] : 0, bias.defined() ? bias.data<T>() : nullptr,
                                                           bias.defined() ? bias.strides()[0] : 0, eps, y.data<T>(), mean.data<T>(), rstd.data<T>());
    detail::check_launch("layer_norm_forward");
  });
}

void layer_norm_backward(const Tensor& grad_y, const Tensor& x, const Tensor& weight, const Tensor& mean,
                         const Tensor& rstd, const Tensor& grad_x, const Tensor& grad_weight, const Tensor& grad_bias) {
  detail::require_cuda("layer_norm_backward", {&grad_y, &x, &weight, &mean, &rstd, &grad_x, &grad_weight, &grad_bias});
  if (x.dim() < 1 || x.shape().back() == 0) fail("layer_norm_backward: bad x shape " + shape_str(x.shape()));
  const int64_t c = x.shape().back();
  if (grad_y.shape() != x.shape() || grad_x.shape() != x.shape()) fail("layer_norm_backward: grad_y and grad_x must have x's shape " + shape_str(x.shape()));
  if (grad_y.dtype() != x.dtype() || grad_x.dtype() != x.dtype()) fail("layer_norm_backward: dtypes differ");
  check_vector(weight, c, x.dtype(), "weight");
  check_vector(grad_weight, c, x.dtype(), "grad_weight");
  check_vector(grad_bias, c, x.dtype(), "grad_bias");
  check_stats(x, mean, rstd);
  const auto p = detail::make_row_indexer<3>(x.shape(), x.dim() - 1, {&grad_y.strides(), &x.strides(), &grad_x.strides()}, "layer_norm_backward");
  VIGT_CUDA_DISPATCH_FLOATING(x.dtype(), "layer_norm_backward", [&] {
    using T = scalar_t;
    const T* wp = weight.defined() ? weight.data<T>() : nullptr;
    const int64_t sw = weight.defined() ? weight.strides()[0] : 0;
    if (p.rows > 0) {
      backward_dx_kernel<T><<<row_blocks(p.rows), kRowThreads>>>(p, grad_y.data<T>(), x.data<T>(), wp, sw, mean.data<T>(), rstd.data<T>(), grad_x.data<T>());
      detail::check_launch("layer_norm_backward_dx");
    }
    if (!grad_weight.defined() && !grad_bias.defined()) return;
    const int64_t chunks = std::max<int64_t>(1, (p.rows + kRowChunk - 1) / kRowChunk);
    if (chunks > 65535) fail("layer_norm_backward: too many rows " + std::to_string(p.rows));
    Tensor partial = zeros({2, chunks, c}, DType::f64, Device::cuda);  // zeros: a 0-row input sums to 0
    double* pw = partial.data<double>();
    double* pb = pw + chunks * c;
    const dim3 grid(unsigned((c + 255) / 256), unsigned(chunks));
    if (p.rows > 0) {
      backward_dwdb_partial<T><<<grid, 256>>>(p, grad_y.data<T>(), x.data<T>(), mean.data<T>(), rstd.data<T>(), pw, pb);
      detail::check_launch("layer_norm_backward_dwdb_partial");
    }
    backward_dwdb_final<T><<<unsigned((c + 255) / 256), 256>>>(pw, pb, chunks, c, grad_weight.defined() ? grad_weight.data<T>() : nullptr,
                                                               grad_weight.defined() ? grad_weight.strides()[0] : 0,
                                                               grad_bias.defined() ? grad_bias.data<T>() : nullptr,
                                                               grad_bias.defined() ? grad_bias.strides()[0] : 0);
    detail::check_launch("layer_norm_backward_dwdb_final");
  });
}

}  // namespace vigt::cuda
