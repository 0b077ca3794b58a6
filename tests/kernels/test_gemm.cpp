// The CPU GEMM: every variant x every ISA this CPU has x every transpose, against a double reference.
//
// Two kinds of check:
//  * Exact: inputs are small integers (|x| <= 4) and alpha, beta are in {0, +-1, 0.5, 2}. Every product,
//    every partial sum (|.| <= 16 k << 2^24 for the k used here) and the alpha/beta update is then a
//    small integer or half-integer, exactly representable in float, so the float result does not depend
//    on the summation order, on FMA contraction or on the blocking: any correct GEMM returns bitwise the
//    value of a double-accumulated naive loop, and any indexing bug shows up as a mismatch.
//  * Freivalds (BLIS testsuite): for random real inputs, ||C t - A (B t)|| against a rigorous rounding
//    bound, O(n^2) instead of an O(n^3) reference.
#include <doctest/doctest.h>
#include <omp.h>

#include <cmath>
#include <cstdint>
#include <cstring>
#include <iterator>
#include <limits>
#include <random>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

#include "kernels/cpu/cpu_features.h"
#include "kernels/cpu/gemm.h"
#include "kernels/cpu/gemm_block_sizes.h"

using namespace vigt::cpu;

namespace {

constexpr GemmVariant kVariants[] = {GemmVariant::naive, GemmVariant::blocked, GemmVariant::packed,
                                     GemmVariant::simd, GemmVariant::best};
constexpr Trans kTrans[] = {Trans::no, Trans::yes};

const char* variant_name(GemmVariant v) {
  switch (v) {
    case GemmVariant::naive: return "naive";
    case GemmVariant::blocked: return "blocked";
    case GemmVariant::packed: return "packed";
    case GemmVariant::simd: return "simd";
    case GemmVariant::best: return "best";
  }
  return "?";
}

std::vector<Isa> available_isas() {
  std::vector<Isa> isas;
  for (Isa isa : {Isa::scalar, Isa::avx2, Isa::avx512})
    if (int(isa) <= int(detected_isa())) isas.push_back(isa);
  return isas;
}

// A stored matrix: `rows` x `cols` with row stride ld >= cols. The padding columns hold NaN so a
// GEMM that reads them poisons its result and one that writes them is caught by padding_intact().
template <typename T>
struct Stored {
  int64_t rows = 0, cols = 0, ld = 0;
  std::vector<T> v;
  Stored(int64_t r, int64_t c, int64_t pad) : rows(r), cols(c), ld(c + pad), v(size_t(std::max<int64_t>(1, r * (c + pad))), std::numeric_limits<T>::quiet_NaN()) {}
  T& at(int64_t i, int64_t j) { return v[size_t(i * ld + j)]; }
  T at(int64_t i, int64_t j) const { return v[size_t(i * ld + j)]; }
  bool padding_intact() const {
    for (int64_t i = 0; i < rows; ++i)
      for (int64_t j = cols; j < ld; ++j)
        if (!std::isnan(at(i, j))) return false;
    return true;
  }
};

template <typename T>
void fill_ints(Stored<T>& s, std::mt19937& rng, int lo = -4, int hi = 4) {
  std::uniform_int_distribution<int> d(lo, hi);
  for (int64_t i = 0; i < s.rows; ++i)
    for (int64_t j = 0; j < s.cols; ++j) s.at(i, j) = T(d(rng));
}
template <typename T>
void fill_uniform(Stored<T>& s, std::mt19937& rng) {
  std::uniform_real_distribution<double> d(-1.0, 1.0);
  for (int64_t i = 0; i < s.rows; ++i)
    for (int64_t j = 0; j < s.cols; ++j) s.at(i, j) = T(d(rng));
}

// op(X)(i, j) of a stored matrix.
template <typename T>
T op_at(const Stored<T>& s, Trans t, int64_t i, int64_t j) {
  return t == Trans::no ? s.at(i, j) : s.at(j, i);
}

// Naive double-accumulated reference of C = alpha op(A) op(B) + beta C0 (beta == 0: C0 ignored).
template <typename T>
std::vector<double> reference(Trans ta, Trans tb, int64_t m, int64_t n, int64_t k, double alpha, const Stored<T>& a,
                              const Stored<T>& b, double beta, const Stored<T>& c0) {
  std::vector<double> out(size_t(m * n));
  for (int64_t i = 0; i < m; ++i)
    for (int64_t j = 0; j < n; ++j) {
      double acc = 0;
      for (int64_t p = 0; p < k; ++p) acc += double(op_at(a, ta, i, p)) * double(op_at(b, tb, p, j));
      out[size_t(i * n + j)] = alpha * acc + (beta == 0 ? 0.0 : beta * double(c0.at(i, j)));
    }
  return out;
}

struct Shape3 {
  int64_t m, n, k;
};

std::string describe(const char* what, Isa isa, Trans ta, Trans tb, Shape3 s, double alpha, double beta) {
  std::ostringstream os;
  os << what << " isa=" << isa_name(isa) << " " << (ta == Trans::no ? 'N' : 'T') << (tb == Trans::no ? 'N' : 'T')
     << " " << s.m << "x" << s.n << "x" << s.k << " alpha=" << alpha << " beta=" << beta;
  return os.str();
}

// One exact check of sgemm; returns an empty string on success, else what went wrong.
std::string exact_sgemm(GemmVariant variant, Isa isa, Trans ta, Trans tb, Shape3 s, float alpha, float beta,
                        std::mt19937& rng) {
  IsaGuard guard(isa);
  Stored<float> a(ta == Trans::no ? s.m : s.k, ta == Trans::no ? s.k : s.m, 3);
  Stored<float> b(tb == Trans::no ? s.k : s.n, tb == Trans::no ? s.n : s.k, 5);
  Stored<float> c(s.m, s.n, 2);
  fill_ints(a, rng);
  fill_ints(b, rng);
  if (beta != 0) fill_ints(c, rng);  // beta == 0: C stays NaN, which must be overwritten, not read
  const std::vector<double> want = reference(ta, tb, s.m, s.n, s.k, alpha, a, b, beta, c);
  sgemm(ta, tb, s.m, s.n, s.k, alpha, a.v.data(), a.ld, b.v.data(), b.ld, beta, c.v.data(), c.ld, variant);
  const std::string where = describe(variant_name(variant), isa, ta, tb, s, alpha, beta);
  for (int64_t i = 0; i < s.m; ++i)
    for (int64_t j = 0; j < s.n; ++j)
      if (!(double(c.at(i, j)) == want[size_t(i * s.n + j)]))
        return where + ": C(" + std::to_string(i) + "," + std::to_string(j) + ") = " + std::to_string(c.at(i, j)) +
               ", want " + std::to_string(want[size_t(i * s.n + j)]);
  if (!c.padding_intact()) return where + ": wrote into C's padding (beyond n, within ldc)";
  return {};
}

struct AlphaBeta {
  float alpha, beta;
};
constexpr AlphaBeta kAlphaBeta[] = {{1.0f, 0.0f}, {-0.5f, 2.0f}, {2.0f, -1.0f}};

// Shapes that straddle every block size of the small override below (KC=16, MC=24, NC=64) for every
// microkernel (MR 4/6/12, NR 8/16/32): 1, MR-1, MR+1, KC+1, MC+1, NC+1 and their neighbours.
const std::vector<Shape3>& small_block_shapes() {
  static const std::vector<Shape3> shapes = {
      {1, 1, 1},   {1, 33, 17},  {5, 7, 3},    {11, 31, 16}, {13, 33, 17}, {3, 65, 33},  {25, 17, 15},
      {49, 130, 9}, {24, 64, 16}, {7, 9, 40},  {12, 32, 1},  {37, 97, 50}, {6, 16, 31},  {61, 3, 19},
  };
  return shapes;
}

// every_alpha_beta: each shape with each (alpha, beta); otherwise shape i uses pair i mod 3 (big shapes,
// where the double reference dominates the run time).
void run_exact(GemmVariant variant, const std::vector<Shape3>& shapes, uint32_t seed, bool every_alpha_beta) {
  std::mt19937 rng(seed);
  for (Isa isa : available_isas())
    for (Trans ta : kTrans)
      for (Trans tb : kTrans)
        for (size_t si = 0; si < shapes.size(); ++si)
          for (size_t ai = 0; ai < std::size(kAlphaBeta); ++ai) {
            if (!every_alpha_beta && ai != si % std::size(kAlphaBeta)) continue;
            const AlphaBeta& ab = kAlphaBeta[ai];
            const std::string err = exact_sgemm(variant, isa, ta, tb, shapes[si], ab.alpha, ab.beta, rng);
            if (!err.empty()) FAIL_CHECK(err);
          }
}

}  // namespace

