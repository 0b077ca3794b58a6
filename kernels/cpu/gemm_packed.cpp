// Steps 1b-3 of the ladder: BLIS's five loops with packed A and B around a register-blocked
// microkernel, OpenMP over M (or N), plus the per-thread scratch buffers and the portable kernels.
//
//   for jc in N step NC                       (B panel KC x NC: L3, shared by the threads)
//     for pc in K step KC                     pack B[pc:pc+KC, jc:jc+NC] -> NR-wide micropanels
//       for ic in my rows step MC             pack A[ic:ic+MC, pc:pc+KC] -> MR-tall micropanels (L2)
//         for jr in NC step NR                (B micropanel KC x NR: L1)
//           for ir in MC step MR              microkernel: MR x NR tile of C += A_ir * B_jr
//
// beta is applied only on the first pc iteration ("Only apply beta to the first iteration of the pc
// loop", BLIS gemmlike); later KC blocks use beta = 1.
#include <omp.h>

#include <algorithm>
#include <cstdlib>
#include <cstring>
#include <stdexcept>
#include <string>

#if defined(__linux__)
#include <sys/mman.h>
#endif

#include "kernels/cpu/gemm_internal.h"

namespace vigt::cpu::gemm_detail {

// ---------------------------------------------------------------------------------------------
// Scratch: per thread, grown geometrically, so a steady stream of GEMMs never allocates (a fresh page
// costs ~10 us to fault in on this machine).
namespace {

struct ScratchBuffer {
  void* data = nullptr;
  size_t bytes = 0;
  ~ScratchBuffer() { std::free(data); }
};

struct ThreadScratch {
  ScratchBuffer buffers[3];
};

thread_local ThreadScratch tls_scratch;

}  // namespace

void* thread_scratch(Scratch which, size_t bytes) {
  ScratchBuffer& buf = tls_scratch.buffers[int(which)];
  if (bytes <= buf.bytes) return buf.data;
  size_t want = std::max(bytes, buf.bytes * 2);
  want = (want + (size_t(2) << 20) - 1) & ~((size_t(2) << 20) - 1);  // whole 2 MiB pages
  void* p = std::aligned_alloc(size_t(2) << 20, want);
  if (!p) throw std::bad_alloc();
#if defined(__linux__) && defined(MADV_HUGEPAGE)
  madvise(p, want, MADV_HUGEPAGE);  // fills at ~15 GB/s instead of 0.4 GB/s for 4 KiB pages
#endif
  std::free(buf.data);
  buf.data = p;
  buf.bytes = want;
  return p;
}

namespace {

// ---------------------------------------------------------------------------------------------
// Packing. A micropanel: dst[p*MR + i] = op(A)(i0 + i, p0 + p), zero for i >= mv.
//          B micropanel: dst[p*NR + j] = op(B)(p0 + p, j0 + j), zero for j >= nv.
// Zero padding lets the microkernel always run its full tile; edges are cut off at the store.

template <typename T, int MR>
void pack_a_panel(const GemmArgs<T>& g, int64_t i0, int64_t mv, int64_t p0, int64_t kc, T* dst) {
  const T* src = g.a + i0 * g.rs_a + p0 * g.cs_a;
  if (g.rs_a == 1) {  // op(A) column-contiguous (A stored k x m, Trans::yes): copy MR values per p
    for (int64_t p = 0; p < kc; ++p) {
      const T* col = src + p * g.cs_a;
      T* out = dst + p * MR;
      for (int64_t i = 0; i < mv; ++i) out[i] = col[i];
      for (int64_t i = mv; i < MR; ++i) out[i] = T(0);
    }
    return;
  }
  // Rows contiguous (A stored m x k) or general: gather MR row streams.
  if (mv == MR) {
    for (int64_t p = 0; p < kc; ++p) {
      T* out = dst + p * MR;
      for (int i = 0; i < MR; ++i) out[i] = src[i * g.rs_a + p * g.cs_a];
    }
    return;
  }
  for (int64_t p = 0; p < kc; ++p) {
    T* out = dst + p * MR;
    for (int64_t i = 0; i < mv; ++i) out[i] = src[i * g.rs_a + p * g.cs_a];
    for (int64_t i = mv; i < MR; ++i) out[i] = T(0);
  }
}

template <typename T, int NR>
void pack_b_panel(const GemmArgs<T>& g, int64_t j0, int64_t nv, int64_t p0, int64_t kc, T* dst) {
  const T* src = g.b + p0 * g.rs_b + j0 * g.cs_b;
  if (g.cs_b == 1) {  // op(B) rows contiguous (B stored k x n, Trans::no): copy NR values per p
    if (nv == NR) {
      for (int64_t p = 0; p < kc; ++p) std::memcpy(dst + p * NR, src + p * g.rs_b, sizeof(T) * NR);
      return;
    }
    for (int64_t p = 0; p < kc; ++p) {
      const T* row = src + p * g.rs_b;
      T* out = dst + p * NR;
      for (int64_t j = 0; j < nv; ++j) out[j] = row[j];
      for (int64_t j = nv; j < NR; ++j) out[j] = T(0);
    }
    return;
  }
  // Columns contiguous (B stored n x k, Trans::yes) or general: NR column streams, read in chunks of
  // 16 k so each stream's cache line is consumed before moving on.
  constexpr int64_t kChunk = 16;
  for (int64_t pb = 0; pb < kc; pb += kChunk) {
    const int64_t pe = std::min(kc, pb + kChunk);
    for (int64_t j = 0; j < nv; ++j) {
      const T* col = src + j * g.cs_b;
      for (int64_t p = pb; p < pe; ++p) dst[p * NR + j] = col[p * g.rs_b];
    }
    for (int64_t j = nv; j < NR; ++j)
      for (int64_t p = pb; p < pe; ++p) dst[p * NR + j] = T(0);
  }
}

template <typename T>
PackPanel<T> pack_a_for(int mr) {
  switch (mr) {
    case 4: return pack_a_panel<T, 4>;  // portable float/double kernels
    case 6: return pack_a_panel<T, 6>;
    case 12: return pack_a_panel<T, 12>;
  }
  throw std::invalid_argument("kernels/cpu/gemm_packed.cpp: no A packing for MR=" + std::to_string(mr));
}
template <typename T>
PackPanel<T> pack_b_for(int nr) {
  switch (nr) {
    case 4: return pack_b_panel<T, 4>;
    case 8: return pack_b_panel<T, 8>;
    case 16: return pack_b_panel<T, 16>;
    case 32: return pack_b_panel<T, 32>;
  }
  throw std::invalid_argument("kernels/cpu/gemm_packed.cpp: no B packing for NR=" + std::to_string(nr));
}

// [begin, end) of `units` split as evenly as possible over `parts`.
inline void chunk(int64_t units, int part, int parts, int64_t& begin, int64_t& end) {
  begin = units * part / parts;
  end = units * (part + 1) / parts;
}

// The five loops over rows [m0, m1) and columns [n0, n1) of C. `group` threads (ranks 0..group-1)
// run this together with the same n range and share b_buf: each packs a slice of the B panel, then
// all wait at a barrier. group == 1 means a private B panel and no barriers.
template <typename T>
void five_loops(const GemmArgs<T>& g, const PackedKernel<T>& pk, int64_t m0, int64_t m1, int64_t n0, int64_t n1,
                T* a_buf, T* b_buf, int rank, int group) {
  const GemmBlockSizes& bs = pk.bs;
  const MicroKernel<T> kernel = pk.kernel;
  const PackPanel<T> pack_a = pk.pack_a ? pk.pack_a : pack_a_for<T>(bs.mr);
  const PackPanel<T> pack_b = pk.pack_b ? pk.pack_b : pack_b_for<T>(bs.nr);
  const int64_t mr = bs.mr, nr = bs.nr;
  for (int64_t jc = n0; jc < n1; jc += bs.nc) {
    const int64_t nc = std::min(bs.nc, n1 - jc);
    const int64_t n_panels = (nc + nr - 1) / nr;
    for (int64_t pc = 0; pc < g.k; pc += bs.kc) {
      const int64_t kc = std::min(bs.kc, g.k - pc);
      int64_t pb, pe;
      chunk(n_panels, rank, group, pb, pe);
      for (int64_t jp = pb; jp < pe; ++jp)
        pack_b(g, jc + jp * nr, std::min(nr, nc - jp * nr), pc, kc, b_buf + jp * nr * kc);
      if (group > 1) {
#pragma omp barrier
      }
      const T beta = pc == 0 ? g.beta : T(1);
      const T* bias = pc == 0 && g.bias ? g.bias + jc : nullptr;  // added once, with beta
      for (int64_t ic = m0; ic < m1; ic += bs.mc) {
        const int64_t mc = std::min(bs.mc, m1 - ic);
        for (int64_t ir = 0; ir < mc; ir += mr)
          pack_a(g, ic + ir, std::min(mr, mc - ir), pc, kc, a_buf + ir * kc);
        for (int64_t jr = 0; jr < nc; jr += nr) {
          const T* bp = b_buf + jr * kc;
          T* c_col = g.c + ic * g.ldc + jc + jr;
          const int nv = int(std::min(nr, nc - jr));
          for (int64_t ir = 0; ir < mc; ir += mr)
            kernel(kc, a_buf + ir * kc, bp, g.alpha, beta, c_col + ir * g.ldc, g.ldc, int(std::min(mr, mc - ir)), nv,
                   bias ? bias + jr : nullptr);
        }
      }
      if (group > 1) {
#pragma omp barrier
      }
    }
  }
}

}  // namespace

template <typename T>
void gemm_packed(const GemmArgs<T>& g, const PackedKernel<T>& pk, int threads) {
  const GemmBlockSizes& bs = pk.bs;
  const int64_t mr = bs.mr, nr = bs.nr;
  const int64_t kc_max = std::min<int64_t>(bs.kc, g.k);
  const size_t a_bytes = sizeof(T) * size_t((std::min(bs.mc, g.m) + mr - 1) / mr * mr * kc_max + kPackSlack);
  const int64_t m_tiles = (g.m + mr - 1) / mr, n_tiles = (g.n + nr - 1) / nr;
  if (threads <= 1 || (m_tiles < 2 && n_tiles < 2)) {
    const size_t b_bytes = sizeof(T) * size_t((std::min(bs.nc, g.n) + nr - 1) / nr * nr * kc_max + kPackSlack);
    T* a_buf = static_cast<T*>(thread_scratch(Scratch::a_panel, a_bytes));
    T* b_buf = static_cast<T*>(thread_scratch(Scratch::b_panel, b_bytes));
    five_loops(g, pk, 0, g.m, 0, g.n, a_buf, b_buf, 0, 1);
    return;
  }
  // Split over M when there are enough row tiles (each thread keeps its own A block in its own L2 and
  // all share one packed B panel, as BLIS does for the IC loop); otherwise over N with private panels.
  const bool split_m = m_tiles >= 2 * int64_t(threads) || m_tiles >= n_tiles;
  if (split_m) {
    const size_t b_bytes = sizeof(T) * size_t((std::min(bs.nc, g.n) + nr - 1) / nr * nr * kc_max + kPackSlack);
    T* b_shared = static_cast<T*>(thread_scratch(Scratch::b_panel, b_bytes));
#pragma omp parallel num_threads(threads)
    {
      const int rank = omp_get_thread_num(), team = omp_get_num_threads();
      int64_t tb, te;
      chunk(m_tiles, rank, team, tb, te);
      T* a_buf = static_cast<T*>(thread_scratch(Scratch::a_panel, a_bytes));
      five_loops(g, pk, std::min(g.m, tb * mr), std::min(g.m, te * mr), 0, g.n, a_buf, b_shared, rank, team);
    }
  } else {
#pragma omp parallel num_threads(threads)
    {
      const int rank = omp_get_thread_num(), team = omp_get_num_threads();
      int64_t tb, te;
      chunk(n_tiles, rank, team, tb, te);
      const int64_t n0 = std::min(g.n, tb * nr), n1 = std::min(g.n, te * nr);
      const size_t b_bytes = sizeof(T) * size_t((std::min(bs.nc, n1 - n0) + nr - 1) / nr * nr * kc_max + kPackSlack);
      T* a_buf = static_cast<T*>(thread_scratch(Scratch::a_panel, a_bytes));
      T* b_buf = static_cast<T*>(thread_scratch(Scratch::b_panel, b_bytes));
      if (n1 > n0) five_loops(g, pk, 0, g.m, n0, n1, a_buf, b_buf, 0, 1);
    }
  }
}

template void gemm_packed<float>(const GemmArgs<float>&, const PackedKernel<float>&, int);
template void gemm_packed<double>(const GemmArgs<double>&, const PackedKernel<double>&, int);

// ---------------------------------------------------------------------------------------------
// Portable microkernels (this file is built for baseline x86-64, i.e. SSE2, without FMA, so the
// compiler cannot contract and the arithmetic is the same on every machine).
namespace {

template <typename T, int MR, int NR>
void ukernel_portable(int64_t k, const T* a, const T* b, T alpha, T beta, T* c, int64_t ldc, int m_valid,
                      int n_valid, const T* bias) {
  T acc[MR][NR] = {};
  for (int64_t p = 0; p < k; ++p) {
    for (int i = 0; i < MR; ++i)
      for (int j = 0; j < NR; ++j) acc[i][j] += a[p * MR + i] * b[p * NR + j];
  }
  for (int i = 0; i < m_valid; ++i) {
    T* row = c + i * ldc;
    for (int j = 0; j < n_valid; ++j) {
      const T v = beta == T(0) ? alpha * acc[i][j] : alpha * acc[i][j] + beta * row[j];
      row[j] = bias ? v + bias[j] : v;
    }
  }
}

}  // namespace

void sgemm_ukernel_portable(int64_t k, const float* a, const float* b, float alpha, float beta, float* c,
                            int64_t ldc, int m_valid, int n_valid, const float* bias) {
  ukernel_portable<float, 4, 8>(k, a, b, alpha, beta, c, ldc, m_valid, n_valid, bias);
}
void dgemm_ukernel_portable(int64_t k, const double* a, const double* b, double alpha, double beta, double* c,
                            int64_t ldc, int m_valid, int n_valid, const double* bias) {
  ukernel_portable<double, 4, 4>(k, a, b, alpha, beta, c, ldc, m_valid, n_valid, bias);
}

}  // namespace vigt::cpu::gemm_detail
