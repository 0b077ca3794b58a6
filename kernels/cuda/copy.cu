// Device copies and fills: the tensor layer's copy_into / contiguous_copy / cast / fill for
// Device::cuda tensors (registered by init(), see tensor/tensor.h DeviceTensorOps).
//
// Same-dtype copies move raw elements of the dtype's width (1, 2, 4 or 8 bytes), so i64 indices
// and bf16 bit patterns survive exactly. A dtype conversion reads each element as double (float
// for bf16/f16, as the CPU path does) and converts with the same C++ casts as tensor/tensor.cpp's
// copy_typed; f32 -> bf16/f16 rounds to nearest even like tensor/half.h.
//
// Two layouts get their own kernels, because the model's big copies are of these kinds (session 13's
// kernel table in bench/NOTES.md; session 18's figures there):
// - runs contiguous on both sides (a [300K, 256] half of the decoder's [300K, 512] concat, any
//   contiguous copy): moved as the widest word, up to 16 bytes, that every run's length, every stride
//   and both base pointers allow - a quarter of the threads and index calculations for f32;
// - a transpose (NCHW -> channels-last, token maps -> NCHW): the source's fastest dim is not the
//   destination's, so one side of an element-wise copy is read or written with a stride, a 32-byte
//   sector per element. A 32 x 32 tile goes through shared memory instead, read along the source's
//   fastest dim and written along the destination's (also with the f32 -> bf16 cast of autocast).
#include <cuda_bf16.h>
#include <cuda_fp16.h>

#include <cstdint>
#include <cstring>

#include "kernels/cuda/copy.h"
#include "kernels/cuda/launch.cuh"
#include "tensor/half.h"