TEST_CASE("gemm/sgemm exact, all variants x ISAs x transposes, small blocks") {
  GemmBlockSizeOverride small(16, 24, 64);
  for (GemmVariant v : kVariants) {
    INFO("variant " << variant_name(v));
    run_exact(v, small_block_shapes(), 1234u + uint32_t(v), true);
  }
}

TEST_CASE("gemm/sgemm exact at the real block sizes") {
  // Straddle the shipped tables (avx512 KC=1024, MC=120, NC=1536; avx2 KC=256, MC=168, NC=4080; portable
  // KC=256, MC=192, NC=4096), the no-pack path's limits (k <= 512; n <= 64, or m*k <= 64K and n <= 1024) and MR/NR of each
  // kernel. k stays <= 1025, so |sums| <= 16*1025 < 2^24 and the exactness argument holds.
  // The last row: the no-pack path's 6 x 64 tile (n > 32, m >= 48) with every remainder of rows (m mod 6
  // = 4, 2, 5, 3) and of the last strip's vectors (n mod 64 -> 3, 1, 2 vectors, a full 4).
  const std::vector<Shape3> shapes = {{13, 33, 1025}, {121, 40, 20},  {23, 4100, 5},   {97, 65, 513},
                                      {12, 64, 512},  {193, 100, 257}, {169, 47, 70},  {2, 1537, 3},
                                      {52, 100, 20},  {50, 70, 33},    {53, 88, 12},   {51, 64, 64}};
  for (GemmVariant v : {GemmVariant::packed, GemmVariant::simd, GemmVariant::best}) {
    INFO("variant " << variant_name(v));
    run_exact(v, shapes, 99u + uint32_t(v), false);
  }
}

