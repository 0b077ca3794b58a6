#pragma once
// CUDA matrix products: C = epilogue(alpha * op(A) * op(B)) + beta * C, row-major, batched, strided.
//
// Same contract as kernels/cpu/gemm.h (row-major, explicit leading dimensions, trans flags, batch strides),
// plus element types and a fused epilogue, so autograd/ops/linalg.cpp maps a strided view the same way
// on either device. All pointers are DEVICE pointers; nothing is allocated per call.
//
// Shapes (every matrix row-major, ld* = row stride in ELEMENTS, batch strides in ELEMENTS):
//   op(A)  m x k.  trans_a == false: A stored m x k, lda >= k.   trans_a == true: A stored k x m, lda >= m.
//   op(B)  k x n.  trans_b == false: B stored k x n, ldb >= n.   trans_b == true: B stored n x k, ldb >= k.
//   C      m x n,  ldc >= n.   residual m x n, ld_residual >= n.   bias n values (one per column of C).
//   Matrix i of the batch (0 <= i < batch) starts at a + i*stride_a (likewise b, c, residual);
//   stride 0 broadcasts an operand (e.g. one weight for every batch entry). C matrices may not overlap.
// Types: a_type == b_type, f32 or bf16. c_type f32 or bf16 (residual has c_type). bias is f32 or bf16
//   (bias_type). Accumulation is always f32.
// Order of the epilogue, per element (i, j):
//   acc = alpha * sum_k op(A)[i,k] * op(B)[k,j]
//   acc += bias[j]                         (epilogue bias, bias_gelu, bias_residual)
//   acc = gelu(acc) = acc * Phi(acc), erf  (epilogue bias_gelu; the exact GELU of kernels/cpu/elementwise)
//   acc += residual[i,j]                   (epilogue residual, bias_residual)
//   acc += beta * C[i,j]                   (only when beta != 0: beta == 0 never reads C, NaN there is overwritten)
//   C[i,j] = acc                           (rounded to nearest-even when c_type is bf16)
//
// Precision of f32 inputs: allow_tf32 == false keeps exact f32 (f32 FMA on the CUDA cores, results within
// ~K*eps of f64, for CPU parity tests); true lets `best` use the TF32 tensor cores (10-bit mantissa inputs).
// BF16 inputs always use f32 accumulation.
#include <cstdint>
#include <string>

#include "tensor/dtype.h"

struct CUstream_st;  // cudaStream_t is CUstream_st*; declared here so C++ callers need no CUDA headers

namespace vigt::cuda {

// The teaching ladder: every variant stays selectable and tested (tests/cuda/test_cuda_gemm.cpp).
//   naive            - one thread per element of C, K loop from global memory. f32 FMA.
//   smem_tiled       - 32x32 tiles of A and B staged in shared memory, one element per thread. f32 FMA.
//   register_tiled   - 128x128 block tile, 8x8 outputs per thread (2D register tile), smem staging. f32 FMA.
//   mma_tf32         - tensor cores, mma.sync m16n8k8 TF32, cp.async multi-stage pipeline. f32 inputs only.
//   mma_bf16         - tensor cores, mma.sync m16n8k16 BF16 with ldmatrix, cp.async pipeline. bf16 inputs only.
//   wgmma_bf16       - sm_90a: TMA (bulk tensor copy) into swizzled smem, mbarrier pipeline, wgmma. bf16 only.
//   cublas           - cuBLAS (cublasGemmStridedBatchedEx), when built with it; plain products only
//                      (epilogue none); the benchmark baseline.
//   best             - the fastest applicable: bf16 -> wgmma_bf16 (else mma_bf16); f32 -> mma_tf32 when
//                      allow_tf32, else register_tiled. Shapes/alignments a fast kernel cannot take fall back.
// The first three accept f32 and bf16 inputs (bf16 widened to f32 exactly).
enum class GemmVariant { naive, smem_tiled, register_tiled, mma_tf32, mma_bf16, wgmma_bf16, cublas, best };

constexpr const char* gemm_variant_name(GemmVariant v) {
  switch (v) {
    case GemmVariant::naive: return "naive";
    case GemmVariant::smem_tiled: return "smem_tiled";
    case GemmVariant::register_tiled: return "register_tiled";
    case GemmVariant::mma_tf32: return "mma_tf32";
    case GemmVariant::mma_bf16: return "mma_bf16";
    case GemmVariant::wgmma_bf16: return "wgmma_bf16";
    case GemmVariant::cublas: return "cublas";
    case GemmVariant::best: return "best";
  }
  return "?";
}

enum class GemmEpilogue { none, bias, bias_gelu, residual, bias_residual };

struct GemmParams {
  int64_t m = 0, n = 0, k = 0;
  const void* a = nullptr;
  int64_t lda = 0;
  bool trans_a = false;
  const void* b = nullptr;
  int64_t ldb = 0;
  bool trans_b = false;
  void* c = nullptr;
  int64_t ldc = 0;
  float alpha = 1.0f, beta = 0.0f;
  DType a_type = DType::f32, b_type = DType::f32, c_type = DType::f32;
  bool allow_tf32 = false;
  int64_t batch = 1, stride_a = 0, stride_b = 0, stride_c = 0;
  GemmEpilogue epilogue = GemmEpilogue::none;
  const void* bias = nullptr;  // n values; required by bias, bias_gelu, bias_residual
  DType bias_type = DType::f32;
  const void* residual = nullptr;  // m x n of c_type; required by residual, bias_residual
  int64_t ld_residual = 0, stride_residual = 0;
  // Split-K (gemm.cu): a single product (batch 1, default stream) with few output tiles and a long K
  // runs as partial products over K chunks plus one ordered sum, so the whole GPU works on it (a
  // Linear's weight gradient over 150K points is 32 x 32 x 150000). 0: chosen by shape; 1: never;
  // S > 1: S chunks (for tests and benchmarks). Always the same split for the same shape, so the
  // result is deterministic; only register_tiled and the tensor-core variants split.
  int split_k = 0;
};

// Runs the product on `stream` (nullptr: the legacy default stream); asynchronous like any launch.
// Throws std::invalid_argument (naming the bad field) on negative sizes, too-small leading dimensions,
// unsupported types, a missing bias/residual pointer, or a variant that cannot take these inputs
// (e.g. mma_bf16 with f32 inputs, wgmma_bf16 on a non-sm_90a device or misaligned operands).
// Throws CudaError (kernels/cuda/runtime.h) when a launch fails. m, n or k == 0 is valid (k == 0 gives
// the epilogue of a zero product).
void gemm(const GemmParams& p, GemmVariant variant = GemmVariant::best, CUstream_st* stream = nullptr);

// Whether `variant` can run `p` on the current device (types, alignment, sm_90a, cuBLAS built in).
bool gemm_supports(const GemmParams& p, GemmVariant variant);
// The variant `best` picks for p on the current device.
GemmVariant gemm_best_variant(const GemmParams& p);
bool gemm_have_cublas();  // built with cuBLAS (VIGT_HAVE_CUBLAS)
// A build without CUDA links kernels/cuda/stub/gemm_stub.cpp: gemm() throws CudaError, gemm_supports() is false.

}  // namespace vigt::cuda
