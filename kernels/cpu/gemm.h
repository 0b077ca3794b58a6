#pragma once
// CPU matrix products: C = alpha * op(A) * op(B) + beta * C, row-major, for float and double.
//
// The float path follows BLIS's five loops around a register-blocked microkernel chosen at run time
// from active_isa() (kernels/cpu/cpu_features.h). Results never depend on the thread count: work is
// split over M and N only, every element of C is accumulated over K in one fixed order.
#include <cstdint>

namespace vigt::cpu {

enum class Trans : bool { no = false, yes = true };

// The teaching ladder (BLIS/blislab): every variant stays selectable and tested.
//   naive   - triple loop, one dot product per element of C.
//   blocked - the five loops with cache blocking, no packing, scalar inner kernel.
//   packed  - blocked + packing of A and B into microkernel panels, portable C++ microkernel.
//   simd    - packed + the AVX-512 / AVX2 microkernel allowed by active_isa().
//   best    - simd, plus a no-pack path for small or skinny shapes.
enum class GemmVariant { naive, blocked, packed, simd, best };

// C[m,n] = alpha * op(A)[m,k] * op(B)[k,n] + beta * C[m,n], all row-major.
// A is stored m x k (Trans::no) or k x m (Trans::yes) with row stride lda (elements); likewise B (k x n or
// n x k, ldb) and C (m x n, ldc). beta == 0 means C is not read (NaN/garbage in C is overwritten).
// Throws std::invalid_argument on negative sizes or a leading dimension smaller than the stored width.
void sgemm(Trans ta, Trans tb, int64_t m, int64_t n, int64_t k, float alpha, const float* a, int64_t lda,
           const float* b, int64_t ldb, float beta, float* c, int64_t ldc, GemmVariant variant = GemmVariant::best);

// C = alpha * op(A) * op(B) + beta * C + 1 bias^T: the linear layer's bias (bias: n values, one per
// column of C) added in the GEMM's epilogue, in the same pass that stores C, instead of a separate
// pass that first copies it into C. Rounds as "copy bias into C, then beta = 1" would (beta == 0), so
// the two are bitwise equal. Every variant supports it.
void sgemm_bias(Trans ta, Trans tb, int64_t m, int64_t n, int64_t k, float alpha, const float* a, int64_t lda,
                const float* b, int64_t ldb, float beta, float* c, int64_t ldc, const float* bias,
                GemmVariant variant = GemmVariant::best);
void dgemm_bias(Trans ta, Trans tb, int64_t m, int64_t n, int64_t k, double alpha, const double* a, int64_t lda,
                const double* b, int64_t ldb, double beta, double* c, int64_t ldc, const double* bias);

// Same contract in double precision: correct and reasonably fast (cache-blocked, no SIMD microkernel).
void dgemm(Trans ta, Trans tb, int64_t m, int64_t n, int64_t k, double alpha, const double* a, int64_t lda,
           const double* b, int64_t ldb, double beta, double* c, int64_t ldc);

// `batch` independent products; A_i = a + i*stride_a, B_i = b + i*stride_b, C_i = c + i*stride_c
// (elements). stride 0 broadcasts one operand (stride_c must be non-zero when batch > 1 and the C
// matrices would otherwise overlap; overlapping outputs are rejected).
void sgemm_batched(Trans ta, Trans tb, int64_t m, int64_t n, int64_t k, float alpha, const float* a, int64_t lda,
                   int64_t stride_a, const float* b, int64_t ldb, int64_t stride_b, float beta, float* c, int64_t ldc,
                   int64_t stride_c, int64_t batch, GemmVariant variant = GemmVariant::best);
void dgemm_batched(Trans ta, Trans tb, int64_t m, int64_t n, int64_t k, double alpha, const double* a, int64_t lda,
                   int64_t stride_a, const double* b, int64_t ldb, int64_t stride_b, double beta, double* c,
                   int64_t ldc, int64_t stride_c, int64_t batch);

}  // namespace vigt::cpu