TEST_CASE("gemm/sgemm Freivalds check on large random inputs") {
  // Shapes straddling the real blocks, random reals in [-1, 1]. For each row i, with |t_j| <= 1,
  //   |(C t)_i - (A (B t))_i| <= sum_j |C_ij - (AB)_ij| <= gamma * sum_j sum_p |a_ip| |b_pj|,
  // where each float C_ij is a length-k dot product (in KC pieces, then alpha/beta): its error is at most
  // (k + 2) u sum_p |a_ip b_pj| with u = 2^-24 (Higham, Thm 3.1, first order). The right-hand side
  // costs O(mk + kn): sum_p |a_ip| (sum_j |b_pj|). The two products on the left are done in double
  // (error ~1e-16 relative, negligible). A wrong tile or a dropped KC block is off by O(1) per element.
  std::mt19937 rng(7);
  const std::vector<Shape3> shapes = {{517, 611, 1031}, {300, 3100, 260}, {1000, 64, 64}};
  for (Isa isa : available_isas())
    for (Trans ta : kTrans)
      for (Trans tb : kTrans)
        for (const Shape3& s : shapes)
          for (GemmVariant v : {GemmVariant::simd, GemmVariant::best}) {
            if (isa != detected_isa() && s.m * s.n * s.k > 1e8) continue;  // keep the run short
            IsaGuard guard(isa);
            Stored<float> a(ta == Trans::no ? s.m : s.k, ta == Trans::no ? s.k : s.m, 1);
            Stored<float> b(tb == Trans::no ? s.k : s.n, tb == Trans::no ? s.n : s.k, 0);
            Stored<float> c(s.m, s.n, 0);
            fill_uniform(a, rng);
            fill_uniform(b, rng);
            sgemm(ta, tb, s.m, s.n, s.k, 1.0f, a.v.data(), a.ld, b.v.data(), b.ld, 0.0f, c.v.data(), c.ld, v);
            std::vector<double> t(size_t(s.n)), bt(size_t(s.k), 0.0), babs(size_t(s.k), 0.0);
            std::uniform_real_distribution<double> dt(-1.0, 1.0);
            for (double& x : t) x = dt(rng);
            for (int64_t p = 0; p < s.k; ++p)
              for (int64_t j = 0; j < s.n; ++j) {
                bt[size_t(p)] += double(op_at(b, tb, p, j)) * t[size_t(j)];
                babs[size_t(p)] += std::fabs(double(op_at(b, tb, p, j)));
              }
            const double gamma = double(s.k + 2) * std::ldexp(1.0, -24);
            bool ok = true;
            for (int64_t i = 0; i < s.m && ok; ++i) {
              double ct = 0, abt = 0, bound = 0;
              for (int64_t j = 0; j < s.n; ++j) ct += double(c.at(i, j)) * t[size_t(j)];
              for (int64_t p = 0; p < s.k; ++p) {
                abt += double(op_at(a, ta, i, p)) * bt[size_t(p)];
                bound += std::fabs(double(op_at(a, ta, i, p))) * babs[size_t(p)];
              }
              if (!(std::fabs(ct - abt) <= gamma * bound)) {
                FAIL_CHECK(describe(variant_name(v), isa, ta, tb, s, 1, 0) << ": row " << i << " |Ct - ABt| = "
                                                                        << std::fabs(ct - abt) << " > "
                                                                        << gamma * bound);
                ok = false;
              }
            }
          }
}

