#pragma once
// Shared pieces of the CUDA kernels (included by the .cu files only): the strided index calculator
// that lets every kernel read any view (transposed, sliced, expanded with stride 0), the row
// indexer for kernels that work on lines along one dim, the launch-error check, and a
// deterministic block reduction.
//
// Strided index calculator: N operands share one iteration shape; each has its own strides (in
// elements). Dims that are back to back in every operand are merged on the host first (as
// tensor/strided_loop.h does for the CPU), so a contiguous tensor of any rank, or a contiguous one
// against a broadcast scalar, becomes one flat dim, and the device computes offset = i * stride:
// that is the contiguous fast path, with no division per element. Otherwise each thread turns its
// linear index into one offset per operand with one div/mod per merged dim: while the iteration
// space has fewer than 2^31 elements, a 32-bit multiply-high per dim (kernels/cuda/int_divider.h)
// instead of a 64-bit division routine.
#include <cuda_runtime.h>

#include <array>
#include <cstdint>
#include <stdexcept>
#include <string>

#include "kernels/cuda/int_divider.h"
#include "kernels/cuda/runtime.h"
#include "tensor/tensor.h"

namespace vigt::cuda::detail {

inline constexpr int kMaxDims = 12;  // after merging; more dims than any tensor of this engine

// Index spaces below this many elements take the 32-bit dividers.
inline constexpr int64_t kNarrowIndexLimit = int64_t(1) << 31;

template <int N>
struct StridedIndexer {
  int nd = 1;
  bool narrow = false;  // shape's product < 2^31: coordinates through div[] (set by prepare_division)
  int64_t shape[kMaxDims];
  int64_t strides[N][kMaxDims];
  IntDivider div[kMaxDims];

  // Host: call after shape[] / nd change.
  void prepare_division() {
    int64_t n = 1;
    for (int d = 0; d < nd; ++d) n *= shape[d];
    narrow = n < kNarrowIndexLimit;
    if (narrow)
      for (int d = 0; d < nd; ++d) div[d] = IntDivider(uint64_t(shape[d] < 1 ? 1 : shape[d]));
  }

  __device__ __forceinline__ void offsets(int64_t linear, int64_t (&off)[N]) const {
    if (nd == 1) {
#pragma unroll
      for (int k = 0; k < N; ++k) off[k] = linear * strides[k][0];
      return;
    }
#pragma unroll
    for (int k = 0; k < N; ++k) off[k] = 0;
    if (narrow) {
      uint32_t rest = uint32_t(linear);
      for (int d = nd - 1; d >= 0; --d) {
        const uint32_t q = div[d].quotient(rest);
        const int64_t i = int64_t(rest - q * div[d].divisor);
        rest = q;
#pragma unroll
        for (int k = 0; k < N; ++k) off[k] += i * strides[k][d];
      }
      return;
    }
    for (int d = nd - 1; d >= 0; --d) {
      const int64_t i = linear % shape[d];
      linear /= shape[d];
#pragma unroll
      for (int k = 0; k < N; ++k) off[k] += i * strides[k][d];
    }
  }
};

// shape: the common iteration shape; strides[k]: operand k's strides (same rank as shape).
template <int N>
StridedIndexer<N> make_indexer(const Shape& shape, const std::array<const Shape*, N>& strides, const char* op) {
  StridedIndexer<N> ix;
  int nd = 0;
  for (size_t d = 0; d < shape.size(); ++d) {
    if (shape[d] == 1) continue;  // a size-1 dim's stride never matters
    bool merge = nd > 0;
    for (int k = 0; k < N && merge; ++k) merge = ix.strides[k][nd - 1] == (*strides[k])[d] * shape[d];
    if (merge) {
      ix.shape[nd - 1] *= shape[d];
      for (int k = 0; k < N; ++k) ix.strides[k][nd - 1] = (*strides[k])[d];
      continue;
    }
    if (nd == kMaxDims) throw std::invalid_argument(std::string("kernels/cuda: ") + op + ": more than " + std::to_string(kMaxDims) + " dims in " + shape_str(shape));
    ix.shape[nd] = shape[d];
    for (int k = 0; k < N; ++k) ix.strides[k][nd] = (*strides[k])[d];
    ++nd;
  }
  if (nd == 0) {  // a scalar, or all dims of size 1: one element
    ix.shape[0] = 1;
    for (int k = 0; k < N; ++k) ix.strides[k][0] = 0;
    nd = 1;
  }
  ix.nd = nd;
  ix.prepare_division();
  return ix;
}

// Lines along one dim (softmax, layer_norm, index ops): row r's base offset per operand, and the
// step along the row. Rows count in row-major order of the other dims, as kernels/cpu/row_loop.h.
template <int N>
struct RowIndexer {
  int nd = 0;
  bool narrow = false;  // rows < 2^31: the row's coordinates through div[]
  int64_t rows = 1, len = 1;
  int64_t step[N];
  int64_t outer_shape[kMaxDims];
  int64_t outer_strides[N][kMaxDims];
  IntDivider div[kMaxDims];

