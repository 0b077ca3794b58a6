// Reductions: see reduce.h for the contract and the determinism argument.
//
// Two kernels, picked from the shapes only:
//  - one thread per output, walking its reduced elements in index order: for short reductions,
//    and for reductions over outer dims (the bias gradient: sum over rows of [M, C]), where
//    neighbouring threads own neighbouring outputs and so read neighbouring addresses;
//  - one block per output, thread t taking elements t, t + 256, ... and a fixed tree at the end:
//    for long reductions along the fastest dim (coalesced reads within the block).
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
  const bool per_thread = n_red <= 32 || (!fastest_reduced && n_out >= 4096);
  VIGT_CUDA_DISPATCH_FLOATING(x.dtype(), "reduce", [&] {
    const scalar_t* xp = x.data<scalar_t>();
    scalar_t* op_ = out.data<scalar_t>();
    if (per_thread) {
      reduce_per_thread<scalar_t><<<detail::grid_for(n_out), kBlock>>>(kept, red, n_out, n_red, xp, op_, op);
      detail::check_launch("reduce_per_thread");
    } else {
      const unsigned blocks = unsigned(std::min<int64_t>(n_out, 65536));
      reduce_per_block<scalar_t><<<blocks, kBlock>>>(kept, red, n_out, n_red, xp, op_, op);
      detail::check_launch("reduce_per_block");
    }
  });
}

double sum_of_squares(const Tensor& x) {
  detail::require_cuda("sum_of_squares", {&x});
  const Tensor c = contiguous_copy(x);
  const int64_t n = c.numel();
  if (n == 0) return 0.0;
  // A fixed chunk size (not a fixed block count): the split, and so the bits, depend on n alone.
  constexpr int64_t kChunk = 16384;
  const int64_t blocks = (n + kChunk - 1) / kChunk;
  Tensor partial = empty({blocks + 1}, DType::f64, Device::cuda);
  double* pp = partial.data<double>();
  VIGT_CUDA_DISPATCH_FLOATING(c.dtype(), "sum_of_squares", [&] {
    squares_partial<scalar_t><<<unsigned(blocks), kBlock>>>(c.data<scalar_t>(), n, kChunk, pp);
    detail::check_launch("squares_partial");
  });
  sum_partials<<<1, kBlock>>>(pp, blocks, pp + blocks);
  detail::check_launch("sum_partials");
  double total = 0;
  VIGT_CUDA_CHECK(cudaMemcpy(&total, pp + blocks, sizeof(double), cudaMemcpyDeviceToHost));
  return total;
}

}  // namespace vigt::cuda