TEST_CASE("gemm/sgemm bitwise identical on 1 and 2 threads") {
  // Work is split over M or N only, never K, so every element is the same FMA chain whatever the
  // thread count. Shapes take each path: packed split over M, packed split over N, no-pack, batched.
  const int saved = omp_get_max_threads();
  std::mt19937 rng(11);
  // {21, 576, 192} and {64, 200, 192}: no-pack, split over column strips (few row tiles / a packed B).
  const std::vector<Shape3> shapes = {{300, 500, 600}, {24, 3000, 300}, {2000, 64, 64}, {216, 216, 64}, {21, 576, 192}, {64, 200, 192}};
  for (Isa isa : available_isas())
    for (GemmVariant v : {GemmVariant::packed, GemmVariant::simd, GemmVariant::best})
      for (Trans ta : kTrans)
        for (Trans tb : kTrans)
          for (const Shape3& s : shapes) {
            if (v == GemmVariant::packed && s.m * s.n * s.k > 5e7) continue;  // portable kernel is slow
            IsaGuard guard(isa);
            Stored<float> a(ta == Trans::no ? s.m : s.k, ta == Trans::no ? s.k : s.m, 0);
            Stored<float> b(tb == Trans::no ? s.k : s.n, tb == Trans::no ? s.n : s.k, 0);
            Stored<float> c1(s.m, s.n, 0), c2(s.m, s.n, 0);
            fill_uniform(a, rng);
            fill_uniform(b, rng);
            fill_uniform(c1, rng);
            c2.v = c1.v;
            omp_set_num_threads(1);
            sgemm(ta, tb, s.m, s.n, s.k, 0.7f, a.v.data(), a.ld, b.v.data(), b.ld, 0.3f, c1.v.data(), c1.ld, v);
            omp_set_num_threads(2);
            sgemm(ta, tb, s.m, s.n, s.k, 0.7f, a.v.data(), a.ld, b.v.data(), b.ld, 0.3f, c2.v.data(), c2.ld, v);
            CHECK_MESSAGE(std::memcmp(c1.v.data(), c2.v.data(), c1.v.size() * sizeof(float)) == 0,
                          describe(variant_name(v), isa, ta, tb, s, 0.7, 0.3));
          }
  // Batched: parallel over the batch on 2 threads, one product after another on 1.
  const int64_t batch = 24, d = 64;
  std::vector<float> a(size_t(batch * d * d)), b(size_t(d * d)), c1(a.size()), c2(a.size());
  std::uniform_real_distribution<float> u(-1, 1);
  for (float& x : a) x = u(rng);
  for (float& x : b) x = u(rng);
  omp_set_num_threads(1);
  sgemm_batched(Trans::no, Trans::yes, d, d, d, 1.0f, a.data(), d, d * d, b.data(), d, 0, 0.0f, c1.data(), d, d * d,
                batch);
  omp_set_num_threads(2);
  sgemm_batched(Trans::no, Trans::yes, d, d, d, 1.0f, a.data(), d, d * d, b.data(), d, 0, 0.0f, c2.data(), d, d * d,
                batch);
  omp_set_num_threads(saved);
  CHECK(std::memcmp(c1.data(), c2.data(), c1.size() * sizeof(float)) == 0);
}

