// BF16 GEMM on Hopper's own path (sm_90a): the bulk tensor copy engine (TMA) loads 128-byte-swizzled
// tiles into shared memory, completing on mbarriers, and warpgroup MMA (wgmma.mma_async m64n128k16)
// reads them straight from shared memory. f32 accumulation in registers; the fused epilogue stages the
// tile through shared memory for coalesced stores (or, VIGT_WGMMA_STAGED=0, stores from registers).
//
// Block tile 128 (M) x BN (N, 128 or 256), K step 64, a ring of Stages stages. 288 threads: warpgroups 0
// and 1 are the consumers, each computing 64 rows x BN columns, and warp 8 the producer (one thread
// issues the TMA copies; a whole producer warpgroup, as first written, held 96 idle threads' registers).
// Per stage: full[s] (TMA bytes landed) and empty[s] (the 8 consumer warps are done reading) mbarriers.
// Stages = 3 (128-wide tiles, more tiles than SMs: pick_stages) fits two blocks on an SM (97 KiB of shared
// memory and 288 x 90 registers each), so one block's prologue and epilogue overlap the other's main loop.
//
// Layouts: a K-major operand (A not transposed, B transposed) is one TMA box of 64 K x 128 rows
// (rows of 128 bytes; BN rows for B); an MN-major operand (A transposed, B not) is boxes of 64 M/N x 64 K, and
// wgmma reads it with its transpose bit set. TMA zero-fills out-of-range elements, so ragged m, n, k
// need no special code; the epilogue's stores are bounds-checked. Needs 16-byte aligned base pointers,
// leading dimensions and batch strides (TMA's own rule), checked by wgmma_supported().
#include <cuda.h>
#include <cuda_bf16.h>
#include <cuda_runtime.h>
#include <cudaTypedefs.h>

#include <algorithm>
#include <cstdlib>
#include <mutex>
#include <string>

#include "kernels/cuda/gemm_internal.h"
#include "kernels/cuda/runtime.h"

