#pragma once
// Fused (flash-style) scaled dot-product attention on the CPU, forward and backward, f32 and f64.
//
//   out[b,h,i,:] = sum_j P[b,h,i,j] v[b,h,j,:],  P = softmax_j(scale * q[b,h,i,:] . k[b,h,j,:] over keys j
//                                                           that are not padding)
//
// Algorithm (FlashAttention-2, Dao 2023; engine-anchors.md section 7 and lesson 11):
//   forward  - per (batch, head, block of kBlockQ query rows), loop over blocks of kBlockK keys:
//              S = Q_i K_j^T (a kBlockQ x kBlockK tile), online softmax (running row max m and sum l;
//              when m grows the partial output is rescaled by exp(m_old - m_new)), O_i += P V_j;
//              at the end O_i /= l and LSE_i = m + log(l) is saved.
//   backward - Di = rowsum(dO_i * O_i) first; then per (batch, head), for each key block j and each
//              query block i: P = exp(scale * Q_i K_j^T - LSE_i) recomputed, dV_j += P^T dO_i,
//              dP = dO_i V_j^T, dS = P * (dP - Di) * scale, dK_j += dS^T Q_i, dQ_i += dS K_j.
// No Lq x Lk buffer exists: the largest temporaries are the two kBlockQ x kBlockK tiles and K^T / V^T
// packed for one (batch, head) (d x Lk, so the score tile's B operand is read with unit stride).
//
// Layout: every tensor is a base pointer plus batch / head / row strides in elements; the last dim
// must be contiguous (stride 1). Packed-QKV views (row stride 3*H*D) and cross-attention (Lq != Lk,
// D != Dv) need no copies.
//
// Padding and fully masked rows: key_padding_mask[b, j] != 0 gives key j zero weight for every query of
// batch b. When every key of a batch is padding, that batch's output and all its gradients are zero
// and its LSE is -inf (attention() documents the choice; PyTorch would give NaN).
//
// Precision: f32 products accumulate in f32 in a fixed order (one FMA chain per element over its whole
// contraction), softmax row sums and Di accumulate in double; exp is a degree-7 polynomial after
// Cody-Waite reduction (relative error < 2 ulp of f32). f64 runs the portable path in double.
//
// Determinism: forward work items are (batch*head, query block) and backward items are whole
// (batch, head) pairs, split over OpenMP threads; every output element is produced by one thread in
// an order that depends only on the shapes, so results are bitwise identical at any thread count.
// The backward therefore uses at most batch*heads threads.
#include <cstdint>

namespace vigt::cpu {

// Tile sizes, shared by every ISA so that results do not depend on the ISA's tiling of the blocks:
// multiples of the AVX-512 tile (12 rows x 32 columns), kBlockK = 3 x 32 score columns.
inline constexpr int64_t kFlashBlockQ = 48;
inline constexpr int64_t kFlashBlockK = 96;

template <typename T>
struct FlashAttentionParams {
  int64_t batch = 0, heads = 0;  // B, H
  int64_t lq = 0, lk = 0;        // query and key lengths
  int64_t d = 0, dv = 0;         // head dim of q/k, of v/out
  // q [B, H, Lq, D], k [B, H, Lk, D], v [B, H, Lk, Dv]: element (b, h, i, c) at
  // x + b*x_batch_stride + h*x_head_stride + i*x_row_stride + c.
  const T* q = nullptr;
  int64_t q_batch_stride = 0, q_head_stride = 0, q_row_stride = 0;
  const T* k = nullptr;
  int64_t k_batch_stride = 0, k_head_stride = 0, k_row_stride = 0;
  const T* v = nullptr;
  int64_t v_batch_stride = 0, v_head_stride = 0, v_row_stride = 0;
  // u8 [B, Lk] (nonzero = padding) at mask + b*mask_batch_stride + j*mask_key_stride; null: no mask.
  const uint8_t* key_padding_mask = nullptr;
  int64_t mask_batch_stride = 0, mask_key_stride = 0;
  T scale = 1;
  // out [B, H, Lq, Dv] with its strides: written by the forward, read by the backward.
  T* out = nullptr;
  int64_t out_batch_stride = 0, out_head_stride = 0, out_row_stride = 0;
  // lse [B, H, Lq], contiguous: log sum_j exp(scale * s_ij) over valid keys (-inf for dead rows);
  // written by the forward, read by the backward.
  T* lse = nullptr;
};

template <typename T>
struct FlashAttentionGradParams {
  FlashAttentionParams<T> fwd;  // the forward's inputs, its out and its lse
  // d_out [B, H, Lq, Dv]: the incoming gradient, any batch/head/row strides, last dim contiguous.
  const T* d_out = nullptr;
  int64_t d_out_batch_stride = 0, d_out_head_stride = 0, d_out_row_stride = 0;
  // Gradients of q, k, v in their shapes, each with its own strides (last dim contiguous); they are
  // overwritten, never accumulated into. They must not alias the inputs.
  T* d_q = nullptr;
  int64_t d_q_batch_stride = 0, d_q_head_stride = 0, d_q_row_stride = 0;
  T* d_k = nullptr;
  int64_t d_k_batch_stride = 0, d_k_head_stride = 0, d_k_row_stride = 0;
  T* d_v = nullptr;
  int64_t d_v_batch_stride = 0, d_v_head_stride = 0, d_v_row_stride = 0;
};

// Writes p.out and p.lse. Throws std::invalid_argument on negative sizes or missing pointers.
void flash_attention_forward(const FlashAttentionParams<float>& p);
void flash_attention_forward(const FlashAttentionParams<double>& p);

// Writes g.d_q, g.d_k, g.d_v from g.fwd (with the out and lse of its forward) and g.d_out.
void flash_attention_backward(const FlashAttentionGradParams<float>& g);
void flash_attention_backward(const FlashAttentionGradParams<double>& g);

}  // namespace vigt::cpu
