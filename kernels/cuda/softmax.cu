// Softmax / log-softmax: one block of kRowThreads threads per row (grid-stride over rows). Each
// thread takes row elements t, t + kRowThreads, ...; the max and the double-precision sums go
// through a fixed shared-memory tree, so results are deterministic. Formulas: kernels/cpu/softmax.h.
#include "kernels/cuda/launch.cuh"
#include "kernels/cuda/softmax.h"

namespace vigt::cuda {

namespace {

using detail::RowIndexer;

constexpr int kRowThreads = 128;

void check_shapes(const char* op, const Tensor& a, const Tensor& b, int64_t dim) {
  detail::require_cuda(op, {&a, &b});
  if (a.shape() != b.shape())
    throw std::invalid_argument(std::string("kernels/cuda/softmax.cu: ") + op + ": shapes " + shape_str(a.shape()) + " and " + shape_str(b.shape()) + " differ");
  if (a.dtype() != b.dtype()) throw std::invalid_argument(std::string("kernels/cuda/softmax.cu: ") + op + ": dtypes differ");
  if (dim < 0 || dim >= std::max<int64_t>(a.dim(), 1))
    throw std::invalid_argument(std::string("kernels/cuda/softmax.cu: ") + op + ": dim " + std::to_string(dim) + " out of range for " + shape_str(a.shape()));
}

// p: rows along dim for [x, y] (base offsets per row, steps along the row); x: input, y: output,
// both any strides; log_form: log_softmax instead of softmax. One block per row.
template <typename T>
__global__ void forward_kernel(RowIndexer<2> p, const T* x, T* y, bool log_form) {
  __shared__ double dscratch[kRowThreads];
  __shared__ T tscratch[kRowThreads];
  const int64_t n = p.len, sx = p.step[0], sy = p.step[1];
  for (int64_t r = blockIdx.x; r < p.rows; r += gridDim.x) {
    int64_t off[2];
    p.offsets(r, off);
    const T* xr = x + off[0];
    T* yr = y + off[1];
    T m = T(-INFINITY);
    double nan = 0;
    for (int64_t i = threadIdx.x; i < n; i += blockDim.x) {
      const T v = xr[i * sx];
      if (v != v) nan = 1;
      m = v > m ? v : m;
    }
    m = detail::block_max(m, tscratch);
    nan = detail::block_sum(nan, dscratch);
    if (nan > 0) {
      for (int64_t i = threadIdx.x; i < n; i += blockDim.x) yr[i * sy] = T(NAN);
      continue;
    }
    double s = 0;
    for (int64_t i = threadIdx.x; i < n; i += blockDim.x) s += double(exp(xr[i * sx] - m));
    s = detail::block_sum(s, dscratch);
    if (log_form) {
      const T log_s = T(log(s));
      for (int64_t i = threadIdx.x; i < n; i += blockDim.x) yr[i * sy] = (xr[i * sx] - m) - log_s;
    } else {
      const T inv = T(1.0 / s);
      for (int64_t i = threadIdx.x; i < n; i += blockDim.x) yr[i * sy] = exp(xr[i * sx] - m) * inv;
    }
  }
}

// p: rows for [g, y, gx]; g: incoming gradient, y: the forward output, gx: result; any strides.
template <typename T>
__global__ void backward_kernel(RowIndexer<3> p, const T* g, const T* y, T* gx, bool log_form) {
  __shared__ double dscratch[kRowThreads];
  const int64_t n = p.len, sg = p.step[0], sy = p.step[1], sgx = p.step[2];
  for (int64_t r = blockIdx.x; r < p.rows; r += gridDim.x) {
    int64_t off[3];
    p.offsets(r, off);
    const T* gr = g + off[0];
    const T* yr = y + off[1];
    T* gxr = gx + off[2];
    double acc = 0;
    if (log_form) {
      for (int64_t i = threadIdx.x; i < n; i += blockDim.x) acc += double(gr[i * sg]);
    } else {
      for (int64_t i = threadIdx.x; i < n; i += blockDim.x) acc += double(gr[i * sg]) * double(yr[i * sy]);
    }
    const T s = T(detail::block_sum(acc, dscratch));
    if (log_form) {
      for (int64_t i = threadIdx.x; i < n; i += blockDim.x) gxr[i * sgx] = gr[i * sg] - exp(yr[i * sy]) * s;
    } else {
      for (int64_t i = threadIdx.x; i < n; i += blockDim.x) gxr[i * sgx] = yr[i * sy] * (gr[i * sg] - s);
    }
  }
}

unsigned row_blocks(int64_t rows) { return unsigned(std::max<int64_t>(1, std::min<int64_t>(rows, 65536))); }

void forward(const Tensor& x, int64_t dim, const Tensor& y, bool log_form) {
  const char* op = log_form ? "log_softmax" : "softmax";
  check_shapes(op, x, y, dim);
  if (x.numel() == 0) return;
  const auto p = detail::make_row_indexer<2>(x.shape(), dim, {&x.strides(), &y.strides()}, op);
  VIGT_CUDA_DISPATCH_FLOATING(x.dtype(), op, [&] {
    forward_kernel<scalar_t><<<row_blocks(p.rows), kRowThreads>>>(p, x.data<scalar_t>(), y.data<scalar_t>(), log_form);
    detail::check_launch(op);
  });
}

void backward(const Tensor& g, const Tensor& y, int64_t dim, const Tensor& gx, bool log_form) {
  const char* op = log_form ? "log_softmax_backward" : "softmax_backward";
  check_shapes(op, g, y, dim);
  check_shapes(op, gx, y, dim);
  if (y.numel() == 0) return;
  const auto p = detail::make_row_indexer<3>(y.shape(), dim, {&g.strides(), &y.strides(), &gx.strides()}, op);
  VIGT_CUDA_DISPATCH_FLOATING(y.dtype(), op, [&] {
    backward_kernel<scalar_t><<<row_blocks(p.rows), kRowThreads>>>(p, g.data<scalar_t>(), y.data<scalar_t>(), gx.data<scalar_t>(), log_form);
    detail::check_launch(op);
  });
}

}  // namespace

void softmax_forward(const Tensor& x, int64_t dim, const Tensor& y) { forward(x, dim, y, false); }
void log_softmax_forward(const Tensor& x, int64_t dim, const Tensor& y) { forward(x, dim, y, true); }
void softmax_backward(const Tensor& grad_y, const Tensor& y, int64_t dim, const Tensor& grad_x) { backward(grad_y, y, dim, grad_x, false); }
void log_softmax_backward(const Tensor& grad_y, const Tensor& y, int64_t dim, const Tensor& grad_x) { backward(grad_y, y, dim, grad_x, true); }

}  // namespace vigt::cuda