namespace vigt::cuda {

namespace {

using detail::launch_strided;

using detail::StridedIndexer;

bool aligned(const void* p, uintptr_t bytes) { return reinterpret_cast<uintptr_t>(p) % bytes == 0; }

// ix: the merged iteration space of (dst, src) in elements of elem_bytes. When the innermost merged
// dim is contiguous on both sides, rewrites ix in units of the widest word (16, 8 or 4 bytes, wider
// than an element) that divides that dim's byte length, every outer stride and both pointers, and
// returns the word's size; else returns elem_bytes and leaves ix as it was.
int widen_to_words(StridedIndexer<2>& ix, int elem_bytes, const void* d, const void* s) {
  const int last = ix.nd - 1;
  if (ix.strides[0][last] != 1 || ix.strides[1][last] != 1) return elem_bytes;
  for (int word : {16, 8, 4}) {
    if (word <= elem_bytes) break;
    const int64_t r = word / elem_bytes;  // elements a word
    bool ok = ix.shape[last] % r == 0 && aligned(d, word) && aligned(s, word);
    for (int dim = 0; dim < last && ok; ++dim) ok = ix.strides[0][dim] % r == 0 && ix.strides[1][dim] % r == 0;
    if (!ok) continue;
    ix.shape[last] /= r;
    for (int dim = 0; dim < last; ++dim)
      for (int k = 0; k < 2; ++k) ix.strides[k][dim] /= r;
    ix.prepare_division();
    return word;
  }
  return elem_bytes;
}

template <typename Word>
void copy_words(const StridedIndexer<2>& ix, void* dst, const void* src) {
  Word* d = static_cast<Word*>(dst);
  const Word* s = static_cast<const Word*>(src);
  int64_t n = 1;
  for (int dim = 0; dim < ix.nd; ++dim) n *= ix.shape[dim];
  detail::launch_indexed<2>(ix, n, "copy", [d, s] __device__(const int64_t(&off)[2]) { d[off[0]] = s[off[1]]; });
}

// A batched transpose: for every batch index z and 0 <= a < rows_a, 0 <= b < cols_b,
//   dst[dst_off(z) + a + b * dst_stride_b] = convert(src[src_off(z) + a * src_stride_a + b])
// i.e. the source is contiguous along b, the destination along a. batch: the other merged dims
// (offsets of both operands), n_batch its size. Block (32, 8), grid (ceil(cols_b / 32),
// ceil(rows_a / 32), min(n_batch, 65535)); tile[a][b] padded to 33 columns so that reading a
// column of it (the write phase) hits 32 different banks.
template <typename S, typename D, typename Convert>
__global__ void transpose_tiles_kernel(StridedIndexer<2> batch, int64_t n_batch, int64_t rows_a, int64_t cols_b, int64_t dst_stride_b,
                                       int64_t src_stride_a, const S* __restrict__ src, D* __restrict__ dst, Convert convert) {
  __shared__ S tile[32][33];
  const int64_t a0 = int64_t(blockIdx.y) * 32, b0 = int64_t(blockIdx.x) * 32;
  for (int64_t z = blockIdx.z; z < n_batch; z += gridDim.z) {
    int64_t off[2];
    batch.offsets(z, off);
    for (int j = threadIdx.y; j < 32; j += 8) {  // coalesced along the source's b
      const int64_t a = a0 + j, b = b0 + threadIdx.x;
      if (a < rows_a && b < cols_b) tile[j][threadIdx.x] = src[off[1] + a * src_stride_a + b];
    }
    __syncthreads();
    for (int j = threadIdx.y; j < 32; j += 8) {  // coalesced along the destination's a
      const int64_t a = a0 + threadIdx.x, b = b0 + j;
      if (a < rows_a && b < cols_b) dst[off[0] + a + b * dst_stride_b] = convert(tile[threadIdx.x][j]);
    }
    __syncthreads();  // the next batch index overwrites the tile
  }
}

struct TransposePlan {
  bool ok = false;
  int64_t rows_a = 0, cols_b = 0, dst_stride_b = 0, src_stride_a = 0, n_batch = 1;
  StridedIndexer<2> batch;
};

// ix: the merged (dst, src) iteration space. A transpose when one merged dim a is the destination's
// contiguous one, another b the source's, and both are long enough to fill a tile's worth of sectors.
TransposePlan plan_transpose(const StridedIndexer<2>& ix, const char* op) {
  TransposePlan p;
  int a = -1, b = -1;
  for (int dim = 0; dim < ix.nd; ++dim) {
    if (ix.strides[0][dim] == 1 && a < 0) a = dim;
    if (ix.strides[1][dim] == 1 && b < 0) b = dim;
  }
  constexpr int64_t kMinExtent = 16;  // below half a tile the element-wise copy wastes less
  if (a < 0 || b < 0 || a == b || ix.shape[a] < kMinExtent || ix.shape[b] < kMinExtent) return p;
  if ((ix.shape[a] + 31) / 32 > 65535) return p;  // grid.y
  p.rows_a = ix.shape[a];
  p.cols_b = ix.shape[b];
  p.dst_stride_b = ix.strides[0][b];
  p.src_stride_a = ix.strides[1][a];
  Shape batch_shape, dst_strides, src_strides;
  for (int dim = 0; dim < ix.nd; ++dim) {
    if (dim == a || dim == b) continue;
    batch_shape.push_back(ix.shape[dim]);
    dst_strides.push_back(ix.strides[0][dim]);
    src_strides.push_back(ix.strides[1][dim]);
  }
  p.n_batch = shape_numel(batch_shape);
  p.batch = detail::make_indexer<2>(batch_shape, {&dst_strides, &src_strides}, op);
  p.ok = true;
  return p;
}

template <typename S, typename D, typename Convert>
void launch_transpose(const TransposePlan& p, const void* src, void* dst, Convert convert, const char* kernel) {
  const dim3 grid(unsigned((p.cols_b + 31) / 32), unsigned((p.rows_a + 31) / 32), unsigned(p.n_batch > 65535 ? 65535 : p.n_batch));
  transpose_tiles_kernel<S, D><<<grid, dim3(32, 8)>>>(p.batch, p.n_batch, p.rows_a, p.cols_b, p.dst_stride_b, p.src_stride_a,
                                                       static_cast<const S*>(src), static_cast<D*>(dst), convert);
  detail::check_launch(kernel);
}

struct SameBits {
  template <typename T>
  __device__ __forceinline__ T operator()(T v) const { return v; }
};

template <typename Word>
void copy_same(const Tensor& dst, const Tensor& src) {
  StridedIndexer<2> ix = detail::make_indexer<2>(dst.shape(), {&dst.strides(), &src.strides()}, "copy");
  const TransposePlan t = plan_transpose(ix, "copy");
  if (t.ok) return launch_transpose<Word, Word>(t, src.raw_data(), dst.raw_data(), SameBits{}, "transpose_tiles_kernel (copy)");
  switch (widen_to_words(ix, int(sizeof(Word)), dst.raw_data(), src.raw_data())) {
    case 16: return copy_words<uint4>(ix, dst.raw_data(), src.raw_data());
    case 8: return copy_words<uint2>(ix, dst.raw_data(), src.raw_data());
    case 4: return copy_words<uint32_t>(ix, dst.raw_data(), src.raw_data());
    default: return copy_words<Word>(ix, dst.raw_data(), src.raw_data());
  }
}

// Reads element p of dtype t as double (bf16/f16 through float).
__device__ __forceinline__ double load_as_double(const void* base, int64_t off, DType t) {
  switch (t) {
    case DType::f32: return double(static_cast<const float*>(base)[off]);
    case DType::f64: return static_cast<const double*>(base)[off];
    case DType::i32: return double(static_cast<const int32_t*>(base)[off]);
    case DType::i64: return double(static_cast<const int64_t*>(base)[off]);
    case DType::u8: return double(static_cast<const uint8_t*>(base)[off]);
    case DType::bf16: return double(__bfloat162float(static_cast<const __nv_bfloat16*>(base)[off]));
    case DType::f16: return double(__half2float(static_cast<const __half*>(base)[off]));
  }
  return 0;
}

__device__ __forceinline__ void store_from_double(void* base, int64_t off, DType t, double v, DType src_t) {
  switch (t) {
    case DType::f32: static_cast<float*>(base)[off] = float(v); return;
    case DType::f64: static_cast<double*>(base)[off] = v; return;
    case DType::i32: static_cast<int32_t*>(base)[off] = int32_t(v); return;
    case DType::i64: static_cast<int64_t*>(base)[off] = int64_t(v); return;
    case DType::u8: static_cast<uint8_t*>(base)[off] = uint8_t(v); return;
    // The CPU path converts to f32 first, then rounds to half precision.
    case DType::bf16: static_cast<__nv_bfloat16*>(base)[off] = __float2bfloat16_rn(float(v)); return;
    case DType::f16: static_cast<__half*>(base)[off] = __float2half_rn(float(v)); return;
  }
}

// f32 <-> bf16 between contiguous tensors, the casts of BF16 autocast (autograd/autocast.h): four
// elements a thread per step (a 16-byte f32 access, an 8-byte bf16 one) instead of one element
// through double; the same rounding (nearest even) and so the same bits as the general path.
// Pointers must be 16-byte (f32) and 8-byte (bf16) aligned; the tail (n % 4) runs element-wise.
__global__ void f32_to_bf16_kernel(const float* __restrict__ s, __nv_bfloat16* __restrict__ d, int64_t n) {
  const int64_t stride = int64_t(gridDim.x) * blockDim.x, n4 = n / 4;
  for (int64_t i = int64_t(blockIdx.x) * blockDim.x + threadIdx.x; i < n4; i += stride) {
    const float4 v = reinterpret_cast<const float4*>(s)[i];
    __nv_bfloat162* out = reinterpret_cast<__nv_bfloat162*>(d) + 2 * i;
    out[0] = __floats2bfloat162_rn(v.x, v.y);
    out[1] = __floats2bfloat162_rn(v.z, v.w);
  }
  for (int64_t i = 4 * n4 + int64_t(blockIdx.x) * blockDim.x + threadIdx.x; i < n; i += stride) d[i] = __float2bfloat16_rn(s[i]);
}

__global__ void bf16_to_f32_kernel(const __nv_bfloat16* __restrict__ s, float* __restrict__ d, int64_t n) {
  const int64_t stride = int64_t(gridDim.x) * blockDim.x, n4 = n / 4;
  for (int64_t i = int64_t(blockIdx.x) * blockDim.x + threadIdx.x; i < n4; i += stride) {
    const __nv_bfloat162* in = reinterpret_cast<const __nv_bfloat162*>(s) + 2 * i;
    const float2 lo = __bfloat1622float2(in[0]), hi = __bfloat1622float2(in[1]);
    reinterpret_cast<float4*>(d)[i] = make_float4(lo.x, lo.y, hi.x, hi.y);
  }
  for (int64_t i = 4 * n4 + int64_t(blockIdx.x) * blockDim.x + threadIdx.x; i < n; i += stride) d[i] = __bfloat162float(s[i]);
}

// True when it handled the copy (a contiguous f32 <-> bf16 pair with aligned pointers).
bool copy_contiguous_f32_bf16(const Tensor& dst, const Tensor& src) {
  if (!dst.is_contiguous() || !src.is_contiguous()) return false;
  const int64_t n = dst.numel();
  if (src.dtype() == DType::f32 && dst.dtype() == DType::bf16 && aligned(src.raw_data(), 16) && aligned(dst.raw_data(), 8)) {
    f32_to_bf16_kernel<<<detail::grid_for((n + 3) / 4), detail::kThreads>>>(static_cast<const float*>(src.raw_data()),
                                                                            static_cast<__nv_bfloat16*>(dst.raw_data()), n);
    detail::check_launch("f32_to_bf16_kernel");
    return true;
  }
  if (src.dtype() == DType::bf16 && dst.dtype() == DType::f32 && aligned(src.raw_data(), 8) && aligned(dst.raw_data(), 16)) {
    bf16_to_f32_kernel<<<detail::grid_for((n + 3) / 4), detail::kThreads>>>(static_cast<const __nv_bfloat16*>(src.raw_data()),
                                                                            static_cast<float*>(dst.raw_data()), n);
    detail::check_launch("bf16_to_f32_kernel");
    return true;
  }
  return false;
}

struct FloatToBf16 {
  __device__ __forceinline__ __nv_bfloat16 operator()(float v) const { return __float2bfloat16_rn(v); }
};

void copy_convert(const Tensor& dst, const Tensor& src) {
  if (copy_contiguous_f32_bf16(dst, src)) return;
  if (src.dtype() == DType::f32 && dst.dtype() == DType::bf16) {  // autocast's casts into channels-last
    const TransposePlan t = plan_transpose(detail::make_indexer<2>(dst.shape(), {&dst.strides(), &src.strides()}, "cast"), "cast");
    if (t.ok) return launch_transpose<float, __nv_bfloat16>(t, src.raw_data(), dst.raw_data(), FloatToBf16{}, "transpose_tiles_kernel (f32 -> bf16)");
  }
  void* d = dst.raw_data();
  const void* s = src.raw_data();
  const DType dt = dst.dtype(), st = src.dtype();
  // i64 -> i32 (and the reverse) would pass through double: exact below 2^53, which every index is.
  launch_strided<2>(dst.shape(), {&dst.strides(), &src.strides()}, "cast", [d, s, dt, st] __device__(const int64_t(&off)[2]) {
    store_from_double(d, off[0], dt, load_as_double(s, off[1], st), st);
  });
}

template <typename Word>
void fill_word(const Tensor& t, Word w) {
  Word* p = static_cast<Word*>(t.raw_data());
  launch_strided<1>(t.shape(), {&t.strides()}, "fill", [p, w] __device__(const int64_t(&off)[1]) { p[off[0]] = w; });
}

}  // namespace

void copy_strided(const Tensor& dst, const Tensor& src) {
  detail::require_cuda("copy", {&dst, &src});
  if (dst.shape() != src.shape())
    throw std::invalid_argument("kernels/cuda/copy.cu: copy of " + shape_str(src.shape()) + " into " + shape_str(dst.shape()));
  if (dst.numel() == 0) return;
  if (dst.dtype() != src.dtype()) return copy_convert(dst, src);
  switch (dst.element_size()) {
    case 1: return copy_same<uint8_t>(dst, src);
    case 2: return copy_same<uint16_t>(dst, src);
    case 4: return copy_same<uint32_t>(dst, src);
    case 8: return copy_same<uint64_t>(dst, src);
  }
  throw std::invalid_argument("kernels/cuda/copy.cu: unsupported element size");
}

void fill(const Tensor& t, double value) {
  detail::require_cuda("fill", {&t});
  if (t.numel() == 0) return;
  // The bit pattern is made on the host with the CPU path's conversions, so both fill alike.
  switch (t.dtype()) {
    case DType::f32: { const float v = float(value); uint32_t w; std::memcpy(&w, &v, 4); return fill_word<uint32_t>(t, w); }
    case DType::f64: { uint64_t w; std::memcpy(&w, &value, 8); return fill_word<uint64_t>(t, w); }
    case DType::i32: { const int32_t v = int32_t(value); uint32_t w; std::memcpy(&w, &v, 4); return fill_word<uint32_t>(t, w); }
    case DType::i64: { const int64_t v = int64_t(value); uint64_t w; std::memcpy(&w, &v, 8); return fill_word<uint64_t>(t, w); }
    case DType::u8: return fill_word<uint8_t>(t, uint8_t(value));
    case DType::bf16: return fill_word<uint16_t>(t, float_to_bf16(float(value)));
    case DType::f16: return fill_word<uint16_t>(t, float_to_f16(float(value)));
  }
}

}  // namespace vigt::cuda
