// Tensor-core GEMM with mma.sync (sm_80+ instructions, used here on sm_90): TF32 m16n8k8 and BF16
// m16n8k16, f32 accumulation, a 4-stage cp.async pipeline and XOR-swizzled shared-memory tiles.
//
// Tiling: block 128x128, K step of 64 bytes per row (32 bf16 / 16 f32), 8 warps as 2 (M) x 4 (N), each
// warp 64x32 = 4x4 mma tiles. Every operand tile is copied in the operand's own orientation with 16-byte
// cp.async chunks along its contiguous dimension (no transposing copies), and the fragment loads adapt:
//   K-major tile (A not transposed, B transposed): [128 rows][64 B], chunk c of row r stored at
//     c ^ ((r >> 1) & 3) -> ldmatrix (bf16) and the 4-byte loads (tf32) of a warp hit 32 distinct banks.
//   MN-major tile (A transposed, B not): [BK rows][128 elements], chunk c of row k stored at
//     c ^ (k & 7) (bf16, read by ldmatrix.trans) or c ^ ((k & 3) << 1) (tf32 4-byte loads).
// Ragged edges: cp.async's src-size zero-fills a chunk beyond the matrix, so any m, n, k works as long
// as the contiguous dimension's leading dimension, the base pointers and batch strides are multiples of
// 16 bytes (mma_supported checks; otherwise `best` falls back to the CUDA-core kernels).
#include <cuda_bf16.h>
#include <cuda_runtime.h>

#include <algorithm>

#include "kernels/cuda/gemm_internal.h"
#include "kernels/cuda/runtime.h"