namespace vigt::cuda::detail {
namespace {

constexpr int kBm = 128, kBk = 64, kConsumerThreads = 256, kThreads = kConsumerThreads + 32;
constexpr int kATileBytes = kBm * kBk * 2;  // 16 KiB: the A tile of one stage
// The block's N extent, 128 or 256 (chosen per shape by pick_bn): stage layout and depth follow from it.
template <int BN, int Stages>
struct Tile {
  static constexpr int b_bytes = BN * kBk * 2;
  static constexpr int stage_bytes = kATileBytes + b_bytes;
  static constexpr int stages = Stages;  // 5 (128 wide) and 4 (256 wide): as deep as 227 KiB of shared memory allows
  static constexpr int smem_bytes = stages * stage_bytes + 1024 /* 1024-byte alignment of the swizzle atoms */ + 256;
  static constexpr int blocks_per_sm = smem_bytes * 2 + 2048 <= 232448 ? 2 : 1;  // 227 KiB a block at most, 1 KiB reserved each
  static_assert(stages * stage_bytes >= kBm * (BN + 4) * 4, "the staged epilogue reuses the stages");
};

__device__ __forceinline__ uint32_t smem_u32(const void* p) { return uint32_t(__cvta_generic_to_shared(p)); }

__device__ __forceinline__ void mbar_init(uint32_t bar, uint32_t count) {
  asm volatile("mbarrier.init.shared::cta.b64 [%0], %1;\n" ::"r"(bar), "r"(count));
}
__device__ __forceinline__ void mbar_expect_tx(uint32_t bar, uint32_t bytes) {
  asm volatile("mbarrier.arrive.expect_tx.shared::cta.b64 _, [%0], %1;\n" ::"r"(bar), "r"(bytes) : "memory");
}
__device__ __forceinline__ void mbar_arrive(uint32_t bar) {
  asm volatile("mbarrier.arrive.shared::cta.b64 _, [%0];\n" ::"r"(bar) : "memory");
}
__device__ __forceinline__ void mbar_wait(uint32_t bar, uint32_t parity) {
  uint32_t done;
  do {
    asm volatile(
        "{\n.reg .pred p;\nmbarrier.try_wait.parity.shared::cta.b64 p, [%1], %2;\nselp.u32 %0, 1, 0, p;\n}\n"
        : "=r"(done)
        : "r"(bar), "r"(parity)
        : "memory");
  } while (!done);
}

// 3D tile copy global -> shared (coordinates innermost first), completion counted on `bar`.
__device__ __forceinline__ void tma_load(uint32_t dst, const CUtensorMap* map, uint32_t bar, int c0, int c1, int c2) {
  asm volatile(
      "cp.async.bulk.tensor.3d.shared::cluster.global.tile.mbarrier::complete_tx::bytes [%0], [%1, {%2, %3, %4}], [%5];\n" ::"r"(dst),
      "l"(reinterpret_cast<uint64_t>(map)), "r"(c0), "r"(c1), "r"(c2), "r"(bar)
      : "memory");
}

// wgmma shared-memory matrix descriptor, 128-byte swizzle. lbo/sbo in bytes (see the layout notes above).
__device__ __forceinline__ uint64_t make_desc(uint32_t addr, uint32_t lbo, uint32_t sbo) {
  uint64_t d = 0;
  d |= uint64_t((addr & 0x3FFFF) >> 4);
  d |= uint64_t((lbo >> 4) & 0x3FFF) << 16;
  d |= uint64_t((sbo >> 4) & 0x3FFF) << 32;
  d |= uint64_t(1) << 62;  // swizzle mode 1: 128 B
  return d;
}

__device__ __forceinline__ void wgmma_fence() { asm volatile("wgmma.fence.sync.aligned;\n" ::: "memory"); }
__device__ __forceinline__ void wgmma_commit() { asm volatile("wgmma.commit_group.sync.aligned;\n" ::: "memory"); }
template <int N>
__device__ __forceinline__ void wgmma_wait() {
  asm volatile("wgmma.wait_group.sync.aligned %0;\n" ::"n"(N) : "memory");
}
__device__ __forceinline__ void fence_operand(float& r) { asm volatile("" : "+f"(r)::"memory"); }

// d += A(64x16, desc_a) * B(16xN, desc_b); TnspA/TnspB = 1: that operand is MN-major in shared memory.
template <int TnspA, int TnspB>
__device__ __forceinline__ void wgmma_m64n128k16(float (&d)[64], uint64_t desc_a, uint64_t desc_b, int scale_d) {
  asm volatile(
      "{\n"
      ".reg .pred p;\n"
      "setp.ne.b32 p, %66, 0;\n"
      "wgmma.mma_async.sync.aligned.m64n128k16.f32.bf16.bf16 "
      "{%0, %1, %2, %3, %4, %5, %6, %7, %8, %9, %10, %11, %12, %13, %14, %15, %16, %17, %18, %19, %20, %21, %22, %23, %24, %25, %26, %27, %28, %29, %30, %31, %32, %33, %34, %35, %36, %37, %38, %39, %40, %41, %42, %43, %44, %45, %46, %47, %48, %49, %50, %51, %52, %53, %54, %55, %56, %57, %58, %59, %60, %61, %62, %63}, "
      "%64, %65, p, 1, 1, %67, %68;\n"
      "}\n"
      : "+f"(d[0]), "+f"(d[1]), "+f"(d[2]), "+f"(d[3]), "+f"(d[4]), "+f"(d[5]), "+f"(d[6]), "+f"(d[7]), "+f"(d[8]), "+f"(d[9]), "+f"(d[10]), "+f"(d[11]), "+f"(d[12]), "+f"(d[13]), "+f"(d[14]), "+f"(d[15]), "+f"(d[16]), "+f"(d[17]), "+f"(d[18]), "+f"(d[19]), "+f"(d[20]), "+f"(d[21]), "+f"(d[22]), "+f"(d[23]), "+f"(d[24]), "+f"(d[25]), "+f"(d[26]), "+f"(d[27]), "+f"(d[28]), "+f"(d[29]), "+f"(d[30]), "+f"(d[31]), "+f"(d[32]), "+f"(d[33]), "+f"(d[34]), "+f"(d[35]), "+f"(d[36]), "+f"(d[37]), "+f"(d[38]), "+f"(d[39]), "+f"(d[40]), "+f"(d[41]), "+f"(d[42]), "+f"(d[43]), "+f"(d[44]), "+f"(d[45]), "+f"(d[46]), "+f"(d[47]), "+f"(d[48]), "+f"(d[49]), "+f"(d[50]), "+f"(d[51]), "+f"(d[52]), "+f"(d[53]), "+f"(d[54]), "+f"(d[55]), "+f"(d[56]), "+f"(d[57]), "+f"(d[58]), "+f"(d[59]), "+f"(d[60]), "+f"(d[61]), "+f"(d[62]), "+f"(d[63])
      : "l"(desc_a), "l"(desc_b), "r"(scale_d), "n"(TnspA), "n"(TnspB));
}

template <int TnspA, int TnspB>
__device__ __forceinline__ void wgmma_m64n256k16(float (&d)[128], uint64_t desc_a, uint64_t desc_b, int scale_d) {
  asm volatile(
      "{\n"
      ".reg .pred p;\n"
      "setp.ne.b32 p, %130, 0;\n"
      "wgmma.mma_async.sync.aligned.m64n256k16.f32.bf16.bf16 "
      "{%0, %1, %2, %3, %4, %5, %6, %7, %8, %9, %10, %11, %12, %13, %14, %15, %16, %17, %18, %19, %20, %21, %22, %23, %24, %25, %26, %27, %28, %29, %30, %31, %32, %33, %34, %35, %36, %37, %38, %39, %40, %41, %42, %43, %44, %45, %46, %47, %48, %49, %50, %51, %52, %53, %54, %55, %56, %57, %58, %59, %60, %61, %62, %63, %64, %65, %66, %67, %68, %69, %70, %71, %72, %73, %74, %75, %76, %77, %78, %79, %80, %81, %82, %83, %84, %85, %86, %87, %88, %89, %90, %91, %92, %93, %94, %95, %96, %97, %98, %99, %100, %101, %102, %103, %104, %105, %106, %107, %108, %109, %110, %111, %112, %113, %114, %115, %116, %117, %118, %119, %120, %121, %122, %123, %124, %125, %126, %127}, "
      "%128, %129, p, 1, 1, %131, %132;\n"
      "}\n"
      : "+f"(d[0]), "+f"(d[1]), "+f"(d[2]), "+f"(d[3]), "+f"(d[4]), "+f"(d[5]), "+f"(d[6]), "+f"(d[7]), "+f"(d[8]), "+f"(d[9]), "+f"(d[10]), "+f"(d[11]), "+f"(d[12]), "+f"(d[13]), "+f"(d[14]), "+f"(d[15]), "+f"(d[16]), "+f"(d[17]), "+f"(d[18]), "+f"(d[19]), "+f"(d[20]), "+f"(d[21]), "+f"(d[22]), "+f"(d[23]), "+f"(d[24]), "+f"(d[25]), "+f"(d[26]), "+f"(d[27]), "+f"(d[28]), "+f"(d[29]), "+f"(d[30]), "+f"(d[31]), "+f"(d[32]), "+f"(d[33]), "+f"(d[34]), "+f"(d[35]), "+f"(d[36]), "+f"(d[37]), "+f"(d[38]), "+f"(d[39]), "+f"(d[40]), "+f"(d[41]), "+f"(d[42]), "+f"(d[43]), "+f"(d[44]), "+f"(d[45]), "+f"(d[46]), "+f"(d[47]), "+f"(d[48]), "+f"(d[49]), "+f"(d[50]), "+f"(d[51]), "+f"(d[52]), "+f"(d[53]), "+f"(d[54]), "+f"(d[55]), "+f"(d[56]), "+f"(d[57]), "+f"(d[58]), "+f"(d[59]), "+f"(d[60]), "+f"(d[61]), "+f"(d[62]), "+f"(d[63]), "+f"(d[64]), "+f"(d[65]), "+f"(d[66]), "+f"(d[67]), "+f"(d[68]), "+f"(d[69]), "+f"(d[70]), "+f"(d[71]), "+f"(d[72]), "+f"(d[73]), "+f"(d[74]), "+f"(d[75]), "+f"(d[76]), "+f"(d[77]), "+f"(d[78]), "+f"(d[79]), "+f"(d[80]), "+f"(d[81]), "+f"(d[82]), "+f"(d[83]), "+f"(d[84]), "+f"(d[85]), "+f"(d[86]), "+f"(d[87]), "+f"(d[88]), "+f"(d[89]), "+f"(d[90]), "+f"(d[91]), "+f"(d[92]), "+f"(d[93]), "+f"(d[94]), "+f"(d[95]), "+f"(d[96]), "+f"(d[97]), "+f"(d[98]), "+f"(d[99]), "+f"(d[100]), "+f"(d[101]), "+f"(d[102]), "+f"(d[103]), "+f"(d[104]), "+f"(d[105]), "+f"(d[106]), "+f"(d[107]), "+f"(d[108]), "+f"(d[109]), "+f"(d[110]), "+f"(d[111]), "+f"(d[112]), "+f"(d[113]), "+f"(d[114]), "+f"(d[115]), "+f"(d[116]), "+f"(d[117]), "+f"(d[118]), "+f"(d[119]), "+f"(d[120]), "+f"(d[121]), "+f"(d[122]), "+f"(d[123]), "+f"(d[124]), "+f"(d[125]), "+f"(d[126]), "+f"(d[127])
      : "l"(desc_a), "l"(desc_b), "r"(scale_d), "n"(TnspA), "n"(TnspB));
}

// C = epilogue(op(A) op(B)) for one 128 x BN tile per block. map_a/map_b: 3D tensor maps (innermost the
// contiguous dimension, then the other matrix dimension, then batch) over A and B, boxes as described
// at the top. Grid (ceil(n/BN), ceil(m/128), batch), 288 threads, Tile<BN, Stages>::smem_bytes dynamic shared memory.
template <int BN, int Stages, bool Staged, int TransA, int TransB>
__global__ void __launch_bounds__(kThreads, Tile<BN, Stages>::blocks_per_sm)
    gemm_wgmma_kernel(const __grid_constant__ CUtensorMap map_a, const __grid_constant__ CUtensorMap map_b, int k,
                      int a_batched, int b_batched, Epilogue e) {
#if defined(__CUDA_ARCH__) && defined(__CUDA_ARCH_FEAT_SM90_ALL)
  using T = Tile<BN, Stages>;
  constexpr int kStages = T::stages, kStageBytes = T::stage_bytes;
  extern __shared__ __align__(1024) char smem_raw[];
  const uint32_t raw = smem_u32(smem_raw);
  const uint32_t base = (raw + 1023) & ~1023u;  // swizzle atoms start on 1024-byte boundaries
  const uint32_t bars = base + kStages * kStageBytes;
  auto full = [&](int s) { return bars + 8 * s; };
  auto empty = [&](int s) { return bars + 8 * (kStages + s); };
  const int wg = threadIdx.x / 128, tid = threadIdx.x;
  const int m0 = blockIdx.y * kBm, n0 = blockIdx.x * BN, bt = blockIdx.z;
  const int kt_count = (k + kBk - 1) / kBk;

  if (tid == 0) {
    for (int s = 0; s < kStages; ++s) {
      mbar_init(full(s), 1);
      mbar_init(empty(s), 8);
    }
    asm volatile("fence.mbarrier_init.release.cluster;\n" ::: "memory");
    asm volatile("fence.proxy.async.shared::cta;\n" ::: "memory");
  }
  __syncthreads();

  if (tid >= kConsumerThreads) {  // the producer warp
    if (tid == kConsumerThreads) {
      asm volatile("prefetch.tensormap [%0];\n" ::"l"(reinterpret_cast<uint64_t>(&map_a)) : "memory");
      asm volatile("prefetch.tensormap [%0];\n" ::"l"(reinterpret_cast<uint64_t>(&map_b)) : "memory");
      const int ba = a_batched ? bt : 0, bb = b_batched ? bt : 0;
      for (int kt = 0; kt < kt_count; ++kt) {
        const int s = kt % kStages;
        if (kt >= kStages) mbar_wait(empty(s), ((kt / kStages) - 1) & 1);
        mbar_expect_tx(full(s), kStageBytes);
        const uint32_t sa = base + s * kStageBytes, sb = sa + kATileBytes;
        const int k0 = kt * kBk;
        if (TransA) {
          tma_load(sa, &map_a, full(s), m0, k0, ba);
          tma_load(sa + 8192, &map_a, full(s), m0 + 64, k0, ba);
        } else {
          tma_load(sa, &map_a, full(s), k0, m0, ba);
        }
        if (TransB) {
          tma_load(sb, &map_b, full(s), k0, n0, bb);
        } else {
#pragma unroll
          for (int j = 0; j < BN / 64; ++j) tma_load(sb + j * 8192, &map_b, full(s), n0 + 64 * j, k0, bb);
        }
      }
    }
    return;
  }

  const int c = wg;  // consumer: rows c*64 .. c*64+63 of the tile
  const int warp = (tid / 32) % 4, lane = tid % 32;
  float d[BN / 2];
#pragma unroll
  for (int i = 0; i < BN / 2; ++i) d[i] = 0.0f;
  for (int kt = 0; kt < kt_count; ++kt) {
    const int s = kt % kStages;
    mbar_wait(full(s), (kt / kStages) & 1);
    const uint32_t sa = base + s * kStageBytes, sb = sa + kATileBytes;
    wgmma_fence();
#pragma unroll
    for (int kk = 0; kk < kBk / 16; ++kk) {
      // K-major: the 16-wide K slice starts 32 bytes further inside each 128-byte row (the hardware applies
      // the swizzle to the final address); MN-major: 16 rows of 128 bytes further.
      // MN-major: 64-element chunks of M/N (one TMA box each) lie 8 KiB apart (LBO), 8-row groups of K 1 KiB (SBO).
      const uint64_t da = TransA ? make_desc(sa + c * 8192 + kk * 2048, 8192, 1024) : make_desc(sa + c * 8192 + kk * 32, 16, 1024);
      const uint64_t db = TransB ? make_desc(sb + kk * 32, 16, 1024) : make_desc(sb + kk * 2048, 8192, 1024);
      if constexpr (BN == 128)
        wgmma_m64n128k16<TransA, TransB ? 0 : 1>(d, da, db, 1);  // B stored n x k is K-major
      else
        wgmma_m64n256k16<TransA, TransB ? 0 : 1>(d, da, db, 1);
    }
    wgmma_commit();
    wgmma_wait<1>();  // the previous stage's products are done: its shared memory may be refilled
    if (kt > 0 && lane == 0) mbar_arrive(empty((kt - 1) % kStages));
  }
  wgmma_wait<0>();
#pragma unroll
  for (int i = 0; i < BN / 2; ++i) fence_operand(d[i]);

  const int g = lane >> 2, t = lane & 3;
  if constexpr (!Staged) {
    const int row = m0 + c * 64 + warp * 16 + g;
#pragma unroll
    for (int j = 0; j < BN / 8; ++j) {
      const int col = n0 + j * 8 + 2 * t;
      epilogue_store2(e, bt, row, col, d[4 * j], d[4 * j + 1]);
      epilogue_store2(e, bt, row + 8, col, d[4 * j + 2], d[4 * j + 3]);
    }
  } else {
    // Staged epilogue (the default; VIGT_WGMMA_STAGED=0 keeps the unrolled one above for 128-wide tiles): the
    // register tile goes to shared memory with one store per pair, then a rolled loop applies the epilogue
    // with coalesced stores. Unrolled per-pair epilogues made the BN=256 kernel's code so long that ncu
    // showed 77 % of its stalls waiting for instruction fetch; for 128-wide tiles the staged one measured
    // 14-16 % faster at the ViT's K = 1024 shapes, 21 % at 1024^3, 5 % at K = 4096 (bench/NOTES.md, CUDA GEMM).
    constexpr int ld = BN + 4;  // +4 floats: the 8 rows of a fragment store hit different banks
    float* stage = reinterpret_cast<float*>(smem_raw + (base - raw));
    asm volatile("bar.sync 1, 256;\n" ::: "memory");  // both consumer warpgroups are done reading the stages
    const int r0 = c * 64 + warp * 16 + g;
#pragma unroll
    for (int j = 0; j < BN / 8; ++j) {
      *reinterpret_cast<float2*>(&stage[r0 * ld + j * 8 + 2 * t]) = make_float2(d[4 * j], d[4 * j + 1]);
      *reinterpret_cast<float2*>(&stage[(r0 + 8) * ld + j * 8 + 2 * t]) = make_float2(d[4 * j + 2], d[4 * j + 3]);
    }
    asm volatile("bar.sync 1, 256;\n" ::: "memory");
#pragma unroll 1
    for (int idx = tid; idx < kBm * (BN / 2); idx += kConsumerThreads) {
      const int r = idx / (BN / 2), cc = (idx % (BN / 2)) * 2;
      const float2 v = *reinterpret_cast<const float2*>(&stage[r * ld + cc]);
      epilogue_store2(e, bt, m0 + r, n0 + cc, v.x, v.y);
    }
  }
#else
  __trap();  // built for sm_90a only (kernels/cuda/CMakeLists.txt); wgmma_supported() keeps other devices out
#endif
}

PFN_cuTensorMapEncodeTiled_v12000 encode_tiled() {
  static PFN_cuTensorMapEncodeTiled_v12000 fn = [] {
    void* p = nullptr;
    cudaDriverEntryPointQueryResult q{};
    VIGT_CUDA_CHECK(cudaGetDriverEntryPointByVersion("cuTensorMapEncodeTiled", &p, 12000, cudaEnableDefault, &q));
    if (q != cudaDriverEntryPointSuccess || p == nullptr)
      throw CudaError("cuda::gemm (kernels/cuda/gemm_wgmma_sm90a.cu): the driver has no cuTensorMapEncodeTiled");
    return reinterpret_cast<PFN_cuTensorMapEncodeTiled_v12000>(p);
  }();
  return fn;
}

// Tensor map over a bf16 operand stored row-major as `outer` rows of `inner` elements (row stride ld),
// `batch` matrices `stride` elements apart; box of box_inner x box_outer.
CUtensorMap encode_map(const void* ptr, int64_t inner, int64_t outer, int64_t ld, int64_t batch, int64_t stride,
                       uint32_t box_inner, uint32_t box_outer) {
  CUtensorMap map;
  const cuuint64_t dims[3] = {cuuint64_t(inner), cuuint64_t(outer), cuuint64_t(batch)};
  const cuuint64_t strides[2] = {cuuint64_t(ld) * 2, cuuint64_t(batch > 1 ? stride : ld * outer) * 2};
  const cuuint32_t box[3] = {box_inner, box_outer, 1};
  const cuuint32_t estr[3] = {1, 1, 1};
  const CUresult r = encode_tiled()(&map, CU_TENSOR_MAP_DATA_TYPE_BFLOAT16, 3, const_cast<void*>(ptr), dims, strides, box, estr,
                                    CU_TENSOR_MAP_INTERLEAVE_NONE, CU_TENSOR_MAP_SWIZZLE_128B,
                                    CU_TENSOR_MAP_L2_PROMOTION_L2_256B, CU_TENSOR_MAP_FLOAT_OOB_FILL_NONE);
  if (r != CUDA_SUCCESS)
    throw CudaError("cuda::gemm (kernels/cuda/gemm_wgmma_sm90a.cu): cuTensorMapEncodeTiled failed with " + std::to_string(int(r)));
  return map;
}

// The driver call that encodes a map costs microseconds of host time, as much as a small product on the
// GPU; training reuses the same buffers (caching allocator), so recent maps are kept, keyed by every input.
struct MapKey {
  const void* ptr;
  int64_t inner, outer, ld, batch, stride;
  uint32_t box_inner, box_outer;
  bool operator==(const MapKey& o) const {
    return ptr == o.ptr && inner == o.inner && outer == o.outer && ld == o.ld && batch == o.batch && stride == o.stride &&
           box_inner == o.box_inner && box_outer == o.box_outer;
  }
};
CUtensorMap make_map(const void* ptr, int64_t inner, int64_t outer, int64_t ld, int64_t batch, int64_t stride,
                     uint32_t box_inner, uint32_t box_outer) {
  constexpr int kEntries = 64;
  static std::mutex mutex;
  static MapKey keys[kEntries];
  static CUtensorMap maps[kEntries];
  static int used = 0, next = 0;
  const MapKey key{ptr, inner, outer, ld, batch, batch > 1 ? stride : 0, box_inner, box_outer};
  std::lock_guard<std::mutex> lock(mutex);
  for (int i = 0; i < used; ++i)
    if (keys[i] == key) return maps[i];
  const CUtensorMap map = encode_map(ptr, inner, outer, ld, batch, stride, box_inner, box_outer);
  keys[next] = key;
  maps[next] = map;
  next = (next + 1) % kEntries;
  used = used < kEntries ? used + 1 : used;
  return map;
}

template <int BN, int Stages, bool Staged, int TransA, int TransB>
void launch_typed(const GemmParams& p, cudaStream_t s) {
  auto kernel = gemm_wgmma_kernel<BN, Stages, Staged, TransA, TransB>;
  constexpr int smem = Tile<BN, Stages>::smem_bytes;
  static bool configured = [&] {
    VIGT_CUDA_CHECK(cudaFuncSetAttribute(kernel, cudaFuncAttributeMaxDynamicSharedMemorySize, smem));
    return true;
  }();
  (void)configured;
  // A batch stride of 0 broadcasts one matrix: the map then holds one matrix and the kernel reads index 0.
  const bool ab = p.batch > 1 && p.stride_a != 0, bb = p.batch > 1 && p.stride_b != 0;
  const CUtensorMap ma = TransA ? make_map(p.a, p.m, p.k, p.lda, ab ? p.batch : 1, p.stride_a, 64, 64)
                                : make_map(p.a, p.k, p.m, p.lda, ab ? p.batch : 1, p.stride_a, 64, 128);
  const CUtensorMap mb = TransB ? make_map(p.b, p.k, p.n, p.ldb, bb ? p.batch : 1, p.stride_b, 64, BN)
                                : make_map(p.b, p.n, p.k, p.ldb, bb ? p.batch : 1, p.stride_b, 64, 64);
  const dim3 grid(unsigned((p.n + BN - 1) / BN), unsigned((p.m + kBm - 1) / kBm), unsigned(p.batch));
  kernel<<<grid, kThreads, smem, s>>>(ma, mb, int(p.k), ab ? 1 : 0, bb ? 1 : 0, make_epilogue(p));
}

struct DeviceInfo {
  bool is90 = false;  // compute capability 9.0 (sm_90a code runs on nothing else)
  int sms = 132;
  int forced_bn = 0;    // VIGT_WGMMA_BN=128|256 pins the tile width (for benchmarking the choice)
  bool staged = true;   // VIGT_WGMMA_STAGED=0: the unrolled per-pair epilogue for 128-wide tiles (the first version)
  int forced_stages = 0;  // VIGT_WGMMA_STAGES=3|5 pins the ring depth of 128-wide staged tiles (see pick_stages)
};
const DeviceInfo& device_info() {
  static const DeviceInfo info = [] {
    DeviceInfo d;
    int dev = 0, major = 0, minor = 0;
    if (cudaGetDevice(&dev) != cudaSuccess || cudaDeviceGetAttribute(&major, cudaDevAttrComputeCapabilityMajor, dev) != cudaSuccess ||
        cudaDeviceGetAttribute(&minor, cudaDevAttrComputeCapabilityMinor, dev) != cudaSuccess ||
        cudaDeviceGetAttribute(&d.sms, cudaDevAttrMultiProcessorCount, dev) != cudaSuccess) {
      cudaGetLastError();
      return d;
    }
    d.is90 = major == 9 && minor == 0;
    if (const char* env = std::getenv("VIGT_WGMMA_BN")) d.forced_bn = std::atoi(env);
    if (const char* env = std::getenv("VIGT_WGMMA_STAGED")) d.staged = std::atoi(env) != 0;
    if (const char* env = std::getenv("VIGT_WGMMA_STAGES")) d.forced_stages = std::atoi(env);
    return d;
  }();
  return info;
}
bool device_is_sm90() { return device_info().is90; }

// 128 x 256 tiles move 25 % fewer L2 bytes per flop than 128 x 128 ones and come in half as many, but
// measured slower on the H100 (bench/NOTES.md, CUDA GEMM): 128 unless VIGT_WGMMA_BN pins 256.
int pick_bn(const GemmParams& p) {
  (void)p;
  const DeviceInfo& d = device_info();
  return d.forced_bn == 256 ? 256 : 128;
}

template <int BN, int Stages, bool Staged>
void launch_bn(const GemmParams& p, cudaStream_t s) {
  const int layout = (p.trans_a ? 2 : 0) + (p.trans_b ? 1 : 0);
  switch (layout) {
    case 0: launch_typed<BN, Stages, Staged, 0, 0>(p, s); break;
    case 1: launch_typed<BN, Stages, Staged, 0, 1>(p, s); break;
    case 2: launch_typed<BN, Stages, Staged, 1, 0>(p, s); break;
    default: launch_typed<BN, Stages, Staged, 1, 1>(p, s); break;
  }
}

}  // namespace

bool wgmma_supported(const GemmParams& p) {
#ifdef VIGT_GEMM_SM90A_OBJECT
  // TMA: 16-byte aligned base and strides; the grid's z dimension carries the batch.
  return device_is_sm90() && p.a_type == DType::bf16 && aligned16(p.a) && aligned16(p.b) && p.lda % 8 == 0 &&
         p.ldb % 8 == 0 && p.stride_a % 8 == 0 && p.stride_b % 8 == 0 && p.batch <= 65535 && p.k > 0;
#else
  (void)p;  // built without kernels/cuda/gemm.cmake's sm_90a rule: the kernel would only trap
  return false;
#endif
}

// 128-wide tiles: 5 stages and one block an SM, or 3 stages and two. Two blocks hide one's prologue and
// epilogue behind the other's main loop, which pays when there are more tiles than SMs (measured on an
// H100, bench/NOTES.md session 18: 1878x4096x1024 54.5 -> 42.9 us, the decoder's 300K x 32 x 32
// 135 -> 76 us); with one wave or less (1878x1024x4096: 120 tiles) the second block has nothing to do
// and the shallower ring costs (32.4 -> 42.6 us), so those keep 5.
int pick_stages(const GemmParams& p) {
  const DeviceInfo& d = device_info();
  if (d.forced_stages == 3 || d.forced_stages == 5) return d.forced_stages;
  const int64_t tiles = ((p.m + kBm - 1) / kBm) * ((p.n + 127) / 128) * std::max<int64_t>(p.batch, 1);
  return tiles > d.sms ? 3 : 5;
}

void launch_wgmma(const GemmParams& p, cudaStream_t s) {
  if (pick_bn(p) == 256)
    launch_bn<256, 4, true>(p, s);
  else if (!device_info().staged)
    launch_bn<128, 5, false>(p, s);
  else if (pick_stages(p) == 3)
    launch_bn<128, 3, true>(p, s);
  else
    launch_bn<128, 5, true>(p, s);
}

}  // namespace vigt::cuda::detail
