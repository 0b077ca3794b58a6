#pragma once
// Shared by the GEMM kernels (gemm.cu, gemm_mma.cu, gemm_wgmma_sm90a.cu); CUDA sources only.
#include <cuda_bf16.h>
#include <cuda_runtime.h>

#include <cstdint>

#include "kernels/cuda/gemm.h"

namespace vigt::cuda::detail {

// Everything the fused epilogue needs, passed by value to every kernel (see gemm.h for the order).
struct Epilogue {
  void* c;
  int64_t ldc, stride_c;
  const void* residual;
  int64_t ld_residual, stride_residual;
  const void* bias;
  float alpha, beta;
  int m, n;
  bool c_bf16, bias_bf16, has_bias, has_gelu, has_residual;
};

Epilogue make_epilogue(const GemmParams& p);

__device__ __forceinline__ float load_f(const float* p, int64_t i) { return p[i]; }
__device__ __forceinline__ float load_f(const __nv_bfloat16* p, int64_t i) { return __bfloat162float(p[i]); }

__device__ __forceinline__ float load_any(const void* p, bool bf16, int64_t i) {
  return bf16 ? __bfloat162float(static_cast<const __nv_bfloat16*>(p)[i]) : static_cast<const float*>(p)[i];
}

// acc = alpha*sum; + bias; gelu; + residual; + beta*C_old, in that order (gemm.h).
__device__ __forceinline__ float epilogue_value(const Epilogue& e, int64_t b, int i, int j, float acc) {
  acc *= e.alpha;
  if (e.has_bias) acc += load_any(e.bias, e.bias_bf16, j);
  if (e.has_gelu) acc = 0.5f * acc * (1.0f + erff(acc * 0.70710678118654752f));
  if (e.has_residual) acc += load_any(e.residual, e.c_bf16, b * e.stride_residual + int64_t(i) * e.ld_residual + j);
  if (e.beta != 0.0f) acc += e.beta * load_any(e.c, e.c_bf16, b * e.stride_c + int64_t(i) * e.ldc + j);
  return acc;
}

// Bounds-checked store of one element of C (batch b, row i, column j).
__device__ __forceinline__ void epilogue_store(const Epilogue& e, int64_t b, int i, int j, float acc) {
  if (i >= e.m || j >= e.n) return;
  const float v = epilogue_value(e, b, i, j, acc);
  const int64_t off = b * e.stride_c + int64_t(i) * e.ldc + j;
  if (e.c_bf16)
    static_cast<__nv_bfloat16*>(e.c)[off] = __float2bfloat16_rn(v);
  else
    static_cast<float*>(e.c)[off] = v;
}

// Two adjacent columns j, j+1 of one row: one 4-byte (bf16) or 8-byte (f32) store when both are in range
// and the address is aligned, else two scalar stores.
__device__ __forceinline__ void epilogue_store2(const Epilogue& e, int64_t b, int i, int j, float a0, float a1) {
  if (i >= e.m || j >= e.n) return;
  const int64_t off = b * e.stride_c + int64_t(i) * e.ldc + j;
  if (j + 1 < e.n) {
    const float v0 = epilogue_value(e, b, i, j, a0), v1 = epilogue_value(e, b, i, j + 1, a1);
    if (e.c_bf16) {
      __nv_bfloat16* ptr = static_cast<__nv_bfloat16*>(e.c) + off;
      if ((reinterpret_cast<uintptr_t>(ptr) & 3) == 0) {
        *reinterpret_cast<__nv_bfloat162*>(ptr) = __floats2bfloat162_rn(v0, v1);
      } else {
        ptr[0] = __float2bfloat16_rn(v0);
        ptr[1] = __float2bfloat16_rn(v1);
      }
    } else {
      float* ptr = static_cast<float*>(e.c) + off;
      if ((reinterpret_cast<uintptr_t>(ptr) & 7) == 0) {
        *reinterpret_cast<float2*>(ptr) = make_float2(v0, v1);
      } else {
        ptr[0] = v0;
        ptr[1] = v1;
      }
    }
    return;
  }
  epilogue_store(e, b, i, j, a0);
  epilogue_store(e, b, i, j + 1, a1);
}

// Launchers, one per kernel family; p has been validated by gemm().
void launch_simt(const GemmParams& p, GemmVariant v, cudaStream_t s);
bool mma_supported(const GemmParams& p, bool bf16);
void launch_mma(const GemmParams& p, bool bf16, cudaStream_t s);
bool wgmma_supported(const GemmParams& p);  // false when the sm_90a object is not built or the device is not 9.0
void launch_wgmma(const GemmParams& p, cudaStream_t s);

// Operand addressing shared by the tensor-core paths: 16-byte chunks along the contiguous dimension.
inline bool aligned16(const void* ptr) { return (reinterpret_cast<uintptr_t>(ptr) & 15) == 0; }

}  // namespace vigt::cuda::detail
