#pragma once
// Pieces shared by attention.cu (checks, simt kernels, dispatch) and attention_mma.cu (tensor-core
// kernels): the typed problem the kernels read (kernels/cuda/attention.h's AttentionParams with typed
// pointers and strides as arrays {batch, head, row}), element conversions, and the mma entry points.
#include <cuda_bf16.h>

#include <cstdint>

#include "kernels/cuda/attention.h"

namespace vigt::cuda::attention_detail {

template <typename T>
struct AccOf {
  using type = float;  // f32 and bf16 accumulate in f32
};
template <>
struct AccOf<double> {
  using type = double;
};

__device__ __forceinline__ float to_acc(float x) { return x; }
__device__ __forceinline__ double to_acc(double x) { return x; }
__device__ __forceinline__ float to_acc(__nv_bfloat16 x) { return __bfloat162float(x); }

template <typename T>
__device__ __forceinline__ T from_acc(float x);
template <>
__device__ __forceinline__ float from_acc<float>(float x) { return x; }
template <>
__device__ __forceinline__ __nv_bfloat16 from_acc<__nv_bfloat16>(float x) { return __float2bfloat16_rn(x); }
template <typename T>
__device__ __forceinline__ T from_acc(double x) { return T(x); }

__device__ __forceinline__ float fma_acc(float a, float b, float c) { return fmaf(a, b, c); }
__device__ __forceinline__ double fma_acc(double a, double b, double c) { return ::fma(a, b, c); }
__device__ __forceinline__ float exp_acc(float x) { return expf(x); }
__device__ __forceinline__ double exp_acc(double x) { return ::exp(x); }
__device__ __forceinline__ float log_acc(float x) { return logf(x); }
__device__ __forceinline__ double log_acc(double x) { return ::log(x); }

// AttentionParams, typed: T the element type, A the accumulation (and LSE / D) type.
template <typename T, typename A>
struct Problem {
  int64_t batch, heads, lq, lk, d, dv;
  const T* q;
  int64_t q_s[3];
  const T* k;
  int64_t k_s[3];
  const T* v;
  int64_t v_s[3];
  const uint8_t* mask;
  int64_t mask_s[2];
  double scale;
  T* out;
  int64_t out_s[3];
  A* lse;
};

template <typename T>
struct Grad {
  const T* d_out;
  int64_t d_out_s[3];
  T* d_q;
  int64_t d_q_s[3];
  T* d_k;
  int64_t d_k_s[3];
  T* d_v;
  int64_t d_v_s[3];
};

template <typename T, typename A>
Problem<T, A> make_problem(const AttentionParams& p) {
  Problem<T, A> r;
  r.batch = p.batch, r.heads = p.heads, r.lq = p.lq, r.lk = p.lk, r.d = p.d, r.dv = p.dv;
  r.q = static_cast<const T*>(p.q);
  r.q_s[0] = p.q_batch_stride, r.q_s[1] = p.q_head_stride, r.q_s[2] = p.q_row_stride;
  r.k = static_cast<const T*>(p.k);
  r.k_s[0] = p.k_batch_stride, r.k_s[1] = p.k_head_stride, r.k_s[2] = p.k_row_stride;
  r.v = static_cast<const T*>(p.v);
  r.v_s[0] = p.v_batch_stride, r.v_s[1] = p.v_head_stride, r.v_s[2] = p.v_row_stride;
  r.mask = p.key_padding_mask;
  r.mask_s[0] = p.mask_batch_stride, r.mask_s[1] = p.mask_key_stride;
  r.scale = p.scale;
  r.out = static_cast<T*>(p.out);
  r.out_s[0] = p.out_batch_stride, r.out_s[1] = p.out_head_stride, r.out_s[2] = p.out_row_stride;
  r.lse = static_cast<A*>(p.lse);
  return r;
}

template <typename T>
Grad<T> make_grad(const AttentionGradParams& g) {
  Grad<T> r;
  r.d_out = static_cast<const T*>(g.d_out);
  r.d_out_s[0] = g.d_out_batch_stride, r.d_out_s[1] = g.d_out_head_stride, r.d_out_s[2] = g.d_out_row_stride;
  r.d_q = static_cast<T*>(g.d_q);
  r.d_q_s[0] = g.d_q_batch_stride, r.d_q_s[1] = g.d_q_head_stride, r.d_q_s[2] = g.d_q_row_stride;
  r.d_k = static_cast<T*>(g.d_k);
  r.d_k_s[0] = g.d_k_batch_stride, r.d_k_s[1] = g.d_k_head_stride, r.d_k_s[2] = g.d_k_row_stride;
  r.d_v = static_cast<T*>(g.d_v);
  r.d_v_s[0] = g.d_v_batch_stride, r.d_v_s[1] = g.d_v_head_stride, r.d_v_s[2] = g.d_v_row_stride;
  return r;
}

// attention_mma.cu. mma_supports: bf16, d == dv in {64, 128}, every row start 16-byte aligned (base
// pointers and batch/head/row strides multiples of 8 elements) for q, k, v, out and, in the
// backward, d_out, d_q, d_k, d_v (the caller checks those with mma_grad_aligned).
bool mma_supports(const AttentionParams& p);
bool mma_grad_aligned(const AttentionGradParams& g);
void mma_forward(const AttentionParams& p);
// di: D = rowsum(dO * O), f32 [B, H, Lq], already computed.
void mma_backward(const AttentionGradParams& g, const float* di);

}  // namespace vigt::cuda::attention_detail