  __device__ __forceinline__ void offsets(int64_t r, int64_t (&off)[N]) const {
#pragma unroll
    for (int k = 0; k < N; ++k) off[k] = 0;
    if (narrow) {
      uint32_t rest = uint32_t(r);
      for (int d = nd - 1; d >= 0; --d) {
        const uint32_t q = div[d].quotient(rest);
        const int64_t i = int64_t(rest - q * div[d].divisor);
        rest = q;
#pragma unroll
        for (int k = 0; k < N; ++k) off[k] += i * outer_strides[k][d];
      }
      return;
    }
    for (int d = nd - 1; d >= 0; --d) {
      const int64_t i = r % outer_shape[d];
      r /= outer_shape[d];
#pragma unroll
      for (int k = 0; k < N; ++k) off[k] += i * outer_strides[k][d];
    }
  }
};

template <int N>
RowIndexer<N> make_row_indexer(const Shape& shape, int64_t dim, const std::array<const Shape*, N>& strides, const char* op) {
  if (shape.size() > size_t(kMaxDims))
    throw std::invalid_argument(std::string("kernels/cuda: ") + op + ": at most " + std::to_string(kMaxDims) + " dims, got " + shape_str(shape));
  RowIndexer<N> p;
  p.len = shape.empty() ? 1 : shape[dim];
  for (int k = 0; k < N; ++k) p.step[k] = shape.empty() ? 0 : (*strides[k])[dim];
  for (int64_t d = 0; d < int64_t(shape.size()); ++d) {
    if (d == dim) continue;
    p.outer_shape[p.nd] = shape[d];
    for (int k = 0; k < N; ++k) p.outer_strides[k][p.nd] = (*strides[k])[d];
    p.rows *= shape[d];
    ++p.nd;
  }
  p.narrow = p.rows < kNarrowIndexLimit;
  if (p.narrow)
    for (int d = 0; d < p.nd; ++d) p.div[d] = IntDivider(uint64_t(p.outer_shape[d] < 1 ? 1 : p.outer_shape[d]));
  return p;
}

// Throws CudaError naming the kernel when its launch failed (bad configuration, no device code
// for this GPU) or an earlier asynchronous error surfaced.
inline void check_launch(const char* kernel) {
  const cudaError_t st = cudaGetLastError();
  if (st != cudaSuccess)
    throw CudaError(std::string("kernels/cuda: launch of ") + kernel + " failed: " + cudaGetErrorName(st) + " (" + cudaGetErrorString(st) + ")");
}

inline constexpr int kThreads = 256;

// Blocks for a grid-stride loop over n items: enough to fill the GPU several times over; the loop
// covers the rest.
inline unsigned grid_for(int64_t n, int threads = kThreads) {
  const int64_t blocks = (n + threads - 1) / threads;
  return unsigned(blocks < 1 ? 1 : (blocks > 65536 ? 65536 : blocks));
}

// elementwise: for every i < n, f(offsets of element i per operand). f is a __device__ lambda.
template <int N, typename F>
__global__ void strided_kernel(StridedIndexer<N> ix, int64_t n, F f) {
  for (int64_t i = int64_t(blockIdx.x) * blockDim.x + threadIdx.x; i < n; i += int64_t(gridDim.x) * blockDim.x) {
    int64_t off[N];
    ix.offsets(i, off);
    f(off);
  }
}

// The same over an indexer the caller has built (and possibly reshaped, as the copies' wide words do).
template <int N, typename F>
void launch_indexed(const StridedIndexer<N>& ix, int64_t n, const char* op, F f) {
  if (n == 0) return;
  strided_kernel<N><<<grid_for(n), kThreads>>>(ix, n, f);
  check_launch(op);
}

template <int N, typename F>
void launch_strided(const Shape& shape, const std::array<const Shape*, N>& strides, const char* op, F f) {
  const int64_t n = shape_numel(shape);
  if (n == 0) return;
  launch_indexed<N>(make_indexer<N>(shape, strides, op), n, op, f);
}

// Sum of one value per thread over the block, in a fixed tree order (deterministic: the same
// inputs give the same bits). blockDim.x must be a power of two <= 1024; every thread gets the total.
template <typename T>
__device__ T block_sum(T v, T* scratch /* blockDim.x entries of shared memory */) {
  scratch[threadIdx.x] = v;
  __syncthreads();
  for (int s = blockDim.x / 2; s > 0; s >>= 1) {
    if (int(threadIdx.x) < s) scratch[threadIdx.x] += scratch[threadIdx.x + s];
    __syncthreads();
  }
  const T total = scratch[0];
  __syncthreads();  // scratch may be reused right after
  return total;
}

template <typename T>
__device__ T block_max(T v, T* scratch) {
  scratch[threadIdx.x] = v;
  __syncthreads();
  for (int s = blockDim.x / 2; s > 0; s >>= 1) {
    if (int(threadIdx.x) < s) scratch[threadIdx.x] = scratch[threadIdx.x + s] > scratch[threadIdx.x] ? scratch[threadIdx.x + s] : scratch[threadIdx.x];
    __syncthreads();
  }
  const T total = scratch[0];
  __syncthreads();
  return total;
}

// Runs body with scalar_t = float or double (the floating dtypes the f32/f64 kernels cover).
#define VIGT_CUDA_DISPATCH_FLOATING(dtype, op_name, ...)                                                    \
  [&] {                                                                                                  \
    switch (dtype) {                                                                                     \
      case ::vigt::DType::f32: { using scalar_t = float; return __VA_ARGS__(); }                         \
      case ::vigt::DType::f64: { using scalar_t = double; return __VA_ARGS__(); }                        \
      default:                                                                                           \
        throw std::invalid_argument(std::string("kernels/cuda: ") + (op_name) + ": expected f32 or f64, got " + \
                                    ::vigt::dtype_name(dtype));                                          \
    }                                                                                                    \
  }()

inline void require_cuda(const char* op, std::initializer_list<const Tensor*> ts) {
  for (const Tensor* t : ts)
    if (t->defined() && t->device() != Device::cuda)
      throw std::invalid_argument(std::string("kernels/cuda: ") + op + ": every operand must be a cuda tensor");
}

}  // namespace vigt::cuda::detail