TEST_CASE("gemm/sgemm_batched and dgemm_batched with broadcast operands") {
  // Exact small-integer check (see the top of this file) of every batch member; stride 0 on A, then on B.
  std::mt19937 rng(5);
  const int64_t m = 37, n = 45, k = 29, batch = 9;
  for (Isa isa : available_isas())
    for (Trans ta : kTrans)
      for (Trans tb : kTrans)
        for (int broadcast = 0; broadcast < 2; ++broadcast) {
          IsaGuard guard(isa);
          const int64_t a_rows = ta == Trans::no ? m : k, a_cols = ta == Trans::no ? k : m;
          const int64_t b_rows = tb == Trans::no ? k : n, b_cols = tb == Trans::no ? n : k;
          const int64_t lda = a_cols + 1, ldb = b_cols + 2, ldc = n + 3;
          const int64_t sa = broadcast == 0 ? 0 : a_rows * lda + 7, sb = broadcast == 1 ? 0 : b_rows * ldb + 5;
          const int64_t sc = m * ldc + 11;
          std::vector<Stored<float>> as, bs, cs;
          std::vector<float> a_all(size_t(std::max<int64_t>(sa, a_rows * lda) * batch)), b_all(size_t(std::max<int64_t>(sb, b_rows * ldb) * batch));
          std::vector<float> c_all(size_t(sc * batch), std::numeric_limits<float>::quiet_NaN());
          std::vector<double> a_all_d(a_all.size()), b_all_d(b_all.size()), c_all_d(c_all.size(), 0.0);
          std::uniform_int_distribution<int> d(-4, 4);
          for (size_t i = 0; i < a_all.size(); ++i) a_all_d[i] = a_all[i] = float(d(rng));
          for (size_t i = 0; i < b_all.size(); ++i) b_all_d[i] = b_all[i] = float(d(rng));
          sgemm_batched(ta, tb, m, n, k, 0.5f, a_all.data(), lda, sa, b_all.data(), ldb, sb, 0.0f, c_all.data(), ldc,
                        sc, batch);
          dgemm_batched(ta, tb, m, n, k, 0.5, a_all_d.data(), lda, sa, b_all_d.data(), ldb, sb, 0.0, c_all_d.data(),
                        ldc, sc, batch);
          bool ok = true;
          for (int64_t q = 0; q < batch && ok; ++q)
            for (int64_t i = 0; i < m && ok; ++i)
              for (int64_t j = 0; j < n && ok; ++j) {
                double acc = 0;
                for (int64_t p = 0; p < k; ++p) {
                  const double av = ta == Trans::no ? a_all[size_t(q * sa + i * lda + p)] : a_all[size_t(q * sa + p * lda + i)];
                  const double bv = tb == Trans::no ? b_all[size_t(q * sb + p * ldb + j)] : b_all[size_t(q * sb + j * ldb + p)];
                  acc += av * bv;
                }
                const size_t at = size_t(q * sc + i * ldc + j);
                if (double(c_all[at]) != 0.5 * acc || c_all_d[at] != 0.5 * acc) {
                  FAIL_CHECK(describe("batched", isa, ta, tb, {m, n, k}, 0.5, 0)
                             << " batch " << q << " C(" << i << "," << j << ") = " << c_all[at] << " / " << c_all_d[at]
                             << ", want " << 0.5 * acc);
                  ok = false;
                }
              }
          // Gaps between the outputs (ldc padding and the stride slack) are never written.
          for (int64_t q = 0; q < batch; ++q)
            for (int64_t i = 0; i < m; ++i) CHECK(std::isnan(c_all[size_t(q * sc + i * ldc + n)]));
        }
}

