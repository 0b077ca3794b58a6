// BF16 tensor-core attention (mma.sync m16n8k16, f32 accumulators), forward and the two backward passes,
// for d == dv in {64, 128}. Contract and algorithm: kernels/cuda/attention.h; D = rowsum(dO * O) comes
// from attention.cu.
//
// Tile hierarchy (every kernel: 4 warps = 128 threads; D the head dim):
//   CTA tile    forward and dQ: 64 query rows (warp w owns rows 16 w .. 16 w + 15) x a loop over key blocks
//               of BK keys; dK/dV: 64 key rows (warp w owns 16) x a loop over query blocks of BQ queries.
//   warp tile   16 rows x (BK or BQ) scores = (BK / 8) m16n8 accumulators of 4 f32 per thread: thread
//               (g = lane / 4, t = lane % 4) holds rows g, g + 8 and columns 8 n + 2 t, 8 n + 2 t + 1, so a
//               row's max / sum is 2 xor-shuffles inside the quad; 16 x D outputs = D / 8 accumulators.
//   mma         m16n8k16: A (16 x 16 bf16, 4 regs) from shared memory by ldmatrix.x4, or from the score
//               accumulators themselves (two adjacent n8 tiles of P or dS, rounded to bf16, are exactly the
//               A fragment of one k16 step: FlashAttention-2's register reuse); B (16 x 8, 2 regs) by
//               ldmatrix.x4 (two n8 tiles at once), .trans when the operand's rows run along k (V in P V,
//               dO in P^T dO, Q in dS^T Q, K in dS K).
//   shared      every [rows][D] bf16 tile in 16-byte chunks, chunk c of row r stored at c ^ (r & 7): the 8
//               rows an ldmatrix phase reads land in 8 different bank groups. Global -> shared by cp.async
//               (16 bytes, zero-filled past the last row).
// Forward BK = 64 with K_{j+1} loaded while the softmax and P V_j run, V_j while S = Q K_j^T runs.
// Backward: dK/dV BQ = 64 (d 64) / 32 (d 128), dQ BK = 64 / 32, so that the accumulators (2 x 16 x D for
// dK and dV) and the score tiles fit in registers without spills.
// Softmax in base 2: x = scale * log2(e) * q.k, p = exp2(x - m); LSE = (m + log2 l) ln 2 (natural units,
// as the simt kernels and the CPU store it).
#include <cuda_bf16.h>
#include <cuda_runtime.h>

#include <algorithm>
#include <cmath>
#include <cstring>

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

// Element offset of 16-byte chunk c of row r in a [rows][D] swizzled tile.
template <int D>
__device__ __forceinline__ int swz(int r, int c) { return (r * (D / 8) + (c ^ (r & 7))) * 8; }

// Rows [0, ROWS) of a [*, D] bf16 matrix (row stride rs) into a swizzled tile; rows >= valid are zero.
// `safe` is a readable address handed to the zero-filling copies.
template <int D, int ROWS>
__device__ __forceinline__ void load_tile(bf16* s, const bf16* src, int64_t rs, int valid, const bf16* safe) {
  constexpr int C = D / 8;
#pragma unroll
  for (int i = threadIdx.x; i < ROWS * C; i += kThreads) {
    const int r = i / C, c = i % C;
    const bool ok = r < valid;
    cp_async16(s + swz<D>(r, c), ok ? src + r * rs + c * 8 : safe, ok ? 16 : 0);
  }
}

