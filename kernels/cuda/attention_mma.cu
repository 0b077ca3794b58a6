// Tensor-core attention (mma.sync, f32 accumulators), forward and the two backward passes, for
// d == dv in {64, 128}: bf16 inputs on m16n8k16, f32 inputs rounded to TF32 (round to nearest) on
// m16n8k8. Contract and algorithm: kernels/cuda/attention.h; D = rowsum(dO * O) comes from attention.cu.
//
// Tile hierarchy (every kernel: 4 warps = 128 threads; D the head dim; E the element type; KS the mma's
// k: 16 for bf16, 8 for TF32):
//   CTA tile    forward and dQ: 64 query rows (warp w owns rows 16 w .. 16 w + 15) x a loop over key blocks
//               of BK keys; dK/dV: 64 key rows (warp w owns 16) x a loop over query blocks of BQ queries.
//   warp tile   16 rows x (BK or BQ) scores = (BK / 8) m16n8 accumulators of 4 f32 per thread: thread
//               (g = lane / 4, t = lane % 4) holds rows g, g + 8 and columns 8 n + 2 t, 8 n + 2 t + 1, so a
//               row's max / sum is 2 xor-shuffles inside the quad; 16 x D outputs = D / 8 accumulators.
//   mma         A (16 x KS, 4 regs) from shared memory by ldmatrix.x4 (for TF32 each 8 x 8 b16 matrix is
//               8 rows x 4 f32, exactly the tf32 A layout), or from the score accumulators themselves: bf16:
//               two adjacent n8 tiles of P or dS, rounded, are the A fragment of one k16 step
//               (FlashAttention-2's register reuse); TF32: one n8 tile, its columns regrouped inside the quad
//               by 4 shuffles (thread t needs columns t and t + 4, it holds 2 t and 2 t + 1).
//               B (KS x 8, 2 regs) by ldmatrix.x4 (two n8 tiles at once) when the operand's rows run along n
//               (K in Q K^T); when they run along k (V in P V, dO in P^T dO, Q in dS^T Q, K in dS K):
//               ldmatrix.trans for bf16, four 4-byte loads for TF32 (no 32-bit transposing ldmatrix).
//   shared      every [rows][D] tile in 16-byte chunks, chunk c of row r stored at c ^ (r & 7): the 8
//               rows an ldmatrix phase reads land in 8 different bank groups, and so do the 4 rows of a
//               TF32 column load. Global -> shared by cp.async (16 bytes, zero-filled past the last row).
// Forward BK = 64 with K_{j+1} loaded while the softmax and P V_j run, V_j while S = Q K_j^T runs.
// Backward: dK/dV BQ = 64 (d 64) / 32 (d 128), dQ BK = 64 / 32, so that the accumulators (2 x 16 x D for
// dK and dV) and the score tiles fit in registers; the streamed operand of each pass is double-buffered.
// Softmax in base 2: x = scale * log2(e) * q.k, p = exp2(x - m); LSE = (m + log2 l) ln 2 (natural units,
// as the simt kernels and the CPU store it).
#include <cuda_bf16.h>
#include <cuda_runtime.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <type_traits>

#include "kernels/cuda/attention_internal.cuh"
#include "kernels/cuda/launch.cuh"
#include "kernels/cuda/runtime.h"