void run_exact_dgemm(const std::vector<Shape3>& shapes, uint32_t seed) {
  std::mt19937 rng(seed);
  for (Isa isa : available_isas())
  for (Trans ta : kTrans)
    for (Trans tb : kTrans)
      for (const Shape3& s : shapes)
        for (const AlphaBeta& ab : kAlphaBeta) {
          IsaGuard guard(isa);
          Stored<double> a(ta == Trans::no ? s.m : s.k, ta == Trans::no ? s.k : s.m, 3);
          Stored<double> b(tb == Trans::no ? s.k : s.n, tb == Trans::no ? s.n : s.k, 1);
          Stored<double> c(s.m, s.n, 2);
          fill_ints(a, rng);
          fill_ints(b, rng);
          if (ab.beta != 0) fill_ints(c, rng);
          const std::vector<double> want = reference(ta, tb, s.m, s.n, s.k, ab.alpha, a, b, ab.beta, c);
          dgemm(ta, tb, s.m, s.n, s.k, ab.alpha, a.v.data(), a.ld, b.v.data(), b.ld, ab.beta, c.v.data(), c.ld);
          bool ok = c.padding_intact();
          for (int64_t i = 0; i < s.m; ++i)
            for (int64_t j = 0; j < s.n; ++j) ok = ok && c.at(i, j) == want[size_t(i * s.n + j)];
          CHECK_MESSAGE(ok, describe("dgemm", isa, ta, tb, s, ab.alpha, ab.beta));
        }
}

TEST_CASE("gemm/dgemm exact, all ISAs x transposes, small blocks") {
  GemmBlockSizeOverride small(16, 24, 64);
  run_exact_dgemm(small_block_shapes(), 3);
}

TEST_CASE("gemm/dgemm exact at the real block sizes") {
  // avx512 12x16 KC=512 MC=120 NC=1536; portable 4x4 KC=256 MC=128 NC=4096. |sums| <= 16*600 < 2^53.
  run_exact_dgemm({{121, 17, 513}, {13, 1537, 3}, {5, 33, 600}}, 4);
}

TEST_CASE("gemm/degenerate sizes and alpha = 0") {
  // k == 0 and alpha == 0: C = beta C, and A, B (NaN here) are not read.
  for (GemmVariant v : kVariants) {
    const float nan = std::numeric_limits<float>::quiet_NaN();
    std::vector<float> a(12, nan), b(12, nan), c = {1, 2, 3, 4, 5, 6};
    sgemm(Trans::no, Trans::no, 2, 3, 0, 1.0f, a.data(), 1, b.data(), 3, 2.0f, c.data(), 3, v);
    CHECK(c == std::vector<float>{2, 4, 6, 8, 10, 12});
    sgemm(Trans::no, Trans::no, 2, 3, 4, 0.0f, a.data(), 4, b.data(), 3, -1.0f, c.data(), 3, v);
    CHECK(c == std::vector<float>{-2, -4, -6, -8, -10, -12});
    std::vector<float> c_nan(6, nan);
    sgemm(Trans::no, Trans::no, 2, 3, 0, 1.0f, a.data(), 1, b.data(), 3, 0.0f, c_nan.data(), 3, v);
    CHECK(c_nan == std::vector<float>(6, 0.0f));
    sgemm(Trans::no, Trans::no, 0, 3, 4, 1.0f, nullptr, 4, b.data(), 3, 0.0f, nullptr, 3, v);  // m == 0: no-op
  }
}

