// Fused attention on the GPU: argument checks, variant dispatch, the D = rowsum(dO * O) preprocess and
// the CUDA-core ("simt") kernels. Contract, layouts and the algorithm: kernels/cuda/attention.h; the
// derivation: docs/derivations/attention.md; the tensor-core kernels: attention_mma.cu.
//
// SIMT tile hierarchy (every kernel: 256 threads = 16 (tx) x 16 (ty), all tiles in shared memory in the
// accumulation type A = f32, or f64 for f64 inputs):
//   CTA tile      BQ = 16 RQ query rows x BK = 16 RK key rows of one (batch, head)
//   thread tile   rows ty + 16 r (r < RQ) x columns tx + 16 j (j < RK) of every score block, so the 16
//                 threads of one row sit in one half-warp (row max / sum: 4 xor-shuffles, fixed order);
//                 output columns tx + 16 c (c < NC, NC = ceil(max(d, dv) / 16) rounded to 2, 4 or 8).
//   products      S = Q K^T: one FMA chain per score over c = 0..d-1; the operand read along its row by
//                 16 different rows of a half-warp (K here) has an odd row stride in shared memory, so
//                 the 16 reads hit 16 banks; the other operand is a broadcast.
//                 O += P V: P goes through shared memory, the V row is read along its contiguous dim.
// f32: RQ = RK = 4 (64 x 64 score blocks); f64: RQ = RK = 2 (32 x 32), half the registers and the same
// shared-memory budget. Every output element is one fixed-order FMA chain: bitwise reproducible.
#include <cuda_bf16.h>
#include <cuda_runtime.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>

#include "kernels/cuda/attention.h"
#include "kernels/cuda/attention_internal.cuh"
#include "kernels/cuda/launch.cuh"
#include "kernels/cuda/runtime.h"
#include "tensor/tensor.h"