namespace vigt::cuda::detail {
namespace {

constexpr int kBm = 128, kBn = 128, kRowBytes = 64, kStages = 4, kThreads = 256;
constexpr int kTileBytes = 128 * kRowBytes;  // one operand tile of one stage: 8 KiB
constexpr int kStageBytes = 2 * kTileBytes;
constexpr int kSmemBytes = kStages * kStageBytes;

__device__ __forceinline__ uint32_t smem_addr(const void* p) { return uint32_t(__cvta_generic_to_shared(p)); }

__device__ __forceinline__ void cp_async16(uint32_t dst, const void* src, int src_bytes) {
  asm volatile("cp.async.cg.shared.global [%0], [%1], 16, %2;\n" ::"r"(dst), "l"(src), "r"(src_bytes));
}
__device__ __forceinline__ void cp_async_commit() { asm volatile("cp.async.commit_group;\n" ::); }
template <int N>
__device__ __forceinline__ void cp_async_wait() { asm volatile("cp.async.wait_group %0;\n" ::"n"(N)); }

template <bool BF16>
struct Elem {
  static constexpr int size = BF16 ? 2 : 4;
  static constexpr int per_chunk = 16 / size;     // elements in a 16-byte chunk
  static constexpr int bk = kRowBytes / size;     // K elements per stage: 32 bf16 or 16 f32
};

// Byte offset of 16-byte chunk `c` of row `r` inside a tile.
template <bool BF16, bool KMajor>
__device__ __forceinline__ int chunk_offset(int r, int c) {
  if constexpr (KMajor) {
    return r * kRowBytes + ((c ^ ((r >> 1) & 3)) << 4);
  } else {
    constexpr int row_bytes = 128 * Elem<BF16>::size;  // 128 elements of M or N
    const int sw = BF16 ? (r & 7) : ((r & 3) << 1);
    return r * row_bytes + ((c ^ sw) << 4);
  }
}

// Elements of a chunk that lie inside the matrix: `left` clamped to [0, per_chunk].
__device__ __forceinline__ int clamp_chunk(int left, int per_chunk) { return left < 0 ? 0 : (left > per_chunk ? per_chunk : left); }

// Copies the (rows r0.., k0..) tile of one operand into shared memory at `tile`.
// KMajor: element (r, k) at x[r*ld + k]; else at x[k*ld + r]. rows/ks: the operand's full extents.
template <bool BF16, bool KMajor>
__device__ __forceinline__ void load_tile(uint32_t tile, const char* x, int64_t ld, int r0, int k0, int rows, int ks,
                                          int tid) {
  using E = Elem<BF16>;
#pragma unroll
  for (int it = 0; it < 2; ++it) {
    const int idx = tid + it * kThreads;  // 512 chunks per tile
    int r, k, c, valid;
    if constexpr (KMajor) {
      c = idx & 3;
      r = idx >> 2;
      k = k0 + c * E::per_chunk;
      const int gr = r0 + r;
      valid = gr < rows ? clamp_chunk(ks - k, E::per_chunk) : 0;
      const char* src = valid ? x + (int64_t(gr) * ld + k) * E::size : x;
      cp_async16(tile + chunk_offset<BF16, true>(r, c), src, valid * E::size);
    } else {
      constexpr int cpr = 128 / E::per_chunk;  // chunks per row
      c = idx % cpr;
      const int kr = idx / cpr;
      k = k0 + kr;
      const int gr = r0 + c * E::per_chunk;
      valid = k < ks ? clamp_chunk(rows - gr, E::per_chunk) : 0;
      const char* src = valid ? x + (int64_t(k) * ld + gr) * E::size : x;
      cp_async16(tile + chunk_offset<BF16, false>(kr, c), src, valid * E::size);
    }
  }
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
__device__ __forceinline__ void mma_bf16(float (&d)[4], const uint32_t (&a)[4], uint32_t b0, uint32_t b1) {
  asm volatile(
      "mma.sync.aligned.m16n8k16.row.col.f32.bf16.bf16.f32 {%0,%1,%2,%3}, {%4,%5,%6,%7}, {%8,%9}, {%0,%1,%2,%3};\n"
      : "+f"(d[0]), "+f"(d[1]), "+f"(d[2]), "+f"(d[3])
      : "r"(a[0]), "r"(a[1]), "r"(a[2]), "r"(a[3]), "r"(b0), "r"(b1));
}
__device__ __forceinline__ void mma_tf32(float (&d)[4], const uint32_t (&a)[4], uint32_t b0, uint32_t b1) {
  asm volatile(
      "mma.sync.aligned.m16n8k8.row.col.f32.tf32.tf32.f32 {%0,%1,%2,%3}, {%4,%5,%6,%7}, {%8,%9}, {%0,%1,%2,%3};\n"
      : "+f"(d[0]), "+f"(d[1]), "+f"(d[2]), "+f"(d[3])
      : "r"(a[0]), "r"(a[1]), "r"(a[2]), "r"(a[3]), "r"(b0), "r"(b1));
}
// Round-to-nearest f32 -> tf32 (the tensor core would otherwise truncate the low 13 mantissa bits).
__device__ __forceinline__ uint32_t to_tf32(uint32_t bits) {
  uint32_t r;
  asm("cvt.rna.tf32.f32 %0, %1;\n" : "=r"(r) : "f"(__uint_as_float(bits)));
  return r;
}
__device__ __forceinline__ uint32_t lds32(uint32_t addr) {
  uint32_t v;
  asm volatile("ld.shared.b32 %0, [%1];\n" : "=r"(v) : "r"(addr));
  return v;
}

// Byte offset of f32 element (r, k) in a TF32 tile (r: row of M or N, k: K index inside the stage).
template <bool KMajor>
__device__ __forceinline__ int tf32_offset(int r, int k) {
  if constexpr (KMajor)
    return chunk_offset<false, true>(r, k >> 2) + ((k & 3) << 2);
  else
    return chunk_offset<false, false>(k, r >> 2) + ((r & 3) << 2);
}

// C = epilogue(op(A) op(B)). a: op(A) m x k (A stored k-major unless TransA), b: op(B) k x n (stored
// n x k when TransB, i.e. k-major). Grid (ceil(n/128), ceil(m/128), min(batch, 65535)), 256 threads,
// kSmemBytes of dynamic shared memory.
template <bool BF16, bool TransA, bool TransB>
__global__ void __launch_bounds__(kThreads, 2)
    gemm_mma_kernel(const char* __restrict__ a, const char* __restrict__ b, int m, int n, int k, int64_t lda, int64_t ldb,
                    int64_t stride_a_bytes, int64_t stride_b_bytes, int64_t batch, Epilogue e) {
  constexpr bool AK = !TransA, BK = TransB;  // k-major operand tiles
  using E = Elem<BF16>;
  extern __shared__ __align__(128) char smem[];
  const uint32_t sbase = smem_addr(smem);
  const int tid = threadIdx.x, lane = tid & 31, warp = tid >> 5;
  const int wm = warp >> 2, wn = warp & 3;
  const int g = lane >> 2, t = lane & 3;
  const int m0 = blockIdx.y * kBm, n0 = blockIdx.x * kBn;
  const int kt_count = (k + E::bk - 1) / E::bk;

  for (int64_t bt = blockIdx.z; bt < batch; bt += gridDim.z) {
    const char* ab = a + bt * stride_a_bytes;
    const char* bb = b + bt * stride_b_bytes;
    float acc[4][4][4] = {};

    auto load_stage = [&](int stage, int kt) {
      const uint32_t st = sbase + stage * kStageBytes;
      load_tile<BF16, AK>(st, ab, lda, m0, kt * E::bk, m, k, tid);
      load_tile<BF16, BK>(st + kTileBytes, bb, ldb, n0, kt * E::bk, n, k, tid);
    };
#pragma unroll
    for (int s = 0; s < kStages - 1; ++s) {
      if (s < kt_count) load_stage(s, s);
      cp_async_commit();
    }

    for (int kt = 0; kt < kt_count; ++kt) {
      cp_async_wait<kStages - 2>();
      __syncthreads();  // stage kt landed for all threads; stage kt-1 is no longer read
      {
        const int next = kt + kStages - 1;
        if (next < kt_count) load_stage(next % kStages, next);
        cp_async_commit();
      }
      const uint32_t sa = sbase + (kt % kStages) * kStageBytes, sb = sa + kTileBytes;
      if constexpr (BF16) {
#pragma unroll
        for (int ks = 0; ks < 2; ++ks) {  // two k16 steps per 32-wide stage
          uint32_t af[4][4], bf[4][2];
#pragma unroll
          for (int mt = 0; mt < 4; ++mt) {
            const int rb = wm * 64 + mt * 16;
            if constexpr (AK) {
              ldmatrix_x4(af[mt], sa + chunk_offset<true, true>(rb + (lane & 15), ks * 2 + (lane >> 4)));
            } else {
              const int idx = lane >> 3;
              ldmatrix_x4_trans(af[mt], sa + chunk_offset<true, false>(ks * 16 + (idx >> 1) * 8 + (lane & 7),
                                                                        rb / 8 + (idx & 1)));
            }
          }
#pragma unroll
          for (int np = 0; np < 2; ++np) {
            const int nb = wn * 32 + np * 16, idx = lane >> 3;
            uint32_t r[4];
            if constexpr (BK)
              ldmatrix_x4(r, sb + chunk_offset<true, true>(nb + (idx >> 1) * 8 + (lane & 7), ks * 2 + (idx & 1)));
            else
              ldmatrix_x4_trans(r, sb + chunk_offset<true, false>(ks * 16 + (idx & 1) * 8 + (lane & 7), nb / 8 + (idx >> 1)));
            bf[2 * np][0] = r[0];
            bf[2 * np][1] = r[1];
            bf[2 * np + 1][0] = r[2];
            bf[2 * np + 1][1] = r[3];
          }
#pragma unroll
          for (int mt = 0; mt < 4; ++mt)
#pragma unroll
            for (int nt = 0; nt < 4; ++nt) mma_bf16(acc[mt][nt], af[mt], bf[nt][0], bf[nt][1]);
        }
      } else {
#pragma unroll
        for (int ks = 0; ks < 2; ++ks) {  // two k8 steps per 16-wide stage
          uint32_t af[4][4], bf[4][2];
          const int kb = ks * 8;
#pragma unroll
          for (int mt = 0; mt < 4; ++mt) {
            const int r = wm * 64 + mt * 16 + g;
            af[mt][0] = to_tf32(lds32(sa + tf32_offset<AK>(r, kb + t)));
            af[mt][1] = to_tf32(lds32(sa + tf32_offset<AK>(r + 8, kb + t)));
            af[mt][2] = to_tf32(lds32(sa + tf32_offset<AK>(r, kb + t + 4)));
            af[mt][3] = to_tf32(lds32(sa + tf32_offset<AK>(r + 8, kb + t + 4)));
          }
#pragma unroll
          for (int nt = 0; nt < 4; ++nt) {
            const int c = wn * 32 + nt * 8 + g;
            bf[nt][0] = to_tf32(lds32(sb + tf32_offset<BK>(c, kb + t)));
            bf[nt][1] = to_tf32(lds32(sb + tf32_offset<BK>(c, kb + t + 4)));
          }
#pragma unroll
          for (int mt = 0; mt < 4; ++mt)
#pragma unroll
            for (int nt = 0; nt < 4; ++nt) mma_tf32(acc[mt][nt], af[mt], bf[nt][0], bf[nt][1]);
        }
      }
    }
    cp_async_wait<0>();
    __syncthreads();  // the next batch entry refills the stages

#pragma unroll
    for (int mt = 0; mt < 4; ++mt)
#pragma unroll
      for (int nt = 0; nt < 4; ++nt) {
        const int row = m0 + wm * 64 + mt * 16 + g, col = n0 + wn * 32 + nt * 8 + 2 * t;
        epilogue_store2(e, bt, row, col, acc[mt][nt][0], acc[mt][nt][1]);
        epilogue_store2(e, bt, row + 8, col, acc[mt][nt][2], acc[mt][nt][3]);
      }
  }
}

template <bool BF16, bool TransA, bool TransB>
void launch_typed(const GemmParams& p, cudaStream_t s) {
  auto kernel = gemm_mma_kernel<BF16, TransA, TransB>;
  static bool configured = [&] {
    VIGT_CUDA_CHECK(cudaFuncSetAttribute(kernel, cudaFuncAttributeMaxDynamicSharedMemorySize, kSmemBytes));
    return true;
  }();
  (void)configured;
  const int64_t es = BF16 ? 2 : 4;
  const dim3 grid(unsigned((p.n + kBn - 1) / kBn), unsigned((p.m + kBm - 1) / kBm), unsigned(std::min<int64_t>(p.batch, 65535)));
  kernel<<<grid, kThreads, kSmemBytes, s>>>(static_cast<const char*>(p.a), static_cast<const char*>(p.b), int(p.m), int(p.n),
                                            int(p.k), p.lda, p.ldb, p.stride_a * es, p.stride_b * es, p.batch, make_epilogue(p));
}

}  // namespace

bool mma_supported(const GemmParams& p, bool bf16) {
  const int64_t per = bf16 ? 8 : 4;  // elements per 16 bytes
  return aligned16(p.a) && aligned16(p.b) && p.lda % per == 0 && p.ldb % per == 0 && p.stride_a % per == 0 &&
         p.stride_b % per == 0;
}

void launch_mma(const GemmParams& p, bool bf16, cudaStream_t s) {
  const int layout = (p.trans_a ? 2 : 0) + (p.trans_b ? 1 : 0);
  if (bf16) {
    switch (layout) {
      case 0: launch_typed<true, false, false>(p, s); break;
      case 1: launch_typed<true, false, true>(p, s); break;
      case 2: launch_typed<true, true, false>(p, s); break;
      default: launch_typed<true, true, true>(p, s); break;
    }
  } else {
    switch (layout) {
      case 0: launch_typed<false, false, false>(p, s); break;
      case 1: launch_typed<false, false, true>(p, s); break;
      case 2: launch_typed<false, true, false>(p, s); break;
      default: launch_typed<false, true, true>(p, s); break;
    }
  }
}

}  // namespace vigt::cuda::detail