TEST_CASE("gemm/bad arguments throw naming the file") {
  std::vector<float> x(64, 1.0f);
  auto throws_with_file = [](auto&& call) {
    try {
      call();
    } catch (const std::invalid_argument& e) {
      return std::string(e.what()).find("kernels/cpu/gemm.cpp") != std::string::npos;
    }
    return false;
  };
  CHECK(throws_with_file([&] { sgemm(Trans::no, Trans::no, -1, 2, 2, 1, x.data(), 2, x.data(), 2, 0, x.data(), 2); }));
  CHECK(throws_with_file([&] { sgemm(Trans::no, Trans::no, 2, 2, 3, 1, x.data(), 2, x.data(), 2, 0, x.data(), 2); }));
  CHECK(throws_with_file([&] { sgemm(Trans::yes, Trans::no, 3, 2, 2, 1, x.data(), 2, x.data(), 2, 0, x.data(), 2); }));
  CHECK(throws_with_file([&] { sgemm(Trans::no, Trans::yes, 2, 2, 3, 1, x.data(), 3, x.data(), 2, 0, x.data(), 2); }));
  CHECK(throws_with_file([&] { sgemm(Trans::no, Trans::no, 2, 3, 2, 1, x.data(), 2, x.data(), 3, 0, x.data(), 2); }));
  CHECK(throws_with_file([&] { dgemm(Trans::no, Trans::no, 2, 2, 2, 1, nullptr, 2, nullptr, 2, 0, nullptr, 2); }));
  CHECK(throws_with_file([&] {
    sgemm_batched(Trans::no, Trans::no, 2, 2, 2, 1, x.data(), 2, 4, x.data(), 2, 4, 0, x.data(), 2, 0, 3);
  }));
  CHECK(throws_with_file([&] {
    sgemm_batched(Trans::no, Trans::no, 2, 2, 2, 1, x.data(), 2, 4, x.data(), 2, 4, 0, x.data(), 2, 4, -1);
  }));
}

// sgemm_bias: the exact check with a bias row (small integers, so exact), and on random inputs bitwise
// equality with what linear() did before the fused epilogue (bias copied into C, then beta = 1).
namespace {

std::string exact_sgemm_bias(GemmVariant variant, Isa isa, Trans ta, Trans tb, Shape3 s, float alpha, float beta,
                             std::mt19937& rng) {
  IsaGuard guard(isa);
  Stored<float> a(ta == Trans::no ? s.m : s.k, ta == Trans::no ? s.k : s.m, 3);
  Stored<float> b(tb == Trans::no ? s.k : s.n, tb == Trans::no ? s.n : s.k, 5);
  Stored<float> c(s.m, s.n, 2), bias(1, s.n, 0);
  fill_ints(a, rng);
  fill_ints(b, rng);
  fill_ints(bias, rng);
  if (beta != 0) fill_ints(c, rng);
  std::vector<double> want = reference(ta, tb, s.m, s.n, s.k, alpha, a, b, beta, c);
  for (int64_t i = 0; i < s.m; ++i)
    for (int64_t j = 0; j < s.n; ++j) want[size_t(i * s.n + j)] += double(bias.at(0, j));
  sgemm_bias(ta, tb, s.m, s.n, s.k, alpha, a.v.data(), a.ld, b.v.data(), b.ld, beta, c.v.data(), c.ld, bias.v.data(), variant);
  const std::string where = describe(variant_name(variant), isa, ta, tb, s, alpha, beta) + " (bias)";
  for (int64_t i = 0; i < s.m; ++i)
    for (int64_t j = 0; j < s.n; ++j)
      if (!(double(c.at(i, j)) == want[size_t(i * s.n + j)]))
        return where + ": C(" + std::to_string(i) + "," + std::to_string(j) + ") = " + std::to_string(c.at(i, j)) +
               ", want " + std::to_string(want[size_t(i * s.n + j)]);
  if (!c.padding_intact()) return where + ": wrote into C's padding";
  return {};
}

}  // namespace

