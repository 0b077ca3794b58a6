#pragma once
// Fused (flash-style) scaled dot-product attention on the GPU, forward and backward: the CUDA twin of
// kernels/cpu/flash_attention.h (same contract, same LSE convention, same fully-masked rule).
//
//   out[b,h,i,:] = sum_j P[b,h,i,j] v[b,h,j,:],   P = softmax_j(scale * q[b,h,i,:] . k[b,h,j,:]) over the
//                                                 keys j of batch b that are not padding
//
// Arguments (AttentionParams; every size in elements, every stride in elements):
//   dtype      element type of q, k, v, out and (backward) d_out, d_q, d_k, d_v: f32, f64 or bf16.
//              Products accumulate in f32 (f64 for f64); bf16 values are widened on load and the
//              results rounded to bf16 (nearest even) on store.
//   batch B, heads H, lq (query rows), lk (key rows), d (head dim of q and k), dv (head dim of v, out).
//   q          [B, H, Lq, D]  element (b,h,i,c) at q + b*q_batch_stride + h*q_head_stride + i*q_row_stride + c
//   k          [B, H, Lk, D]  likewise with k_*_stride
//   v          [B, H, Lk, Dv] likewise with v_*_stride
//              Only the last dim must be contiguous: a packed QKV projection [B, N, 3*H*D] is read in
//              place (row stride 3*H*D, head stride D), and Lq != Lk (cross-attention) needs nothing.
//   key_padding_mask  null, or u8 [B, Lk] at mask + b*mask_batch_stride + j*mask_key_stride; nonzero =
//              key j of batch b is padding and gets weight 0 for every query of that batch.
//   scale      multiplies q.k (attention()'s default is 1/sqrt(D); the caller decides).
//   out        [B, H, Lq, Dv] with its own strides (last dim contiguous): written by the forward.
//   lse        [B, H, Lq] contiguous, f32 (f64 when dtype is f64): log sum_j exp(scale * q_i.k_j) over the
//              valid keys, -inf for a query whose every key is padding (its output row is 0). Written by
//              the forward, read by the backward.
// AttentionGradParams adds d_out [B, H, Lq, Dv] (incoming gradient, any strides, last dim contiguous) and
// d_q, d_k, d_v in the shapes of q, k, v with their own strides: overwritten (never accumulated into); they
// must not alias the inputs. d_q, d_k, d_v may be three interleaved blocks of one packed gradient.
//
// Algorithm (FlashAttention-2; engine-anchors.md lesson 11; docs/derivations/attention.md):
//   forward    one CTA per (query block, batch*head): loads Q_i once, loops over key blocks K_j, V_j in
//              shared memory, S = scale Q_i K_j^T, online softmax (running max m and sum l per row; the
//              partial output is rescaled by exp(m_old - m_new) when m grows), O_i += P V_j; at the end
//              O_i /= l, LSE_i = m + log l.
//   backward   (1) D_i = rowsum(dO_i * O_i) (in f64), one warp per row;
//              (2) dK/dV pass: one CTA per (key block j, batch*head) loops over query blocks i:
//                  P^T = exp(scale K_j Q_i^T - LSE_i), dP^T = V_j dO_i^T, dS^T = P^T (dP^T - D_i) scale,
//                  dV_j += P^T dO_i, dK_j += dS^T Q_i;
//              (3) dQ pass: one CTA per (query block i, batch*head) loops over key blocks j:
//                  P = exp(scale Q_i K_j^T - LSE_i), dP = dO_i V_j^T, dS = P (dP - D_i) scale, dQ_i += dS K_j.
//              P is recomputed twice (once per pass) instead of adding float atomics: every output element
//              is written by one thread after a fixed-order loop, so results are bitwise reproducible.
//
// Variants (kernels/cuda/attention.cu has the tile hierarchy of each):
//   simt   CUDA-core FMA in the accumulation type (exact f32 / f64 arithmetic, bf16 widened to f32),
//          any head dims up to 128 (d and dv independent); 16x16 threads, each a 4x4 (f32) or 2x2 (f64)
//          register tile of every score block.
//   mma    tensor cores (mma.sync, f32 accumulators, f32 softmax and LSE) for d == dv in {64, 128} and
//          16-byte aligned rows: bf16 inputs on m16n8k16; f32 inputs rounded to TF32 (10 mantissa bits,
//          round to nearest) on m16n8k8, i.e. "TF32 mode": faster than simt, ~5e-4 relative error.
//   automatic: mma for bf16 when it applies, else simt (f32 stays exact unless mma is asked for).
#include <cstdint>

#include "tensor/dtype.h"

namespace vigt::cuda {

struct AttentionParams {
  DType dtype = DType::f32;
  int64_t batch = 0, heads = 0, lq = 0, lk = 0, d = 0, dv = 0;
  const void* q = nullptr;
  int64_t q_batch_stride = 0, q_head_stride = 0, q_row_stride = 0;
  const void* k = nullptr;
  int64_t k_batch_stride = 0, k_head_stride = 0, k_row_stride = 0;
  const void* v = nullptr;
  int64_t v_batch_stride = 0, v_head_stride = 0, v_row_stride = 0;
  const uint8_t* key_padding_mask = nullptr;
  int64_t mask_batch_stride = 0, mask_key_stride = 0;
  double scale = 1.0;
  void* out = nullptr;
  int64_t out_batch_stride = 0, out_head_stride = 0, out_row_stride = 0;
  void* lse = nullptr;
};

struct AttentionGradParams {
  AttentionParams fwd;  // the forward's inputs, its out and its lse
  const void* d_out = nullptr;
  int64_t d_out_batch_stride = 0, d_out_head_stride = 0, d_out_row_stride = 0;
  void* d_q = nullptr;
  int64_t d_q_batch_stride = 0, d_q_head_stride = 0, d_q_row_stride = 0;
  void* d_k = nullptr;
  int64_t d_k_batch_stride = 0, d_k_head_stride = 0, d_k_row_stride = 0;
  void* d_v = nullptr;
  int64_t d_v_batch_stride = 0, d_v_head_stride = 0, d_v_row_stride = 0;
};

enum class AttentionVariant { automatic, simt, mma };

const char* attention_variant_name(AttentionVariant v);
// Whether `v` can run these parameters (automatic: always, when the head dims are <= 128).
bool attention_supports(const AttentionParams& p, AttentionVariant v);

// Writes p.out and p.lse. Throws std::invalid_argument (naming this file) on bad sizes, a missing pointer,
// an unsupported dtype or head dim, or a variant that cannot run p; CudaError on a failed launch.
void attention_forward(const AttentionParams& p, AttentionVariant v = AttentionVariant::automatic);
// Writes g.d_q, g.d_k, g.d_v. Scratch (D, [B, H, Lq]) comes from the caching device allocator.
void attention_backward(const AttentionGradParams& g, AttentionVariant v = AttentionVariant::automatic);

}  // namespace vigt::cuda