// A fragment: rows r0 .. r0+15, columns k0 .. k0+15 of a swizzled tile.
template <int D>
__device__ __forceinline__ void ldmatrix_a(uint32_t (&a)[4], const bf16* s, int r0, int k0) {
  const int lane = threadIdx.x & 31;
  const uint32_t addr = smem_addr(s + swz<D>(r0 + (lane & 15), (k0 >> 3) + (lane >> 4)));
  asm volatile("ldmatrix.sync.aligned.m8n8.x4.shared.b16 {%0,%1,%2,%3}, [%4];\n"
               : "=r"(a[0]), "=r"(a[1]), "=r"(a[2]), "=r"(a[3])
               : "r"(addr));
}
// B fragments of two n8 tiles, the operand stored with n along rows (B^T row-major: K in Q K^T):
// rows n0 .. n0+15, columns k0 .. k0+15. b[0], b[1]: tile n0; b[2], b[3]: tile n0 + 8.
template <int D>
__device__ __forceinline__ void ldmatrix_b(uint32_t (&b)[4], const bf16* s, int n0, int k0) {
  const int lane = threadIdx.x & 31;
  const uint32_t addr = smem_addr(s + swz<D>(n0 + ((lane >> 4) << 3) + (lane & 7), (k0 >> 3) + ((lane >> 3) & 1)));
  asm volatile("ldmatrix.sync.aligned.m8n8.x4.shared.b16 {%0,%1,%2,%3}, [%4];\n"
               : "=r"(b[0]), "=r"(b[1]), "=r"(b[2]), "=r"(b[3])
               : "r"(addr));
}
// B fragments of two n8 tiles, the operand stored with k along rows (V in P V): rows k0 .. k0+15,
// columns n0 .. n0+15, transposed on load.
template <int D>
__device__ __forceinline__ void ldmatrix_bt(uint32_t (&b)[4], const bf16* s, int k0, int n0) {
  const int lane = threadIdx.x & 31;
  const uint32_t addr = smem_addr(s + swz<D>(k0 + (((lane >> 3) & 1) << 3) + (lane & 7), (n0 >> 3) + (lane >> 4)));
  asm volatile("ldmatrix.sync.aligned.m8n8.x4.trans.shared.b16 {%0,%1,%2,%3}, [%4];\n"
               : "=r"(b[0]), "=r"(b[1]), "=r"(b[2]), "=r"(b[3])
               : "r"(addr));
}

__device__ __forceinline__ void mma(float (&c)[4], const uint32_t (&a)[4], uint32_t b0, uint32_t b1) {
  asm volatile("mma.sync.aligned.m16n8k16.row.col.f32.bf16.bf16.f32 {%0,%1,%2,%3}, {%4,%5,%6,%7}, {%8,%9}, {%0,%1,%2,%3};\n"
               : "+f"(c[0]), "+f"(c[1]), "+f"(c[2]), "+f"(c[3])
               : "r"(a[0]), "r"(a[1]), "r"(a[2]), "r"(a[3]), "r"(b0), "r"(b1));
}

__device__ __forceinline__ uint32_t pack_bf16(float lo, float hi) {
  const __nv_bfloat162 h = __floats2bfloat162_rn(lo, hi);  // .x (lo) in the low half
  uint32_t r;
  memcpy(&r, &h, 4);
  return r;
}

// The A fragment of k16 step kk from accumulators c[2 kk], c[2 kk + 1] (columns 16 kk .. 16 kk + 15).
template <int N>
__device__ __forceinline__ void acc_to_a(uint32_t (&a)[4], const float (&c)[N][4], int kk) {
  a[0] = pack_bf16(c[2 * kk][0], c[2 * kk][1]);
  a[1] = pack_bf16(c[2 * kk][2], c[2 * kk][3]);
  a[2] = pack_bf16(c[2 * kk + 1][0], c[2 * kk + 1][1]);
  a[3] = pack_bf16(c[2 * kk + 1][2], c[2 * kk + 1][3]);
}

__device__ __forceinline__ float quad_max(float v) {
  v = fmaxf(v, __shfl_xor_sync(0xffffffffu, v, 1));
  return fmaxf(v, __shfl_xor_sync(0xffffffffu, v, 2));
}
__device__ __forceinline__ float quad_sum(float v) {
  v += __shfl_xor_sync(0xffffffffu, v, 1);
  return v + __shfl_xor_sync(0xffffffffu, v, 2);
}

__device__ __forceinline__ bool key_valid(const Problem<bf16, float>& p, int64_t b, int64_t key) {
  return key < p.lk && (!p.mask || p.mask[b * p.mask_s[0] + key * p.mask_s[1]] == 0);
}