TEST_CASE("gemm/sgemm_bias exact, all variants x ISAs x transposes, small blocks and real ones") {
  std::mt19937 rng(77);
  {
    GemmBlockSizeOverride small(16, 24, 64);  // K > KC: the bias must be added once, in the first K block
    for (GemmVariant v : kVariants)
      for (Isa isa : available_isas())
        for (Trans ta : kTrans)
          for (Trans tb : kTrans)
            for (size_t si = 0; si < small_block_shapes().size(); ++si) {
              const AlphaBeta& ab = kAlphaBeta[si % std::size(kAlphaBeta)];
              const std::string err = exact_sgemm_bias(v, isa, ta, tb, small_block_shapes()[si], ab.alpha, ab.beta, rng);
              if (!err.empty()) FAIL_CHECK(err);
            }
  }
  // Real block sizes: the no-pack path (216 x 216 x 64, 65 x 40 x 64; 21 x 576 x 192 split over column
  // strips on 2 threads, each with its part of the bias) and the packed one (300 x 200 x 1100: two K blocks).
  const int saved = omp_get_max_threads();
  for (int threads : {1, 2}) {
    omp_set_num_threads(threads);
    for (Shape3 s : {Shape3{216, 216, 64}, Shape3{65, 40, 64}, Shape3{21, 576, 192}, Shape3{300, 200, 1100}})
      for (Isa isa : available_isas())
        for (Trans tb : kTrans) {
          const std::string err = exact_sgemm_bias(GemmVariant::best, isa, Trans::no, tb, s, 1.0f, 0.0f, rng);
          if (!err.empty()) FAIL_CHECK(err << " on " << threads << " threads");
        }
  }
  omp_set_num_threads(saved);
}

TEST_CASE("gemm/sgemm_bias is bitwise the bias copied into C then beta = 1, and dgemm_bias is exact") {
  std::mt19937 rng(78);
  for (Shape3 s : {Shape3{216, 216, 64}, Shape3{129, 77, 300}, Shape3{300, 200, 1100}})
    for (Isa isa : available_isas())
      for (Trans tb : kTrans) {
        IsaGuard guard(isa);
        Stored<float> a(s.m, s.k, 1), b(tb == Trans::no ? s.k : s.n, tb == Trans::no ? s.n : s.k, 0), bias(1, s.n, 0);
        fill_uniform(a, rng);
        fill_uniform(b, rng);
        fill_uniform(bias, rng);
        Stored<float> fused(s.m, s.n, 0), copied(s.m, s.n, 0);
        for (int64_t i = 0; i < s.m; ++i)
          for (int64_t j = 0; j < s.n; ++j) copied.at(i, j) = bias.at(0, j);
        sgemm(Trans::no, tb, s.m, s.n, s.k, 1.0f, a.v.data(), a.ld, b.v.data(), b.ld, 1.0f, copied.v.data(), copied.ld);
        sgemm_bias(Trans::no, tb, s.m, s.n, s.k, 1.0f, a.v.data(), a.ld, b.v.data(), b.ld, 0.0f, fused.v.data(), fused.ld, bias.v.data());
        CHECK_MESSAGE(std::memcmp(fused.v.data(), copied.v.data(), fused.v.size() * sizeof(float)) == 0,
                      describe("best", isa, Trans::no, tb, s, 1, 0));
      }
  Stored<double> a(7, 19, 1), b(19, 13, 2), c(7, 13, 0), bias(1, 13, 0);
  fill_ints(a, rng);
  fill_ints(b, rng);
  fill_ints(bias, rng);
  dgemm_bias(Trans::no, Trans::no, 7, 13, 19, 2.0, a.v.data(), a.ld, b.v.data(), b.ld, 0.0, c.v.data(), c.ld, bias.v.data());
  const std::vector<double> want = reference(Trans::no, Trans::no, 7, 13, 19, 2.0, a, b, 0.0, c);
  for (int64_t i = 0; i < 7; ++i)
    for (int64_t j = 0; j < 13; ++j) REQUIRE(c.at(i, j) == want[size_t(i * 13 + j)] + bias.at(0, j));
  CHECK_THROWS_WITH_AS(sgemm_bias(Trans::no, Trans::no, 2, 2, 2, 1.0f, nullptr, 2, nullptr, 2, 0.0f,
                                  nullptr, 2, nullptr),
                       doctest::Contains("kernels/cpu/gemm.cpp"), std::invalid_argument);
}