namespace vigt::cuda::attention_detail {

namespace {

using bf16 = __nv_bfloat16;

constexpr int kWarps = 4, kThreads = 32 * kWarps;
constexpr float kLog2e = 1.4426950408889634f, kLn2 = 0.6931471805599453f;

__device__ __forceinline__ uint32_t smem_addr(const void* p) { return uint32_t(__cvta_generic_to_shared(p)); }

__device__ __forceinline__ void cp_async16(void* dst, const void* src, int src_bytes) {
  asm volatile("cp.async.cg.shared.global [%0], [%1], 16, %2;\n" ::"r"(smem_addr(dst)), "l"(src), "r"(src_bytes));
}
__device__ __forceinline__ void cp_async_commit() { asm volatile("cp.async.commit_group;\n" ::); }
template <int N>
__device__ __forceinline__ void cp_async_wait() { asm volatile("cp.async.wait_group %0;\n" ::"n"(N)); }

template <typename E>
struct Elem;
template <>
struct Elem<bf16> {
  static constexpr int epc = 8, ks = 16;  // elements per 16-byte chunk, mma k
};
template <>
struct Elem<float> {
  static constexpr int epc = 4, ks = 8;
};

// Element offset of element (r, c) of a [rows][D] swizzled tile of E.
template <int D, typename E>
__device__ __forceinline__ int swz(int r, int c) {
  constexpr int epc = Elem<E>::epc, C = D / epc;
  return (r * C + ((c / epc) ^ (r & 7))) * epc + c % epc;
}

// Rows [0, ROWS) of a [*, D] matrix (row stride rs) into a swizzled tile; rows >= valid are zero.
// `safe` is a readable address handed to the zero-filling copies.
template <int D, int ROWS, typename E>
__device__ __forceinline__ void load_tile(E* s, const E* src, int64_t rs, int valid, const E* safe) {
  constexpr int epc = Elem<E>::epc, C = D / epc;
#pragma unroll
  for (int i = threadIdx.x; i < ROWS * C; i += kThreads) {
    const int r = i / C, c = i % C;
    const bool ok = r < valid;
    cp_async16(s + swz<D, E>(r, c * epc), ok ? src + r * rs + c * epc : safe, ok ? 16 : 0);
  }
}

__device__ __forceinline__ uint32_t to_tf32(float x) {  // round to nearest (the mma would truncate)
  uint32_t r;
  asm("cvt.rna.tf32.f32 %0, %1;\n" : "=r"(r) : "f"(x));
  return r;
}
__device__ __forceinline__ void to_tf32(uint32_t (&r)[4]) {
#pragma unroll
  for (int i = 0; i < 4; ++i) r[i] = to_tf32(__uint_as_float(r[i]));
}

__device__ __forceinline__ void ldmatrix_x4(uint32_t (&r)[4], uint32_t addr) {
  asm volatile("ldmatrix.sync.aligned.m8n8.x4.shared.b16 {%0,%1,%2,%3}, [%4];\n"
               : "=r"(r[0]), "=r"(r[1]), "=r"(r[2]), "=r"(r[3])
               : "r"(addr));
}
__device__ __forceinline__ void ldmatrix_x4_trans(uint32_t (&r)[4], uint32_t addr) {
  asm volatile("ldmatrix.sync.aligned.m8n8.x4.trans.shared.b16 {%0,%1,%2,%3}, [%4];\n"
               : "=r"(r[0]), "=r"(r[1]), "=r"(r[2]), "=r"(r[3])
               : "r"(addr));
}

// A fragment: rows r0 .. r0+15, columns k0 .. k0+KS-1 of a swizzled tile.
template <int D, typename E>
__device__ __forceinline__ void load_a(uint32_t (&a)[4], const E* s, int r0, int k0) {
  const int lane = threadIdx.x & 31;
  ldmatrix_x4(a, smem_addr(s + swz<D, E>(r0 + (lane & 15), k0 + (lane >> 4) * Elem<E>::epc)));
  if constexpr (std::is_same_v<E, float>) to_tf32(a);
}
// B fragments of two n8 tiles, the operand stored with n along rows (B^T row-major: K in Q K^T):
// rows n0 .. n0+15, columns k0 .. k0+KS-1. b[0], b[1]: tile n0; b[2], b[3]: tile n0 + 8.
template <int D, typename E>
__device__ __forceinline__ void load_b(uint32_t (&b)[4], const E* s, int n0, int k0) {
  const int lane = threadIdx.x & 31;
  ldmatrix_x4(b, smem_addr(s + swz<D, E>(n0 + ((lane >> 4) << 3) + (lane & 7), k0 + ((lane >> 3) & 1) * Elem<E>::epc)));
  if constexpr (std::is_same_v<E, float>) to_tf32(b);
}
// B fragments of two n8 tiles, the operand stored with k along rows (V in P V): rows k0 .. k0+KS-1,
// columns n0 .. n0+15.
template <int D, typename E>
__device__ __forceinline__ void load_bt(uint32_t (&b)[4], const E* s, int k0, int n0) {
  const int lane = threadIdx.x & 31;
  if constexpr (std::is_same_v<E, bf16>) {
    ldmatrix_x4_trans(b, smem_addr(s + swz<D, E>(k0 + (((lane >> 3) & 1) << 3) + (lane & 7), n0 + (lane >> 4) * 8)));
  } else {
    const int g = lane >> 2, t = lane & 3;  // b0: (k t, n g), b1: (k t + 4, n g)
    b[0] = to_tf32(s[swz<D, E>(k0 + t, n0 + g)]);
    b[1] = to_tf32(s[swz<D, E>(k0 + t + 4, n0 + g)]);
    b[2] = to_tf32(s[swz<D, E>(k0 + t, n0 + 8 + g)]);
    b[3] = to_tf32(s[swz<D, E>(k0 + t + 4, n0 + 8 + g)]);
  }
}

template <typename E>
__device__ __forceinline__ void mma(float (&c)[4], const uint32_t (&a)[4], uint32_t b0, uint32_t b1) {
  if constexpr (std::is_same_v<E, bf16>)
    asm volatile("mma.sync.aligned.m16n8k16.row.col.f32.bf16.bf16.f32 {%0,%1,%2,%3}, {%4,%5,%6,%7}, {%8,%9}, {%0,%1,%2,%3};\n"
                 : "+f"(c[0]), "+f"(c[1]), "+f"(c[2]), "+f"(c[3])
                 : "r"(a[0]), "r"(a[1]), "r"(a[2]), "r"(a[3]), "r"(b0), "r"(b1));
  else
    asm volatile("mma.sync.aligned.m16n8k8.row.col.f32.tf32.tf32.f32 {%0,%1,%2,%3}, {%4,%5,%6,%7}, {%8,%9}, {%0,%1,%2,%3};\n"
                 : "+f"(c[0]), "+f"(c[1]), "+f"(c[2]), "+f"(c[3])
                 : "r"(a[0]), "r"(a[1]), "r"(a[2]), "r"(a[3]), "r"(b0), "r"(b1));
}

__device__ __forceinline__ uint32_t pack_bf16(float lo, float hi) {
  const __nv_bfloat162 h = __floats2bfloat162_rn(lo, hi);  // .x (lo) in the low half
  uint32_t r;
  memcpy(&r, &h, 4);
  return r;
}

// The A fragment of k step kk (columns KS kk .. KS kk + KS - 1) from score accumulators c.
template <typename E, int N>
__device__ __forceinline__ void acc_to_a(uint32_t (&a)[4], const float (&c)[N][4], int kk) {
  if constexpr (std::is_same_v<E, bf16>) {  // tiles 2 kk, 2 kk + 1: already the k16 A layout
    a[0] = pack_bf16(c[2 * kk][0], c[2 * kk][1]);
    a[1] = pack_bf16(c[2 * kk][2], c[2 * kk][3]);
    a[2] = pack_bf16(c[2 * kk + 1][0], c[2 * kk + 1][1]);
    a[3] = pack_bf16(c[2 * kk + 1][2], c[2 * kk + 1][3]);
  } else {  // tile kk; a0 (g, t), a1 (g + 8, t), a2 (g, t + 4), a3 (g + 8, t + 4)
    const int lane = threadIdx.x & 31, t = lane & 3, quad = lane & ~3;
    const int lo = quad | (t >> 1), hi = quad | 2 | (t >> 1);  // lanes holding columns t, t + 4
    const bool odd = t & 1;
    const float r0e = __shfl_sync(0xffffffffu, c[kk][0], lo), r0o = __shfl_sync(0xffffffffu, c[kk][1], lo);
    const float r1e = __shfl_sync(0xffffffffu, c[kk][2], lo), r1o = __shfl_sync(0xffffffffu, c[kk][3], lo);
    const float r2e = __shfl_sync(0xffffffffu, c[kk][0], hi), r2o = __shfl_sync(0xffffffffu, c[kk][1], hi);
    const float r3e = __shfl_sync(0xffffffffu, c[kk][2], hi), r3o = __shfl_sync(0xffffffffu, c[kk][3], hi);
    a[0] = to_tf32(odd ? r0o : r0e);
    a[1] = to_tf32(odd ? r1o : r1e);
    a[2] = to_tf32(odd ? r2o : r2e);
    a[3] = to_tf32(odd ? r3o : r3e);
  }
}

__device__ __forceinline__ float quad_max(float v) {
  v = fmaxf(v, __shfl_xor_sync(0xffffffffu, v, 1));
  return fmaxf(v, __shfl_xor_sync(0xffffffffu, v, 2));
}
__device__ __forceinline__ float quad_sum(float v) {
  v += __shfl_xor_sync(0xffffffffu, v, 1);
  return v + __shfl_xor_sync(0xffffffffu, v, 2);
}

template <typename E>
__device__ __forceinline__ bool key_valid(const Problem<E, float>& p, int64_t b, int64_t key) {
  return key < p.lk && (!p.mask || p.mask[b * p.mask_s[0] + key * p.mask_s[1]] == 0);
}

// Stores rows (g, g + 8) x columns (8 n + 2 t, + 1) of 16 x D accumulators, scaled, as E, for rows < rows.
template <int D, typename E>
__device__ __forceinline__ void store_rows(E* dst, int64_t rs, int rows, const float (&acc)[D / 8][4], float s0, float s1) {
  const int lane = threadIdx.x & 31, g = lane >> 2, t = lane & 3;
  auto put = [](E* at, float x, float y) {
    if constexpr (std::is_same_v<E, bf16>) *reinterpret_cast<__nv_bfloat162*>(at) = __floats2bfloat162_rn(x, y);
    else *reinterpret_cast<float2*>(at) = float2{x, y};
  };
#pragma unroll
  for (int n = 0; n < D / 8; ++n) {
    if (g < rows) put(dst + g * rs + 8 * n + 2 * t, acc[n][0] * s0, acc[n][1] * s0);
    if (g + 8 < rows) put(dst + (g + 8) * rs + 8 * n + 2 * t, acc[n][2] * s1, acc[n][3] * s1);
  }
}

// ---------------------------------------------------------------------------------------------
// Forward. Grid (ceil(Lq / 64), min(B H, 65535)). Shared: sQ [64][D], sK [64][D], sV [64][D] of E,
// valid [64] f32.
template <int D, typename E>
__global__ void __launch_bounds__(kThreads) mma_forward_kernel(Problem<E, float> p) {
  constexpr int BQ = 64, BK = 64, KS = Elem<E>::ks;
  extern __shared__ __align__(128) unsigned char smem_raw[];
  E* sQ = reinterpret_cast<E*>(smem_raw);
  E* sK = sQ + BQ * D;
  E* sV = sK + BK * D;
  float* sValid = reinterpret_cast<float*>(sV + BK * D);
  const int warp = threadIdx.x >> 5, lane = threadIdx.x & 31, g = lane >> 2, t = lane & 3;
  const int64_t q0 = int64_t(blockIdx.x) * BQ;
  const int qn = int(min(int64_t(BQ), p.lq - q0));
  const float sl2 = float(p.scale) * kLog2e, ninf = -INFINITY;
  const int nkb = int((p.lk + BK - 1) / BK);
  for (int64_t bh = blockIdx.y; bh < p.batch * p.heads; bh += gridDim.y) {
    const int64_t b = bh / p.heads, h = bh % p.heads;
    const E* q = p.q + b * p.q_s[0] + h * p.q_s[1];
    const E* k = p.k + b * p.k_s[0] + h * p.k_s[1];
    const E* v = p.v + b * p.v_s[0] + h * p.v_s[1];
    __syncthreads();  // the previous (batch, head) is done with every tile
    load_tile<D, BQ, E>(sQ, q + q0 * p.q_s[2], p.q_s[2], qn, q);
    if (nkb > 0) load_tile<D, BK, E>(sK, k, p.k_s[2], int(min(int64_t(BK), p.lk)), k);
    cp_async_commit();
    float o[D / 8][4];  // (16, D) output rows of this warp
#pragma unroll
    for (int n = 0; n < D / 8; ++n) o[n][0] = o[n][1] = o[n][2] = o[n][3] = 0.f;
    float m[2] = {ninf, ninf}, l[2] = {0.f, 0.f};
    // (16, D) Q rows of this warp as A fragments, kept in registers when they take <= 32 of them
    // (bf16, TF32 at d 64); TF32 at d 128 reloads them from sQ per key block instead.
    constexpr bool kKeepQ = (D / KS) * 4 <= 32;
    uint32_t qf[kKeepQ ? D / KS : 1][4];
    for (int kb = 0; kb < nkb; ++kb) {
      const int64_t k0 = int64_t(kb) * BK;
      const int kn = int(min(int64_t(BK), p.lk - k0));
      load_tile<D, BK, E>(sV, v + k0 * p.v_s[2], p.v_s[2], kn, v);
      cp_async_commit();
      for (int j = threadIdx.x; j < BK; j += kThreads) sValid[j] = key_valid(p, b, k0 + j) ? 1.f : 0.f;
      cp_async_wait<1>();  // Q and K_kb are in
      __syncthreads();
      if (kKeepQ && kb == 0) {
#pragma unroll
        for (int ks = 0; ks < (kKeepQ ? D / KS : 0); ++ks) load_a<D, E>(qf[ks], sQ, 16 * warp, KS * ks);
      }
      float s[BK / 8][4];  // (16, BK) scores
#pragma unroll
      for (int n = 0; n < BK / 8; ++n) s[n][0] = s[n][1] = s[n][2] = s[n][3] = 0.f;
#pragma unroll
      for (int ks = 0; ks < D / KS; ++ks) {
        uint32_t qa[4];
        if constexpr (kKeepQ) {
#pragma unroll
          for (int i = 0; i < 4; ++i) qa[i] = qf[ks][i];
        } else {
          load_a<D, E>(qa, sQ, 16 * warp, KS * ks);
        }
#pragma unroll
        for (int np = 0; np < BK / 16; ++np) {
          uint32_t bf[4];
          load_b<D, E>(bf, sK, 16 * np, KS * ks);
          mma<E>(s[2 * np], qa, bf[0], bf[1]);
          mma<E>(s[2 * np + 1], qa, bf[2], bf[3]);
        }
      }
      __syncthreads();  // every warp is done with sK
      if (kb + 1 < nkb) {
        load_tile<D, BK, E>(sK, k + (k0 + BK) * p.k_s[2], p.k_s[2], int(min(int64_t(BK), p.lk - k0 - BK)), k);
        cp_async_commit();
      }
      // Online softmax on rows g (hh = 0) and g + 8 (hh = 1).
#pragma unroll
      for (int hh = 0; hh < 2; ++hh) {
        float mx = ninf;
#pragma unroll
        for (int n = 0; n < BK / 8; ++n)
#pragma unroll
          for (int e = 0; e < 2; ++e) {
            const float x = sValid[8 * n + 2 * t + e] != 0.f ? s[n][2 * hh + e] * sl2 : ninf;
            s[n][2 * hh + e] = x;
            mx = fmaxf(mx, x);
          }
        mx = quad_max(mx);
        const float m_new = fmaxf(m[hh], mx);
        float rs = 0.f;
#pragma unroll
        for (int n = 0; n < BK / 8; ++n)
#pragma unroll
          for (int e = 0; e < 2; ++e) {
            const float x = s[n][2 * hh + e];
            const float pe = x == ninf ? 0.f : exp2f(x - m_new);
            s[n][2 * hh + e] = pe;
            rs += pe;
          }
        rs = quad_sum(rs);
        const float alpha = m[hh] == m_new ? 1.f : exp2f(m[hh] - m_new);
        l[hh] = l[hh] * alpha + rs;
        m[hh] = m_new;
#pragma unroll
        for (int n = 0; n < D / 8; ++n) o[n][2 * hh] *= alpha, o[n][2 * hh + 1] *= alpha;
      }
      if (kb + 1 < nkb) cp_async_wait<1>();  // V_kb is in (K_{kb+1} may still be in flight)
      else cp_async_wait<0>();
      __syncthreads();
#pragma unroll
      for (int kk = 0; kk < BK / KS; ++kk) {
        uint32_t a[4];
        acc_to_a<E>(a, s, kk);
#pragma unroll
        for (int dp = 0; dp < D / 16; ++dp) {
          uint32_t bf[4];
          load_bt<D, E>(bf, sV, KS * kk, 16 * dp);
          mma<E>(o[2 * dp], a, bf[0], bf[1]);
          mma<E>(o[2 * dp + 1], a, bf[2], bf[3]);
        }
      }
      __syncthreads();  // every warp is done with sV and sValid
    }
    cp_async_wait<0>();  // Lk = 0: the Q copy
    const int r0 = 16 * warp;
    const bool dead0 = m[0] == ninf, dead1 = m[1] == ninf;
    store_rows<D, E>(p.out + b * p.out_s[0] + h * p.out_s[1] + (q0 + r0) * p.out_s[2], p.out_s[2], qn - r0, o, dead0 ? 0.f : 1.f / l[0],
                  dead1 ? 0.f : 1.f / l[1]);
    if (t == 0) {
      if (r0 + g < qn) p.lse[bh * p.lq + q0 + r0 + g] = dead0 ? ninf : (m[0] + log2f(l[0])) * kLn2;
      if (r0 + g + 8 < qn) p.lse[bh * p.lq + q0 + r0 + g + 8] = dead1 ? ninf : (m[1] + log2f(l[1])) * kLn2;
    }
  }
}

// ---------------------------------------------------------------------------------------------
// dK/dV pass. Grid (ceil(Lk / 64), min(B H, 65535)). Shared: sK, sV [64][D], sQ, sdO [2][BQ][D] of E
// (double-buffered: query block i + 1 loads during block i), lse2 (LSE log2 e), di [2][BQ] f32. Per query block: S^T = K Q^T, dP^T = V dO^T (16 keys x BQ per warp),
// P^T, dS^T in registers, then dV += P^T dO, dK += dS^T Q (16 keys x D per warp).
template <int D, int BQ, typename E>
__global__ void __launch_bounds__(kThreads) mma_dkdv_kernel(Problem<E, float> p, Grad<E> gr, const float* di) {
  constexpr int BK = 64, KS = Elem<E>::ks;
  extern __shared__ __align__(128) unsigned char smem_raw[];
  E* sK = reinterpret_cast<E*>(smem_raw);
  E* sV = sK + BK * D;
  E* sQb = sV + BK * D;                                // [2][BQ][D]: query block i and i + 1
  E* sdOb = sQb + 2 * BQ * D;                          // [2][BQ][D]
  float* sLb = reinterpret_cast<float*>(sdOb + 2 * BQ * D);  // [2][BQ]
  float* sDib = sLb + 2 * BQ;                          // [2][BQ]
  const int warp = threadIdx.x >> 5, lane = threadIdx.x & 31, g = lane >> 2, t = lane & 3;
  const int64_t k0 = int64_t(blockIdx.x) * BK;
  const int kn = int(min(int64_t(BK), p.lk - k0));
  const float sl2 = float(p.scale) * kLog2e, scale = float(p.scale), ninf = -INFINITY;
  for (int64_t bh = blockIdx.y; bh < p.batch * p.heads; bh += gridDim.y) {
    const int64_t b = bh / p.heads, h = bh % p.heads;
    const E* q = p.q + b * p.q_s[0] + h * p.q_s[1];
    const E* go = gr.d_out + b * gr.d_out_s[0] + h * gr.d_out_s[1];
    const E* k = p.k + b * p.k_s[0] + h * p.k_s[1];
    const E* v = p.v + b * p.v_s[0] + h * p.v_s[1];
    // Query block i0 into buffer `buf`: Q and dO by cp.async (the caller commits), LSE (log2 units) and D.
    auto load_queries = [&](int64_t i0, int buf) {
      const int qn = int(min(int64_t(BQ), p.lq - i0));
      load_tile<D, BQ, E>(sQb + buf * BQ * D, q + i0 * p.q_s[2], p.q_s[2], qn, q);
      load_tile<D, BQ, E>(sdOb + buf * BQ * D, go + i0 * gr.d_out_s[2], gr.d_out_s[2], qn, go);
      for (int i = threadIdx.x; i < BQ; i += kThreads) {
        const float L = i < qn ? p.lse[bh * p.lq + i0 + i] : ninf;
        sLb[buf * BQ + i] = L == ninf ? ninf : L * kLog2e;
        sDib[buf * BQ + i] = i < qn ? di[bh * p.lq + i0 + i] : 0.f;
      }
    };
    __syncthreads();  // the previous (batch, head) is done with every tile
    load_tile<D, BK, E>(sK, k + k0 * p.k_s[2], p.k_s[2], kn, k);
    load_tile<D, BK, E>(sV, v + k0 * p.v_s[2], p.v_s[2], kn, v);
    if (p.lq > 0) load_queries(0, 0);
    cp_async_commit();
    const bool valid0 = key_valid(p, b, k0 + 16 * warp + g), valid1 = key_valid(p, b, k0 + 16 * warp + g + 8);
    float dk[D / 8][4], dv[D / 8][4];  // (16, D) of this warp's keys
#pragma unroll
    for (int n = 0; n < D / 8; ++n)
#pragma unroll
      for (int e = 0; e < 4; ++e) dk[n][e] = dv[n][e] = 0.f;
    int it = 0;
    for (int64_t i0 = 0; i0 < p.lq; i0 += BQ, ++it) {
      const int cur = it & 1;
      // Block i0 + BQ streams into the other buffer while this one is computed on; that buffer was
      // last read in the previous iteration, which ended with a barrier.
      if (i0 + BQ < p.lq) {
        load_queries(i0 + BQ, cur ^ 1);
        cp_async_commit();
        cp_async_wait<1>();  // block i0 is in
      } else {
        cp_async_wait<0>();
      }
      __syncthreads();
      const E* sQ = sQb + cur * BQ * D;
      const E* sdO = sdOb + cur * BQ * D;
      const float* sL = sLb + cur * BQ;
      const float* sDi = sDib + cur * BQ;
      float st[BQ / 8][4], dpt[BQ / 8][4];  // (16 keys, BQ queries)
#pragma unroll
      for (int n = 0; n < BQ / 8; ++n)
#pragma unroll
        for (int e = 0; e < 4; ++e) st[n][e] = dpt[n][e] = 0.f;
#pragma unroll
      for (int ks = 0; ks < D / KS; ++ks) {
        uint32_t ka[4], va[4];
        load_a<D, E>(ka, sK, 16 * warp, KS * ks);
        load_a<D, E>(va, sV, 16 * warp, KS * ks);
#pragma unroll
        for (int np = 0; np < BQ / 16; ++np) {
          uint32_t bf[4];
          load_b<D, E>(bf, sQ, 16 * np, KS * ks);
          mma<E>(st[2 * np], ka, bf[0], bf[1]);
          mma<E>(st[2 * np + 1], ka, bf[2], bf[3]);
          load_b<D, E>(bf, sdO, 16 * np, KS * ks);
          mma<E>(dpt[2 * np], va, bf[0], bf[1]);
          mma<E>(dpt[2 * np + 1], va, bf[2], bf[3]);
        }
      }
#pragma unroll
      for (int n = 0; n < BQ / 8; ++n)
#pragma unroll
        for (int e = 0; e < 4; ++e) {
          const int col = 8 * n + 2 * t + (e & 1);
          const bool valid = e < 2 ? valid0 : valid1;
          const float L = sL[col];
          const float pe = (valid && L != ninf) ? exp2f(st[n][e] * sl2 - L) : 0.f;
          st[n][e] = pe;                                                  // P^T
          dpt[n][e] = pe == 0.f ? 0.f : pe * (dpt[n][e] - sDi[col]) * scale;  // dS^T
        }
#pragma unroll
      for (int kk = 0; kk < BQ / KS; ++kk) {
        uint32_t ap[4], ad[4];
        acc_to_a<E>(ap, st, kk);
        acc_to_a<E>(ad, dpt, kk);
#pragma unroll
        for (int dp = 0; dp < D / 16; ++dp) {
          uint32_t bf[4];
          load_bt<D, E>(bf, sdO, KS * kk, 16 * dp);
          mma<E>(dv[2 * dp], ap, bf[0], bf[1]);
          mma<E>(dv[2 * dp + 1], ap, bf[2], bf[3]);
          load_bt<D, E>(bf, sQ, KS * kk, 16 * dp);
          mma<E>(dk[2 * dp], ad, bf[0], bf[1]);
          mma<E>(dk[2 * dp + 1], ad, bf[2], bf[3]);
        }
      }
      __syncthreads();  // every warp is done with buffer `cur` before it is refilled
    }
    cp_async_wait<0>();  // Lq = 0: the K, V copies
    const int r0 = 16 * warp;
    store_rows<D, E>(gr.d_k + b * gr.d_k_s[0] + h * gr.d_k_s[1] + (k0 + r0) * gr.d_k_s[2], gr.d_k_s[2], kn - r0, dk, 1.f, 1.f);
    store_rows<D, E>(gr.d_v + b * gr.d_v_s[0] + h * gr.d_v_s[1] + (k0 + r0) * gr.d_v_s[2], gr.d_v_s[2], kn - r0, dv, 1.f, 1.f);
  }
}

// ---------------------------------------------------------------------------------------------
// dQ pass. Grid (ceil(Lq / 64), min(B H, 65535)). Shared: sQ, sdO [64][D], sK, sV [2][BK][D] of E
// (double-buffered: key block j + 1 loads during block j), valid [2][BK] f32. Per key block: S = Q K^T, dP = dO V^T (16 queries x BK per warp), dS in registers,
// dQ += dS K (16 x D per warp).
template <int D, int BK, typename E>
__global__ void __launch_bounds__(kThreads) mma_dq_kernel(Problem<E, float> p, Grad<E> gr, const float* di) {
  constexpr int BQ = 64, KS = Elem<E>::ks;
  extern __shared__ __align__(128) unsigned char smem_raw[];
  E* sQ = reinterpret_cast<E*>(smem_raw);
  E* sdO = sQ + BQ * D;
  E* sKb = sdO + BQ * D;                                // [2][BK][D]: key block j and j + 1
  E* sVb = sKb + 2 * BK * D;                            // [2][BK][D]
  float* sValidb = reinterpret_cast<float*>(sVb + 2 * BK * D);  // [2][BK]
  const int warp = threadIdx.x >> 5, lane = threadIdx.x & 31, g = lane >> 2, t = lane & 3;
  const int64_t q0 = int64_t(blockIdx.x) * BQ;
  const int qn = int(min(int64_t(BQ), p.lq - q0));
  const float sl2 = float(p.scale) * kLog2e, scale = float(p.scale), ninf = -INFINITY;
  for (int64_t bh = blockIdx.y; bh < p.batch * p.heads; bh += gridDim.y) {
    const int64_t b = bh / p.heads, h = bh % p.heads;
    const E* q = p.q + b * p.q_s[0] + h * p.q_s[1];
    const E* go = gr.d_out + b * gr.d_out_s[0] + h * gr.d_out_s[1];
    const E* k = p.k + b * p.k_s[0] + h * p.k_s[1];
    const E* v = p.v + b * p.v_s[0] + h * p.v_s[1];
    // Key block k0 into buffer `buf`: K and V by cp.async (the caller commits), the validity flags.
    auto load_keys = [&](int64_t k0, int buf) {
      const int kn = int(min(int64_t(BK), p.lk - k0));
      load_tile<D, BK, E>(sKb + buf * BK * D, k + k0 * p.k_s[2], p.k_s[2], kn, k);
      load_tile<D, BK, E>(sVb + buf * BK * D, v + k0 * p.v_s[2], p.v_s[2], kn, v);
      for (int j = threadIdx.x; j < BK; j += kThreads) sValidb[buf * BK + j] = key_valid(p, b, k0 + j) ? 1.f : 0.f;
    };
    __syncthreads();  // the previous (batch, head) is done with every tile
    load_tile<D, BQ, E>(sQ, q + q0 * p.q_s[2], p.q_s[2], qn, q);
    load_tile<D, BQ, E>(sdO, go + q0 * gr.d_out_s[2], gr.d_out_s[2], qn, go);
    if (p.lk > 0) load_keys(0, 0);
    cp_async_commit();
    // LSE (log2 units) and D of rows g, g + 8 of this warp.
    float L[2], Dr[2];
#pragma unroll
    for (int hh = 0; hh < 2; ++hh) {
      const int r = 16 * warp + g + 8 * hh;
      const float lse = r < qn ? p.lse[bh * p.lq + q0 + r] : ninf;
      L[hh] = lse == ninf ? ninf : lse * kLog2e;
      Dr[hh] = r < qn ? di[bh * p.lq + q0 + r] : 0.f;
    }
    float dq[D / 8][4];
#pragma unroll
    for (int n = 0; n < D / 8; ++n) dq[n][0] = dq[n][1] = dq[n][2] = dq[n][3] = 0.f;
    int it = 0;
    for (int64_t k0 = 0; k0 < p.lk; k0 += BK, ++it) {
      const int cur = it & 1;
      // Block k0 + BK streams into the other buffer (last read in the previous iteration, which ended
      // with a barrier) while this one is computed on.
      if (k0 + BK < p.lk) {
        load_keys(k0 + BK, cur ^ 1);
        cp_async_commit();
        cp_async_wait<1>();  // block k0 (and Q, dO) are in
      } else {
        cp_async_wait<0>();
      }
      __syncthreads();
      const E* sK = sKb + cur * BK * D;
      const E* sV = sVb + cur * BK * D;
      const float* sValid = sValidb + cur * BK;
      float s[BK / 8][4], dp[BK / 8][4];  // (16 queries, BK keys)
#pragma unroll
      for (int n = 0; n < BK / 8; ++n)
#pragma unroll
        for (int e = 0; e < 4; ++e) s[n][e] = dp[n][e] = 0.f;
#pragma unroll
      for (int ks = 0; ks < D / KS; ++ks) {
        uint32_t qa[4], oa[4];
        load_a<D, E>(qa, sQ, 16 * warp, KS * ks);
        load_a<D, E>(oa, sdO, 16 * warp, KS * ks);
#pragma unroll
        for (int np = 0; np < BK / 16; ++np) {
          uint32_t bf[4];
          load_b<D, E>(bf, sK, 16 * np, KS * ks);
          mma<E>(s[2 * np], qa, bf[0], bf[1]);
          mma<E>(s[2 * np + 1], qa, bf[2], bf[3]);
          load_b<D, E>(bf, sV, 16 * np, KS * ks);
          mma<E>(dp[2 * np], oa, bf[0], bf[1]);
          mma<E>(dp[2 * np + 1], oa, bf[2], bf[3]);
        }
      }
#pragma unroll
      for (int n = 0; n < BK / 8; ++n)
#pragma unroll
        for (int e = 0; e < 4; ++e) {
          const int hh = e >> 1;
          const float pe = (sValid[8 * n + 2 * t + (e & 1)] != 0.f && L[hh] != ninf) ? exp2f(s[n][e] * sl2 - L[hh]) : 0.f;
          dp[n][e] = pe == 0.f ? 0.f : pe * (dp[n][e] - Dr[hh]) * scale;  // dS
        }
#pragma unroll
      for (int kk = 0; kk < BK / KS; ++kk) {
        uint32_t a[4];
        acc_to_a<E>(a, dp, kk);
#pragma unroll
        for (int dd = 0; dd < D / 16; ++dd) {
          uint32_t bf[4];
          load_bt<D, E>(bf, sK, KS * kk, 16 * dd);
          mma<E>(dq[2 * dd], a, bf[0], bf[1]);
          mma<E>(dq[2 * dd + 1], a, bf[2], bf[3]);
        }
      }
      __syncthreads();  // every warp is done with buffer `cur` before it is refilled
    }
    cp_async_wait<0>();  // Lk = 0: the Q, dO copies
    const int r0 = 16 * warp;
    store_rows<D, E>(gr.d_q + b * gr.d_q_s[0] + h * gr.d_q_s[1] + (q0 + r0) * gr.d_q_s[2], gr.d_q_s[2], qn - r0, dq, 1.f, 1.f);
  }
}

// ---------------------------------------------------------------------------------------------

// Every row start 16-byte aligned: the base and each stride (in elements of `esize` bytes).
bool aligned(const void* ptr, size_t esize, std::initializer_list<int64_t> strides) {
  if (reinterpret_cast<uintptr_t>(ptr) % 16 != 0) return false;
  for (int64_t s : strides)
    if ((s * int64_t(esize)) % 16 != 0) return false;
  return true;
}

dim3 grid_of(int64_t blocks, int64_t bh) { return dim3(unsigned(blocks), unsigned(std::min<int64_t>(bh, 65535))); }

template <typename Kernel>
void launch_prep(Kernel kernel, size_t smem) {
  VIGT_CUDA_CHECK(cudaFuncSetAttribute(kernel, cudaFuncAttributeMaxDynamicSharedMemorySize, int(smem)));
}

template <int D, typename E>
void forward_typed(const Problem<E, float>& pr) {
  const size_t smem = size_t(3 * 64 * D) * sizeof(E) + 64 * sizeof(float);
  auto kernel = mma_forward_kernel<D, E>;
  launch_prep(kernel, smem);
  kernel<<<grid_of((pr.lq + 63) / 64, pr.batch * pr.heads), kThreads, smem>>>(pr);
  detail::check_launch("attention mma_forward_kernel");
}

template <int D, typename E>
void backward_typed(const Problem<E, float>& pr, const Grad<E>& gr, const float* di) {
  constexpr int B2 = D == 64 ? 64 : 32;  // BQ of the dK/dV pass, BK of the dQ pass
  if (pr.lk > 0) {
    const size_t smem = size_t((2 * 64 + 4 * B2) * D) * sizeof(E) + 4 * B2 * sizeof(float);
    auto kernel = mma_dkdv_kernel<D, B2, E>;
    launch_prep(kernel, smem);
    kernel<<<grid_of((pr.lk + 63) / 64, pr.batch * pr.heads), kThreads, smem>>>(pr, gr, di);
    detail::check_launch("attention mma_dkdv_kernel");
  }
  if (pr.lq > 0) {
    const size_t smem = size_t((2 * 64 + 4 * B2) * D) * sizeof(E) + 2 * B2 * sizeof(float);
    auto kernel = mma_dq_kernel<D, B2, E>;
    launch_prep(kernel, smem);
    kernel<<<grid_of((pr.lq + 63) / 64, pr.batch * pr.heads), kThreads, smem>>>(pr, gr, di);
    detail::check_launch("attention mma_dq_kernel");
  }
}

template <typename E>
void forward_dispatch(const AttentionParams& p) {
  const Problem<E, float> pr = make_problem<E, float>(p);
  if (p.d == 64) forward_typed<64, E>(pr);
  else forward_typed<128, E>(pr);
}

template <typename E>
void backward_dispatch(const AttentionGradParams& g, const float* di) {
  const Problem<E, float> pr = make_problem<E, float>(g.fwd);
  const Grad<E> gr = make_grad<E>(g);
  if (g.fwd.d == 64) backward_typed<64, E>(pr, gr, di);
  else backward_typed<128, E>(pr, gr, di);
}

}  // namespace

bool mma_supports(const AttentionParams& p) {
  if ((p.dtype != DType::bf16 && p.dtype != DType::f32) || p.d != p.dv || (p.d != 64 && p.d != 128)) return false;
  // Pointers may be null while a caller only asks about shapes and dtype (attention_supports).
  const size_t es = dtype_size(p.dtype);
  auto ok = [es](const void* ptr, std::initializer_list<int64_t> s) { return !ptr || aligned(ptr, es, s); };
  return ok(p.q, {p.q_batch_stride, p.q_head_stride, p.q_row_stride}) && ok(p.k, {p.k_batch_stride, p.k_head_stride, p.k_row_stride}) &&
         ok(p.v, {p.v_batch_stride, p.v_head_stride, p.v_row_stride}) &&
         ok(p.out, {p.out_batch_stride, p.out_head_stride, p.out_row_stride});
}

bool mma_grad_aligned(const AttentionGradParams& g) {
  const size_t es = dtype_size(g.fwd.dtype);
  auto ok = [es](const void* ptr, std::initializer_list<int64_t> s) { return !ptr || aligned(ptr, es, s); };
  return ok(g.d_out, {g.d_out_batch_stride, g.d_out_head_stride, g.d_out_row_stride}) &&
         ok(g.d_q, {g.d_q_batch_stride, g.d_q_head_stride, g.d_q_row_stride}) &&
         ok(g.d_k, {g.d_k_batch_stride, g.d_k_head_stride, g.d_k_row_stride}) &&
         ok(g.d_v, {g.d_v_batch_stride, g.d_v_head_stride, g.d_v_row_stride});
}

void mma_forward(const AttentionParams& p) {
  if (p.dtype == DType::bf16) forward_dispatch<bf16>(p);
  else forward_dispatch<float>(p);
}

void mma_backward(const AttentionGradParams& g, const float* di) {
  if (g.fwd.dtype == DType::bf16) backward_dispatch<bf16>(g, di);
  else backward_dispatch<float>(g, di);
}

}  // namespace vigt::cuda::attention_detail