// Stores rows (g, g + 8) x columns (8 n + 2 t, + 1) of 16 x D accumulators, scaled, as bf16, for rows < rows.
template <int D>
__device__ __forceinline__ void store_rows(bf16* dst, int64_t rs, int rows, const float (&acc)[D / 8][4], float s0, float s1) {
  const int lane = threadIdx.x & 31, g = lane >> 2, t = lane & 3;
#pragma unroll
  for (int n = 0; n < D / 8; ++n) {
    if (g < rows) *reinterpret_cast<__nv_bfloat162*>(dst + g * rs + 8 * n + 2 * t) = __floats2bfloat162_rn(acc[n][0] * s0, acc[n][1] * s0);
    if (g + 8 < rows)
      *reinterpret_cast<__nv_bfloat162*>(dst + (g + 8) * rs + 8 * n + 2 * t) = __floats2bfloat162_rn(acc[n][2] * s1, acc[n][3] * s1);
  }
}

// ---------------------------------------------------------------------------------------------
// Forward. Grid (ceil(Lq / 64), min(B H, 65535)). Shared: sQ [64][D], sK [64][D], sV [64][D] bf16,
// valid [64] f32.
template <int D>
__global__ void __launch_bounds__(kThreads) mma_forward_kernel(Problem<bf16, float> p) {
  constexpr int BQ = 64, BK = 64;
  extern __shared__ __align__(128) unsigned char smem_raw[];
  bf16* sQ = reinterpret_cast<bf16*>(smem_raw);
  bf16* sK = sQ + BQ * D;
  bf16* sV = sK + BK * D;
  float* sValid = reinterpret_cast<float*>(sV + BK * D);
  const int warp = threadIdx.x >> 5, lane = threadIdx.x & 31, g = lane >> 2, t = lane & 3;
  const int64_t q0 = int64_t(blockIdx.x) * BQ;
  const int qn = int(min(int64_t(BQ), p.lq - q0));
  const float sl2 = float(p.scale) * kLog2e, ninf = -INFINITY;
  const int nkb = int((p.lk + BK - 1) / BK);
  for (int64_t bh = blockIdx.y; bh < p.batch * p.heads; bh += gridDim.y) {
    const int64_t b = bh / p.heads, h = bh % p.heads;
    const bf16* q = p.q + b * p.q_s[0] + h * p.q_s[1];
    const bf16* k = p.k + b * p.k_s[0] + h * p.k_s[1];
    const bf16* v = p.v + b * p.v_s[0] + h * p.v_s[1];
    __syncthreads();  // the previous (batch, head) is done with every tile
    load_tile<D, BQ>(sQ, q + q0 * p.q_s[2], p.q_s[2], qn, q);
    if (nkb > 0) load_tile<D, BK>(sK, k, p.k_s[2], int(min(int64_t(BK), p.lk)), k);
    cp_async_commit();
    float o[D / 8][4];  // (16, D) output rows of this warp
#pragma unroll
    for (int n = 0; n < D / 8; ++n) o[n][0] = o[n][1] = o[n][2] = o[n][3] = 0.f;
    float m[2] = {ninf, ninf}, l[2] = {0.f, 0.f};
    uint32_t qf[D / 16][4];  // (16, D) Q rows of this warp as A fragments
    for (int kb = 0; kb < nkb; ++kb) {
      const int64_t k0 = int64_t(kb) * BK;
      const int kn = int(min(int64_t(BK), p.lk - k0));
      load_tile<D, BK>(sV, v + k0 * p.v_s[2], p.v_s[2], kn, v);
      cp_async_commit();
      for (int j = threadIdx.x; j < BK; j += kThreads) sValid[j] = key_valid(p, b, k0 + j) ? 1.f : 0.f;
      cp_async_wait<1>();  // Q and K_kb are in
      __syncthreads();
      if (kb == 0) {
#pragma unroll
        for (int ks = 0; ks < D / 16; ++ks) ldmatrix_a<D>(qf[ks], sQ, 16 * warp, 16 * ks);
      }
      float s[BK / 8][4];  // (16, BK) scores
#pragma unroll
      for (int n = 0; n < BK / 8; ++n) s[n][0] = s[n][1] = s[n][2] = s[n][3] = 0.f;
#pragma unroll
      for (int ks = 0; ks < D / 16; ++ks)
#pragma unroll
        for (int np = 0; np < BK / 16; ++np) {
          uint32_t bf[4];
          ldmatrix_b<D>(bf, sK, 16 * np, 16 * ks);
          mma(s[2 * np], qf[ks], bf[0], bf[1]);
          mma(s[2 * np + 1], qf[ks], bf[2], bf[3]);
        }
      __syncthreads();  // every warp is done with sK
      if (kb + 1 < nkb) {
        load_tile<D, BK>(sK, k + (k0 + BK) * p.k_s[2], p.k_s[2], int(min(int64_t(BK), p.lk - k0 - BK)), k);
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
      for (int kk = 0; kk < BK / 16; ++kk) {
        uint32_t a[4];
        acc_to_a(a, s, kk);
#pragma unroll
        for (int dp = 0; dp < D / 16; ++dp) {
          uint32_t bf[4];
          ldmatrix_bt<D>(bf, sV, 16 * kk, 16 * dp);
          mma(o[2 * dp], a, bf[0], bf[1]);
          mma(o[2 * dp + 1], a, bf[2], bf[3]);
        }
      }
      __syncthreads();  // every warp is done with sV and sValid
    }
    cp_async_wait<0>();  // Lk = 0: the Q copy
    const int r0 = 16 * warp;
    const bool dead0 = m[0] == ninf, dead1 = m[1] == ninf;
    store_rows<D>(p.out + b * p.out_s[0] + h * p.out_s[1] + (q0 + r0) * p.out_s[2], p.out_s[2], qn - r0, o, dead0 ? 0.f : 1.f / l[0],
                  dead1 ? 0.f : 1.f / l[1]);
    if (t == 0) {
      if (r0 + g < qn) p.lse[bh * p.lq + q0 + r0 + g] = dead0 ? ninf : (m[0] + log2f(l[0])) * kLn2;
      if (r0 + g + 8 < qn) p.lse[bh * p.lq + q0 + r0 + g + 8] = dead1 ? ninf : (m[1] + log2f(l[1])) * kLn2;
    }
  }
}

// ---------------------------------------------------------------------------------------------
// dK/dV pass. Grid (ceil(Lk / 64), min(B H, 65535)). Shared: sK, sV [64][D], sQ, sdO [BQ][D] bf16,
// lse2 (LSE log2 e), di [BQ] f32. Per query block: S^T = K Q^T, dP^T = V dO^T (16 keys x BQ per warp),
// P^T, dS^T in registers, then dV += P^T dO, dK += dS^T Q (16 keys x D per warp).
template <int D, int BQ>
__global__ void __launch_bounds__(kThreads) mma_dkdv_kernel(Problem<bf16, float> p, Grad<bf16> gr, const float* di) {
  constexpr int BK = 64;
  extern __shared__ __align__(128) unsigned char smem_raw[];
  bf16* sK = reinterpret_cast<bf16*>(smem_raw);
  bf16* sV = sK + BK * D;
  bf16* sQ = sV + BK * D;
  bf16* sdO = sQ + BQ * D;
  float* sL = reinterpret_cast<float*>(sdO + BQ * D);
  float* sDi = sL + BQ;
  const int warp = threadIdx.x >> 5, lane = threadIdx.x & 31, g = lane >> 2, t = lane & 3;
  const int64_t k0 = int64_t(blockIdx.x) * BK;
  const int kn = int(min(int64_t(BK), p.lk - k0));
  const float sl2 = float(p.scale) * kLog2e, scale = float(p.scale), ninf = -INFINITY;
  for (int64_t bh = blockIdx.y; bh < p.batch * p.heads; bh += gridDim.y) {
    const int64_t b = bh / p.heads, h = bh % p.heads;
    const bf16* q = p.q + b * p.q_s[0] + h * p.q_s[1];
    const bf16* go = gr.d_out + b * gr.d_out_s[0] + h * gr.d_out_s[1];
    const bf16* k = p.k + b * p.k_s[0] + h * p.k_s[1];
    const bf16* v = p.v + b * p.v_s[0] + h * p.v_s[1];
    __syncthreads();
    load_tile<D, BK>(sK, k + k0 * p.k_s[2], p.k_s[2], kn, k);
    load_tile<D, BK>(sV, v + k0 * p.v_s[2], p.v_s[2], kn, v);
    cp_async_commit();
    const bool valid0 = key_valid(p, b, k0 + 16 * warp + g), valid1 = key_valid(p, b, k0 + 16 * warp + g + 8);
    float dk[D / 8][4], dv[D / 8][4];  // (16, D) of this warp's keys
#pragma unroll
    for (int n = 0; n < D / 8; ++n)
#pragma unroll
      for (int e = 0; e < 4; ++e) dk[n][e] = dv[n][e] = 0.f;
    for (int64_t i0 = 0; i0 < p.lq; i0 += BQ) {
      const int qn = int(min(int64_t(BQ), p.lq - i0));
      __syncthreads();  // every warp is done with sQ, sdO, sL, sDi
      load_tile<D, BQ>(sQ, q + i0 * p.q_s[2], p.q_s[2], qn, q);
      load_tile<D, BQ>(sdO, go + i0 * gr.d_out_s[2], gr.d_out_s[2], qn, go);
      cp_async_commit();
      for (int i = threadIdx.x; i < BQ; i += kThreads) {
        const float L = i < qn ? p.lse[bh * p.lq + i0 + i] : ninf;
        sL[i] = L == ninf ? ninf : L * kLog2e;
        sDi[i] = i < qn ? di[bh * p.lq + i0 + i] : 0.f;
      }
      cp_async_wait<0>();
      __syncthreads();
      float st[BQ / 8][4], dpt[BQ / 8][4];  // (16 keys, BQ queries)
#pragma unroll
      for (int n = 0; n < BQ / 8; ++n)
#pragma unroll
        for (int e = 0; e < 4; ++e) st[n][e] = dpt[n][e] = 0.f;
#pragma unroll
      for (int ks = 0; ks < D / 16; ++ks) {
        uint32_t ka[4], va[4];
        ldmatrix_a<D>(ka, sK, 16 * warp, 16 * ks);
        ldmatrix_a<D>(va, sV, 16 * warp, 16 * ks);
#pragma unroll
        for (int np = 0; np < BQ / 16; ++np) {
          uint32_t bf[4];
          ldmatrix_b<D>(bf, sQ, 16 * np, 16 * ks);
          mma(st[2 * np], ka, bf[0], bf[1]);
          mma(st[2 * np + 1], ka, bf[2], bf[3]);
          ldmatrix_b<D>(bf, sdO, 16 * np, 16 * ks);
          mma(dpt[2 * np], va, bf[0], bf[1]);
          mma(dpt[2 * np + 1], va, bf[2], bf[3]);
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
      for (int kk = 0; kk < BQ / 16; ++kk) {
        uint32_t ap[4], ad[4];
        acc_to_a(ap, st, kk);
        acc_to_a(ad, dpt, kk);
#pragma unroll
        for (int dp = 0; dp < D / 16; ++dp) {
          uint32_t bf[4];
          ldmatrix_bt<D>(bf, sdO, 16 * kk, 16 * dp);
          mma(dv[2 * dp], ap, bf[0], bf[1]);
          mma(dv[2 * dp + 1], ap, bf[2], bf[3]);
          ldmatrix_bt<D>(bf, sQ, 16 * kk, 16 * dp);
          mma(dk[2 * dp], ad, bf[0], bf[1]);
          mma(dk[2 * dp + 1], ad, bf[2], bf[3]);
        }
      }
    }
    cp_async_wait<0>();  // Lq = 0: the K, V copies
    const int r0 = 16 * warp;
    store_rows<D>(gr.d_k + b * gr.d_k_s[0] + h * gr.d_k_s[1] + (k0 + r0) * gr.d_k_s[2], gr.d_k_s[2], kn - r0, dk, 1.f, 1.f);
    store_rows<D>(gr.d_v + b * gr.d_v_s[0] + h * gr.d_v_s[1] + (k0 + r0) * gr.d_v_s[2], gr.d_v_s[2], kn - r0, dv, 1.f, 1.f);
  }
}

// ---------------------------------------------------------------------------------------------
// dQ pass. Grid (ceil(Lq / 64), min(B H, 65535)). Shared: sQ, sdO [64][D], sK, sV [BK][D] bf16,
// valid [BK] f32. Per key block: S = Q K^T, dP = dO V^T (16 queries x BK per warp), dS in registers,
// dQ += dS K (16 x D per warp).
template <int D, int BK>
__global__ void __launch_bounds__(kThreads) mma_dq_kernel(Problem<bf16, float> p, Grad<bf16> gr, const float* di) {
  constexpr int BQ = 64;
  extern __shared__ __align__(128) unsigned char smem_raw[];
  bf16* sQ = reinterpret_cast<bf16*>(smem_raw);
  bf16* sdO = sQ + BQ * D;
  bf16* sK = sdO + BQ * D;
  bf16* sV = sK + BK * D;
  float* sValid = reinterpret_cast<float*>(sV + BK * D);
  const int warp = threadIdx.x >> 5, lane = threadIdx.x & 31, g = lane >> 2, t = lane & 3;
  const int64_t q0 = int64_t(blockIdx.x) * BQ;
  const int qn = int(min(int64_t(BQ), p.lq - q0));
  const float sl2 = float(p.scale) * kLog2e, scale = float(p.scale), ninf = -INFINITY;
  for (int64_t bh = blockIdx.y; bh < p.batch * p.heads; bh += gridDim.y) {
    const int64_t b = bh / p.heads, h = bh % p.heads;
    const bf16* q = p.q + b * p.q_s[0] + h * p.q_s[1];
    const bf16* go = gr.d_out + b * gr.d_out_s[0] + h * gr.d_out_s[1];
    const bf16* k = p.k + b * p.k_s[0] + h * p.k_s[1];
    const bf16* v = p.v + b * p.v_s[0] + h * p.v_s[1];
    __syncthreads();
    load_tile<D, BQ>(sQ, q + q0 * p.q_s[2], p.q_s[2], qn, q);
    load_tile<D, BQ>(sdO, go + q0 * gr.d_out_s[2], gr.d_out_s[2], qn, go);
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
    for (int64_t k0 = 0; k0 < p.lk; k0 += BK) {
      const int kn = int(min(int64_t(BK), p.lk - k0));
      __syncthreads();  // every warp is done with sK, sV, sValid
      load_tile<D, BK>(sK, k + k0 * p.k_s[2], p.k_s[2], kn, k);
      load_tile<D, BK>(sV, v + k0 * p.v_s[2], p.v_s[2], kn, v);
      cp_async_commit();
      for (int j = threadIdx.x; j < BK; j += kThreads) sValid[j] = key_valid(p, b, k0 + j) ? 1.f : 0.f;
      cp_async_wait<0>();
      __syncthreads();
      float s[BK / 8][4], dp[BK / 8][4];  // (16 queries, BK keys)
#pragma unroll
      for (int n = 0; n < BK / 8; ++n)
#pragma unroll
        for (int e = 0; e < 4; ++e) s[n][e] = dp[n][e] = 0.f;
#pragma unroll
      for (int ks = 0; ks < D / 16; ++ks) {
        uint32_t qa[4], oa[4];
        ldmatrix_a<D>(qa, sQ, 16 * warp, 16 * ks);
        ldmatrix_a<D>(oa, sdO, 16 * warp, 16 * ks);
#pragma unroll
        for (int np = 0; np < BK / 16; ++np) {
          uint32_t bf[4];
          ldmatrix_b<D>(bf, sK, 16 * np, 16 * ks);
          mma(s[2 * np], qa, bf[0], bf[1]);
          mma(s[2 * np + 1], qa, bf[2], bf[3]);
          ldmatrix_b<D>(bf, sV, 16 * np, 16 * ks);
          mma(dp[2 * np], oa, bf[0], bf[1]);
          mma(dp[2 * np + 1], oa, bf[2], bf[3]);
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
      for (int kk = 0; kk < BK / 16; ++kk) {
        uint32_t a[4];
        acc_to_a(a, dp, kk);
#pragma unroll
        for (int dd = 0; dd < D / 16; ++dd) {
          uint32_t bf[4];
          ldmatrix_bt<D>(bf, sK, 16 * kk, 16 * dd);
          mma(dq[2 * dd], a, bf[0], bf[1]);
          mma(dq[2 * dd + 1], a, bf[2], bf[3]);
        }
      }
    }
    cp_async_wait<0>();  // Lk = 0: the Q, dO copies
    const int r0 = 16 * warp;
    store_rows<D>(gr.d_q + b * gr.d_q_s[0] + h * gr.d_q_s[1] + (q0 + r0) * gr.d_q_s[2], gr.d_q_s[2], qn - r0, dq, 1.f, 1.f);
  }
}

// ---------------------------------------------------------------------------------------------

bool aligned(const void* ptr, std::initializer_list<int64_t> strides) {
  if (reinterpret_cast<uintptr_t>(ptr) % 16 != 0) return false;
  for (int64_t s : strides)
    if (s % 8 != 0) return false;  // 8 bf16 = 16 bytes
  return true;
}

dim3 grid_of(int64_t blocks, int64_t bh) { return dim3(unsigned(blocks), unsigned(std::min<int64_t>(bh, 65535))); }

template <typename Kernel>
void launch_prep(Kernel kernel, size_t smem) {
  VIGT_CUDA_CHECK(cudaFuncSetAttribute(kernel, cudaFuncAttributeMaxDynamicSharedMemorySize, int(smem)));
}

template <int D>
void forward_typed(const Problem<bf16, float>& pr) {
  const size_t smem = size_t(3 * 64 * D) * sizeof(bf16) + 64 * sizeof(float);
  auto kernel = mma_forward_kernel<D>;
  launch_prep(kernel, smem);
  kernel<<<grid_of((pr.lq + 63) / 64, pr.batch * pr.heads), kThreads, smem>>>(pr);
  detail::check_launch("attention mma_forward_kernel");
}

template <int D>
void backward_typed(const Problem<bf16, float>& pr, const Grad<bf16>& gr, const float* di) {
  constexpr int B2 = D == 64 ? 64 : 32;  // BQ of the dK/dV pass, BK of the dQ pass
  if (pr.lk > 0) {
    const size_t smem = size_t((2 * 64 + 2 * B2) * D) * sizeof(bf16) + 2 * B2 * sizeof(float);
    auto kernel = mma_dkdv_kernel<D, B2>;
    launch_prep(kernel, smem);
    kernel<<<grid_of((pr.lk + 63) / 64, pr.batch * pr.heads), kThreads, smem>>>(pr, gr, di);
    detail::check_launch("attention mma_dkdv_kernel");
  }
  if (pr.lq > 0) {
    const size_t smem = size_t((2 * 64 + 2 * B2) * D) * sizeof(bf16) + B2 * sizeof(float);
    auto kernel = mma_dq_kernel<D, B2>;
    launch_prep(kernel, smem);
    kernel<<<grid_of((pr.lq + 63) / 64, pr.batch * pr.heads), kThreads, smem>>>(pr, gr, di);
    detail::check_launch("attention mma_dq_kernel");
  }
}

}  // namespace

bool mma_supports(const AttentionParams& p) {
  if (p.dtype != DType::bf16 || p.d != p.dv || (p.d != 64 && p.d != 128)) return false;
  // Pointers may be null while a caller only asks about shapes and dtype (attention_supports).
  auto ok = [](const void* ptr, std::initializer_list<int64_t> s) { return !ptr || aligned(ptr, s); };
  return ok(p.q, {p.q_batch_stride, p.q_head_stride, p.q_row_stride}) && ok(p.k, {p.k_batch_stride, p.k_head_stride, p.k_row_stride}) &&
         ok(p.v, {p.v_batch_stride, p.v_head_stride, p.v_row_stride}) &&
         ok(p.out, {p.out_batch_stride, p.out_head_stride, p.out_row_stride});
}

bool mma_grad_aligned(const AttentionGradParams& g) {
  auto ok = [](const void* ptr, std::initializer_list<int64_t> s) { return !ptr || aligned(ptr, s); };
  return ok(g.d_out, {g.d_out_batch_stride, g.d_out_head_stride, g.d_out_row_stride}) &&
         ok(g.d_q, {g.d_q_batch_stride, g.d_q_head_stride, g.d_q_row_stride}) &&
         ok(g.d_k, {g.d_k_batch_stride, g.d_k_head_stride, g.d_k_row_stride}) &&
         ok(g.d_v, {g.d_v_batch_stride, g.d_v_head_stride, g.d_v_row_stride});
}

void mma_forward(const AttentionParams& p) {
  const Problem<bf16, float> pr = make_problem<bf16, float>(p);
  if (p.d == 64) forward_typed<64>(pr);
  else forward_typed<128>(pr);
}

void mma_backward(const AttentionGradParams& g, const float* di) {
  const Problem<bf16, float> pr = make_problem<bf16, float>(g.fwd);
  const Grad<bf16> gr = make_grad<bf16>(g);
  if (g.fwd.d == 64) backward_typed<64>(pr, gr, di);
  else backward_typed<128>(pr, gr, di);
}

}  // namespace vigt::cuda::attention_detail