namespace vigt::cuda {

namespace {

using namespace attention_detail;

[[noreturn]] void fail(const std::string& what) { throw std::invalid_argument("kernels/cuda/attention.cu: " + what); }

constexpr int kThreads = 256;

// An odd row stride >= n (in elements of A): 16 rows read at one column land in 16 different banks.
__host__ __device__ inline int odd_ld(int n) { return n % 2 == 0 ? n + 1 : n; }

template <typename A>
__device__ __forceinline__ A max_16(A v) {  // over the 16 lanes of a half-warp, fixed order
#pragma unroll
  for (int o = 8; o > 0; o >>= 1) {
    const A w = __shfl_xor_sync(0xffffffffu, v, o);
    v = w > v ? w : v;
  }
  return v;
}
template <typename A>
__device__ __forceinline__ A sum_16(A v) {
#pragma unroll
  for (int o = 8; o > 0; o >>= 1) v += __shfl_xor_sync(0xffffffffu, v, o);
  return v;
}

// s[r * ld + c] = src[r * rs + c] widened, for r < rows, c < fill; zero where r >= valid_rows or
// c >= width. Consecutive threads take consecutive columns (coalesced global reads).
template <typename T, typename A>
__device__ void load_rows(A* s, int ld, int rows, int fill, const T* src, int64_t rs, int64_t valid_rows, int width) {
  for (int idx = threadIdx.x; idx < rows * fill; idx += blockDim.x) {
    const int r = idx / fill, c = idx - r * fill;
    s[r * ld + c] = (r < valid_rows && c < width) ? to_acc(src[r * rs + c]) : A(0);
  }
}

// 1 where key k0 + j (j < BK) exists and is not padding, else 0.
template <typename A>
__device__ void load_valid(A* s, int bk, int64_t k0, int64_t lk, const uint8_t* mask, int64_t ms0, int64_t ms1, int64_t b) {
  for (int j = threadIdx.x; j < bk; j += blockDim.x) {
    const int64_t key = k0 + j;
    s[j] = (key < lk && (!mask || mask[b * ms0 + key * ms1] == 0)) ? A(1) : A(0);
  }
}

// ---------------------------------------------------------------------------------------------
// Forward. Grid: (ceil(Lq / BQ), min(B H, 65535)); CTA (x, y) takes query block x of batch*head y,
// y + gridDim.y, ...
// Shared memory (A): sQ [BQ][odd(d)], sK [BK][odd(d)], sV [BK][16 NC], sP [BQ][BK + 1], valid [BK].
template <typename A>
size_t simt_fwd_smem(int rq, int rk, int nc, int d) {
  const int bq = 16 * rq, bk = 16 * rk;
  return sizeof(A) * size_t(bq * odd_ld(d) + bk * odd_ld(d) + bk * 16 * nc + bq * (bk + 1) + bk);
}

template <typename T, typename A, int RQ, int RK, int NC>
__global__ void __launch_bounds__(kThreads) simt_forward_kernel(Problem<T, A> p) {
  constexpr int BQ = 16 * RQ, BK = 16 * RK, LDV = 16 * NC, LDP = BK + 1;
  extern __shared__ __align__(16) unsigned char smem_raw[];
  const int d = int(p.d), dv = int(p.dv), ldq = odd_ld(d), ldk = odd_ld(d);
  A* sQ = reinterpret_cast<A*>(smem_raw);  // [BQ][ldq]
  A* sK = sQ + BQ * ldq;                   // [BK][ldk]
  A* sV = sK + BK * ldk;                   // [BK][LDV], zero past dv
  A* sP = sV + BK * LDV;                   // [BQ][LDP]
  A* sValid = sP + BQ * LDP;               // [BK]
  const int tx = threadIdx.x & 15, ty = threadIdx.x >> 4;
  const int64_t q0 = int64_t(blockIdx.x) * BQ;
  const A ninf = A(-INFINITY), scale = A(p.scale);
  for (int64_t bh = blockIdx.y; bh < p.batch * p.heads; bh += gridDim.y) {
    const int64_t b = bh / p.heads, h = bh % p.heads;
    const T* q = p.q + b * p.q_s[0] + h * p.q_s[1] + q0 * p.q_s[2];
    const T* k = p.k + b * p.k_s[0] + h * p.k_s[1];
    const T* v = p.v + b * p.v_s[0] + h * p.v_s[1];
    __syncthreads();  // the previous (batch, head) is done with sQ
    load_rows(sQ, ldq, BQ, d, q, p.q_s[2], p.lq - q0, d);
    A m[RQ], l[RQ], o[RQ][NC];
#pragma unroll
    for (int r = 0; r < RQ; ++r) {
      m[r] = ninf, l[r] = A(0);
#pragma unroll
      for (int c = 0; c < NC; ++c) o[r][c] = A(0);
    }
    for (int64_t k0 = 0; k0 < p.lk; k0 += BK) {
      const int kn = int(min(int64_t(BK), p.lk - k0));
      __syncthreads();  // everyone is done reading sK, sV, sP of the previous block
      load_rows(sK, ldk, BK, d, k + k0 * p.k_s[2], p.k_s[2], kn, d);
      load_rows(sV, LDV, BK, LDV, v + k0 * p.v_s[2], p.v_s[2], kn, dv);
      load_valid(sValid, BK, k0, p.lk, p.mask, p.mask_s[0], p.mask_s[1], b);
      __syncthreads();
      A s[RQ][RK];  // (BQ, BK) scores, this thread's RQ x RK
#pragma unroll
      for (int r = 0; r < RQ; ++r)
#pragma unroll
        for (int j = 0; j < RK; ++j) s[r][j] = A(0);
      for (int c = 0; c < d; ++c) {
        A qa[RQ], kb[RK];
#pragma unroll
        for (int r = 0; r < RQ; ++r) qa[r] = sQ[(ty + 16 * r) * ldq + c];
#pragma unroll
        for (int j = 0; j < RK; ++j) kb[j] = sK[(tx + 16 * j) * ldk + c];
#pragma unroll
        for (int r = 0; r < RQ; ++r)
#pragma unroll
          for (int j = 0; j < RK; ++j) s[r][j] = fma_acc(qa[r], kb[j], s[r][j]);
      }
      // Online softmax, in units of scale * q.k (the LSE's units, as on the CPU).
#pragma unroll
      for (int r = 0; r < RQ; ++r) {
        A mx = ninf;
#pragma unroll
        for (int j = 0; j < RK; ++j) {
          s[r][j] = sValid[tx + 16 * j] != A(0) ? s[r][j] * scale : ninf;
          mx = s[r][j] > mx ? s[r][j] : mx;
        }
        mx = max_16(mx);
        const A m_new = mx > m[r] ? mx : m[r];
        A rs = A(0);
#pragma unroll
        for (int j = 0; j < RK; ++j) {
          const A e = s[r][j] == ninf ? A(0) : exp_acc(s[r][j] - m_new);  // also 0 when m_new is -inf: no NaN
          s[r][j] = e;
          rs += e;
        }
        rs = sum_16(rs);
        const A alpha = m[r] == m_new ? A(1) : exp_acc(m[r] - m_new);  // m = -inf -> 0
        l[r] = l[r] * alpha + rs;
        m[r] = m_new;
#pragma unroll
        for (int c = 0; c < NC; ++c) o[r][c] *= alpha;
#pragma unroll
        for (int j = 0; j < RK; ++j) sP[(ty + 16 * r) * LDP + tx + 16 * j] = s[r][j];
      }
      __syncthreads();
      for (int j = 0; j < kn; ++j) {
        A pv[RQ], vv[NC];
#pragma unroll
        for (int r = 0; r < RQ; ++r) pv[r] = sP[(ty + 16 * r) * LDP + j];
#pragma unroll
        for (int c = 0; c < NC; ++c) vv[c] = sV[j * LDV + tx + 16 * c];
#pragma unroll
        for (int r = 0; r < RQ; ++r)
#pragma unroll
          for (int c = 0; c < NC; ++c) o[r][c] = fma_acc(pv[r], vv[c], o[r][c]);
      }
    }
    T* out = p.out + b * p.out_s[0] + h * p.out_s[1];
#pragma unroll
    for (int r = 0; r < RQ; ++r) {
      const int64_t row = q0 + ty + 16 * r;
      if (row >= p.lq) continue;
      const bool dead = m[r] == ninf;  // every key padding (or Lk = 0): output 0, LSE -inf
      const A inv = dead ? A(0) : A(1) / l[r];
#pragma unroll
      for (int c = 0; c < NC; ++c) {
        const int col = tx + 16 * c;
        if (col < dv) out[row * p.out_s[2] + col] = from_acc<T>(o[r][c] * inv);
      }
      if (tx == 0) p.lse[bh * p.lq + row] = dead ? ninf : m[r] + log_acc(l[r]);
    }
  }
}

// ---------------------------------------------------------------------------------------------
// D = rowsum(dO * O) per (b, h, i), in f64 (as the CPU), stored as A into di [B, H, Lq]. One warp per
// row; lanes take columns lane, lane + 32, ...; a fixed xor-shuffle tree.
template <typename T, typename A>
__global__ void row_dot_kernel(Problem<T, A> p, Grad<T> g, A* di) {
  const int64_t rows = p.batch * p.heads * p.lq;
  const int lane = threadIdx.x & 31;
  for (int64_t row = (int64_t(blockIdx.x) * blockDim.x + threadIdx.x) / 32; row < rows; row += int64_t(gridDim.x) * blockDim.x / 32) {
    const int64_t i = row % p.lq, bh = row / p.lq, b = bh / p.heads, h = bh % p.heads;
    const T* o = p.out + b * p.out_s[0] + h * p.out_s[1] + i * p.out_s[2];
    const T* go = g.d_out + b * g.d_out_s[0] + h * g.d_out_s[1] + i * g.d_out_s[2];
    double acc = 0;
    for (int64_t c = lane; c < p.dv; c += 32) acc += double(to_acc(o[c])) * double(to_acc(go[c]));
#pragma unroll
    for (int off = 16; off > 0; off >>= 1) acc += __shfl_xor_sync(0xffffffffu, acc, off);
    if (lane == 0) di[row] = A(acc);
  }
}

// ---------------------------------------------------------------------------------------------
// dK/dV pass. Grid: (ceil(Lk / BK), min(B H, 65535)); CTA x takes key block x, loops over query blocks.
// Thread tile of the transposed scores S^T (BK, BQ): key rows ty + 16 r (r < RK), query columns tx + 16 c
// (c < RQ); accumulators dK, dV (BK, 16 NC): key rows ty + 16 r, columns tx + 16 c.
// Shared memory (A): sK [BK][odd(d)], sV [BK][odd(dv)], sQ [BQ][odd(16 NC)], sdO [BQ][odd(16 NC)] (zero past
// d / dv: the accumulation reads whole 16 NC rows), sPt, sdSt [BK][BQ + 1], lse, di [BQ], valid [BK].
template <typename A>
size_t simt_dkdv_smem(int rq, int rk, int nc, int d, int dv) {
  const int bq = 16 * rq, bk = 16 * rk;
  return sizeof(A) * size_t(bk * odd_ld(d) + bk * odd_ld(dv) + 2 * bq * odd_ld(16 * nc) + 2 * bk * (bq + 1) + 2 * bq + bk);
}

template <typename T, typename A, int RQ, int RK, int NC>
__global__ void __launch_bounds__(kThreads, 1) simt_dkdv_kernel(Problem<T, A> p, Grad<T> g, const A* di) {
  constexpr int BQ = 16 * RQ, BK = 16 * RK, LDW = 16 * NC + 1, LDT = BQ + 1;
  extern __shared__ __align__(16) unsigned char smem_raw[];
  const int d = int(p.d), dv = int(p.dv), ldk = odd_ld(d), ldv = odd_ld(dv);
  A* sK = reinterpret_cast<A*>(smem_raw);  // [BK][ldk]
  A* sV = sK + BK * ldk;                   // [BK][ldv]
  A* sQ = sV + BK * ldv;                   // [BQ][LDW]
  A* sdO = sQ + BQ * LDW;                  // [BQ][LDW]
  A* sPt = sdO + BQ * LDW;                 // [BK][LDT]
  A* sdSt = sPt + BK * LDT;                // [BK][LDT]
  A* sLse = sdSt + BK * LDT;               // [BQ]
  A* sDi = sLse + BQ;                      // [BQ]
  A* sValid = sDi + BQ;                    // [BK]
  const int tx = threadIdx.x & 15, ty = threadIdx.x >> 4;
  const int64_t k0 = int64_t(blockIdx.x) * BK;
  const int kn = int(min(int64_t(BK), p.lk - k0));
  const A ninf = A(-INFINITY), scale = A(p.scale);
  for (int64_t bh = blockIdx.y; bh < p.batch * p.heads; bh += gridDim.y) {
    const int64_t b = bh / p.heads, h = bh % p.heads;
    const T* q = p.q + b * p.q_s[0] + h * p.q_s[1];
    const T* go = g.d_out + b * g.d_out_s[0] + h * g.d_out_s[1];
    __syncthreads();
    load_rows(sK, ldk, BK, d, p.k + b * p.k_s[0] + h * p.k_s[1] + k0 * p.k_s[2], p.k_s[2], kn, d);
    load_rows(sV, ldv, BK, dv, p.v + b * p.v_s[0] + h * p.v_s[1] + k0 * p.v_s[2], p.v_s[2], kn, dv);
    load_valid(sValid, BK, k0, p.lk, p.mask, p.mask_s[0], p.mask_s[1], b);
    A dk[RK][NC], dvv[RK][NC];
#pragma unroll
    for (int r = 0; r < RK; ++r)
#pragma unroll
      for (int c = 0; c < NC; ++c) dk[r][c] = dvv[r][c] = A(0);
    for (int64_t i0 = 0; i0 < p.lq; i0 += BQ) {
      const int qn = int(min(int64_t(BQ), p.lq - i0));
      __syncthreads();
      load_rows(sQ, LDW, BQ, 16 * NC, q + i0 * p.q_s[2], p.q_s[2], qn, d);
      load_rows(sdO, LDW, BQ, 16 * NC, go + i0 * g.d_out_s[2], g.d_out_s[2], qn, dv);
      for (int i = threadIdx.x; i < BQ; i += blockDim.x) {
        sLse[i] = i < qn ? p.lse[bh * p.lq + i0 + i] : ninf;
        sDi[i] = i < qn ? di[bh * p.lq + i0 + i] : A(0);
      }
      __syncthreads();
      A st[RK][RQ], dpt[RK][RQ];  // (BK, BQ) of S^T and dP^T
#pragma unroll
      for (int r = 0; r < RK; ++r)
#pragma unroll
        for (int c = 0; c < RQ; ++c) st[r][c] = dpt[r][c] = A(0);
      for (int e = 0; e < d; ++e) {
        A ka[RK], qb[RQ];
#pragma unroll
        for (int r = 0; r < RK; ++r) ka[r] = sK[(ty + 16 * r) * ldk + e];
#pragma unroll
        for (int c = 0; c < RQ; ++c) qb[c] = sQ[(tx + 16 * c) * LDW + e];
#pragma unroll
        for (int r = 0; r < RK; ++r)
#pragma unroll
          for (int c = 0; c < RQ; ++c) st[r][c] = fma_acc(ka[r], qb[c], st[r][c]);
      }
      for (int e = 0; e < dv; ++e) {
        A va[RK], ob[RQ];
#pragma unroll
        for (int r = 0; r < RK; ++r) va[r] = sV[(ty + 16 * r) * ldv + e];
#pragma unroll
        for (int c = 0; c < RQ; ++c) ob[c] = sdO[(tx + 16 * c) * LDW + e];
#pragma unroll
        for (int r = 0; r < RK; ++r)
#pragma unroll
          for (int c = 0; c < RQ; ++c) dpt[r][c] = fma_acc(va[r], ob[c], dpt[r][c]);
      }
#pragma unroll
      for (int r = 0; r < RK; ++r) {
        const bool valid = sValid[ty + 16 * r] != A(0);
#pragma unroll
        for (int c = 0; c < RQ; ++c) {
          const int i = tx + 16 * c;
          const A L = sLse[i];
          const A pr = (valid && L != ninf) ? exp_acc(st[r][c] * scale - L) : A(0);
          sPt[(ty + 16 * r) * LDT + i] = pr;
          sdSt[(ty + 16 * r) * LDT + i] = pr == A(0) ? A(0) : pr * (dpt[r][c] - sDi[i]) * scale;
        }
      }
      __syncthreads();
      for (int i = 0; i < qn; ++i) {
        A pr[RK], dr[RK], ob[NC], qb[NC];
#pragma unroll
        for (int r = 0; r < RK; ++r) pr[r] = sPt[(ty + 16 * r) * LDT + i], dr[r] = sdSt[(ty + 16 * r) * LDT + i];
#pragma unroll
        for (int c = 0; c < NC; ++c) ob[c] = sdO[i * LDW + tx + 16 * c], qb[c] = sQ[i * LDW + tx + 16 * c];
#pragma unroll
        for (int r = 0; r < RK; ++r)
#pragma unroll
          for (int c = 0; c < NC; ++c) {
            dvv[r][c] = fma_acc(pr[r], ob[c], dvv[r][c]);
            dk[r][c] = fma_acc(dr[r], qb[c], dk[r][c]);
          }
      }
    }
    T* gk = g.d_k + b * g.d_k_s[0] + h * g.d_k_s[1] + k0 * g.d_k_s[2];
    T* gv = g.d_v + b * g.d_v_s[0] + h * g.d_v_s[1] + k0 * g.d_v_s[2];
#pragma unroll
    for (int r = 0; r < RK; ++r) {
      const int j = ty + 16 * r;
      if (j >= kn) continue;
#pragma unroll
      for (int c = 0; c < NC; ++c) {
        const int col = tx + 16 * c;
        if (col < d) gk[j * g.d_k_s[2] + col] = from_acc<T>(dk[r][c]);
        if (col < dv) gv[j * g.d_v_s[2] + col] = from_acc<T>(dvv[r][c]);
      }
    }
  }
}

// ---------------------------------------------------------------------------------------------
// dQ pass. Grid: (ceil(Lq / BQ), min(B H, 65535)); CTA x takes query block x, loops over key blocks.
// Thread tile of S, dP (BQ, BK): rows ty + 16 r, columns tx + 16 j; accumulator dQ (BQ, 16 NC): rows ty + 16 r,
// columns tx + 16 c. Shared memory (A): sQ [BQ][odd(d)], sdO [BQ][odd(dv)], sK [BK][odd(16 NC)] (zero past d),
// sV [BK][odd(dv)], sdS [BQ][BK + 1], lse, di [BQ], valid [BK].
template <typename A>
size_t simt_dq_smem(int rq, int rk, int nc, int d, int dv) {
  const int bq = 16 * rq, bk = 16 * rk;
  return sizeof(A) * size_t(bq * odd_ld(d) + bq * odd_ld(dv) + bk * odd_ld(16 * nc) + bk * odd_ld(dv) + bq * (bk + 1) + 2 * bq + bk);
}

template <typename T, typename A, int RQ, int RK, int NC>
__global__ void __launch_bounds__(kThreads, 1) simt_dq_kernel(Problem<T, A> p, Grad<T> g, const A* di) {
  constexpr int BQ = 16 * RQ, BK = 16 * RK, LDW = 16 * NC + 1, LDS = BK + 1;
  extern __shared__ __align__(16) unsigned char smem_raw[];
  const int d = int(p.d), dv = int(p.dv), ldq = odd_ld(d), ldo = odd_ld(dv), ldv = odd_ld(dv);
  A* sQ = reinterpret_cast<A*>(smem_raw);  // [BQ][ldq]
  A* sdO = sQ + BQ * ldq;                  // [BQ][ldo]
  A* sK = sdO + BQ * ldo;                  // [BK][LDW]
  A* sV = sK + BK * LDW;                   // [BK][ldv]
  A* sdS = sV + BK * ldv;                  // [BQ][LDS]
  A* sLse = sdS + BQ * LDS;                // [BQ]
  A* sDi = sLse + BQ;                      // [BQ]
  A* sValid = sDi + BQ;                    // [BK]
  const int tx = threadIdx.x & 15, ty = threadIdx.x >> 4;
  const int64_t q0 = int64_t(blockIdx.x) * BQ;
  const int qn = int(min(int64_t(BQ), p.lq - q0));
  const A ninf = A(-INFINITY), scale = A(p.scale);
  for (int64_t bh = blockIdx.y; bh < p.batch * p.heads; bh += gridDim.y) {
    const int64_t b = bh / p.heads, h = bh % p.heads;
    const T* k = p.k + b * p.k_s[0] + h * p.k_s[1];
    const T* v = p.v + b * p.v_s[0] + h * p.v_s[1];
    __syncthreads();
    load_rows(sQ, ldq, BQ, d, p.q + b * p.q_s[0] + h * p.q_s[1] + q0 * p.q_s[2], p.q_s[2], qn, d);
    load_rows(sdO, ldo, BQ, dv, g.d_out + b * g.d_out_s[0] + h * g.d_out_s[1] + q0 * g.d_out_s[2], g.d_out_s[2], qn, dv);
    for (int i = threadIdx.x; i < BQ; i += blockDim.x) {
      sLse[i] = i < qn ? p.lse[bh * p.lq + q0 + i] : ninf;
      sDi[i] = i < qn ? di[bh * p.lq + q0 + i] : A(0);
    }
    A dq[RQ][NC];
#pragma unroll
    for (int r = 0; r < RQ; ++r)
#pragma unroll
      for (int c = 0; c < NC; ++c) dq[r][c] = A(0);
    for (int64_t k0 = 0; k0 < p.lk; k0 += BK) {
      const int kn = int(min(int64_t(BK), p.lk - k0));
      __syncthreads();
      load_rows(sK, LDW, BK, 16 * NC, k + k0 * p.k_s[2], p.k_s[2], kn, d);
      load_rows(sV, ldv, BK, dv, v + k0 * p.v_s[2], p.v_s[2], kn, dv);
      load_valid(sValid, BK, k0, p.lk, p.mask, p.mask_s[0], p.mask_s[1], b);
      __syncthreads();
      A s[RQ][RK], dp[RQ][RK];
#pragma unroll
      for (int r = 0; r < RQ; ++r)
#pragma unroll
        for (int j = 0; j < RK; ++j) s[r][j] = dp[r][j] = A(0);
      for (int e = 0; e < d; ++e) {
        A qa[RQ], kb[RK];
#pragma unroll
        for (int r = 0; r < RQ; ++r) qa[r] = sQ[(ty + 16 * r) * ldq + e];
#pragma unroll
        for (int j = 0; j < RK; ++j) kb[j] = sK[(tx + 16 * j) * LDW + e];
#pragma unroll
        for (int r = 0; r < RQ; ++r)
#pragma unroll
          for (int j = 0; j < RK; ++j) s[r][j] = fma_acc(qa[r], kb[j], s[r][j]);
      }
      for (int e = 0; e < dv; ++e) {
        A oa[RQ], vb[RK];
#pragma unroll
        for (int r = 0; r < RQ; ++r) oa[r] = sdO[(ty + 16 * r) * ldo + e];
#pragma unroll
        for (int j = 0; j < RK; ++j) vb[j] = sV[(tx + 16 * j) * ldv + e];
#pragma unroll
        for (int r = 0; r < RQ; ++r)
#pragma unroll
          for (int j = 0; j < RK; ++j) dp[r][j] = fma_acc(oa[r], vb[j], dp[r][j]);
      }
#pragma unroll
      for (int r = 0; r < RQ; ++r) {
        const A L = sLse[ty + 16 * r], D = sDi[ty + 16 * r];
#pragma unroll
        for (int j = 0; j < RK; ++j) {
          const A pr = (sValid[tx + 16 * j] != A(0) && L != ninf) ? exp_acc(s[r][j] * scale - L) : A(0);
          sdS[(ty + 16 * r) * LDS + tx + 16 * j] = pr == A(0) ? A(0) : pr * (dp[r][j] - D) * scale;
        }
      }
      __syncthreads();
      for (int j = 0; j < kn; ++j) {
        A dr[RQ], kb[NC];
#pragma unroll
        for (int r = 0; r < RQ; ++r) dr[r] = sdS[(ty + 16 * r) * LDS + j];
#pragma unroll
        for (int c = 0; c < NC; ++c) kb[c] = sK[j * LDW + tx + 16 * c];
#pragma unroll
        for (int r = 0; r < RQ; ++r)
#pragma unroll
          for (int c = 0; c < NC; ++c) dq[r][c] = fma_acc(dr[r], kb[c], dq[r][c]);
      }
    }
    T* gq = g.d_q + b * g.d_q_s[0] + h * g.d_q_s[1] + q0 * g.d_q_s[2];
#pragma unroll
    for (int r = 0; r < RQ; ++r) {
      const int i = ty + 16 * r;
      if (i >= qn) continue;
#pragma unroll
      for (int c = 0; c < NC; ++c) {
        const int col = tx + 16 * c;
        if (col < d) gq[i * g.d_q_s[2] + col] = from_acc<T>(dq[r][c]);
      }
    }
  }
}

// ---------------------------------------------------------------------------------------------
// Host side.

constexpr int64_t kMaxHeadDim = 128;

// Columns per thread for head dims d, dv: 2, 4 or 8 (32, 64, 128 columns per 16 threads).
int column_chunks(int64_t d, int64_t dv) {
  const int64_t w = std::max(d, dv);
  return w <= 32 ? 2 : (w <= 64 ? 4 : 8);
}

void validate(const AttentionParams& p) {
  if (p.batch < 0 || p.heads < 0 || p.lq < 0 || p.lk < 0 || p.d < 0 || p.dv < 0) fail("negative size");
  if (p.dtype != DType::f32 && p.dtype != DType::f64 && p.dtype != DType::bf16)
    fail(std::string("dtype must be f32, f64 or bf16, got ") + dtype_name(p.dtype));
  if (p.d > kMaxHeadDim || p.dv > kMaxHeadDim)
    fail("head dims up to " + std::to_string(kMaxHeadDim) + " are supported, got d = " + std::to_string(p.d) + ", dv = " + std::to_string(p.dv));
  const bool any = p.batch * p.heads * p.lq > 0;
  if (any && (!p.q || !p.out || !p.lse)) fail("q, out and lse must be given");
  if (any && p.lk > 0 && (!p.k || !p.v)) fail("k and v must be given");
}

template <typename Kernel>
void allow_smem(Kernel kernel, size_t bytes) {
  // Raised once per kernel to the largest size asked for so far (the attribute is per function).
  VIGT_CUDA_CHECK(cudaFuncSetAttribute(kernel, cudaFuncAttributeMaxDynamicSharedMemorySize, int(bytes)));
}

dim3 grid_of(int64_t blocks, int64_t bh) { return dim3(unsigned(blocks), unsigned(std::min<int64_t>(bh, 65535))); }

template <typename T, typename A, int RQ, int RK, int NC>
void simt_forward_typed(const Problem<T, A>& pr) {
  const size_t smem = simt_fwd_smem<A>(RQ, RK, NC, int(pr.d));
  auto kernel = simt_forward_kernel<T, A, RQ, RK, NC>;
  allow_smem(kernel, smem);
  kernel<<<grid_of((pr.lq + 16 * RQ - 1) / (16 * RQ), pr.batch * pr.heads), kThreads, smem>>>(pr);
  detail::check_launch("attention simt_forward_kernel");
}

template <typename T, typename A, int NC>
void simt_backward_typed(const Problem<T, A>& pr, const Grad<T>& gr, A* di) {
  constexpr bool wide = sizeof(A) == 8;
  constexpr int RQ_KV = 2, RK_KV = wide ? 2 : 4, RQ_Q = wide ? 2 : 4, RK_Q = 2;
  if (pr.lk > 0) {
    const size_t smem = simt_dkdv_smem<A>(RQ_KV, RK_KV, NC, int(pr.d), int(pr.dv));
    auto kernel = simt_dkdv_kernel<T, A, RQ_KV, RK_KV, NC>;
    allow_smem(kernel, smem);
    kernel<<<grid_of((pr.lk + 16 * RK_KV - 1) / (16 * RK_KV), pr.batch * pr.heads), kThreads, smem>>>(pr, gr, di);
    detail::check_launch("attention simt_dkdv_kernel");
  }
  if (pr.lq == 0) return;
  const size_t smem = simt_dq_smem<A>(RQ_Q, RK_Q, NC, int(pr.d), int(pr.dv));
  auto kernel = simt_dq_kernel<T, A, RQ_Q, RK_Q, NC>;
  allow_smem(kernel, smem);
  kernel<<<grid_of((pr.lq + 16 * RQ_Q - 1) / (16 * RQ_Q), pr.batch * pr.heads), kThreads, smem>>>(pr, gr, di);
  detail::check_launch("attention simt_dq_kernel");
}

template <typename T>
void dispatch_simt_forward(const AttentionParams& p) {
  using A = typename AccOf<T>::type;
  const Problem<T, A> pr = make_problem<T, A>(p);
  constexpr int R = sizeof(A) == 8 ? 2 : 4;
  switch (column_chunks(p.d, p.dv)) {
    case 2: return simt_forward_typed<T, A, R, R, 2>(pr);
    case 4: return simt_forward_typed<T, A, R, R, 4>(pr);
    default: return simt_forward_typed<T, A, R, R, 8>(pr);
  }
}

template <typename T>
void dispatch_simt_backward(const AttentionGradParams& g, void* di) {
  using A = typename AccOf<T>::type;
  const Problem<T, A> pr = make_problem<T, A>(g.fwd);
  const Grad<T> gr = make_grad<T>(g);
  A* dip = static_cast<A*>(di);
  switch (column_chunks(g.fwd.d, g.fwd.dv)) {
    case 2: return simt_backward_typed<T, A, 2>(pr, gr, dip);
    case 4: return simt_backward_typed<T, A, 4>(pr, gr, dip);
    default: return simt_backward_typed<T, A, 8>(pr, gr, dip);
  }
}

// The automatic variant takes the tensor cores for bf16, and for f32 only in the device's TF32 mode
// (runtime.h, as f32 matmuls): otherwise f32 stays exact (TF32 rounds the inputs to 10 mantissa bits,
// ~5e-4 relative), so f32 results match the CPU's; TF32 can also be asked for by name.
bool automatic_mma(const AttentionParams& p) {
  return (p.dtype == DType::bf16 || (p.dtype == DType::f32 && allow_tf32())) && attention_detail::mma_supports(p);
}

template <typename T>
void row_dot(const AttentionGradParams& g, void* di) {
  using A = typename AccOf<T>::type;
  const int64_t rows = g.fwd.batch * g.fwd.heads * g.fwd.lq;
  row_dot_kernel<T, A><<<detail::grid_for(rows * 32), detail::kThreads>>>(make_problem<T, A>(g.fwd), make_grad<T>(g), static_cast<A*>(di));
  detail::check_launch("attention row_dot_kernel");
}

}  // namespace

const char* attention_variant_name(AttentionVariant v) {
  switch (v) {
    case AttentionVariant::automatic: return "automatic";
    case AttentionVariant::simt: return "simt";
    case AttentionVariant::mma: return "mma";
  }
  return "?";
}

bool attention_supports(const AttentionParams& p, AttentionVariant v) {
  if (p.d > kMaxHeadDim || p.dv > kMaxHeadDim) return false;
  if (p.dtype != DType::f32 && p.dtype != DType::f64 && p.dtype != DType::bf16) return false;
  if (v == AttentionVariant::mma) return attention_detail::mma_supports(p);
  return true;
}

void attention_forward(const AttentionParams& p, AttentionVariant v) {
  validate(p);
  if (p.batch * p.heads * p.lq == 0) return;
  if (v == AttentionVariant::mma && !attention_detail::mma_supports(p))
    fail("the mma variant needs bf16 or f32 with d == dv in {64, 128} and 16-byte aligned rows");
  if (v == AttentionVariant::mma || (v == AttentionVariant::automatic && automatic_mma(p)))
    return attention_detail::mma_forward(p);
  switch (p.dtype) {
    case DType::f32: return dispatch_simt_forward<float>(p);
    case DType::f64: return dispatch_simt_forward<double>(p);
    default: return dispatch_simt_forward<__nv_bfloat16>(p);
  }
}

void attention_backward(const AttentionGradParams& g, AttentionVariant v) {
  const AttentionParams& p = g.fwd;
  validate(p);
  const int64_t rows = p.batch * p.heads * p.lq;
  if (p.batch * p.heads == 0 || (rows == 0 && p.lk == 0)) return;
  if (rows > 0 && !g.d_out) fail("d_out must be given");
  if ((rows > 0 && !g.d_q) || (p.batch * p.heads * p.lk > 0 && (!g.d_k || !g.d_v))) fail("d_q, d_k and d_v must be given");
  const bool mma_ok = attention_detail::mma_supports(p) && attention_detail::mma_grad_aligned(g);
  if (v == AttentionVariant::mma && !mma_ok)
    fail("the mma variant needs bf16 or f32 with d == dv in {64, 128} and 16-byte aligned rows (gradients too)");
  // D = rowsum(dO * O): [B, H, Lq] in the accumulation type, from the caching pool.
  const DType acc = p.dtype == DType::f64 ? DType::f64 : DType::f32;
  Tensor di = empty({std::max<int64_t>(rows, 1)}, acc, Device::cuda);
  if (rows > 0) {
    switch (p.dtype) {
      case DType::f32: row_dot<float>(g, di.raw_data()); break;
      case DType::f64: row_dot<double>(g, di.raw_data()); break;
      default: row_dot<__nv_bfloat16>(g, di.raw_data()); break;
    }
  }
  if (v == AttentionVariant::mma || (v == AttentionVariant::automatic && mma_ok && automatic_mma(p)))
    return attention_detail::mma_backward(g, static_cast<float*>(di.raw_data()));
  switch (p.dtype) {
    case DType::f32: return dispatch_simt_backward<float>(g, di.raw_data());
    case DType::f64: return dispatch_simt_backward<double>(g, di.raw_data());
    default: return dispatch_simt_backward<__nv_bfloat16>(g, di.raw_data());
  }
}

}  // namespace vigt::cuda
