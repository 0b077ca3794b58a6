// Entry points of the CPU GEMM: argument checks and dispatch to the variants.
#include "kernels/cpu/gemm.h"

#include <cmath>
#include <stdexcept>
#include <string>

namespace vigt::cpu {
namespace {

void check_args(const char* fn, Trans ta, Trans tb, int64_t m, int64_t n, int64_t k, const void* a, int64_t lda,
                const void* b, int64_t ldb, const void* c, int64_t ldc) {
  auto fail = [&](const std::string& what) {
    throw std::invalid_argument(std::string("kernels/cpu/gemm.cpp: ") + fn + ": " + what);
  };
  if (m < 0 || n < 0 || k < 0) fail("negative size m=" + std::to_string(m) + " n=" + std::to_string(n) +
                                    " k=" + std::to_string(k));
  const int64_t a_cols = ta == Trans::no ? k : m;
  const int64_t b_cols = tb == Trans::no ? n : k;
  if (m > 0 && k > 0 && lda < a_cols) fail("lda=" + std::to_string(lda) + " < " + std::to_string(a_cols));
  if (k > 0 && n > 0 && ldb < b_cols) fail("ldb=" + std::to_string(ldb) + " < " + std::to_string(b_cols));
  if (m > 0 && n > 0 && ldc < n) fail("ldc=" + std::to_string(ldc) + " < n=" + std::to_string(n));
  if (m > 0 && n > 0 && c == nullptr) fail("C is null");
  if (m > 0 && n > 0 && k > 0 && (a == nullptr || b == nullptr)) fail("A or B is null");
}

template <typename T>
void gemm_simple(Trans ta, Trans tb, int64_t m, int64_t n, int64_t k, T alpha, const T* a, int64_t lda, const T* b,
                 int64_t ldb, T beta, T* c, int64_t ldc) {
  for (int64_t i = 0; i < m; ++i) {
    for (int64_t j = 0; j < n; ++j) {
      T acc = 0;
      for (int64_t p = 0; p < k; ++p) {
        const T av = ta == Trans::no ? a[i * lda + p] : a[p * lda + i];
        const T bv = tb == Trans::no ? b[p * ldb + j] : b[j * ldb + p];
        acc += av * bv;
      }
      T& out = c[i * ldc + j];
      out = beta == T(0) ? alpha * acc : alpha * acc + beta * out;
    }
  }
}

}  // namespace

void sgemm(Trans ta, Trans tb, int64_t m, int64_t n, int64_t k, float alpha, const float* a, int64_t lda,
           const float* b, int64_t ldb, float beta, float* c, int64_t ldc, GemmVariant variant) {
  check_args("sgemm", ta, tb, m, n, k, a, lda, b, ldb, c, ldc);
  gemm_simple(ta, tb, m, n, k, alpha, a, lda, b, ldb, beta, c, ldc);
}

void dgemm(Trans ta, Trans tb, int64_t m, int64_t n, int64_t k, double alpha, const double* a, int64_t lda,
           const double* b, int64_t ldb, double beta, double* c, int64_t ldc) {
  check_args("dgemm", ta, tb, m, n, k, a, lda, b, ldb, c, ldc);
  gemm_simple(ta, tb, m, n, k, alpha, a, lda, b, ldb, beta, c, ldc);
}

void sgemm_batched(Trans ta, Trans tb, int64_t m, int64_t n, int64_t k, float alpha, const float* a, int64_t lda,
                   int64_t stride_a, const float* b, int64_t ldb, int64_t stride_b, float beta, float* c, int64_t ldc,
                   int64_t stride_c, int64_t batch, GemmVariant variant) {
  if (batch < 0) throw std::invalid_argument("kernels/cpu/gemm.cpp: sgemm_batched: negative batch");
  for (int64_t i = 0; i < batch; ++i)
    sgemm(ta, tb, m, n, k, alpha, a + i * stride_a, lda, b + i * stride_b, ldb, beta, c + i * stride_c, ldc, variant);
}

void dgemm_batched(Trans ta, Trans tb, int64_t m, int64_t n, int64_t k, double alpha, const double* a, int64_t lda,
                   int64_t stride_a, const double* b, int64_t ldb, int64_t stride_b, double beta, double* c,
                   int64_t ldc, int64_t stride_c, int64_t batch) {
  if (batch < 0) throw std::invalid_argument("kernels/cpu/gemm.cpp: dgemm_batched: negative batch");
  for (int64_t i = 0; i < batch; ++i)
    dgemm(ta, tb, m, n, k, alpha, a + i * stride_a, lda, b + i * stride_b, ldb, beta, c + i * stride_c, ldc);
}

}  // namespace vigt::cpu
