// CUDA GEMM: argument checks, variant dispatch, the CUDA-core rungs of the teaching ladder (naive,
// shared-memory tiled, register tiled) and the optional cuBLAS backend. The tensor-core rungs live in
// gemm_mma.cu (mma.sync) and gemm_wgmma_sm90a.cu (wgmma + TMA).
#include "kernels/cuda/gemm.h"

#include <cuda_bf16.h>
#include <cuda_runtime.h>

#include <algorithm>
#include <stdexcept>
#include <string>

#include "kernels/cuda/gemm_internal.h"
#include "kernels/cuda/runtime.h"
#include "kernels/cuda/workspace.h"

#ifdef VIGT_HAVE_CUBLAS
#include <cublas_v2.h>
#endif

namespace vigt::cuda {
namespace detail {

Epilogue make_epilogue(const GemmParams& p) {
  Epilogue e{};
  e.c = p.c;
  e.ldc = p.ldc;
  e.stride_c = p.stride_c;
  e.residual = p.residual;
  e.ld_residual = p.ld_residual;
  e.stride_residual = p.stride_residual;
  e.bias = p.bias;
  e.alpha = p.alpha;
  e.beta = p.beta;
  e.m = int(p.m);
  e.n = int(p.n);
  e.c_bf16 = p.c_type == DType::bf16;
  e.bias_bf16 = p.bias_type == DType::bf16;
  e.has_bias = p.epilogue == GemmEpilogue::bias || p.epilogue == GemmEpilogue::bias_gelu ||
               p.epilogue == GemmEpilogue::bias_residual;
  e.has_gelu = p.epilogue == GemmEpilogue::bias_gelu;
  e.has_residual = p.epilogue == GemmEpilogue::residual || p.epilogue == GemmEpilogue::bias_residual;
  return e;
}

namespace {

// Sizes and strides of A and B for the CUDA-core kernels (elements).
struct Operands {
  int m, n, k;
  int64_t lda, ldb, stride_a, stride_b, batch;
  bool trans_a, trans_b;
};

// op(A)[i,kk] and op(B)[kk,j] of batch entry b, without bounds checks.
template <typename T>
__device__ __forceinline__ float a_at(const T* a, const Operands& o, int i, int kk) {
  return load_f(a, o.trans_a ? int64_t(kk) * o.lda + i : int64_t(i) * o.lda + kk);
}
template <typename T>
__device__ __forceinline__ float b_at(const T* b, const Operands& o, int kk, int j) {
  return load_f(b, o.trans_b ? int64_t(j) * o.ldb + kk : int64_t(kk) * o.ldb + j);
}

// naive: a: op(A) m x k, b: op(B) k x n (layouts per o.trans_*), one thread per C element, block 16x16,
// grid (ceil(n/16), ceil(m/16), min(batch, 65535)); f32 FMA over K in index order.
template <typename T>
__global__ void gemm_naive_kernel(const T* __restrict__ a, const T* __restrict__ b, Operands o, Epilogue e) {
  const int i = blockIdx.y * 16 + threadIdx.y, j = blockIdx.x * 16 + threadIdx.x;
  if (i >= o.m || j >= o.n) return;
  for (int64_t bt = blockIdx.z; bt < o.batch; bt += gridDim.z) {
    const T* ab = a + bt * o.stride_a;
    const T* bb = b + bt * o.stride_b;
    float acc = 0.0f;
    for (int kk = 0; kk < o.k; ++kk) acc = fmaf(a_at(ab, o, i, kk), b_at(bb, o, kk, j), acc);
    epilogue_store(e, bt, i, j, acc);
  }
}

// smem_tiled: as naive, but 32x32 tiles of op(A) and op(B) staged in shared memory (each global element
// read once per tile instead of once per output). Block 32x32 threads, one output each; grid as naive
// with 32-wide tiles. The tile loads swap thread roles for transposed operands so that consecutive
// threads read consecutive addresses; +1 padding keeps the column reads free of bank conflicts.
template <typename T>
__global__ void gemm_smem_tiled_kernel(const T* __restrict__ a, const T* __restrict__ b, Operands o, Epilogue e) {
  __shared__ float as[32][33], bs[32][33];
  const int tx = threadIdx.x, ty = threadIdx.y;
  const int i0 = blockIdx.y * 32, j0 = blockIdx.x * 32;
  for (int64_t bt = blockIdx.z; bt < o.batch; bt += gridDim.z) {
    const T* ab = a + bt * o.stride_a;
    const T* bb = b + bt * o.stride_b;
    float acc = 0.0f;
    for (int k0 = 0; k0 < o.k; k0 += 32) {
      // as[row][kk] = op(A)[i0+row, k0+kk]; bs[kk][col] = op(B)[k0+kk, j0+col]
      {
        const int row = o.trans_a ? tx : ty, kk = o.trans_a ? ty : tx;
        as[row][kk] = (i0 + row < o.m && k0 + kk < o.k) ? a_at(ab, o, i0 + row, k0 + kk) : 0.0f;
        const int col = o.trans_b ? ty : tx, kb = o.trans_b ? tx : ty;
        bs[kb][col] = (j0 + col < o.n && k0 + kb < o.k) ? b_at(bb, o, k0 + kb, j0 + col) : 0.0f;
      }
      __syncthreads();
#pragma unroll
      for (int kk = 0; kk < 32; ++kk) acc = fmaf(as[ty][kk], bs[kk][tx], acc);
      __syncthreads();
    }
    epilogue_store(e, bt, i0 + ty, j0 + tx, acc);
  }
}

// register_tiled: block tile 128x128, K step 16, 256 threads each owning an 8x8 register tile made of
// rows {ty*4+r, 64+ty*4+r} and columns {tx*4+c, 64+tx*4+c} (r, c < 4), so the 16-byte shared-memory
// reads of a warp hit 2 distinct addresses per operand (broadcast) instead of 8-way conflicts.
// as is stored k-major (as[kk][row]) so one float4 read feeds 4 rows; rows padded to 132 floats.
// Grid (ceil(n/128), ceil(m/128), min(batch, 65535)).
constexpr int kRtBm = 128, kRtBn = 128, kRtBk = 16, kRtPad = 4;
template <typename T>
__global__ void __launch_bounds__(256) gemm_register_tiled_kernel(const T* __restrict__ a, const T* __restrict__ b,
                                                                  Operands o, Epilogue e) {
  __shared__ __align__(16) float as[kRtBk][kRtBm + kRtPad];
  __shared__ __align__(16) float bs[kRtBk][kRtBn + kRtPad];
  const int t = threadIdx.x, tx = t % 16, ty = t / 16;
  const int i0 = blockIdx.y * kRtBm, j0 = blockIdx.x * kRtBn;
  for (int64_t bt = blockIdx.z; bt < o.batch; bt += gridDim.z) {
    const T* ab = a + bt * o.stride_a;
    const T* bb = b + bt * o.stride_b;
    float acc[8][8] = {};
    for (int k0 = 0; k0 < o.k; k0 += kRtBk) {
#pragma unroll
      for (int r = 0; r < 8; ++r) {
        const int l = t + 256 * r;
        // Consecutive threads walk the operand's contiguous dimension.
        const int ar = o.trans_a ? l % kRtBm : l / kRtBk, ak = o.trans_a ? l / kRtBm : l % kRtBk;
        as[ak][ar] = (i0 + ar < o.m && k0 + ak < o.k) ? a_at(ab, o, i0 + ar, k0 + ak) : 0.0f;
        const int bc = o.trans_b ? l / kRtBk : l % kRtBn, bk = o.trans_b ? l % kRtBk : l / kRtBn;
        bs[bk][bc] = (j0 + bc < o.n && k0 + bk < o.k) ? b_at(bb, o, k0 + bk, j0 + bc) : 0.0f;
      }
      __syncthreads();
#pragma unroll
      for (int kk = 0; kk < kRtBk; ++kk) {
        const float4 a0 = *reinterpret_cast<const float4*>(&as[kk][ty * 4]);
        const float4 a1 = *reinterpret_cast<const float4*>(&as[kk][64 + ty * 4]);
        const float4 b0 = *reinterpret_cast<const float4*>(&bs[kk][tx * 4]);
        const float4 b1 = *reinterpret_cast<const float4*>(&bs[kk][64 + tx * 4]);
        const float av[8] = {a0.x, a0.y, a0.z, a0.w, a1.x, a1.y, a1.z, a1.w};
        const float bv[8] = {b0.x, b0.y, b0.z, b0.w, b1.x, b1.y, b1.z, b1.w};
#pragma unroll
        for (int r = 0; r < 8; ++r)
#pragma unroll
          for (int c = 0; c < 8; ++c) acc[r][c] = fmaf(av[r], bv[c], acc[r][c]);
      }
      __syncthreads();
    }
#pragma unroll
    for (int r = 0; r < 8; ++r) {
      const int i = i0 + (r < 4 ? ty * 4 + r : 64 + ty * 4 + r - 4);
#pragma unroll
      for (int c = 0; c < 8; c += 2) {
        const int j = j0 + (c < 4 ? tx * 4 + c : 64 + tx * 4 + c - 4);
        epilogue_store2(e, bt, i, j, acc[r][c], acc[r][c + 1]);
      }
    }
  }
}

Operands make_operands(const GemmParams& p) {
  return Operands{int(p.m), int(p.n), int(p.k), p.lda, p.ldb, p.stride_a, p.stride_b, p.batch, p.trans_a, p.trans_b};
}

template <typename T>
void launch_simt_typed(const GemmParams& p, GemmVariant v, cudaStream_t s) {
  const Operands o = make_operands(p);
  const Epilogue e = make_epilogue(p);
  const T* a = static_cast<const T*>(p.a);
  const T* b = static_cast<const T*>(p.b);
  const unsigned z = unsigned(std::min<int64_t>(p.batch, 65535));
  auto blocks = [&](int tile) { return dim3(unsigned((p.n + tile - 1) / tile), unsigned((p.m + tile - 1) / tile), z); };
  switch (v) {
    case GemmVariant::naive: gemm_naive_kernel<T><<<blocks(16), dim3(16, 16), 0, s>>>(a, b, o, e); break;
    case GemmVariant::smem_tiled: gemm_smem_tiled_kernel<T><<<blocks(32), dim3(32, 32), 0, s>>>(a, b, o, e); break;
    default: gemm_register_tiled_kernel<T><<<blocks(128), 256, 0, s>>>(a, b, o, e); break;
  }
}

}  // namespace

void launch_simt(const GemmParams& p, GemmVariant v, cudaStream_t s) {
  if (p.a_type == DType::bf16)
    launch_simt_typed<__nv_bfloat16>(p, v, s);
  else
    launch_simt_typed<float>(p, v, s);
}

}  // namespace detail

namespace {

[[noreturn]] void bad(const std::string& what) { throw std::invalid_argument("cuda::gemm (kernels/cuda/gemm.cu): " + what); }

void validate(const GemmParams& p) {
  if (p.m < 0 || p.n < 0 || p.k < 0 || p.batch < 0)
    bad("negative size m=" + std::to_string(p.m) + " n=" + std::to_string(p.n) + " k=" + std::to_string(p.k) +
        " batch=" + std::to_string(p.batch));
  if (p.m > INT32_MAX || p.n > INT32_MAX || p.k > INT32_MAX) bad("m, n and k must fit in 32 bits");
  if (p.a_type != p.b_type) bad(std::string("a_type ") + dtype_name(p.a_type) + " != b_type " + dtype_name(p.b_type));
  if (p.a_type != DType::f32 && p.a_type != DType::bf16) bad(std::string("inputs must be f32 or bf16, got ") + dtype_name(p.a_type));
  if (p.c_type != DType::f32 && p.c_type != DType::bf16) bad(std::string("c_type must be f32 or bf16, got ") + dtype_name(p.c_type));
  if (p.bias_type != DType::f32 && p.bias_type != DType::bf16) bad(std::string("bias_type must be f32 or bf16, got ") + dtype_name(p.bias_type));
  const int64_t wa = p.trans_a ? p.m : p.k, wb = p.trans_b ? p.k : p.n;
  if (p.lda < std::max<int64_t>(wa, 1)) bad("lda " + std::to_string(p.lda) + " < stored width " + std::to_string(wa));
  if (p.ldb < std::max<int64_t>(wb, 1)) bad("ldb " + std::to_string(p.ldb) + " < stored width " + std::to_string(wb));
  if (p.ldc < std::max<int64_t>(p.n, 1)) bad("ldc " + std::to_string(p.ldc) + " < n " + std::to_string(p.n));
  const bool empty = p.batch == 0 || p.m == 0 || p.n == 0;
  if (!empty && p.c == nullptr) bad("c is null");
  if (!empty && p.k > 0 && (p.a == nullptr || p.b == nullptr)) bad("a or b is null");
  if (p.batch > 1 && p.stride_c == 0 && !empty) bad("stride_c == 0 with batch > 1 would write the C matrices over each other");
  if (p.stride_a < 0 || p.stride_b < 0 || p.stride_c < 0 || p.stride_residual < 0) bad("negative batch stride");
  if (p.split_k < 0) bad("split_k " + std::to_string(p.split_k) + " < 0 (0: by shape, 1: never, S > 1: S chunks)");
  const bool need_bias = p.epilogue == GemmEpilogue::bias || p.epilogue == GemmEpilogue::bias_gelu ||
                         p.epilogue == GemmEpilogue::bias_residual;
  const bool need_res = p.epilogue == GemmEpilogue::residual || p.epilogue == GemmEpilogue::bias_residual;
  if (need_bias && p.bias == nullptr && !empty) bad("the epilogue needs a bias, but bias is null");
  if (need_res && !empty) {
    if (p.residual == nullptr) bad("the epilogue needs a residual, but residual is null");
    if (p.ld_residual < p.n) bad("ld_residual " + std::to_string(p.ld_residual) + " < n " + std::to_string(p.n));
  }
}

#ifdef VIGT_HAVE_CUBLAS
cublasHandle_t cublas_handle() {
  static thread_local cublasHandle_t h = [] {
    cublasHandle_t x = nullptr;
    if (cublasCreate(&x) != CUBLAS_STATUS_SUCCESS) throw CudaError("cuda::gemm: cublasCreate failed");
    return x;
  }();
  return h;
}

void run_cublas(const GemmParams& p, cudaStream_t s) {
  cublasHandle_t h = cublas_handle();
  if (cublasSetStream(h, s) != CUBLAS_STATUS_SUCCESS) throw CudaError("cuda::gemm: cublasSetStream failed");
  const cudaDataType_t ab = p.a_type == DType::bf16 ? CUDA_R_16BF : CUDA_R_32F;
  const cudaDataType_t ct = p.c_type == DType::bf16 ? CUDA_R_16BF : CUDA_R_32F;
  const cublasComputeType_t comp = p.a_type == DType::f32 && !p.allow_tf32 ? CUBLAS_COMPUTE_32F_PEDANTIC
                                   : p.a_type == DType::f32                ? CUBLAS_COMPUTE_32F_FAST_TF32
                                                                           : CUBLAS_COMPUTE_32F;
  // Row-major C = op(A) op(B) is column-major C^T = op(B)^T op(A)^T: swap the operands.
  const cublasOperation_t ob = p.trans_b ? CUBLAS_OP_T : CUBLAS_OP_N, oa = p.trans_a ? CUBLAS_OP_T : CUBLAS_OP_N;
  const cublasStatus_t st = cublasGemmStridedBatchedEx(
      h, ob, oa, int(p.n), int(p.m), int(p.k), &p.alpha, p.b, ab, int(p.ldb), p.stride_b, p.a, ab, int(p.lda),
      p.stride_a, &p.beta, p.c, ct, int(p.ldc), p.stride_c, int(p.batch), comp, CUBLAS_GEMM_DEFAULT);
  if (st != CUBLAS_STATUS_SUCCESS) throw CudaError("cuda::gemm: cublasGemmStridedBatchedEx failed, status " + std::to_string(int(st)));
}
#endif

}  // namespace

bool gemm_have_cublas() {
#ifdef VIGT_HAVE_CUBLAS
  return true;
#else
  return false;
#endif
}

bool gemm_supports(const GemmParams& p, GemmVariant v) {
  const bool bf16 = p.a_type == DType::bf16;
  switch (v) {
    case GemmVariant::naive:
    case GemmVariant::smem_tiled:
    case GemmVariant::register_tiled:
    case GemmVariant::best: return true;
    case GemmVariant::mma_tf32: return !bf16 && detail::mma_supported(p, false);
    case GemmVariant::mma_bf16: return bf16 && detail::mma_supported(p, true);
    case GemmVariant::wgmma_bf16: return bf16 && detail::wgmma_supported(p);
    case GemmVariant::cublas:
      // cuBLAS takes the plain product only: the fused epilogues are ours.
      return gemm_have_cublas() && p.epilogue == GemmEpilogue::none && p.a_type == p.b_type &&
             (p.c_type == p.a_type || p.c_type == DType::f32);
  }
  return false;
}

GemmVariant gemm_best_variant(const GemmParams& p) {
  if (p.a_type == DType::bf16) {
    if (gemm_supports(p, GemmVariant::wgmma_bf16)) return GemmVariant::wgmma_bf16;
    if (gemm_supports(p, GemmVariant::mma_bf16)) return GemmVariant::mma_bf16;
    return GemmVariant::register_tiled;
  }
  if (p.allow_tf32 && gemm_supports(p, GemmVariant::mma_tf32)) return GemmVariant::mma_tf32;
  return GemmVariant::register_tiled;
}

namespace {

// ---------------------------------------------------------------------------------------------
// Split-K. A product with few output tiles and a long K - a Linear's weight gradient over the decoder's
// 150K points (32 x 32 x 150000), a convolution's over an image (256 x 2304 x 16384) - gives the grid
// one to a few dozen blocks on a 132-SM GPU, each walking the whole K alone. Such a product is run as
// S partial products over consecutive K chunks, launched as one batch (chunk s of A and B is a fixed
// stride further on) into an f32 workspace [S, m, n], then one pass sums the S partials in chunk order
// (deterministic: the same shape always takes the same S) and applies the epilogue. Costs one extra
// write and read of S x m x n floats, small next to the K x (m + n) operands it spreads.
constexpr int64_t kSplitTile = 128;       // output tile of the register-tiled and mma kernels
constexpr int64_t kSplitMinChunk = 1024;  // K per partial product, at least
constexpr int64_t kSplitMaxParts = 64;

int device_sms() {
  static const int sms = [] {
    int dev = 0, n = 0;
    VIGT_CUDA_CHECK(cudaGetDevice(&dev));
    VIGT_CUDA_CHECK(cudaDeviceGetAttribute(&n, cudaDevAttrMultiProcessorCount, dev));
    return std::max(n, 1);
  }();
  return sms;
}

// How many K chunks to split p into (1: no split). Only single products on the default stream (the
// workspace's reuse rule, workspace.h); the teaching rungs below register_tiled run as written.
int64_t split_parts(const GemmParams& p, GemmVariant v, cudaStream_t s) {
  if (p.split_k == 1 || p.batch != 1 || s != nullptr || p.k < 64) return 1;
  if (v == GemmVariant::naive || v == GemmVariant::smem_tiled || v == GemmVariant::cublas) return 1;
  if (p.split_k > 1) return std::min<int64_t>(p.split_k, p.k / 32);
  if (p.k < 2 * kSplitMinChunk) return 1;
  // Only products that leave most of the GPU idle (fewer tiles than half the SMs; a ViT linear's 120
  // tiles already fill it), and into no more chunks than one wave of 2 blocks per SM holds: a second,
  // partly filled wave would cost more than the split gains.
  const int64_t tiles = ((p.m + kSplitTile - 1) / kSplitTile) * ((p.n + kSplitTile - 1) / kSplitTile);
  const int64_t sms = device_sms();
  if (2 * tiles > sms) return 1;
  return std::clamp<int64_t>(std::min(2 * sms / tiles, p.k / kSplitMinChunk), 1, kSplitMaxParts);
}

// c = epilogue(sum over s < parts of partial[s]), partial [parts, m, n] f32. One thread per element of C.
__global__ void split_k_reduce_kernel(const float* __restrict__ partial, int64_t parts, detail::Epilogue e) {
  const int64_t idx = int64_t(blockIdx.x) * blockDim.x + threadIdx.x, mn = int64_t(e.m) * e.n;
  if (idx >= mn) return;
  float acc = 0.0f;
  for (int64_t s = 0; s < parts; ++s) acc += partial[s * mn + idx];
  detail::epilogue_store(e, 0, int(idx / e.n), int(idx % e.n), acc);
}

void run_variant(const GemmParams& p, GemmVariant v, cudaStream_t s);

void gemm_split_k(const GemmParams& p, GemmVariant v, int64_t parts) {
  // Chunks of kc (a multiple of 32 keeps the tensor-core variants' 16-byte alignment of every chunk's
  // first element); the last chunk takes the remainder, as a second launch.
  const int64_t kc = ((p.k + parts - 1) / parts + 31) / 32 * 32;
  const int64_t full = p.k / kc, rest = p.k - full * kc, total = full + (rest > 0 ? 1 : 0);
  const size_t elem = p.a_type == DType::bf16 ? 2 : 4;
  const int64_t mn = p.m * p.n;
  const size_t bytes = sizeof(float) * size_t(total * mn);
  float* ws = static_cast<float*>(workspace_allocate(bytes));
  GemmParams q = p;
  q.alpha = 1.0f, q.beta = 0.0f, q.epilogue = GemmEpilogue::none, q.c_type = DType::f32, q.split_k = 1;
  q.c = ws, q.ldc = p.n, q.stride_c = mn;
  q.k = kc, q.batch = full;
  q.stride_a = p.trans_a ? kc * p.lda : kc;  // op(A) columns [s kc, (s+1) kc)
  q.stride_b = p.trans_b ? kc : kc * p.ldb;  // op(B) rows    [s kc, (s+1) kc)
  auto launch = [&](const GemmParams& r) { run_variant(r, gemm_supports(r, v) ? v : gemm_best_variant(r), nullptr); };
  launch(q);
  if (rest > 0) {
    GemmParams t = q;
    t.k = rest, t.batch = 1, t.stride_a = t.stride_b = t.stride_c = 0;
    t.a = static_cast<const char*>(p.a) + elem * size_t(full * q.stride_a);
    t.b = static_cast<const char*>(p.b) + elem * size_t(full * q.stride_b);
    t.c = ws + full * mn;
    launch(t);
  }
  const int threads = 256;
  split_k_reduce_kernel<<<unsigned((mn + threads - 1) / threads), threads>>>(ws, total, detail::make_epilogue(p));
  VIGT_CUDA_CHECK(cudaGetLastError());
  workspace_release(ws, bytes);
}

}  // namespace

void gemm(const GemmParams& p, GemmVariant v, CUstream_st* stream) {
  validate(p);
  if (p.batch == 0 || p.m == 0 || p.n == 0) return;
  cudaStream_t s = stream;
  if (v == GemmVariant::best) v = gemm_best_variant(p);
  if (!gemm_supports(p, v))
    bad(std::string("variant ") + gemm_variant_name(v) + " cannot run this product (inputs " + dtype_name(p.a_type) +
        ", output " + dtype_name(p.c_type) + "; tensor-core variants need 16-byte aligned pointers, leading dimensions and "
        "batch strides; wgmma_bf16 needs an sm_90a device; cublas needs epilogue none)");
  if (p.k == 0 && v != GemmVariant::cublas) v = GemmVariant::naive;  // the epilogue of a zero product
  if (const int64_t parts = split_parts(p, v, s); parts > 1) return gemm_split_k(p, v, parts);
  run_variant(p, v, s);
}

namespace {

void run_variant(const GemmParams& p, GemmVariant v, cudaStream_t s) {
  switch (v) {
    case GemmVariant::mma_tf32: detail::launch_mma(p, false, s); break;
    case GemmVariant::mma_bf16: detail::launch_mma(p, true, s); break;
    case GemmVariant::wgmma_bf16: detail::launch_wgmma(p, s); break;
    case GemmVariant::cublas:
#ifdef VIGT_HAVE_CUBLAS
      run_cublas(p, s);
#endif
      break;
    default: detail::launch_simt(p, v, s); break;
  }
  VIGT_CUDA_CHECK(cudaGetLastError());
}

}  // namespace

}  // namespace vigt::cuda
