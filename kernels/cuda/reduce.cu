// Reductions: see reduce.h for the contract and the determinism argument.
//
// Three kernels, picked from the shapes only:
//  - one thread per output, walking its reduced elements in index order: for short reductions,
//    and for reductions over outer dims into many outputs, where neighbouring threads own
//    neighbouring outputs and so read neighbouring addresses;
//  - one block per output, thread t taking elements t, t + 256, ... and a fixed tree at the end:
//    for long reductions along the fastest dim (coalesced reads within the block);
//  - column strips, for sums of >= 256 elements over outer dims into fewer than 64K outputs (a
//    Linear's bias gradient: the column sums of g [150K points, 32]): one thread per output would
//    leave the GPU idle (32 threads walking 150K rows), one block per output reads a 4-byte column
//    out of every 32-byte sector. Instead blocks of 32 outputs x 8 row lanes sum fixed chunks of
//    kChunkRows reduced elements into a double partial per (chunk, output), and a second pass adds
//    the chunks in order.
#include <cuda_bf16.h>

#include <cfloat>

#include "kernels/cuda/launch.cuh"
#include "kernels/cuda/reduce.h"

namespace vigt::cuda {

namespace {

using detail::StridedIndexer;

constexpr int kBlock = 256;

template <typename T, typename Acc>
struct Reducer {
  ReduceOp op;
  __device__ Acc init() const { return op == ReduceOp::sum ? Acc(0) : (op == ReduceOp::max ? Acc(-INFINITY) : Acc(INFINITY)); }
  __device__ void add(Acc& acc, bool& nan, T v) const {
    const Acc a = Acc(v);
    if (op == ReduceOp::sum) { acc += a; return; }
    nan = nan || a != a;
    acc = op == ReduceOp::max ? (acc < a ? a : acc) : (a < acc ? a : acc);
  }
  __device__ void combine(Acc& acc, Acc other) const {
    if (op == ReduceOp::sum) acc += other;
    else acc = op == ReduceOp::max ? (acc < other ? other : acc) : (other < acc ? other : acc);
  }
};

// kept: [x, out] offsets over the kept dims (n_out outputs); red: x offsets over the reduced dims
// (n_red elements per output); x: input, any strides; out: keepdim-layout output, any strides;
// op: sum / max / min. One thread per output, its elements in index order.
template <typename T>
__global__ void reduce_per_thread(StridedIndexer<2> kept, StridedIndexer<1> red, int64_t n_out, int64_t n_red, const T* x, T* out,
                                  ReduceOp op) {
  const Reducer<T, double> r{op};
  for (int64_t o = int64_t(blockIdx.x) * blockDim.x + threadIdx.x; o < n_out; o += int64_t(gridDim.x) * blockDim.x) {
    int64_t ko[2];
    kept.offsets(o, ko);
    double acc = r.init();
    bool nan = false;
    for (int64_t j = 0; j < n_red; ++j) {
      int64_t ro[1];
      red.offsets(j, ro);
      r.add(acc, nan, x[ko[0] + ro[0]]);
    }
    out[ko[1]] = nan ? T(NAN) : T(acc);
  }
}

// Same arguments as reduce_per_thread; one block of kBlock threads per output (grid-stride over
// outputs), thread t taking elements t, t + kBlock, ..., then a fixed shared-memory tree.
template <typename T>
__global__ void reduce_per_block(StridedIndexer<2> kept, StridedIndexer<1> red, int64_t n_out, int64_t n_red, const T* x, T* out,
                                 ReduceOp op) {
  __shared__ double scratch[kBlock];
  __shared__ int nan_scratch[kBlock];
  const Reducer<T, double> r{op};
  for (int64_t o = blockIdx.x; o < n_out; o += gridDim.x) {
    int64_t ko[2];
    kept.offsets(o, ko);
    double acc = r.init();
    bool nan = false;
    for (int64_t j = threadIdx.x; j < n_red; j += blockDim.x) {
      int64_t ro[1];
      red.offsets(j, ro);
      r.add(acc, nan, x[ko[0] + ro[0]]);
    }
    scratch[threadIdx.x] = acc;
    nan_scratch[threadIdx.x] = nan;
    __syncthreads();
    for (int s = blockDim.x / 2; s > 0; s >>= 1) {
      if (int(threadIdx.x) < s) {
        r.combine(scratch[threadIdx.x], scratch[threadIdx.x + s]);
        nan_scratch[threadIdx.x] |= nan_scratch[threadIdx.x + s];
      }
      __syncthreads();
    }
    if (threadIdx.x == 0) out[ko[1]] = nan_scratch[0] ? T(NAN) : T(scratch[0]);
    __syncthreads();
  }
}

// Column strips, pass 1. Block (bx, by) owns outputs o = bx * 32 + tx and reduced elements
// [by * kChunkRows, (by + 1) * kChunkRows); lane ty takes every 8th of them in order, then a fixed
// tree over the 8 lanes writes partial[by * n_out + o] (double). Same arguments as reduce_per_thread;
// cast_out, when not null, receives every element read, rounded to bf16, at its offset in x (x is
// then contiguous: cast_bf16_with_column_sums).
constexpr int kStripOutputs = 32, kStripLanes = 8;
constexpr int64_t kChunkRows = 1024;

template <typename T>
__global__ void sum_column_strips(StridedIndexer<2> kept, StridedIndexer<1> red, int64_t n_out, int64_t n_red, const T* x, double* partial,
                                  __nv_bfloat16* cast_out = nullptr) {
  __shared__ double scratch[kStripLanes][kStripOutputs];
  const int tx = threadIdx.x, ty = threadIdx.y;
  const int64_t o = int64_t(blockIdx.x) * kStripOutputs + tx;
  const int64_t begin = int64_t(blockIdx.y) * kChunkRows, end = min(n_red, begin + kChunkRows);
  double acc = 0;
  if (o < n_out) {
    int64_t ko[2];
    kept.offsets(o, ko);
    for (int64_t j = begin + ty; j < end; j += kStripLanes) {
      int64_t ro[1];
      red.offsets(j, ro);
      const T v = x[ko[0] + ro[0]];
      acc += double(v);
      if (cast_out) cast_out[ko[0] + ro[0]] = __float2bfloat16_rn(float(v));
    }
  }
  scratch[ty][tx] = acc;
  __syncthreads();
  for (int s = kStripLanes / 2; s > 0; s >>= 1) {
    if (ty < s) scratch[ty][tx] += scratch[ty + s][tx];
    __syncthreads();
  }
  if (ty == 0 && o < n_out) partial[int64_t(blockIdx.y) * n_out + o] = scratch[0][tx];
}

// The shapes reduce() sums by column strips: the reduced dims outer (not x's fastest), long enough
// to split, and too few outputs for a thread each to fill the GPU.
bool column_strips_apply(bool fastest_reduced, int64_t n_red, int64_t n_out) {
  return !fastest_reduced && n_red >= 256 && n_out < 65536 && (n_red + kChunkRows - 1) / kChunkRows <= 65535;
}

// Column strips, pass 2: out[o] = sum over chunks c = 0, 1, ... of partial[c * n_out + o].
template <typename T>
__global__ void sum_chunk_partials(StridedIndexer<2> kept, int64_t n_out, int64_t chunks, const double* partial, T* out) {
  for (int64_t o = int64_t(blockIdx.x) * blockDim.x + threadIdx.x; o < n_out; o += int64_t(gridDim.x) * blockDim.x) {
    double acc = 0;
    for (int64_t c = 0; c < chunks; ++c) acc += partial[c * n_out + o];
    int64_t ko[2];
    kept.offsets(o, ko);
    out[ko[1]] = T(acc);
  }
}

// x: n contiguous elements; block b writes partial[b] = sum of x[i]^2 over [b*chunk, (b+1)*chunk).
template <typename T>
__global__ void squares_partial(const T* x, int64_t n, int64_t chunk, double* partial) {
  __shared__ double scratch[kBlock];
  const int64_t begin = int64_t(blockIdx.x) * chunk, end = min(n, begin + chunk);
  double s = 0;
  for (int64_t i = begin + threadIdx.x; i < end; i += blockDim.x) s += double(x[i]) * double(x[i]);
  s = detail::block_sum(s, scratch);
  if (threadIdx.x == 0) partial[blockIdx.x] = s;
}

// One block: *total = sum of partial[0 .. n) (strided per thread, then a fixed tree).
__global__ void sum_partials(const double* partial, int64_t n, double* total) {
  __shared__ double scratch[kBlock];
  double s = 0;
  for (int64_t i = threadIdx.x; i < n; i += blockDim.x) s += partial[i];
  s = detail::block_sum(s, scratch);
  if (threadIdx.x == 0) *total = s;
}

// One thread: *total = ((0 + v[0]) + v[1]) + ... in order, as the host would add them.
__global__ void sum_in_order(const double* v, int64_t n, double* total) {
  double s = 0;
  for (int64_t i = 0; i < n; ++i) s += v[i];
  *total = s;
}

constexpr int64_t kSquaresChunk = 16384;  // a fixed chunk size: the split, and so the bits, depend on n alone

// Queues the sum of x^2 over the contiguous x into *result (device), using partial[0 .. blocks).
void queue_sum_of_squares(const Tensor& c, double* partial, double* result) {
  const int64_t blocks = (c.numel() + kSquaresChunk - 1) / kSquaresChunk;
  VIGT_CUDA_DISPATCH_FLOATING(c.dtype(), "sum_of_squares", [&] {
    squares_partial<scalar_t><<<unsigned(blocks), kBlock>>>(c.data<scalar_t>(), c.numel(), kSquaresChunk, partial);
    detail::check_launch("squares_partial");
  });
  sum_partials<<<1, kBlock>>>(partial, blocks, result);
  detail::check_launch("sum_partials");
}

}  // namespace

void reduce(ReduceOp op, const Tensor& x, const std::vector<int64_t>& dims, const Tensor& out) {
  detail::require_cuda("reduce", {&x, &out});
  std::vector<bool> reduced(x.dim(), false);
  for (int64_t d : dims) reduced[wrap_dim(d, x.dim(), "reduce")] = true;
  Shape expected = x.shape();
  for (int64_t d = 0; d < x.dim(); ++d)
    if (reduced[d]) expected[d] = 1;
  if (out.shape() != expected)
    throw std::invalid_argument("kernels/cuda/reduce.cu: output shape " + shape_str(out.shape()) + ", expected " + shape_str(expected));
  if (x.numel() == 0 && op != ReduceOp::sum) throw std::invalid_argument("kernels/cuda/reduce.cu: max/min of an empty tensor");
  if (out.dtype() != x.dtype()) throw std::invalid_argument("kernels/cuda/reduce.cu: output dtype differs from the input's");
  Shape kept_shape, kept_x, kept_out, red_shape, red_x;
  bool fastest_reduced = false;
  int64_t min_stride = INT64_MAX;
  for (int64_t d = 0; d < x.dim(); ++d) {
    if (x.shape()[d] > 1 && x.strides()[d] != 0 && x.strides()[d] < min_stride) {
      min_stride = x.strides()[d];
      fastest_reduced = reduced[d];
    }
    if (reduced[d]) {
      red_shape.push_back(x.shape()[d]);
      red_x.push_back(x.strides()[d]);
    } else {
      kept_shape.push_back(x.shape()[d]);
      kept_x.push_back(x.strides()[d]);
      kept_out.push_back(out.strides()[d]);
    }
  }
  const int64_t n_out = shape_numel(kept_shape), n_red = shape_numel(red_shape);
  if (n_out == 0) return;
  const auto kept = detail::make_indexer<2>(kept_shape, {&kept_x, &kept_out}, "reduce");
  const auto red = detail::make_indexer<1>(red_shape, {&red_x}, "reduce");
  // A thread per output fills the GPU only with ~64K outputs or more (132 SMs x 2048 threads / 4);
  // below that a long sum over outer dims is split over rows (strips). A bias gradient of the ViT's
  // fc1 (4096 outputs over 1878 rows) took ~1 ms as 4096 serial walks, 16 blocks on 132 SMs.
  const int64_t chunks = (n_red + kChunkRows - 1) / kChunkRows;
  const bool strips = op == ReduceOp::sum && column_strips_apply(fastest_reduced, n_red, n_out);
  const bool per_thread = !strips && (n_red <= 32 || (!fastest_reduced && n_out >= 4096));
  VIGT_CUDA_DISPATCH_FLOATING(x.dtype(), "reduce", [&] {
    const scalar_t* xp = x.data<scalar_t>();
    scalar_t* op_ = out.data<scalar_t>();
    if (strips) {
      Tensor partial = empty({chunks, n_out}, DType::f64, Device::cuda);  // from the caching pool
      const dim3 grid(unsigned((n_out + kStripOutputs - 1) / kStripOutputs), unsigned(chunks));
      sum_column_strips<scalar_t><<<grid, dim3(kStripOutputs, kStripLanes)>>>(kept, red, n_out, n_red, xp, partial.data<double>());
      detail::check_launch("sum_column_strips");
      sum_chunk_partials<scalar_t><<<detail::grid_for(n_out), kBlock>>>(kept, n_out, chunks, partial.data<double>(), op_);
      detail::check_launch("sum_chunk_partials");
    } else if (per_thread) {
      reduce_per_thread<scalar_t><<<detail::grid_for(n_out), kBlock>>>(kept, red, n_out, n_red, xp, op_, op);
      detail::check_launch("reduce_per_thread");
    } else {
      const unsigned blocks = unsigned(std::min<int64_t>(n_out, 65536));
      reduce_per_block<scalar_t><<<blocks, kBlock>>>(kept, red, n_out, n_red, xp, op_, op);
      detail::check_launch("reduce_per_block");
    }
  });
}

bool cast_bf16_with_column_sums(const Tensor& g, const Tensor& g_bf16, const Tensor& sums) {
  detail::require_cuda("cast_bf16_with_column_sums", {&g, &g_bf16, &sums});
  if (g.dim() != 2 || g.dtype() != DType::f32 || g_bf16.dtype() != DType::bf16 || sums.dtype() != DType::f32 || g_bf16.shape() != g.shape() ||
      sums.shape() != Shape{g.size(1)} || !g.is_contiguous() || !g_bf16.is_contiguous() || !sums.is_contiguous())
    throw std::invalid_argument("kernels/cuda/reduce.cu: cast_bf16_with_column_sums: g " + shape_str(g.shape()) + " " + dtype_name(g.dtype()) +
                                ", g_bf16 " + shape_str(g_bf16.shape()) + " " + dtype_name(g_bf16.dtype()) + ", sums " + shape_str(sums.shape()) + " " +
                                dtype_name(sums.dtype()) + ": expected contiguous f32 [M, N], bf16 [M, N] and f32 [N]");
  const int64_t m = g.size(0), n = g.size(1);
  // reduce(sum, g, {0}) sees kept dim 1 (stride 1, the fastest unless N = 1) and reduced dim 0.
  const bool fastest_reduced = n == 1 && m > 1;
  if (!column_strips_apply(fastest_reduced, m, n)) return false;
  // The indexers reduce() builds for this reduction (kept: g's and the [1, N] output's strides).
  const Shape kept_shape{n}, kept_x{1}, kept_out{1}, red_shape{m}, red_x{n};
  const auto kept = detail::make_indexer<2>(kept_shape, {&kept_x, &kept_out}, "cast_bf16_with_column_sums");
  const auto red = detail::make_indexer<1>(red_shape, {&red_x}, "cast_bf16_with_column_sums");
  const int64_t chunks = (m + kChunkRows - 1) / kChunkRows;
  Tensor partial = empty({chunks, n}, DType::f64, Device::cuda);
  const dim3 grid(unsigned((n + kStripOutputs - 1) / kStripOutputs), unsigned(chunks));
  sum_column_strips<float><<<grid, dim3(kStripOutputs, kStripLanes)>>>(kept, red, n, m, g.data<float>(), partial.data<double>(),
                                                                        static_cast<__nv_bfloat16*>(g_bf16.raw_data()));
  detail::check_launch("sum_column_strips (with the bf16 cast)");
  sum_chunk_partials<float><<<detail::grid_for(n), kBlock>>>(kept, n, chunks, partial.data<double>(), sums.data<float>());
  detail::check_launch("sum_chunk_partials");
  return true;
}

double sum_of_squares(const Tensor& x) { return sum_of_squares(std::vector<Tensor>{x}); }

double sum_of_squares(const std::vector<Tensor>& xs) {
  std::vector<Tensor> inputs;  // contiguous, non-empty
  int64_t partial_slots = 0;
  for (const Tensor& x : xs) {
    if (!x.defined() || x.numel() == 0) continue;
    detail::require_cuda("sum_of_squares", {&x});
    inputs.push_back(contiguous_copy(x));
    partial_slots += (x.numel() + kSquaresChunk - 1) / kSquaresChunk;
  }
  if (inputs.empty()) return 0.0;
  // One buffer: the chunks' partial sums, then each tensor's total, then the grand total.
  const int64_t n = int64_t(inputs.size());
  Tensor scratch = empty({partial_slots + n + 1}, DType::f64, Device::cuda);
  double* partial = scratch.data<double>();
  double* totals = partial + partial_slots;
  for (int64_t i = 0; i < n; ++i) {
    queue_sum_of_squares(inputs[i], partial, totals + i);
    partial += (inputs[i].numel() + kSquaresChunk - 1) / kSquaresChunk;
  }
  sum_in_order<<<1, 1>>>(totals, n, totals + n);
  detail::check_launch("sum_in_order");
  double total = 0;
  VIGT_CUDA_CHECK(cudaMemcpy(&total, totals + n, sizeof(double), cudaMemcpyDeviceToHost));
  return total;
}

}  // namespace vigt::cuda
