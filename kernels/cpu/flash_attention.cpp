// Fused attention driver: the block loops, the thread split and the portable tile primitives.
// The algorithm, layout and determinism argument are in flash_attention.h; the AVX-512 primitives in
// flash_attention_avx512.cpp.
// Derivation: docs/derivations/attention.md
#include "kernels/cpu/flash_attention.h"

#include <omp.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>
#include <vector>

#include "kernels/cpu/cpu_features.h"
#include "kernels/cpu/flash_attention_internal.h"

namespace vigt::cpu {

namespace {

using flash_detail::TileOps;

constexpr int64_t kBq = kFlashBlockQ;
constexpr int64_t kBk = kFlashBlockK;  // also the row stride of the score tiles and of the packed K^T/V^T blocks
static_assert(kBk % 16 == 0 && kBq % 12 == 0, "tiles are whole AVX-512 vectors (16 keys) and register tiles (12 rows)");

// ---- portable primitives (f64, and f32 without AVX-512); contracts in flash_attention_internal.h ----

template <typename T>
void gemm_portable(int64_t m, int64_t n, int64_t k, const T* a, int64_t rs_a, int64_t cs_a, const T* b, int64_t ldb, T* c,
                   int64_t ldc, bool accumulate) {
  // i, p, j order: the row of C is updated once per p, so every element is still one chain in p order.
  for (int64_t i = 0; i < m; ++i) {
    T* cr = c + i * ldc;
    if (!accumulate) std::fill(cr, cr + n, T(0));
    for (int64_t p = 0; p < k; ++p) {
      const T aip = a[i * rs_a + p * cs_a];
      const T* br = b + p * ldb;
      for (int64_t j = 0; j < n; ++j) cr[j] += aip * br[j];
    }
  }
}

template <typename T>
void softmax_step_portable(int64_t rows, int64_t cols, T* s, int64_t lds, const uint8_t* pad, T scale, T* row_max,
                           double* row_sum, T* out, int64_t ld_out, int64_t dv) {
  const T ninf = -std::numeric_limits<T>::infinity();
  for (int64_t i = 0; i < rows; ++i) {
    T* sr = s + i * lds;
    T mx = ninf;
    for (int64_t j = 0; j < cols; ++j)
      if (!pad || !pad[j]) mx = std::max(mx, sr[j] * scale);
    const T m_old = row_max[i], m_new = std::max(m_old, mx);
    if (m_new == ninf) {
      std::fill(sr, sr + cols, T(0));
      continue;
    }
    double sum = 0;
    for (int64_t j = 0; j < cols; ++j) {
      const T e = (pad && pad[j]) ? T(0) : std::exp(sr[j] * scale - m_new);
      sr[j] = e;
      sum += double(e);
    }
    const T alpha = m_old == m_new ? T(1) : std::exp(m_old - m_new);
    row_sum[i] = row_sum[i] * double(alpha) + sum;
    row_max[i] = m_new;
    if (alpha != T(1))
      for (int64_t c = 0; c < dv; ++c) out[i * ld_out + c] *= alpha;
  }
}

template <typename T>
void softmax_grad_portable(int64_t rows, int64_t cols, T* s, int64_t lds, T* dp, int64_t lddp, const uint8_t* pad, T scale,
                           const T* lse, const T* di) {
  for (int64_t i = 0; i < rows; ++i) {
    T* sr = s + i * lds;
    T* dr = dp + i * lddp;
    for (int64_t j = 0; j < cols; ++j) {
      const T p = (pad && pad[j]) ? T(0) : std::exp(sr[j] * scale - lse[i]);
      sr[j] = p;
      dr[j] = p == T(0) ? T(0) : p * (dr[j] - di[i]) * scale;
    }
  }
}

// Portable pack_transposed. Writes contiguous, reads strided: the block's source rows stay in L1 across
// the c loop, where the other order would scatter every store to a different line.
template <typename T>
void pack_transposed_portable(const T* x, int64_t rs, int64_t lk, int64_t w, T* dst, int64_t block) {
  const int64_t nkb = (lk + block - 1) / block;
  for (int64_t jb = 0; jb < nkb; ++jb) {
    T* blk = dst + jb * w * block;
    const int64_t j0 = jb * block, cols = std::min(block, lk - j0), padded = std::min(block, (cols + 15) / 16 * 16);
    const T* src = x + j0 * rs;
    for (int64_t c = 0; c < w; ++c) {
      T* out = blk + c * block;
      for (int64_t j = 0; j < cols; ++j) out[j] = src[j * rs + c];
      std::fill(out + cols, out + padded, T(0));
    }
  }
}

template <typename T>
TileOps<T> portable_ops() {
  return {gemm_portable<T>, softmax_step_portable<T>, pack_transposed_portable<T>, softmax_grad_portable<T>};
}

TileOps<float> select_ops(float) { return active_isa() == Isa::avx512 ? flash_detail::tile_ops_avx512() : portable_ops<float>(); }
TileOps<double> select_ops(double) { return portable_ops<double>(); }

// ---- shared pieces ----

[[noreturn]] void fail(const std::string& what) { throw std::invalid_argument("flash_attention: " + what); }

template <typename T>
void validate(const FlashAttentionParams<T>& p) {
  if (p.batch < 0 || p.heads < 0 || p.lq < 0 || p.lk < 0 || p.d < 0 || p.dv < 0) fail("negative size");
  const bool any = p.batch * p.heads * p.lq > 0;
  if (any && (!p.q || !p.out || !p.lse)) fail("q, out and lse must be given");
  if (any && p.lk > 0 && (!p.k || !p.v)) fail("k and v must be given");
}

inline int64_t ceil_div(int64_t a, int64_t b) { return (a + b - 1) / b; }

// Per-thread scratch, grown and never shrunk: no allocation once the largest shape has been seen.
template <typename T>
struct Scratch {
  std::vector<T> kt, vt;      // K^T / V^T of one (batch, head) in key blocks: block jb is [d, kBk] (row stride kBk)
  std::vector<T> s, dp;       // [kBq, kBk] score / dP tiles
  std::vector<T> row_max, di; // [kBq], [Lq]
  std::vector<double> row_sum;
  std::vector<uint8_t> pad;   // [nkb * kBk]: the batch's mask as bytes 0/1, zero past Lk
};

template <typename T>
Scratch<T>& thread_scratch() {
  thread_local Scratch<T> s;
  return s;
}

template <typename T>
T* grown(std::vector<T>& v, size_t n) {
  if (v.size() < n) v.resize(n);
  return v.data();
}

// The mask of batch b as 0/1 bytes over [0, nkb*kBk); returns whether any key of b is valid.
template <typename T>
bool load_pad(const FlashAttentionParams<T>& p, int64_t b, uint8_t* pad) {
  const int64_t n = ceil_div(p.lk, kBk) * kBk;
  std::fill(pad, pad + n, uint8_t(0));
  if (!p.key_padding_mask) return p.lk > 0;
  bool any_valid = false;
  for (int64_t j = 0; j < p.lk; ++j) {
    pad[j] = p.key_padding_mask[b * p.mask_batch_stride + j * p.mask_key_stride] != 0;
    any_valid = any_valid || !pad[j];
  }
  return any_valid;
}

template <typename T>
bool batch_alive(const FlashAttentionParams<T>& p, int64_t b) {
  if (p.lk == 0) return false;
  if (!p.key_padding_mask) return true;
  for (int64_t j = 0; j < p.lk; ++j)
    if (p.key_padding_mask[b * p.mask_batch_stride + j * p.mask_key_stride] == 0) return true;
  return false;
}

template <typename T>
void zero_rows(T* x, int64_t rs, int64_t rows, int64_t w) {
  for (int64_t i = 0; i < rows; ++i) std::fill(x + i * rs, x + i * rs + w, T(0));
}

int team_size(int64_t items) {
  if (omp_in_parallel()) return 1;
  return int(std::max<int64_t>(1, std::min<int64_t>(items, omp_get_max_threads())));
}

// ---- forward ----

template <typename T>
void forward_typed(const FlashAttentionParams<T>& p) {
  validate(p);
  const TileOps<T> ops = select_ops(T());
  const int64_t nqb = ceil_div(p.lq, kBq), nkb = ceil_div(p.lk, kBk);
  const int64_t items = p.batch * p.heads * nqb;
  const T ninf = -std::numeric_limits<T>::infinity();
#pragma omp parallel num_threads(team_size(items))
  {
    Scratch<T>& sc = thread_scratch<T>();
    T* kt = grown(sc.kt, size_t(std::max<int64_t>(1, nkb * p.d * kBk)));
    T* s = grown(sc.s, size_t(kBq * kBk));
    T* row_max = grown(sc.row_max, size_t(kBq));
    double* row_sum = grown(sc.row_sum, size_t(kBq));
    uint8_t* pad = grown(sc.pad, size_t(std::max<int64_t>(1, nkb * kBk)));
    int64_t packed_bh = -1;
    bool alive = false;
    // Static contiguous chunks: a thread walks its (batch, head) pairs in order and packs each K^T once.
#pragma omp for schedule(static)
    for (int64_t item = 0; item < items; ++item) {
      const int64_t bh = item / nqb, qb = item % nqb, b = bh / p.heads, h = bh % p.heads;
      const int64_t i0 = qb * kBq, rows = std::min(kBq, p.lq - i0);
      T* o = p.out + b * p.out_batch_stride + h * p.out_head_stride + i0 * p.out_row_stride;
      T* lse = p.lse + bh * p.lq + i0;
      if (bh != packed_bh) {
        packed_bh = bh;
        alive = load_pad(p, b, pad);
        if (alive) ops.pack_transposed(p.k + b * p.k_batch_stride + h * p.k_head_stride, p.k_row_stride, p.lk, p.d, kt, kBk);
      }
      zero_rows(o, p.out_row_stride, rows, p.dv);
      if (!alive) {  // every key padding (or none at all): zeros, LSE -inf
        std::fill(lse, lse + rows, ninf);
        continue;
      }
      const T* q = p.q + b * p.q_batch_stride + h * p.q_head_stride + i0 * p.q_row_stride;
      const T* v = p.v + b * p.v_batch_stride + h * p.v_head_stride;
      std::fill(row_max, row_max + rows, ninf);
      std::fill(row_sum, row_sum + rows, 0.0);
      for (int64_t jb = 0; jb < nkb; ++jb) {
        const int64_t j0 = jb * kBk, cols = std::min(kBk, p.lk - j0);
        ops.gemm(rows, cols, p.d, q, p.q_row_stride, 1, kt + jb * p.d * kBk, kBk, s, kBk, false);        // S = Q_i K_j^T
        ops.softmax_step(rows, cols, s, kBk, p.key_padding_mask ? pad + j0 : nullptr, p.scale, row_max, row_sum, o,
                         p.out_row_stride, p.dv);                                                           // S -> P, O rescaled
        ops.gemm(rows, p.dv, cols, s, kBk, 1, v + j0 * p.v_row_stride, p.v_row_stride, o, p.out_row_stride, true);  // O += P V_j
      }
      for (int64_t i = 0; i < rows; ++i) {
        const double l = row_sum[i];
        if (!(l > 0)) {  // cannot happen with a valid key, kept so no NaN can ever leave here
          std::fill(o + i * p.out_row_stride, o + i * p.out_row_stride + p.dv, T(0));
          lse[i] = ninf;
          continue;
        }
        const T inv = T(1.0 / l);
        for (int64_t c = 0; c < p.dv; ++c) o[i * p.out_row_stride + c] *= inv;
        lse[i] = T(double(row_max[i]) + std::log(l));
      }
    }
  }
}

// ---- backward ----

template <typename T>
void backward_typed(const FlashAttentionGradParams<T>& g) {
  const FlashAttentionParams<T>& p = g.fwd;
  validate(p);
  if (p.batch * p.heads > 0 && ((p.lq > 0 && (!g.d_out || !g.d_q)) || (p.lk > 0 && (!g.d_k || !g.d_v))))
    fail("d_out, d_q, d_k and d_v must be given");
  const TileOps<T> ops = select_ops(T());
  const int64_t nqb = ceil_div(p.lq, kBq), nkb = ceil_div(p.lk, kBk);
  const int64_t items = p.batch * p.heads;
#pragma omp parallel num_threads(team_size(items))
  {
    Scratch<T>& sc = thread_scratch<T>();
    T* kt = grown(sc.kt, size_t(std::max<int64_t>(1, nkb * p.d * kBk)));
    T* vt = grown(sc.vt, size_t(std::max<int64_t>(1, nkb * p.dv * kBk)));
    T* s = grown(sc.s, size_t(kBq * kBk));
    T* dp = grown(sc.dp, size_t(kBq * kBk));
    T* di = grown(sc.di, size_t(std::max<int64_t>(1, p.lq)));
    uint8_t* pad = grown(sc.pad, size_t(std::max<int64_t>(1, nkb * kBk)));
#pragma omp for schedule(static)
    for (int64_t bh = 0; bh < items; ++bh) {
      const int64_t b = bh / p.heads, h = bh % p.heads;
      const T* q = p.q + b * p.q_batch_stride + h * p.q_head_stride;
      const T* k = p.k + b * p.k_batch_stride + h * p.k_head_stride;
      const T* v = p.v + b * p.v_batch_stride + h * p.v_head_stride;
      const T* o = p.out + b * p.out_batch_stride + h * p.out_head_stride;
      const T* dout = g.d_out + b * g.d_out_batch_stride + h * g.d_out_head_stride;
      const T* lse = p.lse + bh * p.lq;
      T* dq = g.d_q + b * g.d_q_batch_stride + h * g.d_q_head_stride;
      T* dk = g.d_k + b * g.d_k_batch_stride + h * g.d_k_head_stride;
      T* dv = g.d_v + b * g.d_v_batch_stride + h * g.d_v_head_stride;
      const bool alive = p.lq > 0 && load_pad(p, b, pad);
      if (!alive) {  // no valid key, or no query: nothing flows
        if (p.lq > 0) zero_rows(dq, g.d_q_row_stride, p.lq, p.d);
        zero_rows(dk, g.d_k_row_stride, p.lk, p.d);
        zero_rows(dv, g.d_v_row_stride, p.lk, p.dv);
        continue;
      }
      ops.pack_transposed(k, p.k_row_stride, p.lk, p.d, kt, kBk);
      ops.pack_transposed(v, p.v_row_stride, p.lk, p.dv, vt, kBk);
      for (int64_t i = 0; i < p.lq; ++i) {  // Di = rowsum(dO * O), in double
        double acc = 0;
        for (int64_t c = 0; c < p.dv; ++c) acc += double(dout[i * g.d_out_row_stride + c]) * double(o[i * p.out_row_stride + c]);
        di[i] = T(acc);
      }
      for (int64_t jb = 0; jb < nkb; ++jb) {
        const int64_t j0 = jb * kBk, cols = std::min(kBk, p.lk - j0);
        const uint8_t* pad_j = p.key_padding_mask ? pad + j0 : nullptr;
        T* dk_j = dk + j0 * g.d_k_row_stride;
        T* dv_j = dv + j0 * g.d_v_row_stride;
        for (int64_t qb = 0; qb < nqb; ++qb) {
          const int64_t i0 = qb * kBq, rows = std::min(kBq, p.lq - i0);
          const T* q_i = q + i0 * p.q_row_stride;
          const T* do_i = dout + i0 * g.d_out_row_stride;
          ops.gemm(rows, cols, p.d, q_i, p.q_row_stride, 1, kt + jb * p.d * kBk, kBk, s, kBk, false);          // S = Q_i K_j^T
          ops.gemm(rows, cols, p.dv, do_i, g.d_out_row_stride, 1, vt + jb * p.dv * kBk, kBk, dp, kBk, false);  // dP = dO_i V_j^T
          ops.softmax_grad(rows, cols, s, kBk, dp, kBk, pad_j, p.scale, lse + i0, di + i0);                   // P, dS*scale
          ops.gemm(cols, p.dv, rows, s, 1, kBk, do_i, g.d_out_row_stride, dv_j, g.d_v_row_stride, qb > 0);      // dV_j += P^T dO_i
          ops.gemm(cols, p.d, rows, dp, 1, kBk, q_i, p.q_row_stride, dk_j, g.d_k_row_stride, qb > 0);           // dK_j += dS^T Q_i
          ops.gemm(rows, p.d, cols, dp, kBk, 1, k + j0 * p.k_row_stride, p.k_row_stride, dq + i0 * g.d_q_row_stride,
                   g.d_q_row_stride, jb > 0);                                                                   // dQ_i += dS K_j
        }
      }
    }
  }
}

}  // namespace

void flash_attention_forward(const FlashAttentionParams<float>& p) { forward_typed(p); }
void flash_attention_forward(const FlashAttentionParams<double>& p) { forward_typed(p); }
void flash_attention_backward(const FlashAttentionGradParams<float>& g) { backward_typed(g); }
void flash_attention_backward(const FlashAttentionGradParams<double>& g) { backward_typed(g); }

}  // namespace vigt::cpu
