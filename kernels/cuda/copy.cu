// Device copies and fills: the tensor layer's copy_into / contiguous_copy / cast / fill for
// Device::cuda tensors (registered by init(), see tensor/tensor.h DeviceTensorOps).
//
// Same-dtype copies move raw elements of the dtype's width (1, 2, 4 or 8 bytes), so i64 indices
// and bf16 bit patterns survive exactly. A dtype conversion reads each element as double (float
// for bf16/f16, as the CPU path does) and converts with the same C++ casts as tensor/tensor.cpp's
// copy_typed; f32 -> bf16/f16 rounds to nearest even like tensor/half.h.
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

template <typename Word>
void copy_same(const Tensor& dst, const Tensor& src) {
  Word* d = static_cast<Word*>(dst.raw_data());
  const Word* s = static_cast<const Word*>(src.raw_data());
  launch_strided<2>(dst.shape(), {&dst.strides(), &src.strides()}, "copy",
                    [d, s] __device__(const int64_t(&off)[2]) { d[off[0]] = s[off[1]]; });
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

bool aligned(const void* p, uintptr_t bytes) { return reinterpret_cast<uintptr_t>(p) % bytes == 0; }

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

void copy_convert(const Tensor& dst, const Tensor& src) {
  if (copy_contiguous_f32_bf16(dst, src)) return;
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
